"""The commands simulate and sweep: runs of the plant."""
from __future__ import annotations

import math

import click

from furutagen.cli.common import (
    force_option,
    any_design_option,
    build_controller,
    control_dt_help,
    convention_option,
    design_options,
    get_convention,
    handle_errors,
    model_options,
    parse_x0,
    resolve_plant,
    rig_profile_option,
    start_figures,
    u_max_option,
    urdf_option,
    with_u_max,
)
from furutagen.cli.group import main
from furutagen.cli.optimal import check_optimal_options, optimal_options
from furutagen.sim.control_defaults import (BALANCE_ONLY, BALANCE_START, BALANCE_TILT, DEFAULT_PROCESS_NOISE,
                                            balance_start)


@main.command()
@model_options
@urdf_option
@convention_option
@click.option("--x0", default=None,
              help="Initial state th0,th1,dth0,dth1 (rad, rad/s; pi allowed, e.g. 0,pi,0,0; a rotary chain: "
                   "2 (n + 1) numbers, th0 .. thn, dth0 .. dthn). "
                   "Default: the preset's experiment (hanging at rest); with --controller "
                   f"{'|'.join(BALANCE_ONLY)}, {BALANCE_TILT:g} rad from upright "
                   f"({','.join(f'{v:g}' for v in BALANCE_START)} in furutagen's convention; a rotary "
                   "chain's link 1, also with --controller nmpc).")
@click.option("--torque", default=None, metavar="SPEC",
              help="Torque on the arm, N m (torque-source plants): zero | pulse:AMP:WIDTH | "
                   "step:AMP:T0 | sine:AMP:FREQ_HZ | csv:FILE. Default: the preset's experiment.")
@click.option("--voltage", default=None, metavar="SPEC",
              help="Motor voltage, V (plants with a DC motor, e.g. --preset qube2); same SPEC forms.")
@click.option("--t-final", default=None, type=float, help="Duration, s (default: the preset's).")
@click.option("--points", default=None, type=int,
              help="Output grid size [default: 1001]; with --controller the rows are the sample "
                   "times (--points may only repeat their number).")
@click.option("--engine", default="idas", show_default=True, type=click.Choice(
              ["idas", "cvodes", "scipy", "pinocchio", "c"]),
              help="c: the generated C, compiled and cached.")
@click.option("--method", default=None,
              help="scipy: RK45 (default), RK23, DOP853, Radau, BDF, LSODA; c: idas (default; dopri with "
                   "--controller), dopri, rk4.")
@click.option("--rtol", type=float, default=None, help="Relative tolerance (default per engine).")
@click.option("--atol", type=float, default=None, help="Absolute tolerance (default per engine).")
@click.option("--accuracy", type=float, default=None, metavar="TOL",
              help="Target final-state error (rad, rad/s) instead of --rtol/--atol: tolerances are "
                   "tightened until two runs 10x apart agree to TOL; the tighter run is kept (summary.json: accuracy).")
@click.option("--compare", "compares", multiple=True, metavar="WHAT",
              help="Also run WHAT and compare: paper | rigid | pinocchio | pinocchio:MODEL | ENGINE.")
@click.option("--out", "out_dir", default="simulation", show_default=True,
              type=click.Path(file_okay=False), help="Output folder.")
@click.option("--max-steps", default=None, type=int,
              help="Step budget: of the whole run as estimated before it starts (a run over 10 s is "
                   "probed over its first second; docs/robustness.md), and the solver's own limit: per "
                   "input segment on the c engine, 20x as many right-hand-side calls per input segment on "
                   "scipy and pinocchio, per output interval on idas and cvodes (CasADi's integrators count between "
                   "output times, so --points changes it).  [default: 10^7, "
                   "furutagen.sim.simulation.DEFAULT_MAX_STEPS]")
