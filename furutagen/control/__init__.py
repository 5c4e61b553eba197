"""Closing the loop: LQR balance, energy swing-up, the sampled closed loop and its basin.

``lqr``      the gain about the upright from scipy's Riccati solvers (continuous or ZOH)
``swingup``  Åström–Furuta energy pumping with arm centring and a hysteretic catch into the LQR
``loop``     the controllers as sampled systems (hold, saturation, encoders) and the closed loop
``basin``    the region of attraction on the cylinder S¹×R from batches on the generated C

The entry points: ``design_lqr(plant, q, r, dt)`` (an `LQRDesign`), ``make_controller(plant,
"lqr" | "swingup", dt, q=, r=, settings=)`` (what ``simulate(controller=...)`` runs),
``SwingUpSettings`` and ``basin(plant, controller, grid=...)``.
"""
from furutagen.scale.basin import basin
from furutagen.control.loop import make_controller
from furutagen.control.lqr import LQRDesign, design_lqr
from furutagen.control.swingup import SwingUpSettings

__all__ = ["LQRDesign", "SwingUpSettings", "basin", "design_lqr", "make_controller"]
