"""A bang-bang minimum-time reference for `control trajopt --min-time` (docs/optimal-control.md).

    python bench/min_time_reference.py                      # the whole table (minutes; run it niced)
    python bench/min_time_reference.py --cases 3V           # one case by name

The reference is a free-switching-time bang-bang solve: the input is ``+-u_max`` on ``m`` arcs
whose durations ``d_1 .. d_m >= 0`` are the decision variables (a zero duration removes its arc,
so ``m`` arcs hold every solution with fewer switches), the first arc's sign is given, and IPOPT
minimises ``sum d_i`` subject to reaching the upright at rest (``theta1`` a given multiple of
2 pi, both rates zero; the arm angle free, as trajopt's). Each arc is integrated by
`ARC_STEPS` RK4 steps of the plant's CasADi graph (``plant.casadi.fd``; IPOPT with a limited-memory
Hessian, exact first derivatives), and the best is replayed by CVODES at rtol = atol = 1e-12 through `furutagen.sim.simulate` (the plant's own
right-hand side, the input held exactly at the switching times): its distance from the upright at
rest at ``T`` is reported as ``end_error``.

Its seeds: the switching times of the bang-bang energy pump (`trajopt_starts.pump_run`, both first
kicks, with and without one more braking arc); the same pump pattern *cleaned* (`without_chatter`:
an arc shorter than `CHATTER_S` between two longer ones is the law's chatter at an apex; it is
dropped and its neighbours joined), with a braking arc of `BRAKE_S` appended and a short arc of the
other sign (a pre-kick of each of `PRE_KICKS_S`) put first; and the switching pattern of
trajopt's own solution (each knot interval split into its shares at +u_max and -u_max). The
cleaned, pre-kicked pump is the seed family that found the 2.5 V optimum (while writing this: at
2.5 V it converges from pre-kicks of 10 and 20 ms with braking arcs of 30 and 50 ms, not from
30 ms; at 3 V it does not converge, and the other seeds give 3 V its optimum). The pattern of
trajopt's solution makes the reference a check of trajopt's *value* (how far its held,
effort-weighted input on the knot grid is from the exact bang-bang optimum of the same structure),
not an independent global search: that is the multi-start's spread (every start's T, in the JSON).
Seeds from equal or random arcs failed to converge while writing this (the end constraint at the
upright is a narrow target), and at 2.5 V so did the 3 V optimum with a swing pair (0.15 or 0.2 s
each) inserted at each of its switches, to either upright: from all but two of them even after
the projection below, and those two reached a poorer local optimum, 2.399 s.

A seed from which IPOPT fails gets a second try (`projected_solve`): the seed's durations are first
moved onto the end constraint by a bounded least-squares fit (scipy's ``least_squares``), and IPOPT
restarts from there with a small initial barrier parameter (1e-3 instead of its default 0.1, whose
first iterations push every duration towards the middle of its bounds and off the narrow target:
at 2.5 V the pump's seed wandered to T = 4 s), and with each duration's bounds as one two-sided
constraint (from trajopt's projected pattern at 2.5 V the pair of one-sided constraints the first
try uses ran out of 500 iterations; the two-sided form converged in 78). Every seed's outcome, and
which try it took, is in the JSON (``found``); the shortest converged solve is the reference.

A start away from rest also gets two seeds by continuation (`continued_seed`): the reference of
the hanging start at the same voltage (read from the JSON of an earlier run) and its mirror image
through hanging (`mirrored`; from hanging both are optima, from another start they differ), each
re-solved along x0(s) = hanging + s (x0 - hanging) for s from 0 to 1
with the step halved on a failure. It is a local optimum of that family, an upper bound on the
global minimum; a trajopt T below it means trajopt found another switching structure. (The same
continuation in u_max from the 3 V optimum down to 2.5 V does not reach it: the 3 V family's T
rises from 1.210 s to 1.343 s by 2.867 V, where its step falls below 0.002 V, a fold; 2.5 V has
another structure, one more half swing and the other upright.)

Against it: trajopt's `optimise` with its defaults (60 knots, 10 RK4 sub-steps, every start
family), whose T is the held input's horizon; its effort term of weight 1e-3 and its switching on
the knot grid make it a little slower than the reference, never faster beyond the integration
error. A row whose excess is beyond `EXCESS_TARGET` is solved again from trajopt's own solution at
each of `FINER_KNOTS` knots (``trajopt_finer_knots``): whether the excess is the knot grid's (it
falls with more knots) or a poorer local optimum's (it does not). Writes
bench/min_time_reference.json and prints the table.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from furutagen.control.trajopt import guess_from_trajectory, optimisation_params, optimise
from furutagen.control.trajopt_starts import pump_run
from furutagen.core.errors import SolverError
from furutagen.model.params import PARAM_NAMES
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate
from furutagen.sim.torque import held

#: RK4 steps per arc; an arc lasts at most ARC_MAX s, so a step is at most 2.5 ms (the arm's
#: back-EMF mode is fast: 40 steps per arc, up to 10 ms, moved the optimum by 45 %)
ARC_STEPS = 300
ARC_MAX = 0.75
HANGING = (0.0, math.pi, 0.0, 0.0)
VOLTAGES = (2.5, 3.0, 4.0, 5.0, 6.0, 10.0)
RANDOM_SEED = 7
RANDOM_STARTS = 3
RANDOM_U_MAX = 5.0
ISSUE_START = (0.5941, 3.0775, -0.7879, -0.8863)      # issue 37: the 2 pi upright is the faster one
#: s: a pump arc shorter than this between two longer ones is chatter at an apex (`without_chatter`)
CHATTER_S = 0.06
#: s: the cleaned pump's seeds: a first arc of the other sign of each duration, a braking arc last
PRE_KICKS_S = (0.01, 0.02)
BRAKE_S = 0.05
#: s: a seed's solve replaces the best only when shorter by more than this (equal optima, e.g. a
#: solution and its mirror image from the two kicks, keep the first seed's)
TIE_S = 1e-9
#: s: IPOPT's acceptable level leaves vanishing arcs of about 1e-5 s; ``switches`` counts the sign
#: changes between arcs at least this long (the replay keeps every arc)
ARC_MIN_S = 1e-4
#: the issue's bound on trajopt's excess over the reference; a row beyond it is re-solved at more knots
EXCESS_TARGET = 0.005
FINER_KNOTS = (100, 120, 200)


def cases():
    """(name, u_max, x0) of the table: hanging at rest at each voltage, the issue's asymmetric start,
    and seeded random starts near hanging (theta0, theta1 - pi in +-0.5 rad, rates in +-1 rad/s)."""
    out = [(f"{v:g}V", v, HANGING) for v in VOLTAGES]
    out.append(("5V-issue-start", RANDOM_U_MAX, ISSUE_START))
    rng = np.random.default_rng(RANDOM_SEED)
    for i in range(RANDOM_STARTS):
        x0 = (float(rng.uniform(-0.5, 0.5)), float(math.pi + rng.uniform(-0.5, 0.5)),
              float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)))
        out.append((f"5V-random-{i}", RANDOM_U_MAX, x0))
    return out


def qube(u_max):
    base = preset_plant("qube2")
    return base.with_params(base.params.replace(u_max=u_max))


def pattern_of_held_input(u, h, u_max, sign_hint=1.0):
    """The switching pattern of a held input ``u`` (N,) on intervals of ``h`` s as bang-bang arcs:
    an interval held at ``v`` is a share ``(1 + v/u_max)/2`` at ``+u_max`` and the rest at ``-u_max``,
    the current sign first; shares below 2 % of an interval are dropped. Returns (durations, first sign)."""
    durations, signs = [], []
    for v in u:
        plus = (1.0 + float(v) / u_max) / 2.0
        current = signs[-1] if signs else sign_hint
        order = ((1.0, plus), (-1.0, 1.0 - plus)) if current > 0 else ((-1.0, 1.0 - plus), (1.0, plus))
        for sign, share in order:
            if share <= 0.02:
                continue
            if signs and signs[-1] == sign:
                durations[-1] += share * h
            else:
                signs.append(sign)
                durations.append(share * h)
    return durations, signs[0]


def pump_pattern(plant, p, u_max, x0, kick):
    """The switching times of the bang-bang energy pump run (`trajopt_starts.pump_run`) as arcs:
    (durations, first sign, the upright it arrives at) or None."""
    run = pump_run(plant, p, u_max, np.array(x0, dtype=float), kick)
    if run is None:
        return None
    t, x, u = run
    cuts = np.nonzero(np.diff(u))[0] + 1
    times = np.concatenate([[0.0], t[cuts], [t[-1]]])
    return list(np.minimum(np.diff(times), ARC_MAX)), float(np.sign(u[0])), 2 * math.pi * round(x[-1, 1] / (2 * math.pi))


def without_chatter(durations, short=CHATTER_S):
    """Arc durations with the chatter removed: an arc shorter than ``short`` s between two others is
    dropped and its two neighbours (of one sign) joined into one arc; the first and last arcs stay."""
    out, i = [float(durations[0])], 1
    while i < len(durations):
        if i + 1 < len(durations) and durations[i] < short:
            out[-1] += float(durations[i + 1])
            i += 2
        else:
            out.append(float(durations[i]))
            i += 1
    return out


def arc_function(plant, steps):
    """``A(x, u, d, p) -> x_end``: ``steps`` RK4 steps over a duration ``d`` with ``u`` held."""
    import casadi as ca

    fd = plant.casadi.fd
    x, u, h, p = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("h"), ca.SX.sym("p", len(PARAM_NAMES))
    k1 = fd(x, u, p)
    k2 = fd(x + h / 2 * k1, u, p)
    k3 = fd(x + h / 2 * k2, u, p)
    k4 = fd(x + h * k3, u, p)
    step = ca.Function("rk4_step", [x, u, h, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    many = step.mapaccum("arc_steps", steps)
    xa, ua, da, pa = ca.MX.sym("x", 4), ca.MX.sym("u"), ca.MX.sym("d"), ca.MX.sym("p", len(PARAM_NAMES))
    rows = many(xa, ca.repmat(ua, 1, steps), ca.repmat(da / steps, 1, steps),
                ca.repmat(pa, 1, steps))
    return ca.Function("arc", [xa, ua, da, pa], [rows[:, -1]])


def arcs_end(arc, p, u_max, x0, d, sign):
    """The state after the bang-bang arcs of durations ``d`` (CasADi, one per arc) from ``x0``,
    the first at ``sign * u_max``, the signs alternating."""
    import casadi as ca

    x = ca.MX(ca.DM(x0))
    for i in range(d.shape[0]):
        x = arc(x, sign * (-1) ** i * u_max, d[i], p)
    return x


def end_map(arc, p, u_max, x0, arcs, sign):
    """``E(d) -> x_end`` of ``arcs`` bang-bang arcs from ``x0`` (first sign ``sign``) and its Jacobian."""
    import casadi as ca

    d = ca.MX.sym("d", arcs)
    x = arcs_end(arc, p, u_max, x0, d, sign)
    return ca.Function("end", [d], [x]), ca.Function("end_jac", [d], [ca.jacobian(x, d)])


def projected_solve(arc, p, u_max, x0, target1, arcs, sign, d_guess):
    """The second try from a seed (see the module docstring): the durations moved onto the end
    constraint by bounded least squares, then `switching_solve` with a small initial barrier.
    (T, durations, status) or None when the fit misses the target or IPOPT fails again."""
    from scipy.optimize import least_squares

    end, jac = end_map(arc, p, u_max, x0, arcs, sign)
    goal = np.array([target1, 0.0, 0.0])
    fit = least_squares(lambda d: np.array(end(d)).reshape(-1)[1:] - goal, np.clip(d_guess, 0.0, ARC_MAX),
                        jac=lambda d: np.array(jac(d))[1:, :], bounds=(0.0, ARC_MAX),
                        xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=300)
    if float(np.max(np.abs(fit.fun))) > 1e-6:
        return None
    return switching_solve(arc, p, u_max, x0, target1, arcs, sign, np.maximum(fit.x, 1e-4), mu_init=1e-3,
                           double_sided=True)


def switching_solve(arc, p, u_max, x0, target1, arcs, sign, d_guess, mu_init=None, double_sided=False):
    """One free-switching-time solve: (T, durations (arcs,), status) or None when IPOPT fails.
    ``mu_init``: IPOPT's initial barrier parameter (None: its default, 0.1); ``double_sided``: the
    bounds on the durations as one two-sided constraint each, not two one-sided ones (see
    `projected_solve`)."""
    import casadi as ca

    opti = ca.Opti()
    d = opti.variable(arcs)
    x = arcs_end(arc, p, u_max, x0, d, sign)
    opti.minimize(ca.sum1(d))
    if double_sided:
        opti.subject_to(opti.bounded(0.0, d, ARC_MAX))
    else:
        opti.subject_to(d >= 0)
        opti.subject_to(d <= ARC_MAX)
    opti.subject_to(x[1:] == ca.DM([target1, 0.0, 0.0]))
    opti.set_initial(d, d_guess)
    options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": 150,
               "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-12, "ipopt.constr_viol_tol": 1e-10}
    if mu_init is not None:
        options["ipopt.mu_init"] = mu_init
    opti.solver("ipopt", options)
    try:
        sol = opti.solve()
    except RuntimeError:
        return None
    dv = np.maximum(np.array(sol.value(d), dtype=float).reshape(-1), 0.0)
    return float(np.sum(dv)), dv, str(sol.stats()["return_status"])


def bang_bang_profile(durations, signs, u_max):
    """Switch times (K,) and held values (K,) of the arcs with nonzero duration, merged by sign."""
    times, values, t = [], [], 0.0
    for d, s in zip(durations, signs):
        if d <= 1e-9:
            continue
        if values and values[-1] == s * u_max:
            t += d
            continue
        times.append(t)
        values.append(s * u_max)
        t += d
    return np.array(times), np.array(values), t


def mirrored(ref):
    """A hanging start's reference reflected through hanging (theta0 -> -theta0, theta1 -> 2 pi -
    theta1, u -> -u: the plant is symmetric so, its friction odd): the other optimum of the same T."""
    return {**ref, "first_sign": -ref["first_sign"], "target_theta1": 2 * math.pi - ref["target_theta1"]}


def continued_seed(arc, p, u_max, x0, base, min_step=1e-3):
    """The hanging start's reference ``base`` (a row's "reference" dict) continued to the start
    ``x0`` (see the module docstring): (durations, first sign, target theta1) or None."""
    start, goal = np.array(HANGING), np.array(x0, dtype=float)
    durations = list(base["durations"]) + [0.0]       # one more arc the family may grow
    sign, target1 = base["first_sign"], base["target_theta1"]
    s, step = 0.0, 0.1
    while s < 1.0 - 1e-12:
        nxt = min(1.0, s + step)
        got = switching_solve(arc, p, u_max, tuple(start + nxt * (goal - start)), target1, len(durations), sign,
                              durations)
        if got is None:
            step /= 2
            if step < min_step:
                return None
            continue
        s, durations, step = nxt, list(got[1]), min(0.2, 1.5 * step)
    return durations, sign, target1


def reference(u_max, x0, traj, base=None):
    """The shortest bang-bang swing-up found from the seeds (see the module docstring); ``traj`` is
    trajopt's solution of the same problem (its switching pattern is one seed)."""
    plant = qube(u_max)
    p = optimisation_params(plant)
    arc = arc_function(plant, ARC_STEPS)
    seeds = []
    for kick in (1.0, -1.0):
        got = pump_pattern(plant, p, u_max, x0, kick)
        if got is not None:
            durations, sign, target1 = got
            seeds.append((f"pump law, kick {kick:+.0f}", durations, sign, target1))
            seeds.append((f"pump law, kick {kick:+.0f}, + braking arc", durations + [BRAKE_S], sign, target1))
            for pre in PRE_KICKS_S:
                seeds.append((f"pump law, kick {kick:+.0f}, chatter removed, {1000 * pre:.0f} ms pre-kick, "
                              f"+ braking arc", [pre] + without_chatter(durations) + [BRAKE_S], -sign, target1))
    durations, sign = pattern_of_held_input(traj.u, traj.h, u_max)
    seeds.append(("trajopt's switching pattern", durations, sign, float(traj.x[-1, 1])))
    if base is not None and tuple(x0) != HANGING:
        for name, start in (("the hanging start's reference", base), ("its mirror image", mirrored(base))):
            got = continued_seed(arc, p, u_max, x0, start)
            if got is not None:
                seeds.append((f"continued from {name}", *got))
    best, found = None, []
    for name, durations, sign, target1 in seeds:
        got, how = switching_solve(arc, p, u_max, x0, target1, len(durations), sign, durations), "seed"
        if got is None:
            got, how = projected_solve(arc, p, u_max, x0, target1, len(durations), sign, durations), "projected"
        found.append({"seed": name, "arcs": len(durations), "target_theta1": target1, "try": how,
                      "T": None if got is None else got[0], "status": "failed" if got is None else got[2]})
        if got is not None and (best is None or got[0] < best["T"] - TIE_S):
            best = {"T": got[0], "durations": got[1].tolist(), "first_sign": sign, "target_theta1": target1,
                    "arcs": len(durations), "status": got[2], "seed": name, "try": how}
    if best is None:
        return {"T": None, "found": found}
    best["found"] = found
    signs = [best["first_sign"] * (-1) ** i for i in range(best["arcs"])]
    times, values, T = bang_bang_profile(best["durations"], signs, u_max)
    lasting = [sg for d, sg in zip(best["durations"], signs) if d >= ARC_MIN_S]
    best["switches"] = sum(1 for a, b in zip(lasting, lasting[1:]) if a != b)
    best["switch_times"] = times.tolist()
    best["first_input"] = float(values[0])
    r = simulate(plant, x0=x0, u=held(np.append(times, T), np.append(values, 0.0), "bang-bang"), t_final=T,
                 points=2, engine="cvodes", rtol=1e-12, atol=1e-12)
    end = r.x[-1]
    best["end_error"] = float(np.max(np.abs(end[1:] - [best["target_theta1"], 0.0, 0.0])))
    return best


