"""The NMPC controller as generated C: CasADi's code generation of the sqpmethod/qrqp solver
Function it is given, plus a small wrapper (``furuta_nmpc.c``) that keeps the warm start.

This module renders and compiles; it designs nothing (`furutagen.control.nmpc.build_problem`
builds the problem and its solver). The C holds no state of its own: every controller is a
``furuta_nmpc`` struct the caller owns (fixed-size arrays, the work sizes from the Function's
``sz_arg/sz_res/sz_iw/sz_w``, checked at init against the solver's ``furuta_nmpc_solver_work``),
nothing is allocated, and the solver needs only libm. CasADi's generated sqpmethod keeps its
per-call data in a static pool; `_make_reentrant` moves it onto the solver's stack, so calls on
different structs run at once (threads in `furutagen.scale`, several controllers on a board).
The library exports::

    unsigned long furuta_nmpc_size(void);
    int furuta_nmpc_init(furuta_nmpc *m, const double *params, const double *lbx, const double *ubx, double kick);
    int furuta_nmpc_step(furuta_nmpc *m, const double x[NX], double *u, double *solve_s, double *cpu_s);
    int furuta_nmpc_external_reset(void *m);              /* the closed loop's hooks, ctx = m */
    double furuta_nmpc_external_step(void *m, const double x[NX]);

(NX = 2 (n + 1), the plant's state size: the C's sizes are rendered from the problem's, so one
template serves every rotary chain; for the single pendulum the text it always was.)

`CNMPCController` runs it inside the generated C closed loop (``furuta_closed_loop_log`` with a
controller of kind ``FURUTA_CTRL_EXTERNAL`` whose function pointers are the hooks: no Python
between samples), or sample by sample from Python; `NMPCMemory` is one struct and its log. The
solve time per sample is measured inside the C (``clock_gettime``: CLOCK_MONOTONIC and
CLOCK_THREAD_CPUTIME_ID) and the SQP iterations are read from the solver (CasADi keeps its
iteration counter local; the patch writes it one entry past the integer work).

`generate_program` adds the NMPC to the generated sources of `furutagen.codegen.generate`, so
that ``make furuta_sim_nmpc`` builds ``furuta_sim`` with ``--controller nmpc``.
"""
from __future__ import annotations

import ctypes
import math
import re
import tempfile
from pathlib import Path

import numpy as np

from furutagen.codegen import c_number, render_template, template_text
from furutagen.core.errors import SolverError

SOLVER = "furuta_nmpc_solver"
#: CasADi 3.8's sqpmethod counts its iterations in a local; the patch also stores the count
_ITER_LINE = "    iter_count++;\n"
#: CasADi 3.8 keeps the sqpmethod's per-call data in a static pool indexed by ``mem``
_POOL = re.compile(r"struct casadi_sqpmethod_data\* d=&(casadi_f\d+)_mem\[mem\];")


def _make_reentrant(c_text: str, sz_iw: int) -> str:
    """CasADi's generated solver made re-entrant, and its SQP iteration count exposed.

    The sqpmethod keeps its per-call data (``struct casadi_sqpmethod_data``: pointers into the
    work arrays and to the problem, every field set again at each call before use) in a static
    pool that ``checkout`` hands out by index; the patch puts it on the solver's stack instead, so
    a call touches only the caller's arg/res/iw/w and any number of calls run at once. CasADi
    counts the SQP iterations in a local: the patch also writes the count to ``iw[sz_iw]``, one
    entry past CasADi's own integer work (the caller's ``iw`` is one longer)."""
    if c_text.count(_ITER_LINE) != 1 or len(_POOL.findall(c_text)) != 1:
        raise RuntimeError("the generated sqpmethod no longer has one 'iter_count++;' and one per-call data "
                           "pool: update furutagen.codegen.nmpc._make_reentrant")
    fn = _POOL.search(c_text).group(1)
    head = f"static int {fn}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{\n"
    if c_text.count(head) != 1 or c_text.count(f"{fn}_mem[") != 2:   # the pool's declaration and this use
        raise RuntimeError(f"the generated solver's {fn} is not the sqpmethod furutagen patches: update "
                           "furutagen.codegen.nmpc._make_reentrant")
    c_text = c_text.replace(head, head + "  casadi_int* const furutagen_iw = iw;   /* furutagen: the caller's iw */\n")
    c_text = _POOL.sub("struct casadi_sqpmethod_data d_local;   /* furutagen: on the stack, not the pool */\n"
                       "  struct casadi_sqpmethod_data* d=&d_local;\n  (void)mem;", c_text)
    return c_text.replace(_ITER_LINE, _ITER_LINE + f"    furutagen_iw[{int(sz_iw)}] = iter_count;   "
                          "/* furutagen: the SQP iterations */\n")


