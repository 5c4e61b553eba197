"""``--engine c``: the generated C library, compiled once per content hash and called via ctypes.

The build cache lives in ``$FURUTAGEN_CACHE`` (default ``~/.cache/furutagen``), one folder per
hash of the generated sources; a build goes to a temporary folder first and is renamed into
place, so a failed or concurrent build never leaves a broken library behind.
"""
from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

import numpy as np

from furutagen.codegen.cbuild import make_command
from furutagen.core.children import run as run_child
from furutagen.core.errors import FurutaError, InputError, SolverError, ToolchainError
from furutagen.model.modelcache import cached_build
from furutagen.sim import engines

EKF_SUBSTEPS = 4    # furutagen.codegen.EKF_SUBSTEPS (imported lazily there: codegen imports sympy-free but heavy)

C_METHODS = {"idas": 0, "dopri": 1, "rk4": 2}


class _Segment(ctypes.Structure):
    _fields_ = [("start", ctypes.c_double), ("end", ctypes.c_double), ("offset", ctypes.c_double),
                ("amp", ctypes.c_double), ("freq", ctypes.c_double)]


class _Torque(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int), ("seg", ctypes.POINTER(_Segment))]


class _Stats(ctypes.Structure):
    _fields_ = [("steps", ctypes.c_long), ("rhs_evals", ctypes.c_long), ("jac_evals", ctypes.c_long),
                ("rejected", ctypes.c_long)]


class _Options(ctypes.Structure):
    _fields_ = [("method", ctypes.c_int), ("rtol", ctypes.c_double), ("atol", ctypes.c_double),
                ("dt", ctypes.c_double), ("max_steps", ctypes.c_long)]




def build_library(files: dict[str, str], target: str = "libfuruta.so") -> Path:
    """Compile the generated ``files`` with their Makefile (cached by content hash)."""
    from furutagen.core.system import require

    require("gcc", "make", "sundials", purpose="the c engine")

    def make(folder: Path) -> None:
        for name, text in files.items():
            Path(folder, name).write_text(text)
        proc = run_child(make_command(folder, target))
        if proc.returncode != 0:
            raise ToolchainError(f"building the generated C failed:\n{proc.stderr.strip()[-2000:]}")

    return cached_build("".join(f"{k}\0{v}\0" for k, v in sorted(files.items())), target, make)


def canonical_plant(model: str, actuator: str, n_links: int = 1):
    """The plant whose generated C serves every plant of this model, actuator and number of links.

    The C takes the parameters at run time, so only the structure (model, actuator, links)
    matters; one canonical set of defaults keeps one cached build per structure. A rotary chain's
    defaults are the ``double`` preset's (the ``qube2``'s with a motor), their links repeated or
    dropped to ``n_links`` (`furutagen.model.plant.params_for_links`).
    """
    from furutagen.model.params import PRESETS
    from furutagen.model.plant import make_plant, params_for_links

    preset = "qube2" if actuator == "dcmotor" else "paper"
    if n_links == 1:
        return make_plant(model, preset=preset)
    preset = preset if actuator == "dcmotor" else "double"
    params, _ = params_for_links(PRESETS[preset], n_links)
    return make_plant(model, params=params, actuator=actuator, preset=preset)


