"""Controllers: LQR balance and energy swing-up, designed on the plant and run by the sampled loop.

``lqr``
    the gain about the upright from scipy's Riccati solvers (continuous or ZOH)
``swingup``
    Åström–Furuta energy pumping with arm centring and a hysteretic catch into the LQR
``controllers``
    the controllers as sampled systems (the protocol of `furutagen.sim.closed_loop`)
    and `make_controller`; importing it registers "lqr" and "swingup" with
    `furutagen.sim.engines`, so ``simulate(controller="lqr")`` finds them
``trajopt``
    optimal swing-up trajectories (multiple shooting, CasADi Opti + IPOPT)
``tvlqr``
    the time-varying LQR that tracks one, then the upright LQR
``nmpc``
    receding-horizon NMPC (sqpmethod + qrqp, C-generatable); registers "nmpc"

The entry points: ``design_lqr(plant, q, r, dt)`` (an `LQRDesign`), ``make_controller(plant,
"lqr" | "swingup", dt, q=, r=, settings=)`` (what ``simulate(controller=...)`` runs) and
``SwingUpSettings``. The basin of attraction and Monte Carlo runs are batch jobs:
`furutagen.scale.basin`, `furutagen.scale.montecarlo`.

May import: `furutagen.core`, `model`, `sim`, `analysis`.
"""
from furutagen.control.controllers import controller_spec, make_controller
from furutagen.control.lqr import LQRDesign, design_lqr
from furutagen.control.swingup import SwingUpSettings

__all__ = ["LQRDesign", "SwingUpSettings", "controller_spec", "design_lqr", "make_controller"]
