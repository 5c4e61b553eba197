"""The controllers' default sample times, s, in one place.

No imports: the command line's help texts read them without loading numpy, so `furutagen --help`
stays instant (`furutagen.cli.common.control_dt_help`).
"""

#: lqr, swingup, lqg and trajectory tracking: 500 Hz, a rate every Furuta rig's microcontroller holds
DEFAULT_CONTROL_DT = 0.002
#: nmpc: 100 Hz, room for its SQP solve every sample (`furutagen.control.nmpc`)
NMPC_CONTROL_DT = 0.01
