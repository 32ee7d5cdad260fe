"""`eahrl energy ...` commands: calibrate the power model on flight logs, check it, and report
the wind the flights flew in."""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from eahrl.cli.common import UserError, echo_json
from eahrl.cli.paths import FIGURE_FORMATS, check_distinct, check_figure, check_writable

app = typer.Typer(no_args_is_help=True)

DataOpt = Annotated[
    Path,
    typer.Option(
        "--data", help="Directory (or CSV or PX4 .ulg file) of flight logs.", show_default=False
    ),
]
FormatOpt = Annotated[
    str | None,
    typer.Option(
        "--format",
        help="m100 | crazyflie | csv | sim | ulog (PX4 logs) (default: guessed from the file "
        "names).",
    ),
]
ColumnsOpt = Annotated[
    str | None,
    typer.Option(
        "--columns",
        help="For --format csv: field=column[:unit],... e.g. "
        "'time=t:ms,x=px,y=py,payload=pl:g,power=P,flight=id'. Fields: time, x, y, z, lat, "
        "lon, vx, vy, vz, payload, power | voltage | soc | voltage and current (power = V x I), "
        "flight, phase. For --format ulog: payload=MASS[:kg|g], the payload of every flight "
        "(default 0).",
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON only.")]
MassOpt = Annotated[
    float,
    typer.Option(
        "--vehicle-mass", help="Mass of the logged vehicle without payload (kg, finite, > 0)."
    ),
]
RadiusOpt = Annotated[
    float,
    typer.Option("--rotor-radius", help="Rotor radius of the logged vehicle (m, finite, > 0)."),
]
SpeedOpt = Annotated[
    str,
    typer.Option(
        "--speed",
        help="Speed the model is fitted on: air (the logged airflow's speed), ground, or auto "
        "(air where every flight has the airflow, else ground).",
    ),
]


def fail(message: str) -> None:
    """One line on stderr, exit status 2: the shape of every input error of these commands."""
    typer.echo(f"error: {message.splitlines()[0] if message else 'bad input'}", err=True)
    raise typer.Exit(2)


def require(
    option: str,
    value: float,
    *,
    above: float | None = None,
    at_least: float | None = None,
    at_most: float | None = None,
    below: float | None = None,
) -> None:
    """Fail (one line naming ``option``) unless ``value`` is finite and within the bounds."""
    ok = math.isfinite(value)
    ok = ok and (above is None or value > above) and (at_least is None or value >= at_least)
    ok = ok and (at_most is None or value <= at_most) and (below is None or value < below)
    if ok:
        return
    bounds = [
        f"{word} {bound:g}"
        for word, bound in (
            ("above", above),
            ("at least", at_least),
            ("at most", at_most),
            ("below", below),
        )
        if bound is not None
    ]
    kind = "a whole number" if isinstance(value, int) else "a finite number"
    shown = str(value) if isinstance(value, int) else f"{value:g}"
    fail(f"{option} {shown}: must be {kind} {' and '.join(bounds)}")


FIGURE_OPTIONS = ("--plot", "--cv-plot")
"""The output options that are figures: their extension must name a format matplotlib saves."""
PLOT_HELP = f"({', '.join('.' + f for f in FIGURE_FORMATS[:3])}, ...; none: png)"


def check_outputs(files: dict[str, Path | None]) -> None:
    """Before any work: every output file (option -> path, None: not written) can be written,
    figures (:data:`FIGURE_OPTIONS`) in a format they can be saved in, and no two are the same
    file (:mod:`eahrl.cli.paths`); else one error line."""
    try:
        for option, path in files.items():
            if path is not None:
                (check_figure if option in FIGURE_OPTIONS else check_writable)(path, option)
        check_distinct(files)
    except UserError as exc:
        fail(str(exc))


def check_airframe(vehicle_mass: float, rotor_radius: float) -> None:
    require("--vehicle-mass", vehicle_mass, above=0)
    require("--rotor-radius", rotor_radius, above=0)


def check_speed(speed: str) -> None:
    from eahrl.energy.calibration import SPEED_CHOICES

    if speed not in SPEED_CHOICES:
        fail(f"--speed {speed!r}: must be one of {', '.join(SPEED_CHOICES)}")


def command_line() -> str:
    """The command as typed, for provenance in written files."""
    return shlex.join(["eahrl", *sys.argv[1:]])


def load_flights(data: Path, fmt: str | None, columns: str | None):
    """Load and validate telemetry, turning any input problem into one error line."""
    from eahrl.telemetry import TelemetryError, detect_format, load

    fmt = fmt or detect_format(data)
    try:
        return load(data, fmt, columns), fmt
    except TelemetryError as exc:
        fail(str(exc))


@app.command()
def calibrate(
    data: DataOpt,
    out: Annotated[
        Path, typer.Option("--out", help="Where to write the fitted coefficients (JSON).")
    ],
    scaled_out: Annotated[
        Path | None,
        typer.Option(
            "--scaled-out",
            help="Also write the coefficients scaled to the simulated airframe (1.2726 kg, "
            "0.127 m rotors) here, in the simulator's parameter-file format.",
        ),
    ] = None,
    fmt: FormatOpt = None,
    columns: ColumnsOpt = None,
    vehicle_mass: MassOpt = 3.71,
    rotor_radius: RadiusOpt = 0.175,
    hover: Annotated[
        bool, typer.Option(help="Add steady-hover bins from take-off/landing.")
    ] = True,
    plot: Annotated[
        Path | None, typer.Option(
            "--plot",
            help=f"Write the power-vs-speed figure here {PLOT_HELP}; fitted on the airspeed, "
            "it has a second panel: power against ground speed with the ground-speed fit.",
        )
    ] = None,
    speed: SpeedOpt = "auto",
    as_json: JsonOpt = False,
) -> None:
    """Fit the physical power model to the cruise segments of real flights (M100 by default).

    Writes the fitted coefficients with their uncertainty (jackknife over flights) and the
    speed they were fitted on (speed_source) to --out.
    """
    from eahrl.energy import calibration as cal
    from eahrl.energy.power_model import PowerParams

    check_airframe(vehicle_mass, rotor_radius)
    check_speed(speed)
    check_outputs({"--out": out, "--scaled-out": scaled_out, "--plot": plot})
    flights, _ = load_flights(data, fmt, columns)
    try:
        result = cal.calibrate(flights, vehicle_mass, rotor_radius, hover=hover, speed=speed)
        fitted = PowerParams.from_dict(result["coefficients"])
        ground = (
            cal.fit_params(flights, vehicle_mass, rotor_radius, hover=hover, speed="ground")
            if plot is not None and result["speed_source"] == "airspeed"
            else None
        )
    except ValueError as exc:
        fail(str(exc))
    result["command"] = command_line()
    cal.write_json(result, out)
    if scaled_out is not None:
        cal.write_json(cal.scaled_document(result, command_line()), scaled_out)
    if plot is not None:
        if ground is not None:
            cal.plot_power_comparison(flights, ground, fitted, plot, vehicle_mass)
        else:
            cal.plot_power(flights, fitted, plot, vehicle_mass)
    if as_json:
        echo_json(result)
        return
    unc = result["uncertainty"]
    typer.echo(
        f"fitted on the {result['speed_source']}: {unc['n_bins']} bins from "
        f"{unc['n_flights']} flights, rmse {unc['fit_rmse_w']:.1f} W"
    )
    for key, std in unc["jackknife_std"].items():
        typer.echo(f"  {key:20s} {result['coefficients'][key]:.4g}  ± {std:.2g} (jackknife)")
    typer.echo(f"  avionics_w           {result['coefficients']['avionics_w']:.4g}")
    typer.echo(
        f"wrote {out}"
        + (f" and {scaled_out}" if scaled_out else "")
        + (f", figure {plot}" if plot else "")
    )


OutOpt = Annotated[
    Path | None, typer.Option("--out", help="Also write the JSON report to this file.")
]


@app.command()
def evaluate(
    data: DataOpt,
    params: Annotated[
        Path | None,
        typer.Option(
            "--params",
            help="Coefficients fitted for the logged vehicle (JSON). Without it: "
            "leave-one-flight-out cross-validation (each flight predicted by a fit on the others).",
        ),
    ] = None,
    fmt: FormatOpt = None,
    columns: ColumnsOpt = None,
    vehicle_mass: MassOpt = 3.71,
    rotor_radius: RadiusOpt = 0.175,
    hover: Annotated[bool, typer.Option(help="Add steady-hover bins when fitting.")] = True,
    plot: Annotated[
        Path | None, typer.Option(
            "--plot", help=f"Write the power-vs-speed figure here {PLOT_HELP}."
        )
    ] = None,
    speed: Annotated[
        str,
        typer.Option(
            "--speed",
            help="air, ground, or auto: with --params, the speed the file was fitted on; "
            "without, both fits side by side where every flight has the airflow, else ground.",
        ),
    ] = "auto",
    out: OutOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Measured against predicted cruise energy and mean power per flight, and the mean
    absolute relative error of cruise energy over flights. Where every flight has the airflow
    (and --speed is auto), the airspeed and ground-speed fits side by side, each under
    leave-one-flight-out."""
    from eahrl.energy import calibration as cal
    from eahrl.energy.power_model import PowerParams

    check_airframe(vehicle_mass, rotor_radius)
    check_speed(speed)
    check_outputs({"--plot": plot, "--out": out})
    flights, _ = load_flights(data, fmt, columns)
    both = False
    try:
        p = PowerParams.load(params) if params is not None else None
        if p is not None and speed == "auto":
            speed = cal.recorded_speed(params) or "auto"
        both = p is None and speed == "auto" and cal.resolve_speed(flights, "auto") == "air"
        if both:
            result = cal.compare(flights, vehicle_mass, rotor_radius, hover=hover)
        else:
            result = cal.evaluate(flights, p, vehicle_mass, rotor_radius, hover=hover, speed=speed)
        if plot is not None:
            fits = {
                s: p or cal.fit_params(flights, vehicle_mass, rotor_radius, hover=hover, speed=s)
                for s in (("ground", "air") if both else (cal.speed_of(result["speed_source"]),))
            }
    except ValueError as exc:
        fail(str(exc))
    result["command"] = command_line()
    if plot is not None:
        if both:
            cal.plot_power_comparison(flights, fits["ground"], fits["air"], plot, vehicle_mass)
        else:
            [(s, fitted)] = fits.items()
            cal.plot_power(flights, fitted, plot, vehicle_mass, speed=s)
    if out is not None:
        cal.write_json(result, out)
    if as_json:
        echo_json(result)
        return
    if both:
        print_comparison(result)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"cruise energy, {result['mode']}, fitted on {result['speed_source']}")
    for col in (
        "flight",
        "payload g",
        "speed m/s",
        "E meas kJ",
        "E pred kJ",
        "P meas W",
        "P pred W",
        "error",
    ):
        table.add_column(col, justify="right")
    for r in result["flights"]:
        table.add_row(
            r["flight"],
            f"{r['payload_kg'] * 1e3:.0f}",
            f"{r['mean_speed_mps']:.2f}",
            f"{r['measured_energy_kj']:.2f}",
            f"{r['predicted_energy_kj']:.2f}",
            f"{r['measured_mean_power_w']:.1f}",
            f"{r['predicted_mean_power_w']:.1f}",
            f"{100 * r['rel_error']:+.2f}%",
        )
    Console().print(table)
    typer.echo(
        f"mean_abs_rel_error {100 * result['mean_abs_rel_error']:.2f}%  "
        f"(max {100 * result['max_abs_rel_error']:.2f}%), cruise power rmse "
        f"{result['cruise_power_rmse_w']:.1f} W"
    )


def print_comparison(result: dict) -> None:
    """The two fits side by side (:func:`eahrl.energy.calibration.compare`), as text."""
    from rich.console import Console
    from rich.table import Table

    air, ground = "airspeed", "ground speed"
    table = Table(title="cruise, leave-one-flight-out: airspeed fit | ground-speed fit")
    for col in (
        "flight",
        "payload g",
        "ground m/s",
        "air m/s",
        "P rmse W air",
        "P rmse W ground",
        "E error air",
        "E error ground",
    ):
        table.add_column(col, justify="right")
    for r in result["flights"]:
        table.add_row(
            r["flight"],
            f"{r['payload_kg'] * 1e3:.0f}",
            f"{r['mean_ground_speed_mps']:.2f}",
            f"{r['mean_airspeed_mps']:.2f}",
            f"{r['power_rmse_w'][air]:.1f}",
            f"{r['power_rmse_w'][ground]:.1f}",
            f"{100 * r['energy_rel_error'][air]:+.2f}%",
            f"{100 * r['energy_rel_error'][ground]:+.2f}%",
        )
    Console().print(table)
    for name, summary in result["summary"].items():
        typer.echo(
            f"{name:12s}: cruise power rmse {summary['cruise_power_rmse_w']:.1f} W, "
            f"mean_abs_rel_error {100 * summary['mean_abs_rel_error']:.2f}% "
            f"(max {100 * summary['max_abs_rel_error']:.2f}%)"
        )


@app.command()
def wind(
    data: DataOpt,
    fmt: FormatOpt = None,
    columns: ColumnsOpt = None,
    out: OutOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """The wind each flight flew in, from its airflow and ground velocity: over the cruise, the
    mean wind (speed, the direction it comes from) and the mean, std and 95th percentile of
    the 1 s wind speed; over the steady hover of take-off and landing, the airflow itself."""
    from eahrl.telemetry import TelemetryError
    from eahrl.telemetry.airflow import wind_report

    check_outputs({"--out": out})
    flights, _ = load_flights(data, fmt, columns)
    if not any(f.has_airflow for f in flights):
        fail(f"{data}: no flight has the airflow (an anemometer's speed and angle)")
    try:
        result = wind_report(flights)
    except TelemetryError as exc:
        fail(str(exc))
    result["command"] = command_line()
    if out is not None:
        from eahrl import io as eahrl_io

        eahrl_io.write_json(out, result)
    if as_json:
        echo_json(result)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="wind: cruise (ground velocity less airspeed) | steady hover (airflow)")
    for col in (
        "flight",
        "cruise mean m/s",
        "from deg",
        "speed mean m/s",
        "std m/s",
        "p95 m/s",
        "hover mean m/s",
        "from deg",
        "note",
    ):
        table.add_column(col, justify="right")
    for r in result["flights"]:
        c, h = r["cruise"], r["hover"]
        table.add_row(
            r["flight"],
            *(
                (f"{c['mean_vector_speed_mps']:.2f}", f"{c['from_deg']:.0f}",
                 f"{c['mean_speed_mps']:.2f}", f"{c['std_speed_mps']:.2f}",
                 f"{c['p95_speed_mps']:.2f}")
                if c else ("-",) * 5
            ),
            *((f"{h['mean_vector_speed_mps']:.2f}", f"{h['from_deg']:.0f}") if h else ("-",) * 2),
            r["note"],
        )
    Console().print(table)
