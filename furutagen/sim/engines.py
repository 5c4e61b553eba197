"""Engines and controllers that higher layers provide to the simulation layer.

The simulation layer integrates with its own engines (IDAS and CVODES through CasADi, scipy,
Pinocchio). The generated C engine and the named controllers ("lqr", "swingup", ...) live in
layers above it (`furutagen.codegen`, `furutagen.control`); importing them here would run the
dependencies upwards. Instead they register themselves in this module when they are imported,
and the package's top level (`furutagen/__init__.py`, the composition root) *declares* which
module provides which name, so that `simulate(engine="c")` or `simulate(controller="lqr")`
import the provider on first use. Nothing here imports a higher layer by name.

Kinds of provider
-----------------
``open_loop``    ``factory(plant, rtol, atol, max_steps, method, dt) -> runner`` with
                 ``runner.integrate(x, a, b, segment, times) -> (X, x_end, stats)``
``closed_loop``  ``run(plant, controller, encoders, x0, t_final, method, rtol, atol, max_steps,
                 step) -> (X, U, modes, stats)``: the whole sampled loop in that engine
``batch``        ``run(plant, x0s, params, profile, t, method, rtol, atol, ...) -> ...``
``controller``   ``make(plant, dt, **options) -> controller`` (the protocol of
                 `furutagen.sim.closed_loop`); a controller may name the estimator it comes
                 with (``default_estimator``, e.g. "lqg" -> "kalman")
``estimator``    ``make(plant, dt, counts, process_noise) -> estimator`` (same protocol module)
"""
from __future__ import annotations

from importlib import import_module

from furutagen.core.errors import InputError

KINDS = ("open_loop", "closed_loop", "batch", "controller", "estimator")
_registered: dict[tuple[str, str], object] = {}
_declared: dict[tuple[str, str], str] = {}


def register(kind: str, name: str, provider) -> None:
    """Called by a provider module when it is imported."""
    if kind not in KINDS:
        raise ValueError(f"unknown provider kind {kind!r}")
    _registered[(kind, name)] = provider


def declare(kind: str, name: str, module: str) -> None:
    """Say that importing ``module`` registers ``name`` (the composition root does this)."""
    if kind not in KINDS:
        raise ValueError(f"unknown provider kind {kind!r}")
    _declared[(kind, name)] = module


def names(kind: str) -> tuple[str, ...]:
    """Every name registered or declared for ``kind``."""
    return tuple(sorted({n for k, n in (*_registered, *_declared) if k == kind}))


def get(kind: str, name: str):
    """The provider of ``name``, importing its module on first use."""
    key = (kind, name)
    if key not in _registered and key in _declared:
        import_module(_declared[key])
    if key not in _registered:
        known = ", ".join(names(kind)) or "none"
        raise InputError(f"no {kind.replace('_', '-')} provider named {name!r}; known: {known}")
    return _registered[key]
