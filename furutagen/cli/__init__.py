"""The ``furutagen`` command line: one click group, thin commands.

Commands parse options, call the library and write files. Heavy imports (sympy, CasADi,
Pinocchio, matplotlib) happen inside the command bodies, so ``furutagen --help`` is instant.
Exit codes: 0 success, 1 a verification or solver failure, 2 bad usage or invalid input.
"""
from __future__ import annotations

import functools
import json
import os
import sys

import click

from furutagen.core import __version__
from furutagen.core.errors import FurutaError

MODEL_CHOICES = ("paper", "rigid")
CONVENTION_CHOICES = ("furutagen", "quanser")


def _fail(exc: FurutaError):
    click.echo(f"Error: {exc}", err=True)
    sys.exit(exc.exit_code)


def _first_line(exc: BaseException, limit: int = 300) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def handle_errors(fn):
    """Turn every failure into one ``Error: ...`` line and the contract's exit code.

    furutagen's own errors carry their exit code (2 bad input, 1 a failure); running out of
    memory is a failure of the run (1); anything else is a bug in furutagen, reported as one
    "internal error" line with exit 1 (``FURUTAGEN_DEBUG=1`` re-raises it for the traceback).
    click's own exceptions (usage errors, ``--help``, Ctrl-C) pass through to click.
    """
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FurutaError as exc:
            _fail(exc)
        except (click.ClickException, click.Abort, click.exceptions.Exit):
            raise
        except MemoryError as exc:
            click.echo(f"Error: out of memory: {_first_line(exc) or 'an allocation failed'}",
                       err=True)
            sys.exit(1)
        except Exception as exc:
            if os.environ.get("FURUTAGEN_DEBUG"):
                raise
            click.echo(f"Error: internal error (a bug in furutagen; FURUTAGEN_DEBUG=1 shows the "
                       f"traceback): {type(exc).__name__}: {_first_line(exc)}", err=True)
            sys.exit(1)
    return wrapper


def _preset_help() -> str:
    from furutagen.model.params import PRESET_INFO  # light: no sympy, no CasADi

    return "Parameter preset: " + "; ".join(f"{n} ({p.description})" for n, p in PRESET_INFO.items()) + "."


def model_options(fn):
    """--model, --preset, --params, --set: shared by every model command (the design contract)."""
    fn = click.option("--set", "sets", multiple=True, metavar="NAME=VALUE",
                      help="Override one parameter (repeatable; applied last). Names, units and "
                           "meanings: 'furutagen presets'. Values may use pi (e.g. pi/2).")(fn)
    fn = click.option("--params", "params_file", type=click.Path(dir_okay=False),
                      help="Parameter TOML: optional base = \"PRESET\", a [parameters] table, "
                           "[arm]/[pendulum] geometry (overrides the base preset).")(fn)
    fn = click.option("--preset", default="paper", show_default=True, help=_preset_help())(fn)
    fn = click.option("--model", type=click.Choice(MODEL_CHOICES), default="paper",
                      show_default=True,
                      help="paper: eqs. (32)-(35) as published; rigid: full pendulum inertia.")(fn)
    return fn


def convention_option(fn):
    return click.option("--convention", type=click.Choice(CONVENTION_CHOICES), default="furutagen",
                        show_default=True,
                        help="Sign convention of states and matrices read and written: quanser "
                             "is alpha = -theta1 (zero upright), arm and input unchanged.")(fn)


def urdf_option(fn):
    return click.option("--urdf", "urdf_file", type=click.Path(dir_okay=False),
                        help="Take the mechanics (masses, lengths, inertias, joint damping) from this "
                             "URDF, the motor on its first joint.")(fn)


def u_max_option(fn):
    return click.option("--u-max", type=float, default=None,
                        help="Input limit in the input's unit (same as --set u_max=U).")(fn)


def with_u_max(sets, u_max):
    """The --set list with --u-max applied last."""
    return sets if u_max is None else (*sets, f"u_max={u_max!r}")


def closed_loop_options(fn):
    """--control-dt and --u-max of the closed-loop batch commands (basin, montecarlo)."""
    return click.option("--control-dt", type=float, default=None,
                        help="Controller sample time, s (default 0.002).")(u_max_option(fn))


def scale_options(fn):
    """--jobs, --scheduler and --chunk of the batch commands that can run on Dask."""
    fn = click.option("--chunk", type=int, default=None,
                      help="Runs per chunk (default: about 0.5 s of work).")(fn)
    fn = click.option("--scheduler", default=None, metavar="tcp://HOST:PORT|local[:N]",
                      help="Run the chunks on a Dask cluster (an address, or a local cluster of N "
                           "processes).")(fn)
    return click.option("--jobs", type=int, default=None, help="Threads (default: every core).")(fn)


def resolve_plant(model, preset, params_file, sets, urdf_file=None, quiet=False):
    """The model options resolved into one Plant; its warnings go to stderr.

    The plant's derivation is deferred and its CasADi graph comes from the on-disk model cache
    (`furutagen.model.modelcache`) when a previous run built it; what a cold run builds is said on
    stderr (unless ``quiet``).
    """
    from furutagen.model import modelcache
    from furutagen.model.plant import resolve

    modelcache.announce = None if quiet else (lambda message: click.echo(message, err=True))
    plant = resolve(model, preset, params_file, sets, urdf_file)
    if not quiet:
        for w in plant.warnings:
            click.echo(f"warning: {w}", err=True)
    return plant


def get_convention(name):
    from furutagen.model.conventions import get_convention as get
    return get(name)


def emit(text: str, out: str | None, quiet: bool = False):
    """Write to ``out`` through the output layer (atomic; ``-``/``/dev/stdout``: stdout), or to stdout."""
    if out is None:
        click.echo(text, nl=False)
        return
    from furutagen.core.files import write_file

    if write_file(out, text) is not None and not quiet:
        click.echo(f"wrote {out}", err=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="furutagen")
