"""The exceptions the command line maps onto exit codes (the design contract)."""


class FurutaError(Exception):
    """Base class of furutagen's own errors."""

    exit_code = 1


class InputError(FurutaError, ValueError):
    """Bad usage or invalid input (unknown parameter, malformed file, impossible option): exit 2."""

    exit_code = 2


class VerificationError(FurutaError):
    """A check failed: a mismatch between backends, stale generated code: exit 1."""

    exit_code = 1


class SolverError(FurutaError, RuntimeError):
    """An integrator or nonlinear solve failed; the message carries the solver's reason: exit 1."""

    exit_code = 1


class ToolchainError(FurutaError):
    """The generated C cannot be built here (no compiler, no SUNDIALS, a failed build): exit 1."""

    exit_code = 1
