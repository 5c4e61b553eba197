"""The figures of `furutagen.analysis.section.SectionPortrait`: link k's potential with the other
joints held, its phase plane (theta_k, dtheta_k) with the energy levels, the separatrix and the
integrated trajectories, and the same on the cylinder S^1 x R. Plots only: the numbers are the
portrait's."""
from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from furutagen.output.plots import _wrap_into, pi_ticks

_COLOURS = {"libration": "tab:blue", "rotation": "tab:orange"}
_MARKERS = {"centre": ("o", "tab:green", "centres (minima of U)"), "saddle": ("X", "tab:red", "saddles (maxima of U)")}


#: the free chain's projected trajectories (``phase --free-chain``)
FREE_COLOUR = "tab:purple"


def _rate_limit(sec) -> float:
    """The rate axis' half-width: the locked trajectories' largest rate (the free chain's may be
    larger; they are clipped by the axes, not allowed to flatten the section's own portrait)."""
    return 1.15 * max(float(np.max(np.abs(t.dtheta))) for t in sec.trajectories)


def _held_words(sec) -> str:
    others = [f"θ{i} = {_angle_text(v)}" for i, v in enumerate(sec.held) if i != sec.link]
    return ", ".join(others)


def _angle_text(v: float) -> str:
    return "0" if v == 0 else "π" if abs(v - math.pi) < 1e-12 else f"{v:.4g}"


def _title(sec, what: str) -> str:
    friction = f"b{sec.link} = {sec.damping:g} N m s/rad" if sec.damping else "undamped"
    return (f"{what} of link {sec.link}: {_held_words(sec)} held\n"
            f"(equilibrium {', '.join(sec.links)}; {friction}, no input)")


def _levels(sec, count: int):
    span = sec.separatrix_energy - sec.minimum_energy
    return np.linspace(sec.minimum_energy, sec.separatrix_energy + 1.5 * span, count)


def _copies(theta: float, lo: float, hi: float) -> list:
    """``theta`` and its 2 pi translates inside [lo, hi]."""
    first = theta + 2 * math.pi * math.ceil((lo - theta) / (2 * math.pi) - 1e-12)
    return list(np.arange(first, hi + 1e-12, 2 * math.pi))


def section_potential(sec, ax=None) -> Figure:
    """U(theta_k) over the portrait's window, its critical points marked."""
    fig = ax.figure if ax is not None else Figure(figsize=(7.2, 4.4))
    ax = ax or fig.add_subplot()
    lo, hi = sec.theta_range
    th = np.linspace(lo, hi, 1500)
    ax.plot(th, sec.potential(th), color="tab:blue", label=f"U(θ{sec.link}), other joints held")
    for kind, (marker, colour, label) in _MARKERS.items():
        pts = [(a, c["energy"]) for c in sec.critical_points if c["type"] == kind
               for a in _copies(c["theta"], lo, hi)]
        if pts:
            ax.plot(*zip(*pts), marker, color=colour, ms=8, ls="none", label=label)
    pi_ticks(ax, lo, hi, axis="x")
    ax.set(xlabel=f"link {sec.link} joint angle θ{sec.link} [rad]", ylabel="potential energy U [J]",
           title=_title(sec, "Potential"))
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    return fig


