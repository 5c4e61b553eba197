"""The log against the fitted model's free simulation, the input and the residuals (matplotlib only)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def _moving_rms(y, n):
    """Root mean square of ``y`` (N,) over a centred window of ``n`` samples (edges: shorter)."""
    c = np.concatenate([[0.0], np.cumsum(np.asarray(y, float) ** 2)])
    i = np.arange(len(y))
    lo, hi = np.maximum(0, i - n // 2), np.minimum(len(y), i + n // 2 + 1)
    return np.sqrt((c[hi] - c[lo]) / (hi - lo))


def fit_figure(t, theta_log, theta_sim, title="Log and fitted model", u=None, unit="",
               names=(r"arm $\theta_0$", r"pendulum $\theta_1$"), convention="furutagen", sigma=None):
    """t (N,) s; theta_log, theta_sim (N, 2) rad — arm and pendulum angles in ``convention`` (whose
    names ``names`` are); u (N,) the logged input (held), in ``unit``; sigma the encoder noise, rad.

    The residual panel shows every sample as a dot and its 0.1 s moving RMS as a line (a line
    through quantisation noise would fill the panel).
    """
    rows = 4 if u is not None else 3
    fig = Figure(figsize=(7.5, 8.0 if u is not None else 6.4))
    ratios = [2, 2] + ([1.2] if u is not None else []) + [1.6]
    axes = fig.subplots(rows, 1, sharex=True, gridspec_kw={"height_ratios": ratios})
    from furutagen.output.plots import pi_ticks

    for i, ax in enumerate(axes[:2]):
        ax.plot(t, theta_log[:, i], color="0.3", lw=1.4, label=f"log: {names[i]} ({convention} convention)")
        ax.plot(t, theta_sim[:, i], color="tab:orange", lw=1.0, ls="--", label="fitted model, free run")
        lo = float(min(theta_log[:, i].min(), theta_sim[:, i].min()))
        hi = float(max(theta_log[:, i].max(), theta_sim[:, i].max()))
        if hi - lo > np.pi / 2:
            pi_ticks(ax, lo, hi)
        ax.set(ylabel=f"{names[i]} [rad]")
    axes[0].set_title(title)
    if u is not None:
        axes[2].step(t, u, where="post", color="tab:purple", lw=0.9, label="logged input $u$ (held)")
        axes[2].set(ylabel=f"input $u$ [{unit}]")
    ax_r = axes[-1]
    res = theta_log - theta_sim
    window = max(3, int(round(0.1 / max(float(np.median(np.diff(t))), 1e-12))))
    for i, colour in enumerate(("tab:blue", "tab:red")):
        ax_r.plot(t, res[:, i], ".", color=colour, ms=1.5, alpha=0.35)
        ax_r.plot(t, _moving_rms(res[:, i], window), color=colour, lw=1.3,
                  label=f"{names[i]}: residual (dots), 0.1 s RMS (line)")
    if sigma is not None:
        ax_r.axhline(sigma, color="0.4", ls=":", lw=0.9, label=f"encoder noise σ = {sigma:.2g} rad")
    ax_r.set(xlabel="time t [s]", ylabel="log − model [rad]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    return fig


def fit_png(t, theta_log, theta_sim, title="Log and fitted model", **kwargs) -> bytes:
    from furutagen.output.plots import png

    return png(fit_figure(t, np.asarray(theta_log), np.asarray(theta_sim), title, **kwargs))
