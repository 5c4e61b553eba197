"""Gymnasium environments of the Furuta pendulum, stepping the generated C through ctypes.

Owns the environments (`furutagen.envs.furuta`, `furutagen.envs.vector`), their tasks and the
C stepping loop's binding (`furutagen.envs.core`) and the renderer. May import the model, sim,
codegen and interop layers (never cli or output). The user documentation is
``docs/gymnasium-fmu.md``.

``import furutagen.envs`` registers

- ``furutagen/QubeSwingup-v0`` and ``furutagen/QubeBalance-v0`` — gym-brt's QubeSwingupEnv and
  QubeBalanceEnv tasks on the qube2 preset: 250 Hz control, +-3 V, the arm terminated beyond
  +-pi/2 rad (reward -10 on that step), 2048 steps = 8.192 s, observation
  ``(theta, alpha, theta_dot, alpha_dot)`` in Quanser's signs (alpha = -theta1, wrapped to
  [-pi, pi)), start ``(0, pi or 0, 0, 0) + N(0, 0.01^2)`` per coordinate, reward
  ``max(0, 1 - (0.8 |alpha| + 0.2 |theta|) / pi) - 0.05 (u / 3 V)^2``; Balance also terminates
  when ``|alpha| > 20 deg``.
- ``furutagen/FurutaBalance-v0`` (5 s) and ``furutagen/FurutaSwingup-v0`` (10 s), the earlier
  tasks at 100 Hz with the plant's u_max, observation ``(cos theta0, sin theta0, cos theta1,
  sin theta1, dtheta0, dtheta1)``: Balance starts near the upright, reward
  ``1 - 0.1 (u / u_max)^2``, terminated when ``|wrap(theta1)| > 0.35 rad``; Swingup starts
  hanging, reward ``(1 + cos theta1) / 2 - 0.05 (u / u_max)^2``. Both now also stop the arm at
  +-pi/2 rad.

Keyword arguments of ``gymnasium.make(id, ...)`` (all ids): ``preset``, ``model``, ``plant``,
``sets``; ``control_hz`` (or ``control_dt``), ``substeps`` (default ceil(period / 1 ms)),
``voltage_limit`` (or ``u_max``), ``arm_limit`` (None: off), ``arm_penalty``,
``max_episode_seconds``, ``convention="furutagen"|"quanser"``, ``observation="trig"|"angles"``,
``effort_weight``, ``max_rate``, ``render_mode="rgb_array"``; ``rig=PATH``: a rig profile's
values (`furutagen.envs.core.PROFILE_KWARGS`: preset, model, its fit as the plant, convention,
u_max, arm_limit, control_dt) for the keywords not given.

``info`` (reset and every step): ``state`` (4,) in the chosen convention, ``time`` s,
``voltage`` (the applied input after saturation, the actuator's unit), ``tau`` N m at the end of
the step, ``energy`` J (T + U), ``mode`` ("balance" within 20 deg of the upright, else "swing");
on the last step ``termination`` ("arm_limit", "pendulum_fell", "non_finite") or ``truncation``
("time_limit").

- ``furutagen/DoubleSwingup-v0`` and ``furutagen/DoubleBalance-v0`` — the double rotary pendulum
  (preset ``double``; `furutagen.envs.chain`, the same `Setup` core, stepping the plant's CasADi
  graph by RK4): 100 Hz, |u| <= 2 N m (the preset has no limit of its own), the arm stopped at
  +-pi/2 rad, observation ``(cos theta0, sin theta0, cos theta1, sin theta1, cos theta2, sin
  theta2, dtheta0, dtheta1, dtheta2)`` (sized from the plant: 3 (n + 1) numbers for n links);
  Balance starts within 0.05 rad / 0.05 rad/s of all-up, reward ``1 - 0.1 (u / u_max)^2``,
  terminated when a link's absolute angle passes 0.35 rad (5 s); Swingup starts hanging, reward
  the links' mean ``(1 + cos phik) / 2 - 0.05 (u / u_max)^2`` (10 s).

Batches: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", ...)``
gives `furutagen.envs.vector.FurutaVectorEnv`, all copies stepped in one C call.

May import: every layer up to `codegen`.
"""
from __future__ import annotations

import gymnasium

from furutagen.envs.furuta import (  # noqa: F401
    FurutaBalanceEnv,
    FurutaEnv,
    FurutaSwingupEnv,
    QubeBalanceEnv,
    QubeSwingupEnv,
)

IDS = {"furutagen/FurutaBalance-v0": ("FurutaBalanceEnv", "FurutaBalanceVectorEnv"),
       "furutagen/FurutaSwingup-v0": ("FurutaSwingupEnv", "FurutaSwingupVectorEnv"),
       "furutagen/QubeSwingup-v0": ("QubeSwingupEnv", "QubeSwingupVectorEnv"),
       "furutagen/QubeBalance-v0": ("QubeBalanceEnv", "QubeBalanceVectorEnv")}
#: the rotary chain's ids (`furutagen.envs.chain`): single environments (gymnasium's own vector
#: wrappers batch them)
CHAIN_IDS = {"furutagen/DoubleSwingup-v0": "DoubleSwingupEnv", "furutagen/DoubleBalance-v0": "DoubleBalanceEnv"}


def _register() -> None:
    # no max_episode_steps: the environments truncate by time (max_episode_seconds) themselves
    for env_id, (single, vector) in IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=f"furutagen.envs.furuta:{single}",
                           vector_entry_point=f"furutagen.envs.vector:{vector}")
    for env_id, single in CHAIN_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"furutagen.envs.chain:{single}")


_register()
