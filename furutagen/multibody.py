"""Pinocchio on a URDF: the multibody backend (the role SimMechanics plays in the paper).

Same method names as `furutagen.numeric.NumericModel`, so `check` can compare the two and
`simulate` can integrate either.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError


class PinocchioModel:
    """Pinocchio on a URDF, with the same method names as `furutagen.numeric.NumericModel`."""

    def __init__(self, urdf_text: str, g: float):
        import pinocchio as pin

        self.pin = pin
        try:
            self.model = pin.buildModelFromXML(urdf_text)
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"Pinocchio cannot read the URDF: {exc}") from None
        self.model.gravity.linear = np.array([0.0, 0.0, -g])
        self.data = self.model.createData()
        self.n = self.model.nv
        # Continuous joints carry (cos, sin) in Pinocchio's q; revolute ones the angle itself.
        self._nq = [j.nq for j in self.model.joints[1:]]

    def _q(self, q):
        out = []
        for angle, nq in zip(q, self._nq):
            out += [np.cos(angle), np.sin(angle)] if nq == 2 else [angle]
        return np.array(out)

    def M(self, q, dq=None):
        M = self.pin.crba(self.model, self.data, self._q(q)).copy()
        return np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle

    def C(self, q, dq):
        return self.pin.computeCoriolisMatrix(self.model, self.data, self._q(q), np.asarray(dq)).copy()

    def G(self, q):
        return self.pin.computeGeneralizedGravity(self.model, self.data, self._q(q)).copy()

    def Cdq(self, q, dq):
        qq, v = self._q(q), np.asarray(dq, float)
        return (self.pin.nonLinearEffects(self.model, self.data, qq, v)
                - self.pin.computeGeneralizedGravity(self.model, self.data, qq))

    def aba(self, q, dq, torques):
        """Accelerations for joint torques ``torques`` (n,)."""
        return self.pin.aba(self.model, self.data, self._q(q), np.asarray(dq, float),
                            np.asarray(torques, float)).copy()

    def forward(self, q, dq, tau, damping: bool = False):
        """Accelerations with the motor torque ``tau`` on the first joint (no damping)."""
        torque = np.zeros(self.n)
        torque[0] = tau
        return self.aba(q, dq, torque)
