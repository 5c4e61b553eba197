"""The commands run and rig: the designed controller on a device, and a virtual rig to test it on."""
from __future__ import annotations

import math
import sys

import click

from furutagen.cli.common import (
    control_dt_help,
    convention_option,
    get_convention,
    handle_errors,
    model_options,
    parse_x0,
    resolve_plant,
    rig_profile_option,
    with_u_max,
)
from furutagen.cli.group import main
from furutagen.cli.optimal import optimal_options
from furutagen.sim.control_defaults import (BALANCE_ONLY, BALANCE_TILT, DEFAULT_CONTROL_DT, DEFAULT_PROCESS_NOISE,
                                            HANGING, balance_start)

#: Exit code of a run ended by SIGINT (output zeroed, log complete); SIGTERM's is 143.
EXIT_INTERRUPTED = 130
#: --kick auto: this fraction of the swing-up's input limit for 0.05 s (qube2: 1 V)
AUTO_KICK = 0.2


def encoder_options(fn):
    """--counts-per-rev, --encoder-sign, --zero: the encoder map (shared by run and rig)."""
    fn = click.option("--zero", type=click.Choice(["hanging", "upright"]), default="hanging", show_default=True,
                      help="Where the pendulum was when its encoder read 0 counts (a QUBE: hanging).")(fn)
    fn = click.option("--encoder-sign", default=None, metavar="S0,S1",
                      help="+1 or -1 per encoder: +1 when its counts grow with the angle of --convention. "
                           "Default: a QUBE's (counter-clockwise positive: quanser 1,1 = furutagen 1,-1).")(fn)
    return click.option("--counts-per-rev", default=None, metavar="N|N0,N1",
                        help="Encoder counts per revolution (default 2048: a QUBE's 512 lines in quadrature; "
                             "serial devices report theirs).")(fn)


#: The controllers `run` takes: simulate's, built by the same code (all but its pole placement,
#: which is --gain's business here).
RUN_CONTROLLERS = ("lqr", "lqg", "swingup", "nmpc", "trajectory")


def sim_options(prefix: str):
    """The simulated plant's options (``--sim-*`` on run, plain on rig)."""
    def deco(fn):
        fn = click.option(f"--{prefix}seed", "sim_seed", type=click.IntRange(0, 2**31 - 1), default=1,
                          show_default=True, help="Seed of the count noise.")(fn)
        fn = click.option(f"--{prefix}noise", "sim_noise", type=float, default=0.0, show_default=True,
                          help="Std of Gaussian noise added to the counts, counts.")(fn)
        fn = click.option(f"--{prefix}latency", "sim_latency", type=float, default=0.0, show_default=True,
                          help="Input latency: a written output acts this much later, s.")(fn)
        fn = click.option(f"--{prefix}delay", "sim_delay", type=float, default=0.0, show_default=True,
                          help="Measurement delay: a reading shows the plant this long ago, s.")(fn)
        fn = click.option(f"--{prefix}x0", "sim_x0", default=None,
                          help="The simulated plant's initial state th0,th1,dth0,dth1 in --convention "
                               f"(default hanging at rest; {BALANCE_TILT:g} rad from upright for run "
                               f"--controller {'|'.join(c for c in BALANCE_ONLY if c in RUN_CONTROLLERS)}).")(fn)
        return fn
    return deco


def _sim_options(plant, conv, mapping, x0_text, delay, latency, noise, seed, speed, option_prefix="--sim-",
                 default_x0=HANGING):
    """``option_prefix``: how the command spells the options in its messages (run's --sim-x0,
    rig's --x0); ``default_x0`` (furutagen's convention) without one."""
    from furutagen.rig.devices import SimOptions

    x0 = parse_x0(x0_text, conv, what=f"{option_prefix}x0") if x0_text is not None else default_x0
    return SimOptions(x0=tuple(x0), counts_per_rev=tuple(mapping.counts_per_rev), signs=tuple(mapping.signs),
                      zeros=tuple(mapping.zeros), delay=delay, latency=latency, noise=noise, seed=seed,
                      speed=speed, option_prefix=option_prefix)


