"""The rig's periodic loop: read counts, map, estimate, control (or play an input), saturate, write.

Timing is deadline-driven: sample k is due at the absolute time ``t_start + k dt`` of the device's
clock (`furutagen.rig.devices`), never ``sleep(dt)`` after the previous sample, so compute time
and sleep overshoot do not accumulate. A sample that starts after the *next* deadline skips the
slots it missed (they are counted: ``missed``) and the loop resumes on the grid. Per sample the
log keeps the wake time, the period since the previous sample, the lateness against its
deadline and the compute time (read to write, on the loop's clock and on the wall clock);
`timing_summary` condenses them (p50 / p99 / max of the period jitter ``|period - dt|``).

Safety (`Envelope`): every sample checks the measured arm angle against ``arm_limit``, the
estimated rates against ``rate_limit`` and the controller's output for a finite value; the output
is always clipped to ``u_max``. A breach, a link failure (`SafetyTrip` from the device) or an
interrupt (`Interrupted`) zeroes the output at once; the record keeps every completed sample
and ends with the zero that was sent, its mode (``tripped``, ``interrupted``) and the reason.

Rates come from the device's timestamps: the ``diff`` estimator differences over the interval
the device's clock measured (`furutagen.rig.estimators.TimedDifference`), so a reading that came
late is not taken as one period's motion; a sample whose device interval is off the period by
more than half of it is counted (``off_period_samples`` in the timing summary).

Garbage collection: on a real-time clock the loop runs with the objects that existed before it
frozen (`gc.freeze`, which moves them aside in constant time). Python's full
collection otherwise walks every object the host has imported (CasADi, sympy, matplotlib: about
30 ms on the project's machine), and one such pause inside a sample tripped the virtual rig's
20 ms watchdog at 500 Hz on an idle machine. The collections that still run, and the longest, are
in the timing summary (``gc``).
"""
from __future__ import annotations

import gc
import math
import time
from collections import deque
from dataclasses import dataclass, field
from signal import SIGINT, SIGTERM, Signals      # by name: run_loop's ``signal`` is an input signal

import numpy as np

from furutagen.core.errors import InputError, SolverError
from furutagen.core.signals import Terminated, interrupt_behind
from furutagen.rig.devices import Interrupted, SafetyTrip


#: The window (sample slots) over which missed deadlines are counted against `Envelope.miss_limit`.
MISS_WINDOW = 100