@click.option("--max-points", default=None, type=int,
              help="Budget of output rows (trajectory.csv is about 120 bytes a row; at most 2e7).  "
                   "[default: 2e6, furutagen.sim.budget.DEFAULT_MAX_POINTS]")
@click.option("--dt", default=1e-3, show_default=True, type=float,
              help="Largest step of --engine c --method rk4, s (with --controller: at most --control-dt).")
@click.option("--controller", type=click.Choice(["lqr", "swingup", "lqg", "trajectory", "nmpc"]), default=None,
              help="Close the loop: LQR balance, energy swing-up, LQG (the LQR with the Kalman filter; "
                   "needs --encoder-counts), tracking of --trajectory (TVLQR, then LQR) or NMPC (with "
                   "--engine c the generated-C solver). Sampled, zero-order hold; the CSV rows are the "
                   "sample times.")
@optimal_options
@click.option("--arm-limit", type=float, default=None,
              help="With --controller: a rig's trip limit on |theta0|, rad: a swing-up predicted to pass it is "
                   "warned about before the run (with what would hold), and a run that passes it is reported "
                   "as a trip (exit 1, the files written).")
@click.option("--control-dt", type=float, default=None, help=control_dt_help(optimal=True))
@click.option("--encoder-counts", type=int, default=None,
              help="Encoders of N counts per revolution: with --controller the controller measures "
                   "the quantised angles (velocities estimated from them); open loop, DIR/"
                   "encoder_log.csv is the t,theta0,theta1,u log they record (for identify).")
@click.option("--estimator", type=click.Choice(["diff", "kalman", "ekf"]), default=None,
              help="With --encoder-counts: diff (filtered difference, default), kalman (steady-state, "
                   "at the upright), ekf (extended, the nonlinear model; Python engines).")
@click.option("--process-noise", type=float, default=None,
              help="kalman/ekf: std of the white acceleration disturbance, rad/s^2 "
                   f"(default {DEFAULT_PROCESS_NOISE:g}).")
@design_options
@u_max_option
@click.option("--plant-params", "plant_params_file", type=click.Path(dir_okay=False), default=None,
              help="With --controller: simulate the plant of this parameter TOML (the true plant) while the "
                   "controller and estimator are designed on the model options' plant.")
@click.option("--plant-set", "plant_sets", multiple=True, metavar="NAME=VALUE",
              help="With --controller: a parameter of the simulated plant that differs from the design's "
                   "(repeatable, after --plant-params; as run --sim-set).")
@click.option("--no-plots", is_flag=True, help="Only trajectory.csv and the JSON files.")
@click.option("--animate", is_flag=True, help="Also write motion.gif.")
@click.option("--quiet", is_flag=True,
              help="No progress messages, notes or warnings; the result lines still print.")
@force_option
@handle_errors
@rig_profile_option(renames={"counts_per_rev": "encoder_counts"},
                    needs={"control_dt": "controller", "estimator": "controller", "process_noise": "controller",
                           "arm_limit": "controller"})
