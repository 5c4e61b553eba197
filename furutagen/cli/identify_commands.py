"""The commands identify and excite: parameters from a rig's logs."""
from __future__ import annotations

import json
import math

import click
import numpy as np

from furutagen.cli.common import (
    force_option,
    convention_option,
    emit,
    get_convention,
    handle_errors,
    model_options,
    resolve_plant,
)
from furutagen.cli.group import main
from furutagen.cli.common import u_max_option, with_u_max  # the limits group (tests/test_option_table.py)
from furutagen.cli.common import rig_profile_option


@main.command()
@model_options
@convention_option
@click.option("--data", "data_file", type=click.Path(dir_okay=False),
              help="The log: CSV with columns t,theta0,theta1,u (velocities optional, ignored).")
@click.option("--free", "free_text", required=True, metavar="NAME,NAME,...",
              help="Parameters to fit (e.g. I1,b1,fc0); the others come from the model options.")
@click.option("--encoder-counts", type=int, default=None,
              help="Counts per revolution of the encoders: weights from their quantisation.")
@click.option("--node-every", type=click.IntRange(2, 10000), default=50, show_default=True,
              help="Samples between multiple-shooting nodes.")
@click.option("--pendulum-zero", type=click.Choice(["upright", "hanging"]), default="upright",
              show_default=True,
              help="Where the log's pendulum angle is zero: upright (furutagen's and Quanser's "
                   "convention) or hanging (a QUBE encoder's native zero); hanging adds pi.")
@click.option("--max-time", type=float, default=300.0, show_default=True,
              help="Wall-clock bound of the solver, s (exit 1 when reached).")
@click.option("--max-iter", type=click.IntRange(1, 100000), default=200, show_default=True,
              help="Iteration cap of each solver (Gauss-Newton, then IPOPT); exit 1 with the best "
                   "iterate and a hint when reached.")
@click.option("--fit-delay/--no-fit-delay", default=True, show_default=True,
              help="Estimate an input delay of 0 to one sample with the parameters (a rig's "
                   "computation and transport delay); --no-fit-delay assumes the input acts at once.")
@click.option("--plan", is_flag=True,
              help="Do not fit: the Fisher information of the free set from the log (--data) or a "
                   "planned input (--input): rank, condition, expected standard errors, warnings.")
@click.option("--input", "input_file", type=click.Path(dir_okay=False),
              help="With --plan: a planned input (t,u CSV, as excite writes), simulated on the model.")
@click.option("--format", "fmt", type=click.Choice(["text", "json"]), default="text", show_default=True,
              help="text: a table of estimates; json: the contract's object.")
@click.option("--out", type=click.Path(dir_okay=False),
              help="Write the fit as a parameter file (base + fitted values) for --params.")
@click.option("--figure", type=click.Path(dir_okay=False),
              help="Write the log against the fitted model's free simulation, with residuals (PNG).")
@click.option("--validate", "validate_file", type=click.Path(dir_okay=False),
              help="A second log (same columns) the fitted model is run on freely: the normalised "
                   "fit of each angle, %, as MATLAB's compare (nothing is fitted to it).")
@click.option("--validate-figure", type=click.Path(dir_okay=False),
              help="With --validate: the second log against the fitted model's free run (PNG).")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@handle_errors
