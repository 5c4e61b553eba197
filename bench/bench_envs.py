"""Benchmark of the Gymnasium environments: the single environment's step through
``gymnasium.make`` against a plainly written scalar-Python environment of the same plant and
integrator, and the vector environment's copies per second.

    python bench/bench_envs.py [--steps N] [--pairs P] [--json FILE]

What is compared (``furutagen/QubeSwingup-v0``, qube2 preset: 250 Hz, 4 RK4 substeps of 1 ms
per step, +-3 V, the arm limit on):

- ``c``: the environment as registered, through ``gymnasium.make`` (order enforcing and
  passive checker wrappers): its step is one call into C (the CPython stepper
  ``furuta_env_py.c``: the RK4 loop, the observation, reward, terminations and the info dict);
- ``c (ctypes)``: the same with ``stepper="ctypes"`` (one ctypes call, the info dict built in
  Python), what runs where Python's headers are missing;
- ``python``: `ScalarQubeSwingupEnv` below, written the way gym-brt writes its simulator: the
  paper model's equations with ``math.sin``/``math.cos``, a scalar classic RK4 with the same
  substeps, the same reward, terminations, truncation, observation and ``info`` (energy and
  torque computed in Python), registered and made through ``gymnasium.make`` with the same
  wrappers;
- ``vector``: ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` with 1024
  copies stepped in one C call (copies x steps per second).

Both single environments are first run on the same actions from the same seed and must give
the same states (printed). The actions are drawn beforehand; the timed runs alternate
(c, python, c, python, ...) in one process so that both see the same machine load (the C run
repeats the actions ``--c-repeat`` times so that the two runs of a pair last about as long), and
the ratio is the median of the per-pair ratios. Nothing here is asserted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import gymnasium  # noqa: E402

import furutagen.envs  # noqa: E402,F401
from furutagen.envs.core import MODE_BAND, QubeSwingup  # noqa: E402

ENV_ID = "furutagen/QubeSwingup-v0"
REF_ID = "bench/ScalarQubeSwingup-v0"


class ScalarQubeSwingupEnv(gymnasium.Env):
    """QubeSwingup-v0 in plain scalar Python (paper model, DC motor, viscous damping, RK4)."""

    metadata = {"render_modes": []}

    def __init__(self, preset="qube2"):
        from furutagen.model.plant import preset_plant

        self.ref = gymnasium.make(ENV_ID, preset=preset, model="paper").unwrapped   # only for its spaces and settings
        s = self.ref.setup
        p = s.plant.params
        if p.fc0 or p.fc1 or s.plant.model != "paper" or s.plant.actuator != "dcmotor":
            raise SystemExit("the scalar reference is the paper model with a DC motor and no Coulomb friction")
        self.observation_space, self.action_space = s.observation_space, s.action_space
        self.task = QubeSwingup()
        self.a = p.I0 + p.L0 ** 2 * p.m1     # M00 = a + b sin^2 th1
        self.b = p.l1 ** 2 * p.m1
        self.c = p.L0 * p.l1 * p.m1          # M01 = c cos th1
        self.d = p.I1 + p.l1 ** 2 * p.m1     # M11
        self.mgl = p.m1 * p.g * p.l1
        self.b0, self.b1 = p.b0, p.b1
        self.kt = p.eta * p.Kg * p.km / p.Rm
        self.ke = p.Kg * p.km
        self.u_max = s.u_max
        self.dt, self.n = s.control_dt, s.substeps
        self.arm_limit, self.max_steps = s.arm_limit, s.max_steps
        self.state = [0.0, 0.0, 0.0, 0.0]
        self.steps = 0
        del preset_plant

    def f(self, th0, th1, d0, d1, u):
        s, co = math.sin(th1), math.cos(th1)
        tau = self.kt * (u - self.ke * d0)
        m00 = self.a + self.b * s * s
        m01 = self.c * co
        r0 = tau - self.b0 * d0 - (2 * self.b * s * co * d0 * d1 - self.c * s * d1 * d1)
        r1 = -self.b1 * d1 + self.b * s * co * d0 * d0 + self.mgl * s
        det = m00 * self.d - m01 * m01
        return d0, d1, (self.d * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det

    def energy(self, th0, th1, d0, d1):
        s, co = math.sin(th1), math.cos(th1)
        T = 0.5 * ((self.a + self.b * s * s) * d0 * d0 + 2 * self.c * co * d0 * d1 + self.d * d1 * d1)
        return T + self.mgl * (co - 1.0)

    def observe(self, u):
        th0, th1, d0, d1 = self.state
        alpha, dalpha = -th1, -d1
        r = self.ref.setup.max_rate
        obs = np.array([th0, (alpha + math.pi) % (2 * math.pi) - math.pi, min(max(d0, -r), r),
                        min(max(dalpha, -r), r)], dtype=np.float32)
        wrapped = math.pi - (math.pi - alpha) % (2 * math.pi)
        info = {"state": np.array([th0, alpha, d0, dalpha]), "time": self.steps * self.dt, "voltage": u,
                "tau": self.kt * (u - self.ke * d0), "energy": self.energy(th0, th1, d0, d1),
                "mode": "balance" if abs(wrapped) <= MODE_BAND else "swing"}
        return obs, info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = [float(v) for v in self.task.initial_state(self.np_random)]
        self.steps = 0
        return self.observe(0.0)

    def step(self, action):
        u = min(max(float(action[0]), -self.u_max), self.u_max)
        th0, th1, d0, d1 = self.state
        h = self.dt / self.n
        f = self.f
        for _ in range(self.n):   # classic RK4, written out on scalars
            a0, a1, a2, a3 = f(th0, th1, d0, d1, u)
            b0, b1, b2, b3 = f(th0 + h / 2 * a0, th1 + h / 2 * a1, d0 + h / 2 * a2, d1 + h / 2 * a3, u)
            c0, c1, c2, c3 = f(th0 + h / 2 * b0, th1 + h / 2 * b1, d0 + h / 2 * b2, d1 + h / 2 * b3, u)
            e0, e1, e2, e3 = f(th0 + h * c0, th1 + h * c1, d0 + h * c2, d1 + h * c3, u)
            th0 += h / 6 * (a0 + 2 * b0 + 2 * c0 + e0)
            th1 += h / 6 * (a1 + 2 * b1 + 2 * c1 + e1)
            d0 += h / 6 * (a2 + 2 * b2 + 2 * c2 + e2)
            d1 += h / 6 * (a3 + 2 * b3 + 2 * c3 + e3)
        x = [th0, th1, d0, d1]
        self.state = x
        self.steps += 1
        obs, info = self.observe(u)
        if abs(x[0]) > self.arm_limit:
            info["termination"] = "arm_limit"
            return obs, -self.task.arm_penalty, True, False, info
        reward = self.task.reward(x[0], -x[1], u, self.u_max)
        truncated = self.steps >= self.max_steps
        if truncated:
            info["truncation"] = "time_limit"
        return obs, reward, False, truncated, info


def _run(env, actions, seed=0):
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def _agreement(c_env, py_env, actions):
    """Max |state difference| and the number of steps run on the same actions and seed."""
    c_env.reset(seed=7)
    py_env.reset(seed=7)
    worst, n = 0.0, 0
    for a in actions:
        _, r1, t1, u1, i1 = c_env.step(a)
        _, r2, t2, u2, i2 = py_env.step(a)
        worst = max(worst, float(np.max(np.abs(i1["state"] - i2["state"]))), abs(r1 - r2))
        n += 1
        if (t1, u1) != (t2, u2):
            raise SystemExit(f"the two environments disagree on the episode's end at step {n}")
        if t1 or u1:
            break
    return worst, n


def _breakdown(c_env, ct_env, py_env, number=20000) -> dict:
    """Where a step's time goes: microseconds per call (best of 5 timeit runs, arm limit off so
    that no episode ends), from the wrappers down to the C loop alone."""
    import timeit

    from furutagen.envs.core import library

    def per_call(fn, n=number):
        return round(min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6, 3)

    a = np.array([1.0], dtype=np.float32)
    out = {}
    for name, env in (("c", c_env), ("c_ctypes", ct_env), ("python", py_env)):
        u = env.unwrapped
        saved = getattr(u, "_ctx", None) and u._ctx.arm_limit
        if saved is not None:
            u._ctx.arm_limit = math.inf
        else:
            u.arm_limit = math.inf
        env.reset(seed=0)
        out[f"{name}_through_make"] = per_call(lambda env=env: env.step(a), number // (10 if name == "python" else 1))
        env.reset(seed=0)
        out[f"{name}_unwrapped"] = per_call(lambda u=u: u.step(a), number // (10 if name == "python" else 1))
        if saved is not None:
            u._ctx.arm_limit = saved
        else:
            u.arm_limit = u.ref.setup.arm_limit
    u = ct_env.unwrapped
    u._ctx.obs = u._ctx.states = None   # the bare call writes no rows (FurutaEnv.step hands out fresh ones)
    out["furuta_env_run_via_ctypes"] = per_call(lambda: u.setup.lib.furuta_env_run(u._ctx_ptr, 1.0))
    u._new_rows()
    s = u.setup
    n = 2000
    X = np.tile([0.1, 3.0, 0.2, 0.1], (n, 1))
    U, fin = np.full(n, 1.0), np.ones(n, dtype=np.intc)
    lib = library(s.plant.model, s.plant.actuator)
    args = (n, X.ctypes.data, U.ctypes.data, s.p.ctypes.data, 0, s.h, s.substeps, fin.ctypes.data)
    out["c_rk4_period_alone"] = round(per_call(lambda: lib.furuta_env_step_batch(*args), 50) / n, 3)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096, help="steps per timed run (each env)")
    ap.add_argument("--pairs", type=int, default=9, help="interleaved (c, python) timed pairs")
    ap.add_argument("--c-repeat", type=int, default=10,
                    help="the C run steps the action sequence this many times (runs of similar length)")
    ap.add_argument("--json", default=None, help="write the numbers here")
    args = ap.parse_args(argv)
    if REF_ID not in gymnasium.registry:
        gymnasium.register(id=REF_ID, entry_point=ScalarQubeSwingupEnv)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-3, 3, size=(args.steps, 1)).astype(np.float32)

    c_env = gymnasium.make(ENV_ID, model="paper")   # the model the scalar reference writes out
    ct_env = gymnasium.make(ENV_ID, model="paper", stepper="ctypes")
    py_env = gymnasium.make(REF_ID)
    if c_env.unwrapped.stepper != "cpython":
        print("note: the CPython stepper did not build here; 'c' is the ctypes path", file=sys.stderr)
    wrappers = tuple([w for w in str(env).split("<")[:-2] if w] for env in (c_env, py_env))
    agreement, agree_steps = _agreement(c_env, py_env, actions)
    agreement_ct, _ = _agreement(ct_env, py_env, actions)

    for env in (c_env, ct_env, py_env):   # warm-up
        _run(env, actions[:500])
    c_rates, ct_rates, py_rates, ratios, ct_ratios = [], [], [], [], []
    c_actions = np.concatenate([actions] * args.c_repeat)   # the timed runs last about as long
    for _ in range(args.pairs):
        c = _run(c_env, c_actions)
        py = _run(py_env, actions)
        ct = _run(ct_env, c_actions)
        c_rates.append(c)
        ct_rates.append(ct)
        py_rates.append(py)
        ratios.append(c / py)
        ct_ratios.append(ct / py)

    n = 1024
    vec = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", model="paper")
    vec.reset(seed=0)
    batch = rng.uniform(-3, 3, size=(100, n, 1)).astype(np.float32)
    vec_rates = []
    for _ in range(5):
        start = time.perf_counter()
        for a in batch:
            vec.step(a)
        vec_rates.append(n * len(batch) / (time.perf_counter() - start))

    breakdown = _breakdown(c_env, ct_env, py_env)
    s = c_env.unwrapped.setup
    result = {"env": ENV_ID, "preset": "qube2", "control_hz": 1 / s.control_dt, "substeps": s.substeps,
              "wrappers": wrappers[0], "reference_wrappers": wrappers[1],
              "steps_per_run": {"c": args.steps * args.c_repeat, "python": args.steps}, "pairs": args.pairs,
              "stepper": c_env.unwrapped.stepper,
              "c_steps_per_s_median": round(statistics.median(c_rates)),
              "c_ctypes_steps_per_s_median": round(statistics.median(ct_rates)),
              "python_steps_per_s_median": round(statistics.median(py_rates)),
              "ratio_median": round(statistics.median(ratios), 2),
              "ratio_min": round(min(ratios), 2), "ratio_max": round(max(ratios), 2),
              "ratio_ctypes_median": round(statistics.median(ct_ratios), 2),
              "ratio_ctypes_min": round(min(ct_ratios), 2), "ratio_ctypes_max": round(max(ct_ratios), 2),
              "vector_envs": n, "vector_copy_steps_per_s_median": round(statistics.median(vec_rates)),
              "microseconds_per_step": breakdown,
              "agreement_max_abs_difference": agreement, "agreement_ctypes_max_abs_difference": agreement_ct,
              "agreement_steps": agree_steps, "load_average_1min": round(os.getloadavg()[0], 2),
              "cpus": os.cpu_count(),
              "machine": platform.processor() or platform.machine(), "python": platform.python_version(),
              "numpy": np.__version__, "gymnasium": gymnasium.__version__}
    print(f"| implementation (through gymnasium.make) | steps/s (median of {args.pairs}) |\n|---|---|\n"
          f"| C, one call per step (`{ENV_ID}`, stepper {result['stepper']}) | {result['c_steps_per_s_median']:,} |\n"
          f"| C through ctypes (`stepper=\"ctypes\"`) | {result['c_ctypes_steps_per_s_median']:,} |\n"
          f"| scalar Python, same plant and RK4 | {result['python_steps_per_s_median']:,} |\n"
          f"| vector env, {n} copies, one C call (copy-steps/s) | "
          f"{result['vector_copy_steps_per_s_median']:,} |\n\n"
          f"ratio C / Python: median {result['ratio_median']} (pairs: {result['ratio_min']}..{result['ratio_max']}); "
          f"ctypes / Python: median {result['ratio_ctypes_median']} "
          f"({result['ratio_ctypes_min']}..{result['ratio_ctypes_max']}); load average {result['load_average_1min']}; "
          f"microseconds per step: {breakdown}; "
          f"the two agree to {agreement:.1e} over {agree_steps} steps")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
