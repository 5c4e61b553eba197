"""A rig profile: what every command of a rig day repeats, once, in a TOML file (``--rig FILE``).

The file has five tables; every key is optional and every key means one command-line option
(`KEYS`: the table, the unit, what it is). A command reads the keys it has an option for; an
option given on the command line wins over the profile, and the profile over the option's
default (`furutagen.cli.common.rig_profile_option` does the merging and says which value came
from where)::

    [device]    device = "serial:/dev/ttyUSB0"   baud = 921600
    [encoders]  counts_per_rev = 2048 (or [N0, N1])   sign = [1, 1]   zero = "hanging"
    [plant]     preset = "qube2"   model = "rigid"   params = "fit.toml"   convention = "quanser"
                u_max = 5.0
    [safety]    arm_limit = 3.0   rate_limit = 100.0   home = true   home_timeout = 30.0
    [control]   control_dt = 0.002   estimator = "ekf"   process_noise = 20.0

``params`` is the parameter file the fit writes (`furutagen identify --rig` writes its ``--out``
there): a relative path is taken from the profile's folder, and while the file does not exist
yet the commands use ``preset`` (and say so). ``sign`` is given in the profile's
``convention``, as ``--encoder-sign`` is in ``--convention``.

Every value is checked here for its type and range, and the command then checks it again as the
option it stands for (a number reaches generated code only as the float the option parsed, never
as the file's text). A malformed file, an unknown table or key, or a bad value is one
`InputError` naming the file and the key.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from furutagen.core.errors import InputError

CHOICES = {
    "zero": ("hanging", "upright"),
    "model": ("paper", "rigid"),
    "convention": ("furutagen", "quanser"),
    "estimator": ("diff", "kalman", "ekf"),
}


@dataclass(frozen=True)
class Key:
    """One key of the profile: its table, its kind (how it is checked), unit and meaning."""

    table: str
    kind: str            # text, device, int, counts, signs, choice, path, positive, bool, preset
    unit: str
    meaning: str
    low: float = 0.0     # positive: an exclusive lower bound; int: an inclusive one
    high: float = math.inf


#: Every key of a rig profile, in the order `rig init` writes them.
KEYS: dict[str, Key] = {
    "device": Key("device", "device", "", "sim | serial:PATH | quanser[:BOARD] (run --device)"),
    "baud": Key("device", "int", "baud", "the serial line's rate (the BAUD of serial:PATH:BAUD)", 300, 20_000_000),
    "speed": Key("device", "speed", "", "the clock: max (sim; a lockstep virtual rig) or real time x S (run --speed)"),
    "counts_per_rev": Key("encoders", "counts", "counts/rev",
                          "encoder counts per revolution, one number or [arm, pendulum] "
                          "(run --counts-per-rev; identify, simulate, firmware --encoder-counts)"),
    "sign": Key("encoders", "signs", "", "[arm, pendulum], +1 when the counts grow with the angle of "
                "`convention` (run --encoder-sign)"),
    "zero": Key("encoders", "choice", "", "where the pendulum was when its encoder read 0: hanging | upright "
                "(run --zero)"),
    "preset": Key("plant", "preset", "", "the parameter preset (--preset)"),
    "model": Key("plant", "choice", "", "paper | rigid (--model; default the preset's)"),
    "params": Key("plant", "path", "", "the parameter file the fit wrote (--params; identify writes its --out "
                  "here); relative to this file's folder; the preset until it exists"),
    "convention": Key("plant", "choice", "", "furutagen | quanser (--convention)"),
    "u_max": Key("plant", "positive", "V or N m", "the output limit in the input's unit (--u-max)"),
    "arm_limit": Key("safety", "positive", "rad", "trip when |theta0| exceeds this (run --arm-limit)"),
    "rate_limit": Key("safety", "positive", "rad/s", "trip when an estimated rate exceeds this (run --rate-limit)"),
    "miss_limit": Key("safety", "int", "deadlines", "trip when more than this many of any 100 consecutive "
                      "deadlines are missed (run --miss-limit)", 1, 100),
    "home": Key("safety", "bool", "", "home before every run (run --home)"),
    "home_timeout": Key("safety", "positive", "s", "how long homing waits for rest (run --home-timeout)",
                        0.0, 3600.0),
    "control_dt": Key("control", "positive", "s", "the control period (--control-dt; control lqr --dt)",
                      0.0, 1.0),
    "estimator": Key("control", "choice", "", "diff | kalman | ekf (--estimator)"),
    "process_noise": Key("control", "positive", "rad/s^2",
                         "kalman/ekf: std of the white acceleration disturbance (--process-noise)"),
}
TABLES = tuple(dict.fromkeys(k.table for k in KEYS.values()))


@dataclass(frozen=True)
class RigProfile:
    """A read and checked profile: ``values`` key -> value (`KEYS`; only the keys the file sets)."""

    path: Path
    values: dict = field(default_factory=dict)

    @property
    def params_path(self) -> Path | None:
        return self.values.get("params")

    def option_value(self, key: str):
        """The value in the form the command-line option takes (its text for the text options)."""
        v = self.values[key]
        if key == "counts_per_rev":
            return ",".join(str(n) for n in v)
        if key == "sign":
            return ",".join(str(s) for s in v)
        if key == "device":
            baud = self.values.get("baud")
            return v if baud is None else f"{v}:{baud}"
        if key == "params":
            return str(v)
        if key == "speed":
            return v if v == "max" else repr(float(v))
        return v


def _where(path: Path, key: str) -> str:
    return f"rig profile {str(path)!r}: [{KEYS[key].table}] {key}"


def _check(path: Path, key: str, value):
    """The checked value of ``key`` (see `KEYS`), or an InputError naming the key."""
    spec = KEYS[key]
    where = _where(path, key)
    if spec.kind == "choice":
        if value not in CHOICES[key]:
            raise InputError(f"{where} must be one of {', '.join(CHOICES[key])}, got {value!r}")
        return value
    if spec.kind == "preset":
        from furutagen.model.params import PRESET_INFO

        if not isinstance(value, str) or value not in PRESET_INFO:
            raise InputError(f"{where} must be a preset name ({', '.join(PRESET_INFO)}), got {value!r}")
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{where} must be true or false, got {value!r}")
        return value
    if spec.kind == "positive":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not spec.low < value <= spec.high:
            bound = "" if math.isinf(spec.high) else f" and at most {spec.high:g}"
            raise InputError(f"{where} must be a finite number above {spec.low:g}{bound} ({spec.unit}), "
                             f"got {value!r}")
        return float(value)
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int) or not spec.low <= value <= spec.high:
            raise InputError(f"{where} must be an integer in [{spec.low:g}, {spec.high:g}], got {value!r}")
        return value
    if spec.kind == "counts":
        items = value if isinstance(value, list) else [value]
        if len(items) not in (1, 2) or any(isinstance(n, bool) or not isinstance(n, int) or not 4 <= n <= 10**9
                                           for n in items):
            raise InputError(f"{where} must be an integer in [4, 1e9] or two of them [arm, pendulum], "
                             f"got {value!r}")
        return tuple(items * 2 if len(items) == 1 else items)
    if spec.kind == "signs":
        if not isinstance(value, list) or len(value) != 2 or any(isinstance(s, bool) or s not in (1, -1)
                                                                 for s in value):
            raise InputError(f"{where} must be two signs [arm, pendulum], each 1 or -1, got {value!r}")
        return tuple(int(s) for s in value)
    if spec.kind == "speed":
        ok = value == "max" or (not isinstance(value, bool) and isinstance(value, (int, float))
                                and math.isfinite(value) and 0 < value <= 1000)
        if not ok:
            raise InputError(f"{where} must be \"max\" or a number in (0, 1000], got {value!r}")
        return value
    if spec.kind == "device":
        ok = isinstance(value, str) and (value == "sim" or value == "quanser" or value.startswith("quanser:")
                                         or (value.startswith("serial:") and len(value) > len("serial:")))
        if not ok:
            raise InputError(f"{where} must be sim, serial:PATH or quanser[:BOARD], got {value!r}")
        return value
    if spec.kind == "path":
        if not isinstance(value, str) or not value.strip():
            raise InputError(f"{where} must be a file's path (a string), got {value!r}")
        p = Path(value).expanduser()
        return p if p.is_absolute() else path.parent / p
    raise AssertionError(spec.kind)   # pragma: no cover - every kind of KEYS is handled above


def read_profile(path) -> RigProfile:
    """Read and check a rig profile (see the module docstring)."""
    from furutagen.core.files import read_input

    path = Path(path)
    raw = read_input(path, "rig profile", limit=1 << 20)   # a regular file, at most 1 MiB
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"cannot read rig profile {str(path)!r}: {exc}") from None
    return parse_profile(text, path)


def parse_profile(text: str, path) -> RigProfile:
    """A profile's ``text`` checked as `read_profile` checks the file at ``path`` (relative paths
    in it are taken from ``path``'s folder)."""
    path = Path(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML in rig profile {str(path)!r}: {exc}") from None
    except RecursionError:
        raise InputError(f"malformed TOML in rig profile {str(path)!r}: nested too deeply") from None
    values = {}
    for table, body in data.items():
        if table not in TABLES:
            raise InputError(f"rig profile {str(path)!r}: unknown table or key {table!r}; known tables: "
                             f"{', '.join(f'[{t}]' for t in TABLES)}")
        if not isinstance(body, dict):
            raise InputError(f"rig profile {str(path)!r}: {table!r} must be a table [{table}], got {body!r}")
        for key, value in body.items():
            if key not in KEYS or KEYS[key].table != table:
                known = ", ".join(k for k, s in KEYS.items() if s.table == table)
                raise InputError(f"rig profile {str(path)!r}: unknown key {key!r} in [{table}]; known: {known}")
            values[key] = _check(path, key, value)
    if "baud" in values and not str(values.get("device", "")).startswith("serial:"):
        raise InputError(f"{_where(path, 'baud')} applies to a serial device: [device] device = \"serial:PATH\"")
    if "baud" in values:
        tail = values["device"].rpartition(":")[2]
        if tail.isdigit() and values["device"].count(":") >= 2:
            raise InputError(f"{_where(path, 'baud')}: the device {values['device']!r} already ends in a baud "
                             "rate; give it once")
    return RigProfile(path, values)


def template(device: str = "sim", preset: str = "qube2", params: str = "fit.toml") -> str:
    """A commented profile (`furutagen rig init`): the given device, preset and fit file, every other
    key at furutagen's default, commented out where the default is the option's own."""
    from furutagen.sim.control_defaults import DEFAULT_CONTROL_DT, DEFAULT_PROCESS_NOISE

    def s(text):        # a TOML basic string of a checked value
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'

    for key, value in (("device", device), ("preset", preset), ("params", params)):
        _check(Path("rig init"), key, value)     # refused as the profile would refuse it
    return "\n".join([
        "# furutagen rig profile (furutagen rig init; docs/rig.md). Every key is optional; an option",
        "# given on the command line overrides the profile. Read with --rig FILE by run, identify,",
        "# excite, control, simulate, firmware and codegen (each reads the keys it has an option for).",
        "",
        "[device]",
        f"device = {s(device)}        # sim | serial:PATH | quanser[:BOARD]",
        "# baud = 921600          # serial: the line's rate, baud",
        "# speed = \"max\"          # max: as fast as possible (sim, a lockstep virtual rig); S: real time x S",
        "",
        "[encoders]",
        "counts_per_rev = 2048    # counts per revolution, or [arm, pendulum]",
        "sign = [1, -1]           # +1 when the counts grow with the angle of `convention` (a QUBE in furutagen's)",
        "zero = \"hanging\"         # where the pendulum was when its encoder read 0: hanging | upright",
        "",
        "[plant]",
        f"preset = {s(preset)}",
        "# model = \"rigid\"        # paper | rigid; default the preset's",
        f"params = {s(params)}       # the fit (identify --rig writes it); the preset until it exists",
        "convention = \"furutagen\" # furutagen | quanser (alpha = -theta1)",
        "u_max = 5.0              # output limit, the input's unit (V for a DC motor, N m for a torque source)",
        "",
        "[safety]",
        f"arm_limit = {2 * math.pi!r}   # rad: trip when |theta0| exceeds it",
        "rate_limit = 100.0       # rad/s: trip when an estimated rate exceeds it",
        "miss_limit = 10          # trip when more than 10 of any 100 deadlines are missed (100: never)",
        ("# " if device == "sim" else "") +
        "home = true              # home before every run: wait for rest, re-zero (docs/rig.md)",
        "home_timeout = 30.0      # s: how long homing waits for the pendulum to come to rest",
        "",
        "[control]",
        f"control_dt = {DEFAULT_CONTROL_DT!r}       # s: the control period",
        "estimator = \"diff\"       # diff | kalman | ekf (kalman only under a balance controller)",
        f"# process_noise = {DEFAULT_PROCESS_NOISE!r}  # rad/s^2: kalman/ekf acceleration disturbance",
        "",
    ])
