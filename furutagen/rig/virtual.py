"""``furutagen rig --pty``: a virtual rig on a pseudo-terminal, for the serial backend to talk to.

The process opens a pseudo-terminal (nothing listens on a network address), prints the path of
its terminal end on stdout and plays the device side of the protocol with the generated C a
board would run (``furuta_rig.c``: framing, CRC, watchdog) on the generated plant (the same
options as ``--device sim``: encoders, measurement delay, input latency, count noise, speed).

Each wake (at least every ``tick`` of the device clock, and whenever bytes arrive): the plant is
advanced to now (minus the measurement delay) under the output the device applied (after the
input latency), the emulated encoder counts are handed to the device, the received bytes go
through ``furuta_rig_device_receive`` and the periodic duties through ``furuta_rig_device_tick``;
the replies are written back. Watchdog trips are reported on stderr, one line each; on SIGTERM
or SIGINT the output goes to 0 and the link statistics are printed.
"""
from __future__ import annotations

import gc
import math
import os
import select
import signal
import sys
import tty
from collections import deque

import numpy as np

from furutagen.rig.devices import RealClock, SimOptions


class _Stop(Exception):
    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def serve(plant, options: SimOptions, watchdog: float = 0.02, announce=None, err=None,
          lockstep: bool = False, settle: bool = True) -> dict:
    """Run the virtual rig until SIGTERM or SIGINT; returns the link statistics (``signal``: the
    signal's number, which the command turns into its exit code, 128 + it).

    ``announce(path)`` is called once the terminal exists (the command prints it); ``err(line)``
    gets the event lines (default stderr). ``lockstep``: the device clock is the host time carried
    by each READ (a host on a virtual clock, ``run --speed max``: as fast as the two processes
    run, the same plant trajectory whatever the machine's load); the watchdog then cannot trip
    (every frame is also the clock) and is not tested that way.

    ``settle``: at each host session after the first (a HELLO), the plant is put at rest with the
    pendulum hanging (the odd multiple of pi nearest its angle) and the arm where it stopped, as a
    real rig left alone between runs comes to rest; without it the plant carries on from where the
    last session left it (on a lockstep clock nothing moves between sessions: a pendulum that fell
    from the upright at the end of a run would swing at the next HELLO for a minute).
    """
    from furutagen.rig import protocol
    from furutagen.rig.clib import DeviceSide, EncoderEmulation, PlantStepper, library

    err = err or (lambda line: print(line, file=sys.stderr, flush=True))
    lib = library(plant.model, plant.actuator)
    speed = 1.0 if options.speed is None else options.speed
    clock = RealClock(speed)
    u_max = plant.params.u_max
    device = DeviceSide(lib, watchdog, u_max if math.isfinite(u_max) else float("inf"), options.counts_per_rev)
    encoders = EncoderEmulation(lib, options.counts_per_rev, options.signs, options.zeros)
    stepper = PlantStepper(plant, options.x0)
    rng = np.random.default_rng(options.seed)
    tick = min(1e-3, watchdog / 4)               # device seconds between periodic duties
    pending, u_now, u_dev = deque(), 0.0, 0.0
    trips_seen = 0
    shadow = protocol.Parser()                   # finds each HELLO and (lockstep) each READ's host time first
    now = base = 0.0
    sessions = 0

    master, slave = os.openpty()
    tty.setraw(slave)                            # bytes pass unchanged (no echo, no line discipline)
    path = os.ttyname(slave)

    def stop(signum, frame):
        raise _Stop(signum)

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    how, signum = "stopped", None
    # the objects of the imports set aside, so that a full garbage collection walks only what the
    # serving creates: a collection over all of them (~30 ms) is longer than the host's reply
    # timeout and tripped its link at 500 Hz (as the host's did the rig's watchdog, rig.loop)
    gc.collect()
    gc.freeze()
    try:
        if announce:
            announce(path)
        def measure(now):
            nonlocal u_now
            t_meas = max(0.0, now - options.delay)
            while pending and pending[0][0] <= t_meas:
                ta, u = pending.popleft()
                stepper.advance(ta, u_now)
                u_now = u
            stepper.advance(t_meas, u_now)
            c = np.array(encoders.counts(stepper.x[:2]), dtype=np.int64)
            if options.noise > 0:
                c = c + np.round(rng.normal(0.0, options.noise, 2)).astype(np.int64)
            device.set_counts(int(c[0]), int(c[1]))

        def note_output(now):
            """The device changed its output at ``now``: it acts on the plant after the latency."""
            nonlocal u_dev
            if device.u != u_dev:
                u_dev = device.u
                pending.append((now + options.latency, u_dev))

        def new_session(now):
            """A HELLO: a host starts; after the first, the plant has come to rest (``settle``)."""
            nonlocal sessions, u_now
            sessions += 1
            if sessions == 1 or not settle:
                return
            x = stepper.x
            hanging = math.pi + 2 * math.pi * round((float(x[1]) - math.pi) / (2 * math.pi))
            stepper.x = np.array([x[0], hanging, 0.0, 0.0])
            stepper.t = max(stepper.t, now - options.delay)
            pending.clear()
            u_now = 0.0
            err(f"rig: host session {sessions}: the plant came to rest, pendulum hanging, arm at {float(x[0]):.4g} rad")

        while True:
            ready, _, _ = select.select([master], [], [], tick / speed if not lockstep else 0.05)
            data = os.read(master, 4096) if ready else b""
            out = b""
            if not lockstep:
                now = clock.now()
                if data:
                    if any(f.kind == protocol.HELLO for f in shadow.feed(data)):
                        new_session(now)
                    measure(now)
                    out += device.receive(data, int(now * 1e6) & 0xFFFFFFFF)
            else:
                # split the bytes just before each READ completes: the plant goes to its time first
                start = 0
                for i in range(len(data)):
                    for f in shadow.feed(data[i:i + 1]):
                        if f.kind == protocol.HELLO:     # a new host session: its clock starts at 0
                            base = now
                            new_session(now)
                        if f.kind == protocol.READ and len(f.body) >= 4:
                            out += device.receive(data[start:i], int(now * 1e6) & 0xFFFFFFFF)
                            note_output(now)     # a WRITE before this READ acts from its own time
                            now = max(now, base + int.from_bytes(f.body[:4], "little") * 1e-6)
                            measure(now)
                            start = i
                out += device.receive(data[start:], int(now * 1e6) & 0xFFFFFFFF)
            now_us = int(now * 1e6) & 0xFFFFFFFF
            out += device.tick(now_us)
            note_output(now)
            d = device.dev
            if d.trips != trips_seen:
                trips_seen = d.trips
                gap = ((d.trip_us - d.last_rx_us) & 0xFFFFFFFF) * 1e-3
                err(f"rig: watchdog: output zeroed at t = {d.trip_us * 1e-6:.6f} s, {gap:.3f} ms after the last "
                    f"host frame at t = {d.last_rx_us * 1e-6:.6f} s (window {watchdog * 1e3:g} ms)")
            if out:
                os.write(master, out)
    except _Stop as exc:
        how, signum = f"stopped by {exc}", exc.signum
    finally:
        device.dev.u = 0.0
        for s, h in old.items():
            signal.signal(s, h)
        os.close(master)
        os.close(slave)
    d = device.dev
    stats = {"how": how, "frames_received": d.rx_frames, "rejected": d.parser.rejected,
             "dropped_bytes": d.parser.dropped, "seq_gaps": d.rx_gaps, "frames_sent": d.tx_seq,
             "watchdog_trips": d.trips, "signal": signum}
    err("rig: " + how + "; " + ", ".join(f"{k} {v}" for k, v in stats.items() if k not in ("how", "signal")))
    return stats
