"""Figures (matplotlib only, no physics): each function takes ``ax=None`` and returns the figure.

Figures are built on `matplotlib.figure.Figure` directly (no pyplot, no global state), so
they work headless. Every figure has axis labels with units and a legend.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

STATE_LABELS = {
    "theta0": (r"$\theta_0$", "rad", "arm angle"),
    "theta1": (r"$\theta_1$", "rad", "pendulum angle"),
    "dtheta0": (r"$\dot\theta_0$", "rad/s", "arm angular velocity"),
    "dtheta1": (r"$\dot\theta_1$", "rad/s", "pendulum angular velocity"),
}
STATE_INDEX = {"theta0": 0, "theta1": 1, "dtheta0": 2, "dtheta1": 3}


def _axes(ax, figsize=(7, 3.6), projection=None):
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot(1, 1, 1, projection=projection)


def torque(t, tau, ax=None, title="Motor torque (paper Fig. 7)"):
    """Torque profile: t (N,) s, tau (N,) N m."""
    fig, ax = _axes(ax)
    ax.step(t, tau, where="post", color="tab:green", label=r"$\tau$")
    ax.set(xlabel="time t [s]", ylabel=r"torque $\tau$ [N m]", title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def state(t, values, name, label, ax=None, title=None):
    """One state against time: values (N,), ``name`` a key of `STATE_LABELS`."""
    sym, unit, what = STATE_LABELS[name]
    fig, ax = _axes(ax)
    ax.plot(t, values, label=label)
    ax.set(xlabel="time t [s]", ylabel=f"{sym} [{unit}]", title=title or f"{what.capitalize()}")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return fig


def overlay(t, runs, name, ax=None, title=None):
    """Several runs of one state: ``runs`` a list of (label, values (N,))."""
    sym, unit, what = STATE_LABELS[name]
    fig, ax = _axes(ax)
    styles = ["-", "--", ":", "-."]
    for i, (label, values) in enumerate(runs):
        ax.plot(t, values, styles[i % len(styles)], label=label, lw=1.6 if i == 0 else 1.2)
    ax.set(xlabel="time t [s]", ylabel=f"{sym} [{unit}]", title=title or f"{what.capitalize()}: comparison")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return fig


def errors(t, diffs, ax=None, title="Difference from the reference run"):
    """Absolute differences per state: ``diffs`` a dict name -> (N,) array."""
    fig, ax = _axes(ax)
    for name, d in diffs.items():
        sym, unit, _ = STATE_LABELS[name]
        ax.semilogy(t, np.maximum(np.abs(d), 1e-17), label=f"|Δ{sym}| [{unit}]")
    ax.set(xlabel="time t [s]", ylabel="absolute difference [rad, rad/s]", title=title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="lower right", fontsize="small")
    return fig


def pendulum_points(q, L0, L1):
    """Motor axis, arm tip and pendulum tip (3, 3) for q = (theta0, theta1): eqs. (11)-(13)."""
    th0, th1 = q
    tip = np.array([L0 * np.cos(th0), L0 * np.sin(th0), 0.0])
    rod = np.array([-np.sin(th1) * np.sin(th0), np.sin(th1) * np.cos(th0), np.cos(th1)])
    return np.array([[0.0, 0.0, 0.0], tip, tip + L1 * rod])


def _draw_pose(ax, q, L0, L1, t=None):
    pts = pendulum_points(q, L0, L1)
    r = 1.1 * (L0 + L1)
    ax.plot([0, 0], [0, 0], [-0.6 * L1, 0], color="0.4", lw=4, label="motor shaft")
    ax.plot(pts[:2, 0], pts[:2, 1], pts[:2, 2], color="tab:blue", lw=3, label="arm")
    ax.plot(pts[1:, 0], pts[1:, 1], pts[1:, 2], color="tab:red", lw=3, label="pendulum")
    ax.scatter(*pts[2], color="tab:red", s=12)
    ax.set(xlim=(-r, r), ylim=(-r, r), zlim=(-L1 * 1.1, L1 * 1.1),
           xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    if t is not None:
        ax.set_title(f"t = {t:g} s")


def poses(times, states, L0, L1, title="Pose of arm and pendulum (paper Fig. 5)"):
    """A panel of 3D snapshots: times (k,), states (k, 4)."""
    k = len(times)
    cols = min(3, k)
    rows = -(-k // cols)
    fig = Figure(figsize=(4 * cols, 3.8 * rows))
    for i, (t, x) in enumerate(zip(times, states)):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _draw_pose(ax, x[:2], L0, L1, t)
        if i == 0:
            ax.legend(loc="upper left", fontsize="x-small")
    fig.suptitle(title)
    return fig


def animation(t, x, L0, L1, path, fps=25):
    """Write a GIF of the motion (matplotlib's Pillow writer) to ``path``; t (N,), x (N, 4)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(4.5, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    frames = np.unique(np.searchsorted(t, np.arange(t[0], t[-1] + 1e-12, 1.0 / fps)).clip(0, len(t) - 1))

    def draw(i):
        ax.clear()
        _draw_pose(ax, x[i, :2], L0, L1, t[i])
        ax.legend(loc="upper left", fontsize="x-small")
        return []

    FuncAnimation(fig, draw, frames=frames, blit=False).save(str(path), writer=PillowWriter(fps=fps))