def check_output_limit(u_max) -> None:
    """A typed --u-max of run or rig bounds what a motor is given: finite and > 0 (inf would lift
    the clamp). Checked before the plant, so the message names the option typed."""
    from furutagen.core.errors import InputError

    if u_max is not None and not (math.isfinite(u_max) and u_max > 0):
        raise InputError(f"--u-max must be a finite positive number (the input's unit: V for a DC motor, "
                         f"N m for a torque source), got {u_max!r}")


def _speed(text, device_kind):
    from furutagen.core.errors import InputError

    if text is None:
        return None if device_kind == "sim" else 1.0
    if text == "max":
        if device_kind not in ("sim", "serial"):
            raise InputError("--speed max (as fast as possible) is for --device sim and a lockstep virtual rig "
                             "(serial); a real device runs in real time")
        return None
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"--speed must be a number in (0, 1000] or max, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 1000):
        raise InputError(f"--speed must be a number in (0, 1000] or max, got {text!r}")
    return value


def _mapping(conv, counts_text, sign_text, zero):
    from furutagen.rig.mapping import EncoderMap, parse_counts, signs_from_convention

    return EncoderMap(parse_counts(counts_text), signs_from_convention(sign_text, conv), zero)


def _read_input(path):
    """The --input t,u CSV, read and checked as --voltage csv:FILE is (`furutagen.sim.torque.read_samples`)."""
    from furutagen.core.errors import InputError
    from furutagen.rig.loop import HeldInput
    from furutagen.sim.torque import read_samples

    t, u = read_samples(path, "--input")   # a regular file, at most 64 MiB, every row checked
    if len(t) < 2:
        raise InputError(f"--input {path!r} holds fewer than two samples")
    return HeldInput(t, u, str(path))


def _parse_kick(text, ctrl, u_max):
    from furutagen.core.errors import InputError
    from furutagen.rig.loop import Kick

    if text == "none" or (text == "auto" and getattr(ctrl, "kind", None) != "swingup"):
        return None
    if text == "auto":
        # the energy swing-up has nothing to pump from hanging at rest: a short pulse starts it
        return Kick(min(AUTO_KICK * ctrl.settings.swing_limit, u_max), 0.05)
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--kick expects U:SECONDS, auto or none, got {text!r}") from None
    if not (math.isfinite(a) and abs(a) <= u_max and math.isfinite(b) and 0 < b <= 10):
        raise InputError(f"--kick U:SECONDS needs |U| <= u_max ({u_max:g}) and 0 < SECONDS <= 10, got {text!r}")
    return Kick(a, b)


def _gain(text):
    from furutagen.core.errors import InputError

    try:
        K = [float(v) for v in text.split(",")]
    except ValueError:
        K = []
    if len(K) != 4 or not all(math.isfinite(k) for k in K):
        raise InputError(f"--gain expects four numbers K0,K1,K2,K3 (u = -K x), got {text!r}")
    return K


@main.command()
@model_options
@convention_option
@click.option("--device", "device_spec", default="sim", show_default=True,
              metavar="sim|serial:PATH[:BAUD]|quanser[:BOARD]",
              help="sim: the generated C plant; serial: a board (or furutagen rig --pty) speaking the "
                   "protocol of docs/rig.md; quanser: a QUBE through Quanser's HIL API.")
@click.option("--controller", type=click.Choice(RUN_CONTROLLERS), default=None,
              help="The controller (designed on the model options' plant), as simulate builds it: LQR "
                   "balance, LQG (the LQR with the Kalman filter), energy swing-up, NMPC (--nmpc-solver), "
                   "tracking of --trajectory (TVLQR, then LQR); or --input.")
@optimal_options
@click.option("--nmpc-solver", type=click.Choice(["c", "python"]), default=None,
              help="With --controller nmpc: the generated C (compiled once, cached; on a real-time device "
                   "a solve later than half the period applies the input the previous solve planned) or "
                   "CasADi in Python (not bounded in time: a virtual clock only).  [default: c]")
@click.option("--gain", default=None, metavar="K0,K1,K2,K3",
              help="With --controller lqr (or lqg): this gain instead of the designed one (in --convention).")