@rig_profile_option(renames={"counts_per_rev": "encoder_counts"}, fit_out="out")
def identify(model, preset, params_file, sets, convention, data_file, free_text, encoder_counts,
             node_every, pendulum_zero, max_time, max_iter, fit_delay, plan, input_file, fmt, out, figure,
             validate_file, validate_figure, quiet):
    """Fit parameters to a rig's log.

    Multiple shooting over the log solved by Gauss-Newton (the RK4 step and its sensitivities in
    generated C; IPOPT without a C compiler), started from the better of the base values and a
    linear least-squares guess; standard errors from a batch-means sandwich covariance (they
    allow for coloured residuals), 95 % intervals, residual tests. A free set the log cannot
    determine exits 1 naming the combinations it does determine; a fit that does not converge
    exits 1 after printing its best iterate and a hint. --validate runs the fitted model on a
    second log and scores its prediction. The log is first checked against the
    model's signs (pendulum zero, directions: exit 2 naming the option that fixes it). With
    --encoder-counts, a residual over 10x the encoder noise is a poor fit: the result is
    printed, --out is not written, exit 1. --plan analyses what the log can identify instead.
    """
    plant = resolve_plant(model, preset, params_file, sets, quiet=quiet)
    conv = get_convention(convention)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file
    from furutagen.identify.fit import NotConverged, check_time_step, parse_free
    from furutagen.identify.fit import identify as fit_log
    from furutagen.identify.log import read_log
    from furutagen.identify.sanity import check_log

    if input_file is not None and not plan:
        raise InputError("--input is a planned input for --plan; to fit, give the log with --data")
    if plan and (data_file is None) == (input_file is None):
        raise InputError("--plan needs either --data LOG (a logged experiment) or --input U.csv (a planned one)")
    if not plan and data_file is None:
        raise InputError("identify needs --data LOG.csv (or --plan --input U.csv to plan an experiment)")
    free = parse_free(free_text, plant)
    if validate_figure is not None and validate_file is None:
        raise InputError("--validate-figure draws the --validate run: give --validate LOG too")
    if plan:
        if out is not None or figure is not None or validate_file is not None:
            raise InputError("--plan writes no --out, --figure or --validate: it does not fit")
        from furutagen.identify.plan import plan as plan_log
        from furutagen.identify.plan import planned_log

        if input_file is not None:
            log = planned_log(plant, input_file, encoder_counts)
        else:
            log = read_log(data_file, conv, pendulum_zero)
        if not quiet:
            click.echo(f"planning {', '.join(free)} on {log.n} samples ({log.t[-1] - log.t[0]:g} s) ...", err=True)
        _print_plan(plan_log(plant, log, free, encoder_counts, node_every, fit_delay), fmt, plant)
        return
    log = read_log(data_file, conv, pendulum_zero)
    check_time_step(plant, log)   # before the progress line: a refused log prints one line
    check_log(plant, log, conv.name, pendulum_zero)
    if out is not None:
        check_output_file(out, suffixes=(".toml",), option="--out")        # a parameter file (--params)
    if figure is not None:
        check_output_file(figure, suffixes=(".png",), option="--figure")   # PNG bytes, whatever the name
    check_log_of = None
    if validate_file is not None:       # checked before the fit's minutes, as the fitted log is
        check_log_of = read_log(validate_file, conv, pendulum_zero)
        check_time_step(plant, check_log_of)
        check_log(plant, check_log_of, conv.name, pendulum_zero)
        if validate_figure is not None:
            check_output_file(validate_figure, suffixes=(".png",), option="--validate-figure")
    if not quiet:
        click.echo(f"fitting {', '.join(free)} to {log.n} samples ({log.t[-1] - log.t[0]:g} s) ...", err=True)
    progress = None if quiet else _progress
    try:
        fit = fit_log(plant, log, free, encoder_counts, node_every, max_iter=max_iter, max_time=max_time,
                      check_signs=False, progress=progress, fit_delay=fit_delay)
    except NotConverged as exc:
        if exc.best is not None:
            _print_best(exc.best, fmt, plant, data_file)
        raise
    data = {"plant": plant.describe(), **fit.to_json()}
    validation = None
    if check_log_of is not None:
        from furutagen.identify.validate import validate

        delay = fit.input_delay["estimate_s"] if fit.input_delay else 0.0
        validation = validate(fit.plant, check_log_of, delay)
        data["validation"] = validation.to_json(validate_file)
    if fmt == "json":
        emit(json.dumps(data, indent=2) + "\n", None)
    else:
        lines = _fit_lines(fit, plant, data_file, log)
        if validation is not None:
            f0, f1 = validation.fit_percent
            lines.append(f"  validation on {validate_file} ({validation.t.size} samples, free run, nothing "
                         f"fitted to it): fit theta0 {f0:.1f} %, theta1 {f1:.1f} % "
                         f"(rms {validation.rms[0]:.3g}, {validation.rms[1]:.3g} rad)")
        emit("\n".join(lines) + "\n", None)
    if fit.poor and out is not None and not quiet:
        click.echo(f"not writing {out}: a poor fit is no parameter file", err=True)
    # both outputs are made first and then replaced together: a signal while the figure is drawn
    # leaves the previous parameter file and figure as they were, never one new and one old
    outputs = []
    if out is not None and not fit.poor:
        from furutagen.model.params import to_toml

        comment = (f"fitted by furutagen identify from {data_file}: {', '.join(free)}\n"
                   + "\n".join(f"{k} = {fit.estimates[k]!r} +- {fit.std_errors[k]:.3g}" for k in free))
        outputs.append((out, to_toml(fit.params, plant.preset, plant.actuator, comment)))
    if figure is not None:
        from furutagen.identify.fit import free_run
        from furutagen.identify.validate import held_input
        from furutagen.output.identify_plots import fit_png

        t, th_log, th_sim = free_run(fit, log)
        # shown as the user logged them: in their convention, the input held from each sample
        def out_conv(theta):
            return conv.states_out(np.column_stack([theta, np.zeros_like(theta)]))[:, :2]

        held_u = held_input(log, t)
        names = (f"arm {conv.names[0]}", f"pendulum {conv.names[1]}")
        outputs.append((figure, fit_png(t, out_conv(th_log), out_conv(th_sim), u=held_u, unit=plant.input_unit,
                                        names=names, convention=conv.name,
                                        sigma=fit.sigma if encoder_counts else None,
                                        title=f"Log and fitted model ({plant.preset} preset, {plant.model} model)")))
    if validate_figure is not None:
        from furutagen.identify.validate import held_input
        from furutagen.output.identify_plots import fit_png

        held_v = held_input(check_log_of, validation.t)
        outputs.append((validate_figure, fit_png(
            validation.t, validation.theta_log, validation.theta_sim, u=held_v, unit=plant.input_unit,
            title=f"Validation log {validation.fit_percent[0]:.1f} % / {validation.fit_percent[1]:.1f} % "
                  f"and the fitted model's free run")))
    if outputs:
        from furutagen.core.files import write_file
        from furutagen.core.signals import signals_deferred

        with signals_deferred():
            for path, content in outputs:
                write_file(path, content)
    if out is not None and not fit.poor and not quiet:
        click.echo(f"wrote {out} (use it with --params {out})", err=True)
    if fit.poor:
        from furutagen.core.errors import SolverError

        raise SolverError(fit.poor_fit_message() + (f"; {out} not written" if out is not None else ""))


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
@click.option("--design", type=click.Choice(["none", "d-optimal", "minimax"]), default="none", show_default=True,
              help="A multisine whose line powers maximise, for --free, the Fisher information's "
                   "determinant (d-optimal) or the smallest gain in any parameter's expected standard "
                   "error over the default multisine (minimax: no parameter is traded for another), "
                   "within --amplitude and --max-swing (--evaluations plan evaluations, 60: seconds).")
