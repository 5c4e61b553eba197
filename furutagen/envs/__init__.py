"""Gymnasium environments of the Furuta pendulum, stepping the generated C through ctypes.

``import furutagen.envs`` registers

- ``furutagen/FurutaBalance-v0`` (`FurutaBalanceEnv`, 500 steps = 5 s): start near the upright
  (theta0, theta1 uniform in +-0.1 rad, rates in +-0.05 rad/s); reward ``1 - 0.1 (u / u_max)^2``
  per step; terminated when ``|wrap(theta1)| > 0.35 rad`` (about 20 deg).
- ``furutagen/FurutaSwingup-v0`` (`FurutaSwingupEnv`, 1000 steps = 10 s): start hanging
  (theta1 = pi, every coordinate perturbed uniformly by up to 0.05); reward
  ``(1 + cos theta1) / 2 - 0.05 (u / u_max)^2`` per step (1 upright at rest, 0 hanging); never
  terminated, truncated by the time limit.

Both: ``gymnasium.make(id, preset="qube2")`` (also ``model=``, ``plant=``, ``sets=("NAME=VALUE",)``,
``u_max=``, ``control_dt=0.01``, ``substeps=10``, ``max_rate=100``, ``render_mode="rgb_array"``).

- Action: ``Box(-u_max, u_max, (1,), float32)``, the input in the actuator's unit (V for the
  qube2 preset's motor, N m for a torque source), clipped into the box, held over ``control_dt``
  (zero-order hold) and integrated with ``substeps`` classic RK4 steps (``furuta_rk4_step``).
- Observation: ``(cos theta0, sin theta0, cos theta1, sin theta1, dtheta0, dtheta1)`` float32,
  rad/s for the rates, which are clipped to ``+-max_rate`` (default 100 rad/s) in the observation
  only (theta1 = 0 upright as everywhere in furutagen).
- Seeding: ``reset(seed=s)`` gives the same episode for the same actions.
- ``render_mode="rgb_array"``: the rig from above and along the arm (matplotlib, Agg).
- Batches: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", ...)``
  gives `furutagen.envs.vector.FurutaVectorEnv`, all copies stepped in one C call.
"""
from __future__ import annotations

import gymnasium

from furutagen.envs.furuta import FurutaBalanceEnv, FurutaEnv, FurutaSwingupEnv  # noqa: F401

IDS = {"furutagen/FurutaBalance-v0": ("FurutaBalanceEnv", "FurutaBalanceVectorEnv", 500),
       "furutagen/FurutaSwingup-v0": ("FurutaSwingupEnv", "FurutaSwingupVectorEnv", 1000)}


def _register() -> None:
    for env_id, (single, vector, steps) in IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=f"furutagen.envs.furuta:{single}",
                           vector_entry_point=f"furutagen.envs.vector:{vector}", max_episode_steps=steps)


_register()