def bind(path):
    """A ctypes handle of a built library at ``path`` with the argument types set."""
    lib = ctypes.CDLL(str(path))
    dbl = ctypes.POINTER(ctypes.c_double)
    seg_fn = [ctypes.POINTER(ctypes.c_double), ctypes.c_double, ctypes.c_double, ctypes.POINTER(_Segment),
              dbl, dbl, ctypes.c_int, dbl, ctypes.POINTER(_Options), ctypes.POINTER(_Stats),
              ctypes.c_char_p, ctypes.c_size_t]
    for name in ("furuta_idas_segment", "furuta_dopri_segment", "furuta_rk4_segment"):
        getattr(lib, name).argtypes = seg_fn
        getattr(lib, name).restype = ctypes.c_int
    lib.furuta_simulate.argtypes = [dbl, dbl, ctypes.POINTER(_Torque), ctypes.c_double, ctypes.c_int,
                                    ctypes.POINTER(_Options), dbl, ctypes.POINTER(_Stats),
                                    ctypes.c_char_p, ctypes.c_size_t]
    lib.furuta_simulate.restype = ctypes.c_int
    lng = ctypes.POINTER(ctypes.c_long)
    lib.furuta_simulate_many.argtypes = [ctypes.c_long, dbl, dbl, ctypes.POINTER(_Torque), ctypes.c_double,
                                         ctypes.c_int, ctypes.POINTER(_Options), lng, ctypes.c_long, dbl,
                                         dbl, dbl, ctypes.POINTER(_Stats), ctypes.POINTER(ctypes.c_int),
                                         ctypes.c_char_p, ctypes.c_size_t]
    lib.furuta_simulate_many.restype = ctypes.c_long
    lib.furuta_fd.argtypes = [dbl, ctypes.c_double, dbl, dbl]
    lib.furuta_energy.argtypes = [dbl, dbl]
    lib.furuta_energy.restype = ctypes.c_double
    lib.furuta_energy_rows.argtypes = [dbl, ctypes.c_long, dbl, dbl]
    lib.furuta_energy_rows.restype = None
    lib.furuta_actuator.argtypes = [dbl, ctypes.c_double, dbl, dbl, dbl]
    if lib.furuta_check_work() != 0:
        raise FurutaError("generated C: CasADi work arrays larger than compiled in")
    return lib


@lru_cache(maxsize=None)
def load(model: str = "paper", actuator: str = "torque", n_links: int = 1):
    """The ctypes handle of the generated library for ``model``, ``actuator`` and ``n_links``.

    Warm (a run in any process recorded where this library lives, `furutagen.model.modelcache`): bind
    it directly, with no derivation and no code generation. Cold: generate, compile into the
    content-hash cache, and record it.
    """
    from furutagen.model import modelcache
    from furutagen.codegen import generate

    recorded = modelcache.recorded_c_library(model, actuator, n_links)
    if recorded is not None:
        try:
            return bind(recorded)
        except (OSError, FurutaError):
            pass   # a stale or broken record: build again
    links = "" if n_links == 1 else f", {n_links} links"
    modelcache.say(f"deriving the {model} model and generating and compiling its C library ({actuator}{links}) "
                   "(cached for next time)")
    path = build_library(generate(canonical_plant(model, actuator, n_links)))
    lib = bind(path)
    modelcache.record_c_library(model, actuator, path, n_links)
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class CEngine:
    """Engine for `furutagen.sim.simulation.simulate`: one generated-C call per torque segment."""

    def __init__(self, plant, rtol: float, atol: float, max_steps: int,
                 method: str = "idas", dt: float = 1e-3):
        if method not in C_METHODS:
            raise InputError(f"unknown method {method!r} for the c engine; choose from {', '.join(C_METHODS)}")
        self.lib = load(plant.model, plant.actuator, plant.n_links)   # warm: no derivation, no generation
        self.nx = plant.nx
        self.fn = getattr(self.lib, f"furuta_{method}_segment")
        self.p = np.array(plant.params.vector(), dtype=float)
        self.opt = _Options(C_METHODS[method], rtol, atol, dt, max_steps)

    def integrate(self, x, a, b, seg, times):
        x = np.array(x, dtype=float)
        times = np.ascontiguousarray(times, dtype=float)
        out = np.zeros((max(len(times), 1), self.nx))
        s = _Segment(seg.start, seg.end, seg.offset, seg.amp, seg.freq)
        stats = _Stats()
        err = ctypes.create_string_buffer(512)
        rc = self.fn(_ptr(x), a, b, ctypes.byref(s), _ptr(self.p), _ptr(times), len(times), _ptr(out),
                     ctypes.byref(self.opt), ctypes.byref(stats), err, len(err))
        if rc != 0:
            raise SolverError(f"c engine: {err.value.decode(errors='replace')}")
        return out[: len(times)], x, {"steps": stats.steps, "rhs_evals": stats.rhs_evals,
                                      "jacobian_evals": stats.jac_evals,
                                      "error_test_failures": stats.rejected}