@click.option("--swingup", "swingup_sets", multiple=True, metavar="NAME=VALUE",
              help="With --controller swingup: a swing-up setting (repeatable; also a [swingup] table in "
                   "--params), as simulate's; arm_limit=RAD bounds the pump's arm travel (docs/optimal-control.md).")
@click.option("--input", "input_file", default=None, type=click.Path(dir_okay=False),
              help="Play this t,u CSV open loop (furutagen excite's output) instead of a controller.")
@click.option("--process-noise", type=float, default=None,
              help="kalman/ekf: std of the white acceleration disturbance, rad/s^2 "
                   f"(default {DEFAULT_PROCESS_NOISE:g}).")
@click.option("--estimator", type=click.Choice(["diff", "kalman", "ekf"]), default=None,
              help="diff: filtered backward difference of the measured angles (50 Hz); kalman: the "
                   "steady-state filter at the upright; ekf: the extended filter (swing-up range). "
                   "[default: kalman with --controller lqg, else diff]")
@click.option("--control-dt", type=float, default=None, help=control_dt_help(optimal=True))
@click.option("--duration", type=float, default=None,
              help="Length, s (default 8; with --input the signal's length).")
@click.option("--u-max", type=float, default=None,
              help="Output limit in the input's unit (default the plant's u_max); also the sim's.")
@click.option("--arm-limit", type=float, default=2 * math.pi, show_default=True,
              help="Trip when |theta0| exceeds this, rad.")
@click.option("--rate-limit", type=float, default=100.0, show_default=True,
              help="Trip when an estimated rate exceeds this, rad/s.")
@click.option("--miss-limit", type=int, default=10, show_default=True, metavar="N",
              help="Trip when more than N of any 100 consecutive deadlines are missed (a real-time run "
                   "whose loop cannot keep --control-dt); 100 never trips.")
@click.option("--kick", default="auto", show_default=True, metavar="U:SECONDS|auto|none",
              help="Open-loop pulse before the controller; auto: a fifth of the swing-up's input limit "
                   "(qube2: 1 V) for 0.05 s with swingup, none otherwise.")
@click.option("--home/--no-home", default=False,
              help="Home first: wait for the pendulum to rest hanging (output 0), then re-zero: the pendulum "
                   "hanging, the arm by whole turns to its nearest multiple of 2 pi (docs/rig.md).")
@click.option("--home-timeout", type=float, default=30.0, show_default=True,
              help="--home: how long to wait for rest before refusing, s.")
@encoder_options
@sim_options("sim-")
@click.option("--sim-set", "sim_sets", multiple=True, metavar="NAME=VALUE",
              help="--device sim: a parameter of the simulated plant that differs from the design's.")
@click.option("--speed", default=None, metavar="S|max",
              help="Clock: max = as fast as possible (sim, the default there; serial: a furutagen rig "
                   "--lockstep); S = real time x S (serial: the virtual rig's --speed). Default 1 for devices.")
@click.option("--reply-timeout", type=float, default=0.05, show_default=True,
              help="serial: link watchdog on the host, s of device time without a reply.")
@click.option("--out", "out_dir", default="run", show_default=True, type=click.Path(file_okay=False),
              help="Output folder: log.csv, summary.json, figures.")
@click.option("--no-plots", is_flag=True, help="Only log.csv and summary.json.")
@click.option("--live", "live_port", type=click.IntRange(0, 65535), is_flag=False, flag_value=0, default=None,
              metavar="[PORT]",
              help="Serve a live scope of the run (theta0, theta1 and u scrolling, the pendulum drawn) on "
                   "http://127.0.0.1:PORT/ while it lasts, 127.0.0.1 only; --live alone picks a free port "
                   "(the URL is printed).")
