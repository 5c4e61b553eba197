"""The commands control lqr|swingup, basin, montecarlo: closing the loop."""
from __future__ import annotations

import json
import math

import click

from furutagen.cli.common import (
    force_option,
    any_design_option,
    build_controller,
    design_options,
    closed_loop_options,
    control_dt_help,
    convention_option,
    emit,
    get_convention,
    handle_errors,
    model_options,
    parse_x0,
    resolve_plant,
    rig_profile_option,
    scale_options,
    start_figures,
    u_max_option,
    urdf_option,
    with_u_max,
)
from furutagen.cli.group import main
from furutagen.cli.optimal import OPTIMAL_KINDS, build_optimal_controller, check_optimal_options, optimal_options
from furutagen.sim.control_defaults import (BALANCE_START, DEFAULT_CONTROL_DT, DEFAULT_PROCESS_NOISE, HANGING,
                                            NMPC_CONTROL_DT, balance_start)


@main.group()
def control():
    """Design controllers and estimators.

    LQR balance about the upright, pole placement, the energy swing-up that hands over to it, the
    Kalman filter (and its LQG pair), and trajectory optimisation (trajopt) for the TVLQR tracking
    of simulate --controller trajectory.
    """


def _floats(text, what, n=None):
    from furutagen.core.errors import InputError
    from furutagen.model.params import parse_number

    parts = [p for p in text.split(",")]
    if n is not None and len(parts) != n:
        raise InputError(f"{what} expects {n} comma-separated numbers, got {text!r}")
    return [parse_number(p, what) for p in parts]


@control.command("lqr", short_help="LQR gain about the upright, with its margins.")
@model_options
@urdf_option
@convention_option
@click.option("--q", "q_text", default=None, metavar="D0,D1,D2,D3",
              help="Diagonal of Q on (theta0, theta1, dtheta0, dtheta1); a rotary chain: one weight per "
                   "state, 2 (n + 1) (default per preset; a chain's further links repeat link 1's).")
@click.option("--at", "at_text", default=None, metavar="up|down,...",
              help="Design at this equilibrium instead of the upright: one word up or down per link "
                   "(absolute: each link up or down), e.g. up,down for the double (default: every link up).")
@click.option("--r", "r_value", type=float, default=None, help="Weight R on the input (default per preset).")
@click.option("--dt", type=float, default=None,
              help="Sample time for the discrete design with zero-order hold, s (default: continuous).")
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text: the gain and its properties; json: the contract's object.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@click.option("--plots", "plots_dir", default=None, type=click.Path(file_okay=False),
              help="Also write the loop's figures here: Bode at the input with the margins, the "
                   "closed-loop response from a 0.2 rad tilt, the poles.")
@handle_errors
@rig_profile_option(renames={"control_dt": "dt"})
def control_lqr(model, preset, params_file, sets, urdf_file, convention, q_text, at_text, r_value, dt, u_max,
                fmt, out, plots_dir):
    """LQR gain K of u = -K x about the upright: closed-loop eigenvalues and margins.

    Designed on the smooth plant: viscous damping and back-EMF in, Coulomb friction out. A rotary
    chain (--preset double, a chain --urdf) is designed the same way at its all-up equilibrium, or
    at another with --at.
    """
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), urdf_file, chains=True)
    conv = get_convention(convention).for_plant(plant)
    from furutagen.control.lqr import design_lqr

    q = _floats(q_text, "--q", plant.nx) if q_text is not None else None
    at = tuple(w.strip() for w in at_text.split(",")) if at_text is not None else None
    if plots_dir is not None:
        plant.require_single_link("--plots")
    design = design_lqr(plant, q, r_value, dt, at=at)
    data = {"plant": plant.describe(), "convention": conv.name, "state": list(conv.names),
            **design.to_json(conv)}
    if plots_dir is not None:
        _write_loop_plots(plots_dir, plant, design, conv)
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", out)
        return
    m = design.margins
    eig = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in design.continuous_equivalent)
    where = "the upright" if design.upright else \
        f"the equilibrium x_eq = ({', '.join(f'{v:.6g}' for v in data['x_eq'])}) (links {', '.join(design.links)})"
    law = "u = -K x" if design.upright else "u = -K (x - x_eq)"
    lines = [f"LQR about {where} ({'discrete, ZOH, dt = %g s' % dt if dt else 'continuous'}), "
             f"{plant.label}, input u in {plant.input_unit}, {conv.name} convention",
             f"Q = diag({', '.join(f'{v:g}' for v in data['Q'])}), R = {data['R']:g}",
             f"K = [{', '.join(f'{v:.6g}' for v in data['K'])}]   ({law}, x = ({', '.join(conv.names)}))",
             f"closed-loop eigenvalues{' (continuous equivalents)' if dt else ''}: {eig}",
             f"gain margin at the input: k in [{m['gain_margin_low']:.3g}, "
             f"{'inf' if m['gain_margin_high'] is None else format(m['gain_margin_high'], '.3g')}]; "
             f"phase margin {'inf' if m['phase_margin_deg'] is None else format(m['phase_margin_deg'], '.1f')} deg",
             f"input for a 0.2 rad tilt: {abs(design.K[1]) * 0.2:.3g} {plant.input_unit} "
             f"(limit u_max = {plant.params.u_max:g})",
             _design_model_line(design.design_model)]
    emit("\n".join(lines) + "\n", out)


