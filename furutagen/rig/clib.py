"""The generated C the rig runs: the plant (``furuta_dopri_segment``) and ``furuta_rig.c`` (the
device side of the protocol and the encoder emulation), through ctypes.

Both live in the generated library of the plant's structure (`furutagen.codegen.engine.load`,
compiled once per content hash); the structs below mirror ``furuta_rig.h`` and are checked
against ``furuta_rig_device_size()`` when the library is bound.
"""
from __future__ import annotations

import ctypes
import math
from functools import lru_cache

import numpy as np

from furutagen.core.errors import FurutaError, SolverError

MAX_FRAME = 38


class RigParser(ctypes.Structure):
    _fields_ = [("buf", ctypes.c_uint8 * MAX_FRAME), ("n", ctypes.c_size_t), ("since_us", ctypes.c_uint32),
                ("last_us", ctypes.c_uint32), ("rejected", ctypes.c_uint32), ("dropped", ctypes.c_uint32)]


class RigDevice(ctypes.Structure):
    """Mirror of furuta_rig_device (furuta_rig.h)."""

    _fields_ = [("watchdog_us", ctypes.c_uint32), ("u_max", ctypes.c_float),
                ("counts_per_rev", ctypes.c_uint32 * 2), ("counts", ctypes.c_int32 * 2), ("u", ctypes.c_float),
                ("armed", ctypes.c_uint8), ("tripped", ctypes.c_uint8), ("now_us", ctypes.c_uint32),
                ("last_rx_us", ctypes.c_uint32), ("trip_us", ctypes.c_uint32), ("trips", ctypes.c_uint32),
                ("tx_seq", ctypes.c_uint16), ("rx_seq", ctypes.c_uint16), ("rx_frames", ctypes.c_uint32),
                ("rx_gaps", ctypes.c_uint32), ("have_rx", ctypes.c_int), ("parser", RigParser)]


@lru_cache(maxsize=None)
def library(model: str, actuator: str):
    """The generated library of this plant structure with the rig functions bound."""
    from furutagen.codegen.engine import load

    lib = load(model, actuator)
    u8p, dev = ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(RigDevice)
    lib.furuta_rig_device_size.restype = ctypes.c_size_t
    if lib.furuta_rig_device_size() != ctypes.sizeof(RigDevice):
        raise FurutaError("generated C: furuta_rig_device differs from furutagen's ctypes mirror")
    lib.furuta_rig_crc16.argtypes = [u8p, ctypes.c_size_t]
    lib.furuta_rig_crc16.restype = ctypes.c_uint16
    lib.furuta_rig_encode.argtypes = [ctypes.c_uint16, ctypes.c_uint8, u8p, ctypes.c_size_t, u8p, ctypes.c_size_t]
    lib.furuta_rig_encode.restype = ctypes.c_size_t
    lib.furuta_rig_device_init.argtypes = [dev, ctypes.c_uint32, ctypes.c_float, ctypes.c_uint32, ctypes.c_uint32]
    lib.furuta_rig_device_init.restype = None
    for name in ("furuta_rig_device_receive",):
        getattr(lib, name).argtypes = [dev, u8p, ctypes.c_size_t, ctypes.c_uint32, u8p, ctypes.c_size_t]
        getattr(lib, name).restype = ctypes.c_size_t
    lib.furuta_rig_device_tick.argtypes = [dev, ctypes.c_uint32, u8p, ctypes.c_size_t]
    lib.furuta_rig_device_tick.restype = ctypes.c_size_t
    lib.furuta_rig_counts.argtypes = [ctypes.c_double, ctypes.c_double, ctypes.c_int, ctypes.c_uint32]
    lib.furuta_rig_counts.restype = ctypes.c_int32
    return lib


def _bytes_ptr(buf):
    return ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint8))


class DeviceSide:
    """``furuta_rig_device`` of the generated C: what a board's firmware runs, driven from Python.

    ``receive(data, now_us) -> reply bytes``, ``tick(now_us) -> reply bytes``; ``counts`` (2,) are
    the encoder counts the next STATE reports; ``u`` the output to apply.
    """

    def __init__(self, lib, watchdog_s: float, u_max: float, counts_per_rev=(2048, 2048)):
        self.lib = lib
        self.dev = RigDevice()
        lib.furuta_rig_device_init(ctypes.byref(self.dev), int(round(watchdog_s * 1e6)), float(u_max),
                                   int(counts_per_rev[0]), int(counts_per_rev[1]))
        self._out = (ctypes.c_uint8 * 4096)()

    def set_counts(self, c0: int, c1: int) -> None:
        self.dev.counts[0], self.dev.counts[1] = int(c0), int(c1)

    def receive(self, data: bytes, now_us: int) -> bytes:
        buf = (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
        n = self.lib.furuta_rig_device_receive(ctypes.byref(self.dev), _bytes_ptr(buf), len(data),
                                               now_us & 0xFFFFFFFF, _bytes_ptr(self._out), len(self._out))
        return bytes(self._out[:n])

    def tick(self, now_us: int) -> bytes:
        n = self.lib.furuta_rig_device_tick(ctypes.byref(self.dev), now_us & 0xFFFFFFFF, _bytes_ptr(self._out),
                                            len(self._out))
        return bytes(self._out[:n])

    @property
    def u(self) -> float:
        return float(self.dev.u)


class EncoderEmulation:
    """Angles -> counts as ``furuta_rig_counts`` computes them (the C the virtual rig runs).

    counts_j = round(sign_j (theta_j - zero_j) N_j / (2 pi)), in furutagen's angles.
    """

    def __init__(self, lib, counts_per_rev=(2048, 2048), signs=(1, -1), zeros=(0.0, math.pi)):
        self.lib, self.n, self.signs, self.zeros = lib, tuple(counts_per_rev), tuple(signs), tuple(zeros)

    def counts(self, q) -> tuple[int, int]:
        return tuple(int(self.lib.furuta_rig_counts(float(q[j]), float(self.zeros[j]), int(self.signs[j]),
                                                    int(self.n[j]))) for j in range(2))


class PlantStepper:
    """The generated plant advanced interval by interval under a held input (``furuta_dopri_segment``).

    ``x`` (4,) furutagen's state at time ``t``; ``advance(t_to, u)`` integrates [t, t_to] with u held.
    """

    def __init__(self, plant, x0, rtol: float = 1e-10, atol: float = 1e-10):
        from furutagen.codegen.engine import CEngine

        self.engine = CEngine(plant, rtol, atol, 10_000_000, method="dopri")
        self.x = np.array(x0, dtype=float)
        self.t = 0.0

    def advance(self, t_to: float, u: float) -> None:
        from furutagen.sim.torque import Segment

        if t_to <= self.t:
            return
        _, x, _ = self.engine.integrate(self.x, self.t, t_to, Segment(self.t, t_to, float(u)), np.array([t_to]))
        if not np.all(np.isfinite(x)):
            raise SolverError(f"the simulated plant became non-finite at t = {t_to:.6g} s")
        self.x, self.t = x, float(t_to)