@click.option("--quiet", is_flag=True, help="No progress messages and no live status line.")
@handle_errors
@rig_profile_option
def run(model, preset, params_file, sets, convention, device_spec, controller, trajectory_file, nmpc_horizon,
        nmpc_max_iter, nmpc_solver, gain, swingup_sets, input_file, process_noise,
        estimator,
        control_dt, duration, u_max, arm_limit, rate_limit, miss_limit, kick, home, home_timeout, counts_per_rev, encoder_sign,
        zero,
        sim_x0, sim_delay, sim_latency, sim_noise, sim_seed, sim_sets, speed, reply_timeout, out_dir,
        no_plots, live_port, quiet):
    """Run a controller on a device and log it.

    Or play an --input signal (furutagen excite's) open loop.

    Deadline-driven loop: counts -> angles (--convention, --zero, --encoder-sign) -> estimator ->
    controller -> saturation -> output. Any breach of --arm-limit, --rate-limit or the link zeroes
    the output and exits 1; SIGINT/SIGTERM zero it and exit 130/143; the log is kept either way
    (written as the run goes, its last row the zero sent at the end). log.csv is what identify
    reads (t,theta0,theta1,u and more columns).
    """
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_dir
    from furutagen.rig.devices import parse_device

    conv = get_convention(convention)
    check_output_limit(u_max)
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), quiet=quiet)
    kind, dev_args = parse_device(device_spec)
    if (controller is None) == (input_file is None):
        raise InputError(f"give --controller {'|'.join(RUN_CONTROLLERS)} or --input FILE (one of them)")
    from furutagen.cli.optimal import OPTIMAL_KINDS, check_optimal_options

    check_optimal_options(controller, trajectory_file, nmpc_horizon, nmpc_max_iter,
                          designed=controller in OPTIMAL_KINDS and bool(gain is not None or swingup_sets))
    if nmpc_solver is not None and controller != "nmpc":
        raise InputError("--nmpc-solver applies to --controller nmpc")
    nmpc_solver = nmpc_solver or "c"
    if gain is not None and controller not in ("lqr", "lqg"):
        raise InputError("--gain applies to --controller lqr (or lqg)")
    if swingup_sets and controller != "swingup":
        raise InputError("--swingup applies to --controller swingup")
    if control_dt is None:
        from furutagen.sim.control_defaults import NMPC_CONTROL_DT

        control_dt = NMPC_CONTROL_DT if controller == "nmpc" else DEFAULT_CONTROL_DT
    if estimator is None:
        estimator = "kalman" if controller == "lqg" else "diff"
    if controller == "lqg" and estimator != "kalman":
        raise InputError(f"--controller lqg is the LQR with the Kalman filter: for the LQR with the {estimator} "
                         f"estimator give --controller lqr --estimator {estimator}")
    if not (math.isfinite(control_dt) and 1e-5 <= control_dt <= 1.0):
        raise InputError(f"--control-dt must lie in [1e-5, 1] s, got {control_dt!r}")
    if not (math.isfinite(reply_timeout) and 0 < reply_timeout <= 10):
        raise InputError(f"--reply-timeout must lie in (0, 10] s, got {reply_timeout!r}")
    if kind != "sim" and (sim_sets or sim_x0 or sim_delay or sim_latency or sim_noise):
        raise InputError("the --sim-* options apply to --device sim")
    signal = _read_input(input_file) if input_file is not None else None
    if signal is not None and not quiet:
        _note_finer_input(signal, control_dt)
    if duration is None:
        duration = signal.duration if signal is not None else 8.0
    if not (math.isfinite(duration) and control_dt <= duration <= 86400):
        raise InputError(f"--duration must lie in [--control-dt, 86400] s, got {duration!r}")
    clock_speed = _speed(speed, kind)
    mapping = _mapping(conv, counts_per_rev, encoder_sign, zero)
    u_limit = plant.params.u_max
    if signal is not None and float(max(abs(signal.u))) > u_limit:
        raise InputError(f"--input peaks at {float(max(abs(signal.u))):g} {plant.input_unit}, beyond u_max "
                         f"{u_limit:g}: it would be clipped")
    from furutagen.rig.loop import Envelope

    envelope = Envelope(arm_limit, rate_limit, u_limit, miss_limit)
    if kick not in ("auto", "none") and controller is None:
        raise InputError("--kick applies with --controller")
    if kick not in ("auto", "none") and controller == "trajectory":
        raise InputError("--kick does not go with --controller trajectory: its schedule starts at t = 0 from "
                         "the trajectory's first state, and a pulse first would put the pendulum off it")
    if controller == "nmpc" and nmpc_solver == "python" and clock_speed is not None:
        raise InputError("the Python (CasADi) NMPC's solve is not bounded in time (measured at the default "
                         "horizon on a 2-core machine: median 7-11 ms, p99 12 ms, over its 10 ms period): on a real-time "
                         "device use --nmpc-solver c (the generated C, with a deadline fallback), or "
                         "--speed max on --device sim or a lockstep virtual rig")
    check_output_dir(out_dir)

    ctrl = None
    if controller is not None:
        from furutagen.control.controllers import LQRController, make_controller

        if controller in OPTIMAL_KINDS:     # simulate's construction, the C NMPC with its deadline on a clock
            from furutagen.cli.optimal import build_optimal_controller
            from furutagen.sim.control_defaults import NMPC_DEADLINE_FRACTION

            deadline = NMPC_DEADLINE_FRACTION * control_dt if clock_speed is not None else 0.0
            ctrl = build_optimal_controller(plant, controller, "c" if nmpc_solver == "c" else "python",
                                            control_dt, trajectory_file, nmpc_horizon, nmpc_max_iter, quiet,
                                            deadline_s=deadline)
            if ctrl.dt != control_dt and not quiet:    # the TVLQR's sample divides the knot interval
                click.echo(f"--controller {controller} samples at {ctrl.dt:g} s (the period of its design)",
                           err=True)
            control_dt = ctrl.dt
        else:
            settings = None
            if controller == "swingup":
                from furutagen.cli.common import swingup_settings

                settings = swingup_settings(plant, params_file, swingup_sets)
            ctrl = make_controller(plant, controller, control_dt, settings=settings)
            if gain is not None:
                given = LQRController(conv.gain_in(_gain(gain)), control_dt)
                given.kind = ctrl.kind
                ctrl = given
    if controller is not None:
        from furutagen.sim.control_defaults import estimator_mismatch

        reason = estimator_mismatch(controller, estimator)
        if reason:
            raise InputError(reason)
    kick_obj = _parse_kick(kick, ctrl, u_limit) if ctrl is not None else None
    if ctrl is not None and not quiet:      # before the device starts: a swing-up known to trip is said
        from furutagen.control.arm_travel import check_swingup

        warning = check_swingup(plant, ctrl, arm_limit, HANGING)
        if warning:
            click.echo(warning, err=True)
    from furutagen.rig.estimators import make_estimator

    est = make_estimator(estimator, plant, control_dt, counts=tuple(mapping.counts_per_rev),
                         process_noise=process_noise)

    if kind == "sim":
        from furutagen.rig.devices import SimDevice

        true_plant = plant
        if sim_sets:
            true_plant = resolve_plant(model, preset, params_file, (*with_u_max(sets, u_max), *sim_sets), quiet=True)
        # a balance controller on the simulated rig starts near the top, as simulate's does: from
        # hanging it would never get there (on a real rig the user holds the pendulum up)
        start = balance_start(controller) if sim_x0 is None else None
        device = SimDevice(true_plant, _sim_options(true_plant, conv, mapping, sim_x0, sim_delay, sim_latency,
                                                    sim_noise, sim_seed, clock_speed, default_x0=start or HANGING))
        if start is not None and not quiet:
            click.echo(f"no --sim-x0: the simulated pendulum starts {BALANCE_TILT:g} rad from upright", err=True)
    elif kind == "serial":
        from furutagen.rig.devices import SerialDevice

        device = SerialDevice(dev_args["path"], dev_args["baud"], clock_speed, reply_timeout)
    else:
        from furutagen.rig.devices import QuanserDevice

        device = QuanserDevice(dev_args["board"])

    from furutagen.rig.devices import SafetyTrip
    from furutagen.rig.loop import run_loop

    from furutagen.cli.live_view import LiveViews
    from furutagen.rig.logs import LogWriter

    # the status line (instead of a progress bar) and the --live scope; outside the device's
    # context, so the output is zeroed before the scope's server stops
    views = LiveViews(quiet=quiet, live_port=live_port, convention=conv, plant=plant, duration=duration,
                      dt=control_dt, device=device, device_spec=device_spec,
                      what=controller or f"input {input_file}", envelope=envelope,
                      virtual_clock=clock_speed is None)
    homing = None
    log = None
    with views, device:
        from dataclasses import replace

        if kind == "serial" and counts_per_rev is None and device.counts_per_rev:
            mapping = replace(mapping, counts_per_rev=tuple(int(c) for c in device.counts_per_rev))
        if device.u_max < envelope.u_max:     # the device clamps there: log what it applies
            envelope = replace(envelope, u_max=float(device.u_max))
        views.set_limits(envelope)
        if not quiet:
            what = controller or f"input {input_file}"
            click.echo(f"running {what} on {device_spec} for {duration:g} s at {1 / control_dt:g} Hz ...", err=True)
        result = None
        if home:
            from furutagen.rig.homing import home as do_home

            try:
                mapping, homing = do_home(device, mapping, control_dt, timeout=home_timeout,
                                          arm_limit=envelope.arm_limit,
                                          progress=None if quiet else (lambda line: click.echo(line, err=True)))
            except SafetyTrip as exc:
                device.safe()
                raise SafetyTrip(str(exc)) from None
            except KeyboardInterrupt as exc:          # zeroed by the device's handler; nothing ran
                device.safe()
                click.echo(f"Error: interrupted by {exc or 'SIGINT'} while homing: output zeroed, no log",
                           err=True)
                sys.exit(128 + getattr(exc, "signum", EXIT_INTERRUPTED - 128))
        if controller in BALANCE_ONLY and gain is None:   # a gain of one's own may hold elsewhere (hanging)
            _refuse_far_start(device, mapping, controller, kind, control_dt)
        # the log is written row by row from here, and renamed to log.csv on every exit path
        log = LogWriter(out_dir, conv)
        try:
            result = run_loop(device, mapping, est, control_dt, duration, envelope, controller=ctrl,
                              signal=signal, kick=kick_obj, log=log, monitor=views.monitor)
        finally:
            log.finish()
        views.finish(result)
    code = {"done": 0, "tripped": 1, "interrupted": 128 + (result.signum or 2)}[result.status]
    _write_run(out_dir, result, plant, device, mapping, est, ctrl, envelope, kick_obj, conv,
               input_file, homing, code, no_plots, log.path)
    if not quiet:
        _report(result, out_dir, plant, excitation=input_file is not None)
    if code == 1:
        hint = ""
        if len(result.record) <= 2 and "arm angle" in (result.reason or "") and homing is None:
            hint = "; the arm starts beyond the limit (a previous run left it turned?): --home re-zeroes it by whole turns"
        raise SafetyTrip(f"safety trip at t = {result.record.t[-1] if len(result.record) else 0:.4g} s: "
                         f"{result.reason} (output zeroed; log kept in {out_dir}){hint}")
    if code != 0:
        click.echo(f"Error: {result.reason}: output zeroed, log kept in {out_dir}", err=True)
        sys.exit(code)


