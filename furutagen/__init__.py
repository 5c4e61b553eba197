"""furutagen: the rotary inverted (Furuta) pendulum, from Euler-Lagrange to generated C.

Importing the package is cheap: sympy is loaded when a model is derived, CasADi and
Pinocchio only by the jobs that need them. The jobs are reached as attributes,
``furutagen.derive(...)``, ``furutagen.simulate(...)`` and so on; their modules have
other names (``derivation``, ``simulation`` ...) so that a submodule import never
shadows the function.
"""
from importlib import import_module

from .errors import FurutaError, InputError, SolverError, VerificationError
from .params import PARAM_NAMES, PRESETS, Params, load_params

__version__ = "0.1.0"

# job name -> module that defines it (loaded on first use)
_JOBS = {
    "derive": "derivation",
    "dynamics_from_urdf": "chain",
    "check": "crosscheck",
    "simulate": "simulation",
    "simulate_batch": "batch",
    "linearize": "linearization",
    "phase_portrait": "phase",
}

__all__ = ["FurutaError", "InputError", "SolverError", "VerificationError",
           "PARAM_NAMES", "PRESETS", "Params", "load_params", "__version__", *_JOBS]


def __getattr__(name):
    if name in _JOBS:
        return getattr(import_module(f".{_JOBS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
