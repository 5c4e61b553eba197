"""Devices: ``open / read / write / safe / close`` on a simulated plant, a serial board or a QUBE.

``read() -> (t, counts0, counts1)``: the time of the reading (s, the device's clock) and the raw
encoder counts of the arm and the pendulum; ``write(u)``: the output in the actuator's unit;
``safe() -> bool``: zero output (idempotent; True when the zero was delivered). A device is a
context manager: leaving the ``with`` block by any path — the end, an exception, SIGINT or
SIGTERM — writes zero first (``zeroed`` records whether it was delivered); the two signals
raise `Interrupted` after the zero is written.

Backends (`parse_device` reads ``--device``):

``sim``            the generated C plant (``furuta_dopri_segment``), encoder counts from
                   ``furuta_rig_counts``; a measurement delay, an input latency and seeded count
                   noise; on a virtual clock (as fast as possible) or scaled real time.
``serial:PATH[:BAUD]``  a board speaking the protocol of `furutagen.rig.protocol` (pyserial).
``quanser[:BOARD]``     Quanser's HIL API (``quanser.hardware``), ``qube_servo2_usb`` by default.
                   Untested here (no hardware, no SDK): kept thin, on the same interface.
"""
from __future__ import annotations

import math
import os
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from furutagen.core.errors import FurutaError, InputError
from furutagen.rig import protocol


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; the output was zeroed before this was raised."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class SafetyTrip(FurutaError):
    """A breach of the safety envelope or of the link (exit 1, one line)."""

    exit_code = 1


class VirtualClock:
    """Simulated time: ``sleep_until`` jumps there at once (a run as fast as possible)."""

    virtual = True
    speed = None

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, float(t))


class RealClock:
    """Wall time scaled by ``speed`` (1: real time; 0.1: the device's second lasts 10 s)."""

    virtual = False

    def __init__(self, speed: float = 1.0):
        if not (math.isfinite(speed) and 0 < speed <= 1000):
            raise InputError(f"--speed must lie in (0, 1000] (or max for a simulation), got {speed!r}")
        self.speed = float(speed)
        self._t0 = time.perf_counter()

    def now(self) -> float:
        return (time.perf_counter() - self._t0) * self.speed

    def sleep_until(self, t: float) -> None:
        wait = (t - self.now()) / self.speed
        if wait > 0:
            time.sleep(wait)


class Device:
    """The interface (see the module docstring). Subclasses implement the five methods."""

    kind = "device"
    clock = None
    counts_per_rev = None      # (arm, pendulum) if the device knows it, else None
    u_max = math.inf           # the device's own output limit

    def open(self) -> None:
        raise NotImplementedError

    def read(self):
        raise NotImplementedError

    def write(self, u: float) -> None:
        raise NotImplementedError

    def safe(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": self.kind}

    def __enter__(self):
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._on_signal)
        try:
            self.open()
        except BaseException:
            self._restore()
            raise
        return self

    # The signal the context's handler saw: the loop raises it again if its exception was lost
    # (a handler that runs inside a garbage collector's callback or a ``__del__`` has its
    # exception printed and dropped by Python; the output is zeroed, but the loop would go on).
    signalled = None

    def _on_signal(self, signum, frame):
        self._quiet_safe()
        self.signalled = signum
        raise Interrupted(signum)

    zeroed = None              # after the context exits: whether its last zero was delivered

    def _quiet_safe(self):
        try:
            self.zeroed = bool(self.safe())
        except Exception:  # noqa: BLE001 - zeroing must never raise on an exit path
            self.zeroed = False

    def _restore(self):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def __exit__(self, exc_type, exc, tb):
        try:
            self._quiet_safe()
            self.close()
        finally:
            self._restore()
        return False


# ---------------------------------------------------------------------------------------- sim