def _note_finer_input(signal, control_dt) -> None:
    """A file sampled faster than the loop is applied at the loop's samples (held from each to
    the next): say so, since its samples in between never reach the motor (a 1 kHz excitation
    on the default 500 Hz loop drops every other one, and a design assumed them all)."""
    import numpy as np

    step = float(np.median(np.diff(signal.t))) if len(signal.t) > 1 else control_dt
    if step < control_dt * (1 - 1e-6):
        click.echo(f"note: {signal.source} has a sample every {step:g} s, the loop runs every {control_dt:g} s: "
                   f"it applies the file's value at each loop sample, so only about one in {control_dt / step:.3g} "
                   f"of its samples reaches the motor; --control-dt {step:g} applies every one",
                   err=True)


def _refuse_far_start(device, mapping, controller, kind, control_dt):
    """A balance-only controller (lqr, lqg) has no swing phase: started far from the upright it
    would only drive the arm until a trip. One reading before the loop decides (nothing is written)."""
    from furutagen.core.errors import InputError
    from furutagen.model.conventions import wrap
    from furutagen.sim.control_defaults import BALANCE_MAX_START

    _, c0, c1 = device.read()
    # a period on before the loop's first reading: a device's timestamps must step between reads
    device.clock.sleep_until(device.clock.now() + control_dt)
    tilt = abs(float(wrap(mapping.angles((c0, c1))[1])))
    if tilt > BALANCE_MAX_START:
        device.safe()
        hold = "--sim-x0 near the upright" if kind == "sim" else "hold the pendulum near the top"
        raise InputError(f"--controller {controller} only balances: the pendulum reads {tilt:.3g} rad from upright "
                         f"(more than {BALANCE_MAX_START:g} rad); {hold}, or swing it up with "
                         "--controller swingup|nmpc|trajectory")