def simulate(model, preset, params_file, sets, urdf_file, convention, x0, torque, voltage, t_final,
             points, engine, method, rtol, atol, accuracy, compares, out_dir, max_steps, max_points, dt, controller,
             trajectory_file, nmpc_horizon, nmpc_max_iter, arm_limit, control_dt, encoder_counts, estimator,
             process_noise, q_text, r_value, gain_text, poles_text,
             friction_comp, swingup_sets, u_max, plant_params_file, plant_sets, no_plots, animate, quiet, force):
    """Simulate the plant and write its files.

    CSV, JSON and figures; default: the preset's experiment.
    trajectory.csv has t,theta0,theta1,dtheta0,dtheta1,u,tau,energy (a rotary chain: every joint's
    angle, then every rate): u the applied input after saturation (N m or V), tau the actuator's
    torque on the arm (N m).
    """
    # the figures' drawer imports matplotlib while the run computes; stopped when the command ends
    figures = start_figures(not no_plots)
    if engine == "c":               # before the model is derived: a missing SUNDIALS is one line
        from furutagen.core.system import require

        require("gcc", "make", "sundials", purpose="--engine c")
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, urdf_file, quiet, chains=True)
    conv = get_convention(convention).for_plant(plant)
    for flag, given in (("--animate", animate), ("--encoder-counts", encoder_counts)):
        if given:
            plant.require_single_link(flag)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_dir
    from furutagen.sim.simulation import DEFAULT_MAX_STEPS, resolve_input
    from furutagen.sim.simulation import simulate as run

    max_steps = DEFAULT_MAX_STEPS if max_steps is None else max_steps
    state = parse_x0(x0, conv) if x0 is not None else None
    balance_default = False         # a balance controller starts near the upright unasked
    from furutagen.sim.budget import check_points

    check_points(1001 if points is None else points, max_points)
    designed = any_design_option(q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets)
    check_optimal_options(controller, trajectory_file, nmpc_horizon, nmpc_max_iter, designed)
    if arm_limit is not None and controller is None:
        raise InputError("--arm-limit is a closed loop's trip limit: give --controller")
    if arm_limit is not None and not (math.isfinite(arm_limit) and arm_limit > 0):
        raise InputError(f"--arm-limit must be a positive number of rad, got {arm_limit!r}")
    if controller is None and (plant_params_file is not None or plant_sets):
        raise InputError("--plant-params and --plant-set simulate a plant other than the controller's design: "
                         "give --controller (open loop, the model options are the plant)")
    if controller is None:
        # --encoder-counts alone is the open-loop encoder log (DIR/encoder_log.csv)
        if control_dt is not None or estimator is not None or designed:
            raise InputError("--control-dt, --estimator and the design options need "
                             "--controller lqr|swingup|lqg")
        profile = resolve_input(plant, None, torque, voltage)
    else:
        if torque is not None or voltage is not None:
            raise InputError("give --controller or an open-loop --torque/--voltage, not both")
        if compares:
            raise InputError("--compare runs open-loop inputs only, not with --controller")
        profile = None
        if state is None:
            state = balance_start(controller, plant.nx)   # None: the preset's own start
            balance_default = state is not None         # said once the inputs have passed
        if controller in ("trajectory", "nmpc"):   # they need more than (plant, dt): built here
            from furutagen.cli.optimal import build_optimal_controller

            controller = build_optimal_controller(plant, controller, engine, control_dt, trajectory_file,
                                                  nmpc_horizon, nmpc_max_iter, quiet)
            control_dt = None
        else:
            from furutagen.control.lqr import DEFAULT_DT

            controller = build_controller(plant, controller, DEFAULT_DT if control_dt is None else control_dt,
                                          conv, params_file, q_text, r_value, gain_text, poles_text,
                                          friction_comp, swingup_sets)
    if accuracy is not None and (rtol is not None or atol is not None):
        raise InputError("give --accuracy or --rtol/--atol, not both")
    recorded = getattr(profile, "duration", None)
    if recorded and not quiet:
        if t_final is None:
            click.echo(f"the input {profile.spec} lasts {recorded:g} s: simulating to t = {recorded:g} s "
                       "(--t-final to change)", err=True)
        elif recorded > t_final:
            click.echo(f"note: the input {profile.spec} lasts {recorded:g} s; simulating only to "
                       f"--t-final {t_final:g} s", err=True)
    check_output_dir(out_dir)  # an unwritable --out fails before any work; nothing is created
    if balance_default and not quiet:
        click.echo(f"no --x0: starting {BALANCE_TILT:g} rad from upright", err=True)
    if arm_limit is not None and not quiet:     # before the run: a swing-up known to trip is said
        from furutagen.control.arm_travel import check

        warning = check(plant, controller, arm_limit, state)
        if warning:
            click.echo(warning, err=True)
    design_plant = plant
    if plant_params_file is not None or plant_sets:
        plant, estimator, process_noise = _true_plant(plant, model, preset, params_file, urdf_file, sets,
                                                      plant_params_file, plant_sets, controller, estimator,
                                                      encoder_counts, process_noise, quiet)
    from furutagen.cli.progress import fraction_bar

    progress = fraction_bar(quiet, "simulated")

    from furutagen.output import sim_files
    from furutagen.sim import budget

    with budget.forcing(force):
        result = run(plant, state, profile, t_final, points, engine, rtol, atol, method,
                     progress=progress, max_steps=max_steps, dt=dt, controller=controller,
                     control_dt=control_dt, encoder_counts=encoder_counts, accuracy=accuracy,
                     estimator=estimator, process_noise=process_noise)
        others = []
        for what in compares:
            if not quiet:
                click.echo(f"comparing with {what} ...", err=True)
            others.append(sim_files.comparison_run(what, result))
    if design_plant is not plant:      # the summary names both: the simulated plant and the design's
        result.controller["design_plant"] = {**design_plant.describe(),
                                             "parameters": design_plant.params.as_json()}
        result.controller["simulated_plant"] = {**plant.describe(), "parameters_file": plant_params_file,
                                                "plant_sets": list(plant_sets)}
    trip = None
    if arm_limit is not None:       # what a rig's envelope would have done (docs/optimal-control.md)
        import numpy as np

        over = np.nonzero(np.abs(result.x[:, 0]) > arm_limit)[0]
        trip = float(result.t[over[0]]) if len(over) else None
        result.controller["arm_limit"] = {"limit": arm_limit, "max_abs_theta0": float(np.max(np.abs(result.x[:, 0]))),
                                          "trip_time": trip}
    files = sim_files.render(result, others, plots_on=not no_plots, animate=animate, convention=conv,
                             pool=figures)
    from furutagen.cli.common import profile_report

    if profile_report() is not None and "summary.json" in files:    # --rig: where each value came from
        import json

        summary = json.loads(files["summary.json"])
        summary["rig_profile"] = profile_report()
        files["summary.json"] = (json.dumps(summary, indent=2) + "\n").encode()
    paths = sim_files.write(out_dir, files)
    # the result lines print even with --quiet, which silences progress, notes and warnings only
    fs = conv.states_out(result.final_state)
    click.echo(f"{engine}: {len(result.t)} points to t = {result.t_final:g} s in "
               f"{result.wall_time:.3f} s ({result.stats.get('steps', 0)} steps); final state "
               f"({', '.join(f'{v:.6f}' for v in fs)})", err=True)
    if result.controller is not None:
        c = result.controller

        caught = "not caught" if c["catch_time"] is None else f"caught at {c['catch_time']:.6g} s"
        held = ("not held within 2 deg" if c["settled_time"] is None
                else f"within 2 deg from {c['settled_time']:.6g} s")
        if c["kind"] in ("lqr", "lqg"):      # no swing phase: nothing to catch
            caught = "balancing"
        elif c["kind"] == "nmpc":
            st = c["solve_time_s"]
            caught = (f"{caught}, {c['backend']}, horizon {c['horizon_s']:g} s, solve time median "
                      f"{1e3 * st['median']:.3g} ms, max {1e3 * st['max']:.3g} ms")
        balance = ("" if c["balance_input_rms"] is None else
                   f", input while balancing {c['balance_input_rms']:.3g} {plant.input_unit} RMS")
        click.echo(f"  {c['kind']}: {caught}, {held}, peak |u| {c['peak_u']:.3g} {plant.input_unit}, "
                   f"arm excursion {c['arm_excursion']:.3g} rad{balance}", err=True)
        counts = (c.get("encoders") or {}).get("counts_per_rev")
        if counts and (c.get("estimator") or {}).get("kind") == "diff" and c["balance_input_rms"] is not None \
                and not quiet:
            click.echo(f"note: the rates are the filtered difference of the {counts}-count angles (--estimator "
                       "diff); --estimator kalman (balance) or ekf (any run) estimates them by the model and "
                       "drives less encoder noise into the motor (docs/rig.md)", err=True)
    from furutagen.sim.simulation import compare

    for o in others:
        c = compare(result, o)
        click.echo(f"  vs {c['b']}: max abs error " + ", ".join(
            f"{k} {v:.3g}" for k, v in c["max_abs_error"].items()), err=True)
    if not quiet:
        click.echo(f"wrote {len(paths)} files to {out_dir}", err=True)
    if arm_limit is not None:
        a = result.controller["arm_limit"]
        if trip is not None:
            from furutagen.rig.devices import SafetyTrip

            raise SafetyTrip(f"arm limit: |theta0| passed --arm-limit {arm_limit:g} rad at t = {trip:.4g} s (a rig "
                             f"would trip there: output zeroed); the files are in {out_dir}")
        click.echo(f"  arm: max |theta0| {a['max_abs_theta0']:.3g} rad, within --arm-limit {arm_limit:g}", err=True)