def _design_model_line(dm) -> str:
    fcs = {k[len("excluded_"):]: v for k, v in dm.items() if k.startswith("excluded_fc")}
    excluded = f" ({', '.join(f'{k} = {v:g}' for k, v in fcs.items())} N m left out)" if any(fcs.values()) else ""
    return (f"design model: the smooth plant, viscous damping and back-EMF in, Coulomb friction "
            f"excluded{excluded}; `furutagen linearize` reports the local Jacobian instead")


def _write_loop_plots(plots_dir, plant, design, conv):
    from furutagen.core.files import check_output_dir, write_folder
    from furutagen.output import control_plots

    check_output_dir(plots_dir)
    write_folder(plots_dir, control_plots.loop_figures(plant, design, conv))
    click.echo(f"wrote the loop's figures to {plots_dir}", err=True)


@control.command("place", short_help="Pole placement about the upright.")
@model_options
@convention_option
@click.option("--poles", "poles_text", required=True, metavar="P1,P2,P3,P4",
              help="Four closed-loop poles, 1/s (continuous; complex as a+bj with its conjugate).")
@click.option("--dt", type=float, default=None,
              help="Sample time, s: the poles are mapped to exp(p dt) on the ZOH model (default: continuous).")
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text or json.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@handle_errors
def control_place(model, preset, params_file, sets, convention, poles_text, dt, u_max, fmt, out):
    """Pole placement about the upright (scipy.signal.place_poles) on the smooth plant."""
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max))
    conv = get_convention(convention)
    from furutagen.cli.common import parse_poles
    from furutagen.control.place import design_place, place_json

    design = design_place(plant, parse_poles(poles_text), dt)
    data = {"plant": plant.describe(), "convention": conv.name, "state": list(conv.names),
            **place_json(design, conv)}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", out)
        return
    K = data["K"]
    eig = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in design.continuous_equivalent)
    lines = [f"pole placement about the upright ({'discrete, ZOH, dt = %g s' % dt if dt else 'continuous'}), "
             f"{plant.label}, input u in {plant.input_unit}, {conv.name} convention",
             f"K = [{', '.join(f'{v:.6g}' for v in K)}]   (u = -K x, x = ({', '.join(conv.names)}))",
             f"closed-loop eigenvalues{' (continuous equivalents)' if dt else ''}: {eig}",
             _design_model_line(design.design_model)]
    emit("\n".join(lines) + "\n", out)


@control.command("kalman", short_help="Steady-state Kalman filter and its LQG pair.")
@model_options
@convention_option
@click.option("--control-dt", "dt", type=float, default=None, help=control_dt_help(what="Sample time, s"))
@click.option("--encoder-counts", type=int, default=2048, show_default=True,
              help="Counts per revolution of both encoders (the measurement noise (2 pi / N)^2 / 12).")
@click.option("--process-noise", type=float, default=None,
              help="Standard deviation of the white acceleration disturbance, rad/s^2 "
                   f"[default: {DEFAULT_PROCESS_NOISE:g}, furutagen.control.estimators.DEFAULT_PROCESS_NOISE].")
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text or json.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@handle_errors
@rig_profile_option(renames={"control_dt": "dt", "counts_per_rev": "encoder_counts"})
def control_kalman(model, preset, params_file, sets, convention, dt, encoder_counts, process_noise, u_max, fmt,
                   out):
    """Discrete steady-state Kalman filter for the sampled plant, and its LQG pair.

    The gain L, the estimator's eigenvalues, the predicted RMS error of each state, and the LQG
    closed loop with the preset's LQR (the union of both sets of eigenvalues).
    """
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max))
    conv = get_convention(convention)
    from furutagen.control.estimators import design_kalman, lqg_eigenvalues
    from furutagen.control.lqr import DEFAULT_DT, _complex_list, design_lqr

    dt = DEFAULT_DT if dt is None else dt
    kf = design_kalman(plant, dt, encoder_counts, DEFAULT_PROCESS_NOISE if process_noise is None else process_noise)
    lqr = design_lqr(plant, dt=dt, dt_option="--control-dt")
    ctrl, est, union = lqg_eigenvalues(lqr, kf)
    data = {"plant": plant.describe(), "convention": conv.name, "state": list(conv.names), **kf.to_json(conv),
            "lqg": {"K": [float(v) for v in conv.gain_out(lqr.K)],
                    "controller_eigenvalues": _complex_list(ctrl), "estimator_eigenvalues": _complex_list(est),
                    "closed_loop_eigenvalues": _complex_list(union),
                    "separation": "the LQG closed loop's eigenvalues are the controller's and the estimator's"}}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", out)
        return
    pr = data["predicted_rms_error"]
    lines = [f"Kalman filter (discrete, steady state, dt = {dt:g} s) for {plant.label}, "
             f"{encoder_counts} counts/rev, {conv.name} convention",
             f"measurement variance (2 pi / N)^2 / 12 = {data['measurement_variance_rad2']:.3g} rad^2; "
             f"process noise sigma_a = {data['process_noise_rad_s2']:g} rad/s^2",
             "L = [" + "; ".join(", ".join(f"{v:.5g}" for v in row) for row in data["L"]) + "]",
             "estimator eigenvalues |z|: " + ", ".join(f"{abs(z):.4f}" for z in kf.eigenvalues),
             "predicted RMS error: " + ", ".join(f"{k} {v:.3g}" for k, v in zip(conv.names, pr.values())),
             "LQG closed loop |z|: " + ", ".join(f"{abs(z):.4f}" for z in union),
             _design_model_line(kf.design_model)]
    emit("\n".join(lines) + "\n", out)