def main():
    """furutagen: the rotary inverted (Furuta) pendulum, from Euler-Lagrange to generated C.

    Conventions: q = (theta0, theta1), theta1 = 0 upright, theta1 = pi hanging;
    state x = (theta0, theta1, dtheta0, dtheta1); input u in the actuator's unit (N m
    for a torque source, V for a DC motor), tau the actuator's torque on the arm, N m.
    """


@main.command()
@model_options
@click.option("--format", "fmt", type=click.Choice(["text", "latex", "json"]), default="text",
              show_default=True, help="text: readable equations; latex; json: the contract's object.")
@click.option("--steps", is_flag=True, help="Include every intermediate step in the paper's order.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write to this file instead of stdout.")
@handle_errors
def derive(model, preset, params_file, sets, fmt, steps, out):
    """Derive the Euler-Lagrange model symbolically.

    M, C, C_seed, G, B, D, friction, motor and the paper's errata.
    """
    plant = resolve_plant(model, preset, params_file, sets)
    from furutagen.model import export
    from furutagen.model.derivation import derive as derive_model
    from furutagen.model.errata import find_errata

    deriv = derive_model(model)
    errata = find_errata()
    if fmt == "json":
        text = json.dumps(export.to_json(deriv, plant, errata, steps), indent=2) + "\n"
    elif fmt == "latex":
        text = export.to_latex(deriv, plant, errata, steps)
    else:
        text = export.to_text(deriv, plant, errata, steps)
    emit(text, out)


@main.command()
@model_options
@click.option("--out", type=click.Path(dir_okay=False),
              help="Write the URDF here (default: stdout).")
@handle_errors
def urdf(model, preset, params_file, sets, out):
    """Write the prototype's URDF.

    Links base, arm, pendulum; joints theta0, theta1.
    """
    plant = resolve_plant(model, preset, params_file, sets)
    emit(plant.urdf, out)


@main.command()
@model_options
@click.option("--urdf", "urdf_file", type=click.Path(dir_okay=False),
              help="URDF to check, with its own masses and inertias (default: the prototype's, "
                   "written for --model and the parameters).")
@click.option("--samples", default=100, show_default=True, type=int, help="Random states.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the random states (>= 0).")
@click.option("--tol", default=1e-10, show_default=True, type=float, help="Max abs error allowed.")
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text: a table; json: the contract's object.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write the report here.")
@click.option("--quiet", is_flag=True,
              help="No progress messages or warnings on stderr (errors still print).")
@handle_errors
def check(model, preset, params_file, sets, urdf_file, samples, seed, tol, fmt, out, quiet):
    """Cross-check the model against Pinocchio.

    Compares the hand derivation, the generic URDF derivation and Pinocchio (M, C, C dq, G, ddq)
    at seeded random states; exit 1 when an error exceeds --tol.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    from furutagen.analysis.crosscheck import check as run_check, format_table
    from furutagen.model.urdf import read_urdf

    text = source = None
    if urdf_file:
        text, _ = read_urdf(urdf_file)
        source = urdf_file
    result = run_check(plant, None, text, source, samples, seed, tol)
    if fmt == "json":
        emit(json.dumps(result.to_json(), indent=2) + "\n", out, quiet)
    else:
        emit(format_table(result), out, quiet)
    if not result.passed:
        click.echo("Error: check failed: " + "; ".join(result.failures), err=True)
        sys.exit(1)


def _parse_x0(text, convention=None):
    """th0,th1,dth0,dth1 (numbers or pi expressions) in ``convention`` -> furutagen's state."""
    from furutagen.core.errors import InputError
    from furutagen.model.params import parse_number
    from furutagen.sim.simulation import validate_x0

    parts = [p for p in text.replace(" ", "").split(",")]
    if len(parts) != 4 or not all(parts):
        raise InputError(f"--x0 expects four numbers th0,th1,dth0,dth1, got {text!r}")
    values = validate_x0([parse_number(p, "--x0") for p in parts])
    return tuple(convention.states_in(values).tolist()) if convention is not None else values


@main.command()
@model_options
@urdf_option
@convention_option
@click.option("--x0", default=None,
              help="Initial state th0,th1,dth0,dth1 (rad, rad/s; pi allowed, e.g. 0,pi,0,0). "
                   "Default: the preset's experiment (hanging at rest).")
@click.option("--torque", default=None, metavar="SPEC",
              help="Torque on the arm, N m (torque-source plants): zero | pulse:AMP:WIDTH | "
                   "step:AMP:T0 | sine:AMP:FREQ_HZ | csv:FILE. Default: the preset's experiment.")
@click.option("--voltage", default=None, metavar="SPEC",
              help="Motor voltage, V (plants with a DC motor, e.g. --preset qube2); same SPEC forms.")
@click.option("--t-final", default=None, type=float, help="Duration, s (default: the preset's).")
@click.option("--points", default=None, type=int,
              help="Output grid size [default: 1001]; with --controller the rows are the sample times.")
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
              help="Step budget per input segment (every engine).  [default: 10^7, "
                   "furutagen.sim.simulation.DEFAULT_MAX_STEPS]")
@click.option("--dt", default=1e-3, show_default=True, type=float,
              help="Largest step of --engine c --method rk4, s (with --controller: at most --control-dt).")
@click.option("--controller", type=click.Choice(["lqr", "swingup"]), default=None,
              help="Close the loop: LQR balance or energy swing-up (sampled, zero-order hold; the "
                   "CSV rows are then the sample times).")
@click.option("--control-dt", type=float, default=None,
              help="Controller sample time, s (default 0.002).")
@click.option("--encoder-counts", type=int, default=None,
              help="Quantise the measured angles to 2 pi / N and estimate the velocities from them.")
