"""Energy swing-up vs optimised trajectory + TVLQR vs NMPC on qube2 (docs/optimal-control.md).

    python bench/optimal_control.py                           # every part (long: see below)
    python bench/optimal_control.py --parts nominal           # the nominal comparison (minutes)
    python bench/optimal_control.py --parts held-out,damped   # energy law and NMPC on the held-out cases
    python bench/optimal_control.py --parts tvlqr-held-out --deadline 1800

Writes (merges its parts into) bench/optimal_control.json and prints the tables. Every closed loop
is the sampled loop of `furutagen.sim.closed_loop` with the plant integrated by the generated C
(dopri); the NMPC runs as generated C inside the generated C loop unless said otherwise, the
energy swing-up in the C loop, trajectory + TVLQR stepped from Python. The Monte Carlo study is
bench/optimal_robustness.py; the NMPC's solve time is bench/nmpc_timing.py.

Parts:
- ``nominal``: from hanging at rest (0, pi, 0, 0), 4 s, qube2 at 5 V: time to catch (swing-up:
  hand-over to its LQR; trajectory: end of the trajectory; NMPC: first entry into |wrap(theta1)|
  < 2 deg), time from which the pendulum stays within 2 deg (and 0.5 rad/s) to the end, peak |u|,
  electrical energy drawn ``sum V I dt``, ``I = (V - Kg km dtheta0) / Rm`` (J, the sample-held
  voltage and the sampled arm rate); the minimum-time trajectory at 5 V and the replay of its input
  open loop; Python NMPC vs generated-C NMPC over the same swing-up.
- ``held-out``: the held-out cases of bench/swingup_robustness.py (7 dampings x 4 offsets from
  hanging, 8 s) at 5 V and 4 V for the energy law and the NMPC, each designed on the case's plant.
- ``damped``: the energy law's known failure, b1 = 2e-4 at 5 V (offsets 0, 0.01, -0.05, 0.3), for
  all three controllers.
- ``tvlqr-held-out``: trajectory + TVLQR on the held-out cases: one minimum-time optimisation per
  case (its plant and start, at 0.8 u_max, 40 knots x 8 RK4 steps; first guesses trajopt's own,
  then a run of the NMPC at 0.8 u_max), tracked on the plant limited to u_max (--voltages); stops
  starting new cases after --deadline s and says how many it covered.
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
from furutagen.control.trajopt import guess_from_run, optimise, time_within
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


def held(c) -> bool:
    return bool(c["captured_at_end"] and c["settled_time"] is not None)


def nominal_part(settings) -> dict:
    out: dict = {"x0": list(X0), "t_run": T_RUN, "u_max": 5.0}
    plant = qube()
    t0 = time.perf_counter()
    fast = optimise(plant, 5.0, knots=60, substeps=10)
    out["min_time_5V"] = {"T": fast.t_final, "within_2deg": time_within(fast), "replay_max_error": fast.replay_max_error,
                          "iterations": fast.iterations, "wall_s": time.perf_counter() - t0}
    print(f"minimum-time trajectory at 5 V: T = {fast.t_final:.4f} s, within 2 deg from "
          f"{time_within(fast):.4f} s; open-loop replay max error {fast.replay_max_error:.2e}", flush=True)
    track = optimise(plant, 4.0, knots=60, substeps=10)   # 1 V of headroom for the feedback
    out["tracked_trajectory_4V"] = {"T": track.t_final, "within_2deg": time_within(track),
                                    "replay_max_error": track.replay_max_error}
    problem = build_problem(plant, settings)
    loops = {"energy swing-up": lambda: swingup(plant),
             "trajectory (4 V, min time) + TVLQR": lambda: trajectory_controller(plant, track),
             "NMPC (generated C)": lambda: CNMPCController(problem),
             "NMPC (Python, CasADi)": lambda: NMPCController(problem)}
    rows, results = {}, {}
    for name, make in loops.items():
        r = run(plant, make())
        results[name] = r
        rows[name] = metrics(plant, r)
        if "NMPC" in name:
            c = r.controller
            rows[name]["solve_time_ms"] = {k: 1e3 * c["solve_time_s"][k] for k in ("median", "p99", "max")}
            if "solve_cpu_time_s" in c:
                rows[name]["solve_cpu_ms"] = {k: 1e3 * c["solve_cpu_time_s"][k] for k in ("median", "p99", "max")}
            rows[name]["iterations"] = {k: c["iterations"][k] for k in ("median", "max", "at_cap_fraction")}
    out["closed_loops"] = rows
    out["nmpc_settings"] = settings.to_json()
    a, b = results["NMPC (generated C)"], results["NMPC (Python, CasADi)"]
    diff = np.abs(a.x - b.x)
    out["nmpc_c_vs_python_max_abs"] = {
        "angles_rad": float(diff[:, :2].max()), "rates_rad_s": float(diff[:, 2:].max()),
        "u": float(np.abs(a.u - b.u).max()),
        "same_sqp_iterations": a.controller["iterations"]["per_sample"] == b.controller["iterations"]["per_sample"]}
    print(f"\nqube2, 5 V, from hanging at rest, {T_RUN:g} s (NMPC: N = {settings.horizon}, dt = {settings.dt:g} s, "
          f"horizon {settings.horizon * settings.dt:g} s, <= {settings.max_iter} SQP iterations per sample)")
    print("| controller | catch (s) | within 2 deg from (s) | peak |u| (V) | energy (J) | held |")
    print("|---|---|---|---|---|---|")
    fmt = lambda v: "—" if v is None else f"{v:.3f}"   # noqa: E731
    for name, m in rows.items():
        print(f"| {name} | {fmt(m['catch_time'])} | {fmt(m['settled_time'])} | {m['peak_u']:.3g} | "
              f"{m['energy_J']:.3f} | {m['captured']} |")
    d = out["nmpc_c_vs_python_max_abs"]
    print(f"C vs Python NMPC over the run: max |angle diff| {d['angles_rad']:.2e} rad, max |u diff| {d['u']:.2e} V, "
          f"same SQP iterations every sample: {d['same_sqp_iterations']}", flush=True)
    return out


def held_out_part(settings) -> dict:
    """Energy law and NMPC (generated C) on the held-out cases at 5 V and 4 V."""
    out = {}
    for u_max in (5.0, 4.0):
        cases = []
        for b0, b1 in HELD_OUT_DAMPINGS:
            pl = qube(u_max, b0=b0, b1=b1)
            ctrls = {"energy swing-up": swingup(pl), "NMPC (generated C)": CNMPCController(build_problem(pl, settings))}
            for off in HELD_OUT_OFFSETS:
                row = {"b0": b0, "b1": b1, "offset": off}
                for name, ctrl in ctrls.items():
                    r = run(pl, ctrl, x0=(0, math.pi + off, 0, 0), t_final=8.0)
                    row[name] = {**metrics(pl, r), "held": held(r.controller)}
                cases.append(row)
        counts = {name: sum(c[name]["held"] for c in cases) for name in ("energy swing-up", "NMPC (generated C)")}
        out[f"{u_max:g} V"] = {"counts": counts, "cases": len(cases), "per_case": cases}
        print(f"held-out cases at {u_max:g} V: " + ", ".join(f"{k} {v}/{len(cases)}" for k, v in counts.items()), flush=True)
    return out


def track_case(pl, x0, u_max, headroom=0.8, settings=None):
    """A minimum-time trajectory for the case and its TVLQR. First guesses: trajopt's own (the
    straight line, then the energy swing-up's run); if IPOPT fails from both, a run of the NMPC
    limited to ``headroom * u_max`` (generated C), resampled at the knots up to its time within 2 deg.
    Returns (trajectory, controller, None) or (None, None, the reasons)."""
    knots, lim = 40, headroom * u_max
    try:
        traj = optimise(pl, lim, x0=x0, knots=knots, substeps=8, replay=False)
        return traj, trajectory_controller(pl, traj), None
    except Exception as exc:       # IPOPT failed from trajopt's guesses: try the NMPC's run
        why = str(exc)
    low = pl.with_params(pl.params.replace(u_max=lim))
    r = run(low, CNMPCController(build_problem(low, settings or NMPCSettings())), x0=x0, t_final=8.0)
    if r.controller["settled_time"] is None:
        return None, None, why + "; the NMPC's run at the trajectory's limit does not settle either"
    guess = guess_from_run(r.t, r.x, r.u, knots, lim, r.controller["settled_time"])
    try:
        traj = optimise(pl, lim, x0=x0, knots=knots, substeps=8, replay=False, initial_guess=guess,
                        guess_from_swingup=False)
    except Exception as exc:
        return None, None, why + f"; from the NMPC's run: {exc}"
    traj.guess = "NMPC run"
    return traj, trajectory_controller(pl, traj), None


def damped_part(settings, offsets=(0.0, 0.01, -0.05, 0.3)) -> dict:
    """The energy law's known failure: qube2 with b1 = 2e-4 N m s/rad at 5 V, all three controllers."""
    pl = qube(5.0, b0=2.7e-4, b1=2e-4)
    out = {"b0": 2.7e-4, "b1": 2e-4, "u_max": 5.0, "offsets": list(offsets)}
    ctrls = {"energy swing-up": lambda off: swingup(pl),
             "NMPC (generated C)": lambda off, c=CNMPCController(build_problem(pl, settings)): c,
             "trajectory (0.8 u_max, min time) + TVLQR": lambda off: track_case(pl, (0, math.pi + off, 0, 0), 5.0)[1]}
    for name, make in ctrls.items():
        rows = []
        for off in offsets:
            ctrl = make(off)
            if ctrl is None:
                rows.append({"offset": off, "held": False, "no_trajectory": True})
                continue
            r = run(pl, ctrl, x0=(0, math.pi + off, 0, 0), t_final=8.0)
            rows.append({"offset": off, **metrics(pl, r), "held": held(r.controller)})
        out[name] = {"held": sum(r["held"] for r in rows), "cases": len(offsets), "per_case": rows}
        print(f"b1 = 2e-4 at 5 V (offsets {list(offsets)}): {name} {out[name]['held']}/{len(offsets)} held, "
              f"within 2 deg from {[r.get('settled_time') for r in rows]}", flush=True)
    return out


