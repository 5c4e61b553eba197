"""Figures of an optimised trajectory and its tracking (matplotlib only, no physics)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def trajectory_figure(t, x, u, u_max, unit, replay_x=None, title="Optimised swing-up"):
    """Angles, rates and the held input of a trajectory.

    t : (N+1,) s;  x : (N+1, 4) — (theta0, theta1, dtheta0, dtheta1);  u : (N,) held over
    [t_k, t_k+1), in ``unit``;  replay_x : optional (N+1, 4) open-loop replay at the knots.
    """
    fig = Figure(figsize=(7.5, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    ax = axes[0]
    ax.plot(t, x[:, 0], "-", color="tab:blue", label=r"$\theta_0$ arm (knots)")
    ax.plot(t, x[:, 1], "-", color="tab:orange", label=r"$\theta_1$ pendulum (knots)")
    if replay_x is not None:
        ax.plot(t, replay_x[:, 0], ":", color="k", lw=1.2, label="open-loop replay")
        ax.plot(t, replay_x[:, 1], ":", color="k", lw=1.2)
    ax.set_ylabel("angle (rad)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    ax.plot(t, x[:, 2], color="tab:blue", label=r"$\dot\theta_0$")
    ax.plot(t, x[:, 3], color="tab:orange", label=r"$\dot\theta_1$")
    ax.set_ylabel("rate (rad/s)")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    ax.step(t, np.append(u, u[-1]), where="post", color="tab:green", label=f"u (held), {unit}")
    ax.axhline(u_max, color="tab:red", ls="--", lw=0.8, label=r"$\pm u_{max}$")
    ax.axhline(-u_max, color="tab:red", ls="--", lw=0.8)
    ax.set_ylabel(f"input ({unit})")
    ax.set_xlabel("time (s)")
    ax.legend(loc="best", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    return fig