@control.command("swingup", short_help="The energy swing-up's settings.")
@model_options
@convention_option
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text or json.")
@handle_errors
@rig_profile_option
def control_swingup(model, preset, params_file, sets, convention, u_max, fmt):
    """Print the energy swing-up's settings (defaults per preset) and the LQR it catches with."""
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max))
    conv = get_convention(convention)
    from furutagen.control.controllers import make_controller
    from furutagen.control.lqr import DEFAULT_DT
    from furutagen.control.swingup import pendulum_constants

    ctrl = make_controller(plant, "swingup", DEFAULT_DT)
    J1, mgl, c = pendulum_constants(plant.params)
    K = [float(k) for k in conv.gain_out(ctrl.K)]
    data = {"plant": plant.describe(), "convention": conv.name, "settings": ctrl.settings.to_json(), "K": K,
            "dt": DEFAULT_DT, "pendulum": {"J1": J1, "m1_g_l1": mgl, "coupling_m1_L0_l1": c,
                                           "energy_hanging": -2 * mgl},
            "law": "arm acceleration a = energy_gain (energy_ref - E)(-dtheta1 cos theta1) - centre_gain "
                   "theta0 - centre_damping dtheta0, limited to accel_limit, turned into u by the model's "
                   "inverse (collocated partial feedback linearization), limited to swing_limit; the LQR "
                   "inside |theta1| < catch_angle with |E - energy_ref| < catch_energy, released beyond "
                   "release_angle"}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", None)
        return
    lines = [f"energy swing-up for {plant.label} (input in {plant.input_unit}):",
             f"  E = 1/2 J1 dtheta1^2 + m1 g l1 (cos theta1 - 1), J1 = {J1:.6g} kg m^2, "
             f"hanging at rest E = {-2 * mgl:.6g} J", "  " + data["law"]]
    lines += [f"  {k:<15} = {v:g}" for k, v in data["settings"].items()]
    lines.append(f"  catch LQR K = [{', '.join(f'{v:.6g}' for v in K)}] (u = -K x, x = ({', '.join(conv.names)})), "
                 f"sampled every {DEFAULT_DT:g} s")
    emit("\n".join(lines) + "\n", None)


@main.command()
@model_options
@convention_option
@click.option("--controller", type=click.Choice(["lqr", "swingup", "trajectory", "nmpc"]), default="lqr",
              show_default=True,
              help="The controller whose region of attraction is mapped: trajectory tracks --trajectory (TVLQR, "
                   f"then LQR), nmpc is the generated-C NMPC (sampled every {NMPC_CONTROL_DT:g} s unless "
                   "--control-dt); both run as generated C in parallel chunks, every cell to --t-final.")
@optimal_options
@click.option("--grid", default=51, show_default=True, type=int, help="Grid points per axis (N x N runs).")
@click.option("--theta1", "theta1_range", default=None,
              help="Range LO,HI of the initial pendulum angle, rad (pi allowed; default -pi,pi, a chain's "
                   "+-0.6).")
@click.option("--dtheta1", "dtheta1_range", default=None,
              help="Range LO,HI of the initial pendulum rate, rad/s (default +-2.5 omega_0, a chain's +-4).")
@click.option("--axes", "axes_text", default=None, metavar="NAME,NAME",
              help="The section mapped: two state names, every other state 0 (default theta1,dtheta1; a rotary "
                   "chain's theta1,theta2, its joint angles about all-up).")
