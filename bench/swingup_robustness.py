"""How far the qube2 swing-up's defaults carry: the grid search that chose them, and held-out cases.

    python bench/swingup_robustness.py            # the held-out cases (about a minute)
    python bench/swingup_robustness.py --search   # also the grid search (144 settings, minutes)

Every run is the sampled closed loop on the generated C (8 s from hanging with an offset); a case
counts as held when the pendulum ends within 2 deg and 0.5 rad/s of the upright. The search
dampings and offsets are the ones the defaults were chosen on; the held-out ones are not.
"""
from __future__ import annotations

import argparse
import itertools
import math
from dataclasses import replace

from furutagen.control.controllers import make_controller
from furutagen.control.swingup import DEFAULTS
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

SEARCH_DAMPINGS = [(4.9e-5, 3.3e-6), (2.7e-4, 5e-5), (2.7e-4, 1e-4), (2.7e-4, 1.5e-4), (2.7e-4, 2e-4),
                   (1e-3, 5e-5)]                                  # (b0, b1), N m s/rad
SEARCH_OFFSETS = [-0.05, 0.3]                                     # rad from hanging
HELD_OUT_DAMPINGS = [(1e-5, 1e-6), (1.5e-4, 2e-5), (5e-4, 8e-5), (2.7e-4, 1.2e-4), (2.7e-4, 1.3e-4),
                     (7e-4, 5e-5), (2.7e-4, 7e-5)]
HELD_OUT_OFFSETS = [0.01, -0.2, 0.5, 1.0]
#: The defaults before the search (what the README compares with).
PREVIOUS = dict(energy_ref=0.015, centre_damping=3.0, catch_energy=0.01)
GRID = dict(energy_ref=[0.015, 0.025, 0.04], energy_gain=[1000.0, 3000.0], accel_limit=[300.0, 500.0, 800.0],
            centre_gain=[5.0, 20.0], centre_damping=[1.0, 3.0], catch_energy=[0.01, 0.02])


def held(settings, dampings, offsets, u_max=5.0):
    """(held cases, cases, slowest settling time of the held ones)."""
    base = preset_plant("qube2")
    ok, n, slowest = 0, 0, 0.0
    for b0, b1 in dampings:
        plant = base.with_params(base.params.replace(b0=b0, b1=b1, u_max=u_max))
        ctrl = make_controller(plant, "swingup", 0.002,
                               settings=replace(settings, swing_limit=min(settings.swing_limit, u_max)))
        for off in offsets:
            c = simulate(plant, x0=(0, math.pi + off, 0, 0), controller=ctrl, t_final=8.0, engine="c").controller
            n += 1
            if c["captured_at_end"] and c["settled_time"] is not None:
                ok, slowest = ok + 1, max(slowest, c["settled_time"])
    return ok, n, slowest


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--search", action="store_true", help="also run the grid search")
    args = ap.parse_args()
    default = DEFAULTS["qube2"]
    if args.search:
        rows = []
        for values in itertools.product(*GRID.values()):
            s = replace(default, **dict(zip(GRID, values)))
            rows.append((held(s, SEARCH_DAMPINGS, SEARCH_OFFSETS), dict(zip(GRID, values))))
        rows.sort(key=lambda r: (-r[0][0], r[0][2]))
        for (ok, n, slowest), values in rows[:10]:
            print(f"search: {ok}/{n} held, slowest {slowest:.2f} s: {values}")
    for name, settings in (("defaults", default), ("previous defaults", replace(default, **PREVIOUS))):
        for u_max in (5.0, 4.0, 6.0):
            ok, n, slowest = held(settings, HELD_OUT_DAMPINGS, HELD_OUT_OFFSETS, u_max)
            print(f"held out, {name}, u_max {u_max:g}: {ok}/{n} held, slowest within 2 deg from {slowest:.2f} s")


if __name__ == "__main__":
    main()
