"""Drawings that explain the model: the pendulum, its coordinates and their senses.

Matplotlib only; the geometry is that of the paper's eqs. (11)-(13), as in
`furutagen.output.plots.pendulum_points`. Like the other multi-panel figures, a drawing takes
its axes (or None for a new figure) and returns the figure.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from furutagen.output.plots import pendulum_points

#: Colours of the drawing's bodies (the documentation's screenshot test looks for them).
ARM_COLOUR = "tab:blue"
PENDULUM_COLOUR = "tab:red"


def _arc(ax, centre, start, angle, radius, colour, label, label_radius):
    """An arrowed arc on 2-D axes from the direction ``start`` (rad, from +x) through ``angle``."""
    s = start + np.linspace(0.0, angle, 48)
    x, y = centre[0] + radius * np.cos(s), centre[1] + radius * np.sin(s)
    ax.plot(x[:-1], y[:-1], color=colour, lw=1.5)
    ax.annotate("", xy=(x[-1], y[-1]), xytext=(x[-5], y[-5]),
                arrowprops=dict(arrowstyle="-|>", color=colour, lw=1.5, mutation_scale=14))
    mid = start + angle / 2
    ax.text(centre[0] + label_radius * np.cos(mid), centre[1] + label_radius * np.sin(mid), label,
            color=colour, fontsize=14, ha="center", va="center")


def conventions_figure(axes=None, theta0=0.7, theta1=0.6, L0=0.201, L1=0.30997):
    """The Furuta pendulum and its angles: arm, pendulum, ``theta0`` and ``theta1`` with their senses.

    Two true views of the pose ``q = (theta0, theta1)`` (paper eqs. 11-13):

    - from above, looking down the motor axis z: the arm turns by ``theta0`` from the x axis,
      counter-clockwise positive (right-handed about z, which points up);
    - along the arm, from outside towards the motor axis: the pendulum turns about the arm by
      ``theta1`` from the upright, positive towards the direction in which a positive
      ``theta0`` moves the arm's tip. ``theta1 = 0`` is upright, ``theta1 = pi`` hanging.

    Parameters
    ----------
    axes : sequence of two matplotlib.axes.Axes, optional
        (top view, view along the arm); a new figure of two axes when omitted.
    theta0, theta1 : float
        The pose drawn, rad (positive, so that the arrows show the positive senses).
    L0, L1 : float
        Arm length and pendulum length, m (the paper preset's by default).

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn on.
    """
    if axes is None:
        fig = Figure(figsize=(10.0, 5.0), layout="constrained")
        axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.0]})
    top, side = axes
    _, tip3, end3 = pendulum_points((theta0, theta1), L0, L1)      # eqs. (11)-(13), (3,) each
    travel = np.array([-np.sin(theta0), np.cos(theta0), 0.0])      # where a positive theta0 moves the tip
    rod = end3 - tip3
    tip, over = tip3[:2], end3[:2]                                 # seen from above
    lean, height = float(rod @ travel), float(rod[2])              # seen along the arm

    # --- from above -------------------------------------------------------------------------
    ring = np.linspace(0, 2 * np.pi, 181)
    top.plot(L0 * np.cos(ring), L0 * np.sin(ring), color="0.7", lw=0.9, ls=":",
             label="path of the arm's tip")
    top.plot([0, 1.15 * L0], [0, 0], color=ARM_COLOUR, lw=1.0, ls="--",
             label=r"$\theta_0 = 0$ (arm along x)")
    top.plot([0, tip[0]], [0, tip[1]], color=ARM_COLOUR, lw=5, solid_capstyle="round",
             label=f"arm, L0 = {L0:g} m")
    top.plot([tip[0], over[0]], [tip[1], over[1]], color=PENDULUM_COLOUR, lw=4, alpha=0.55,
             solid_capstyle="round", label=r"pendulum (seen from above, $\theta_1 > 0$)")
    top.plot(0, 0, "o", color="0.25", ms=9, label="motor axis z (up, out of the page)")
    top.plot(*tip, "o", color="k", ms=4)
    _arc(top, (0.0, 0.0), 0.0, theta0, 0.45 * L0, ARM_COLOUR, r"$\theta_0$", 0.62 * L0)
    top.set(aspect="equal", xlim=(-1.35 * L0, 1.35 * L0), ylim=(-1.35 * L0, 1.35 * L0),
            xlabel="x [m]", ylabel="y [m]", title="From above: the arm angle")
    top.grid(alpha=0.25)
    top.legend(loc="lower left", fontsize=7.5, framealpha=0.92)

    # --- along the arm: its tip end-on at the origin, s along the tip's direction of travel ----
    side.plot([0, 0], [0, 1.08 * L1], color=PENDULUM_COLOUR, lw=1.0, ls="--",
              label=r"$\theta_1 = 0$: upright")
    side.plot([0, 0], [0, -L1], color="0.5", lw=3, alpha=0.45, solid_capstyle="round",
              label=r"$\theta_1 = \pi$: hanging (rest)")
    side.plot([0, lean], [0, height], color=PENDULUM_COLOUR, lw=5,
              solid_capstyle="round", label=f"pendulum, L1 = {L1:g} m")
    side.plot(0, 0, "o", color=ARM_COLOUR, ms=11, label="arm's tip, end-on (the joint)")
    _arc(side, (0.0, 0.0), np.pi / 2, -theta1, 0.42 * L1, PENDULUM_COLOUR, r"$\theta_1$", 0.56 * L1)
    side.annotate("", xy=(0.3 * L1, -0.06 * L1), xytext=(0.02 * L1, -0.06 * L1),
                  arrowprops=dict(arrowstyle="-|>", color=ARM_COLOUR, lw=1.2))
    side.text(0.32 * L1, -0.06 * L1, r"tip moves with $+\dot\theta_0$", color=ARM_COLOUR,
              fontsize=8, va="center")
    side.set(aspect="equal", xlim=(-0.75 * L1, 0.75 * L1), ylim=(-1.12 * L1, 1.18 * L1),
             xlabel=r"s: along the tip's travel for $+\theta_0$ [m]", ylabel="height z [m]",
             title="Along the arm, towards the motor axis")
    side.grid(alpha=0.25)
    side.legend(loc="lower left", fontsize=7.5, framealpha=0.92)

    fig = top.figure
    fig.suptitle(r"furutagen's conventions: $q = (\theta_0, \theta_1)$, "
                 r"$x = (\theta_0, \theta_1, \dot\theta_0, \dot\theta_1)$, "
                 r"$\theta_1 = 0$ upright, $\theta_1 = \pi$ hanging", fontsize=11)
    return fig