def _numbers(values) -> str:
    return ", ".join(c_number(float(v), False) for v in values)


def generate_nmpc(problem) -> dict[str, str]:
    """The C files of ``problem`` (a `furutagen.control.nmpc.NMPCProblem`): name -> text."""
    import casadi as ca

    solver = problem.c_solver()
    if solver.name() != SOLVER:
        raise ValueError(f"the NMPC solver Function must be named {SOLVER!r}, got {solver.name()!r}")
    with tempfile.TemporaryDirectory(prefix="furutagen-nmpc-") as tmp:
        cg = ca.CodeGenerator(f"{SOLVER}.c", {"with_header": True})
        cg.add(solver)
        cg.generate(tmp + "/")
        files = {name: Path(tmp, name).read_text() for name in (f"{SOLVER}.c", f"{SOLVER}.h")}
    files[f"{SOLVER}.c"] = _make_reentrant(files[f"{SOLVER}.c"], int(solver.sz_iw()))
    s = problem.settings
    context = {"solver": SOLVER, "horizon": s.horizon, "n_params": len(problem.params),
               "sz_arg": int(solver.sz_arg()), "sz_res": int(solver.sz_res()),
               "sz_iw": int(solver.sz_iw()), "sz_w": max(1, int(solver.sz_w())),
               "dt": c_number(s.dt, False), "params": _numbers(problem.params), "lbx": _numbers(problem.lbx),
               "ubx": _numbers(problem.ubx), "kick": c_number(s.kick * problem.u_max, False),
               "max_iter": s.max_iter, "nx": problem.nx, "stride": problem.stride,
               "state_tuple": ", ".join(problem.state_names)}
    files["furuta_nmpc.c"] = render_template(template_text("furuta_nmpc.c"), context)
    files["furuta_nmpc.h"] = render_template(template_text("furuta_nmpc.h"), context)
    return files


def build_nmpc(problem) -> Path:
    """Compile the generated NMPC into a shared library (cached by content hash)."""
    from furutagen.core.children import run as run_child

    from furutagen.codegen.cbuild import compiler
    from furutagen.model.modelcache import cached_build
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
            proc = run_child(cmd, timeout=1800)
            if proc.returncode != 0:
                raise ToolchainError(f"compiling the generated NMPC failed:\n{proc.stderr.strip()[-2000:]}")
            objs.append(obj)
        proc = run_child([cc, "-shared", "-Wl,--no-undefined", "-o", str(Path(folder, "libfuruta_nmpc.so")),
                          *objs, "-lm"], timeout=600)
        if proc.returncode != 0:
            raise ToolchainError(f"linking the generated NMPC failed:\n{proc.stderr.strip()[-2000:]}")

    key = "nmpc\0" + "".join(f"{k}\0{v}\0" for k, v in sorted(files.items()))
    return cached_build(key, "libfuruta_nmpc.so", make)


class _Log(ctypes.Structure):
    """Mirror of furuta_nmpc_log in furuta_nmpc.h."""

    _fields_ = [("wall_s", ctypes.POINTER(ctypes.c_double)), ("cpu_s", ctypes.POINTER(ctypes.c_double)),
                ("iterations", ctypes.POINTER(ctypes.c_int)), ("status", ctypes.POINTER(ctypes.c_int)),
                ("capacity", ctypes.c_long), ("count", ctypes.c_long), ("overruns", ctypes.c_long)]


def bind(library: Path):
    """The generated NMPC's shared library, its functions typed (loaded once per process and path)."""
    lib = _LOADED.get(str(library))
    if lib is not None:
        return lib
    lib = ctypes.CDLL(str(library), mode=ctypes.RTLD_LOCAL)
    dbl, vp = ctypes.POINTER(ctypes.c_double), ctypes.c_void_p
    lib.furuta_nmpc_size.restype = ctypes.c_ulong
    lib.furuta_nmpc_init.argtypes = [vp, dbl, dbl, dbl, ctypes.c_double]
    lib.furuta_nmpc_init.restype = ctypes.c_int
    lib.furuta_nmpc_restart.argtypes = [vp]
    lib.furuta_nmpc_restart.restype = None
    lib.furuta_nmpc_attach.argtypes = [vp, ctypes.POINTER(_Log), ctypes.c_double]
    lib.furuta_nmpc_attach.restype = None
    lib.furuta_nmpc_step.argtypes = [vp, dbl, dbl, dbl, dbl]
    lib.furuta_nmpc_step.restype = ctypes.c_int
    lib.furuta_nmpc_last_iterations.argtypes = [vp]
    lib.furuta_nmpc_last_iterations.restype = ctypes.c_int
    _LOADED[str(library)] = lib
    return lib


_LOADED: dict = {}


