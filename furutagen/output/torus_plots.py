"""The figure of `furutagen.analysis.torus.TorusPotential`: U as a periodic heat map over one period of
both links' absolute angles, the critical points marked by Morse index."""
from __future__ import annotations

import math

from matplotlib.figure import Figure

from furutagen.output.plots import pi_ticks

#: marker per Morse index: minimum, saddle, maximum
MARKERS = {0: ("o", "minimum (index 0)"), 1: ("X", "saddle (index 1)"), 2: ("^", "maximum (index 2)")}


def torus_potential(tp, title: str = "Potential of the double on the torus $T^2$") -> Figure:
    fig = Figure(figsize=(7.2, 6.4))
    ax = fig.add_subplot()
    lo, hi = float(tp.phi[0]), float(tp.phi[-1])
    mesh = ax.pcolormesh(tp.phi, tp.phi, tp.U.T, shading="gouraud", cmap="viridis")
    ax.contour(tp.phi, tp.phi, tp.U.T, levels=12, colors="white", linewidths=0.5, alpha=0.6)
    fig.colorbar(mesh, ax=ax, label="U [J]")
    shown = set()
    for c in tp.critical_points:
        marker, kind = MARKERS.get(c["morse_index"], ("s", f"index {c['morse_index']}"))
        # the torus is periodic: a point on the window's edge (phi = -pi) is drawn on both edges
        a0, b0 = c["phi"]
        copies = [(a0 + da, b0 + db) for da in (0.0, 2 * math.pi) for db in (0.0, 2 * math.pi)
                  if _within(a0 + da, lo, hi) and _within(b0 + db, lo, hi)]
        for a, b in copies:
            ax.plot(a, b, marker, color="red", markersize=10, markeredgecolor="white",
                    label=None if kind in shown else kind)
            shown.add(kind)
        a, b = copies[0]
        ax.annotate(f"{', '.join(c['links'])}\nindex {c['morse_index']}, U = {c['U']:.3g} J", (a, b),
                    textcoords="offset points", xytext=(8, 8) if a < hi - 0.5 else (-90, 8), color="white",
                    fontsize=8)
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    pi_ticks(ax, lo, hi, axis="x")
    pi_ticks(ax, lo, hi, axis="y")
    ax.set_xlabel(r"$\varphi_1 = \theta_1$ (link 1, absolute) [rad]")
    ax.set_ylabel(r"$\varphi_2 = \theta_1 + \theta_2$ (link 2, absolute) [rad]")
    m = tp.morse
    ax.set_title(f"{title}\n$\\Sigma(-1)^{{index}}$ = {m['sum_minus_one_to_index']} = $\\chi(T^2)$"
                 f" ({m['critical_points']} critical points); opposite edges are identified")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=3, fontsize=8)
    return fig


def _within(v: float, lo: float, hi: float) -> bool:
    return lo - 1e-9 <= v <= hi + 1e-9


def embedded_torus(tp, title: str = "The same potential on the torus embedded in 3-D",
                   major: float = 2.0, minor: float = 0.8) -> Figure:
    """U coloured on the torus ((R + r cos phi2) cos phi1, (R + r cos phi2) sin phi1, r sin phi2):
    phi1 around the big circle, phi2 around the tube. Every 4th grid point (enough for the colours)."""
    import numpy as np
    from matplotlib import cm as colormaps
    from matplotlib.colors import Normalize

    fig = Figure(figsize=(7.2, 5.6))
    # markers after the surface, always on top (matplotlib's 3-D depth sort would hide the far ones)
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    step = max(1, tp.phi.size // 50)
    phi = tp.phi[::step]
    P1, P2 = np.meshgrid(phi, phi, indexing="ij")
    U = tp.U[::step, ::step]
    norm = Normalize(vmin=float(tp.U.min()), vmax=float(tp.U.max()))
    cmap = colormaps.viridis

    def embed(a, b):
        return ((major + minor * np.cos(b)) * np.cos(a), (major + minor * np.cos(b)) * np.sin(a), minor * np.sin(b))

    X, Y, Z = embed(P1, P2)
    ax.plot_surface(X, Y, Z, facecolors=cmap(norm(U)), rstride=1, cstride=1, linewidth=0, antialiased=False,
                    shade=False)
    shown = set()
    for c in tp.critical_points:
        marker, kind = MARKERS.get(c["morse_index"], ("s", f"index {c['morse_index']}"))
        x, y, z = embed(*c["phi"])
        ax.scatter([x], [y], [z], marker=marker, color="red", s=70, edgecolors="white", depthshade=False, zorder=5,
                   label=None if kind in shown else kind)
        shown.add(kind)
        ax.text(x, y, z + 0.25, f"{', '.join(c['links'])} ({c['morse_index']})", fontsize=8, zorder=6)
    mappable = colormaps.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(mappable, ax=ax, shrink=0.7, pad=0.12, label="U [J]")
    ax.set_xlabel("x (embedding, no unit)")
    ax.set_ylabel("y (embedding, no unit)")
    ax.set_zlabel("z (no unit)")
    ax.set_zticks([-minor, 0.0, minor])
    ax.set_box_aspect((1, 1, 0.4))
    ax.view_init(elev=55, azim=-60)
    ax.set_title(f"{title}\n$\\varphi_1$ around the ring, $\\varphi_2$ around the tube "
                 "(labels: links, Morse index)")
    # the legend above the axes, left of the title's end: "lower left" sat on the x label
    ax.legend(loc="upper left", bbox_to_anchor=(-0.08, 1.0), fontsize=8)
    return fig
