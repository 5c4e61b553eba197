"""What the single and the vectorised environments share: the plant, the compiled stepping loop,
the spaces and the task definitions (initial states, rewards, terminations).

The stepping loop is ``codegen/templates/envs/furuta_env.c`` linked with the generated model
(`furutagen.codegen.generate` of the plant's structure; parameters are a run-time vector), built
once per content hash into ``$FURUTAGEN_CACHE`` and called through ctypes.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from furutagen.core.errors import InputError

OBS_NAMES = ("cos_theta0", "sin_theta0", "cos_theta1", "sin_theta1", "dtheta0", "dtheta1")
ENV_SOURCE = "furuta_env.c"


@lru_cache(maxsize=None)
def library(model: str, actuator: str):
    """ctypes handle of the environments' library for this plant structure (built on first use)."""
    from furutagen import codegen
    from furutagen.codegen.engine import canonical_plant
    from furutagen.codegen.cbuild import cached_shared

    files = codegen.generate(canonical_plant(model, actuator))
    text = resources.files("furutagen.codegen").joinpath("templates", "envs", ENV_SOURCE).read_text(encoding="utf-8")
    files[ENV_SOURCE] = codegen._render(text, {"BANNER": codegen.BANNER})
    lib = ctypes.CDLL(str(cached_shared(files, ENV_SOURCE, "libfuruta_env.so")))
    vp = ctypes.c_void_p
    lib.furuta_env_step.argtypes = [vp, ctypes.c_double, vp, ctypes.c_double, ctypes.c_int]
    lib.furuta_env_step.restype = ctypes.c_int
    lib.furuta_env_step_batch.argtypes = [ctypes.c_int, vp, vp, vp, ctypes.c_int, ctypes.c_double, ctypes.c_int, vp]
    lib.furuta_env_step_batch.restype = ctypes.c_int
    return lib


def resolve_plant(preset="qube2", model=None, plant=None, sets=()):
    """The environment's `Plant`: a given one, or the preset's (with ``--set``-style overrides)."""
    if plant is not None:
        from furutagen.model.plant import as_plant

        return as_plant(plant)
    from furutagen.model.plant import resolve

    return resolve(model, preset, None, (sets,) if isinstance(sets, str) else tuple(sets))


@dataclass(frozen=True)
class Task:
    """A task: its initial-state distribution, reward and termination (see `furutagen.envs`)."""

    name: str
    max_episode_steps: int

    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def reward(self, th0, th1, u, u_max):   # scalar (math) version: the single env's hot path
        raise NotImplementedError

    def rewards(self, X, U, u_max):         # numpy version over rows of X (the vector env)
        raise NotImplementedError

    def terminated(self, th1) -> bool:
        return False

    def terminations(self, X) -> np.ndarray:
        return np.zeros(len(X), dtype=bool)


@dataclass(frozen=True)
class Balance(Task):
    """Keep the pendulum up: start near the upright, +1 per step minus effort, end outside the band."""

    name: str = "balance"
    max_episode_steps: int = 500
    band: float = 0.35            # rad, |wrap(theta1)| beyond this terminates (about 20 deg)
    effort_weight: float = 0.1
    init_angle: float = 0.1       # rad, theta0 and theta1 uniform in +-init_angle
    init_rate: float = 0.05       # rad/s

    def initial_state(self, rng):
        a, r = self.init_angle, self.init_rate
        return rng.uniform([-a, -a, -r, -r], [a, a, r, r])

    def reward(self, th0, th1, u, u_max):
        return 1.0 - self.effort_weight * (u / u_max) ** 2

    def rewards(self, X, U, u_max):
        return 1.0 - self.effort_weight * (U / u_max) ** 2

    def terminated(self, th1):
        return abs(math.pi - (math.pi - th1) % (2 * math.pi)) > self.band

    def terminations(self, X):
        return np.abs(math.pi - np.mod(math.pi - X[:, 1], 2 * math.pi)) > self.band


@dataclass(frozen=True)
class Swingup(Task):
    """Swing up from hanging: reward upright-ness (1 + cos theta1) / 2 minus effort; time limit only."""

    name: str = "swingup"
    max_episode_steps: int = 1000
    effort_weight: float = 0.05
    init_angle: float = 0.05
    init_rate: float = 0.05

    def initial_state(self, rng):
        a, r = self.init_angle, self.init_rate
        return np.array([0.0, math.pi, 0.0, 0.0]) + rng.uniform([-a, -a, -r, -r], [a, a, r, r])

    def reward(self, th0, th1, u, u_max):
        return 0.5 * (1.0 + math.cos(th1)) - self.effort_weight * (u / u_max) ** 2

    def rewards(self, X, U, u_max):
        return 0.5 * (1.0 + np.cos(X[:, 1])) - self.effort_weight * (U / u_max) ** 2


TASKS = {"balance": Balance, "swingup": Swingup}


class Setup:
    """The resolved plant, limits, timing and spaces of one environment (shared by its copies)."""

    def __init__(self, task: Task, preset="qube2", model=None, plant=None, sets=(), u_max=None,
                 control_dt: float = 0.01, substeps: int = 10, max_rate: float = 100.0):
        from gymnasium import spaces

        self.task = task
        self.plant = resolve_plant(preset, model, plant, sets)
        if self.plant.urdf_text is not None:
            raise InputError("the environments step the generated paper/rigid models, not URDF mechanics")
        limit = self.plant.params.u_max if u_max is None else float(u_max)
        if not (math.isfinite(limit) and limit > 0):
            raise InputError(f"the environment's action is bounded: give u_max=... (the plant's u_max is "
                             f"{self.plant.params.u_max!r} {self.plant.input_unit})")
        if not (isinstance(control_dt, (int, float)) and math.isfinite(control_dt) and control_dt > 0):
            raise InputError(f"control_dt must be > 0 s, got {control_dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 100_000:
            raise InputError(f"substeps must be an integer in [1, 100000], got {substeps!r}")
        if not (isinstance(max_rate, (int, float)) and math.isfinite(max_rate) and max_rate > 0):
            raise InputError(f"max_rate must be > 0 rad/s, got {max_rate!r}")
        self.u_max = limit
        self.max_rate = float(max_rate)
        self.control_dt = float(control_dt)
        self.substeps = substeps
        self.h = self.control_dt / substeps
        if u_max is not None:
            self.plant = self.plant.with_params(self.plant.params.replace(u_max=limit))
        self.p = np.ascontiguousarray(self.plant.params.vector(), dtype=float)
        self.lib = library(self.plant.model, self.plant.actuator)
        high = np.array([1, 1, 1, 1, max_rate, max_rate], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(np.float32(-limit), np.float32(limit), shape=(1,), dtype=np.float32)


def observe(X: np.ndarray, max_rate: float) -> np.ndarray:
    """Observations (n, 6) float32 of states (n, 4): cos/sin of both angles, both rates
    (clipped to +-max_rate)."""
    out = np.empty((len(X), 6), dtype=np.float32)
    out[:, 0] = np.cos(X[:, 0])
    out[:, 1] = np.sin(X[:, 0])
    out[:, 2] = np.cos(X[:, 1])
    out[:, 3] = np.sin(X[:, 1])
    out[:, 4:] = np.clip(X[:, 2:], -max_rate, max_rate)
    return out
