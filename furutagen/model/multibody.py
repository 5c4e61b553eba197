"""Pinocchio on a URDF: the multibody backend (the role SimMechanics plays in the paper).

Same method names as `furutagen.model.numeric.NumericModel`, so `check` can compare the two and
`simulate` can integrate either.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile

import numpy as np

from furutagen.core.errors import InputError


@contextlib.contextmanager
def _captured_stderr():
    """Collect what C++ code writes to file descriptor 2 (urdfdom prints its reasons there).

    Yields a list that holds the captured text, stripped, once the block has ended.
    """
    captured: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", "replace").strip())


def _first_reason(log: str) -> str:
    """urdfdom's first complaint ("Error:   Joint [j] ... limits\n   at line ..."), one line."""
    for line in log.splitlines():
        line = line.strip()
        if line.startswith("Error:"):
            return line[len("Error:"):].strip()
    return log.splitlines()[0].strip() if log else ""


class PinocchioModel:
    """Pinocchio on a URDF, with the same method names as `furutagen.model.numeric.NumericModel`."""

    def __init__(self, urdf_text: str, g: float):
        import pinocchio as pin

        self.pin = pin
        # urdfdom prints its reasons to stderr and raises a generic "not a valid URDF model":
        # capture them so that the user gets one line with the reason, not C++ log lines.
        try:
            with _captured_stderr() as log:
                self.model = pin.buildModelFromXML(urdf_text)
        except (RuntimeError, ValueError) as exc:
            reason = _first_reason(log[0] if log else "")
            raise InputError(f"Pinocchio cannot read the URDF: {reason or exc}") from None
        if log and log[0]:  # warnings on a URDF that loaded: pass them on, do not hide them
            print(log[0], file=sys.stderr)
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
