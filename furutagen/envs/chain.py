"""Gymnasium environments of a rotary chain (the double rotary pendulum and longer chains).

They share the single pendulum's core (`furutagen.envs.core`: `Setup` resolves the plant, the
action bound, the timing, the arm limit and sizes the spaces from the plant) and differ in how they
step: the compiled loop of the Furuta tasks is the single pendulum's, so a chain steps its own
CasADi graph, ``substeps`` classical RK4 steps of the plant's forward dynamics over each control
period with the action held (`furutagen.control.trajopt.rk4_interval`: the same integrator the
swing-up transcription uses). Nothing here looks at the number of links: the sizes are the
plant's, and a one-link plant (``preset="paper"``) runs too.

Tasks (the angles are each link's absolute angle from the upward vertical, ``phik = theta1 + ...
+ thetak``; the state is furutagen's, relative joint angles):

- `ChainBalance`: start within +-0.05 rad (every angle) and +-0.05 rad/s (every rate) of all-up;
  reward ``1 - w (u / u_max)^2`` per step; terminated when any ``|wrap(phik)|`` passes 0.35 rad;
- `ChainSwingup`: start hanging (every link down) with the same noise; reward the mean over the
  links of ``(1 + cos phik) / 2`` minus ``w (u / u_max)^2``; time limit only.

Both bound the arm at +-pi/2 rad (reward ``-arm_penalty`` on the step that crosses it) and, for a
plant without an input limit of its own, bound the action by the task's ``default_u_max``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium
from gymnasium.error import ResetNeeded
import numpy as np

from furutagen.envs.core import _UNSET, ARM_OBS_LIMIT, MODE_BAND, Setup, Task, reads_rig_profile, wrap


def link_angles(x) -> np.ndarray:
    """Each link's absolute angle from the upward vertical, wrapped to (-pi, pi]: (n,) of the state
    x (2 (n + 1),)."""
    nq = len(x) // 2
    return wrap(np.cumsum(np.asarray(x[1:nq], dtype=float)))


@dataclass(frozen=True)
class ChainTask(Task):
    """A task of a rotary chain: its start and reward over every link (see the module docstring)."""

    control_hz: float = 100.0
    #: N m: the double preset is a torque source without a limit; 2 N m is the bound of the
    #: docs' swing-up table (docs/chains-control.md)
    default_u_max: float | None = 2.0
    init_angle: float = 0.05
    init_rate: float = 0.05
    hanging: bool = False

    def chain_initial_state(self, rng: np.random.Generator, nx: int) -> np.ndarray:
        nq = nx // 2
        centre = np.zeros(nx)
        if self.hanging:            # link 1 down, every further link straight on: all links down
            centre[1] = math.pi
        a, r = self.init_angle, self.init_rate
        return centre + rng.uniform([-a] * nq + [-r] * nq, [a] * nq + [r] * nq)

    def chain_reward(self, x, u: float, u_max: float) -> float:
        raise NotImplementedError

    def chain_fell(self, x) -> bool:
        return bool(np.any(np.abs(link_angles(x)) > self.band))


@dataclass(frozen=True)
class ChainBalance(ChainTask):
    """Keep every link up: +1 per step minus effort; end when a link leaves the band."""

    name: str = "chain-balance"
    max_episode_seconds: float = 5.0
    band: float = 0.35
    effort_weight: float = 0.1

    def chain_reward(self, x, u, u_max):
        return 1.0 - self.effort_weight * (u / u_max) ** 2


@dataclass(frozen=True)
class ChainSwingup(ChainTask):
    """Swing every link up from hanging: the links' mean upright-ness minus effort; time limit only."""

    name: str = "chain-swingup"
    max_episode_seconds: float = 10.0
    effort_weight: float = 0.05
    hanging: bool = True

    def chain_reward(self, x, u, u_max):
        return float(np.mean(0.5 * (1.0 + np.cos(link_angles(x))))) - self.effort_weight * (u / u_max) ** 2


def observe_chain(x, max_rate: float, kind: str = "trig") -> np.ndarray:
    """The observation (float32) of the state x (2 (n + 1),): ``"trig"`` is (cos, sin of every joint
    angle, then every rate clipped to +-max_rate), 3 (n + 1) numbers; ``"angles"`` (theta0 clipped to
    +-ARM_OBS_LIMIT, every link joint wrapped to [-pi, pi), the clipped rates), 2 (n + 1) numbers."""
    x = np.asarray(x, dtype=float)
    nq = len(x) // 2
    rates = np.clip(x[nq:], -max_rate, max_rate)
    if kind == "trig":
        q = x[:nq]
        trig = np.column_stack([np.cos(q), np.sin(q)]).ravel()
        return np.concatenate([trig, rates]).astype(np.float32)
    angles = np.concatenate([[np.clip(x[0], -ARM_OBS_LIMIT, ARM_OBS_LIMIT)],
                             np.mod(x[1:nq] + math.pi, 2 * math.pi) - math.pi])
    return np.concatenate([angles, rates]).astype(np.float32)


