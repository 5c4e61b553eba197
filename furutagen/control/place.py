"""Pole placement about the upright: ``u = -K x`` with the closed-loop poles you choose.

scipy's ``scipy.signal.place_poles`` (Kautz-Nichols-Van Dooren's robust method; one input, so
the gain is unique) on the smooth plant's linearization at theta1 = 0
(`furutagen.control.friction.design_plant`). The poles are continuous (1/s); with a sample time
they are mapped to ``z = exp(p dt)`` and placed on the zero-order-hold model, so the sampled
loop has the continuous poles' time constants.
"""
from __future__ import annotations

import math

import numpy as np

from furutagen.control.lqr import LQRDesign, _complex_list, margins, zoh
from furutagen.core.errors import InputError, SolverError


def _check_poles(poles) -> np.ndarray:
    p = np.asarray(poles, dtype=complex).ravel()
    if p.shape != (4,):
        raise InputError(f"--poles needs four closed-loop poles, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise InputError("--poles must be finite")
    if np.any(p.real >= 0):
        raise InputError(f"--poles must lie in the open left half-plane (Re < 0), got {p.tolist()}")
    for z in p[np.abs(p.imag) > 0]:
        if not np.any(np.isclose(p, np.conj(z))):
            raise InputError(f"--poles: the complex pole {z} needs its conjugate")
    return p


def design_place(plant, poles, dt: float | None = None, dt_option: str = "--dt") -> LQRDesign:
    """The gain placing the closed-loop poles at ``poles`` (4 complex, 1/s) for ``plant``."""
    from scipy.signal import place_poles

    from furutagen.analysis.linearization import linearize
    from furutagen.control.friction import design_model, design_plant

    p = _check_poles(poles)
    eq = linearize(design_plant(plant), None, [0])[0]
    if not eq.controllable:
        raise InputError("the plant is not controllable at the upright: no gain places its poles")
    A, B = eq.A, eq.B
    if dt is not None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InputError(f"{dt_option} must be a sample time > 0, got {dt!r}")
        Am, Bm = zoh(A, B, dt)
        target = np.exp(p * dt)
    else:
        Am, Bm, target = A, B, p
    try:
        K = place_poles(Am, Bm, target).gain_matrix
    except ValueError as exc:
        raise SolverError(f"pole placement failed: {exc}") from None
    cl = np.linalg.eigvals(Am - Bm @ K)
    ceq = cl if dt is None else np.log(cl.astype(complex)) / dt
    order = np.argsort(-np.real(ceq))
    design = LQRDesign(K.ravel(), np.zeros((4, 4)), math.nan, dt, A, B, cl[order], ceq[order],
                       margins(A, B, K, dt), plant.input_unit, design_model(plant))
    design.method = "place"
    design.poles = p
    return design


def place_json(design, convention=None) -> dict:
    """JSON of a placement: the gain, the asked and achieved poles, the margins, the design model."""
    K = design.K if convention is None else convention.gain_out(design.K)
    return {"method": "pole placement (scipy.signal.place_poles)", "K": [float(v) for v in np.ravel(K)],
            "dt": design.dt, "input_unit": design.plant_input_unit,
            "law": "u = -K (x - x_eq), x_eq = 0 (upright), angles wrapped to (-pi, pi]",
            "poles": _complex_list(design.poles),
            "closed_loop_eigenvalues": _complex_list(design.closed_loop),
            "continuous_equivalent_eigenvalues": _complex_list(design.continuous_equivalent),
            "margins": design.margins, "design_model": design.design_model}
