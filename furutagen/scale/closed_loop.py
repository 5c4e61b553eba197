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


def run_closed_loop_chunk(task: dict) -> dict:
    """``task``: model, actuator, controller (dict), t_final, method, rtol, atol, step, max_steps,
    X0 (k, 4), P (k, 19) — one run per row. Returns final (k, 4), peak_u (k,), catch_time (k,)
    (NaN when not caught by the swing-up's LQR at the end), rc (k,) the C return codes."""
    from furutagen.codegen.engine import C_METHODS, _Controller, _Options, _ptr, _Stats, _bind_control, load
    from furutagen.sim.simulation import sample_times

    lib = _bind_control(load(task["model"], task["actuator"]))
    c = _Controller()
    for name, value in task["controller"].items():
        if isinstance(value, list):
            getattr(c, name)[:] = value
        else:
            setattr(c, name, value)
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