@u_max_option
@click.option("--no-plots", is_flag=True, help="Only trajectory.csv and the JSON files.")
@click.option("--animate", is_flag=True, help="Also write motion.gif.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def simulate(model, preset, params_file, sets, urdf_file, convention, x0, torque, voltage, t_final,
             points, engine, method, rtol, atol, accuracy, compares, out_dir, max_steps, dt, controller,
             control_dt, encoder_counts, u_max, no_plots, animate, quiet):
    """Simulate the plant and write its files.

    CSV, JSON and figures; default: the preset's experiment.
    trajectory.csv has t,theta0,theta1,dtheta0,dtheta1,u,tau,energy: u the applied input after
    saturation (N m or V), tau the actuator's torque on the arm (N m).
    """
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, urdf_file, quiet)
    conv = get_convention(convention)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_dir
    from furutagen.sim.simulation import DEFAULT_MAX_STEPS, resolve_input, simulate as run

    max_steps = DEFAULT_MAX_STEPS if max_steps is None else max_steps
    state = _parse_x0(x0, conv) if x0 is not None else None
    if controller is not None and points is not None:
        raise InputError("--points does not apply with --controller: the rows are the sample times "
                         "(set --control-dt)")
    points = 1001 if points is None else points
    if controller is None:
        if control_dt is not None or encoder_counts is not None:
            raise InputError("--control-dt and --encoder-counts need --controller lqr|swingup")
        profile = resolve_input(plant, None, torque, voltage)
    else:
        if torque is not None or voltage is not None:
            raise InputError("give --controller or an open-loop --torque/--voltage, not both")
        if compares:
            raise InputError("--compare runs open-loop inputs only, not with --controller")
        profile = None
    if accuracy is not None and (rtol is not None or atol is not None):
        raise InputError("give --accuracy or --rtol/--atol, not both")
    check_output_dir(out_dir)  # an unwritable --out fails before any work; nothing is created
    show = not quiet and sys.stderr.isatty()

    def progress(frac):
        if show:
            click.echo(f"\r  simulated {100 * frac:5.1f} %", nl=frac >= 1, err=True)

    result = run(plant, state, profile, t_final, points, engine, rtol, atol, method,
                 progress=progress, max_steps=max_steps, dt=dt, controller=controller,
                 control_dt=control_dt, encoder_counts=encoder_counts, accuracy=accuracy)
    from furutagen.output import sim_files

    others = []
    for what in compares:
        if not quiet:
            click.echo(f"comparing with {what} ...", err=True)
        others.append(outputs.comparison_run(what, result))
    files = outputs.render(result, others, plots_on=not no_plots, animate=animate, convention=conv)
    paths = outputs.write(out_dir, files)
    if not quiet:
        fs = conv.states_out(result.final_state)
        click.echo(f"{engine}: {len(result.t)} points to t = {result.t_final:g} s in "
                   f"{result.wall_time:.3f} s ({result.stats.get('steps', 0)} steps); final state "
                   f"({fs[0]:.6f}, {fs[1]:.6f}, {fs[2]:.6f}, {fs[3]:.6f})", err=True)
        if result.controller is not None:
            c = result.controller

            caught = "not caught" if c["catch_time"] is None else f"caught at {c['catch_time']:.6g} s"
            held = ("not held within 2 deg" if c["settled_time"] is None
                    else f"within 2 deg from {c['settled_time']:.6g} s")
            if c["kind"] == "lqr":      # no swing phase: nothing to catch
                caught = "balancing"
            click.echo(f"  {c['kind']}: {caught}, {held}, peak |u| {c['peak_u']:.3g} {plant.input_unit}, "
                       f"arm excursion {c['arm_excursion']:.3g} rad", err=True)
        from furutagen.sim.simulation import compare

        for o in others:
            c = compare(result, o)
            click.echo(f"  vs {c['b']}: max abs error " + ", ".join(
                f"{k} {v:.3g}" for k, v in c["max_abs_error"].items()), err=True)
        click.echo(f"wrote {len(paths)} files to {out_dir}", err=True)


def _parse_ks(values):
    """--k: integers, comma lists ("-1,0,1") or ranges ("-2..2"); repeatable."""
    from furutagen.core.errors import InputError

    if not values:
        return list(range(-2, 3))
    ks = []
    for value in values:
        for part in value.split(","):
            part = part.strip()
            try:
                if ".." in part:
                    a, b = part.split("..")
                    ks += list(range(int(a), int(b) + 1))
                else:
                    ks.append(int(part))
            except ValueError:
                raise InputError(f"--k expects integers (e.g. 1, -2..2, 0,1), got {value!r}") from None
    if not ks:
        raise InputError(f"--k {', '.join(values)!r} gives no equilibria")
    return ks


@main.command()
@model_options
@urdf_option
@convention_option
@click.option("--k", "k_values", multiple=True, metavar="K",
              help="Equilibria theta1 = k pi: integers, lists 0,1 or ranges -2..2 (default -2..2).")
