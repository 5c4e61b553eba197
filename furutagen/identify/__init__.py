"""Identifying a rig's parameters from its logs, and the experiments to log.

``log``
    reading and checking a log (``t,theta0,theta1,u``)
``fit``
    multiple shooting in CasADi solved by IPOPT; Gauss–Newton covariance; the
    combinations that can be seen when a free set cannot
``excite``
    chirp, multisine and PRBS inputs that keep the pendulum near hanging

May import: `furutagen.core`, `model`, `sim`, `analysis`.
"""
