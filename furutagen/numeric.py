"""Numeric evaluation of a `Dynamics` with numpy (sympy ``lambdify``), built once per model.

This is the "obvious" Python implementation a user would write: it serves the scipy
baseline engine and the cross-checks. Like Pinocchio's model/data split, the expressions
are compiled once here; evaluation takes only the state and the input.
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from . import symbols as S
from .dynamics import Dynamics
from .params import Params


class NumericModel:
    """numpy functions of one model with fixed parameter values.

    All methods take ``q, dq : (n,) arrays`` (rad, rad/s) and return numpy arrays:
    ``M (n, n)``, ``C (n, n)``, ``G (n,)``, ``Cdq (n,)``, ``forward -> ddq (n,)``.
    """

    def __init__(self, dyn: Dynamics, params: Params | None = None):
        params = params if params is not None else dyn.params
        values = {S.P[k]: v for k, v in params.as_dict().items()} if params is not None else {}
        self.dynamics, self.params, self.n = dyn, params, dyn.n

        def fn(expr):
            return sp.lambdify([dyn.q, dyn.dq], expr.xreplace(values), "numpy", cse=True)

        self._M = fn(dyn.M)
        self._C = fn(dyn.C)
        self._G = fn(dyn.G)
        self._E = fn(sp.Matrix([dyn.energy]))
        self._p0 = fn(sp.Matrix([dyn.T.diff(dyn.dq[0])]))
        self.D = np.array(dyn.D.xreplace(values), dtype=float)
        self.B = np.array(dyn.B, dtype=float).reshape(-1)

    def M(self, q, dq=None):
        return np.array(self._M(q, np.zeros(self.n) if dq is None else dq), dtype=float)

    def C(self, q, dq):
        return np.array(self._C(q, dq), dtype=float)

    def G(self, q):
        return np.array(self._G(q, np.zeros(self.n)), dtype=float).reshape(-1)

    def Cdq(self, q, dq):
        return self.C(q, dq) @ np.asarray(dq, dtype=float)

    def forward(self, q, dq, tau, damping: bool = True):
        """Accelerations ``M^-1 (B tau - C dq - G - D dq)``; ``damping=False`` drops ``D``."""
        rhs = self.B * tau - self.Cdq(q, dq) - self.G(q)
        if damping:
            rhs = rhs - self.D @ dq
        return np.linalg.solve(self.M(q), rhs)

    def energy(self, q, dq) -> float:
        """Total energy ``T + U``, J."""
        return float(np.asarray(self._E(q, dq)).reshape(-1)[0])

    def arm_momentum(self, q, dq) -> float:
        """Angular momentum of the arm coordinate, ``p0 = dL/d dtheta0``, N m s."""
        return float(np.asarray(self._p0(q, dq)).reshape(-1)[0])
