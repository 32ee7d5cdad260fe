"""The `eahrl` command line. Each command group lives in its own module of this package."""

from __future__ import annotations

import typer

from eahrl.cli import battery, energy, reproduce, sim_commands, train

app = typer.Typer(
    name="eahrl",
    help="Energy-aware hierarchical RL for search-and-rescue delivery drones.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
sim_commands.register(app)
train.register(app)
reproduce.register(app)
app.add_typer(energy.app, name="energy", help="Calibrate and check the power model on flight logs.")
app.add_typer(battery.app, name="battery", help="Fit and evaluate the Bi-LSTM battery predictor.")


def main() -> None:
    app()