def _true_plant(design, model, preset, params_file, urdf_file, sets, plant_params_file, plant_sets, controller,
                estimator, encoder_counts, process_noise, quiet):
    """(the simulated plant, the estimator, its process noise) for --plant-params/--plant-set: the
    plant of ``plant_params_file`` (else the design's parameter file) with the --set and --plant-set
    overrides; a kalman/ekf estimator is designed on the design plant here (the simulation would
    design it on the plant it simulates), so the loop's whole model is the design's."""
    from furutagen.sim import engines

    true_plant = resolve_plant(model, preset if plant_params_file is None else None,
                               plant_params_file if plant_params_file is not None else params_file,
                               (*sets, *plant_sets), urdf_file, quiet=True, chains=True)
    from furutagen.core.errors import InputError

    if true_plant.n_links != design.n_links:
        raise InputError(f"--plant-params/--plant-set: the simulated plant has {true_plant.n_links} link(s), the "
                         f"design's {design.n_links}: the controller's state would not fit it")
    if true_plant.actuator != design.actuator:
        raise InputError(f"--plant-params: the simulated plant is driven by a {true_plant.actuator}, the design's "
                         f"by a {design.actuator}: one input cannot serve both")
    kind = estimator if estimator is not None else getattr(controller, "default_estimator", None)
    if isinstance(kind, str) and kind != "diff" and encoder_counts is not None:
        estimator = engines.get("estimator", kind)(design, controller.dt, encoder_counts, process_noise)
        process_noise = None
    if not quiet:
        changed = {k: v for k, v in true_plant.params.as_json().items() if design.params.as_json().get(k) != v}
        diff = ", ".join(f"{k} {design.params.as_json().get(k)!r} -> {v!r}" for k, v in sorted(changed.items()))
        click.echo(f"simulating a plant other than the design's ({plant_params_file or 'the design parameters'}"
                   f"{' with --plant-set' if plant_sets else ''}): {diff or 'no parameter differs'}", err=True)
    return true_plant, estimator, process_noise


