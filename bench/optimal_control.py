"""Energy swing-up vs optimised trajectory + TVLQR vs NMPC on qube2 at 5 V (docs/optimal-control.md).

    python bench/optimal_control.py                 # everything (tens of minutes on a loaded machine)
    python bench/optimal_control.py --runs 50       # a smaller Monte Carlo
    python bench/optimal_control.py --skip-held-out

Writes bench/optimal_control.json and prints the tables. Every closed loop is the sampled loop of
`furutagen.sim.closed_loop` with the plant integrated by the generated C (dopri, per sample); the
NMPC runs as generated C (CasADi codegen of sqpmethod + qrqp) unless said otherwise.

Measures, from hanging at rest (0, pi, 0, 0), 4 s:
- time to catch (swing-up: hand-over to its LQR; trajectory: end of the trajectory; NMPC: first
  entry into |wrap(theta1)| < 2 deg), time from which the pendulum stays within 2 deg (and
  0.5 rad/s) to the end, peak |u|, electrical energy drawn ``sum V I dt``, ``I = (V - Kg km
  dtheta0) / Rm`` (J, the sample-held voltage and the sampled arm rate);
- the minimum-time trajectory at 5 V and the replay of its input open loop (IDAS-class error);
- Python NMPC vs generated-C NMPC over the same swing-up (max |difference| of the states);
- solve time per sample of the C NMPC: wall (CLOCK_MONOTONIC) and CPU time of the thread;
- Monte Carlo: I0, I1, m1 each uniform within +-20 % of nominal (seeded), controllers designed
  on the nominal plant, a run held when it ends within 2 deg and 0.5 rad/s of the upright;
- the held-out cases of bench/swingup_robustness.py (damping x offset x voltage) for NMPC
  (designed on each case's plant, as the swing-up's LQR is) next to the energy law, and the
  README's failing case of the energy law (b1 = 2e-4 at 5 V).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from furutagen.codegen.nmpc import CNMPCController
from furutagen.control.controllers import make_controller
from furutagen.control.nmpc import NMPCController, NMPCSettings, build_problem
from furutagen.control.swingup import default_settings
from furutagen.control.trajopt import optimise, time_within
from furutagen.control.tvlqr import trajectory_controller
from furutagen.model.conventions import wrap
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

X0 = (0.0, math.pi, 0.0, 0.0)
T_RUN = 4.0
HELD_OUT_DAMPINGS = [(1e-5, 1e-6), (1.5e-4, 2e-5), (5e-4, 8e-5), (2.7e-4, 1.2e-4), (2.7e-4, 1.3e-4),
                     (7e-4, 5e-5), (2.7e-4, 7e-5)]      # bench/swingup_robustness.py's held-out cases
HELD_OUT_OFFSETS = [0.01, -0.2, 0.5, 1.0]


def qube(u_max=5.0, **changes):
    base = preset_plant("qube2")
    return base.with_params(base.params.replace(u_max=u_max, **changes))


def swingup(plant):
    s = default_settings(plant)
    return make_controller(plant, "swingup", 0.002,
                           settings=replace(s, swing_limit=min(s.swing_limit, plant.params.u_max)))


def metrics(plant, r) -> dict:
    """The comparison's numbers for one closed-loop result (see the module docstring)."""
    c = r.controller
    q = plant.params
    dt = np.diff(r.t)
    current = (r.u[:-1] - q.Kg * q.km * r.x[:-1, 2]) / q.Rm
    inside = np.abs(wrap(r.x[:, 1])) < math.radians(2.0)
    first = float(r.t[np.argmax(inside)]) if inside.any() else None
    return {"catch_time": c["catch_time"] if c["catch_time"] is not None else first,
            "settled_time": c["settled_time"], "captured": c["captured_at_end"], "peak_u": c["peak_u"],
            "energy_J": float(np.sum(r.u[:-1] * current * dt)), "arm_excursion": c["arm_excursion"]}


def run(plant, ctrl, x0=X0, t_final=T_RUN):
    return simulate(plant, x0=x0, controller=ctrl, t_final=t_final, engine="c")


def monte_carlo(make_ctrl, runs, seed=0, x0=X0):
    """Held fraction with I0, I1, m1 uniform in +-20 %; ``make_ctrl()`` gives the nominal design."""
    nominal = qube()
    ctrl = make_ctrl()
    rng = np.random.default_rng(seed)
    held = 0
    for _ in range(runs):
        f = rng.uniform(0.8, 1.2, 3)
        q = nominal.params
        plant = nominal.with_params(q.replace(I0=q.I0 * f[0], I1=q.I1 * f[1], m1=q.m1 * f[2]))
        try:
            held += bool(run(plant, ctrl).controller["captured_at_end"])
        except Exception:          # a run that fails counts as not held
            pass
    return held