@lru_cache(maxsize=None)
def controller_struct_type(nx: int = 4):
    """The ctypes mirror of furuta_controller in furuta_control.h (double precision build) for a
    plant of ``nx`` states: its arrays are sized by the header (``K[FURUTA_NX]``, ``Ad[FURUTA_NX *
    FURUTA_NX]``, ``L[FURUTA_NX * FURUTA_NQ]``, ...), so each size is its own struct type."""
    nq = nx // 2
    d = ctypes.c_double
    fields = [("kind", ctypes.c_int), ("dt", d), ("K", d * nx),
              ("energy_gain", d), ("swing_limit", d), ("centre_gain", d), ("centre_damping", d),
              ("catch_angle", d), ("release_angle", d), ("catch_energy", d), ("accel_limit", d),
              ("energy_ref", d), ("encoder_counts", ctypes.c_long), ("cutoff_hz", d),
              ("estimator", ctypes.c_int), ("Ad", d * (nx * nx)), ("Bd", d * nx), ("L", d * (nx * nq)),
              ("ff_amplitude", d), ("ff_width", d), ("start_rate", d), ("start_band", d),
              ("Qd", d * (nx * nx)), ("Rq", d * nq),
              # FURUTA_CTRL_EXTERNAL (the generated NMPC, the TVLQR): addresses of its hooks, this process only
              ("external_reset", ctypes.c_void_p), ("external_step", ctypes.c_void_p),
              ("external_ctx", ctypes.c_void_p)]
    return type(f"_Controller{nx}", (ctypes.Structure,), {"_fields_": fields, "__doc__": controller_struct_type.__doc__})


#: The single pendulum's (four states).
_Controller = controller_struct_type(4)


def c_controller(controller, encoders, estimator=None, samples=None, nx: int = 4):
    """The C struct of a furutagen LQR or swing-up controller (same settings, same semantics),
    with its friction feedforward and, for ``estimator.kind == "kalman"``, the filter's matrices.
    A controller with ``external_hooks(samples)`` (the generated NMPC, the TVLQR) becomes kind 2:
    the C loop calls its C through those addresses (valid in this process only). ``nx``: the
    plant's states (the struct's sizes; a chain's LQR only, on the true state)."""
    kind = {"lqr": 0, "lqg": 0, "swingup": 1}.get(controller.kind)
    hooks = getattr(controller, "external_hooks", None)
    if hooks is not None and samples is not None:
        kind = 2
    if kind is None:
        raise InputError(f"the c engine runs the generated lqr and swingup controllers, not {controller.kind!r}")
    if nx != 4 and (kind == 1 or estimator is not None or encoders.counts):
        raise InputError("the energy swing-up, the encoders and the estimators are the single pendulum's: the c "
                         "engine runs a rotary chain's LQR (and trajectory) on the true state")
    x_eq = getattr(controller, "x_eq", None)
    if x_eq is not None and np.any(x_eq):       # the C law is u = -K wrap(x): about the all-up point
        raise InputError("the generated C's LQR is about the upright (all links up): an LQR designed --at another "
                         "equilibrium runs on the Python engines (idas, cvodes, scipy, pinocchio)")
    c = controller_struct_type(nx)(kind, float(controller.dt),
                                   (ctypes.c_double * nx)(*getattr(controller, "K", (0.0,) * nx)))
    if kind == 2:
        c.external_reset, c.external_step, c.external_ctx = hooks(samples)
    if kind == 1:
        s = controller.settings
        if getattr(s, "arm_bounded", False):     # the C loop has the classic law: never ignore the bound
            raise InputError("the swing-up's arm bound (arm_limit) runs on the Python engines (idas, scipy, "
                             "casadi), not --engine c")
        for name in ("energy_gain", "swing_limit", "centre_gain", "centre_damping", "catch_angle",
                     "release_angle", "catch_energy", "accel_limit", "energy_ref", "start_rate", "start_band"):
            setattr(c, name, float(getattr(s, name)))
    c.encoder_counts = int(encoders.counts or 0)
    c.cutoff_hz = float(encoders.cutoff_hz)
    ff = getattr(controller, "feedforward", None)
    if ff is not None:
        c.ff_amplitude, c.ff_width = float(ff.amplitude), float(ff.width)
    if estimator is not None:
        if estimator.kind not in ("kalman", "ekf"):
            raise InputError(f"the c engine runs the diff, kalman and ekf estimators, not {estimator.kind!r}")
        if not c.encoder_counts:
            raise InputError("an estimator needs --encoder-counts")
        if estimator.kind == "kalman":
            d = estimator.design
            c.estimator = 1
            c.Ad[:] = [float(v) for v in d.Ad.ravel()]
            c.Bd[:] = [float(v) for v in d.Bd.ravel()]
            c.L[:] = [float(v) for v in d.L.ravel()]
        else:
            if estimator.SUBSTEPS != EKF_SUBSTEPS:     # the generated prediction's RK4 steps
                raise InputError(f"the generated EKF predicts with {EKF_SUBSTEPS} RK4 steps per sample")
            c.estimator = 2
            c.Qd[:] = [float(v) for v in estimator.Qd.ravel()]
            c.Rq[:] = [float(v) for v in np.diag(estimator.R)]
    return c


