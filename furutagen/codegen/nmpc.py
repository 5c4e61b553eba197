"""The NMPC controller as generated C: CasADi's code generation of the sqpmethod/qrqp solver
Function it is given, plus a small wrapper (``furuta_nmpc.c``) that keeps the warm start.

This module renders and compiles; it designs nothing (`furutagen.control.nmpc.build_problem`
builds the problem and its solver). The C has fixed-size static work arrays (sizes from the
Function's ``sz_arg/sz_res/sz_iw/sz_w``): nothing is allocated after `furuta_nmpc_reset`, and
the solver needs only libm. The library exports::

    int furuta_nmpc_reset(const double *params, const double *lbx, const double *ubx, double kick_u);
    int furuta_nmpc_step(const double x[4], double *u, double *solve_s, double *cpu_s);

`CNMPCController` runs it as a controller (the protocol of `furutagen.sim.closed_loop`), the
solve time per sample measured inside the C (``clock_gettime(CLOCK_MONOTONIC)``).
"""
from __future__ import annotations

import ctypes
import math
import tempfile
from pathlib import Path

import numpy as np

from furutagen.codegen import _render, _template
from furutagen.core.errors import SolverError

SOLVER = "furuta_nmpc_solver"


def generate_nmpc(problem) -> dict[str, str]:
    """The C files of ``problem`` (a `furutagen.control.nmpc.NMPCProblem`): name -> text."""
    import casadi as ca

    solver = problem.solver
    if solver.name() != SOLVER:
        raise ValueError(f"the NMPC solver Function must be named {SOLVER!r}, got {solver.name()!r}")
    with tempfile.TemporaryDirectory(prefix="furutagen-nmpc-") as tmp:
        cg = ca.CodeGenerator(f"{SOLVER}.c", {"with_header": True})
        cg.add(solver)
        cg.generate(tmp + "/")
        files = {name: Path(tmp, name).read_text() for name in (f"{SOLVER}.c", f"{SOLVER}.h")}
    context = {"solver": SOLVER, "horizon": problem.settings.horizon, "n_params": len(problem.params),
               "sz_arg": int(solver.sz_arg()), "sz_res": int(solver.sz_res()),
               "sz_iw": max(1, int(solver.sz_iw())), "sz_w": max(1, int(solver.sz_w()))}
    files["furuta_nmpc.c"] = _render(_template("furuta_nmpc.c"), context)
    return files


def build_nmpc(problem) -> Path:
    """Compile the generated NMPC into a shared library (cached by content hash)."""
    import subprocess

    from furutagen.codegen.cbuild import compiler
    from furutagen.codegen.engine import cached_build
    from furutagen.core.errors import ToolchainError

    files = generate_nmpc(problem)
    cc = compiler()

    def make(folder: Path) -> None:
        for name, text in files.items():
            Path(folder, name).write_text(text)
        objs = []
        for name, strict in ((f"{SOLVER}.c", ()), ("furuta_nmpc.c", ("-Wall", "-Wextra", "-Werror", "-pedantic"))):
            obj = str(Path(folder, name[:-2] + ".o"))
            cmd = [cc, "-std=c99", "-O2", "-fPIC", *strict, "-c", str(Path(folder, name)), "-o", obj]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
            if proc.returncode != 0:
                raise ToolchainError(f"compiling the generated NMPC failed:\n{proc.stderr.strip()[-2000:]}")
            objs.append(obj)
        proc = subprocess.run([cc, "-shared", "-Wl,--no-undefined", "-o", str(Path(folder, "libfuruta_nmpc.so")),
                               *objs, "-lm"], capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise ToolchainError(f"linking the generated NMPC failed:\n{proc.stderr.strip()[-2000:]}")

    key = "nmpc\0" + "".join(f"{k}\0{v}\0" for k, v in sorted(files.items()))
    return cached_build(key, "libfuruta_nmpc.so", make)


class CNMPCController:
    """The generated-C NMPC as a controller (same problem, same warm start as the Python one).

    ``solve_times`` (s, measured in C) per sample; iterations are not reported by the generated
    solver (None in the summary; the Python NMPC of the same problem reports them).
    """

    kind = "nmpc"
    runs_in_engine = False
    backend = "generated C (CasADi codegen of sqpmethod + qrqp)"

    def __init__(self, problem):
        self.problem = problem
        self.dt = problem.settings.dt
        self.mode = "nmpc"
        self.library = build_nmpc(problem)
        # the C keeps its warm start in static arrays: one library is one controller at a time
        self._lib = ctypes.CDLL(str(self.library), mode=ctypes.RTLD_LOCAL)
        dbl = ctypes.POINTER(ctypes.c_double)
        self._lib.furuta_nmpc_step.argtypes = [dbl, dbl, dbl, dbl]
        self._lib.furuta_nmpc_step.restype = ctypes.c_int
        self._lib.furuta_nmpc_reset.argtypes = [dbl, dbl, dbl, ctypes.c_double]
        self._lib.furuta_nmpc_reset.restype = ctypes.c_int
        self.solve_times: list[float] = []
        self.cpu_times: list[float] = []
        self.iterations: list[int] = []

    def reset(self) -> None:
        pr = self.problem
        self._keep = [np.ascontiguousarray(a, dtype=float) for a in (pr.params, pr.lbx, pr.ubx)]
        ptrs = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in self._keep]
        if self._lib.furuta_nmpc_reset(*ptrs, float(pr.settings.kick * pr.u_max)) != 0:
            raise SolverError("generated NMPC: the solver's memory could not be checked out")
        self.solve_times, self.cpu_times, self.iterations = [], [], []

    def step(self, t: float, x) -> float:
        """The input for the measured ``x`` (one call per sample)."""
        return self(x)

    def __call__(self, x) -> float:
        xa = np.ascontiguousarray(x, dtype=float)
        u, t, c = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        rc = self._lib.furuta_nmpc_step(xa.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), ctypes.byref(u),
                                        ctypes.byref(t), ctypes.byref(c))
        if rc != 0 and not math.isfinite(u.value):
            raise SolverError(f"generated NMPC: the solver failed (code {rc}) and returned no input")
        self.solve_times.append(t.value)
        self.cpu_times.append(c.value)
        return float(u.value)

    def describe(self) -> dict:
        return self.problem.describe_run(self)