@dataclass(frozen=True)
class Envelope:
    """The safety envelope (rad, rad/s, the input's unit; ``miss_limit``: missed deadlines
    allowed in any `MISS_WINDOW` consecutive slots of a real-time run before it trips, since a
    controller designed for its period does not hold what it was designed to when the loop keeps
    slipping; `MISS_WINDOW` never trips)."""

    arm_limit: float = 2 * math.pi
    rate_limit: float = 100.0
    u_max: float = math.inf
    miss_limit: int = 10

    def __post_init__(self):
        # the trips are what stops a motor that runs away: an infinite limit (inf) would switch one
        # off, so the arm and rate limits must be finite; u_max may be inf (a plant without an input
        # limit: the device's own clamp still applies, see `furutagen run`)
        for name, unit, finite in (("arm_limit", "rad", True), ("rate_limit", "rad/s", True),
                                   ("u_max", "the input's unit", False)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and v > 0 and not math.isnan(v) and (math.isfinite(v) or not finite)
            if not ok:
                what = "a finite positive number" if finite else "> 0"
                raise InputError(f"--{name.replace('_', '-')} must be {what} ({unit}), got {v!r}")
        if isinstance(self.miss_limit, bool) or not isinstance(self.miss_limit, int) \
                or not 1 <= self.miss_limit <= MISS_WINDOW:
            raise InputError(f"--miss-limit must be an integer in [1, {MISS_WINDOW}] (missed deadlines in "
                             f"{MISS_WINDOW} slots; {MISS_WINDOW} never trips), got {self.miss_limit!r}")

    def breach(self, q, x_hat) -> str | None:
        """The reason the state ``q`` (2,) / ``x_hat`` (4,) leaves the envelope, or None."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(x_hat))):
            return "the measured state is not finite"
        if abs(q[0]) > self.arm_limit:
            return f"arm angle {q[0]:.4g} rad beyond --arm-limit {self.arm_limit:g} rad"
        for name, v in (("arm", x_hat[2]), ("pendulum", x_hat[3])):
            if abs(v) > self.rate_limit:
                return f"{name} rate {v:.4g} rad/s beyond --rate-limit {self.rate_limit:g} rad/s"
        return None

    def slipping(self, misses, k: int, dt: float) -> str | None:
        """The reason the loop trips at slot ``k`` for the missed slots ``misses`` (a deque of
        slot numbers, oldest first; those before the window are dropped here), or None."""
        while misses and misses[0] <= k - MISS_WINDOW:
            misses.popleft()
        if len(misses) <= self.miss_limit or self.miss_limit >= MISS_WINDOW:
            return None
        return (f"the loop could not keep its {dt * 1e3:g} ms period: {len(misses)} of the last {MISS_WINDOW} "
                f"deadlines missed (--miss-limit {self.miss_limit}); give a longer --control-dt, or run "
                f"with fewer other jobs on this machine")

    def to_json(self) -> dict:
        return {**{k: (None if math.isinf(v) else v) for k, v in
                   (("arm_limit", self.arm_limit), ("rate_limit", self.rate_limit), ("u_max", self.u_max))},
                "miss_limit": self.miss_limit, "miss_window": MISS_WINDOW}


@dataclass(frozen=True)
class Kick:
    """An open-loop pulse ``u`` for ``seconds`` before the controller takes over (a pendulum at rest
    hanging gives the energy swing-up nothing to pump)."""

    u: float
    seconds: float

    def to_json(self) -> dict:
        return {"u": self.u, "seconds": self.seconds}


class HeldInput:
    """An open-loop input ``u(t)`` held from each sample of a ``t,u`` table to the next (what
    ``excite`` writes); 0 before the first sample and after the last."""

    kind = "input"

    def __init__(self, t, u, source: str):
        self.t, self.u, self.source = np.asarray(t, float), np.asarray(u, float), source

    def __call__(self, t: float) -> float:
        if t < self.t[0] - 1e-12 or t > self.t[-1] + 1e-12:
            return 0.0
        i = int(np.searchsorted(self.t, t + 1e-12, side="right")) - 1
        return float(self.u[max(i, 0)])

    @property
    def duration(self) -> float:
        return float(self.t[-1])


@dataclass
class Record:
    """Per-sample columns of a run (lists while it runs); see `furutagen.rig.logs` for the CSV."""

    t: list = field(default_factory=list)           # s, the reading's time, from the first reading
    t_host: list = field(default_factory=list)      # s, the loop clock at the wake, from the start
    counts: list = field(default_factory=list)      # (2,) raw counts
    q: list = field(default_factory=list)           # (2,) measured angles, furutagen's convention
    x_hat: list = field(default_factory=list)       # (4,) the estimator's state
    u: list = field(default_factory=list)           # the applied input (after saturation)
    u_cmd: list = field(default_factory=list)       # what the controller asked for
    mode: list = field(default_factory=list)
    period: list = field(default_factory=list)      # s since the previous sample (nan first)
    late: list = field(default_factory=list)        # s the wake came after its deadline
    compute: list = field(default_factory=list)     # s read -> write, loop clock
    compute_wall: list = field(default_factory=list)  # s read -> write, wall clock
    missed: list = field(default_factory=list)      # slots skipped before this sample
    truth: list = field(default_factory=list)       # (4,) the simulated plant's state (sim only)
    seqs: list = field(default_factory=list)        # (READ SEQ, STATE SEQ) per sample (serial only)
    reason: list = field(default_factory=list)      # "" except on the row that ended the run
    off_period: int = 0                             # samples whose device interval was off dt by > dt/2
    gc_pauses: list = field(default_factory=list)   # s of each garbage collection during the loop

    def __len__(self) -> int:
        return len(self.t)

    def end_row(self, mode: str, reason: str, t_host: float) -> None:
        """Append the row of the zero sent when the run ended: no new reading came, so the last
        one's angles and counts are repeated, at the host time since it (at least 1 us later;
        see `furutagen.rig.logs`); its timing columns are nan (it is no sample). A breach's own
        tripped row already is that row. A run that never read has no row to repeat."""
        if self.mode and self.mode[-1] == mode and self.u[-1] == 0.0:
            self.reason[-1] = self.reason[-1] or reason
            return
        if not self.t:
            return
        self.t.append(self.t[-1] + max(t_host - self.t_host[-1], 1e-6))
        self.t_host.append(t_host)
        for column in (self.counts, self.q, self.x_hat, self.truth, self.seqs):
            if column:
                column.append(column[-1])
        self.u.append(0.0)
        self.u_cmd.append(0.0)
        self.mode.append(mode)
        for column in (self.period, self.late, self.compute, self.compute_wall):
            column.append(math.nan)
        self.missed.append(0)
        self.reason.append(reason)


@dataclass
class RunResult:
    record: Record
    status: str                     # done | tripped | interrupted
    reason: str | None
    dt: float
    duration: float
    clock: str
    wall_time_s: float
    signum: int | None = None       # the signal that interrupted the run (SIGINT 2, SIGTERM 15)


def run_loop(device, mapping, estimator, dt: float, duration: float, envelope: Envelope,
             controller=None, signal=None, kick: Kick | None = None, progress=None, log=None,
             monitor=None) -> RunResult:
    """Run the loop on an opened ``device`` (see the module docstring).

    Exactly one of ``controller`` (the protocol of `furutagen.sim.closed_loop`) and ``signal``
    (a `HeldInput`) drives the output. ``mapping`` is an `furutagen.rig.mapping.EncoderMap`,
    ``estimator`` follows `furutagen.rig.estimators`. ``log`` (a `furutagen.rig.logs.LogWriter`)
    gets every row as soon as it is recorded; ``monitor`` (a live view,
    `furutagen.rig.telemetry`) is called with the record after it, and must return at once. Returns a `RunResult`; never raises for a trip or
    an interrupt (the output is zeroed first and the record kept).
    """
    if (controller is None) == (signal is None):
        raise InputError("give a controller or an --input signal, not both and not neither")
    clock = device.clock
    rec = Record()
    status, reason = "done", None
    samples = math.ceil(duration / dt - 1e-9)
    wall0 = time.perf_counter()
    t_start = clock.now()
    k, t_prev_wake, t0_dev, u_prev, t_prev_dev = 0, None, None, 0.0, None
    has_truth = hasattr(device, "truth")
    timed = hasattr(estimator, "update_over")
    completed, signum = False, None
    collections = _CollectionWatch(rec.gc_pauses, freeze=not getattr(clock, "virtual", False))
    misses = deque()                   # slot numbers of the missed deadlines of the last MISS_WINDOW
    try:
        collections.start()
        while True:
            deadline = t_start + k * dt
            clock.sleep_until(deadline)
            if getattr(device, "signalled", None) is not None:   # its exception was lost
                raise Interrupted(device.signalled)
            t_wake = clock.now()
            w0 = time.perf_counter()
            t_dev, c0, c1 = device.read()
            q = mapping.angles((c0, c1))
            if t0_dev is None:
                t0_dev = t_dev
                estimator.reset(q)
                if controller is not None:
                    controller.reset()
            h = dt if t_prev_dev is None else t_dev - t_prev_dev     # the device's interval
            if abs(h - dt) > 0.5 * dt:
                rec.off_period += 1
            x_hat = np.asarray(estimator.update_over(q, u_prev, h) if timed and t_prev_dev is not None
                               else estimator.update(q, u_prev), dtype=float)
            t_prev_dev = t_dev
            t_rel = k * dt
            why = envelope.breach(q, x_hat)
            if why is not None:
                device.safe()
                u_cmd, u, mode = 0.0, 0.0, "tripped"
            elif kick is not None and t_rel < kick.seconds - 1e-12:
                u_cmd, mode = kick.u, "kick"
            elif controller is not None:
                # step(t, x): a time-varying law (the trajectory's TVLQR) takes its sample from the
                # time, so a skipped slot does not shift the schedule
                u_cmd, mode = float(controller.step(t_rel, x_hat)), controller.mode
            else:
                u_cmd, mode = signal(t_rel), "input"
            if why is None:
                if not math.isfinite(u_cmd):
                    device.safe()
                    why, u, mode = f"the controller returned {u_cmd} at t = {t_rel:.6g} s", 0.0, "tripped"
                else:
                    u = float(np.clip(u_cmd, -envelope.u_max, envelope.u_max))
                    device.write(u)
            t_done = clock.now()
            rec.t.append(t_dev - t0_dev)
            rec.t_host.append(t_wake - t_start)
            rec.counts.append((c0, c1))
            rec.q.append(q)
            rec.x_hat.append(x_hat)
            rec.u.append(u)
            rec.u_cmd.append(float(u_cmd))
            rec.mode.append(mode)
            rec.period.append(math.nan if t_prev_wake is None else t_wake - t_prev_wake)
            rec.late.append(t_wake - deadline)
            rec.compute.append(t_done - t_wake)
            rec.compute_wall.append(time.perf_counter() - w0)
            rec.missed.append(0)
            if has_truth:
                rec.truth.append(np.array(device.truth))
            if getattr(device, "last_seqs", None) is not None:
                rec.seqs.append(device.last_seqs)
            rec.reason.append("" if why is None else why)
            if log is not None:
                log.append(rec)
            if monitor is not None:
                monitor(rec)
            if why is not None:
                status, reason, completed = "tripped", why, True
                break
            # the estimator's model input: the applied input less the friction feedforward
            u_prev = u - (float(getattr(controller, "u_ff", 0.0)) if mode not in ("kick", "input") else 0.0)
            t_prev_wake = t_wake
            if k >= samples:
                completed = True
                break
            if progress is not None and k % 250 == 0:
                progress(k / samples)
            if t_done - t_wake > dt:   # read to write took longer than the period
                misses.append(k)
            k += 1
            behind = clock.now() - (t_start + k * dt)
            if behind > dt:            # overran past the next deadline: skip to the grid
                skip = min(int(behind // dt), samples - k)
                if skip > 0:
                    misses.extend(range(k, k + skip))
                    k += skip
                    rec.missed[-1] += skip
            slipping = envelope.slipping(misses, k, dt) if misses else None
            if slipping is not None:
                device.safe()
                status, reason, completed = "tripped", slipping, True
                break
    except SafetyTrip as exc:
        status, reason, completed = "tripped", str(exc), True
        _zero(device)
    except SolverError as exc:
        status, reason, completed = "tripped", f"the simulated plant failed: {exc}", True
        _zero(device)
    except BaseException as exc:
        # an interrupt: Interrupted (the device's handler: SIGINT, SIGTERM), a plain Ctrl-C, or a
        # signal native code (CasADi's poll in a controller or an estimator) named in its own
        # error; anything else is a bug: recorded, zeroed, passed on
        interrupt = interrupt_behind(exc)
        _zero(device)
        if interrupt is None:
            status, reason, completed = "tripped", f"ended by {type(exc).__name__}: {exc}", True
            raise
        signum = getattr(interrupt, "signum", SIGTERM if isinstance(interrupt, Terminated) else SIGINT)
        status, reason, completed = "interrupted", f"interrupted by {Signals(signum).name}", True
    finally:
        collections.stop()
        if not completed:              # a second signal while a handler above ran
            status, reason, signum = "interrupted", "interrupted while the output was zeroed", SIGINT
        if status != "done":
            rec.end_row(status, reason, clock.now() - t_start)
            if log is not None:
                log.append(rec)
            if monitor is not None:
                monitor(rec)
    clock_name = "virtual (as fast as possible)" if getattr(clock, "virtual", False) else \
        f"real time x {clock.speed:g}"
    return RunResult(rec, status, reason, dt, duration, clock_name, time.perf_counter() - wall0, signum)


class _CollectionWatch:
    """Records the length of every garbage collection into ``pauses`` between `start` and
    `stop`; ``freeze``: freeze what exists at the start (see the module docstring; no collection
    first: the device is armed and its watchdog running), unfrozen at the stop."""

    def __init__(self, pauses: list, freeze: bool):
        self.pauses, self.freeze, self._t0 = pauses, freeze, None

    def _watch(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        elif self._t0 is not None:
            self.pauses.append(time.perf_counter() - self._t0)

    def start(self) -> None:
        if self.freeze:
            gc.freeze()
        gc.callbacks.append(self._watch)

    def stop(self) -> None:
        if self._watch in gc.callbacks:
            gc.callbacks.remove(self._watch)
        if self.freeze:
            gc.unfreeze()
            self.freeze = False


def _zero(device) -> None:
    """Zero the output on a trip or an interrupt: a failure to is the device's watchdog's to
    handle (the context's exit tries again), never a reason to lose the record."""
    try:
        device.safe()
    except Exception:  # noqa: BLE001
        pass


def _stats(values) -> dict:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "max": float(np.max(v))}


def timing_summary(result: RunResult) -> dict:
    """The ``timing`` block of summary.json (seconds; the loop's clock unless said otherwise)."""
    r = result.record
    period = np.asarray(r.period, dtype=float)
    missed_slots = int(np.sum(r.missed))
    overran = int(np.sum(np.asarray(r.compute, dtype=float) > result.dt))
    return {"clock": result.clock, "dt": result.dt, "samples": len(r),
            "period": _stats(period), "period_jitter": _stats(np.abs(period - result.dt)),
            "lateness": _stats(r.late), "compute": _stats(r.compute), "compute_wall": _stats(r.compute_wall),
            "missed_deadlines": missed_slots + overran, "skipped_slots": missed_slots,
            "overran_samples": overran, "wall_time_s": result.wall_time_s,
            "off_period_samples": r.off_period,
            "gc": {"collections": len(r.gc_pauses), "max": max(r.gc_pauses, default=0.0),
                   "frozen": not result.clock.startswith("virtual")},
            "note": ("virtual clock: periods are exactly dt; compute_wall is the real cost per sample"
                     if result.clock.startswith("virtual") else
                     "measured: a missed deadline is a skipped slot or a sample whose read-to-write "
                     "took longer than dt")}