@click.option("--format", "fmt", type=click.Choice(["text", "json", "latex"]), default="text",
              show_default=True, help="text: a table with A and B; json: the contract's object; latex.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@handle_errors
def linearize(model, preset, params_file, sets, urdf_file, convention, k_values, fmt, out):
    """Linearize at the equilibria theta1 = k pi.

    A, B, eigenvalues, classification, stability and controllability per equilibrium.
    """
    plant = resolve_plant(model, preset, params_file, sets, urdf_file)
    conv = get_convention(convention)
    ks = _parse_ks(k_values)
    from furutagen.analysis.linearization import format_table, linearize as run, potential_check

    eqs = run(plant, None, ks)
    if fmt == "json":
        data = {"model": plant.model, "plant": plant.describe(), "convention": conv.name,
                "parameters": plant.params.as_json(), "state": list(conv.names),
                "input": f"u ({plant.input_unit})",
                "equilibria": [e.to_json(conv) for e in eqs],
                "potential_critical_points": potential_check(plant.params, ks)}
        emit(json.dumps(data, indent=2) + "\n", out)
    elif fmt == "latex":
        from furutagen.model.export import latex_matrix

        if conv.name != "furutagen":
            from furutagen.core.errors import InputError
            raise InputError("--format latex prints the symbolic matrices in furutagen's convention only")
        parts = [f"% furutagen linearize --model {plant.model}: x = (theta0, theta1, dtheta0, dtheta1)"]
        for e in eqs:
            parts.append(rf"\[ \theta_1 = {e.k}\pi:\quad A = {latex_matrix(e.A_sym)},\quad "
                         rf"B = {latex_matrix(e.B_sym)} \]")
        emit("\n".join(parts) + "\n", out)
    else:
        emit(format_table(eqs, conv, plant), out)


@main.command()
@model_options
@click.option("--p0", default=0.0, show_default=True, type=float,
              help="Arm angular momentum of the reduced system, N m s.")
@click.option("--arm-locked", is_flag=True, help="Hold the arm still (a simple pendulum).")
@click.option("--range", "theta_range", default="-3pi,3pi", show_default=True,
              help="theta1 window LO,HI in rad (the suffix 'pi' is allowed: -3pi,3pi).")
@click.option("--t-final", default=5.0, show_default=True, type=float, help="Trajectory length, s.")
@click.option("--trajectories", default=0, show_default=True, type=click.IntRange(min=0),
              help="A further grid of about N trajectories for a dense portrait (batch, generated C).")
@click.option("--out", "out_dir", default="phase", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: potential.png, phase_plane.png, phase_cylinder.png, phase.json.")
@click.option("--quiet", is_flag=True,
              help="No progress messages or warnings on stderr (errors still print).")
@handle_errors
def phase(model, preset, params_file, sets, p0, arm_locked, theta_range, t_final, trajectories, out_dir,
          quiet):
    """Potential and phase portraits.

    The potential (the paper's Fig. 20) and phase portraits (Fig. 21) in the plane and on the
    cylinder S1 x R.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    lo, hi = _parse_range(theta_range)
    from furutagen.core.files import check_output_dir

    check_output_dir(out_dir)  # fail before the work; nothing is created
    from furutagen.output import sim_files
    from furutagen.analysis.phase import phase_portrait

    portrait = phase_portrait(plant, None, p0, arm_locked, (lo, hi), t_final=t_final,
                              points_per_second=200 if trajectories else 1000,
                              extra_trajectories=trajectories)
    paths = outputs.write(out_dir, outputs.render_phase(portrait))
    sep = portrait.separatrix_energy
    kinds = [t.kind for t in portrait.trajectories]
    if quiet:
        return
    click.echo(f"separatrix energy {sep:.6g} J; {len(kinds)} trajectories: "
               + ", ".join(f"{kinds.count(k)} {k}" for k in ("libration", "rotation", "separatrix")),
               err=True)
    click.echo(f"wrote {len(paths)} files to {out_dir}", err=True)


def _parse_range(text):
    import math

    from furutagen.core.errors import InputError

    def number(part):
        part = part.strip()
        try:
            if part.endswith("pi"):
                head = part[:-2].strip()
                return (float(head) if head not in ("", "+", "-") else float(head + "1")) * math.pi
            return float(part)
        except ValueError:
            raise InputError(f"--range expects LO,HI (e.g. -3pi,3pi), got {text!r}") from None

    parts = text.split(",")
    if len(parts) != 2:
        raise InputError(f"--range expects LO,HI (e.g. -3pi,3pi), got {text!r}")
    lo, hi = number(parts[0]), number(parts[1])
    if not hi > lo:
        raise InputError(f"--range {text!r} is empty: LO must be below HI")
    return lo, hi


@main.command()
@model_options
@click.option("--out", "out_dir", default="generated", show_default=True, type=click.Path(file_okay=False),
              help="Output folder of the C sources and build files (with --check: the folder compared).")
@click.option("--float", "single", is_flag=True, help="Single precision (for microcontrollers; no IDAS).")
@click.option("--check", is_flag=True, help="Regenerate in memory; exit 1 if DIR differs.")
@click.option("--prefix", default="furuta", show_default=True, metavar="NAME",
              help="Prefix of every C symbol, macro, header and library (NAME_fd, NAME.h, libNAME.a, "
                   "CMake target NAME), so two models link into one program.")
@click.option("--casadi", "casadi_dir", default=None, type=click.Path(file_okay=False), metavar="DIR",
              help="Also write the CasADi functions as serialised DIR/NAME.casadi files (casadi.Function.load).")
@handle_errors
def codegen(model, preset, params_file, sets, out_dir, single, check, prefix, casadi_dir):
    """Emit C code and its build files.

    Model functions, IDAS simulator, dependency-free integrators, build files.

    The parameters stay a run-time vector; the preset (with --params/--set) gives its defaults
    and the actuator (--preset qube2: the input is a motor voltage).
    """
    from furutagen import codegen as cg
    from furutagen.core.errors import InputError

    cg.check_prefix(prefix)
    plant = resolve_plant(model, preset, params_file, sets)
    if check:
        if casadi_dir is not None:
            raise InputError("--check compares the C folder; give --casadi without --check")
        cg.check(out_dir, plant, single, prefix)
        click.echo(f"{out_dir} is up to date", err=True)
        return
    from furutagen.core.files import check_output_dir, write_folder

    check_output_dir(out_dir)
    if casadi_dir is not None:
        check_output_dir(casadi_dir)
    paths = write_folder(out_dir, cg.generate(plant, single, prefix))
    click.echo(f"wrote {len(paths)} files to {out_dir}; build with: make -C {out_dir}", err=True)
    if casadi_dir is not None:
        from furutagen.interop.control import save_casadi

        saved = save_casadi(plant, casadi_dir)
        click.echo(f"wrote {len(saved)} CasADi functions to {casadi_dir} (casadi.Function.load)", err=True)


@main.command()
@model_options
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The FMU file to write (FILE.fmu).")
@click.option("--kind", type=click.Choice(["cs", "me", "both"]), default="both", show_default=True,
              help="cs: co-simulation; me: model exchange; both: one FMU with both.")
@click.option("--x0", default=None, help="Start values of the state th0,th1,dth0,dth1 (default: the preset's).")
@click.option("--method", type=click.Choice(["rk4", "dopri"]), default="rk4", show_default=True,
              help="Co-simulation integrator within each communication step (input held).")
@click.option("--dt", default=1e-3, show_default=True, type=float, help="Largest RK4 substep, s.")
@click.option("--rtol", default=1e-9, show_default=True, type=float, help="dopri relative tolerance.")
@click.option("--atol", default=1e-9, show_default=True, type=float, help="dopri absolute tolerance.")
@click.option("--identifier", default=None, help="modelIdentifier (default furuta_PRESET_MODEL).")
@handle_errors
def fmu(model, preset, params_file, sets, out, kind, x0, method, dt, rtol, atol, identifier):
    """Build an FMI 2.0 FMU from the generated C.

    Linux x86-64 binary; input u (V or N m), outputs theta0 theta1 dtheta0 dtheta1 tau energy,
    every parameter tunable, the plant's values as start values. Simulink: FMU Import block;
    OpenModelica: importFMU("FILE.fmu").
    """
    plant = resolve_plant(model, preset, params_file, sets)
    from furutagen.interop.fmu import write_fmu

    state = _parse_x0(x0) if x0 is not None else None
    write_fmu(out, plant, x0=state, kind=kind, method=method, dt=dt, rtol=rtol, atol=atol,
              identifier=identifier)
    click.echo(f"wrote {out} ({kind}, {plant.preset} {plant.model}, input in {plant.input_unit})", err=True)


@main.command()
@model_options
@click.option("--grid", "grids", multiple=True, metavar="NAME=LO:HI:N",
              help="Sweep axis over a state (theta0 theta1 dtheta0 dtheta1) or a parameter; "
                   "repeatable, the runs are the Cartesian product. Also NAME=v1,v2,...")
@convention_option
@click.option("--x0", default="0,pi,0,0", show_default=True,
              help="Base initial state (rad, rad/s; pi allowed); grid axes over states replace its entries.")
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
@handle_errors
def sweep(model, preset, params_file, sets, convention, grids, x0, torque, voltage, t_final, points,
          method, rtol, atol, dt, jobs, out, keep, scheduler, chunk, resume, quiet):
    """Simulate a grid of states or parameters.

    The runs are the Cartesian product of the --grid axes, on the generated C engine, on threads
    or a Dask cluster. --out X.npz writes one NPZ; --out X.zarr a Zarr store written chunk by
    chunk (resumable). A failed run is recorded with its reason, the sweep goes on.
    """
    import numpy as np

    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    conv = get_convention(convention)
    from furutagen.sim.batch import CHUNK_BYTES, kept_rows, parse_grid, simulate_batch
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file
    from furutagen.model.params import PARAM_NAMES, invalid_rows
    from furutagen.scale.runner import Progress, parse_scheduler
    from furutagen.sim.simulation import resolve_input

    base = conv.states_out(np.array(_parse_x0(x0, conv)))   # grid values are in the convention too
    zarr_out = str(out).endswith(".zarr")
    if resume and not zarr_out:
        raise InputError("--resume continues a .zarr store; give --out NAME.zarr")
    if not zarr_out:
        check_output_file(out)  # an impossible --out fails before the runs
    parse_scheduler(scheduler)
    axes = parse_grid(grids)
    names = list(axes)
    mesh = [m.ravel() for m in np.meshgrid(*(axes[n] for n in names), indexing="ij")]
    runs = len(mesh[0])
    states = ("theta0", "theta1", "dtheta0", "dtheta1")
    X = np.tile(base, (runs, 1))
    P = np.tile(np.array(plant.params.vector()), (runs, 1))
    for name, values in zip(names, mesh):
        if name in states:
            X[:, states.index(name)] = values
        else:
            P[:, PARAM_NAMES.index(name)] = values
    for name in names:                    # one clear message for an axis value that is not physical
        if name not in states:
            for v in axes[name]:
                plant.params.replace(**{name: float(v)})
    reasons = [r for r in invalid_rows(P, plant.actuator) if r]
    if reasons:
        raise InputError(f"the grid holds parameter sets that are not physical: {reasons[0]}")
    X = conv.states_in(X)
    profile = resolve_input(plant, None, torque, voltage)
    rows = kept_rows(keep, points)
    if chunk is None:
        chunk = int(max(1, min(runs, CHUNK_BYTES // (len(rows) * 5 * 8), max(64, runs // 256))))
    store = None
    if zarr_out:
        from furutagen.scale.store import SweepStore, inputs_hash

        chunks = [(a, min(runs, a + chunk)) for a in range(0, runs, chunk)]
        digest = inputs_hash(model=plant.model, actuator=plant.actuator, X=X, P=P, input=profile.spec,
                             t_final=t_final, points=points, method=method, rtol=rtol, atol=atol, dt=dt,
                             keep=keep, chunks=chunks, convention=conv.name)
        store = SweepStore(out, digest, runs, len(rows), chunks, resume,
                           {"state_names": list(conv.names), "param_names": list(PARAM_NAMES),
                            "method": method, "input": profile.spec, "keep": keep, "runs": runs})

    def on_chunk(j, a, b, part):
        if store is not None:
            store.write(j, a, b, {**part, "x": conv.states_out(part["x"])})

    skip = store.done_chunks() if (store is not None and resume) else ()
    progress = Progress(runs, not quiet and sys.stderr.isatty(), lambda m, nl: click.echo(m, nl=nl, err=True))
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
    if not quiet:
        note = f"; {len(failed)} runs failed (their reasons are in the output)" if failed else ""
        click.echo(f"{runs} runs ({method}) in {result.wall_time:.3f} s{note}; {what}", err=True)


@main.command()
@model_options
@click.option("--out", "out_dir", default="results", show_default=True, type=click.Path(file_okay=False),
              help="Folder for report.md and its figures.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def reproduce(model, preset, params_file, sets, out_dir, quiet):
    """Reproduce the paper into DIR/report.md.

    Every step of the paper, with its figures and tables.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    from furutagen.output.report import reproduce as run_reproduce

    def progress(msg):
        if not quiet:
            click.echo(msg, err=True)

    path = run_reproduce(out_dir, plant=plant, progress=progress)
    click.echo(f"wrote {path}")


@main.group()
def control():
    """Design controllers (LQR, swing-up).

    LQR balance about the upright and the energy swing-up that hands over to it.
    """


def _floats(text, what, n=None):
    from furutagen.core.errors import InputError
    from furutagen.model.params import parse_number

    parts = [p for p in text.split(",")]
    if n is not None and len(parts) != n:
        raise InputError(f"{what} expects {n} comma-separated numbers, got {text!r}")
    return [parse_number(p, what) for p in parts]


@control.command("lqr")
@model_options
@urdf_option
@convention_option
@click.option("--q", "q_text", default=None, metavar="D0,D1,D2,D3",
              help="Diagonal of Q on (theta0, theta1, dtheta0, dtheta1) (default per preset).")
@click.option("--r", "r_value", type=float, default=None, help="Weight R on the input (default per preset).")
@click.option("--dt", type=float, default=None,
              help="Sample time for the discrete design with zero-order hold, s (default: continuous).")
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text: the gain and its properties; json: the contract's object.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@handle_errors
def control_lqr(model, preset, params_file, sets, urdf_file, convention, q_text, r_value, dt, u_max, fmt, out):
    """LQR gain K of u = -K x about the upright: closed-loop eigenvalues and margins."""
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), urdf_file)
    conv = get_convention(convention)
    from furutagen.control.lqr import design_lqr

    q = _floats(q_text, "--q", 4) if q_text is not None else None
    design = design_lqr(plant, q, r_value, dt)
    data = {"plant": plant.describe(), "convention": conv.name, "state": list(conv.names),
            **design.to_json(conv)}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", out)
        return
    m = design.margins
    eig = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in design.continuous_equivalent)
    lines = [f"LQR about the upright ({'discrete, ZOH, dt = %g s' % dt if dt else 'continuous'}), "
             f"{plant.preset} / {plant.model}, input u in {plant.input_unit}, {conv.name} convention",
             f"Q = diag({', '.join(f'{v:g}' for v in data['Q'])}), R = {data['R']:g}",
             f"K = [{', '.join(f'{v:.6g}' for v in data['K'])}]   (u = -K x, x = ({', '.join(conv.names)}))",
             f"closed-loop eigenvalues{' (continuous equivalents)' if dt else ''}: {eig}",
             f"gain margin at the input: k in [{m['gain_margin_low']:.3g}, "
             f"{'inf' if m['gain_margin_high'] is None else format(m['gain_margin_high'], '.3g')}]; "
             f"phase margin {'inf' if m['phase_margin_deg'] is None else format(m['phase_margin_deg'], '.1f')} deg",
             f"input for a 0.2 rad tilt: {abs(design.K[1]) * 0.2:.3g} {plant.input_unit} "
             f"(limit u_max = {plant.params.u_max:g})"]
    emit("\n".join(lines) + "\n", out)