@dataclass
class SimOptions:
    """The simulated rig: its plant's initial state, encoders, timing and noise."""

    x0: tuple = (0.0, math.pi, 0.0, 0.0)     # furutagen's state
    counts_per_rev: tuple = (2048, 2048)
    signs: tuple = (1, -1)                   # furutagen's signs of the counts (a QUBE's)
    zeros: tuple = (0.0, math.pi)            # angles that read 0 counts (arm 0, pendulum hanging)
    delay: float = 0.0                       # s: a reading shows the plant this long ago
    latency: float = 0.0                     # s: a written input acts this much later
    noise: float = 0.0                       # counts: std of Gaussian count noise (rounded)
    seed: int = 1
    speed: float | None = None               # None: as fast as possible; else RealClock(speed)
    extra: dict = field(default_factory=dict)
    #: how the options are spelled on the command line: run's --sim-delay, rig's --delay
    option_prefix: str = "--sim-"

    def check(self):
        for name in ("delay", "latency", "noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 10):
                raise InputError(f"{self.option_prefix}{name} must lie in [0, 10], got {v!r}")


class SimDevice(Device):
    """The generated C plant as a device (see the module docstring)."""

    kind = "sim"

    def __init__(self, plant, options: SimOptions | None = None):
        from furutagen.rig.clib import EncoderEmulation, library

        self.plant = plant
        self.opt = options or SimOptions()
        self.opt.check()
        self.clock = VirtualClock() if self.opt.speed is None else RealClock(self.opt.speed)
        self.counts_per_rev = tuple(self.opt.counts_per_rev)
        self.u_max = plant.params.u_max
        lib = library(plant.model, plant.actuator)
        self.encoders = EncoderEmulation(lib, self.opt.counts_per_rev, self.opt.signs, self.opt.zeros)
        self.stepper = None

    def open(self) -> None:
        from furutagen.rig.clib import PlantStepper

        self.stepper = PlantStepper(self.plant, self.opt.x0)
        self.rng = np.random.default_rng(self.opt.seed)
        self.pending = deque()     # (time it acts, u)
        self.u_now = 0.0
        self.truth = np.array(self.opt.x0, dtype=float)

    def _advance(self, t: float) -> None:
        while self.pending and self.pending[0][0] <= t:
            ta, u = self.pending.popleft()
            self.stepper.advance(ta, self.u_now)
            self.u_now = u
        self.stepper.advance(t, self.u_now)

    def read(self):
        t = self.clock.now()
        self._advance(max(0.0, t - self.opt.delay))
        self.truth = self.stepper.x.copy()
        c = np.array(self.encoders.counts(self.truth[:2]), dtype=np.int64)
        if self.opt.noise > 0:
            c = c + np.round(self.rng.normal(0.0, self.opt.noise, 2)).astype(np.int64)
        return t, int(c[0]), int(c[1])

    def write(self, u: float) -> None:
        u = float(np.clip(u, -self.u_max, self.u_max))
        self.pending.append((self.clock.now() + self.opt.latency, u))

    def safe(self) -> bool:
        if self.stepper is not None:
            self.pending.append((self.clock.now() + self.opt.latency, 0.0))
        return True

    def close(self) -> None:
        pass

    def describe(self) -> dict:
        o = self.opt
        return {"kind": self.kind, "plant": self.plant.describe(), "parameters": self.plant.params.as_json(),
                "x0": list(o.x0),
                "counts_per_rev": list(o.counts_per_rev), "signs_furutagen": list(o.signs),
                "zero_angles_rad": list(o.zeros), "measurement_delay_s": o.delay, "input_latency_s": o.latency,
                "count_noise_std": o.noise, "seed": o.seed,
                "clock": "virtual (as fast as possible)" if o.speed is None else f"real time x {o.speed:g}",
                "integrator": "generated C furuta_dopri_segment, rtol = atol = 1e-10, input held between writes"}


# ------------------------------------------------------------------------------------- serial

@dataclass
class LinkStats:
    """What the host counted on the link (summary.json's ``link``)."""

    frames_sent: int = 0
    frames_received: int = 0
    host_rejected: int = 0          # device frames with a bad LEN or CRC (host parser)
    host_dropped_bytes: int = 0
    device_seq_gaps: int = 0        # device SEQ jumps seen by the host
    lost_host_frames: int = 0       # host frames the device did not count (from STATE rx counts)
    device_rejected: int = 0        # host frames the device rejected (its count)
    unexpected_frames: int = 0      # valid frames that were not the reply waited for
    reply_timeouts: int = 0

    def to_json(self) -> dict:
        return dict(self.__dict__)


#: Wall seconds a lockstep host waits for a reply (the link watchdog then guards a dead rig only).
LOCKSTEP_REPLY_TIMEOUT = 2.0
#: The device's clock counts microseconds in a u32: a reading below the previous one is a wrap
#: only when the previous one lay within this much of the top (and the new one as near the
#: bottom); any other step back, or a step ahead by more, is a glitch of the device's clock.
CLOCK_WRAP_WINDOW_US = 10_000_000


class SerialDevice(Device):
    """A board speaking furutagen's serial protocol (`furutagen.rig.protocol`) over pyserial."""

    kind = "serial"

    def __init__(self, path: str, baud: int = 921600, speed: float | None = 1.0, reply_timeout: float = 0.05):
        self.path, self.baud = path, int(baud)
        # speed None: a virtual host clock whose time the READs carry (a lockstep virtual rig)
        self.clock = VirtualClock() if speed is None else RealClock(speed)
        self.reply_timeout = float(reply_timeout)      # device seconds
        self.port = None
        self.stats = LinkStats()
        self.parser = protocol.Parser()
        self.seq = 0
        self.info = None
        self._last_dev_seq = None
        self._t_wrap = 0
        self._last_t_us = None
        self._rx_offset = None
        self.last_seqs = None
        self._last_read_seq = None

    def _wall(self, device_seconds: float) -> float:
        if self.clock.virtual:       # lockstep: the reply comes when the rig process gets the CPU
            return max(device_seconds, LOCKSTEP_REPLY_TIMEOUT)
        return device_seconds / self.clock.speed

    def open(self) -> None:
        try:
            import serial
        except ImportError:
            raise InputError("--device serial needs pyserial: pip install pyserial "
                             "(or pip install 'furutagen[rig]')") from None
        try:
            self.port = serial.Serial(self.path, self.baud, timeout=0,
                                      write_timeout=max(1.0, self._wall(self.reply_timeout)))
        except (serial.SerialException, OSError, ValueError) as exc:
            raise InputError(f"cannot open serial device {self.path!r}: {exc}") from None
        self.port.reset_input_buffer()
        self.info = self._parse(protocol.parse_info,
                                self._request(protocol.HELLO, b"", protocol.INFO, timeout=2.0))
        if self.info.version != protocol.VERSION:
            raise InputError(f"{self.path}: the device speaks protocol version {self.info.version}, "
                             f"furutagen {protocol.VERSION}")
        self._check_info(self.info)
        self.counts_per_rev = self.info.counts_per_rev
        self.u_max = self.info.u_max
        state = self._parse(protocol.parse_state,
                            self._request(protocol.ARM, b"", protocol.STATE, timeout=2.0))
        self._rx_offset = (state.rx_frames - self.stats.frames_sent) & 0xFFFF   # frames before ours
        if not state.armed:
            raise SafetyTrip(f"{self.path}: the device did not arm")

    def _parse(self, parse, frame):
        """``parse(frame.body)``; a body of the wrong size is a link fault (`SafetyTrip`)."""
        try:
            return parse(frame.body)
        except protocol.FrameError as exc:
            raise SafetyTrip(f"link: {self.path} sent a bad frame (SEQ {frame.seq}): {exc}") from None

    def _check_info(self, info) -> None:
        """The device's INFO reply must describe a usable device; its values are named as the
        device's (the user typed none of them)."""
        bad = []
        if not all(4 <= n <= 10**9 for n in info.counts_per_rev):
            bad.append(f"counts per revolution {tuple(info.counts_per_rev)} (each must lie in [4, 1e9])")
        if not (math.isfinite(info.u_max) and info.u_max > 0):
            bad.append(f"output limit u_max {info.u_max!r} (must be finite and > 0)")
        if not info.watchdog_s > 0:
            bad.append(f"watchdog window {1e3 * info.watchdog_s:g} ms (must be > 0)")
        if bad:
            raise SafetyTrip(f"link: the device's INFO reply on {self.path} gives an unusable "
                             + "; ".join(bad))

    def _send(self, kind: int, body: bytes = b"") -> int:
        seq = self.seq
        try:
            self.port.write(protocol.encode(seq, kind, body))
        except OSError as exc:     # pyserial's SerialException is an OSError
            raise SafetyTrip(f"link: writing to {self.path} failed: {exc}") from None
        self.seq = (self.seq + 1) & 0xFFFF
        self.stats.frames_sent += 1
        return seq

    def _request(self, kind, body, want, timeout=None):
        seq = self._send(kind, body)
        self._last_read_seq = seq
        deadline = time.perf_counter() + self._wall(self.reply_timeout if timeout is None else timeout)
        while True:
            for f in self.parser.feed(self._read_some(deadline)):
                self._count(f)
                if f.kind == want and (want != protocol.STATE
                                       or self._parse(protocol.parse_state, f).echo == seq):
                    self._sync_stats()
                    return f
                self.stats.unexpected_frames += 1
            if time.perf_counter() >= deadline:
                self.stats.reply_timeouts += 1
                self.parser.reset()
                self._sync_stats()
                raise SafetyTrip(f"link: no reply from {self.path} within "
                                 f"{1e3 * (self.reply_timeout if timeout is None else timeout):.3g} ms")

    def _read_some(self, deadline) -> bytes:
        # select + os.read on the port's descriptor: pyserial re-configures the tty (tcsetattr)
        # whenever its timeout changes, which a per-reply deadline would do at every sample
        import os
        import select

        fd = self.port.fileno()
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.perf_counter()))
            return os.read(fd, 4096) if ready else b""
        except OSError as exc:
            raise SafetyTrip(f"link: reading {self.path} failed: {exc.strerror or exc}") from None

    def _count(self, f):
        self.stats.frames_received += 1
        if self._last_dev_seq is not None and f.seq != (self._last_dev_seq + 1) & 0xFFFF:
            self.stats.device_seq_gaps += 1
        self._last_dev_seq = f.seq

    def _sync_stats(self):
        self.stats.host_rejected = self.parser.rejected
        self.stats.host_dropped_bytes = self.parser.dropped

    def read(self):
        host_us = int(self.clock.now() * 1e6)
        f = self._request(protocol.READ, protocol.read_body(host_us), protocol.STATE)
        s = self._parse(protocol.parse_state, f)
        expected = (self.stats.frames_sent + self._rx_offset) & 0xFFFF
        self.stats.lost_host_frames = (expected - s.rx_frames) & 0xFFFF
        self.stats.device_rejected = s.rx_rejected
        if s.tripped:
            raise SafetyTrip(f"link: the device's watchdog tripped (no host frame within its "
                             f"{1e3 * self.info.watchdog_s:.3g} ms window); its output is zero")
        if not s.armed:
            raise SafetyTrip("link: the device is no longer armed; its output is zero")
        self._advance_clock(s.time_us)
        self.last_state = s
        self.last_seqs = (self._last_read_seq, f.seq)     # (the READ's SEQ, the STATE's SEQ)
        return (self._t_wrap + s.time_us) * 1e-6, s.counts[0], s.counts[1]

    def _advance_clock(self, t_us: int) -> None:
        """Follow the device's u32 microsecond clock across a wrap; a step back that is not a
        wrap, no step, or a jump ahead beyond `CLOCK_WRAP_WINDOW_US` is a link fault."""
        last = self._last_t_us
        if last is not None:
            top = 1 << 32
            if t_us < last and last >= top - CLOCK_WRAP_WINDOW_US and t_us < CLOCK_WRAP_WINDOW_US:
                self._t_wrap += top                       # the device's u32 microseconds wrapped
            elif t_us <= last:
                raise SafetyTrip(f"link: the device's clock went from {last} us to {t_us} us "
                                 f"({'no step' if t_us == last else 'a step back'}, not a wrap of its u32 "
                                 "microseconds): its timestamps cannot be trusted")
            elif t_us - last > CLOCK_WRAP_WINDOW_US:
                raise SafetyTrip(f"link: the device's clock jumped ahead by {(t_us - last) * 1e-6:.6g} s "
                                 f"between two readings ({last} us to {t_us} us)")
        self._last_t_us = t_us

    def write(self, u: float) -> None:
        self._send(protocol.SET, protocol.set_body(float(u)))

    def safe(self) -> bool:
        if self.port is None:
            return False
        ok = True
        for kind, body in ((protocol.SET, protocol.set_body(0.0)), (protocol.SAFE, b"")):
            try:
                self._send(kind, body)
            except Exception:  # noqa: BLE001 - a broken link: the device's watchdog zeroes it
                ok = False
        try:
            self.port.flush()
        except Exception:  # noqa: BLE001
            ok = False
        return ok

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            finally:
                self.port = None

    def describe(self) -> dict:
        i = self.info
        return {"kind": self.kind, "path": self.path, "baud": self.baud,
                "clock": "virtual (lockstep)" if self.clock.virtual else f"real time x {self.clock.speed:g}",
                "reply_timeout_s": self.reply_timeout,
                "device": None if i is None else {"protocol_version": i.version,
                                                  "counts_per_rev": list(i.counts_per_rev),
                                                  "watchdog_s": i.watchdog_s, "u_max": i.u_max}}