@main.command()
@model_options
@click.option("--grid", "grids", multiple=True, metavar="NAME=LO:HI:N",
              help="Sweep axis over a state (theta0 theta1 dtheta0 dtheta1; a rotary chain's theta0 .. thetan, "
                   "dtheta0 .. dthetan) or a parameter (a chain's: l2, m2, ... too); repeatable, the runs are "
                   "the Cartesian product. Also NAME=v1,v2,...")
@convention_option
@click.option("--x0", default=None,
              help="Base initial state (rad, rad/s; pi allowed); grid axes over states replace its entries.  "
                   "[default: 0,pi,0,0, hanging at rest; a rotary chain: 0,pi,0,... (every link hanging)]")
@click.option("--torque", default=None, metavar="SPEC",
              help="Torque SPEC, N m (torque-source plants); default the preset's experiment.")
@click.option("--voltage", default=None, metavar="SPEC", help="Voltage SPEC, V (plants with a motor).")
@click.option("--t-final", default=5.0, show_default=True, type=float, help="Duration of each run, s.")
@click.option("--points", default=1001, show_default=True, type=int, help="Output grid size of each run.")
@click.option("--method", type=click.Choice(["dopri", "idas", "rk4"]), default="dopri", show_default=True,
              help="Generated-C integrator.")
