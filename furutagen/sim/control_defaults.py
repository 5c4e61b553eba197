"""The closed loop's defaults in one place: the controllers' sample times, the estimators'
process noise and the start states.

Nothing heavier than `math`: the command line's help texts read them without loading numpy, so
`furutagen --help` stays instant (`furutagen.cli.common.control_dt_help`).
"""
import math

#: s: lqr, swingup, lqg and trajectory tracking: 500 Hz, a rate every Furuta rig's microcontroller holds
DEFAULT_CONTROL_DT = 0.002
#: s: nmpc: 100 Hz, room for its SQP solve every sample (`furutagen.control.nmpc`)
NMPC_CONTROL_DT = 0.01
#: On a real-time device the generated-C NMPC gets this fraction of the period for its solve; a
#: later solve applies the input the previous one planned (furuta_nmpc.h's deadline fallback), so
#: the read, the estimator and the write keep the rest of the period.
NMPC_DEADLINE_FRACTION = 0.5
#: nmpc: stages N (0.2 s of look-ahead at 100 Hz) and SQP iterations per sample
NMPC_HORIZON = 20
NMPC_MAX_ITER = 3
#: The largest horizon N (--nmpc-horizon), from the solve's cost, which grows about linearly with N.
#: Measured on this project's shared 2-core machine, the Python (CasADi) NMPC on qube2 at 5 V, 3 SQP
#: iterations: 11 / 27 / 55 / 121 ms median per sample over the first samples from hanging at
#: N = 20 / 50 / 100 / 200, and the whole 5 s `simulate --controller nmpc --engine cvodes` (501
#: samples) in 12.7 s at N = 100 and 29.6 s at N = 200: twice that horizon would pass a minute.
NMPC_MAX_HORIZON = 200

#: The controllers that only balance (no swing phase). From the preset's default start, hanging
#: at rest, they never reach the top, so a run of one given no start state starts near the upright.
BALANCE_ONLY = ("lqr", "lqg")
#: ... and for a rotary chain the NMPC too: its 0.2 s horizon holds the chain near all-up, it does
#: not swing it up from hanging (docs/chains-control.md, "NMPC")
CHAIN_BALANCE_ONLY = BALANCE_ONLY + ("nmpc",)
#: rad: that start's pendulum tilt; theta1 = 0 is upright (docs/conventions.md). 0.1 rad lies
#: well inside every preset's LQR basin and still shows the catch.
BALANCE_TILT = 0.1
BALANCE_START = (0.0, BALANCE_TILT, 0.0, 0.0)
#: rad: the farthest from upright a balance-only controller is started on the rig (`furutagen run`
#: reads the pendulum first and refuses beyond it): the swing-up's own release angle (qube2 and
#: rig presets, `furutagen.control.swingup`), where it, too, judges the LQR lost.
BALANCE_MAX_START = 0.6
#: Hanging at rest: every preset's experiment starts there.
HANGING = (0.0, math.pi, 0.0, 0.0)

#: sigma_a, rad/s^2: the white acceleration disturbance of the Kalman filter's and EKF's process
#: model (`furutagen.control.estimators`, whose module docstring says why this size).
DEFAULT_PROCESS_NOISE = 5.0


#: Estimators that hold only near the upright: the steady-state Kalman filter is the filter of
#: the model linearised there, so through a swing its prediction is wrong by the whole nonlinearity
#: (the audit's `run --controller swingup --estimator kalman` pumped at +-5 V for 8 s and never
#: caught). The EKF re-linearises every sample and follows a swing.
UPRIGHT_ESTIMATORS = ("kalman",)
#: The controllers whose runs leave the upright (they swing the pendulum up from hanging).
SWINGING_CONTROLLERS = ("swingup", "trajectory", "nmpc")


def estimator_mismatch(controller: str, estimator: str | None) -> str | None:
    """Why ``estimator`` cannot serve ``controller`` (a sentence for an ``Error:`` line naming
    the one that can), or None when the pair can work."""
    if controller in SWINGING_CONTROLLERS and estimator in UPRIGHT_ESTIMATORS:
        return (f"the {estimator} estimator is designed at the upright and cannot follow the {controller} "
                f"controller's swing: use --estimator ekf (or diff)")
    return None


def balance_start(controller, nx: int = 4):
    """The start state a run of ``controller`` takes when none is given, where it is not the
    preset's own: `BALANCE_START` for a balance-only controller (a rotary chain of ``nx`` states:
    link 1 tilted by `BALANCE_TILT`, the other links straight on, at rest, and `CHAIN_BALANCE_ONLY`);
    None otherwise."""
    if controller not in (BALANCE_ONLY if nx == len(BALANCE_START) else CHAIN_BALANCE_ONLY):
        return None
    return BALANCE_START if nx == len(BALANCE_START) else (0.0, BALANCE_TILT) + (0.0,) * (nx - 2)