class ChainEnv(gymnasium.Env):
    """A rotary chain as a Gymnasium environment, stepping the plant's CasADi graph by RK4.

    The keyword arguments are the Furuta environments' (`furutagen.envs.furuta.FurutaEnv`) except
    ``convention`` (furutagen's only: the chain's) and ``render_mode`` (none: the renderer draws one
    pendulum). The default plant is the ``double`` preset. ``info``: ``state`` (2 (n + 1),), ``time``
    s, ``u`` (the applied input), ``tau`` N m, ``energy`` J, ``link_angles`` (n,) rad, ``mode``
    ("balance" while every link is within 20 deg of up, else "swing"); on the last step
    ``termination`` ("arm_limit", "pendulum_fell", "non_finite") or ``truncation`` ("time_limit").
    """

    metadata = {"render_modes": [], "render_fps": 100}

    @reads_rig_profile
    def __init__(self, preset="double", model=None, plant=None, sets=(), u_max=None, control_dt=None,
                 substeps=None, render_mode=None, task: ChainTask | None = None, max_rate=100.0, *,
                 control_hz=None, arm_limit=_UNSET, arm_penalty=None, max_episode_seconds=None,
                 observation=None, effort_weight=None, convention=None):
        if convention not in (None, "furutagen"):
            raise ValueError(f"the chain environments are in furutagen's convention (a chain's joint angles, "
                             f"theta1 = 0 upright); convention={convention!r} is the single pendulum's")
        if render_mode is not None:
            raise ValueError(f"the chain environments do not render (render_mode None), got {render_mode!r}")
        from furutagen.control.transcription import optimisation_params, rk4_interval

        s = self.setup = Setup(task or self.default_task(), preset, model, plant, sets, u_max, control_dt,
                               substeps, max_rate, control_hz=control_hz, arm_limit=arm_limit,
                               arm_penalty=arm_penalty, max_episode_seconds=max_episode_seconds,
                               observation=observation, effort_weight=effort_weight, compiled=False)
        self.task = s.task
        self.render_mode = None
        self.observation_space = s.observation_space
        self.action_space = s.action_space
        self.metadata = {**self.metadata, "render_fps": max(1, round(1 / s.control_dt))}
        plant = s.plant
        self.nx, self.nq = plant.nx, plant.nq
        # one control period: the action held over `substeps` RK4 steps of h; the bound is the action
        # space's clip below, not the graph's (its u_max is lifted, as in the transcription)
        self._period = rk4_interval(plant, s.substeps)
        self._p = optimisation_params(plant)
        self._energy = plant.casadi.energy
        self.state = np.zeros(self.nx)
        self._steps = 0
        self._ended = True

    @staticmethod
    def default_task() -> ChainTask:
        raise NotImplementedError

    @property
    def plant(self):
        return self.setup.plant

    def _observation(self) -> np.ndarray:
        return observe_chain(self.state, self.setup.max_rate, self.setup.observation)

    def _info(self, u: float) -> dict:
        s = self.setup
        angles = link_angles(self.state)
        return {"state": self.state.copy(), "time": self._steps * s.control_dt, "u": u,
                "tau": float(s.plant.torque(u, self.state[self.nq])),
                "energy": float(self._energy(self.state, s.plant.params.vector())),
                "link_angles": angles, "mode": "balance" if np.all(np.abs(angles) <= MODE_BAND) else "swing"}

    def reset(self, *, seed=None, options=None):
        """Start from the task's initial-state distribution (``options={"state": x0}`` to choose)."""
        super().reset(seed=seed)
        if options and "state" in options:
            self.state = np.asarray(options["state"], dtype=float).reshape(self.nx).copy()
        else:
            self.state = self.task.chain_initial_state(self.np_random, self.nx)
        self._steps = 0
        self._ended = False
        return self._observation(), self._info(0.0)

    def step(self, action):
        if self._ended:
            raise ResetNeeded("step() after the episode ended (terminated or truncated): call reset() first")
        u = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if u != u:
            raise ValueError("the action is NaN")
        s = self.setup
        u = float(np.clip(u, -s.u_max, s.u_max))
        self.state = np.array(self._period(self.state, u, s.control_dt, self._p), dtype=float).reshape(-1)
        self._steps += 1
        info = self._info(u)
        obs = self._observation()
        if not np.all(np.isfinite(self.state)):
            info["termination"] = "non_finite"
        elif abs(self.state[0]) > s.arm_limit:
            info["termination"] = "arm_limit"
        elif self.task.chain_fell(self.state):
            info["termination"] = "pendulum_fell"
        if "termination" in info:
            self._ended = True
            reward = -float(s.task.arm_penalty) if info["termination"] == "arm_limit" else 0.0
            if info["termination"] == "pendulum_fell":
                reward = self.task.chain_reward(self.state, u, s.u_max)
            return np.nan_to_num(obs), float(reward), True, False, info
        reward = float(self.task.chain_reward(self.state, u, s.u_max))
        if self._steps >= s.max_steps:
            info["truncation"] = "time_limit"
            self._ended = True
            return obs, reward, False, True, info
        return obs, reward, False, False, info


class DoubleBalanceEnv(ChainEnv):
    """``furutagen/DoubleBalance-v0``: keep both links of the double up (see the module docstring)."""

    @staticmethod
    def default_task():
        return ChainBalance()


class DoubleSwingupEnv(ChainEnv):
    """``furutagen/DoubleSwingup-v0``: swing both links of the double up from hanging."""

    @staticmethod
    def default_task():
        return ChainSwingup()