def _bind_control(lib, nx: int = 4):
    dbl = ctypes.POINTER(ctypes.c_double)
    ctrl = ctypes.POINTER(controller_struct_type(nx))
    lib.furuta_closed_loop.argtypes = [dbl, dbl, ctrl, ctypes.c_double,
                                       ctypes.POINTER(_Options), dbl, dbl, ctypes.POINTER(ctypes.c_int),
                                       dbl, ctypes.POINTER(_Stats), ctypes.c_char_p, ctypes.c_size_t]
    lib.furuta_closed_loop.restype = ctypes.c_int
    lib.furuta_closed_loop_log.argtypes = [dbl, dbl, ctrl, ctypes.c_double,
                                           ctypes.POINTER(_Options), dbl, dbl, ctypes.POINTER(ctypes.c_int),
                                           dbl, dbl, dbl, ctypes.POINTER(_Stats), ctypes.c_char_p, ctypes.c_size_t]
    lib.furuta_closed_loop_log.restype = ctypes.c_int
    lib.furuta_closed_loop_samples.argtypes = [ctypes.c_double, ctypes.c_double]
    lib.furuta_closed_loop_samples.restype = ctypes.c_long
    return lib


def run_closed_loop(plant, controller, encoders, x0, t_final, method, rtol, atol, max_steps, step,
                    estimator=None):
    """The sampled loop of `furutagen.sim.closed_loop` in the generated C (``furuta_closed_loop_log``):
    the same controller, estimator and semantics (registered as the ``c`` closed-loop provider).
    Returns ``(X, U, modes, stats, extra)`` with ``extra`` = {"u_ff": (N,), "estimate": (N, nx)}:
    any number of links (the library and the struct sized by ``plant.nx``)."""
    nx = plant.nx
    lib = _bind_control(load(plant.model, plant.actuator, plant.n_links), nx)
    n = int(lib.furuta_closed_loop_samples(float(t_final), float(controller.dt))) + 1
    c = c_controller(controller, encoders, estimator, samples=n, nx=nx)
    opt = _Options(C_METHODS[method], rtol, atol, min(step, controller.dt), max_steps)
    X, U, xf, uff, xhat = np.zeros((n, nx)), np.zeros(n), np.zeros(nx), np.zeros(n), np.zeros((n, nx))
    modes = (ctypes.c_int * n)()
    st, err = _Stats(), ctypes.create_string_buffer(512)
    x0a, p = np.array(x0, dtype=float), np.array(plant.params.vector(), dtype=float)
    rc = lib.furuta_closed_loop_log(_ptr(x0a), _ptr(p), ctypes.byref(c), float(t_final), ctypes.byref(opt),
                                    _ptr(X), _ptr(U), modes, _ptr(uff), _ptr(xhat), _ptr(xf), ctypes.byref(st),
                                    err, len(err))
    if c.kind == 2:
        controller.collect_log()
    if rc != 0:
        raise SolverError(f"c engine closed loop: {err.value.decode(errors='replace')}")
    names = {0: "swing", 1: "catch"}
    if controller.kind == "swingup":
        mode = [names[m] for m in modes]
    elif c.kind == 2:       # an external controller says its modes (the tracker: track, then catch)
        mode = controller.sample_modes(n) if hasattr(controller, "sample_modes") else [controller.mode] * n
    else:
        mode = ["catch"] * n
    stats = {"steps": st.steps, "rhs_evals": st.rhs_evals, "jacobian_evals": st.jac_evals,
             "error_test_failures": st.rejected}
    return X, U, mode, stats, {"u_ff": uff, "estimate": xhat}