def section_plane(sec, ax=None) -> Figure:
    """Level sets of E = 1/2 M_kk dtheta_k^2 + U in the plane, the separatrix, the trajectories."""
    fig = ax.figure if ax is not None else Figure(figsize=(8.75, 4.8))
    ax = ax or fig.add_subplot()
    lo, hi = sec.theta_range
    vmax = _rate_limit(sec)
    th, dth = np.meshgrid(np.linspace(lo, hi, 400), np.linspace(-vmax, vmax, 240))
    E = sec.energy(th, dth)
    # solid, as the legend says: one colour draws negative levels dashed by default, and an orbit
    # drawn dashed overlaps itself into a solid line anyway
    ax.contour(th, dth, E, levels=_levels(sec, 16), colors="0.75", linewidths=0.7, linestyles="solid")
    ax.contour(th, dth, E, levels=[sec.separatrix_energy], colors="tab:red", linewidths=1.8, linestyles="solid",
               zorder=5)
    ax.plot([], [], color="0.75", lw=0.7, label="energy levels E = const")
    ax.plot([], [], color="tab:red", lw=1.8, label=f"separatrix E = {sec.separatrix_energy:.4g} J")
    shown = set()
    for t in sec.trajectories:
        w, cuts = _wrap_into(t.theta, lo, hi)
        x, y = np.insert(w, cuts + 1, np.nan), np.insert(np.asarray(t.dtheta, float), cuts + 1, np.nan)
        ax.plot(x, y, "-", color=_COLOURS[t.kind], lw=1.0, zorder=2,
                label=None if t.kind in shown else f"integrated {t.kind} "
                                                   f"({sum(s.kind == t.kind for s in sec.trajectories)})")
        shown.add(t.kind)
    for i, f in enumerate(sec.free):
        w, cuts = _wrap_into(f.theta, lo, hi)
        ax.plot(np.insert(w, cuts + 1, np.nan), np.insert(np.asarray(f.dtheta, float), cuts + 1, np.nan), "-",
                color=FREE_COLOUR, lw=0.6, alpha=0.7, zorder=1,
                label=None if i else f"free chain, projected ({len(sec.free)})")
    for kind, (marker, colour, label) in _MARKERS.items():
        pts = [a for c in sec.critical_points if c["type"] == kind for a in _copies(c["theta"], lo, hi)]
        if pts:
            ax.plot(pts, [0.0] * len(pts), marker, color=colour, ms=7, mew=2, ls="none", zorder=6, label=label)
    pi_ticks(ax, lo, hi, axis="x")
    ax.set(xlabel=f"link {sec.link} joint angle θ{sec.link} [rad]", ylabel=f"dθ{sec.link}/dt [rad/s]",
           title=_title(sec, "Phase plane"), xlim=(lo, hi), ylim=(-vmax, vmax))
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="x-small")
    fig.tight_layout()
    return fig


def section_cylinder(sec) -> Figure:
    """The section on the cylinder: theta_k around it, dtheta_k along its axis."""
    import contourpy
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fig = Figure(figsize=(7.4, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False           # draw in the order given: the markers last
    vmax = _rate_limit(sec)
    a, z = np.meshgrid(np.linspace(-np.pi, np.pi, 60), np.linspace(-vmax, vmax, 20))
    ax.plot_surface(np.cos(a), np.sin(a), z, color="0.9", alpha=0.25, linewidth=0, zorder=0)
    th, dth = np.meshgrid(np.linspace(-np.pi, np.pi, 400), np.linspace(-vmax, vmax, 240))
    gen = contourpy.contour_generator(th, dth, sec.energy(th, dth))

    def on_cylinder(lines):
        return [np.column_stack([np.cos(line[:, 0]), np.sin(line[:, 0]), line[:, 1]]) for line in lines]

    ax.add_collection3d(Line3DCollection(on_cylinder(ln for level in _levels(sec, 12) for ln in gen.lines(level)),
                                         colors="0.6", linewidths=0.6, zorder=1))
    ax.plot([], [], color="0.6", lw=0.6, label="energy levels E = const")
    ax.add_collection3d(Line3DCollection(on_cylinder(gen.lines(sec.separatrix_energy)),
                                         colors="tab:red", linewidths=1.8, zorder=3))
    ax.plot([], [], color="tab:red", lw=1.8, label="separatrix")
    for kind, colour in _COLOURS.items():
        lines = on_cylinder(np.column_stack([t.theta, t.dtheta]) for t in sec.trajectories if t.kind == kind)
        if lines:
            ax.add_collection3d(Line3DCollection(lines, colors=colour, linewidths=0.9, linestyles="-", zorder=2))
            ax.plot([], [], color=colour, ls="-", lw=1.5, label=f"integrated {kind} ({len(lines)})")
    if sec.free:
        ax.add_collection3d(Line3DCollection(on_cylinder(np.column_stack([f.theta, f.dtheta]) for f in sec.free),
                                             colors=FREE_COLOUR, linewidths=0.6, alpha=0.7, zorder=2))
        ax.plot([], [], color=FREE_COLOUR, lw=1.0, label=f"free chain, projected ({len(sec.free)})")
    for kind, (marker, colour, label) in _MARKERS.items():
        angles = [c["theta"] for c in sec.critical_points if c["type"] == kind]
        if angles:
            ax.scatter(np.cos(angles), np.sin(angles), np.zeros(len(angles)), color=colour, marker=marker,
                       edgecolors="black", s=110, zorder=10, depthshade=False, label=label)
    k = sec.link
    ax.set(xlabel=f"cos θ{k}", ylabel=f"sin θ{k}", zlabel=f"dθ{k}/dt [rad/s]",
           title=_title(sec, "Phase space on the cylinder $S^1 \\times R$"))
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 0.95), fontsize="x-small")
    return fig


__all__ = ["section_potential", "section_plane", "section_cylinder"]