class NMPCMemory:
    """One generated NMPC's memory (a ``furuta_nmpc``, owned here) and its per-sample log.

    Each instance is an independent controller: the library holds no state, so instances run at
    once on different threads (one instance per thread or chunk). ``deadline_s`` > 0 switches on
    the real-time fallback of furuta_nmpc.h (0: every solution applied, the simulation default)."""

    def __init__(self, library: Path, problem, deadline_s: float = 0.0):
        self.lib = bind(library)
        self.problem = problem
        self.deadline_s = float(deadline_s)
        # an 8-byte aligned buffer of furuta_nmpc_size() bytes (numpy's data is 16-byte aligned)
        self._buf = np.zeros(int(self.lib.furuta_nmpc_size()) // 8 + 1, dtype=np.float64)
        self.address = self._buf.ctypes.data
        self._log = None
        self.init()

    def init(self) -> None:
        pr = self.problem
        self._keep = [np.ascontiguousarray(a, dtype=float) for a in (pr.params, pr.lbx, pr.ubx)]
        ptrs = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in self._keep]
        if self.lib.furuta_nmpc_init(self.address, *ptrs, float(pr.settings.kick * pr.u_max)) != 0:
            raise SolverError("generated NMPC: the solver needs more work memory than furuta_nmpc holds")
        self.lib.furuta_nmpc_attach(self.address, self._log, self.deadline_s)

    def attach_log(self, capacity: int) -> None:
        """Per-sample arrays for ``capacity`` samples of the next closed loop (filled by the C hooks)."""
        n = int(capacity)
        self._arrays = (np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.intc), np.zeros(n, dtype=np.intc))
        dbl, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
        a = self._arrays
        self._log = _Log(a[0].ctypes.data_as(dbl), a[1].ctypes.data_as(dbl), a[2].ctypes.data_as(ip),
                         a[3].ctypes.data_as(ip), n, 0, 0)
        self.lib.furuta_nmpc_attach(self.address, ctypes.byref(self._log), self.deadline_s)

    def hooks(self) -> tuple[int, int, int]:
        """``(reset, step, ctx)`` addresses for furuta_controller's external_* fields."""
        cast = ctypes.cast
        return (cast(self.lib.furuta_nmpc_external_reset, ctypes.c_void_p).value,
                cast(self.lib.furuta_nmpc_external_step, ctypes.c_void_p).value, self.address)

    def logged(self) -> dict:
        """The last closed loop's log: wall_s, cpu_s (s), iterations, status per sample; overruns."""
        n = min(int(self._log.count), int(self._log.capacity))
        wall, cpu, its, status = self._arrays
        return {"wall_s": wall[:n].copy(), "cpu_s": cpu[:n].copy(), "iterations": its[:n].astype(int),
                "status": status[:n].astype(int), "overruns": int(self._log.overruns)}

    def step(self, x) -> tuple[float, float, float, int, int]:
        """One sample from Python: ``(u, wall_s, cpu_s, iterations, code)``."""
        xa = np.ascontiguousarray(x, dtype=float)
        u, t, c = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        rc = self.lib.furuta_nmpc_step(self.address, xa.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                                       ctypes.byref(u), ctypes.byref(t), ctypes.byref(c))
        return float(u.value), t.value, c.value, int(self.lib.furuta_nmpc_last_iterations(self.address)), int(rc)


