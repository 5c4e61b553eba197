"""``run --home``: re-zero the encoders on a pendulum hanging at rest with the arm at its zero.

The procedure (the motor is never driven: the output is written 0 at every sample):

1. Put the arm at its zero by hand (or against the rig's mark) and let the pendulum hang still.
2. For ``window`` seconds the loop reads the encoders every ``dt`` and writes 0.
3. It refuses to start (exit 1, one line) when either encoder moved more than ``rest_counts``
   counts over the window (not at rest), or when the pendulum reads more than ``tolerance`` rad
   from hanging (it is not hanging: the encoder's zero is wrong or the pendulum is held).
4. Otherwise the encoder map is re-zeroed (`EncoderMap.homed`): the last reading becomes the arm
   at 0 and the pendulum exactly hanging (furutagen's theta1 = pi).
"""
from __future__ import annotations

import math

import numpy as np

from furutagen.model.conventions import wrap
from furutagen.rig.devices import SafetyTrip

HOME_WINDOW = 0.5        # s
REST_COUNTS = 2          # counts either encoder may move over the window
HANG_TOLERANCE = math.radians(10.0)


def home(device, mapping, dt: float, window: float = HOME_WINDOW, rest_counts: int = REST_COUNTS,
         tolerance: float = HANG_TOLERANCE):
    """(the re-zeroed map, the ``homing`` block of summary.json); `SafetyTrip` when it refuses."""
    clock = device.clock
    t0 = clock.now()
    readings = []
    k = 0
    while True:
        clock.sleep_until(t0 + k * dt)
        _, c0, c1 = device.read()
        device.write(0.0)
        readings.append((c0, c1))
        k += 1
        if k * dt > window:
            break
    c = np.array(readings, dtype=np.int64)
    spread = (c.max(axis=0) - c.min(axis=0)).tolist()
    q = mapping.angles(c[-1])
    off_hanging = float(abs(wrap(q[1] - math.pi)))
    block = {"window_s": window, "samples": len(c), "spread_counts": spread, "rest_counts": rest_counts,
             "pendulum_from_hanging_rad": off_hanging, "tolerance_rad": tolerance,
             "procedure": "arm at its zero, pendulum hanging at rest; output 0 throughout; the last "
                          "reading becomes theta0 = 0, theta1 = pi"}
    if max(spread) > rest_counts:
        joint = "pendulum" if spread[1] > rest_counts else "arm"
        raise SafetyTrip(f"homing refused: the {joint} is not at rest (its encoder moved {max(spread)} counts "
                         f"in {window:g} s; at most {rest_counts})")
    if off_hanging > tolerance:
        raise SafetyTrip(f"homing refused: the pendulum reads {math.degrees(off_hanging):.3g} deg from hanging "
                         f"(at most {math.degrees(tolerance):g}); check --zero and --encoder-sign")
    target = type(mapping)(mapping.counts_per_rev, mapping.signs, mapping.zero).counts((0.0, math.pi))
    homed = mapping.homed(tuple(int(a - b) for a, b in zip(c[-1], target)))
    block["offsets"] = list(homed.offsets)
    return homed, block