@click.option("--span", "spans", multiple=True, metavar="NAME=LO,HI",
              help="Range of the axis NAME of --axes, rad or rad/s (repeatable; --theta1 and --dtheta1 are "
                   "theirs; default +-0.6 rad, +-4 rad/s).")
@click.option("--t-final", default=5.0, show_default=True, type=float, help="Length of each run, s.")
@closed_loop_options()
@click.option("--method", type=click.Choice(["rk4", "dopri", "idas"]), default="rk4", show_default=True,
              help="Generated-C integrator of each sample interval (rk4 at 1 ms).")
@click.option("--full-horizon", is_flag=True,
              help="Run every cell to --t-final: the brute force (no early exit once a run is decided, "
                   "no mirror pairs).")
@scale_options
@click.option("--out", "out_dir", default="basin", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: basin.json, basin_plane.png, basin_cylinder.png.")
@click.option("--no-plots", is_flag=True, help="Only basin.json.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@design_options
@force_option
@handle_errors
def basin(model, preset, params_file, sets, convention, controller, trajectory_file, nmpc_horizon, nmpc_max_iter,
          grid, theta1_range, dtheta1_range, axes_text, spans, t_final, control_dt, u_max, method, full_horizon, jobs,
          scheduler, chunk, out_dir, no_plots, quiet, q_text, r_value, gain_text, poles_text, friction_comp,
          swingup_sets, force):
    """Map a controller's region of attraction.

    On the cylinder S1 x R, from closed-loop runs on the generated C; with --axes (and for a
    rotary chain) over a section of the state about the upright (basin.json, basin_plane.png).
    """
    # the figures' drawer imports matplotlib during the C runs (one core of it), then draws the
    # two figures side by side
    from furutagen.core.system import require

    require("gcc", "make", "sundials", purpose="basin")   # its runs are the generated C: say so first
    figures = start_figures(not no_plots)
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet, chains=True)
    conv = get_convention(convention).for_plant(plant)
    from furutagen.control.lqr import DEFAULT_DT
    from furutagen.core.files import check_output_dir, write_folder
    from furutagen.scale.basin import basin as run_basin

    def pair(text, what):
        lo, hi = _floats(text, what, 2)
        if conv.signs[1] < 0:  # given in the convention's pendulum sign
            lo, hi = -hi, -lo
        return lo, hi

    section = _section(plant, axes_text, theta1_range, dtheta1_range, spans, conv)
    if section is None:
        th_range = pair("-pi,pi" if theta1_range is None else theta1_range, "--theta1")
        v_range = pair(dtheta1_range, "--dtheta1") if dtheta1_range is not None else None
    designed = any_design_option(q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets)
    check_optimal_options(controller, trajectory_file, nmpc_horizon, nmpc_max_iter, designed)
    if controller in OPTIMAL_KINDS and method == "idas":
        from furutagen.core.errors import InputError

        raise InputError(f"basin --controller {controller} runs on --method rk4 or dopri, not idas")
    check_output_dir(out_dir)
    dt = (NMPC_CONTROL_DT if controller == "nmpc" else DEFAULT_DT) if control_dt is None else control_dt
    if 1 <= grid <= 2001 and t_final > 0 and dt > 0 and math.isfinite(t_final / dt):  # (else: run_basin refuses)
        from furutagen.sim import budget

        intervals = grid * grid * math.ceil(t_final / dt)
        what = f"basin --grid {grid} ({grid * grid} runs of {t_final:g} s at {dt:g} s)"
        if controller == "nmpc":     # every sample is a solve
            budget.check_work(what, intervals, budget.BASIN_NMPC_SOLVES, "NMPC solves", "--grid or --t-final", force)
        else:
            budget.check_work(what, intervals, budget.BASIN_INTERVALS, "control intervals", "--grid or --t-final",
                              force)
    if controller in OPTIMAL_KINDS:
        ctrl = build_optimal_controller(plant, controller, "c", control_dt, trajectory_file, nmpc_horizon,
                                        nmpc_max_iter, quiet, c_law=True)
    else:
        ctrl = build_controller(plant, controller, dt, conv,
                                params_file, q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets)
    from furutagen.cli.progress import fraction_bar

    progress = fraction_bar(quiet, "basin grid")

    from furutagen.core.executor import parse_scheduler

    parse_scheduler(scheduler)  # a malformed address fails before any work
    if section is not None:
        from furutagen.scale.basin import basin_section, outside_section

        trajectory = getattr(ctrl, "trajectory", None)
        if trajectory is not None and not quiet:     # a tracker is only asked from near its own start
            outside = outside_section(plant, trajectory.x[0], section[0], section[1])
            if outside:
                click.echo(f"warning: the trajectory starts at {', '.join(outside)}, outside the section mapped "
                           "(every state off its axes 0): no run starts where it was planned from "
                           "(--span NAME=LO,HI around its start)", err=True)

        result = basin_section(plant, ctrl, section[0], section[1], grid, t_final, method, jobs=jobs,
                               progress=progress, scheduler=scheduler, chunk=chunk, early_exit=not full_horizon)
        files = {"basin.json": json.dumps(result.to_json(), indent=2) + "\n"}
        if figures is not None:
            import dataclasses

            from furutagen.output.figure_pool import FigureJob

            shown = dataclasses.replace(result, plant=None)    # what the figure draws: no CasADi objects
            files.update(figures.render([FigureJob("basin_plane.png", "furutagen.output.control_plots:"
                                                   "basin_section_plane", (shown,), tight=True)]))
        paths = write_folder(out_dir, files)
        click.echo(f"{result.captured.size} runs ({method}) over ({', '.join(result.axes)}) in "
                   f"{result.wall_time:.2f} s: {100 * result.fraction:.1f} % captured; wrote {len(paths)} files "
                   f"to {out_dir}", err=True)
        return
    result = run_basin(plant, ctrl, grid, th_range, v_range, t_final, method, jobs=jobs, progress=progress,
                       scheduler=scheduler, chunk=chunk, early_exit=not full_horizon)
    files = {"basin.json": json.dumps(result.to_json(conv), indent=2) + "\n"}
    if figures is not None:
        import dataclasses

        from furutagen.output.figure_pool import FigureJob

        shown = dataclasses.replace(result, plant=None)    # what the figures draw: no CasADi objects
        files.update(figures.render([
            FigureJob("basin_plane.png", "furutagen.output.control_plots:basin_plane", (shown,), tight=True),
            FigureJob("basin_cylinder.png", "furutagen.output.control_plots:basin_cylinder", (shown,), tight=True,
                      weight=2.0)]))
    paths = write_folder(out_dir, files)
    # the result line prints even with --quiet (which silences progress and warnings)
    click.echo(f"{result.captured.size} runs ({method}) in {result.wall_time:.2f} s: "
               f"{100 * result.fraction:.1f} % captured; wrote {len(paths)} files to {out_dir}", err=True)


def _section(plant, axes_text, theta1_range, dtheta1_range, spans, conv):
    """``(axes, ranges)`` of the section basin maps (`furutagen.scale.basin.basin_section`), or None
    for the single pendulum's map on the cylinder (theta1, dtheta1: the default without --axes)."""
    from furutagen.core.errors import InputError

    if axes_text is None and plant.n_links == 1:
        if spans:
            raise InputError("--span sets the range of an axis of --axes: give --axes (the default map's "
                             "ranges are --theta1 and --dtheta1)")
        return None
    axes = tuple(a.strip() for a in (axes_text or "").split(",")) if axes_text is not None else None
    if axes == ("theta1", "dtheta1") and plant.n_links == 1 and not spans:
        return None                    # the default map, by name
    if conv.name != "furutagen":
        raise InputError(f"--axes maps a section in furutagen's convention; leave --convention {conv.name} out")
    ranges = {}
    for name, text in (("theta1", theta1_range), ("dtheta1", dtheta1_range)):
        if text is not None:
            ranges[name] = tuple(_floats(text, f"--{name}", 2))
    for item in spans:
        name, sep, text = item.partition("=")
        if not sep:
            raise InputError(f"--span expects NAME=LO,HI, got {item!r}")
        name = name.strip()
        if name in ranges:
            raise InputError(f"the range of {name} is given twice")
        ranges[name] = tuple(_floats(text, f"--span {name}", 2))
    return axes, ranges


@main.command()
@model_options
@click.option("--controller", type=click.Choice(["lqr", "swingup", "trajectory", "nmpc"]), default="lqr",
              show_default=True,
              help="The controller, designed once for the nominal plant: trajectory tracks --trajectory "
                   f"(TVLQR, then LQR), nmpc is the generated-C NMPC (sampled every {NMPC_CONTROL_DT:g} s "
                   "unless --control-dt); both run as generated C in parallel chunks like the others.")
@optimal_options
@click.option("--vary", "varies", multiple=True, required=True, metavar="NAME=KIND:A:B",
              help="A plant parameter's distribution: normal:MEAN:STD, uniform:LO:HI or "
                   "lognormal:MEDIAN:SIGMA (repeatable).")
@click.option("--runs", type=int, default=1000, show_default=True, help="Number of runs.")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True,
              help="Seed of the draws.")