@click.option("--free", "free_text", metavar="NAME,NAME,...",
              help="With --design: the parameters the experiment is designed for.")
@click.option("--encoder-counts", type=int, default=None,
              help="With --design: counts per revolution, for the expected standard errors (default 2048).")
@click.option("--max-arm", type=float, default=None,
              help="With --design: the largest arm travel (max - min of theta0) the design may cause, rad "
                   "(default: no limit; the signal is scaled down to keep it).")
@click.option("--design-range", "design_ranges", multiple=True, metavar="NAME=LOW:HIGH",
              help="With --design: judge the design also on the plants at the corners of this range "
                   "(repeatable, up to 3 parameters; the worst plant counts): for a parameter whose base "
                   "value says little, such as a Coulomb friction of 0, e.g. fc0=1e-4:6e-4.")
@click.option("--evaluations", type=click.IntRange(7, 1000), default=None,
              help="With --design: evaluations of the Fisher information the search may make (default 60; "
                   "fewer are quicker and may find less).")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The signal as a t,u CSV.")
@click.option("--quiet", is_flag=True, help="No progress messages.")
@u_max_option
@force_option
@handle_errors
@rig_profile_option
def excite(model, preset, params_file, sets, kind, amplitude, duration, rate, seed, max_swing, design,
           free_text, encoder_counts, max_arm, design_ranges, evaluations, out, quiet, u_max, force):
    """Write an identification input signal.

    For an identification experiment: within the plant's limits, checked by simulation to keep the pendulum near hanging; ready for
    the rig and for --voltage csv:FILE.
    """
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), quiet=quiet)
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file, write_file
    from furutagen.identify.excite import check_amplitude, check_near_hanging, signal

    if not (max_swing > 0):
        raise InputError(f"--max-swing must be > 0 rad, got {max_swing!r}")
    check_output_file(out)
    from furutagen.sim import budget

    if math.isfinite(duration * rate):    # their ranges are checked by signal()
        n = int(round(duration * rate)) + 1
        budget.check_work(f"excite --duration {duration:g} --rate {rate:g} ({n} samples, each simulated)", n,
                          budget.EXCITE_SAMPLES, "samples", "--rate or --duration", force)
    if design == "none" and (free_text is not None or encoder_counts is not None or max_arm is not None
                             or evaluations is not None or design_ranges):
        raise InputError("--free, --encoder-counts, --max-arm, --design-range and --evaluations shape what "
                         "--design designs: give --design d-optimal or minimax")
    if max_arm is not None and not (max_arm > 0 and math.isfinite(max_arm)):
        raise InputError(f"--max-arm must be a finite angle > 0 rad, got {max_arm!r}")
    from furutagen.identify.fit import check_encoder_counts

    check_encoder_counts(encoder_counts)
    if design != "none":
        if kind != "multisine":
            raise InputError(f"--design {design} designs a multisine; --kind {kind} is not designed")
        if free_text is None:
            raise InputError(f"--design {design} needs --free NAME,...: the parameters to design for")
        from furutagen.identify.design import EVALUATIONS, designed_multisine, parse_ranges
        from furutagen.identify.fit import parse_free

        free = parse_free(free_text, plant)
        ranges = parse_ranges(design_ranges, plant)
        signal(kind, amplitude, duration, rate, seed)         # its ranges, before the design's work
        check_amplitude(plant, amplitude)                     # before the design's minute
        progress = None if quiet else (lambda line: click.echo(line, err=True))
        with budget.forcing(force):
            made = designed_multisine(plant, free, amplitude, duration, rate, max_swing,
                                      math.inf if max_arm is None else max_arm, encoder_counts, progress,
                                      EVALUATIONS if evaluations is None else evaluations, criterion=design,
                                      ranges=ranges)
        t, u = made.t, made.u
    else:
        t, u = signal(kind, amplitude, duration, rate, seed)
    with budget.forcing(force):          # its swing check simulates every sample
        swing, _ = check_near_hanging(plant, t, u, max_swing)
    write_file(out, "t,u\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(), u.tolist())))
    if design != "none":
        click.echo("\n".join(_design_lines(made, free, plant)))
    if not quiet:
        click.echo(f"wrote {out}: {kind}, peak {amplitude:g} {plant.input_unit}, {duration:g} s at {rate:g} Hz; "
                   f"simulated swing {swing:.3g} rad from hanging (limit {max_swing:g})", err=True)


def _design_lines(made, free, plant) -> list[str]:
    """The report of a designed excitation: its spectrum, its D-efficiency and expected errors."""
    from furutagen.model.params import UNITS

    order = np.argsort(made.powers)[::-1][:5]                    # the five strongest lines
    lines = [f"{made.criterion} multisine for {', '.join(free)}: {len(made.frequencies)} lines "
             f"({made.frequencies[0]:.1f} to {made.frequencies[-1]:.1f} Hz), the strongest "
             + ", ".join(f"{made.frequencies[i]:.1f} Hz ({100 * made.powers[i]:.0f} %)" for i in order)
             + f"; peak {np.max(np.abs(made.u)):.3g} {plant.input_unit}, swing {made.swing:.3g} rad, "
             f"arm travel {made.arm_range:.3g} rad",
             f"  D-efficiency {made.d_efficiency:.3g} against the default multisine at the same peak, length and "
             f"limits (its arm travel {made.default_arm_range:.3g} rad"
             + (f", scaled by {made.default_scale:.3g} into the limits" if made.default_scale < 1 else "")
             + f"); {made.evaluations} evaluations of the Fisher information",
             "  expected standard errors under white encoder noise (identify --plan's), designed vs default:"]
    for k in free:
        a, b = made.design_se[k], made.default_se[k]
        lines.append(f"    {k:<6} {a:.3g} vs {b:.3g} {UNITS[k]} ({a / b:.2f}x)" if b else f"    {k:<6} {a:.3g} vs {b:.3g}")
    if len(made.scenarios) > 1:
        lines.append(f"  judged on {len(made.scenarios)} plants (the model and the --design-range corners); "
                     "the largest designed / default ratio of each expected error over them:")
        for k in free:
            worst = max(made.scenarios, key=lambda sc: sc["se_ratio"][k])
            at = ", ".join(f"{n} = {v:.3g}" for n, v in worst["values"].items())
            lines.append(f"    {k:<6} {worst['se_ratio'][k]:.2f}x (at {at})")
    return lines


def _progress(it, cost, step) -> None:
    """One line per Gauss-Newton step on stderr (iteration 0: the fit went to IPOPT)."""
    if it == 0:
        click.echo("  solving by IPOPT ...", err=True)
    else:
        click.echo(f"  iteration {it:3d}: cost {cost:.6g}, largest parameter step {step:.2g} (relative)", err=True)


def _fit_lines(fit, plant, data_file, log) -> list[str]:
    """The text report of a fit: estimates with intervals, correlations, residual tests, verdict."""
    from furutagen.model.params import UNITS

    free = fit.free
    lines = [f"fit of {', '.join(free)} to {data_file} ({log.n} samples), {fit.iterations} {fit.solver} "
             f"iterations, {fit.wall_time_s:.2f} s, {fit.status}"]
    for k in free:
        lo, hi = fit.intervals[k]
        lines.append(f"  {k:<6} = {fit.estimates[k]:.6g} ± {fit.std_errors[k]:.2g} {UNITS[k]}  "
                     f"95 % [{lo:.6g}, {hi:.6g}]  (base {getattr(plant.params, k):.6g})")
    u = fit.uncertainty
    lines.append(f"  standard errors: {u['method']} over {u['blocks']} blocks of the log (intervals: t with "
                 f"{u['t_dof']} dof); ratio to the white-noise ones: " + ", ".join(
                     f"{k} {u['inflation'][k]:.3g}" if u["inflation"][k] else f"{k} -" for k in free))
    d = fit.input_delay
    if d is not None:
        lines.append(f"  input delay: {1e3 * d['estimate_s']:.4g} ± {1e3 * d['std_error_s']:.2g} ms, 95 % "
                     f"[{1e3 * d['interval_95_s'][0]:.4g}, {1e3 * d['interval_95_s'][1]:.4g}] ms"
                     + (" (at a bound: 0 or one sample)" if d["at_bound"] else "")
                     + " (estimated with the parameters; --no-fit-delay assumes none)")
    if len(free) > 1:
        lines.append("  correlation:" + "".join(f" {k:>7}" for k in free))
        for k, row in zip(free, fit.correlation):
            lines.append(f"    {k:<10}" + "".join(f" {v:+7.3f}" for v in row))
    lines.append(f"  rms residual: theta0 {fit.rms_residual['theta0']:.3g} rad, theta1 "
                 f"{fit.rms_residual['theta1']:.3g} rad")
    rt = fit.residual_tests
    for angle in ("theta0", "theta1"):
        w, x = rt["whiteness"][angle], rt["input"][angle]
        lines.append(f"  residual test {angle}: whiteness {'pass' if w['pass'] else 'FAIL'} (Ljung-Box Q "
                     f"{w['ljung_box_q']:.3g}, limit {w['limit']:.3g}, {rt['lags']} lags); independence of the input "
                     f"{'pass' if x['pass'] else 'FAIL'} (largest cross-correlation {x['max_abs_z']:.3g} sd, "
                     f"limit {x['limit']:.3g})")
    lines += [f"  note: {n}" for n in fit.notes]
    q = fit.quality
    if q is not None:
        why = {"good": "residuals at the encoder noise and white",
               "coloured residuals": "residuals at the encoder noise but not white or not independent of the "
                                     "input: the standard errors allow for it",
               "model error": f"residuals above {q['good_limit']:g}x the encoder noise: the model or the fixed "
                              "parameters miss part of the motion; the standard errors allow for it",
               "POOR": "the estimates mean little"}[q["verdict"]]
        lines.append(f"  fit quality: rms residual / encoder noise = {q['ratio']:.3g} (variance ratio "
                     f"{q['variance_ratio']:.3g}; poor above {q['limit']:g}): {q['verdict']} — {why}")
    return lines


def _print_best(best, fmt, plant, data_file) -> None:
    """The best iterate of a fit that did not converge (stdout), before the one-line error."""
    if fmt == "json":
        emit(json.dumps({"plant": plant.describe(), **best}, indent=2) + "\n", None)
        return
    from furutagen.model.params import UNITS

    lines = [f"best iterate of {', '.join(best['free'])} on {data_file} (NOT converged: {best['solver']} "
             f"{best['status']} after {best['iterations']} iterations)"]
    lines += [f"  {k:<6} = {v:.6g} {UNITS[k]}" for k, v in best["estimates"].items()]
    lines.append(f"  rms residual: theta0 {best['rms_residual']['theta0']:.3g} rad, theta1 "
                 f"{best['rms_residual']['theta1']:.3g} rad")
    if best.get("hint"):
        lines.append(f"  {best['hint']}")
    emit("\n".join(lines) + "\n", None)


def _print_plan(result, fmt, plant) -> None:
    if fmt == "json":
        emit(json.dumps({"plant": plant.describe(), **result}, indent=2) + "\n", None)
        return
    from furutagen.model.params import UNITS

    free = result["free"]
    lines = [f"identifiability of {', '.join(free)} from {result['samples']} samples (white encoder noise "
             f"{result['sigma_rad']:.3g} rad, {result['encoder_counts']} counts): Fisher rank {result['rank']} of "
             f"{len(free)}, condition {result['condition']:.3g}"]
    for k in free:
        rel = result["expected_relative_std_errors"][k]
        lines.append(f"  {k:<6} expected standard error {result['expected_std_errors'][k]:.2g} {UNITS[k]}"
                     + (f" ({100 * rel:.2g} %)" if rel is not None else "")
                     + ("" if result["identifiable"][k] else "  NOT identifiable"))
    weakest = result["directions"][0]
    lines.append("  weakest direction (relative changes): " + ", ".join(f"{v:+.2f} {k}" for k, v in weakest.items()))
    lines.append("  (a floor: the fit's standard errors allow for coloured residuals and come out larger"
                 + ("; the input delay is estimated alongside, as in the fit)" if result["input_delay_nuisance"] else ")"))
    lines += [f"  warning: {w}" for w in result["warnings"]]
    emit("\n".join(lines) + "\n", None)
