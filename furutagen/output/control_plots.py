"""Figures of the basin of attraction (matplotlib only, no physics): the plane and the cylinder."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from furutagen.output.plots import pi_ticks


def basin_plane(result, title=None):
    """Captured (green) and not (grey) over (theta1, dtheta1), the boundary in black."""
    fig = Figure(figsize=(7, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    th, dth, cap = result.theta1, result.dtheta1, result.captured.astype(float)
    dx = th[1] - th[0] if len(th) > 1 else 1.0
    dy = dth[1] - dth[0] if len(dth) > 1 else 1.0
    # a periodic grid (-pi .. pi - cell) ends a cell short of pi: repeat its first column at pi
    # (the same state) so the picture spans the whole turn, pi at the right edge with its tick
    periodic = len(th) > 1 and abs(th[-1] + dx - (th[0] + 2 * np.pi)) < 1e-9 * max(1.0, abs(th[0]))
    th_img, cap_img = (np.append(th, th[0] + 2 * np.pi), np.vstack([cap, cap[:1]])) if periodic else (th, cap)
    extent = (th_img[0] - dx / 2, th_img[-1] + dx / 2, dth[0] - dy / 2, dth[-1] + dy / 2)
    from matplotlib.colors import ListedColormap

    ax.imshow(cap_img.T, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
              cmap=ListedColormap([(0.88, 0.88, 0.88), (0.2, 0.6, 0.3)]), vmin=0, vmax=1)
    if len(th) > 1 and len(dth) > 1 and 0 < cap.mean() < 1:
        ax.contour(th_img, dth, cap_img.T, levels=[0.5], colors="k", linewidths=1.0)
    ax.plot([0], [0], marker="*", color="tab:red", ms=12, ls="none")
    if periodic:
        ax.set_xlim(th_img[0], th_img[-1])
        pi_ticks(ax, th_img[0], th_img[-1], axis="x")
    else:
        pi_ticks(ax, extent[0], extent[1], axis="x")
    handles = [Patch(color=(0.2, 0.6, 0.3), label=f"captured ({100 * result.fraction:.1f} %)"),
               Patch(color=(0.88, 0.88, 0.88), label="not captured"),
               ax.lines[-1]]
    ax.lines[-1].set_label("upright (target)")
    if len(th) > 1 and len(dth) > 1 and 0 < cap.mean() < 1:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="k", lw=1.0, label="basin boundary"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set(xlabel="initial pendulum angle θ₁ [rad] (0 upright)",
           ylabel="initial pendulum rate dθ₁/dt [rad/s]",
           title=title or f"Basin of attraction of the {result.controller['kind']} controller "
                          f"(t = {result.t_final:g} s)")
    return fig


def basin_cylinder(result, title=None):
    """The same map on the cylinder S¹×R: theta1 around, dtheta1 along the axis."""
    fig = Figure(figsize=(7, 6.2))
    ax = fig.add_subplot(1, 1, 1, projection="3d", computed_zorder=False)  # markers drawn last
    th, dth = np.meshgrid(result.theta1, result.dtheta1, indexing="ij")
    cap = result.captured
    colours = np.where(cap[..., None], np.array([0.2, 0.6, 0.3, 1.0]), np.array([0.8, 0.8, 0.8, 0.35]))
    stride = max(1, int(np.ceil(th.shape[0] / 120)))
    ax.plot_surface(np.cos(th[::stride, ::stride]), np.sin(th[::stride, ::stride]), dth[::stride, ::stride],
                    facecolors=colours[::stride, ::stride], linewidth=0, antialiased=False, shade=False)
    from matplotlib.lines import Line2D

    handles = [Patch(color=(0.2, 0.6, 0.3), label=f"captured ({100 * result.fraction:.1f} %)"),
               Patch(color=(0.8, 0.8, 0.8), label="not captured")]
    if cap.shape[0] > 1 and cap.shape[1] > 1 and 0 < cap.mean() < 1:
        # the plane's boundary (the 0.5 level of the captured map), wrapped onto the cylinder
        from contourpy import contour_generator
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        # one collection for all the pieces (a ragged boundary has hundreds: one plot() each
        # cost seconds of autoscaling and drawing)
        lines = contour_generator(result.theta1, result.dtheta1, cap.T.astype(float)).lines(0.5)
        pieces = [np.column_stack([np.cos(line[:, 0]), np.sin(line[:, 0]), line[:, 1]]) for line in lines]
        ax.add_collection3d(Line3DCollection(pieces, colors="k", linewidths=0.6, zorder=5))
        handles.append(Line2D([], [], color="k", lw=0.6, label="basin boundary"))
    ax.scatter([1.0], [0.0], [0.0], color="tab:red", marker="*", s=120, depthshade=False, zorder=10)
    handles.append(Line2D([], [], color="tab:red", marker="*", ms=11, ls="none", label="upright θ₁ = 0"))
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.set(xlabel="cos θ₁", ylabel="sin θ₁", zlabel="dθ₁/dt [rad/s]",
           title=title or "Basin on the cylinder S¹ × R")
    return fig


def montecarlo_figure(result):
    """Histograms of the catch time (successful swing-ups) and of the peak input, with the rate."""
    import numpy as np

    summary = result.summary()
    fig = Figure(figsize=(8, 3.6))
    ax_c, ax_u = fig.subplots(1, 2)
    ct = result.catch_time[result.success & np.isfinite(result.catch_time)]
    title = (f"success {100 * summary['success_rate']:.1f} % "
             f"(95 % CI {100 * summary['ci95'][0]:.1f}–{100 * summary['ci95'][1]:.1f} %)")
    if len(ct):
        ax_c.hist(ct, bins=30, color="tab:green", label=f"caught runs ({len(ct)})")
        ax_c.set(xlabel="catch time [s]", ylabel="runs", title=title)
    else:                   # no catch times (a balance controller, or none caught): the outcomes
        held = int(summary["successes"])
        failed = sum(summary["failed_runs"].values())
        counts = {"held": held, "not held": summary["runs"] - held - failed, "failed run": failed}
        colours = {"held": "tab:green", "not held": "tab:orange", "failed run": "tab:red"}
        for name, count in counts.items():
            ax_c.bar(name, count, color=colours[name], label=f"{name} ({count})")
        ax_c.set(xlabel="outcome at t_final", ylabel="runs", title=title)
    pu = result.peak_u[np.isfinite(result.peak_u)]
    ok = result.success[np.isfinite(result.peak_u)]
    bins = np.histogram_bin_edges(pu, bins=30) if len(pu) else 10
    ax_u.hist(pu[ok], bins=bins, color="tab:blue", alpha=0.8, label=f"successful runs ({int(ok.sum())})")
    if (~ok).any():
        ax_u.hist(pu[~ok], bins=bins, color="tab:red", alpha=0.6, label=f"runs not held ({int((~ok).sum())})")
    ax_u.set(xlabel=f"peak |u| [{result.plant.input_unit}]", ylabel="runs", title="peak input")
    for ax in (ax_c, ax_u):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def loop_figures(plant, design, convention) -> dict:
    """``bode.png``, ``response.png``, ``poles.png`` of a design (see `furutagen.control.loop_analysis`)."""
    from furutagen.control.loop_analysis import analyse
    from furutagen.output.plots import png

    a = analyse(design)
    label = f"{plant.label}"
    files = {}
    fig = Figure(figsize=(7, 5.4))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    ax1.semilogx(a.w, 20 * np.log10(np.abs(a.L)), color="tab:blue", label="|L| = |K (sI - A)^-1 B|")
    ax1.axhline(0, color="0.5", lw=0.8, ls="--", label="0 dB")
    phase = np.degrees(np.unwrap(np.angle(a.L)))
    # one branch of the phase: the one in (-360, 0] at the crossover (or at the lowest frequency)
    ref = np.interp(a.crossover_w, a.w, phase) if a.crossover_w is not None else phase[0]
    phase = phase - 360.0 * np.ceil(ref / 360.0)
    ax2.semilogx(a.w, phase, color="tab:orange", label="arg L")
    for level in (-180, 180):
        ax2.axhline(level, color="0.5", lw=0.8, ls="--")
    m = a.margins
    pm = m.get("phase_margin_deg")
    gm = f"gain k in [{m['gain_margin_low']:.3g}, {'inf' if m['gain_margin_high'] is None else format(m['gain_margin_high'], '.3g')}]"
    if a.crossover_w is not None:
        for ax in (ax1, ax2):
            ax.axvline(a.crossover_w, color="tab:red", lw=1,
                       label=f"crossover {a.crossover_w:.3g} rad/s, phase margin "
                             f"{'inf' if pm is None else format(pm, '.1f')} deg")
    ax1.set_ylabel("magnitude, dB")
    ax2.set_ylabel("phase, deg")
    ax2.set_xlabel("frequency, rad/s" + (f" (up to Nyquist, dt = {a.dt:g} s)" if a.discrete else ""))
    ax1.set_title(f"loop at the plant input ({label}); margins: {gm}")
    ax1.legend(fontsize=7, loc="lower left")
    ax2.legend(fontsize=7, loc="lower left")
    files["bode.png"] = png(fig)

    fig = Figure(figsize=(7, 4.8))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
    xs = convention.states_out(a.x)
    ax1.plot(a.t, xs[:, 0], label=f"{convention.names[0]} (arm)")
    ax1.plot(a.t, xs[:, 1], label=f"{convention.names[1]} (pendulum)")
    ax1.axhline(0, color="0.5", lw=0.8)
    ax1.set_ylabel("angle, rad")
    ax1.set_title(f"closed loop from a 0.2 rad tilt (linear model, {label})")
    ax1.legend(fontsize=8)
    ax2.plot(a.t, a.u, color="tab:green", label="u = -K x")
    ax2.set_ylabel(f"input, {plant.input_unit}")
    ax2.set_xlabel("time, s")
    ax2.legend(fontsize=8)
    files["response.png"] = png(fig)

    fig = Figure(figsize=(5.2, 5.0))
    ax = fig.add_subplot(1, 1, 1)
    if a.discrete:
        th = np.linspace(0, 2 * np.pi, 361)
        ax.plot(np.cos(th), np.sin(th), color="0.5", lw=0.8, label="unit circle")
        ax.set_aspect("equal")
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
        title = f"closed-loop poles, z-plane (dt = {a.dt:g} s)"
    else:
        ax.axvline(0, color="0.5", lw=0.8, label="imaginary axis")
        ax.set_xlabel("Re s, 1/s")
        ax.set_ylabel("Im s, 1/s")
        title = "closed-loop poles, s-plane"
    ax.plot(a.poles.real, a.poles.imag, "x", color="tab:red", ms=9, mew=2, label="eig of the closed loop")
    ax.set_title(f"{title}\n{label}")
    ax.legend(fontsize=8)
    files["poles.png"] = png(fig)
    return files


def _axis_label(name: str) -> str:
    """An axis label of the state ``name`` (theta1, dtheta2, ...) with its unit."""
    k = name.lstrip("d").replace("theta", "")
    what = "arm" if k == "0" else f"link {k} joint"
    sub = str(k).translate(str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉"))
    if name.startswith("d"):
        return f"initial {what} rate dθ{sub}/dt [rad/s]"
    return f"initial {what} angle θ{sub} [rad]" + (" (relative to link " + str(int(k) - 1) + ")" if k not in "01"
                                                 else " (0 upright)" if k == "1" else "")


def basin_section_plane(result, title=None):
    """Captured (green) and not (grey) over a section (``result.axes``) of the state, every other
    state 0; the boundary in black, the all-up equilibrium a star (`furutagen.scale.basin.SectionResult`)."""
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(7, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    a, b, cap = result.a, result.b, result.captured.astype(float)
    da = a[1] - a[0] if len(a) > 1 else 1.0
    db = b[1] - b[0] if len(b) > 1 else 1.0
    extent = (a[0] - da / 2, a[-1] + da / 2, b[0] - db / 2, b[-1] + db / 2)
    ax.imshow(cap.T, origin="lower", extent=extent, aspect="auto", interpolation="nearest",
              cmap=ListedColormap([(0.88, 0.88, 0.88), (0.2, 0.6, 0.3)]), vmin=0, vmax=1)
    boundary = len(a) > 1 and len(b) > 1 and 0 < cap.mean() < 1
    if boundary:
        ax.contour(a, b, cap.T, levels=[0.5], colors="k", linewidths=1.0)
    handles = [Patch(color=(0.2, 0.6, 0.3), label=f"captured ({100 * result.fraction:.1f} %)"),
               Patch(color=(0.88, 0.88, 0.88), label="not captured")]
    if extent[0] <= 0 <= extent[1] and extent[2] <= 0 <= extent[3]:   # the all-up point is on the map
        target, = ax.plot([0], [0], marker="*", color="tab:red", ms=12, ls="none", label="all links up (target)")
        handles.append(target)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    if boundary:
        handles.append(Line2D([], [], color="k", lw=1.0, label="basin boundary"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set(xlabel=_axis_label(result.axes[0]), ylabel=_axis_label(result.axes[1]),
           title=title or f"Basin of the {result.controller['kind']} controller, the other states 0 "
                          f"(t = {result.t_final:g} s)")
    return fig