@click.option("--rtol", type=float, default=None, help="Relative tolerance (default per method).")
@click.option("--atol", type=float, default=None, help="Absolute tolerance (default per method).")
@click.option("--dt", type=float, default=1e-3, show_default=True, help="rk4 step, s.")
@click.option("--jobs", type=int, default=None, help="Threads (default: every core).")
@click.option("--out", default="sweep.npz", show_default=True, type=click.Path(),
              help="NAME.npz: one NPZ with t, x (runs x kept points x 4), energy, x0, params, failed, "
                   "failure and index_<axis> per run; NAME.zarr: the same arrays as a Zarr store.")
@click.option("--keep", default="full", show_default=True, metavar="full|final|every:N",
              help="Rows kept per run: every output, the final state, or rows 0, N, 2N, ... (memory stays "
                   "bounded by the kept rows).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT|local[:N]",
              help="Run the chunks on a Dask cluster (an address, or a local cluster of N processes); "
                   "the result equals the threaded run bit for bit.")
@click.option("--chunk", type=click.IntRange(1, 10**7), default=None,
              help="Runs per chunk (default: a few seconds of work, at most 32 MiB of kept rows).")
@click.option("--resume", is_flag=True, help="Continue an interrupted .zarr sweep: compute only its missing chunks.")
@click.option("--quiet", is_flag=True,
              help="No progress messages or warnings on stderr (errors still print).")
