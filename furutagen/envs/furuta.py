"""The single Gymnasium environments (see `furutagen.envs` for the ids, defaults and formulas)."""
from __future__ import annotations

import ctypes
import math

import gymnasium
from gymnasium.error import ResetNeeded
import numpy as np

from furutagen.envs.core import (
    _UNSET,
    MODE_BAND,
    REWARD_KINDS,
    TERMINATIONS,
    Balance,
    EnvContext,
    QubeBalance,
    QubeSwingup,
    Setup,
    Swingup,
    Task,
    reads_rig_profile,
)
from furutagen.envs.core import stepper as cpython_stepper

#: Rows of observations (and info states) allocated at a time (see `FurutaEnv._new_rows`).
ROWS = 1024


class FurutaEnv(gymnasium.Env):
    """The Furuta pendulum as a Gymnasium environment, stepping the generated C.

    Parameters
    ----------
    preset, model : the plant (`furutagen.model.plant.resolve`), default ``qube2`` / its default model (rigid)
    plant : a resolved `Plant` instead (overrides ``preset``/``model``)
    sets : ``("NAME=VALUE", ...)`` parameter overrides, as ``--set``
    voltage_limit : V, the action bound of a motor (default the task's: 3 V for the Qube ids)
    u_max : the action bound in the actuator's unit (any actuator; instead of ``voltage_limit``)
    control_hz : Hz, the control rate (the action is held for 1 / control_hz; zero-order hold)
    control_dt : s, the same as a period (the older name; give one of the two)
    substeps : RK4 steps per period (default ceil(period / 1 ms); ``furuta_rk4_step``)
    arm_limit : rad, ``|theta0| > arm_limit`` terminates with reward ``-arm_penalty`` (None: no limit)
    arm_penalty : the reward of the step that crosses the arm limit is ``-arm_penalty``
    max_episode_seconds : s, the episode is truncated at the first step ending at or after it
    convention : ``"furutagen"`` (theta1) or ``"quanser"`` (alpha = -theta1) for observations and info
    observation : ``"trig"`` (cos/sin of both angles and both rates) or ``"angles"`` (gym-brt's)
    effort_weight : the weight of ``(u / u_max)^2`` in the reward
    render_mode : None or ``"rgb_array"``
    max_rate : rad/s, the observed rates are clipped to +-max_rate (the state is not)
    task : a `furutagen.envs.core.Task` (what the subclasses fix)
    stepper : ``"auto"`` (the CPython extension ``furuta_env_py.c`` if it builds here, else
        ctypes), ``"cpython"`` (that extension or an error) or ``"ctypes"``; the same C, the same
        results (tested), different Python overhead per step (``bench/bench_envs.py``)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    @reads_rig_profile
    def __init__(self, preset="qube2", model=None, plant=None, sets=(), u_max=None, control_dt=None,
                 substeps=None, render_mode=None, task: Task | None = None, max_rate=100.0, *, control_hz=None,
                 voltage_limit=_UNSET, arm_limit=_UNSET, arm_penalty=None, max_episode_seconds=None,
                 convention="furutagen", observation=None, effort_weight=None, stepper="auto"):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        s = self.setup = Setup(task or self.default_task(), preset, model, plant, sets, u_max, control_dt,
                               substeps, max_rate, control_hz=control_hz, voltage_limit=voltage_limit,
                               arm_limit=arm_limit, arm_penalty=arm_penalty,
                               max_episode_seconds=max_episode_seconds, convention=convention,
                               observation=observation, effort_weight=effort_weight)
        self.task = s.task
        self.observation_space = s.observation_space
        self.action_space = s.action_space
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1 / s.control_dt))}
        self.state = np.zeros(4)
        self._aux = np.zeros(9)
        kind = self.task.reward_kind
        self._ctx = EnvContext(self.state.ctypes.data, s.p.ctypes.data, s.h, s.substeps,
                               int(s.convention == "quanser"), int(s.observation == "angles"), s.max_rate,
                               None, self._aux.ctypes.data, REWARD_KINDS.get(kind, 0),
                               float(self.task.effort_weight), s.u_max, s.arm_limit, float(self.task.arm_penalty),
                               self.task.band if kind is not None else math.inf, None, 0, 0, s.max_steps,
                               s.control_dt, MODE_BAND)
        self._ctx_ptr = ctypes.addressof(self._ctx)
        self._new_rows()
        if stepper not in ("auto", "cpython", "ctypes"):
            raise ValueError(f"stepper must be 'auto', 'cpython' or 'ctypes', got {stepper!r}")
        ext = None
        if stepper != "ctypes" and kind is not None:   # a Python-side reward needs the ctypes path
            ext = cpython_stepper(s.plant.model, s.plant.actuator)
            if ext is None and stepper == "cpython":
                raise RuntimeError("the CPython stepper cannot be built here (no Python.h?): use stepper='ctypes'")
        self.stepper = "cpython" if ext is not None else "ctypes"
        if ext is not None:
            # the step is a C method bound to this environment's context (furuta_env_py.c does what
            # FurutaEnv.step below does): one call from the wrappers into C per step, no Python
            # frame in between; the stepper holds the context and the arrays it points into
            self._stepper = ext.Stepper(self._ctx_ptr, (self._ctx, self.state, self._aux, s.p))
            self.step = self._stepper.step
        self._run = s.lib.furuta_env_run
        self._python_reward = kind is None   # a task whose reward furuta_env.c does not know
        self._max_steps = s.max_steps
        self._dt = s.control_dt
        self._steps = 0
        self._ended = False       # the ctypes step's end of episode (the C stepper keeps its own)
        self._renderer = None

    @staticmethod
    def default_task() -> Task:
        raise NotImplementedError

    def _new_rows(self) -> None:
        """Fresh rows for the C side to write the observations and info states into.

        Each step returns views of one new row (no copy); a block of ROWS rows is allocated at a
        time and never written again once handed out, so a returned observation never changes."""
        self._obs_rows = np.empty((ROWS,) + self.observation_space.shape, dtype=np.float32)
        self._state_rows = np.empty((ROWS, 4))
        self._ctx.obs = self._obs_rows.ctypes.data
        self._ctx.states = self._state_rows.ctypes.data
        self._ctx.row = 0
        self._row = 0

    @property
    def plant(self):
        return self.setup.plant

    def reset(self, *, seed=None, options=None):
        """Start from the task's initial-state distribution (``options={"state": x0}`` to choose,
        furutagen's convention)."""
        super().reset(seed=seed)
        if options and "state" in options:
            x0 = np.asarray(options["state"], dtype=float).reshape(4)
        else:
            x0 = self.task.initial_state(self.np_random)
        self.state[:] = x0
        self._steps = 0
        self._ended = False
        self._ctx.steps = 0
        if self.stepper == "cpython":   # it leaves no row pointers behind: hand over two new arrays
            obs, state = np.empty(self.observation_space.shape, dtype=np.float32), np.empty(4)
            self._ctx.obs, self._ctx.states, self._ctx.row = obs.ctypes.data, state.ctypes.data, 0
            self.setup.lib.furuta_env_observe(self._ctx_ptr, 0.0)
            self._ctx.obs = self._ctx.states = None   # no pointer into arrays the user now owns
        else:
            if self._row == ROWS:
                self._new_rows()
            i = self._row
            self.setup.lib.furuta_env_observe(self._ctx_ptr, 0.0)
            self._row = i + 1
            obs, state = self._obs_rows[i], self._state_rows[i]
        _, _, _, _, _, tau, energy, alpha, _ = self._aux.tolist()
        return obs, {"state": state, "time": 0.0, "voltage": 0.0, "tau": tau, "energy": energy,
                     "mode": "balance" if abs(alpha) <= MODE_BAND else "swing"}

    def step(self, action):
        # the ctypes path (the CPython stepper replaces this method per instance when it builds):
        # one foreign call, then only the info dict (see bench/bench_envs.py)
        try:
            u = float(action[0])
        except (TypeError, IndexError):
            u = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if self._ended:
            raise ResetNeeded("step() after the episode ended (terminated or truncated): call reset() first")
        if u != u:
            raise ValueError("the action is NaN")
        if self._row == ROWS or not self._ctx.obs:   # (no rows: the CPython stepper ran before)
            self._new_rows()
        i = self._row
        code = self._run(self._ctx_ptr, u)
        self._row = i + 1
        self._steps = k = self._steps + 1
        th0, th1, _, _, voltage, tau, energy, alpha, reward = self._aux.tolist()
        obs = self._obs_rows[i]
        info = {"state": self._state_rows[i], "time": k * self._dt, "voltage": voltage, "tau": tau,
                "energy": energy, "mode": "balance" if abs(alpha) <= MODE_BAND else "swing"}
        if self._python_reward and code == 0:
            reward = float(self.task.reward(th0, th1, voltage, self.setup.u_max))
            code = 3 if self.task.fell(th1) else 0
        if code:
            info["termination"] = TERMINATIONS[code]
            self._ended = True
            return obs, reward, True, False, info
        if k >= self._max_steps:
            info["truncation"] = "time_limit"
            self._ended = True
            return obs, reward, False, True, info
        return obs, reward, False, False, info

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


class QubeSwingupEnv(FurutaEnv):
    """``furutagen/QubeSwingup-v0``: gym-brt's QubeSwingupEnv task (see `furutagen.envs`)."""

    @staticmethod
    def default_task():
        return QubeSwingup()

    def __init__(self, *args, convention="quanser", **kwargs):
        super().__init__(*args, convention=convention, **kwargs)


class QubeBalanceEnv(FurutaEnv):
    """``furutagen/QubeBalance-v0``: gym-brt's QubeBalanceEnv task (see `furutagen.envs`)."""

    @staticmethod
    def default_task():
        return QubeBalance()

    def __init__(self, *args, convention="quanser", **kwargs):
        super().__init__(*args, convention=convention, **kwargs)