@control.command("swingup")
@model_options
@convention_option
@u_max_option
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text or json.")
@handle_errors
def control_swingup(model, preset, params_file, sets, convention, u_max, fmt):
    """Print the energy swing-up's settings (defaults per preset) and the LQR it catches with."""
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max))
    conv = get_convention(convention)
    from furutagen.control.loop import make_controller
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
    lines = [f"energy swing-up for {plant.preset} / {plant.model} (input in {plant.input_unit}):",
             f"  E = 1/2 J1 dtheta1^2 + m1 g l1 (cos theta1 - 1), J1 = {J1:.6g} kg m^2, "
             f"hanging at rest E = {-2 * mgl:.6g} J", "  " + data["law"]]
    lines += [f"  {k:<15} = {v:g}" for k, v in data["settings"].items()]
    lines.append(f"  catch LQR K = [{', '.join(f'{v:.6g}' for v in K)}] (u = -K x, x = ({', '.join(conv.names)})), "
                 f"sampled every {DEFAULT_DT:g} s")
    emit("\n".join(lines) + "\n", None)


@main.command()
@model_options
@convention_option
@click.option("--controller", type=click.Choice(["lqr", "swingup"]), default="lqr", show_default=True,
              help="The controller whose region of attraction is mapped.")
@click.option("--grid", default=51, show_default=True, type=int, help="Grid points per axis (N x N runs).")
@click.option("--theta1", "theta1_range", default="-pi,pi", show_default=True,
              help="Range LO,HI of the initial pendulum angle, rad (pi allowed).")
