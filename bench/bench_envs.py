"""Benchmark of the Gymnasium environments: steps per second through ``gymnasium.make``.

    python bench/bench_envs.py [--steps N] [--json FILE]

Measured on ``furutagen/FurutaSwingup-v0`` with the qube2 preset (no early terminations, so
every step is a plant step; 100 Hz control, 10 RK4 substeps per step), random actions drawn
beforehand, best of several runs of one episode:

- ``c``: the environment as registered (the generated C through ctypes), with the wrappers
  ``gymnasium.make`` adds (time limit, order enforcing, passive checker);
- ``numpy``: the same environment and wrappers, the RK4 substeps done in numpy on the same
  model (`furutagen.model.numeric.NumericModel`: M, C, G from sympy ``lambdify``, friction and motor
  from `furutagen.model.plant.Plant`) - the "obvious" Python implementation;
- ``vector``: ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` with 1024
  copies stepped in one C call (steps counted per copy).

Both single-environment implementations are first checked to give the same trajectory.
The target of the issue is >= 10,000 steps/s for ``c``. Nothing here is asserted.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import gymnasium  # noqa: E402

import furutagen.envs  # noqa: E402,F401
from furutagen.envs.furuta import FurutaSwingupEnv  # noqa: E402

ENV_ID = "furutagen/FurutaSwingup-v0"


class NumpySwingupEnv(FurutaSwingupEnv):
    """The swing-up environment with its substeps in numpy (the reference implementation)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._model = self.plant.numeric

    def _f(self, x, u):
        q, dq = x[:2], x[2:]
        tau = float(self.plant.torque(u, dq[0]))
        rhs = self._model.B * tau - self._model.Cdq(q, dq) - self._model.G(q) - self.plant.friction(dq)
        return np.concatenate([dq, np.linalg.solve(self._model.M(q), rhs)])

    def step(self, action):
        s = self.setup
        u = min(max(float(np.asarray(action, dtype=float).reshape(-1)[0]), -s.u_max), s.u_max)
        x, h = self.state.copy(), s.h
        for _ in range(s.substeps):
            k1 = self._f(x, u)
            k2 = self._f(x + h / 2 * k1, u)
            k3 = self._f(x + h / 2 * k2, u)
            k4 = self._f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.state[:] = x
        reward = self.task.reward(x[0], x[1], u, s.u_max)
        return self._obs(), float(reward), False, False, {}


def _rate(env, actions, repeats=3) -> float:
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        best = max(best, len(actions) / (time.perf_counter() - start))
    return best


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000, help="steps per run of the C environment")
    ap.add_argument("--json", default=None, help="write the numbers here")
    args = ap.parse_args(argv)
    if "furutagen/FurutaSwingupNumpy-v0" not in gymnasium.registry:
        gymnasium.register(id="furutagen/FurutaSwingupNumpy-v0", entry_point=NumpySwingupEnv,
                           max_episode_steps=1000)
    rng = np.random.default_rng(0)
    steps = min(args.steps, 999)   # within one episode: no reset in the timed loop
    actions = rng.uniform(-10, 10, size=(steps, 1)).astype(np.float32)

    c_env = gymnasium.make(ENV_ID, preset="qube2")
    np_env = gymnasium.make("furutagen/FurutaSwingupNumpy-v0", preset="qube2")
    # same model, same integrator: the same trajectory (up to rounding)
    c_env.reset(seed=1)
    np_env.reset(seed=1)
    for a in actions[:300]:
        c_env.step(a)
        np_env.step(a)
    agreement = float(np.max(np.abs(c_env.unwrapped.state - np_env.unwrapped.state)))

    c_rate = _rate(c_env, actions, repeats=max(3, args.steps // steps))
    np_rate = _rate(np_env, actions[:300], repeats=2)

    n = 1024
    vec = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", preset="qube2")
    vec.reset(seed=0)
    batch = rng.uniform(-10, 10, size=(200, n, 1)).astype(np.float32)
    best = 0.0
    for _ in range(3):
        start = time.perf_counter()
        for a in batch:
            vec.step(a)
        best = max(best, n * len(batch) / (time.perf_counter() - start))
    result = {"env": ENV_ID, "preset": "qube2", "control_dt": 0.01, "substeps": 10,
              "c_steps_per_s": round(c_rate), "numpy_steps_per_s": round(np_rate),
              "speedup": round(c_rate / np_rate, 1), "vector_envs": n, "vector_steps_per_s": round(best),
              "max_state_difference_c_vs_numpy_300_steps": agreement,
              "machine": platform.processor() or platform.machine(), "python": platform.python_version()}
    print(f"| implementation | steps/s |\n|---|---|\n| C via ctypes (gymnasium.make) | {c_rate:,.0f} |\n"
          f"| numpy reference (gymnasium.make) | {np_rate:,.0f} |\n| vector env, {n} copies, one C call "
          f"| {best:,.0f} |\n\nC vs numpy after 300 steps: max state difference {agreement:.2e}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