def _integrator(plant, rtol, atol, max_steps, method, dt):
    if plant.urdf_text is not None:
        plant = generated_plant_of(plant)
    return CEngine(plant, rtol, atol, max_steps, method or "idas", dt)


def generated_plant_of(plant):
    """``plant`` itself, or for a URDF plant the rigid model of its masses, lengths, inertias and
    damping (a URDF of the prototype's shape; as ``fmu --urdf`` builds), which the C can run."""
    if plant.urdf_text is None:
        return plant
    from furutagen.model.plant import rigid_plant_of_urdf
    from furutagen.model.urdf import parse_urdf

    try:
        return rigid_plant_of_urdf(parse_urdf(plant.urdf_text, "the URDF"), plant, "the URDF")
    except InputError as exc:
        raise InputError(f"the c engine runs the generated model: {exc} (--engine idas, cvodes, scipy or "
                         f"pinocchio run this URDF's own mechanics)") from None


def run_batch_chunk(task: dict) -> dict:
    """One chunk of `furutagen.sim.batch.simulate_batch`'s open-loop runs on the generated C, computed from the task alone (plain data:
    a thread here or a Dask worker elsewhere does the same). Returns the kept rows ``x`` (k, K, nx),
    ``energy`` (k, K), ``stats`` (k, 4) and ``failure`` (k,) — None or the C's reason."""
    n_links = int(task.get("n_links", 1))
    nx = 2 * (n_links + 1)
    lib = load(task["model"], task["actuator"], n_links)
    segs = (_Segment * len(task["segments"]))(*[_Segment(*s) for s in task["segments"]])
    c_torque = _Torque(len(task["segments"]), segs)
    opt = _Options(C_METHODS[task["method"]], task["rtol"], task["atol"], task["dt"], task["max_steps"])
    rows = np.ascontiguousarray(task["rows"], dtype=np.int_)
    X0, P = np.ascontiguousarray(task["X0"], dtype=float), np.ascontiguousarray(task["P"], dtype=float)
    k, n_rows = len(X0), len(rows)
    x = np.full((k, n_rows, nx), np.nan)
    energy = np.full((k, n_rows), np.nan) if task["with_energy"] else None
    work = np.zeros((int(task["points"]), nx))
    stats, rc = (_Stats * k)(), np.zeros(k, dtype=np.intc)
    errlen = 256
    err = ctypes.create_string_buffer(errlen * k)
    dbl = ctypes.POINTER(ctypes.c_double)
    # the whole chunk in one C call: the GIL is released for all of it, so threads scale even
    # when each run is far shorter than a Python-side call
    lib.furuta_simulate_many(
        k, X0.ctypes.data_as(dbl), P.ctypes.data_as(dbl), ctypes.byref(c_torque), float(task["t_final"]),
        int(task["points"]), ctypes.byref(opt), rows.ctypes.data_as(ctypes.POINTER(ctypes.c_long)), n_rows,
        work.ctypes.data_as(dbl), x.ctypes.data_as(dbl),
        None if energy is None else energy.ctypes.data_as(dbl), stats,
        rc.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), err, errlen)
    failure: list = [None] * k
    for i in np.flatnonzero(rc):
        x[i] = np.nan          # C leaves a failed run's rows alone: they stay "not computed"
        failure[i] = err.raw[i * errlen:(i + 1) * errlen].split(b"\0", 1)[0].decode(errors="replace")
    if energy is None:
        energy = np.full((k, n_rows), np.nan)
    return {"x": x, "energy": energy,
            "stats": np.frombuffer(stats, dtype=np.dtype(ctypes.c_long)).reshape(k, 4).astype(np.int64),
            "failure": failure}


engines.register("open_loop", "c", _integrator)
engines.register("batch", "c", run_batch_chunk)
engines.register("closed_loop", "c", run_closed_loop)
