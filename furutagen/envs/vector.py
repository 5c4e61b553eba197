"""Vectorised environments: ``num_envs`` copies stepped in one C call (``furuta_env_step_batch``).

They behave as ``gymnasium.vector.SyncVectorEnv`` over the single environments with the same
keyword arguments: copy ``i`` is seeded with ``seed + i`` on ``reset(seed=seed)`` and draws from
its own generator afterwards; autoreset is ``NEXT_STEP`` (the step after an episode ends resets
that copy, ignores its action and returns reward 0, not terminated, not truncated). The episode
is truncated by time (``max_episode_seconds``) or, if given, after ``max_episode_steps`` steps.
``info`` holds ``state`` (n, 4) in the chosen convention and ``voltage`` (n,), the applied input.
Through ``gymnasium.make_vec(id, num_envs, vectorization_mode="vector_entry_point", preset=...)``.
"""
from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from furutagen.envs.core import (
    _UNSET,
    REWARD_KINDS,
    Balance,
    EnvContext,
    QubeBalance,
    QubeSwingup,
    Setup,
    Swingup,
    Task,
    observe,
    reads_rig_profile,
)


#: The most copies in one vector environment (each has its state rows and a Python RNG, made up front).
MAX_ENVS = 1_000_000


class FurutaVectorEnv(VectorEnv):
    """``num_envs`` Furuta pendulums (the parameters of `furutagen.envs.furuta.FurutaEnv`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100, "autoreset_mode": AutoresetMode.NEXT_STEP}
    default_convention = "furutagen"

    @reads_rig_profile
    def __init__(self, num_envs: int = 1, preset="qube2", model=None, plant=None, sets=(), u_max=None,
                 control_dt=None, substeps=None, render_mode=None, task: Task | None = None,
                 max_episode_steps: int | None = None, max_rate=100.0, *, control_hz=None,
                 voltage_limit=_UNSET, arm_limit=_UNSET, arm_penalty=None, max_episode_seconds=None,
                 convention=None, observation=None, effort_weight=None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if num_envs > MAX_ENVS:   # the state, observation and RNG of each copy are allocated up front
            raise ValueError(f"num_envs {num_envs} is more than the limit of {MAX_ENVS} copies in one vector "
                             "environment: split them over several")
        s = self.setup = Setup(task or self.default_task(), preset, model, plant, sets, u_max, control_dt,
                               substeps, max_rate, control_hz=control_hz, voltage_limit=voltage_limit,
                               arm_limit=arm_limit, arm_penalty=arm_penalty,
                               max_episode_seconds=max_episode_seconds,
                               convention=convention or self.default_convention, observation=observation,
                               effort_weight=effort_weight)
        self.task = s.task
        self.num_envs = num_envs
        self.max_episode_steps = min(s.max_steps, max_episode_steps or s.max_steps)
        self.single_observation_space = s.observation_space
        self.single_action_space = s.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = render_mode
        self.states = np.zeros((num_envs, 4))
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._finite = np.ones(num_envs, dtype=np.intc)
        self._rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._renderer = None
        # a task whose reward furuta_env.c computes: the whole step in one C call
        # (furuta_env_run_batch: the RK4 loop, observation, reward and termination of every copy)
        self._ctx = None
        if self.task.reward_kind is not None:
            import ctypes

            self._ctx = EnvContext(None, s.p.ctypes.data, s.h, s.substeps, int(s.convention == "quanser"),
                                   int(s.observation == "angles"), s.max_rate, None, None,
                                   REWARD_KINDS[self.task.reward_kind], float(self.task.effort_weight), s.u_max,
                                   s.arm_limit, float(self.task.arm_penalty), self.task.band, None, 0, 0,
                                   self.max_episode_steps, s.control_dt, 0.0)
            vp = ctypes.c_void_p
            self._run_batch = s.lib.furuta_env_run_batch
            self._run_batch.argtypes = [vp, ctypes.c_int, vp, vp, vp, vp, vp, vp, vp, vp, vp]
            self._run_batch.restype = ctypes.c_int
            self._ctx_ptr = ctypes.addressof(self._ctx)
            # arrays the C reads and writes in place every step (never replaced: reset fills them)
            self._states_ptr = self.states.ctypes.data
            self._autoreset_ptr = self._autoreset.ctypes.data
            self._elapsed_ptr = self._elapsed.ctypes.data
            self._pending = 0   # copies whose episode ended on the last step (they autoreset next)
            self._obs_width = self.single_observation_space.shape[0]

    @staticmethod
    def default_task() -> Task:
        raise NotImplementedError

    def _observe(self):
        s = self.setup
        return observe(self.states, s.max_rate, s.sign, s.observation)

    def _info(self, U):
        X = self.states.copy()
        X[:, 1::2] *= self.setup.sign
        return {"state": X, "voltage": U}

    def reset(self, *, seed=None, options=None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"give {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = seeding.np_random(s)[0]
            self.states[i] = self.task.initial_state(self._rngs[i])
        self._elapsed[:] = 0
        self._autoreset[:] = False
        self._pending = 0
        return self._observe(), self._info(np.zeros(self.num_envs))

    def step(self, actions):
        s = self.setup
        if self._ctx is not None:
            return self._step_in_c(actions)
        U = np.clip(np.asarray(actions, dtype=float).reshape(self.num_envs, -1)[:, 0], -s.u_max, s.u_max)
        if np.isnan(U).any():
            raise ValueError("an action is NaN")
        U = np.ascontiguousarray(U)
        s.lib.furuta_env_step_batch(self.num_envs, self.states.ctypes.data, U.ctypes.data, s.p.ctypes.data, 0,
                                    s.h, s.substeps, self._finite.ctypes.data)
        blew_up = self._finite == 0
        if blew_up.any():
            self.states[blew_up] = np.nan_to_num(self.states[blew_up], nan=0.0, posinf=0.0, neginf=0.0)
        self._elapsed += 1
        rewards = self.task.rewards(self.states, U, s.u_max)
        arm = np.abs(self.states[:, 0]) > s.arm_limit
        rewards[arm] = -float(self.task.arm_penalty)
        terminated = self.task.falls(self.states) | arm | blew_up
        rewards[blew_up] = 0.0
        truncated = (self._elapsed >= self.max_episode_steps) & ~terminated
        restart = self._autoreset
        if restart.any():
            for i in np.nonzero(restart)[0]:
                self.states[i] = self.task.initial_state(self._rngs[i])
            self._elapsed[restart] = 0
            rewards[restart] = 0.0
            terminated[restart] = False
            truncated[restart] = False
        self._autoreset[:] = terminated | truncated
        return self._observe(), rewards, terminated, truncated, self._info(U)

    def _step_in_c(self, actions):
        """`step` when furuta_env.c computes the task's reward: one C call for every copy (the
        actions clipped there; the copies whose episode ended last step only observed, from their
        new start, drawn here), the same values as the single environment's furuta_env_run."""
        n = self.num_envs
        U = np.array(np.asarray(actions, dtype=float).reshape(n, -1)[:, 0])   # C clips it in place
        if self._pending:   # autoresets: the starts drawn first, so a NaN action is refused before
            if np.isnan(U).any():
                raise ValueError("an action is NaN")
            for i in np.flatnonzero(self._autoreset):
                self.states[i] = self.task.initial_state(self._rngs[i])
        obs = np.empty((n, self._obs_width), dtype=np.float32)
        block = np.empty(5 * n)              # the states (n, 4) in the convention, then the rewards
        flags = np.empty(2 * n, dtype=bool)  # terminated, then truncated
        ended = self._run_batch(self._ctx_ptr, n, self._states_ptr, U.ctypes.data, self._autoreset_ptr,
                                self._elapsed_ptr, obs.ctypes.data, block.ctypes.data,
                                block.ctypes.data + 32 * n, flags.ctypes.data, flags.ctypes.data + n)
        if ended < 0:
            raise ValueError("an action is NaN")
        self._pending = ended
        return obs, block[4 * n:], flags[:n], flags[n:], {"state": block[:4 * n].reshape(n, 4), "voltage": U}

    def render(self):
        """The first copy's rig (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from furutagen.envs.render import RigRenderer

            self._renderer = RigRenderer(self.setup.plant.params)
        return self._renderer.draw(self.states[0])

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class FurutaBalanceVectorEnv(FurutaVectorEnv):
    @staticmethod
    def default_task():
        return Balance()


class FurutaSwingupVectorEnv(FurutaVectorEnv):
    @staticmethod
    def default_task():
        return Swingup()


class QubeSwingupVectorEnv(FurutaVectorEnv):
    default_convention = "quanser"

    @staticmethod
    def default_task():
        return QubeSwingup()


class QubeBalanceVectorEnv(FurutaVectorEnv):
    default_convention = "quanser"

    @staticmethod
    def default_task():
        return QubeBalance()