@click.option("--dtheta1", "dtheta1_range", default=None,
              help="Range LO,HI of the initial pendulum rate, rad/s (default +-2.5 omega_0).")
@click.option("--t-final", default=5.0, show_default=True, type=float, help="Length of each run, s.")
@closed_loop_options
@click.option("--method", type=click.Choice(["rk4", "dopri", "idas"]), default="rk4", show_default=True,
              help="Generated-C integrator of each sample interval (rk4 at 1 ms).")
@scale_options
@click.option("--out", "out_dir", default="basin", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: basin.json, basin_plane.png, basin_cylinder.png.")
@click.option("--no-plots", is_flag=True, help="Only basin.json.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def basin(model, preset, params_file, sets, convention, controller, grid, theta1_range, dtheta1_range,
          t_final, control_dt, u_max, method, jobs, scheduler, chunk, out_dir, no_plots, quiet):
    """Map a controller's region of attraction.

    On the cylinder S1 x R, from closed-loop runs on the generated C.
    """
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    conv = get_convention(convention)
    from furutagen.scale.basin import basin as run_basin
    from furutagen.control.loop import make_controller
    from furutagen.control.lqr import DEFAULT_DT
    from furutagen.core.files import check_output_dir, write_folder

    def pair(text, what):
        lo, hi = _floats(text, what, 2)
        if conv.signs[1] < 0:  # given in the convention's pendulum sign
            lo, hi = -hi, -lo
        return lo, hi

    th_range = pair(theta1_range, "--theta1")
    v_range = pair(dtheta1_range, "--dtheta1") if dtheta1_range is not None else None
    check_output_dir(out_dir)
    ctrl = make_controller(plant, controller, DEFAULT_DT if control_dt is None else control_dt)
    show = not quiet and sys.stderr.isatty()

    def progress(frac):
        if show:
            click.echo(f"\r  {100 * frac:5.1f} % of the grid", nl=frac >= 1, err=True)

    from furutagen.scale.runner import parse_scheduler

    parse_scheduler(scheduler)  # a malformed address fails before any work
    result = run_basin(plant, ctrl, grid, th_range, v_range, t_final, method, jobs=jobs, progress=progress,
                       scheduler=scheduler, chunk=chunk)
    files = {"basin.json": json.dumps(result.to_json(conv), indent=2) + "\n"}
    if not no_plots:
        from furutagen.output import control_plots as cplots
        from furutagen.output.plots import png

        files["basin_plane.png"] = png(cplots.basin_plane(result))
        files["basin_cylinder.png"] = png(cplots.basin_cylinder(result))
    paths = write_folder(out_dir, files)
    if not quiet:
        click.echo(f"{result.captured.size} runs ({method}) in {result.wall_time:.2f} s: "
                   f"{100 * result.fraction:.1f} % captured; wrote {len(paths)} files to {out_dir}", err=True)


@main.command()
@model_options
@convention_option
@click.option("--data", "data_file", required=True, type=click.Path(dir_okay=False),
              help="The log: CSV with columns t,theta0,theta1,u (velocities optional, ignored).")
@click.option("--free", "free_text", required=True, metavar="NAME,NAME,...",
              help="Parameters to fit (e.g. I1,b1,fc0); the others come from the model options.")
@click.option("--encoder-counts", type=int, default=None,
              help="Counts per revolution of the encoders: weights from their quantisation.")
@click.option("--node-every", type=click.IntRange(2, 10000), default=50, show_default=True,
              help="Samples between multiple-shooting nodes.")
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text: a table of estimates; json: the contract's object.")
@click.option("--out", type=click.Path(dir_okay=False),
              help="Write the fit as a parameter file (base + fitted values) for --params.")
@click.option("--figure", type=click.Path(dir_okay=False),
              help="Write the log against the fitted model's free simulation, with residuals (PNG).")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def identify(model, preset, params_file, sets, convention, data_file, free_text, encoder_counts,
             node_every, fmt, out, figure, quiet):
    """Fit parameters to a rig's log.

    CasADi + IPOPT, multiple shooting over the log, standard errors from the Gauss-Newton covariance; a free set
    the log cannot determine exits 1 naming the combinations it does determine.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    conv = get_convention(convention)
    from furutagen.core.files import check_output_file
    from furutagen.identify.fit import identify as fit_log, parse_free
    from furutagen.identify.log import read_log

    log = read_log(data_file, conv)
    free = parse_free(free_text, plant)
    for path in (out, figure):
        if path is not None:
            check_output_file(path)
    if not quiet:
        click.echo(f"fitting {', '.join(free)} to {log.n} samples ({log.t[-1] - log.t[0]:g} s) ...", err=True)
    fit = fit_log(plant, log, free, encoder_counts, node_every)
    data = {"plant": plant.describe(), **fit.to_json()}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", None)
    else:
        from furutagen.model.params import UNITS

        lines = [f"fit of {', '.join(free)} to {data_file} ({log.n} samples), {fit.iterations} IPOPT "
                 f"iterations, {fit.wall_time_s:.2f} s, {fit.status}"]
        for k in free:
            base = getattr(plant.params, k)
            lines.append(f"  {k:<6} = {fit.estimates[k]:.6g} ± {fit.std_errors[k]:.2g} {UNITS[k]}  "
                         f"(base {base:.6g})")
        lines.append(f"  rms residual: theta0 {fit.rms_residual['theta0']:.3g} rad, theta1 "
                     f"{fit.rms_residual['theta1']:.3g} rad")
        lines += [f"  note: {n}" for n in fit.notes]
        emit("\n".join(lines) + "\n", None)
    if out is not None:
        from furutagen.core.files import write_file
        from furutagen.model.params import to_toml

        comment = (f"fitted by furutagen identify from {data_file}: {', '.join(free)}\n"
                   + "\n".join(f"{k} = {fit.estimates[k]!r} +- {fit.std_errors[k]:.3g}" for k in free))
        write_file(out, to_toml(fit.params, plant.preset, plant.actuator, comment))
        if not quiet:
            click.echo(f"wrote {out} (use it with --params {out})", err=True)
    if figure is not None:
        from furutagen.core.files import write_file
        from furutagen.identify.fit import free_run
        from furutagen.output.identify_plots import fit_png

        write_file(figure, fit_png(*free_run(fit, log)))


@main.command()
@model_options
@click.option("--kind", type=click.Choice(["chirp", "multisine", "prbs"]), default="multisine",
              show_default=True, help="The signal's form.")
@click.option("--amplitude", type=float, required=True, help="Peak input, in the input's unit (V or N m).")
@click.option("--duration", type=float, default=8.0, show_default=True, help="Length, s.")
@click.option("--rate", type=float, default=1000.0, show_default=True, help="Sample rate, Hz.")
@click.option("--seed", type=click.IntRange(0, 2**31 - 1), default=1, show_default=True,
              help="Seed of the PRBS register.")
@click.option("--max-swing", type=float, default=0.5, show_default=True,
              help="Largest pendulum swing from hanging the experiment may cause, rad.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The signal as a t,u CSV.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def excite(model, preset, params_file, sets, kind, amplitude, duration, rate, seed, max_swing, out, quiet):
    """Write an identification input signal.

    For an identification experiment: within the plant's limits, checked by simulation to keep the pendulum near hanging; ready for
    the rig and for --voltage csv:FILE.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file, write_file
    from furutagen.identify.excite import check_near_hanging, signal

    if not (max_swing > 0):
        raise InputError(f"--max-swing must be > 0 rad, got {max_swing!r}")
    check_output_file(out)
    t, u = signal(kind, amplitude, duration, rate, seed)
    swing, _ = check_near_hanging(plant, t, u, max_swing)
    write_file(out, "t,u\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(), u.tolist())))
    if not quiet:
        click.echo(f"wrote {out}: {kind}, peak {amplitude:g} {plant.input_unit}, {duration:g} s at {rate:g} Hz; "
                   f"simulated swing {swing:.3g} rad from hanging (limit {max_swing:g})", err=True)


@main.command()
@model_options
@click.option("--controller", type=click.Choice(["lqr", "swingup"]), default="lqr", show_default=True,
              help="The controller, designed once for the nominal plant.")
@click.option("--vary", "varies", multiple=True, required=True, metavar="NAME=KIND:A:B",
              help="A plant parameter's distribution: normal:MEAN:STD, uniform:LO:HI or "
                   "lognormal:MEDIAN:SIGMA (repeatable).")
@click.option("--runs", type=int, default=1000, show_default=True, help="Number of runs.")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True,
              help="Seed of the draws.")
@click.option("--x0", default=None, help="Initial state (rad, rad/s; pi allowed). Default: 0,0.1,0,0 for "
              "lqr, hanging with a 0.05 rad offset for swingup.")
@click.option("--t-final", default=8.0, show_default=True, type=float, help="Length of each run, s.")
@closed_loop_options
@scale_options
@click.option("--out", "out_dir", default="montecarlo", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: montecarlo.json, runs.npz, montecarlo.png.")
@click.option("--no-plots", is_flag=True, help="No figure.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
def montecarlo(model, preset, params_file, sets, controller, varies, runs, seed, x0, t_final, control_dt,
               u_max, jobs, scheduler, chunk, out_dir, no_plots, quiet):
    """Robustness under parameter uncertainty.

    Closed-loop Monte Carlo: success rate with a 95 % confidence interval, catch time and peak input, on threads or Dask.
    """
    import io
    import math

    import numpy as np

    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    from furutagen.control.loop import make_controller
    from furutagen.control.lqr import DEFAULT_DT
    from furutagen.scale.montecarlo import montecarlo as run_mc, parse_vary
    from furutagen.core.files import check_output_dir, write_folder
    from furutagen.scale.runner import Progress, parse_scheduler

    vary = parse_vary(varies)
    parse_scheduler(scheduler)
    state = _parse_x0(x0) if x0 is not None else (
        (0.0, 0.1, 0.0, 0.0) if controller == "lqr" else (0.0, math.pi - 0.05, 0.0, 0.0))
    check_output_dir(out_dir)
    ctrl = make_controller(plant, controller, DEFAULT_DT if control_dt is None else control_dt)
    progress = Progress(runs, not quiet and sys.stderr.isatty(), lambda m, nl: click.echo(m, nl=nl, err=True))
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
    if not quiet:
        lo, hi = summary["ci95"]
        click.echo(f"{runs} runs in {result.wall_time:.2f} s: success {100 * summary['success_rate']:.1f} % "
                   f"(95 % CI {100 * lo:.1f}-{100 * hi:.1f} %); wrote {len(paths)} files to {out_dir}", err=True)


@main.command()
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="json: name -> parameters with value, unit, meaning and source.")
@click.option("--out", type=click.Path(dir_okay=False), help="Write here instead of stdout.")
@handle_errors
def presets(fmt, out):
    """List the presets and their parameters.

    Every parameter's value, unit, meaning and source.
    """
    from furutagen.model.params import PRESET_INFO

    data = {name: p.to_json() for name, p in PRESET_INFO.items()}
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", out)
        return
    lines = []
    for name, info in data.items():
        exp = info["default_experiment"]
        lines += [f"{name}: {info['description']}",
                  f"  actuator {info['actuator']} (input in {info['input_unit']}); default experiment: "
                  f"x0 = {exp['x0']}, input {exp['input']}, {exp['t_final']:g} s"]
        for pname, row in info["parameters"].items():
            value = "inf" if row["value"] is None else f"{row['value']:.6g}"
            lines.append(f"  {pname:<6} = {value:<12} {row['unit']:<10} {row['meaning']}  [{row['source']}]")
        lines.append("")
    emit("\n".join(lines), out)


if __name__ == "__main__":  # pragma: no cover
    main()
