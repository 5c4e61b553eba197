"""Physical parameters of the pendulum: the one `Params` type, presets, loading, validation.

All values are SI. The names are fixed (DESIGN.md §1) and are also the names of the
sympy symbols and of the entries of CasADi's parameter vector ``p``, in `PARAM_NAMES` order.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from .errors import InputError

#: Parameter names in their fixed order (the order of the runtime vector ``p``).
PARAM_NAMES = ("g", "L0", "l1", "L1", "m1", "I0", "I1", "I1n", "I1r", "b0", "b1")

UNITS = {
    "g": "m/s^2", "L0": "m", "l1": "m", "L1": "m", "m1": "kg",
    "I0": "kg m^2", "I1": "kg m^2", "I1n": "kg m^2", "I1r": "kg m^2",
    "b0": "N m s/rad", "b1": "N m s/rad",
}

DESCRIPTIONS = {
    "g": "gravity",
    "L0": "arm length, motor axis to pendulum joint",
    "l1": "pendulum joint to pendulum centre of mass",
    "L1": "pendulum length (geometry only)",
    "m1": "pendulum mass",
    "I0": "arm inertia about the motor axis",
    "I1": "pendulum inertia at its COM about the axis parallel to its joint",
    "I1n": "pendulum inertia at its COM about the axis normal to joint axis and rod",
    "I1r": "pendulum inertia at its COM about the rod's own axis",
    "b0": "viscous damping at the arm joint",
    "b1": "viscous damping at the pendulum joint",
}

_STRICTLY_POSITIVE = ("g", "L0", "l1", "L1", "m1", "I0", "I1")
_NON_NEGATIVE = ("I1n", "I1r", "b0", "b1")


@dataclass(frozen=True)
class Params:
    """Parameters of the rotary pendulum, SI units (see `UNITS`). Validated on creation."""

    g: float
    L0: float
    l1: float
    L1: float
    m1: float
    I0: float
    I1: float
    I1n: float = 0.0
    I1r: float = 0.0
    b0: float = 0.0
    b1: float = 0.0

    def __post_init__(self) -> None:
        for name in PARAM_NAMES:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"parameter {name} must be a number, got {value!r}")
            object.__setattr__(self, name, float(value))
        validate(self)

    def as_dict(self) -> dict[str, float]:
        """Name -> value, in `PARAM_NAMES` order."""
        return {name: getattr(self, name) for name in PARAM_NAMES}

    def vector(self) -> list[float]:
        """Values in `PARAM_NAMES` order: the runtime parameter vector ``p``."""
        return [getattr(self, name) for name in PARAM_NAMES]

    def replace(self, **changes: float) -> "Params":
        """A copy with some values changed (validated). Unknown names exit with a clear message."""
        _check_names(changes)
        return dataclasses.replace(self, **changes)


def validate(p: Params) -> None:
    """Raise `InputError` naming the first offending value."""
    for name in PARAM_NAMES:
        value = getattr(p, name)
        if not math.isfinite(value):
            raise InputError(f"parameter {name} must be finite, got {value!r}")
    for name in _STRICTLY_POSITIVE:
        value = getattr(p, name)
        if value <= 0:
            raise InputError(f"parameter {name} must be > 0 ({DESCRIPTIONS[name]}), got {value!r}")
    for name in _NON_NEGATIVE:
        value = getattr(p, name)
        if value < 0:
            raise InputError(f"parameter {name} must be >= 0 ({DESCRIPTIONS[name]}), got {value!r}")
    if p.l1 > p.L1:
        raise InputError(
            f"parameter l1 = {p.l1!r} exceeds the pendulum length L1 = {p.L1!r}: "
            "the centre of mass must lie on the pendulum")


def bar_inertia_about_end(mass: float, length: float) -> float:
    """Paper eq. (36): slender bar about one end, ``I0 = m0 L0^2 / 3``."""
    return mass * length**2 / 3.0


def bar_inertia_about_centre(mass: float, length: float) -> float:
    """Paper eq. (37): slender bar about its centre of mass, ``I1 = m1 L1^2 / 12``."""
    return mass * length**2 / 12.0


#: Table 2 of the paper; the pendulum is taken as a slender bar (I1n = I1, I1r = 0), undamped.
PRESETS: dict[str, Params] = {
    "paper": Params(g=9.81, L0=0.201, l1=0.154985, L1=0.30997, m1=0.2866,
                    I0=0.0052, I1=0.0023, I1n=0.0023, I1r=0.0, b0=0.0, b1=0.0),
}


def _check_names(names: Iterable[str]) -> None:
    for name in names:
        if name not in PARAM_NAMES:
            raise InputError(f"unknown parameter {name!r}; known parameters: {', '.join(PARAM_NAMES)}")


def _number(name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"parameter {name}: {text!r} is not a number") from None


def parse_set(items: Iterable[str]) -> dict[str, float]:
    """Parse ``NAME=VALUE`` strings (the CLI's ``--set``) into a mapping, in order."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--set expects NAME=VALUE, got {item!r}")
        _check_names([name])
        out[name] = _number(name, value.strip())
    return out


def read_toml(path: str | Path) -> dict[str, float]:
    """Read the ``[parameters]`` table of a TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"parameter file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read parameter file {str(path)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML in {str(path)!r}: {exc}") from None
    table = data.get("parameters")
    if not isinstance(table, dict):
        raise InputError(f"{str(path)!r} has no [parameters] table")
    _check_names(table)
    out = {}
    for name, value in table.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"parameter {name} in {str(path)!r} must be a number, got {value!r}")
        out[name] = float(value)
    return out


def load_params(preset: str = "paper", toml_file: str | Path | None = None,
                overrides: Mapping[str, float] | Iterable[str] = ()) -> Params:
    """Preset, then the TOML file's ``[parameters]``, then ``--set`` overrides (last wins)."""
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    values = PRESETS[preset].as_dict()
    if toml_file is not None:
        values.update(read_toml(toml_file))
    if not isinstance(overrides, Mapping):
        overrides = parse_set(overrides)
    _check_names(overrides)
    values.update(overrides)
    return Params(**values)