@click.option("--x0", default=None, help="Initial state (rad, rad/s; pi allowed). Default: "
              f"{','.join(f'{v:g}' for v in BALANCE_START)} for lqr, hanging with a 0.05 rad offset for "
              "swingup, the trajectory's start for trajectory, "
              "hanging at rest for nmpc.")
@click.option("--t-final", default=8.0, show_default=True, type=float, help="Length of each run, s.")
@closed_loop_options(optimal=True)
@scale_options
@click.option("--out", "out_dir", default="montecarlo", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: montecarlo.json, runs.npz, montecarlo.png.")
@click.option("--no-plots", is_flag=True, help="No figure.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@convention_option
@design_options
@handle_errors
def montecarlo(model, preset, params_file, sets, controller, trajectory_file, nmpc_horizon, nmpc_max_iter, varies,
               runs, seed, x0, t_final, control_dt, u_max, jobs, scheduler, chunk, out_dir, no_plots, quiet,
               convention, q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets):
    """Robustness under parameter uncertainty.

    Closed-loop Monte Carlo: success rate with a 95 % confidence interval, catch time and peak input, on threads or Dask.
    """
    import io
    import math

    import numpy as np

    from furutagen.core.system import require

    require("gcc", "make", "sundials", purpose="montecarlo")   # its runs are the generated C: say so first
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet, chains=True)
    from furutagen.control.lqr import DEFAULT_DT
    from furutagen.core.files import check_output_dir, write_folder
    from furutagen.scale.montecarlo import montecarlo as run_mc
    from furutagen.scale.montecarlo import parse_vary
    from furutagen.cli.progress import progress_bar
    from furutagen.core.executor import parse_scheduler

    vary = parse_vary(varies, plant.params.names())
    designed = any_design_option(q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets)
    check_optimal_options(controller, trajectory_file, nmpc_horizon, nmpc_max_iter, designed)
    parse_scheduler(scheduler)
    state = parse_x0(x0, get_convention("furutagen").for_plant(plant)) if x0 is not None else (
        balance_start(controller, plant.nx) or ((0.0, math.pi - 0.05, 0.0, 0.0) if controller == "swingup"
                                                else HANGING))
    check_output_dir(out_dir)
    if controller in OPTIMAL_KINDS:
        # both run as generated C inside the generated C closed loop, a chunk of runs per C call
        ctrl = build_optimal_controller(plant, controller, "c", control_dt, trajectory_file, nmpc_horizon,
                                        nmpc_max_iter, quiet, c_law=True)
        if controller == "trajectory" and x0 is None:
            state = tuple(float(v) for v in ctrl.schedule.x_nom[0])
    else:
        ctrl = build_controller(plant, controller, DEFAULT_DT if control_dt is None else control_dt,
                                get_convention(convention), params_file, q_text, r_value, gain_text, poles_text,
                                friction_comp, swingup_sets)
    bar = progress_bar(runs, "runs", quiet)
    progress = lambda done, total: bar(runs * done / total)  # noqa: E731  (chunks done of total)
    result = run_mc(plant, ctrl, vary, runs, state, t_final, seed, scheduler=scheduler, jobs=jobs,
                    chunk=chunk, progress=progress)
    summary = {"plant": plant.describe(), **result.summary()}
    files = {"montecarlo.json": json.dumps(summary, indent=2) + "\n"}
    buf = io.BytesIO()
    np.savez_compressed(buf, params=result.params, param_names=np.array(list(plant.params.as_dict())),
                        success=result.success, catch_time=result.catch_time, peak_u=result.peak_u,
                        final=result.final, failure=np.array([r or "" for r in result.failure]))
    files["runs.npz"] = buf.getvalue()
    if not no_plots:
        from furutagen.output.control_plots import montecarlo_figure
        from furutagen.output.plots import png

        files["montecarlo.png"] = png(montecarlo_figure(result))
    paths = write_folder(out_dir, files)
    # the result line prints even with --quiet (which silences progress and warnings)
    lo, hi = summary["ci95"]
    click.echo(f"{runs} runs in {result.wall_time:.2f} s: success {100 * summary['success_rate']:.1f} % "
               f"(95 % CI {100 * lo:.1f}-{100 * hi:.1f} %); wrote {len(paths)} files to {out_dir}", err=True)
    if summary["failed_runs"]:          # what the failures were: a draw the plant cannot have is not the controller's
        rejected = summary["rejected_draws"]
        click.echo("  failed runs: " + "; ".join(f"{k} ({v})" for k, v in summary["failed_runs"].items()) +
                   (f" — {rejected} of them draws no plant can have, counted as failures: narrow --vary"
                    if rejected else ""), err=True)


@control.command("trajopt", short_help="Optimise a swing-up trajectory (IPOPT).")
@model_options
@click.option("--u-max", "u_max", type=float, required=True,
              help="Input bound of the trajectory, in the plant's unit (also the plant's limit unless "
                   "--set u_max= gives a larger one).")
@click.option("--arm-limit", type=float, default=None, help="Bound on |theta0| at every knot, rad.")
@click.option("--t-final", type=float, default=None, help="Fixed horizon, s: minimum effort.")
@click.option("--min-time", is_flag=True, help="Free horizon: minimum time (the default without --t-final).")
@click.option("--from", "x_from", default=None,
              help="Start state th0,th1,dth0,dth1 (rad, rad/s; pi allowed; a rotary chain: its 2 (n + 1) "
                   "numbers). Default: hanging at rest, 0,pi,0,0 (a chain: every link down).")
@click.option("--to", "x_to", type=click.Choice(["upright"]), default="upright", show_default=True,
              help="End state: the upright at rest (arm angle free within --arm-limit).")
@click.option("--knots", type=int, default=None, help="Intervals N of the transcription [default: 60].")
@click.option("--substeps", type=int, default=None, help="RK4 steps per interval [default: 10].")
@click.option("--c-tables", is_flag=True,
              help="Also write the TVLQR gain schedule that tracks it as C tables (furuta_tvlqr.c/.h).")
@click.option("--control-dt", type=float, default=DEFAULT_CONTROL_DT, show_default=True,
              help="Target sample time of the tracking TVLQR (--c-tables), s; the samples fall on the knots.")
@click.option("--out", "out_dir", default="trajopt", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: trajectory.json, input.csv, trajectory.png.")
@click.option("--no-plots", is_flag=True, help="No figure.")
@click.option("--strict", is_flag=True,
              help="Exit 1 (after writing the files) when the open-loop replay misses the knots by more "
                   "than the replay target (trajectory.json: replay_ok false).")
@click.option("--starts", "starts_text", default="pump,line,energy", show_default=True,
              help="Minimum time: the families of starting guesses, comma-separated (pump: bang-bang energy "
                   "pump, both kicks; line: straight lines to both uprights; energy: the energy swing-up's "
                   "run); the best optimum wins, every start's T is in trajectory.json (starts).")
@click.option("--guess", "guess_file", default=None, type=click.Path(dir_okay=False),
              help="Minimum time: also start from this trajectory.json (e.g. solved at a neighbouring "
                   "--u-max: continuation in the bound), resampled to --knots.")
@click.option("--quiet", is_flag=True, help="No progress messages (warnings still print).")
@handle_errors
def control_trajopt(model, preset, params_file, sets, u_max, arm_limit, t_final, min_time, x_from, x_to,
                    knots, substeps, c_tables, control_dt, out_dir, no_plots, strict, starts_text, guess_file,
                    quiet):
    """Optimise a swing-up: minimum time or minimum effort, CasADi Opti + IPOPT.

    Direct multiple shooting with the input held per interval (RK4 sub-steps of the plant's CasADi
    graph: motor, damping, smoothed Coulomb friction), |u| <= --u-max as a bound. Writes
    trajectory.json (t, x, u at the knots, objective, solver status, iterations, open-loop replay
    error), input.csv (t,u for simulate --voltage/--torque csv:FILE) and trajectory.png; with
    --c-tables the tracking TVLQR's gain schedule as C (furuta_tvlqr.c/.h).
    """
    import math

    import numpy as np

    from furutagen.core.errors import InputError

    if t_final is not None and min_time:
        raise InputError("give --t-final (minimum effort) or --min-time, not both")
    if u_max is None or not (math.isfinite(u_max) and u_max > 0):
        raise InputError(f"--u-max must be a finite input limit > 0, got {u_max!r}")
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet, chains=True)
    if plant.params.u_max > u_max or math.isinf(plant.params.u_max):
        if not any(s.split("=")[0].strip() == "u_max" for s in sets):
            plant = plant.with_params(plant.params.replace(u_max=u_max))
    from furutagen.control import trajopt
    from furutagen.core.files import check_output_dir, write_folder

    x0 = parse_x0(x_from, get_convention("furutagen").for_plant(plant), what="--from") if x_from is not None \
        else trajopt.hanging(plant)
    if c_tables and not (math.isfinite(control_dt) and control_dt > 0):   # before the solve, not after it
        raise InputError(f"--control-dt must be a sample time > 0, got {control_dt!r}")
    knots = trajopt.DEFAULT_KNOTS if knots is None else knots
    substeps = trajopt.DEFAULT_SUBSTEPS if substeps is None else substeps
    arm_limit = math.inf if arm_limit is None else arm_limit
    trajopt.check_problem(u_max, arm_limit, t_final, knots, substeps, x0, plant)   # before "optimising"
    starts = tuple(s.strip() for s in starts_text.split(",") if s.strip())
    bad = [s for s in starts if s not in trajopt.START_FAMILIES]
    if bad or not starts:
        raise InputError(f"--starts must be a comma-separated list of {', '.join(trajopt.START_FAMILIES)}, "
                         f"got {starts_text!r}")
    guess = None
    if guess_file is not None:
        if t_final is not None:
            raise InputError("--guess is a start of the minimum-time search; it does not go with --t-final")
        from furutagen.cli.optimal import load_trajectory

        guess = trajopt.guess_from_trajectory(load_trajectory(guess_file, plant, "--guess", within_u_max=False),
                                              knots, u_max)
    trajopt.check_chain_starts(plant, starts, t_final is None, guess is not None)
    check_output_dir(out_dir)
    if not quiet:
        click.echo(f"optimising ({'minimum effort, T = %g s' % t_final if t_final else 'minimum time'}) ...",
                   err=True)
    from furutagen.cli.progress import step_bar
    from furutagen.control.trajopt_starts import start_count

    # a bar over the solves: every start's coarse one, then the fine stage of the best few (at most)
    solves = 1 if t_final is not None else ((guess is not None) + start_count(plant, starts) +
                                            (trajopt.REFINE_AT_MOST if substeps > 2 else 0))
    bar = step_bar(solves, "solves", quiet, "trajopt")

    def progress(line):
        bar.line(line)
        bar.advance()

    try:
        traj = trajopt.optimise(plant, u_max, x0=x0, t_final=t_final, knots=knots, substeps=substeps,
                                arm_limit=arm_limit, starts=starts, initial_guess=guess,
                                progress=None if quiet else progress)
    finally:
        bar.close()
    within = trajopt.time_within(traj)
    data = traj.to_json()
    data["time_within_2deg"] = within
    files = {"trajectory.json": json.dumps(data, indent=2) + "\n", "input.csv": trajopt.held_input_csv(traj)}
    if c_tables:
        from furutagen.codegen.gain_schedule import render_gain_schedule
        from furutagen.control.tvlqr import design_tvlqr

        schedule = design_tvlqr(plant, traj, control_dt)
        files.update(render_gain_schedule(schedule, unit=plant.input_unit))
        data["tvlqr"] = {k: v for k, v in schedule.to_json().items() if k in ("dt", "per_interval", "samples", "K", "Q",
                                                                              "R", "K_final", "law")}
        files["trajectory.json"] = json.dumps(data, indent=2) + "\n"
    if not no_plots:
        from furutagen.output.optimal_plots import trajectory_figure
        from furutagen.output.plots import png

        files["trajectory.png"] = png(trajectory_figure(
            traj.t, traj.x, traj.u, u_max, plant.input_unit, trajopt.replay(plant, traj),
            title=f"Optimised swing-up ({plant.preset}, |u| <= {u_max:g} {plant.input_unit})"))
    paths = write_folder(out_dir, files)
    if not quiet:
        click.echo(f"IPOPT {traj.status} in {traj.iterations} iterations ({traj.solve_time_s:.2f} s): "
                   f"T = {traj.t_final:.6g} s, within 2 deg from {within:.6g} s, objective "
                   f"{traj.objective:.6g}, peak |u| {float(np.max(np.abs(traj.u))):.3g} {plant.input_unit}, "
                   f"open-loop replay max error {traj.replay_max_error:.2e}; wrote {len(paths)} files to "
                   f"{out_dir}", err=True)
    if "starts" in traj.extra:      # the spread of the multi-start, even with --quiet: the result depends on it
        click.echo(trajopt.spread_line(traj.extra["starts"]), err=True)
    if traj.arm_margin is not None and not quiet:
        click.echo(f"arm: max |theta0| {arm_limit - traj.arm_margin:.4g} rad, {traj.arm_margin:.3g} rad inside "
                   f"--arm-limit {arm_limit:g}", err=True)
    if traj.replay_ok is False:
        # "Solve_Succeeded" above is IPOPT's word for its own problem; this is the plant's
        per_interval = traj.extra.get("interval_replay_max_error")
        reason = (f"the open-loop replay misses the knots by {traj.replay_max_error:.3g} (target "
                  f"{trajopt.REPLAY_TARGET:g}")
        if per_interval is not None:
            reason += f"; each interval replayed from its own knot misses by {per_interval:.2g}"
        if per_interval is not None and per_interval <= trajopt.REPLAY_TARGET:
            reason += ("): the knots are accurate, but the trajectory is too unstable to run open loop (the "
                       "held input alone does not swing up); track it in closed loop with simulate "
                       "--controller trajectory (replay_ok false in trajectory.json)")
        elif per_interval is not None and traj.replay_max_error > 100 * per_interval:
            reason += ("): the knots carry the RK4 error of the sub-steps (more --substeps lower it) and the "
                       "trajectory's open-loop instability multiplies it; it is not usable open loop: track it "
                       "in closed loop with simulate --controller trajectory and check that run (replay_ok false "
                       "in trajectory.json)")
        else:
            reason += ("): the trajectory is not usable as it stands (more --substeps or --knots; replay_ok false "
                       "in trajectory.json)")
        if strict:
            from furutagen.core.errors import VerificationError

            raise VerificationError(reason)
        click.echo(f"warning: {reason}", err=True)