class CNMPCController:
    """The generated-C NMPC as a controller (same problem, same warm start as the Python one).

    On ``--engine c`` it runs inside the generated closed loop (`external_hooks`: the C loop calls
    the C NMPC, no Python between samples); elsewhere it is stepped from Python (`step`). Per
    sample: ``solve_times`` and ``cpu_times`` (s, measured in C), ``iterations`` (SQP) and
    ``status`` (the solver's return code). Its memory is its own `NMPCMemory`: several of these
    controllers (or chunks of `furutagen.scale`) run at once.
    """

    kind = "nmpc"
    runs_in_engine = True
    backend = "generated C (CasADi codegen of sqpmethod + qrqp)"

    def __init__(self, problem, deadline_s: float = 0.0):
        self.problem = problem
        self.dt = problem.settings.dt
        self.mode = "nmpc"
        self.library = build_nmpc(problem)
        self.memory = NMPCMemory(self.library, problem, deadline_s)
        self.solve_times: list[float] = []
        self.cpu_times: list[float] = []
        self.iterations: list[int] = []
        self.status: list[int] = []
        self.overruns = 0

    def reset(self) -> None:
        self.memory.init()
        self.solve_times, self.cpu_times, self.iterations, self.status = [], [], [], []
        self.overruns = 0

    def step(self, t: float, x) -> float:
        """The input for the measured ``x`` (one call per sample)."""
        return self(x)

    def __call__(self, x) -> float:
        u, t, c, its, rc = self.memory.step(x)
        if rc != 0 and not math.isfinite(u):
            raise SolverError(f"generated NMPC: the solver failed (code {rc}) and returned no input")
        self.solve_times.append(t)
        self.cpu_times.append(c)
        self.iterations.append(its)
        self.status.append(rc)
        return u

    def external_hooks(self, samples: int) -> tuple[int, int, int]:
        """``(reset, step, ctx)`` addresses for furuta_controller's external_* fields, for a closed
        loop of ``samples`` samples; the per-sample log goes to arrays read by `collect_log`."""
        self.reset()            # the problem's bounds and parameters; the loop's reset restarts the warm start
        self.memory.attach_log(samples)
        return self.memory.hooks()

    def collect_log(self) -> None:
        """After a closed loop in C: the per-sample solve times, iterations and codes it logged."""
        log = self.memory.logged()
        self.solve_times, self.cpu_times = log["wall_s"].tolist(), log["cpu_s"].tolist()
        self.iterations, self.status = log["iterations"].tolist(), log["status"].tolist()
        self.overruns = log["overruns"]

    def describe(self) -> dict:
        out = self.problem.describe_run(self)
        out["solver_failures"] = int(sum(1 for v in self.status if v != 0))
        out["timing_policy"] = timing_policy(self.problem.settings, self.memory.deadline_s)
        if self.memory.deadline_s > 0:    # stepped from Python (a rig): the C's own rule, counted here
            out["late_solves"] = int(sum(1 for t in self.solve_times if t > self.memory.deadline_s))
        return out


def timing_policy(settings, deadline_s: float = 0.0) -> dict:
    """What bounds a sample's solve and what happens when it is late (the docs and JSON say it)."""
    return {"sample_period_s": settings.dt, "max_sqp_iterations": settings.max_iter,
            "bound": "the iteration cap (no tolerance stops it earlier than converged or the cap)",
            "deadline_s": deadline_s if deadline_s > 0 else None,
            "fallback": ("a solve slower than deadline_s applies the input the previous solve planned for this "
                         "sample (the shifted warm start's first input); the late solution still warm-starts "
                         "the next sample" if deadline_s > 0 else
                         "none in a simulation: every solution is applied however long it took (deadline off, "
                         "so the result does not depend on the machine's speed)")}


def generate_program(problem, files: dict[str, str]) -> dict[str, str]:
    """``files`` (`furutagen.codegen.generate` of the plant ``problem`` was designed on) with the
    NMPC's C added: ``make furuta_sim_nmpc`` then builds furuta_sim with ``--controller nmpc``
    running this problem (its design baked in, as the LQR gain is)."""
    if "furuta_sim.c" not in files:
        raise ValueError("generate_program needs the default-prefix double-precision sources of codegen.generate")
    out = dict(files)
    out.update(generate_nmpc(problem))
    return dict(sorted(out.items()))


def build_program(problem, plant) -> Path:
    """``furuta_sim_nmpc`` (and the plain ``furuta_sim`` next to it) for ``problem`` (designed on a plant of ``plant``'s model and actuator),
    its plant defaults those of ``plant``; built with the generated Makefile (cached by content).

    The objects the two sources share with the cached builds of `furutagen.codegen.engine.load`
    (the same plant) and `build_nmpc` (the same problem) are copied in first, so make compiles
    only what differs."""
    import shutil
    from furutagen.core.children import run as run_child

    from furutagen.codegen import generate
    from furutagen.codegen.cbuild import make_command
    from furutagen.codegen.engine import load
    from furutagen.model.modelcache import cached_build
    from furutagen.core.errors import ToolchainError

    files = generate_program(problem, generate(plant))
    seeds = [build_nmpc(problem).parent, Path(load(plant.model, plant.actuator, plant.n_links)._name).parent]

    def make(folder: Path) -> None:
        for name, text in files.items():
            Path(folder, name).write_text(text)
        for seed in seeds:          # an object is reused only next to a byte-identical source
            for obj in seed.glob("*.o"):
                src = seed / (obj.stem + ".c")
                if src.is_file() and files.get(src.name) == src.read_text():
                    shutil.copy2(obj, Path(folder, obj.name))
                    Path(folder, obj.name).touch()
        proc = run_child(make_command(folder, "furuta_sim_nmpc", "furuta_sim", "CFLAGS=-O2"), timeout=3600)
        if proc.returncode != 0:
            raise ToolchainError(f"building furuta_sim_nmpc failed:\n{proc.stderr.strip()[-2000:]}")

    key = "nmpc-program furuta_sim_nmpc furuta_sim\0" + "".join(f"{k}\0{v}\0" for k, v in sorted(files.items()))
    return cached_build(key, "furuta_sim_nmpc", make)
