"""The single Gymnasium environments `FurutaBalanceEnv` and `FurutaSwingupEnv` (see `furutagen.envs`)."""
from __future__ import annotations

import math

import gymnasium
import numpy as np

from furutagen.envs.core import Balance, Setup, Swingup, Task

class FurutaEnv(gymnasium.Env):
    """The Furuta pendulum as a Gymnasium environment, stepping the generated C.

    Parameters
    ----------
    preset, model : the plant (`furutagen.model.plant.resolve`), default ``qube2`` / its default model (rigid)
    plant : a resolved `Plant` instead (overrides ``preset``/``model``)
    sets : ``("NAME=VALUE", ...)`` parameter overrides, as ``--set``
    u_max : the action bound in the actuator's unit (default the plant's ``u_max``)
    control_dt : s, the period the action is held for (zero-order hold)
    substeps : RK4 steps per period (``furuta_rk4_step``, step ``control_dt / substeps``)
    render_mode : None or ``"rgb_array"``
    max_rate : rad/s, the observed rates are clipped to +-max_rate (the state is not)
    task : a `furutagen.envs.core.Task` (what the subclasses fix)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, preset="qube2", model=None, plant=None, sets=(), u_max=None, control_dt=0.01,
                 substeps=10, render_mode=None, task: Task | None = None, max_rate=100.0):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.setup = Setup(task or self.default_task(), preset, model, plant, sets, u_max, control_dt,
                           substeps, max_rate)
        self.task = self.setup.task
        self.observation_space = self.setup.observation_space
        self.action_space = self.setup.action_space
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1 / self.setup.control_dt))}
        self.state = np.zeros(4)
        self._xptr = self.state.ctypes.data
        self._pptr = self.setup.p.ctypes.data
        self._step_fn = self.setup.lib.furuta_env_step
        self._renderer = None

    @staticmethod
    def default_task() -> Task:
        raise NotImplementedError

    @property
    def plant(self):
        return self.setup.plant

    def _obs(self) -> np.ndarray:
        th0, th1, d0, d1 = self.state.tolist()
        r = self.setup.max_rate
        d0 = min(max(d0, -r), r)
        d1 = min(max(d1, -r), r)
        return np.array([math.cos(th0), math.sin(th0), math.cos(th1), math.sin(th1), d0, d1], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        """Start from the task's initial-state distribution (``options={"state": x0}`` to choose)."""
        super().reset(seed=seed)
        if options and "state" in options:
            x0 = np.asarray(options["state"], dtype=float).reshape(4)
        else:
            x0 = self.task.initial_state(self.np_random)
        self.state[:] = x0
        return self._obs(), {}

    def step(self, action):
        u = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if u != u:
            raise ValueError("the action is NaN")
        s = self.setup
        u = min(max(u, -s.u_max), s.u_max)
        ok = self._step_fn(self._xptr, u, self._pptr, s.h, s.substeps) == 0
        if not ok:   # the state blew up: end the episode, keep the observation finite
            self.state[:] = np.nan_to_num(self.state)
            return self._obs(), 0.0, True, False, {}
        th1 = self.state[1]
        reward = self.task.reward(self.state[0], th1, u, s.u_max)
        return self._obs(), float(reward), self.task.terminated(th1), False, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from furutagen.envs.render import RigRenderer

            self._renderer = RigRenderer(self.plant.params)
        return self._renderer.draw(self.state)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class FurutaBalanceEnv(FurutaEnv):
    """``furutagen/FurutaBalance-v0``: keep the pendulum upright (see `furutagen.envs`)."""

    @staticmethod
    def default_task():
        return Balance()


class FurutaSwingupEnv(FurutaEnv):
    """``furutagen/FurutaSwingup-v0``: swing the pendulum up from hanging (see `furutagen.envs`)."""

    @staticmethod
    def default_task():
        return Swingup()