def damped_case(settings, offsets=(0.0, 0.01, -0.05, 0.3)) -> dict:
    """The README's failing case of the energy law: qube2 with b1 = 2e-4 N m s/rad at 5 V."""
    pl = qube(5.0, b0=2.7e-4, b1=2e-4)
    ctrls = {"energy swing-up": swingup(pl), "NMPC (generated C)": CNMPCController(build_problem(pl, settings))}
    out = {}
    for name, ctrl in ctrls.items():
        held, times = 0, []
        for off in offsets:
            c = simulate(pl, x0=(0, math.pi + off, 0, 0), controller=ctrl, t_final=8.0, engine="c").controller
            ok = bool(c["captured_at_end"] and c["settled_time"] is not None)
            held += ok
            times.append(c["settled_time"] if ok else None)
        out[name] = {"held": held, "cases": len(offsets), "settled_times": times}
        print(f"b1 = 2e-4 at 5 V (offsets {list(offsets)}): {name} {held}/{len(offsets)} held, "
              f"within 2 deg from {times}", flush=True)
    return out


def tvlqr_held_out(u_max=5.0, headroom=0.8) -> dict:
    """Trajectory + TVLQR on the held-out cases: one minimum-time trajectory per case (its plant and
    start), optimised at ``headroom * u_max`` and tracked on the plant limited to ``u_max``."""
    held, n, failed_opt = 0, 0, 0
    for b0, b1 in HELD_OUT_DAMPINGS:
        pl = qube(u_max, b0=b0, b1=b1)
        for off in HELD_OUT_OFFSETS:
            n += 1
            x0 = (0.0, math.pi + off, 0.0, 0.0)
            try:
                traj = optimise(pl, headroom * u_max, x0=x0, knots=60, substeps=10, replay=False)
            except Exception as exc:
                failed_opt += 1
                print(f"  b0 {b0:g}, b1 {b1:g}, offset {off:g}: no trajectory ({exc})", flush=True)
                continue
            c = simulate(pl, x0=x0, controller=trajectory_controller(pl, traj), t_final=8.0, engine="c").controller
            ok = bool(c["captured_at_end"] and c["settled_time"] is not None)
            held += ok
            print(f"  b0 {b0:g}, b1 {b1:g}, offset {off:g}: T = {traj.t_final:.3f} s, held {ok}", flush=True)
    print(f"held-out cases at {u_max:g} V, trajectory ({headroom * u_max:g} V) + TVLQR: {held}/{n} held "
          f"({failed_opt} without a trajectory)", flush=True)
    return {"held": held, "cases": n, "no_trajectory": failed_opt}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="Monte Carlo draws per controller")
    ap.add_argument("--skip-held-out", action="store_true")
    ap.add_argument("--nmpc-horizon", type=int, default=NMPCSettings.horizon)
    ap.add_argument("--nmpc-max-iter", type=int, default=NMPCSettings.max_iter)
    ap.add_argument("--out", default=str(Path(__file__).with_name("optimal_control.json")))
    ap.add_argument("--only-damped", action="store_true", help="only the b1 = 2e-4 case (prints, writes nothing)")
    ap.add_argument("--only-tvlqr-held-out", action="store_true",
                    help="only trajectory + TVLQR on the held-out cases at 5 V (one optimisation per case; prints)")
    args = ap.parse_args()
    if args.only_tvlqr_held_out:
        tvlqr_held_out()
        return
    if args.only_damped:
        damped_case(replace(NMPCSettings(), horizon=args.nmpc_horizon, max_iter=args.nmpc_max_iter))
        return
    out: dict = {"x0": list(X0), "t_run": T_RUN, "u_max": 5.0}
    plant = qube()

    # 1. the minimum-time trajectory at the full 5 V, and its open-loop replay
    t0 = time.perf_counter()
    fast = optimise(plant, 5.0, knots=60, substeps=10)
    out["min_time_5V"] = {"T": fast.t_final, "within_2deg": time_within(fast), "replay_max_error": fast.replay_max_error,
                          "iterations": fast.iterations, "wall_s": time.perf_counter() - t0}
    print(f"minimum-time trajectory at 5 V: T = {fast.t_final:.4f} s, within 2 deg from "
          f"{time_within(fast):.4f} s; open-loop replay max error {fast.replay_max_error:.2e}", flush=True)

    # 2. the closed loops on the nominal plant
    track = optimise(plant, 4.0, knots=60, substeps=10)   # 1 V of headroom for the feedback
    out["tracked_trajectory_4V"] = {"T": track.t_final, "within_2deg": time_within(track),
                                    "replay_max_error": track.replay_max_error}
    settings = replace(NMPCSettings(), horizon=args.nmpc_horizon, max_iter=args.nmpc_max_iter)
    problem = build_problem(plant, settings)
    cnmpc = CNMPCController(problem)
    loops = {"energy swing-up": lambda: swingup(plant),
             "trajectory (4 V, min time) + TVLQR": lambda: trajectory_controller(plant, track),
             "NMPC (generated C)": lambda: cnmpc,
             "NMPC (Python, CasADi)": lambda: NMPCController(problem)}
    rows = {}
    results = {}
    for name, make in loops.items():
        r = run(plant, make())
        results[name] = r
        rows[name] = metrics(plant, r)
        if "NMPC" in name:
            c = r.controller
            rows[name]["solve_time_ms"] = {k: 1e3 * c["solve_time_s"][k] for k in ("median", "p99", "max")}
            if "solve_cpu_time_s" in c:
                rows[name]["solve_cpu_ms"] = {k: 1e3 * c["solve_cpu_time_s"][k] for k in ("median", "p99", "max")}
            if c["iterations"]:
                rows[name]["iterations"] = {k: c["iterations"][k] for k in ("median", "max", "at_cap_fraction")}
    out["nominal"] = rows
    out["nmpc_settings"] = settings.to_json()
    diff = np.abs(results["NMPC (generated C)"].x - results["NMPC (Python, CasADi)"].x)
    out["nmpc_c_vs_python_max_abs"] = {"angles_rad": float(diff[:, :2].max()), "rates_rad_s": float(diff[:, 2:].max()),
                                       "u": float(np.abs(results["NMPC (generated C)"].u
                                                         - results["NMPC (Python, CasADi)"].u).max())}
    print(f"\nqube2, 5 V, from hanging at rest, {T_RUN:g} s (NMPC: N = {settings.horizon}, dt = {settings.dt:g} s, "
          f"horizon {settings.horizon * settings.dt:g} s, <= {settings.max_iter} SQP iterations per sample)")
    print("| controller | catch (s) | within 2 deg from (s) | peak |u| (V) | energy (J) | held |")
    print("|---|---|---|---|---|---|")
    for name, m in rows.items():
        fmt = lambda v: "—" if v is None else f"{v:.3f}"   # noqa: E731
        print(f"| {name} | {fmt(m['catch_time'])} | {fmt(m['settled_time'])} | {m['peak_u']:.3g} | "
              f"{m['energy_J']:.3f} | {m['captured']} |")
    for name in ("NMPC (generated C)", "NMPC (Python, CasADi)"):
        m = rows[name]
        line = f"{name}: solve wall ms median {m['solve_time_ms']['median']:.3f}, p99 {m['solve_time_ms']['p99']:.3f}, " \
               f"max {m['solve_time_ms']['max']:.3f}"
        if "solve_cpu_ms" in m:
            line += f"; CPU ms median {m['solve_cpu_ms']['median']:.3f}, p99 {m['solve_cpu_ms']['p99']:.3f}, " \
                    f"max {m['solve_cpu_ms']['max']:.3f}"
        if "iterations" in m:
            line += f"; SQP iterations median {m['iterations']['median']:g}, max {m['iterations']['max']}, " \
                    f"at the cap {100 * m['iterations']['at_cap_fraction']:.0f} %"
        print(line)
    d = out["nmpc_c_vs_python_max_abs"]
    print(f"C vs Python NMPC over the run: max |angle diff| {d['angles_rad']:.2e} rad, "
          f"max |rate diff| {d['rates_rad_s']:.2e} rad/s, max |u diff| {d['u']:.2e} V", flush=True)

    # 3. Monte Carlo (+-20 % on I0, I1, m1)
    mc = {}
    for name in ("energy swing-up", "trajectory (4 V, min time) + TVLQR", "NMPC (generated C)"):
        t0 = time.perf_counter()
        held = monte_carlo(loops[name], args.runs)
        mc[name] = {"held": held, "runs": args.runs, "wall_s": time.perf_counter() - t0}
        print(f"Monte Carlo +-20 % on I0, I1, m1 (uniform, seed 0): {name}: {held}/{args.runs} held", flush=True)
    out["monte_carlo"] = mc

    # 4. held-out cases of bench/swingup_robustness.py
    if not args.skip_held_out:
        held_out = {}
        for u_max in (5.0, 4.0):
            counts = {"energy swing-up": 0, "NMPC (generated C)": 0}
            n = 0
            for b0, b1 in HELD_OUT_DAMPINGS:
                pl = qube(u_max, b0=b0, b1=b1)
                pr = build_problem(pl, settings)
                ctrls = {"energy swing-up": swingup(pl), "NMPC (generated C)": CNMPCController(pr)}
                for off in HELD_OUT_OFFSETS:
                    n += 1
                    for name, ctrl in ctrls.items():
                        c = simulate(pl, x0=(0, math.pi + off, 0, 0), controller=ctrl, t_final=8.0,
                                     engine="c").controller
                        counts[name] += bool(c["captured_at_end"] and c["settled_time"] is not None)
            held_out[f"{u_max:g} V"] = {**counts, "cases": n}
            print(f"held-out cases at {u_max:g} V: " + ", ".join(f"{k} {v}/{n}" for k, v in counts.items()), flush=True)
        out["held_out"] = held_out
        out["b1_2e-4_5V"] = damped_case(settings)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
