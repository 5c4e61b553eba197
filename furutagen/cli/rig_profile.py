"""``--rig FILE``: a rig profile's values (`furutagen.sim.rig_profile`) as the defaults of a command's
options; shared by every rig command through `furutagen.cli.common.rig_profile_option`."""
from __future__ import annotations

import functools

import click


#: A rig profile's key (`furutagen.sim.rig_profile.KEYS`) -> the parameter (click name) that takes it on
#: the commands that have it; `rig_profile_option(renames=)` names another for one command.
PROFILE_PARAMS = {
    "device": "device_spec", "speed": "speed", "counts_per_rev": "counts_per_rev", "sign": "encoder_sign", "zero": "zero",
    "preset": "preset", "model": "model", "params": "params_file", "convention": "convention",
    "u_max": "u_max", "arm_limit": "arm_limit", "rate_limit": "rate_limit", "miss_limit": "miss_limit",
    "home": "home",
    "home_timeout": "home_timeout", "control_dt": "control_dt", "estimator": "estimator",
    "process_noise": "process_noise",
}
#: the context's meta key of what the profile gave (`profile_report`)
PROFILE_META = "furutagen.rig_profile"


def _profile_params(command, renames) -> dict:
    """key -> the command's click parameter that takes it (the keys this command reads)."""
    params = {p.name: p for p in command.params}
    out = {}
    for key, name in PROFILE_PARAMS.items():
        name = (renames or {}).get(key, name)
        if name in params:
            out[key] = params[name]
    return out


class _RigOption(click.Option):
    """--rig FILE, whose help names the options this command reads from the profile."""

    def __init__(self, *args, renames=None, fit_out=None, **kwargs):
        self.renames, self.fit_out = renames, fit_out
        # the help's list of options is filled in when it is shown (the command's options exist then)
        kwargs.setdefault("help", "A rig profile (TOML; furutagen rig init writes one, docs/rig.md): the defaults "
                                  "of the options it has keys for; an option given on the command line overrides it.")
        super().__init__(*args, **kwargs)

    def get_help_record(self, ctx):
        reads = [p.opts[0] for p in _profile_params(ctx.command, self.renames).values()]
        extra = f"; with no --{self.fit_out} the fit is written to its [plant] params" if self.fit_out else ""
        self.help = ("A rig profile (TOML; furutagen rig init writes one, docs/rig.md): its values for "
                     f"{', '.join(reads)}{extra}. An option given on the command line overrides the profile; "
                     "stderr (and run's summary.json) says which value came from where.")
        return super().get_help_record(ctx)


def rig_profile_option(fn=None, *, renames=None, needs=None, fit_out=None):
    """``--rig FILE``: the rig profile's values (`furutagen.sim.rig_profile`) fill the options that were
    not given on the command line, each passed through its option's own type (and then the
    command's checks), never as the file's text.

    Place it directly above the command's function, below `handle_errors` (so that a bad profile
    is one ``Error:`` line, exit 2). ``renames``: key -> this command's parameter when it is not the
    usual one (control lqr: control_dt -> dt). ``needs``: key -> a parameter that must be set for
    the key to apply (simulate: the control keys only with --controller). ``fit_out``: the output
    parameter that defaults to the profile's params file (identify --out).
    """
    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, rig_file=None, **kwargs):
            if rig_file is not None:
                kwargs = _apply_profile(rig_file, kwargs, renames or {}, needs or {}, fit_out)
            return fn(*args, **kwargs)

        return click.option("--rig", "rig_file", cls=_RigOption, type=click.Path(dir_okay=False), metavar="FILE",
                            renames=renames, fit_out=fit_out)(wrapper)
    return deco if fn is None else deco(fn)


def _apply_profile(rig_file, kwargs, renames, needs, fit_out) -> dict:
    from click.core import ParameterSource

    from furutagen.core.errors import InputError
    from furutagen.sim.rig_profile import KEYS, read_profile

    if str(rig_file).strip() == "":      # an empty path is refused, never read as "no profile"
        raise InputError("--rig is empty: give a rig profile's path, or leave the option out")
    profile = read_profile(rig_file)
    ctx = click.get_current_context()
    kwargs = dict(kwargs)

    def typed(name):
        return ctx.get_parameter_source(name) not in (None, ParameterSource.DEFAULT)

    report, notes = {}, []
    takes = _profile_params(ctx.command, renames)
    # the model group: a --preset or --params typed on the command line sets both aside
    model_typed = any(typed(n) for n in ("preset", "params_file") if n in kwargs)
    for key in KEYS:
        if key not in profile.values or key not in takes:
            continue
        param = takes[key]
        flag = param.opts[0]
        if key in needs and not kwargs.get(needs[key]):
            notes.append(f"{flag} only with --{needs[key].replace('_', '-')}")
            continue
        if typed(param.name) or (key in ("preset", "params") and model_typed):
            report[flag] = {"value": kwargs[param.name], "source": "command line"}
            continue
        if key == "params" and not profile.params_path.exists():
            notes.append(f"[plant] params {str(profile.params_path)!r} does not exist yet (identify --rig writes "
                         f"it): the preset")
            continue
        value = profile.option_value(key)
        if key == "counts_per_rev" and param.name == "encoder_counts":   # one count for both encoders
            if len(set(profile.values[key])) != 1:
                raise InputError(f"rig profile {str(rig_file)!r}: [encoders] counts_per_rev {list(profile.values[key])}"
                                 f" differ, and {flag} takes one count for both encoders")
            value = profile.values[key][0]
        try:
            kwargs[param.name] = param.type_cast_value(ctx, value)   # the option's own type and range
        except click.BadParameter as exc:
            raise InputError(f"rig profile {str(rig_file)!r}: [{KEYS[key].table}] {key}: "
                             f"{exc.format_message()}") from None
        report[flag] = {"value": kwargs[param.name], "source": f"rig profile {rig_file}"}
    # the estimator's noise means nothing to the filtered difference (run and simulate refuse it)
    if "--process-noise" in report and report["--process-noise"]["source"] != "command line" \
            and kwargs.get("estimator") in (None, "diff") and kwargs.get("controller") != "lqg":
        kwargs["process_noise"] = None
        del report["--process-noise"]
        notes.append("--process-noise only with --estimator kalman|ekf")
    # identify --plan fits nothing and writes no --out: the fit's file is for a fit
    if fit_out and profile.params_path is not None and not typed(fit_out) and kwargs.get(fit_out) is None \
            and not kwargs.get("plan"):
        kwargs[fit_out] = str(profile.params_path)
        report[f"--{fit_out}"] = {"value": kwargs[fit_out], "source": f"rig profile {rig_file} ([plant] params)"}
    ctx.meta[PROFILE_META] = {"file": str(rig_file), "options": report, "notes": notes}
    if not kwargs.get("quiet"):
        given = [f"{k} {_shown(v['value'])}" for k, v in report.items() if v["source"] != "command line"]
        over = [k for k, v in report.items() if v["source"] == "command line"]
        line = f"rig profile {rig_file}: " + (", ".join(given) or "nothing this command reads")
        if over:
            line += f"; from the command line instead: {', '.join(over)}"
        if notes:
            line += f"; not used: {'; '.join(notes)}"
        click.echo(line, err=True)
    return kwargs


def _shown(value) -> str:
    return "on" if value is True else ("off" if value is False else str(value))


def profile_report() -> dict | None:
    """What the running command's ``--rig`` profile gave (file, options with value and source,
    notes), for its summary; None without a profile."""
    ctx = click.get_current_context(silent=True)
    return None if ctx is None else ctx.meta.get(PROFILE_META)