def _write_run(out_dir, result, plant, device, mapping, est, ctrl, envelope, kick, conv, input_file, homing,
               code, no_plots, log_path):
    """summary.json beside the log the run wrote (``log_path``, already log.csv), then the figures:
    an interrupt while they are drawn leaves the log and the summary. The log goes into both
    transactions as it is on disk, so that the folder's manifest lists it. A signal while the
    summary is computed and written waits for it (then acts: exit 128 + the signal), so that
    a run that ended (a trip, the end) just before a Ctrl-C still says how it ended."""
    import json

    from furutagen.cli.common import profile_report
    from furutagen.core.files import write_folder
    from furutagen.core.signals import signals_deferred
    from furutagen.rig import logs

    with signals_deferred():
        files = {"log.csv": log_path.read_bytes(),
                 "summary.json": (json.dumps(logs.summary(
                     result, plant=plant, device=device, mapping=mapping, estimator=est, controller=ctrl,
                     envelope=envelope, kick=kick, convention=conv, input_source=input_file, homing=homing,
                     exit_code=code, profile=profile_report()), indent=2) + "\n").encode()}
        write_folder(out_dir, files)
    if not no_plots and len(result.record) >= 2:
        from furutagen.output import sim_files

        figures = sim_files.render(logs.as_result(plant, result, ctrl, input_file), [], plots_on=True)
        files.update({k: v for k, v in figures.items() if k.endswith(".png")})
        write_folder(out_dir, files)