# ------------------------------------------------------------------------------------ quanser

class QuanserDevice(Device):
    """A Quanser QUBE through the HIL Python API. UNTESTED here (no hardware, no SDK): encoder
    channels 0 (arm) and 1 (pendulum), analog output 0 (motor voltage), digital output 0 (the
    amplifier enable)."""

    kind = "quanser"
    BOARDS = ("qube_servo2_usb", "qube_servo3_usb")

    def __init__(self, board: str = "qube_servo2_usb", identifier: str = "0"):
        if board not in self.BOARDS:
            raise InputError(f"--device quanser:BOARD: BOARD is one of {', '.join(self.BOARDS)}, got {board!r}")
        try:
            from quanser.hardware import HIL  # noqa: F401
        except ImportError:
            raise InputError("--device quanser needs Quanser's HIL Python API (quanser.hardware): install "
                             "the Quanser SDK and its Python wheels (quanser-api)") from None
        self.board, self.identifier = board, identifier
        self.clock = RealClock(1.0)
        self.counts_per_rev = (2048, 2048)
        self.card = None

    def open(self) -> None:
        from quanser.hardware import HIL

        self.card = HIL()
        self.card.open(self.board, self.identifier)
        self._enc = np.array([0, 1], dtype=np.uint32)
        self._ao = np.array([0], dtype=np.uint32)
        self._counts = np.zeros(2, dtype=np.int32)
        self.card.write_digital(np.array([0], dtype=np.uint32), 1, np.array([1], dtype=np.int8))

    def read(self):
        self.card.read_encoder(self._enc, 2, self._counts)
        return self.clock.now(), int(self._counts[0]), int(self._counts[1])

    def write(self, u: float) -> None:
        self.card.write_analog(self._ao, 1, np.array([float(u)], dtype=np.float64))

    def safe(self) -> bool:
        if self.card is None:
            return False
        self.card.write_analog(self._ao, 1, np.array([0.0], dtype=np.float64))
        return True

    def close(self) -> None:
        if self.card is not None:
            try:
                self.card.write_digital(np.array([0], dtype=np.uint32), 1, np.array([0], dtype=np.int8))
            finally:
                self.card.close()
                self.card = None

    def describe(self) -> dict:
        return {"kind": self.kind, "board": self.board, "identifier": self.identifier,
                "tested": "no: written against Quanser's HIL Python API without hardware"}


