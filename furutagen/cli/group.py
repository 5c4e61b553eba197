"""The click group every command registers on."""
from __future__ import annotations

import click

from furutagen.core import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="furutagen")
def main():
    """furutagen: the rotary inverted (Furuta) pendulum, from Euler-Lagrange to generated C.

    Conventions: q = (theta0, theta1), theta1 = 0 upright, theta1 = pi hanging;
    state x = (theta0, theta1, dtheta0, dtheta1); input u in the actuator's unit (N m
    for a torque source, V for a DC motor), tau the actuator's torque on the arm, N m.
    """