def _report(result, out_dir, plant, excitation=False):
    """The run's line: no hold for an excitation (--input never meant to hold the pendulum), no
    period jitter on a virtual clock (its periods are dt by construction); summary.json has both."""
    from furutagen.rig.loop import timing_summary
    from furutagen.rig.logs import hold_summary

    t = timing_summary(result)
    h = hold_summary(result)
    jit = t["period_jitter"]
    held = "not held within 2 deg" if h["held_from"] is None else f"within 2 deg from {h['held_from']:.4g} s"
    pendulum = "" if excitation else f", pendulum {held}"
    jitter = ("" if result.clock.startswith("virtual") else
              f"; period jitter p50 {_ms(jit['p50'])}, p99 {_ms(jit['p99'])}, max {_ms(jit['max'])}")
    click.echo(f"{result.status}: {len(result.record)} samples ({t['clock']}){pendulum}{jitter}; "
               f"{t['missed_deadlines']} missed deadlines; wrote {out_dir}", err=True)


def _ms(v):
    return "n/a" if v is None else f"{v * 1e3:.3g} ms"


@main.group(invoke_without_command=True, short_help="Virtual rig on a pty; init writes a profile.")
@model_options
@convention_option
@click.option("--pty", is_flag=True,
              help="Serve on a pseudo-terminal (prints its path); the only transport.")
@sim_options("")
@encoder_options
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="Device clock = wall clock x SPEED (give run the same --speed).")
@click.option("--lockstep", is_flag=True,
              help="Device clock = the host time in each READ (for run --speed max: as fast as possible, "
                   "the same trajectory under any load; the watchdog cannot trip then).")
@click.option("--watchdog-ms", type=float, default=20.0, show_default=True,
              help="Zero the output when no host frame arrived for this long while armed, ms.")
@click.option("--settle/--no-settle", default=True, show_default=True,
              help="Between host sessions (at each new HELLO) the pendulum comes to rest hanging and the "
                   "arm stays where it stopped, as a real rig left alone does (so run --home can home).")