def parse_device(spec: str):
    """``--device`` -> (kind, arguments). sim | serial:PATH[:BAUD] | quanser[:BOARD]."""
    spec = (spec or "").strip()
    if spec == "sim":
        return "sim", {}
    if spec.startswith("serial:"):
        # BAUD is what follows the last colon when it is all digits (a sign counts: -9600 is a
        # baud typed wrong, not part of the path); anything else belongs to the PATH
        form = "the form is serial:PATH[:BAUD], BAUD the digits after the last ':'"
        rest = spec[len("serial:"):]
        path, baud = rest, 921600
        head, sep, tail = rest.rpartition(":")
        if sep and not tail:
            raise InputError(f"--device {spec!r} ends in ':' with no baud rate; {form}")
        if sep and tail.lstrip("+-").isdigit():
            path, baud = head, int(tail)
        if not path:
            raise InputError("--device serial:PATH[:BAUD] needs a PATH (e.g. serial:/dev/ttyUSB0:921600)")
        if not 300 <= baud <= 20_000_000:
            raise InputError(f"--device serial baud rate must be a positive integer in [300, 2e7], got {tail}")
        if not os.path.exists(path):
            raise InputError(f"cannot open serial device {path!r}: no such file; {form}")
        return "serial", {"path": path, "baud": baud}
    if spec == "quanser" or spec.startswith("quanser:"):
        return "quanser", {"board": spec.partition(":")[2] or "qube_servo2_usb"}
    raise InputError(f"unknown --device {spec!r}; choose sim, serial:PATH[:BAUD] or quanser[:BOARD]")
