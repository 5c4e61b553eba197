"""One chunk of closed-loop runs on the generated C: the task is plain data, so any process
(a thread here, a Dask worker elsewhere) computes it the same way from the task alone."""
from __future__ import annotations

import ctypes

import numpy as np


def controller_task(controller, encoders, estimator=None) -> dict:
    """The controller as plain data (the fields of the C struct furuta_controller)."""
    from furutagen.codegen.engine import c_controller

    c = c_controller(controller, encoders, estimator)
    return {name: (list(v) if isinstance(v, ctypes.Array) else v)
            for name, v in ((name, getattr(c, name)) for name, _ in c._fields_)}


def controller_struct(fields: dict):
    """The C struct furuta_controller back from `controller_task`'s plain data."""
    from furutagen.codegen.engine import _Controller

    c = _Controller()
    for name, value in fields.items():
        if isinstance(value, list):
            getattr(c, name)[:] = value
        else:
            setattr(c, name, value)
    return c


def run_closed_loop_chunk(task: dict) -> dict:
    """``task``: model, actuator, controller (dict), t_final, method, rtol, atol, step, max_steps,
    X0 (k, 4), P (k, 19) — one run per row. Returns final (k, 4), peak_u (k,), catch_time (k,)
    (NaN when not caught by the swing-up's LQR at the end), rc (k,) the C return codes."""
    from furutagen.codegen.engine import C_METHODS, _Options, _ptr, _Stats, _bind_control, load
    from furutagen.sim.simulation import sample_times

    lib = _bind_control(load(task["model"], task["actuator"]))
    c = controller_struct(task["controller"])
    opt = _Options(C_METHODS[task["method"]], task["rtol"], task["atol"], task["step"], task["max_steps"])
    X0 = np.ascontiguousarray(task["X0"], dtype=float)
    P = np.ascontiguousarray(task["P"], dtype=float)
    k = max(len(X0), len(P))
    samples = int(lib.furuta_closed_loop_samples(float(task["t_final"]), float(c.dt)))
    U = np.zeros(samples + 1)
    modes = (ctypes.c_int * (samples + 1))()
    final = np.zeros((k, 4))
    peak = np.zeros(k)
    catch = np.full(k, np.nan)
    rcs = np.zeros(k, dtype=np.int32)
    st = _Stats()
    err = ctypes.create_string_buffer(256)
    times = sample_times(float(task["t_final"]), float(c.dt))
    for i in range(k):
        x0 = X0[i if len(X0) > 1 else 0]
        p = P[i if len(P) > 1 else 0]
        xf = np.zeros(4)
        rc = lib.furuta_closed_loop(_ptr(np.ascontiguousarray(x0)), _ptr(np.ascontiguousarray(p)), ctypes.byref(c),
                                    float(task["t_final"]), ctypes.byref(opt), None, _ptr(U), modes, _ptr(xf),
                                    ctypes.byref(st), err, len(err))
        rcs[i] = rc
        final[i] = xf
        peak[i] = float(np.max(np.abs(U))) if rc == 0 else np.nan
        m = np.frombuffer(modes, dtype=np.int32)
        if rc == 0 and task["controller"]["kind"] == 1 and m[-1] == 1:
            swings = np.nonzero(m == 0)[0]
            catch[i] = times[swings[-1] + 1] if len(swings) else 0.0
    return {"final": final, "peak_u": peak, "catch_time": catch, "rc": rcs}


class _BasinRules(ctypes.Structure):
    """Mirror of furuta_basin_rules in furuta_basin.h (double precision build)."""

    _fields_ = [("enabled", ctypes.c_int), ("P", ctypes.c_double * 16), ("caught_level", ctypes.c_double),
                ("far_level", ctypes.c_double), ("decay", ctypes.c_double), ("spin_rate", ctypes.c_double), ("spin_hold", ctypes.c_double),
                ("saturated_hold", ctypes.c_double)]


def _bind_basin(lib):
    from furutagen.codegen.engine import _Controller, _Options, _Stats

    if getattr(lib, "_basin_bound", False):
        return lib
    dbl = ctypes.POINTER(ctypes.c_double)
    ints = ctypes.POINTER(ctypes.c_int)
    lib.furuta_basin_runs.argtypes = [ctypes.c_long, dbl, dbl, ctypes.POINTER(_Controller), ctypes.c_double,
                                      ctypes.POINTER(_Options), ctypes.POINTER(_BasinRules), dbl, dbl, ints,
                                      ints, ctypes.POINTER(_Stats), ctypes.c_char_p, ctypes.c_size_t]
    lib.furuta_basin_runs.restype = ctypes.c_long
    lib._basin_bound = True
    return lib


def run_basin_chunk(task: dict) -> dict:
    """``task``: model, actuator, controller (dict), t_final, method (dopri|rk4), rtol, atol, step,
    max_steps, X0 (k, 4), P (19,) one parameter vector, rules (dict: P (4, 4), caught_level,
    far_level, decay, spin_rate, spin_hold, saturated_hold; None: every run to t_final) — one C call for the whole chunk.

    Returns final (k, 4) the state where each run stopped, t_stop (k,), decision (k,) int
    (0 ran to t_final, 1 caught early, 2 fallen early, 3 saturated too long), rc (k,) the C return codes."""
    from furutagen.codegen.engine import C_METHODS, _Options, _ptr, _Stats, load
    from furutagen.core.errors import InputError

    lib = _bind_basin(load(task["model"], task["actuator"]))
    c = controller_struct(task["controller"])
    opt = _Options(C_METHODS[task["method"]], task["rtol"], task["atol"], task["step"], task["max_steps"])
    rules = _BasinRules()
    spec = task.get("rules")
    if spec is not None:
        rules.enabled = 1
        rules.P = (ctypes.c_double * 16)(*np.asarray(spec["P"], dtype=float).ravel())
        rules.caught_level = float(spec["caught_level"])
        rules.far_level = float(spec["far_level"])
        rules.decay = float(spec["decay"])
        rules.spin_rate = float(spec["spin_rate"])
        rules.spin_hold = float(spec["spin_hold"])
        rules.saturated_hold = float(spec.get("saturated_hold", 0.0))
    X0 = np.ascontiguousarray(task["X0"], dtype=float)
    p = np.ascontiguousarray(np.ravel(task["P"]), dtype=float)
    k = len(X0)
    final = np.zeros((k, 4))
    t_stop = np.zeros(k)
    decision = np.zeros(k, dtype=np.int32)
    rcs = np.zeros(k, dtype=np.int32)
    ip = ctypes.POINTER(ctypes.c_int)
    st = _Stats()
    err = ctypes.create_string_buffer(256)
    n = lib.furuta_basin_runs(k, _ptr(X0), _ptr(p), ctypes.byref(c), float(task["t_final"]), ctypes.byref(opt),
                              ctypes.byref(rules), _ptr(final), _ptr(t_stop), decision.ctypes.data_as(ip),
                              rcs.ctypes.data_as(ip), ctypes.byref(st), err, len(err))
    if n < 0:
        raise InputError(err.value.decode(errors="replace"))
    return {"final": final, "t_stop": t_stop, "decision": decision, "rc": rcs, "rhs_evals": int(st.rhs_evals)}