@click.option("--u-max", type=float, default=None, help="The device's output limit (default the plant's).")
@click.pass_context
@handle_errors
@rig_profile_option(renames={"speed": None})     # the profile's speed is run's clock (max: --lockstep)
def rig(ctx, model, preset, params_file, sets, convention, pty, sim_x0, sim_delay, sim_latency, sim_noise,
        sim_seed, counts_per_rev, encoder_sign, zero, speed, lockstep, watchdog_ms, settle, u_max):
    """Serve a virtual rig on a pseudo-terminal; rig init: write a rig profile.

    rig --pty: the serial protocol's device side on the generated plant: opens a pseudo-terminal,
    prints its path on stdout, and answers furutagen's serial protocol with the generated C a
    board runs (furuta_rig.c) on the generated plant, until SIGTERM or SIGINT. Connect with:
    furutagen run --device serial:PATH --speed SPEED ...
    """
    from furutagen.core.errors import InputError
    from furutagen.rig.virtual import serve

    if ctx.invoked_subcommand is not None:
        given = [p.opts[0] for p in ctx.command.params
                 if ctx.get_parameter_source(p.name) == click.core.ParameterSource.COMMANDLINE]
        if given:
            raise InputError(f"{', '.join(given)} belong to the virtual rig (furutagen rig --pty), not to "
                             f"furutagen rig {ctx.invoked_subcommand}")
        return
    if not pty:
        raise InputError("furutagen rig serves on a pseudo-terminal only: give --pty (or furutagen rig init)")
    if not (math.isfinite(watchdog_ms) and 0.1 <= watchdog_ms <= 60000):
        raise InputError(f"--watchdog-ms must lie in [0.1, 60000], got {watchdog_ms!r}")
    check_output_limit(u_max)
    plant = resolve_plant(model, preset, params_file, with_u_max(sets, u_max), quiet=True)
    conv = get_convention(convention)
    mapping = _mapping(conv, counts_per_rev, encoder_sign, zero)
    options = _sim_options(plant, conv, mapping, sim_x0, sim_delay, sim_latency, sim_noise, sim_seed,
                           _speed(str(speed), "rig"), option_prefix="--")
    options.check()

    def announce(path):
        click.echo(path)
        sys.stdout.flush()
        clock = "lockstep with the host's READ times" if lockstep else f"speed {speed:g}"
        click.echo(f"rig: serving {plant.preset} ({plant.model}, {plant.actuator}) on {path}; watchdog "
                   f"{watchdog_ms:g} ms, {clock}", err=True)

    stats = serve(plant, options, watchdog_ms * 1e-3, announce, lockstep=lockstep, settle=settle)
    if stats.get("signal") is not None:      # the one signal policy: SIGINT 130, SIGTERM 143
        from furutagen.cli.common import interrupted

        interrupted(stats["signal"])


@rig.command("init")
@click.argument("path", default="rig.toml", type=click.Path(dir_okay=False))
@click.option("--device", "device_spec", default="sim", show_default=True,
              metavar="sim|serial:PATH|quanser[:BOARD]", help="The profile's [device] device.")
@click.option("--force", is_flag=True, help="Replace an existing file.")
@handle_errors
def rig_init(path, device_spec, force):
    """Write a commented rig profile (default rig.toml) for --rig FILE.

    Every key with its unit and meaning ([plant] preset qube2, params fit.toml: the file identify
    --rig writes the fit to); edit it, then give --rig FILE to run, identify, excite,
    control, simulate, firmware and codegen (options on the command line override the profile).
    An existing file is kept unless --force.
    """
    import os

    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file, write_file
    from pathlib import Path

    from furutagen.sim.rig_profile import parse_profile, template

    if str(path).strip() == "":
        raise InputError("the profile's path is empty")
    if os.path.lexists(path) and not force:
        raise InputError(f"{path!r} exists: not replaced (give --force to overwrite it)")
    check_output_file(path)
    text = template(device_spec)
    parse_profile(text, Path(path))      # what init writes, --rig reads (checked before it is written)
    write_file(path, text)
    click.echo(f"wrote {path} (use it with --rig {path})", err=True)