def tvlqr_held_out_part(deadline: float, voltages=(5.0, 4.0)) -> dict:
    """Trajectory + TVLQR on the held-out cases, one optimisation per case, until ``deadline`` s."""
    start = time.perf_counter()
    out = {}
    for u_max in voltages:
        cases = []
        for b0, b1 in HELD_OUT_DAMPINGS:
            pl = qube(u_max, b0=b0, b1=b1)
            for off in HELD_OUT_OFFSETS:
                if time.perf_counter() - start > deadline:
                    break
                x0 = (0.0, math.pi + off, 0.0, 0.0)
                traj, ctrl, why = track_case(pl, x0, u_max)
                row = {"b0": b0, "b1": b1, "offset": off}
                if ctrl is None:
                    row.update(held=False, no_trajectory=why)
                else:
                    r = run(pl, ctrl, x0=x0, t_final=8.0)
                    row.update(metrics(pl, r), held=held(r.controller), T=traj.t_final,
                               guess=getattr(traj, "guess", "trajopt's own"))
                cases.append(row)
                print(f"  {u_max:g} V, b0 {b0:g}, b1 {b1:g}, offset {off:g}: "
                      + ("no trajectory" if ctrl is None else f"T = {traj.t_final:.3f} s ({row['guess']}), held {row['held']}"),
                      flush=True)
        out[f"{u_max:g} V"] = {"held": sum(c["held"] for c in cases), "covered": len(cases),
                               "cases": len(HELD_OUT_DAMPINGS) * len(HELD_OUT_OFFSETS),
                               "no_trajectory": sum(1 for c in cases if c.get("no_trajectory")), "per_case": cases}
        print(f"held-out cases at {u_max:g} V, trajectory + TVLQR: {out[f'{u_max:g} V']['held']}/{len(cases)} "
              f"held of the {len(cases)} covered", flush=True)
    out["wall_s"] = time.perf_counter() - start
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="nominal,held-out,damped,tvlqr-held-out")
    ap.add_argument("--nmpc-horizon", type=int, default=NMPCSettings.horizon)
    ap.add_argument("--nmpc-max-iter", type=int, default=NMPCSettings.max_iter)
    ap.add_argument("--deadline", type=float, default=3600.0, help="tvlqr-held-out: no new case after this, s")
    ap.add_argument("--voltages", default="5,4", help="tvlqr-held-out: the input limits, V (comma-separated)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("optimal_control.json")))
    args = ap.parse_args()
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    known = {"nominal", "held-out", "damped", "tvlqr-held-out"}
    if set(parts) - known:
        ap.error(f"--parts: choose from {', '.join(sorted(known))}")
    settings = replace(NMPCSettings(), horizon=args.nmpc_horizon, max_iter=args.nmpc_max_iter)
    path = Path(args.out)
    out = json.loads(path.read_text()) if path.exists() else {}
    out["plant"] = qube().describe()
    for part, fn in (("nominal", lambda: nominal_part(settings)), ("held-out", lambda: held_out_part(settings)),
                     ("damped", lambda: damped_part(settings)),
                     ("tvlqr-held-out", lambda: tvlqr_held_out_part(
                         args.deadline, [float(v) for v in args.voltages.split(",")]))):
        if part in parts:
            out[part] = fn()
            path.write_text(json.dumps(out, indent=2) + "\n")     # each part as soon as it is done
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
