"""Motor torque profiles (DESIGN.md §3) as piecewise-smooth segments with breakpoints.

SPEC is one of ``zero``, ``pulse:AMP:WIDTH`` (AMP for 0 <= t < WIDTH), ``step:AMP:T0`` (AMP
from T0 on), ``sine:AMP:FREQ_HZ`` and ``csv:FILE`` (columns ``t,tau``, zero-order hold).
On each segment ``tau(t) = offset + amp sin(2 pi freq t)``; segment boundaries are the
integration breakpoints: the solvers restart there instead of stepping across.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Segment:
    """``tau(t) = offset + amp sin(2 pi freq t)`` for ``start <= t < end``, N m."""

    start: float
    end: float
    offset: float
    amp: float = 0.0
    freq: float = 0.0

    def value(self, t):
        return self.offset + self.amp * np.sin(2 * np.pi * self.freq * np.asarray(t, float))


@dataclass(frozen=True)
class Torque:
    """A parsed SPEC: ordered, contiguous segments covering ``[0, inf)``."""

    spec: str
    segments: tuple

    def value(self, t):
        """Torque at times ``t`` (right-continuous at breakpoints), N m."""
        t = np.asarray(t, float)
        out = np.zeros_like(t)
        for s in self.segments:
            mask = (t >= s.start) & (t < s.end)
            out = np.where(mask, s.value(t), out)
        return out

    def pieces(self, t_final: float):
        """Segments clipped to ``[0, t_final]``: a list of (a, b, Segment) with a < b."""
        out = []
        for s in self.segments:
            a, b = max(s.start, 0.0), min(s.end, t_final)
            if b > a:
                out.append((a, b, s))
        return out


def _num(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"torque {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"torque {spec!r}: {what} must be finite")
    return value


def parse_torque(spec: str) -> Torque:
    """Parse a torque SPEC; malformed specs raise `InputError` with the expected forms."""
    kind, _, rest = spec.partition(":")
    inf = math.inf
    forms = "zero, pulse:AMP:WIDTH, step:AMP:T0, sine:AMP:FREQ_HZ, csv:FILE"
    if kind == "zero" and not rest:
        return Torque(spec, (Segment(0.0, inf, 0.0),))
    if kind == "csv":
        return _from_csv(spec, rest)
    args = rest.split(":") if rest else []
    if kind not in ("pulse", "step", "sine") or len(args) != 2:
        raise InputError(f"malformed torque spec {spec!r}; expected one of: {forms}")
    amp = _num(args[0], "AMP", spec)
    if kind == "pulse":
        width = _num(args[1], "WIDTH", spec)
        if width <= 0:
            raise InputError(f"torque {spec!r}: WIDTH must be > 0")
        return Torque(spec, (Segment(0.0, width, amp), Segment(width, inf, 0.0)))
    if kind == "step":
        t0 = _num(args[1], "T0", spec)
        if t0 < 0:
            raise InputError(f"torque {spec!r}: T0 must be >= 0")
        segs = (Segment(0.0, t0, 0.0), Segment(t0, inf, amp)) if t0 > 0 else (Segment(0.0, inf, amp),)
        return Torque(spec, segs)
    freq = _num(args[1], "FREQ_HZ", spec)
    if freq < 0:
        raise InputError(f"torque {spec!r}: FREQ_HZ must be >= 0")
    return Torque(spec, (Segment(0.0, inf, 0.0, amp, freq),))


def _from_csv(spec: str, path: str) -> Torque:
    if not path:
        raise InputError("torque csv:FILE needs a file name")
    try:
        with Path(path).open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"torque file {path!r}: {exc.strerror or exc}") from None
    if not rows or [c.strip() for c in rows[0]] != ["t", "tau"]:
        raise InputError(f"torque file {path!r} must start with the header 't,tau'")
    times, values = [], []
    for i, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != 2:
            raise InputError(f"torque file {path!r} line {i}: expected two columns t,tau")
        times.append(_num(row[0], f"t on line {i}", spec))
        values.append(_num(row[1], f"tau on line {i}", spec))
    if not times:
        raise InputError(f"torque file {path!r} has no data rows")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise InputError(f"torque file {path!r}: the times must be strictly increasing")
    if times[0] < 0:
        raise InputError(f"torque file {path!r}: times must be >= 0")
    segs = [Segment(0.0, times[0], 0.0)] if times[0] > 0 else []
    ends = times[1:] + [math.inf]
    segs += [Segment(a, b, v) for a, b, v in zip(times, ends, values)]
    return Torque(spec, tuple(segs))