def finer_knots(u_max, x0, traj, reference_T):
    """trajopt re-solved from its own solution ``traj`` at each of `FINER_KNOTS` knots (no other
    start): one dict per knot count with its T, status, replay error and excess over the reference."""
    out = []
    for knots in FINER_KNOTS:
        plant = qube(u_max)
        start = time.perf_counter()
        try:
            fine = optimise(plant, u_max, x0=x0, knots=knots, starts=(),
                            initial_guess=guess_from_trajectory(traj, knots, u_max))
        except SolverError as exc:
            out.append({"knots": knots, "error": str(exc)})
            continue
        out.append({"knots": knots, "T": fine.t_final, "status": fine.status, "replay_max_error": fine.replay_max_error,
                    "excess": fine.t_final / reference_T - 1.0, "wall_s": time.perf_counter() - start})
        print(f"  trajopt at {knots} knots from its solution: T = {fine.t_final:.5f} s, excess "
              f"{100 * out[-1]['excess']:+.3f} %", flush=True)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("min_time_reference.json")))
    args = ap.parse_args(argv)
    by_name = {c[0]: c for c in cases()}
    wanted = args.cases.split(",") if args.cases else list(by_name)
    unknown = [n for n in wanted if n not in by_name]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; the cases are {', '.join(by_name)}")
    chosen = [by_name[n] for n in wanted]          # in the order given
    out = Path(args.out)
    earlier = {r["case"]: r for r in json.loads(out.read_text()).get("rows", [])} if out.exists() else {}
    rows = []
    for name, u_max, x0 in chosen:
        start = time.perf_counter()
        try:
            traj = optimise(qube(u_max), u_max, x0=x0)
        except SolverError as exc:
            rows.append({"case": name, "u_max": u_max, "x0": list(x0), "trajopt": {"error": str(exc)}})
            print(f"{name}: trajopt failed: {exc}", flush=True)
            continue
        wall = time.perf_counter() - start
        start = time.perf_counter()
        hanging = earlier.get(f"{u_max:g}V", {}).get("reference")
        ref = reference(u_max, x0, traj, hanging if hanging and hanging.get("T") else None)
        ref_wall = time.perf_counter() - start
        row = {"case": name, "u_max": u_max, "x0": list(x0), "reference": ref, "reference_wall_s": ref_wall,
               "trajopt": {"T": traj.t_final, "status": traj.status, "target_theta1": float(traj.x[-1, 1]),
                           "replay_max_error": traj.replay_max_error, "wall_s": wall,
                           "starts": traj.extra["starts"]}}
        rows.append(row)
        if ref["T"] is None:
            print(f"{name}: no reference (every seed failed: {ref['found']}); trajopt T = {traj.t_final:.5f} s",
                  flush=True)
            continue
        row["excess"] = traj.t_final / ref["T"] - 1.0
        if row["excess"] > EXCESS_TARGET:
            row["trajopt_finer_knots"] = finer_knots(u_max, x0, traj, ref["T"])
        print(f"{name}: reference T = {ref['T']:.5f} s ({ref.get('switches')} switches, theta1 -> "
              f"{ref.get('target_theta1', float('nan')) / math.pi:.0f} pi, end error {ref.get('end_error', math.nan):.1e}, "
              f"{ref_wall:.0f} s); trajopt T = {traj.t_final:.5f} s (theta1 -> {traj.x[-1, 1] / math.pi:.0f} pi, "
              f"{wall:.0f} s); excess {100 * row.get('excess', math.nan):+.3f} %", flush=True)
    merged = dict(earlier)
    merged.update({r["case"]: r for r in rows})
    data = {"what": "minimum-time swing-up of qube2: trajopt (60 knots, 10 RK4 sub-steps, every start family) "
                    "against a free-switching-time bang-bang solve (bench/min_time_reference.py)",
            "steps_per_arc": ARC_STEPS, "arc_max_s": ARC_MAX,
            "rows": [merged[c[0]] for c in cases() if c[0] in merged]}
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(out)


if __name__ == "__main__":
    main()