@u_max_option
@force_option
@handle_errors
def sweep(model, preset, params_file, sets, convention, grids, x0, torque, voltage, t_final, points,
          method, rtol, atol, dt, jobs, out, keep, scheduler, chunk, resume, quiet, u_max, force):
    """Simulate a grid of states or parameters.

    The runs are the Cartesian product of the --grid axes, on the generated C engine, on threads
    or a Dask cluster. --out X.npz writes one NPZ; --out X.zarr a Zarr store written chunk by
    chunk (resumable). A failed run is recorded with its reason, the sweep goes on.
    """
    import numpy as np

    from furutagen.core.system import require

    require("gcc", "make", "sundials", purpose="sweep")   # its runs are the generated C: say so first
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), quiet=quiet, chains=True)
    conv = get_convention(convention).for_plant(plant)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_dir, check_output_file
    from furutagen.model.params import invalid_rows
    from furutagen.cli.progress import progress_bar
    from furutagen.core.executor import parse_scheduler
    from furutagen.sim.batch import (CHUNK_BYTES, check_batch_bytes, check_points_range, check_sweep_work,
                                     kept_count, kept_rows, parse_grid, simulate_batch)
    from furutagen.sim.simulation import resolve_input

    if x0 is None:                    # hanging at rest: theta1 = pi, every further joint straight
        x0 = ",".join(["0", "pi"] + ["0"] * (plant.nx - 2))
    base = conv.states_out(np.array(parse_x0(x0, conv)))   # grid values are in the convention too
    zarr_out = str(out).endswith(".zarr")
    if resume and not zarr_out:
        raise InputError("--resume continues a .zarr store; give --out NAME.zarr")
    if zarr_out:
        check_output_dir(out)   # a store is a folder: not under a file, not a FIFO, not too long
    else:
        check_output_file(out, suffixes=(".npz", ".zarr"))  # an impossible --out fails before the runs
    parse_scheduler(scheduler)
    states, param_names = tuple(plant.state_names), plant.params.names()
    axes = parse_grid(grids, states + param_names)
    names = list(axes)
    mesh = [m.ravel() for m in np.meshgrid(*(axes[n] for n in names), indexing="ij")]
    runs = len(mesh[0])
    check_points_range(points)
    check_batch_bytes(runs, kept_count(keep, points), nx=plant.nx)    # before anything is allocated
    X = np.tile(base, (runs, 1))
    P = np.tile(np.array(plant.params.vector()), (runs, 1))
    for name, values in zip(names, mesh):
        if name in states:
            X[:, states.index(name)] = values
        else:
            P[:, param_names.index(name)] = values
    for name in names:                    # one clear message for an axis value that is not physical
        if name not in states:
            for v in axes[name]:
                plant.params.replace(**{name: float(v)})
    reasons = [r for r in invalid_rows(P, plant.actuator, param_names) if r]
    if reasons:
        raise InputError(f"the grid holds parameter sets that are not physical: {reasons[0]}")
    X = conv.states_in(X)
    profile = resolve_input(plant, None, torque, voltage)
    check_sweep_work(X, P, plant, profile, t_final, method, rtol, atol, dt, force)
    rows = kept_rows(keep, points)
    if chunk is None:
        chunk = int(max(1, min(runs, CHUNK_BYTES // (len(rows) * (plant.nx + 1) * 8), max(64, runs // 256))))
    store = None
    if zarr_out:
        from furutagen.scale.store import SweepStore, inputs_hash

        chunks = [(a, min(runs, a + chunk)) for a in range(0, runs, chunk)]
        digest = inputs_hash(model=plant.model, actuator=plant.actuator, X=X, P=P, input=profile.spec,
                             t_final=t_final, points=points, method=method, rtol=rtol, atol=atol, dt=dt,
                             keep=keep, chunks=chunks, convention=conv.name)
        store = SweepStore(out, digest, runs, len(rows), chunks, resume,
                           {"state_names": list(conv.names), "param_names": list(param_names),
                            "method": method, "input": profile.spec, "keep": keep, "runs": runs})

    def on_chunk(j, a, b, part):
        if store is not None:
            store.write(j, a, b, {**part, "x": conv.states_out(part["x"])})

    skip = store.done_chunks() if (store is not None and resume) else ()
    if resume and store is not None and store.rejected and not quiet:
        click.echo(f"{len(store.rejected)} chunk(s) marked done do not match their checksum (files removed, "
                   f"truncated or changed): computing them again", err=True)
    bar = progress_bar(runs, "runs", quiet)
    progress = lambda done, total: bar(runs * done / total)  # noqa: E731  (chunks done of total)
    result = simulate_batch(X, P, plant, profile, t_final, points, method, rtol, atol, dt, jobs,
                            progress=lambda f: progress(int(round(f * 1000)), 1000), keep=keep,
                            chunk_runs=chunk, scheduler=scheduler, on_failure="record", on_chunk=on_chunk,
                            skip_chunks=skip)
    failed = [f for f in result.failure if f]
    index = {n: m for n, m in zip(names, mesh)}
    if store is not None:
        store.write_index({"t": result.t, "x0": conv.states_out(X), "params": P,
                           **{f"index_{n}": m for n, m in index.items()}})
        what = f"wrote {out} ({len(skip)} chunks resumed)" if resume else f"wrote {out}"
    else:
        result.x = conv.states_out(result.x)
        result.x0 = conv.states_out(result.x0)
        result.save_npz(out, index)
        what = f"wrote {out}"
    # the result line prints even with --quiet (which silences progress and warnings)
    note = f"; {len(failed)} runs failed (their reasons are in the output)" if failed else ""
    click.echo(f"{runs} runs ({method}) in {result.wall_time:.3f} s{note}; {what}", err=True)
