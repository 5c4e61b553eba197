"""The controllers of simulate that the CLI builds itself: trajectory tracking and NMPC."""
from __future__ import annotations

import json
import math

import click

from furutagen.sim.control_defaults import NMPC_HORIZON, NMPC_MAX_HORIZON, NMPC_MAX_ITER

#: the kinds built here (the others come from `furutagen.cli.common.build_controller`)
OPTIMAL_KINDS = ("trajectory", "nmpc")


def optimal_options(fn):
    """--trajectory, --nmpc-horizon and --nmpc-max-iter (simulate, montecarlo)."""
    fn = click.option("--nmpc-max-iter", type=int, default=None,
                      help=f"NMPC SQP iterations per sample [default: {NMPC_MAX_ITER}].")(fn)
    fn = click.option("--nmpc-horizon", type=int, default=None,
                      help=f"NMPC stages N, 2 to {NMPC_MAX_HORIZON} [default: {NMPC_HORIZON}].")(fn)
    return click.option("--trajectory", "trajectory_file", default=None, type=click.Path(dir_okay=False),
                        help="trajectory.json of control trajopt, tracked by --controller trajectory.")(fn)


def check_optimal_options(controller, trajectory_file, nmpc_horizon, nmpc_max_iter, designed) -> None:
    """The options of `optimal_options` against --controller, and ``designed`` (any design option given)."""
    from furutagen.core.errors import InputError

    if controller == "trajectory" and trajectory_file is None:
        raise InputError("--controller trajectory needs --trajectory FILE (control trajopt's trajectory.json)")
    if trajectory_file is not None and controller != "trajectory":
        raise InputError("--trajectory FILE is tracked by --controller trajectory; give that controller")
    if controller != "nmpc" and (nmpc_horizon is not None or nmpc_max_iter is not None):
        raise InputError("--nmpc-horizon and --nmpc-max-iter need --controller nmpc")
    if controller in OPTIMAL_KINDS and designed:
        raise InputError(f"the design options (--q, --r, --gain, --poles, --friction-comp, --swingup) do not "
                         f"apply to --controller {controller}")


def load_trajectory(path, plant, option="--trajectory", within_u_max=True):
    """A trajectory.json, checked against the plant it is run on (same parameters but u_max; its
    bound within the plant's too unless ``within_u_max`` is false: a guess may come from another)."""
    from furutagen.control.trajopt import Trajectory
    from furutagen.core.errors import InputError

    from furutagen.core.files import read_input

    raw = read_input(path, option)    # a regular file (never a FIFO or device), at most 64 MiB
    try:
        data = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise InputError(f"{option} {path!r} is not UTF-8 text (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{option} {path!r} is not JSON: {exc.msg} (line {exc.lineno})") from None
    except RecursionError:
        raise InputError(f"{option} {path!r} is nested too deeply to be a trajectory.json") from None
    if not isinstance(data, dict):
        raise InputError(f"{option} {path!r} is not a trajectory.json object")
    traj = Trajectory.from_json(data)
    if traj.x.shape[1] != plant.nx:
        raise InputError(f"{option} {path!r} has {traj.x.shape[1]} states per knot, this plant {plant.nx} "
                         f"({', '.join(plant.state_names)}); give the plant it was optimised for")
    made = data.get("plant") if isinstance(data.get("plant"), dict) else {}
    # the parameters alone do not tell the models apart: paper and rigid share every name
    for key, have in (("model", plant.model), ("actuator", plant.actuator)):
        if key in made and made[key] != have:
            raise InputError(f"{option} {path!r} was optimised for the {made[key]} {key}, this plant's is "
                             f"{have}; give the same --model/--preset")
    mine = plant.params.as_dict()
    differ = [k for k, v in traj.params.items() if k != "u_max" and k in mine
              and not math.isclose(float(v), mine[k], rel_tol=1e-12, abs_tol=0.0)]
    if differ:
        raise InputError(f"{option} {path!r} was optimised for other parameters ({', '.join(differ)}); "
                         "give the same --preset/--params/--set")
    if within_u_max and traj.u_max > plant.params.u_max * (1 + 1e-12):
        raise InputError(f"{option} {path!r} needs |u| <= {traj.u_max:g}, above this plant's "
                         f"u_max = {plant.params.u_max:g}")
    return traj


def build_optimal_controller(plant, kind, engine, control_dt, trajectory_file, horizon, max_iter, quiet,
                             c_law=False, deadline_s=0.0):
    """The ``trajectory`` (TVLQR of --trajectory) or ``nmpc`` (Python, or generated C on --engine c).

    ``c_law``: the TVLQR's law in generated C too (`furutagen.codegen.gain_schedule`), as basin and
    montecarlo run it inside the generated closed loop; simulate steps the Python law. ``deadline_s``
    > 0: the C NMPC's real-time fallback (`furutagen.codegen.nmpc.CNMPCController`; run on a rig)."""
    if kind == "trajectory":
        from furutagen.control.tvlqr import trajectory_controller

        traj = load_trajectory(trajectory_file, plant)
        from furutagen.sim.control_defaults import DEFAULT_CONTROL_DT

        ctrl = trajectory_controller(plant, traj, DEFAULT_CONTROL_DT if control_dt is None else control_dt)
        if not c_law:
            return ctrl
        from furutagen.codegen.gain_schedule import CTrajectoryController

        return CTrajectoryController(ctrl)
    from dataclasses import replace

    from furutagen.control.nmpc import NMPCController, NMPCSettings, build_problem

    s = NMPCSettings()
    changes = {k: v for k, v in (("dt", control_dt), ("horizon", horizon), ("max_iter", max_iter)) if v is not None}
    problem = build_problem(plant, replace(s, **changes))
    if engine != "c":
        return NMPCController(problem)
    from furutagen.codegen.nmpc import CNMPCController

    if not quiet:
        click.echo("generating and compiling the NMPC solver's C (cached for next time) ...", err=True)
    return CNMPCController(problem, deadline_s)
