"""Fit the physical power model (:mod:`eahrl.energy.power_model`) to real flight logs.

What is fitted, and why:

* The model is ``P = P_avionics + (P_induced + P_profile + P_parasitic) / eta``. On power
  measured at the battery only the ratios ``kappa/eta`` and ``c_profile/eta`` are identifiable
  (every rotor term is divided by the same ``eta``), so the efficiency is held at its default and
  the fit frees ``kappa_induced``, ``c_profile`` and ``flat_plate_area_m2`` (log-parameterised,
  so they stay positive). The profile coefficient is told apart from the induced one by the
  speed dependence across cruise speeds and by hover.
* Data: the cruise phase, resampled to 1 s bins (bin-mean power keeps each bin's energy; the
  raw ~0.12 s samples carry large, uncorrelated noise), with each bin's ground speed, its
  longitudinal acceleration and its turn rate, so that the thrust of manoeuvres is modelled
  instead of being absorbed into the coefficients. Steady-hover bins from take-off and landing
  (horizontal speed < 0.5 m/s, |climb| < 0.3 m/s, above 3 m) are added: they pin induced plus
  profile power at zero speed, which cruise at 4-12 m/s alone constrains weakly.
* Avionics: identified from the samples after touch-down with the motors stopped (landing
  phase, below 0.5 m, power under 60 W): their median is the draw of everything but the rotors.
  Where a log has no such samples the model default is kept. (On the M100 logs the median is
  about -3 W: the sensor shows no measurable non-rotor draw, so the fit clamps it to 0.)
* Speed: the airspeed where every flight has it (the airflow an on-board anemometer measures,
  ``Flight.airflow_speed``), else the ground speed (``speed``: ``auto``, ``air``, ``ground``).
  Drag, induced and profile power depend on the speed through the air, so with a wind the
  ground speed puts the wind into the residual. The manoeuvre terms stay on the ground track in
  both: the longitudinal acceleration is the derivative of the ground speed (the thrust that
  changes the vehicle's momentum over the ground, in a wind that changes slowly) and the
  lateral thrust is ``m v_ground r`` (the centripetal force of the ground track; with the
  airspeed as the model's speed the turn rate passed is ``r v_ground / max(v_air, 0.5 m/s)``, so
  the model's ``m v r`` keeps that force). The two fits then differ only in the speed that
  sets the aerodynamic power. The file written records which speed it was fitted on
  (``speed_source``: ``airspeed`` or ``ground speed``), and a model fitted on the airspeed is
  to be given the airspeed.
* Uncertainty: the jackknife over flights (refit leaving each flight out), which respects that
  bins within one flight are correlated; the Gauss-Newton standard errors, which assume
  independent bins and are therefore too optimistic, are reported beside it.

Scaling to the simulated airframe (:func:`scale_to_airframe`), the rule:

* ``kappa_induced`` and ``efficiency`` are dimensionless: kept.
* ``c_profile`` (W / N^1.5): for geometrically similar rotors at the same tip speed and blade
  loading, thrust and profile power both scale with disk area A, so ``c_profile * T^1.5``
  matching ``P_profile`` needs ``c_profile`` proportional to ``A^-1/2``, i.e. to ``1/R``. This
  keeps the profile-to-induced power ratio in hover (the figure of merit) of the real rotor.
* ``flat_plate_area_m2``: frontal area of a geometrically similar frame, proportional to ``R^2``.
* ``avionics_w``: proportional to vehicle mass (smaller craft carry smaller electronics).
* Mass and rotor radius become the simulated airframe's (paper Table 3); motor limits, thrust
  coefficient and tip speed stay at the simulator defaults.

The form of the model is Liu et al. (2017), ICUAS; the M100 data is Rodrigues et al. (2021),
Sci. Data 8, 155, whose authors fitted the same data with vehicle mass 3.71 kg and rotor radius
0.175 m (used here as the defaults for M100 logs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from eahrl import io as eahrl_io
from eahrl.energy.power_model import PowerParams, electrical_power
from eahrl.telemetry import PHASES, Flight, resample
from eahrl.telemetry.airflow import hover_mask
from eahrl.telemetry.schema import check_resampling

M100_VEHICLE_MASS_KG = 3.71
M100_ROTOR_RADIUS_M = 0.175
FREE = ("kappa_induced", "c_profile", "flat_plate_area_m2")
CRUISE, TAKEOFF, LANDING = PHASES.index("cruise"), PHASES.index("takeoff"), PHASES.index("landing")

#: ``speed`` choices: ``auto`` is ``air`` where every flight has an airspeed, else ``ground``.
SPEED_CHOICES = ("auto", "air", "ground")
#: The name a fit's ``speed_source`` records for each speed.
SPEED_SOURCES = {"air": "airspeed", "ground": "ground speed"}
#: Smallest airspeed (m/s) the turn rate is divided by when the lateral thrust is carried over
#: to the airspeed (module docstring).
AIRSPEED_FLOOR_MPS = 0.5


def resolve_speed(flights: list[Flight], speed: str) -> str:
    """``air`` or ``ground``: what ``speed`` (one of :data:`SPEED_CHOICES`) means for these
    flights. ``air`` needs an airspeed in every flight; else a one-line ValueError names those
    without."""
    if speed not in SPEED_CHOICES:
        raise ValueError(f"speed {speed!r}: expected one of {', '.join(SPEED_CHOICES)}")
    if speed == "auto":
        return "air" if flights and all(f.has_airflow for f in flights) else "ground"
    if speed == "air":
        without = [f.flight_id for f in flights if not f.has_airflow]
        if without:
            shown = ", ".join(without[:5])
            if len(without) > 5:
                shown += f" and {len(without) - 5} more"
            raise ValueError(
                f"the airspeed needs the airflow in every flight; flight(s) {shown} have none "
                "(use the ground speed instead)"
            )
    return speed


def recorded_speed(path: str | Path) -> str | None:
    """``air`` or ``ground``: the speed a coefficient file says it was fitted on
    (``speed_source``), None where it does not say (a file of coefficients only). A value other
    than ``airspeed`` or ``ground speed`` is a one-line ValueError naming the file."""
    import json

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read power-model coefficients ({exc})") from None
    if not isinstance(doc, dict) or "speed_source" not in doc:
        return None
    try:
        return speed_of(doc["speed_source"])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def speed_of(source: str) -> str:
    """``air`` or ``ground`` from a recorded ``speed_source`` (``airspeed``/``ground speed``)."""
    for key, name in SPEED_SOURCES.items():
        if source == name:
            return key
    raise ValueError(
        f"speed_source {source!r}: expected one of {', '.join(map(repr, SPEED_SOURCES.values()))}"
    )


@dataclass(frozen=True)
class Bins:
    """Fixed-step bins of one flight used by the fit: inputs of the power model and power."""

    flight_id: str
    speed: np.ndarray  # the speed the model is given: ground speed or airspeed (speed_source)
    accel: np.ndarray
    turn_rate: np.ndarray
    mass: np.ndarray
    power: np.ndarray
    cruise: np.ndarray  # bool: cruise bin (hover bins are the rest)
    dt: float
    ground_speed: np.ndarray | None = None  # horizontal ground speed of each bin
    airspeed: np.ndarray | None = None  # airspeed of each bin, where the flight has one
    speed_source: str = "ground"  # "ground" | "air"


def flight_bins(
    flight: Flight, vehicle_mass: float, dt: float = 1.0, hover: bool = True,
    speed: str = "ground",
) -> Bins:
    """Cruise (and steady-hover) bins of one flight; see the module docstring for the rules.

    ``speed`` (``ground`` or ``air``) is the speed the bins give the model; ``air`` needs the
    flight's airflow. The flight is resampled to ``dt`` within
    :data:`eahrl.telemetry.MAX_RESAMPLED_STEPS` steps; beyond that it is refused with one line
    (:func:`eahrl.telemetry.resampled_steps`).
    """
    if flight.signal_kind != "power":
        raise ValueError(
            f"flight {flight.flight_id}: calibration needs power (W), not {flight.unit}"
        )
    if speed not in SPEED_SOURCES:
        raise ValueError(f"speed {speed!r}: expected ground or air")
    if speed == "air" and not flight.has_airflow:
        raise ValueError(f"flight {flight.flight_id}: no airflow, so no airspeed to fit on")
    r = resample(flight, dt)
    ground = r.speed
    accel = np.gradient(ground, r.time)
    heading = np.unwrap(np.arctan2(r.velocity[:, 1], r.velocity[:, 0]))
    # Heading is meaningless when nearly stopped; no turn thrust there.
    turn = np.where(ground > 1.0, np.gradient(heading, r.time), 0.0)
    cruise = r.phase == CRUISE
    if not np.any(r.phase):  # no phase information: treat all as cruise
        cruise = np.ones(len(r), bool)
    keep = cruise.copy()
    if hover:
        keep |= hover_mask(r)
    air = r.airflow_speed
    model_speed = ground
    if speed == "air":
        model_speed = air
        # the lateral thrust m v_ground r kept with the airspeed as the model's speed
        turn = turn * ground / np.maximum(air, AIRSPEED_FLOOR_MPS)
    return Bins(
        flight_id=flight.flight_id,
        speed=model_speed[keep],
        accel=accel[keep],
        turn_rate=turn[keep],
        mass=vehicle_mass + r.payload_kg[keep],
        power=r.signal[keep],
        cruise=cruise[keep],
        dt=dt,
        ground_speed=ground[keep],
        airspeed=None if air is None else air[keep],
        speed_source=speed,
    )


def ground_avionics(flights: list[Flight]) -> float | None:
    """Median power after touch-down with motors stopped, or None if no log has such samples."""
    vals = [
        f.signal[(f.phase == LANDING) & (f.position[:, 2] < 0.5) & (f.signal < 60.0)]
        for f in flights
        if f.signal_kind == "power"
    ]
    vals = np.concatenate(vals) if vals else np.zeros(0)
    return float(np.median(vals)) if vals.size >= 5 else None


def _with(base: PowerParams, theta) -> PowerParams:
    return base.replace(**{k: jnp.exp(theta[i]) for i, k in enumerate(FREE)})


def _stack(bins: list[Bins], cruise_only: bool = False) -> tuple[np.ndarray, ...]:
    cols = [
        np.concatenate([getattr(b, k) for b in bins])
        for k in ("speed", "accel", "turn_rate", "mass", "power")
    ]
    if cruise_only:
        mask = np.concatenate([b.cruise for b in bins])
        cols = [c[mask] for c in cols]
    return tuple(cols)


def predict(params: PowerParams, b: Bins, cruise_only: bool = True) -> np.ndarray:
    """Modelled power (W) of each bin."""
    m = b.cruise if cruise_only else np.ones_like(b.cruise)
    return np.asarray(
        electrical_power(params, b.speed[m], b.mass[m], b.accel[m], b.turn_rate[m]), np.float64
    )


@dataclass(frozen=True)
class Fit:
    params: PowerParams
    stderr: dict[str, float]  # Gauss-Newton, assumes independent bins
    rmse_w: float
    n_bins: int


def fit(bins: list[Bins], base: PowerParams) -> Fit:
    """Least-squares fit of the free coefficients (see module docstring) to the bins."""
    speed, accel, turn, mass, power = (jnp.asarray(c, jnp.float32) for c in _stack(bins))

    def model(theta):
        return electrical_power(_with(base, theta), speed, mass, accel, turn)

    resid = jax.jit(lambda th: model(th) - power)
    jac = jax.jit(jax.jacfwd(model))
    x0 = np.log([base.kappa_induced, base.c_profile, base.flat_plate_area_m2])
    sol = least_squares(
        lambda th: np.asarray(resid(jnp.asarray(th, jnp.float32)), np.float64),
        x0,
        jac=lambda th: np.asarray(jac(jnp.asarray(th, jnp.float32)), np.float64),
        bounds=(np.log([0.3, 1e-3, 1e-4]), np.log([3.0, 5.0, 2.0])),
        x_scale="jac",
    )
    n, k = sol.fun.size, sol.x.size
    sigma2 = float(sol.fun @ sol.fun) / max(n - k, 1)
    try:
        cov = sigma2 * np.linalg.inv(sol.jac.T @ sol.jac)
        se_log = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        se_log = np.full(k, np.nan)
    values = np.exp(sol.x)
    params = _with(base, sol.x)
    params = params.replace(**{key: float(v) for key, v in zip(FREE, values, strict=True)})
    stderr = {key: float(v * s) for key, v, s in zip(FREE, values, se_log, strict=True)}
    return Fit(params, stderr, float(np.sqrt(np.mean(sol.fun**2))), n)


def check_airframe(vehicle_mass: float, rotor_radius: float) -> None:
    """Raise a one-line ValueError unless the logged vehicle's mass (kg) and rotor radius (m)
    are finite and positive."""
    for name, value in (("vehicle mass", vehicle_mass), ("rotor radius", rotor_radius)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number above 0, got {value:g}")


def _base(vehicle_mass: float, rotor_radius: float, avionics: float | None) -> PowerParams:
    base = PowerParams(airframe_mass_kg=vehicle_mass, rotor_radius_m=rotor_radius)
    if avionics is not None:
        base = base.replace(avionics_w=max(0.0, avionics))
    return base


def calibrate(
    flights: list[Flight],
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    rotor_radius: float = M100_ROTOR_RADIUS_M,
    dt: float = 1.0,
    hover: bool = True,
    speed: str = "auto",
) -> dict:
    """Fit on all flights; return coefficients, the speed they were fitted on
    (``speed_source``), their uncertainty and diagnostics (JSON-able).

    ``speed``: one of :data:`SPEED_CHOICES` (:func:`resolve_speed`). Every flight is resampled
    to ``dt`` within :data:`eahrl.telemetry.MAX_RESAMPLED_STEPS` steps, checked for all of
    them before any work (:func:`eahrl.telemetry.schema.check_resampling`).
    """
    if len(flights) < 2:
        raise ValueError("calibration needs at least two flights (the uncertainty is a jackknife)")
    speed, bins, avionics = _prepared(flights, vehicle_mass, rotor_radius, dt, hover, speed)
    base = _base(vehicle_mass, rotor_radius, avionics)
    full = fit(bins, base)
    loo = [fit(bins[:i] + bins[i + 1 :], base).params for i in range(len(bins))]
    n = len(loo)
    jack = {}
    for key in FREE:
        vals = np.array([getattr(p, key) for p in loo])
        jack[key] = float(np.sqrt((n - 1) / n * np.sum((vals - vals.mean()) ** 2)))
    return {
        "coefficients": full.params.to_dict(),
        "speed_source": SPEED_SOURCES[speed],
        "uncertainty": {
            "method": "jackknife over flights (std); gauss_newton_stderr assumes independent bins",
            "jackknife_std": jack,
            "gauss_newton_stderr": full.stderr,
            "fit_rmse_w": full.rmse_w,
            "n_bins": full.n_bins,
            "n_flights": len(flights),
            "avionics_from_ground_w": avionics,
        },
    }


def fit_params(
    flights: list[Flight],
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    rotor_radius: float = M100_ROTOR_RADIUS_M,
    dt: float = 1.0,
    hover: bool = True,
    speed: str = "auto",
) -> PowerParams:
    """The coefficients :func:`calibrate` fits, without its jackknife (for figures)."""
    _, bins, avionics = _prepared(flights, vehicle_mass, rotor_radius, dt, hover, speed)
    return fit(bins, _base(vehicle_mass, rotor_radius, avionics)).params


def _prepared(flights, vehicle_mass, rotor_radius, dt, hover, speed):
    """(the speed resolved, every flight's bins, the avionics draw on the ground), after the
    airframe and the resampling are checked for every flight before any work."""
    check_airframe(vehicle_mass, rotor_radius)
    speed = resolve_speed(flights, speed)
    check_resampling(flights, dt)
    bins = [flight_bins(f, vehicle_mass, dt, hover, speed) for f in flights]
    return speed, bins, ground_avionics(flights)


def evaluate(
    flights: list[Flight],
    params: PowerParams | None = None,
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    rotor_radius: float = M100_ROTOR_RADIUS_M,
    dt: float = 1.0,
    hover: bool = True,
    speed: str = "auto",
) -> dict:
    """Measured against predicted cruise energy and mean power per flight.

    With ``params`` None each flight is predicted by a model fitted on the other flights
    (leave-one-flight-out cross-validation); otherwise ``params`` predicts every flight. The
    prediction is given the flight's own speed (``speed``: :func:`resolve_speed`; coefficients
    fitted on the airspeed are meant to be given the airspeed), acceleration, turn rate and
    payload per bin. Resampling is bounded as in :func:`calibrate`.
    """
    check_airframe(vehicle_mass, rotor_radius)
    speed = resolve_speed(flights, speed)
    check_resampling(flights, dt)
    bins = [flight_bins(f, vehicle_mass, dt, hover, speed) for f in flights]
    if params is None and len(flights) < 2:
        raise ValueError("leave-one-flight-out evaluation needs at least two flights")
    avionics = ground_avionics(flights)
    rows = []
    for i, b in enumerate(bins):
        if not np.any(b.cruise):
            continue
        if params is None:
            others = [f for j, f in enumerate(flights) if j != i]
            base = _base(
                vehicle_mass, rotor_radius, ground_avionics(others) if others else avionics
            )
            p = fit(bins[:i] + bins[i + 1 :], base).params
        else:
            p = params
        pred = predict(p, b)
        meas = b.power[b.cruise]
        e_meas, e_pred = float(meas.sum() * dt), float(pred.sum() * dt)
        rows.append(
            {
                "flight": b.flight_id,
                "payload_kg": float(np.median(b.mass[b.cruise]) - vehicle_mass),
                "mean_speed_mps": float(b.speed[b.cruise].mean()),
                "mean_ground_speed_mps": float(b.ground_speed[b.cruise].mean()),
                "mean_airspeed_mps": (
                    None if b.airspeed is None else float(b.airspeed[b.cruise].mean())
                ),
                "cruise_s": float(b.cruise.sum() * dt),
                "measured_energy_kj": e_meas / 1e3,
                "predicted_energy_kj": e_pred / 1e3,
                "measured_mean_power_w": float(meas.mean()),
                "predicted_mean_power_w": float(pred.mean()),
                "rel_error": (e_pred - e_meas) / e_meas,
                "bin_rmse_w": float(np.sqrt(np.mean((pred - meas) ** 2))),
            }
        )
    if not rows:
        raise ValueError("no cruise samples in these flights")
    errs = np.array([abs(r["rel_error"]) for r in rows])
    return {
        "mode": "leave-one-flight-out" if params is None else "fixed parameters",
        "speed_source": SPEED_SOURCES[speed],
        "flights": rows,
        "mean_abs_rel_error": float(errs.mean()),
        "max_abs_rel_error": float(errs.max()),
        "cruise_power_rmse_w": float(
            np.sqrt(
                sum(r["bin_rmse_w"] ** 2 * r["cruise_s"] for r in rows)
                / sum(r["cruise_s"] for r in rows)
            )
        ),
    }


def compare(
    flights: list[Flight],
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    rotor_radius: float = M100_ROTOR_RADIUS_M,
    dt: float = 1.0,
    hover: bool = True,
) -> dict:
    """Both fits on the same flights, each under leave-one-flight-out (:func:`evaluate` with
    ``speed`` ``air`` and ``ground``), side by side: per flight, the held-out cruise-power
    RMSE of the 1 s bins (the flight's cruise segment) and the cruise-energy error; overall,
    the pooled cruise-power RMSE and the mean and largest absolute energy error. Every flight
    must have the airflow (one line otherwise)."""
    resolve_speed(flights, "air")
    fits = {
        SPEED_SOURCES[s]: evaluate(flights, None, vehicle_mass, rotor_radius, dt, hover, s)
        for s in ("air", "ground")
    }
    air, ground = fits["airspeed"], fits["ground speed"]
    per_flight = []
    for a, g in zip(air["flights"], ground["flights"], strict=True):
        per_flight.append(
            {
                "flight": a["flight"],
                "payload_kg": a["payload_kg"],
                "mean_ground_speed_mps": a["mean_ground_speed_mps"],
                "mean_airspeed_mps": a["mean_airspeed_mps"],
                "cruise_s": a["cruise_s"],
                "power_rmse_w": {"airspeed": a["bin_rmse_w"], "ground speed": g["bin_rmse_w"]},
                "energy_rel_error": {"airspeed": a["rel_error"], "ground speed": g["rel_error"]},
            }
        )
    keys = ("cruise_power_rmse_w", "mean_abs_rel_error", "max_abs_rel_error")
    return {
        "mode": "leave-one-flight-out, both fits",
        "flights": per_flight,
        "summary": {name: {k: fit_[k] for k in keys} for name, fit_ in fits.items()},
        "fits": fits,
    }


def scale_to_airframe(
    params: PowerParams, mass_kg: float | None = None, rotor_radius_m: float | None = None
) -> PowerParams:
    """Carry fitted coefficients to another airframe by the rule in the module docstring.

    Defaults are the simulator's airframe (``PowerParams()``: paper Table 3).
    """
    sim = PowerParams()
    mass = sim.airframe_mass_kg if mass_kg is None else mass_kg
    radius = sim.rotor_radius_m if rotor_radius_m is None else rotor_radius_m
    length = radius / params.rotor_radius_m
    return sim.replace(
        airframe_mass_kg=mass,
        rotor_radius_m=radius,
        kappa_induced=float(params.kappa_induced),
        efficiency=float(params.efficiency),
        c_profile=float(params.c_profile / length),
        flat_plate_area_m2=float(params.flat_plate_area_m2 * length**2),
        avionics_w=float(params.avionics_w * mass / params.airframe_mass_kg),
    )


def scaled_document(calibration: dict, command: str) -> dict:
    """The simulator's parameter file: scaled coefficients, scaled uncertainty, provenance."""
    fitted = PowerParams.from_dict(calibration["coefficients"])
    scaled = scale_to_airframe(fitted)
    length = scaled.rotor_radius_m / fitted.rotor_radius_m
    factor = {"kappa_induced": 1.0, "c_profile": 1 / length, "flat_plate_area_m2": length**2}
    unc = calibration["uncertainty"]
    return {
        "coefficients": scaled.to_dict(),
        "speed_source": calibration["speed_source"],
        "uncertainty": {
            "jackknife_std": {k: v * factor[k] for k, v in unc["jackknife_std"].items()},
            "note": "fitted on real flights, then scaled to this airframe; see "
            "eahrl.energy.calibration (module docstring) for the scaling rule",
        },
        "fitted_on": {
            "coefficients": fitted.to_dict(),
            "fit_rmse_w": unc["fit_rmse_w"],
            "n_flights": unc["n_flights"],
        },
        "command": command,
    }


def write_json(doc: dict, path: str | Path) -> None:
    """Write JSON atomically (see :mod:`eahrl.io`)."""
    eahrl_io.write_json(path, doc)


def _power_panel(ax, bins: list[Bins], params: PowerParams, vehicle_mass: float, x: str) -> None:
    """Measured bins (and flight means) against level-flight model power, by ``x`` (``speed``,
    ``ground_speed`` or ``airspeed`` of the bins), one colour per payload."""
    import matplotlib.pyplot as plt

    payloads = sorted({round(float(np.median(b.mass - vehicle_mass)), 3) for b in bins})
    colours = dict(zip(payloads, plt.cm.viridis(np.linspace(0, 0.85, len(payloads))), strict=True))
    vmax = max(float(np.percentile(getattr(b, x), 99)) for b in bins) + 1
    v = np.linspace(0, vmax, 100)
    for b in bins:
        pl = round(float(np.median(b.mass - vehicle_mass)), 3)
        speed = getattr(b, x)
        ax.scatter(speed, b.power, s=4, alpha=0.25, color=colours[pl])
        ax.scatter(speed.mean(), b.power.mean(), s=80, marker="D", edgecolor="k", color=colours[pl])
        ax.annotate(
            b.flight_id,
            (speed.mean(), b.power.mean()),
            xytext=(5, 5),
            textcoords="offset points",
            fontsize=8,
        )
    for pl in payloads:
        ax.plot(
            v,
            np.asarray(electrical_power(params, v, vehicle_mass + pl)),
            color=colours[pl],
            lw=2,
            label=f"model, payload {pl * 1e3:.0f} g",
        )
    ax.set_ylabel("electrical power (W)")
    ax.legend(fontsize=8)
    lo = min(float(np.percentile(b.power, 1)) for b in bins)
    hi = max(float(np.percentile(b.power, 99)) for b in bins)
    ax.set_ylim(lo - 20, hi + 20)


def _save(fig, path: str | Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with eahrl_io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)


def plot_power(
    flights: list[Flight],
    params: PowerParams,
    path: str | Path,
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    dt: float = 1.0,
    speed: str = "ground",
) -> None:
    """Measured (1 s bins and per-flight means) against modelled level-flight power, by the
    speed the model was fitted on (``ground`` or ``air``), one colour per payload."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = [flight_bins(f, vehicle_mass, dt, hover=False, speed=speed) for f in flights]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    _power_panel(ax, bins, params, vehicle_mass, "speed")
    ax.set_xlabel(f"{SPEED_SOURCES[speed]} (m/s)")
    ax.set_title("Measured (1 s bins, flight means ◆) vs modelled level-flight power")
    _save(fig, path)


def plot_power_comparison(
    flights: list[Flight],
    ground_params: PowerParams,
    air_params: PowerParams,
    path: str | Path,
    vehicle_mass: float = M100_VEHICLE_MASS_KG,
    dt: float = 1.0,
) -> None:
    """Two panels on the same cruise bins: power against ground speed with the ground-speed
    fit, and against airspeed with the airspeed fit (every flight needs the airflow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = [flight_bins(f, vehicle_mass, dt, hover=False, speed="air") for f in flights]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, params, x, name in (
        (axes[0], ground_params, "ground_speed", "ground speed"),
        (axes[1], air_params, "airspeed", "airspeed"),
    ):
        _power_panel(ax, bins, params, vehicle_mass, x)
        ax.set_xlabel(f"{name} (m/s)")
        ax.set_title(f"against {name}, model fitted on {name}", fontsize=10)
    fig.suptitle("Measured (1 s cruise bins, flight means ◆) vs modelled level-flight power")
    _save(fig, path)
