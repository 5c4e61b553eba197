"""The log against the fitted model's free simulation, and the residuals (matplotlib only)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def fit_figure(t, theta_log, theta_sim, title="Log and fitted model"):
    """t (N,) s; theta_log, theta_sim (N, 2) rad — arm and pendulum angles."""
    fig = Figure(figsize=(7.5, 6.4))
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [2, 2, 1.5]})
    names = (r"arm $\theta_0$", r"pendulum $\theta_1$")
    for i, ax in enumerate(axes[:2]):
        ax.plot(t, theta_log[:, i], color="0.3", lw=1.4, label=f"log: {names[i]}")
        ax.plot(t, theta_sim[:, i], color="tab:orange", lw=1.0, ls="--", label="fitted model, free run")
        ax.set(ylabel=f"{names[i]} [rad]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    res = theta_log - theta_sim
    axes[2].plot(t, res[:, 0], color="tab:blue", lw=0.8, label=r"residual $\theta_0$")
    axes[2].plot(t, res[:, 1], color="tab:red", lw=0.8, label=r"residual $\theta_1$")
    axes[2].set(xlabel="time t [s]", ylabel="log − model [rad]")
    axes[2].grid(alpha=0.3)
    axes[2].legend(loc="upper right", fontsize=8)
    return fig


def fit_png(t, theta_log, theta_sim, title="Log and fitted model") -> bytes:
    from furutagen.output.plots import png

    return png(fit_figure(t, np.asarray(theta_log), np.asarray(theta_sim), title))
