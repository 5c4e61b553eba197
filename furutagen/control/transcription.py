"""The transcription's building blocks shared by trajopt, its starting guesses, the TVLQR and
the NMPC: the RK4 interval map of a plant and its parameter vector with the graph's input clip
disabled (the optimisation's bound replaces it)."""
from __future__ import annotations

import numpy as np

from furutagen.model.params import PARAM_NAMES

#: Large enough never to clip inside the graph during the optimisation (the bound does it).
_NO_CLIP = 1e6


def rk4_interval(plant, substeps: int):
    """CasADi Function ``F(x, u, h, p) -> x_next``: ``substeps`` RK4 steps of ``h / substeps``
    of the plant's forward dynamics with ``u`` held (x (nx,), u scalar, h s, p (19,): a chain's
    sizes are its own, ``plant.nx`` and ``len(plant.params.names())``)."""
    import casadi as ca

    return _rk4_steps(plant, substeps, ca.SX)


def _rk4_steps(plant, substeps: int, sym):
    """``substeps`` RK4 steps of the forward dynamics, on CasADi symbols of class ``sym``: SX
    inlines the dynamics into the graph, MX keeps each call of the dynamics' Function."""
    import casadi as ca

    fd = plant.casadi.fd
    x, u, h = sym.sym("x", plant.nx), sym.sym("u"), sym.sym("h")
    p = sym.sym("p", len(plant.params.names()))
    dt = h / substeps
    xk = x
    for _ in range(substeps):
        k1 = fd(xk, u, p)
        k2 = fd(xk + dt / 2 * k1, u, p)
        k3 = fd(xk + dt / 2 * k2, u, p)
        k4 = fd(xk + dt * k3, u, p)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("furuta_rk4_interval", [x, u, h, p], [xk], ["x", "u", "h", "p"], ["x_next"])


def optimisation_params(plant) -> np.ndarray:
    """The plant's parameter vector with the graph's clip disabled (the bound replaces it)."""
    p = np.array(plant.params.vector(), dtype=float)
    p[PARAM_NAMES.index("u_max")] = _NO_CLIP
    return p


def rk4_interval_calls(plant, substeps: int):
    """`rk4_interval` with the forward dynamics called as a Function instead of inlined: the same
    map, whose graph (and generated C) holds the dynamics and its derivatives once instead of
    4 ``substeps`` inlined copies (what a chain's larger dynamics needs: `furutagen.control.nmpc`)."""
    import casadi as ca

    return _rk4_steps(plant, substeps, ca.MX)
