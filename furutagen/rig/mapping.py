"""Raw encoder counts -> angles: the one explicit map from what a rig reads to furutagen's state.

For joint j (0 arm, 1 pendulum) with N_j counts per revolution, sign s_j and zero angle z_j::

    theta_j = z_j + s_j * 2 pi * (counts_j - offset_j) / N_j          (furutagen's convention)

- ``z_0 = 0``: the arm reads 0 counts at its zero; ``z_1 = pi`` with ``zero="hanging"`` (the
  pendulum read 0 counts hanging, as a QUBE's encoder does at power-up) or ``0`` with
  ``zero="upright"``.
- ``s_j = +1`` when the counts grow with furutagen's angle. The command line gives the signs in
  the chosen ``--convention`` (``--encoder-sign``); a QUBE counts counter-clockwise positive, which
  is Quanser's ``+1,+1`` (alpha = -theta1), i.e. furutagen's ``(+1, -1)``: the default.
- ``offset_j``: counts subtracted first; 0, or set by homing (`furutagen.rig.safety.home`).

The estimator and the controller work in furutagen's convention; the log is written in the
chosen one (`furutagen.model.conventions`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from furutagen.core.errors import InputError

QUBE_COUNTS = 2048          # QUBE-Servo 2: 512-line encoders in quadrature
QUBE_SIGNS = (1, -1)        # furutagen's signs of a QUBE's counts (counter-clockwise positive)
ZEROS = {"hanging": math.pi, "upright": 0.0}


@dataclass(frozen=True)
class EncoderMap:
    """counts (2,) -> q (2,) = (theta0, theta1), rad, furutagen's convention (see the module)."""

    counts_per_rev: tuple = (QUBE_COUNTS, QUBE_COUNTS)
    signs: tuple = QUBE_SIGNS
    zero: str = "hanging"
    offsets: tuple = (0, 0)

    def __post_init__(self):
        for n in self.counts_per_rev:
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 4 <= n <= 10**9:
                raise InputError(f"--counts-per-rev must be integers in [4, 1e9], got {n!r}")
        if any(s not in (1, -1) for s in self.signs):
            raise InputError(f"--encoder-sign must be +1 or -1 per joint, got {self.signs!r}")
        if self.zero not in ZEROS:
            raise InputError(f"--zero must be hanging or upright, got {self.zero!r}")

    @property
    def zeros(self) -> tuple:
        return (0.0, ZEROS[self.zero])

    @property
    def resolution(self) -> np.ndarray:
        """(2,) rad per count."""
        return 2 * math.pi / np.array(self.counts_per_rev, dtype=float)

    def angles(self, counts) -> np.ndarray:
        """(2,) furutagen angles of the raw ``counts`` (2,)."""
        c = np.asarray(counts, dtype=float) - np.asarray(self.offsets, dtype=float)
        return np.asarray(self.zeros) + np.asarray(self.signs, dtype=float) * c * self.resolution

    def counts(self, q) -> np.ndarray:
        """The inverse: the counts (2,) that read as the angles ``q`` (2,), rounded."""
        c = (np.asarray(q, dtype=float) - np.asarray(self.zeros)) / self.resolution
        return np.round(c * np.asarray(self.signs)).astype(np.int64) + np.asarray(self.offsets, dtype=np.int64)

    def homed(self, counts) -> "EncoderMap":
        """This map re-zeroed so that ``counts`` read as the arm at 0 and the pendulum at its zero."""
        return replace(self, offsets=tuple(int(c) for c in counts))

    def describe(self) -> dict:
        return {"counts_per_rev": list(self.counts_per_rev), "signs_furutagen": list(self.signs),
                "zero": self.zero, "zero_angles_rad": list(self.zeros), "offsets": list(self.offsets),
                "resolution_rad": self.resolution.tolist(),
                "formula": "theta_j = zero_j + sign_j * 2 pi (counts_j - offset_j) / counts_per_rev_j"}


def signs_from_convention(text: str | None, convention) -> tuple:
    """``--encoder-sign S0,S1`` given in ``convention`` -> furutagen's signs (default: a QUBE's)."""
    if text is None:
        return QUBE_SIGNS
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 2 or any(v not in (1, -1) for v in values):
        raise InputError(f"--encoder-sign expects two signs S0,S1 each +1 or -1, got {text!r}")
    conv = np.array(convention.signs[:2])
    return tuple(int(v) for v in np.array(values) * conv)


def parse_counts(text: str | None) -> tuple:
    """``--counts-per-rev N`` or ``N0,N1`` -> (N0, N1)."""
    if text is None:
        return (QUBE_COUNTS, QUBE_COUNTS)
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        raise InputError(f"--counts-per-rev expects an integer or two, N or N0,N1, got {text!r}") from None
    if len(values) == 1:
        values *= 2
    if len(values) != 2:
        raise InputError(f"--counts-per-rev expects N or N0,N1, got {text!r}")
    return tuple(values)
