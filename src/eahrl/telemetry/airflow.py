"""The ambient wind a flight flew in, from its measured airflow and its ground velocity.

An on-board anemometer measures the air flowing past the vehicle: its speed is the airspeed and
its angle the compass direction the air comes from, i.e. the direction of the airspeed vector
(:mod:`eahrl.telemetry.schema`). The ambient wind (the velocity of the air over the ground) is
then the ground velocity less the airspeed vector:

    wind = v_ground - airspeed * (sin angle, cos angle)          (east, north)

The ground velocity is differentiated from the flight's positions (local east/north metres) on
its fixed step: positions are in the earth frame for every source, where a logged velocity need
not be (the M100's ``twist_linear_*`` columns are in the vehicle's body frame; the magnitude,
which is all the power model uses, is the same in either). The wind is reported where it says
something: on the cruise steps, and, separately, while the vehicle holds its horizontal
position in take-off and landing (climbing or descending, above 3 m), where the ground velocity
is about zero and the airflow is the wind itself (no subtraction).

Directions are reported the meteorological way: where the wind comes **from**, in compass
degrees. A gust figure is the 95th percentile (and the standard deviation) of the 1 s wind
speed over the cruise: it holds the measurement's own noise too (a scattered angle reading
looks like a gust), so it is an upper bound on the gusts.
"""

from __future__ import annotations

import numpy as np

from eahrl.telemetry.schema import PHASES, Flight, resample

CRUISE, TAKEOFF, LANDING = PHASES.index("cruise"), PHASES.index("takeoff"), PHASES.index("landing")
#: Steady hover: horizontal ground speed under 0.5 m/s, |climb| under 0.3 m/s, above 3 m.
HOVER_SPEED_MPS, HOVER_CLIMB_MPS, HOVER_ABOVE_M = 0.5, 0.3, 3.0


def cruise_mask(flight: Flight) -> np.ndarray:
    """Cruise samples; every sample where the flight has no phase information."""
    cruise = flight.phase == CRUISE
    return cruise if np.any(flight.phase) else np.ones(len(flight), bool)


def hover_mask(flight: Flight) -> np.ndarray:
    """Steady-hover samples of take-off and landing (thresholds above)."""
    steady = (
        (flight.speed < HOVER_SPEED_MPS)
        & (np.abs(flight.velocity[:, 2]) < HOVER_CLIMB_MPS)
        & (flight.position[:, 2] > HOVER_ABOVE_M)
    )
    return steady & ((flight.phase == TAKEOFF) | (flight.phase == LANDING))


def stationary_mask(flight: Flight) -> np.ndarray:
    """Samples of take-off and landing that hold the horizontal position (horizontal ground
    speed under 0.5 m/s) above 3 m, climbing or not: there the airflow is the wind."""
    still = (flight.speed < HOVER_SPEED_MPS) & (flight.position[:, 2] > HOVER_ABOVE_M)
    return still & ((flight.phase == TAKEOFF) | (flight.phase == LANDING))


def ground_velocity(flight: Flight) -> np.ndarray:
    """(T, 2) east/north ground velocity (m/s) differentiated from the positions."""
    return np.stack([np.gradient(flight.position[:, k], flight.time) for k in (0, 1)], axis=1)


def ambient_wind(flight: Flight) -> np.ndarray | None:
    """(T, 2) east/north wind (m/s): ground velocity less the airspeed vector; None without an
    airflow angle. Meant for a flight on a fixed step (:func:`eahrl.telemetry.resample`)."""
    air = flight.airspeed_vector
    return None if air is None else ground_velocity(flight) - air


def compass_from(vector: np.ndarray) -> float:
    """Compass direction (deg, [0, 360)) a wind vector (east, north) comes from."""
    deg = float(np.degrees(np.arctan2(-vector[0], -vector[1])) % 360.0)
    return 0.0 if deg >= 360.0 else deg  # -1e-17 % 360 rounds to 360


def _summary(vectors: np.ndarray) -> dict:
    speed = np.hypot(vectors[:, 0], vectors[:, 1])
    mean = vectors.mean(axis=0)
    return {
        "steps": int(len(vectors)),
        "mean_vector_speed_mps": float(np.hypot(*mean)),
        "from_deg": compass_from(mean),
        "mean_speed_mps": float(speed.mean()),
        "std_speed_mps": float(speed.std()),
        "p95_speed_mps": float(np.percentile(speed, 95)),
    }


def wind_summary(flight: Flight, dt: float = 1.0) -> dict:
    """The wind one flight saw, on ``dt`` steps: over its cruise (ground velocity less
    airspeed) and while it holds its position in take-off and landing (the airflow itself:
    ``hover``), each with the mean wind vector's
    speed and the direction it comes from, and the mean, standard deviation and 95th
    percentile of the wind speed. A part with no steps, or a flight without an airflow angle,
    has ``None`` there and says why in ``note``."""
    row: dict = {"flight": flight.flight_id, "cruise": None, "hover": None, "note": ""}
    if flight.airflow_speed is None:
        row["note"] = "no airflow"
        return row
    if flight.airflow_angle is None:
        row["note"] = "airflow speed without an angle: the wind's direction is unknown"
        return row
    r = resample(flight, dt)
    wind = ambient_wind(r)
    cruise, hover = cruise_mask(r), stationary_mask(r)
    if np.any(cruise):
        row["cruise"] = _summary(wind[cruise])
        row["cruise"]["mean_airspeed_mps"] = float(r.airflow_speed[cruise].mean())
        row["cruise"]["mean_ground_speed_mps"] = float(r.speed[cruise].mean())
    if np.any(hover):
        row["hover"] = _summary(-r.airspeed_vector[hover])
    missing = [name for name, part in (("cruise", cruise), ("hover", hover)) if not np.any(part)]
    if missing:
        row["note"] = f"no {' or '.join(missing)} steps"
    return row


def wind_report(flights: list[Flight], dt: float = 1.0) -> dict:
    """:func:`wind_summary` of every flight, and how the wind is estimated (JSON-able)."""
    return {
        "method": "cruise: ground velocity (differentiated from positions) less the airspeed "
        f"vector, on {dt:g} s steps; hover: the airflow itself where take-off and landing hold the "
        "horizontal position (horizontal ground speed < 0.5 m/s, above 3 m); from_deg is "
        "the compass direction the mean wind comes from; p95 and std of the per-step wind speed "
        "include the sensor's noise",
        "dt_s": dt,
        "flights": [wind_summary(f, dt) for f in flights],
    }
