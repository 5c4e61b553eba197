"""The closed loop's defaults in one place: the controllers' sample times and the balance start.

No imports: the command line's help texts read them without loading numpy, so `furutagen --help`
stays instant (`furutagen.cli.common.control_dt_help`).
"""

#: s: lqr, swingup, lqg and trajectory tracking: 500 Hz, a rate every Furuta rig's microcontroller holds
DEFAULT_CONTROL_DT = 0.002
#: s: nmpc: 100 Hz, room for its SQP solve every sample (`furutagen.control.nmpc`)
NMPC_CONTROL_DT = 0.01

#: The controllers that only balance (no swing phase). From the preset's default start, hanging
#: at rest, they never reach the top, so a run of one given no start state starts near the upright.
BALANCE_ONLY = ("lqr", "lqg")
#: rad: that start's pendulum tilt; theta1 = 0 is upright (docs/conventions.md). 0.1 rad lies
#: well inside every preset's LQR basin and still shows the catch.
BALANCE_TILT = 0.1
BALANCE_START = (0.0, BALANCE_TILT, 0.0, 0.0)
