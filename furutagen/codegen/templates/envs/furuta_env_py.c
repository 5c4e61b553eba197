/* @@BANNER@@ */
/*
 * furuta_env_py.c - the single environment's step as a CPython function (module
 * furuta_envstep), so that a step through gymnasium.make costs one Python call into C:
 *
 *   step(context_address, action) -> (obs, reward, terminated, truncated, info)
 *
 * It does what furutagen.envs.furuta.FurutaEnv.step does with ctypes (the fallback when no
 * Python headers are installed; tests compare the two): furuta_env_run on the context, a new
 * float32 observation array and a new float64 state array per step (furuta_env_run writes into
 * them), and the info dict {state, time, voltage, tau, energy, mode[, termination | truncation]}.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include "furuta_env.h"

static PyObject *k_state, *k_time, *k_voltage, *k_tau, *k_energy, *k_mode, *k_termination, *k_truncation;
static PyObject *s_balance, *s_swing, *s_time_limit, *s_reasons[4];

static int action_value(PyObject *action, double *u) {
    PyObject *item;
    if (PyArray_Check(action) && PyArray_SIZE((PyArrayObject *)action) >= 1) {
        PyArrayObject *a = (PyArrayObject *)action;
        if (PyArray_TYPE(a) == NPY_FLOAT32 && PyArray_NDIM(a) == 1) {
            *u = (double)*(const float *)PyArray_GETPTR1(a, 0);
            return 0;
        }
        if (PyArray_TYPE(a) == NPY_FLOAT64 && PyArray_NDIM(a) == 1) {
            *u = *(const double *)PyArray_GETPTR1(a, 0);
            return 0;
        }
    }
    item = PySequence_Check(action) ? PySequence_GetItem(action, 0) : NULL;
    if (item) {
        *u = PyFloat_AsDouble(item);
        Py_DECREF(item);
    } else {
        PyErr_Clear();
        *u = PyFloat_AsDouble(action);
    }
    return (*u == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    furuta_env *e;
    double u;
    npy_intp dims[1];
    PyObject *obs, *state, *info, *v;
    int code, truncated;
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "step(context_address, action)");
        return NULL;
    }
    e = (furuta_env *)PyLong_AsVoidPtr(args[0]);
    if (!e && PyErr_Occurred()) return NULL;
    if (action_value(args[1], &u) != 0) return NULL;
    if (u != u) {
        PyErr_SetString(PyExc_ValueError, "the action is NaN");
        return NULL;
    }
    dims[0] = e->angles ? 4 : 6;
    obs = PyArray_SimpleNew(1, dims, NPY_FLOAT32);
    dims[0] = FURUTA_NX;
    state = PyArray_SimpleNew(1, dims, NPY_FLOAT64);
    info = PyDict_New();
    if (!obs || !state || !info) goto fail;
    e->obs = (float *)PyArray_DATA((PyArrayObject *)obs);
    e->states = (furuta_real *)PyArray_DATA((PyArrayObject *)state);
    e->row = 0;
    code = furuta_env_run(e, u);
    e->obs = NULL;
    e->states = NULL;
    e->steps++;
    truncated = code == FURUTA_ENV_RUNNING && e->steps >= e->max_steps;
    if (PyDict_SetItem(info, k_state, state) < 0) goto fail;
#define SET_FLOAT(key, value)                                                  \
    v = PyFloat_FromDouble(value);                                             \
    if (!v || PyDict_SetItem(info, key, v) < 0) { Py_XDECREF(v); goto fail; } \
    Py_DECREF(v);
    SET_FLOAT(k_time, e->steps * e->dt)
    SET_FLOAT(k_voltage, e->aux[4])
    SET_FLOAT(k_tau, e->aux[5])
    SET_FLOAT(k_energy, e->aux[6])
#undef SET_FLOAT
    if (PyDict_SetItem(info, k_mode, fabs(e->aux[7]) <= e->mode_band ? s_balance : s_swing) < 0) goto fail;
    if (code != FURUTA_ENV_RUNNING && PyDict_SetItem(info, k_termination, s_reasons[code]) < 0) goto fail;
    if (truncated && PyDict_SetItem(info, k_truncation, s_time_limit) < 0) goto fail;
    Py_DECREF(state);
    return Py_BuildValue("(NdNNN)", obs, (double)e->aux[8], PyBool_FromLong(code != FURUTA_ENV_RUNNING),
                         PyBool_FromLong(truncated), info);
fail:
    Py_XDECREF(obs);
    Py_XDECREF(state);
    Py_XDECREF(info);
    return NULL;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL,
     "step(context_address, action) -> (obs, reward, terminated, truncated, info)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "furuta_envstep",
                                    "furutagen's single-environment step in C (furuta_env_py.c)", -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_furuta_envstep(void) {
    import_array();
    k_state = PyUnicode_InternFromString("state");
    k_time = PyUnicode_InternFromString("time");
    k_voltage = PyUnicode_InternFromString("voltage");
    k_tau = PyUnicode_InternFromString("tau");
    k_energy = PyUnicode_InternFromString("energy");
    k_mode = PyUnicode_InternFromString("mode");
    k_termination = PyUnicode_InternFromString("termination");
    k_truncation = PyUnicode_InternFromString("truncation");
    s_balance = PyUnicode_InternFromString("balance");
    s_swing = PyUnicode_InternFromString("swing");
    s_time_limit = PyUnicode_InternFromString("time_limit");
    s_reasons[0] = PyUnicode_InternFromString("running");
    s_reasons[FURUTA_ENV_NONFINITE] = PyUnicode_InternFromString("non_finite");
    s_reasons[FURUTA_ENV_ARM] = PyUnicode_InternFromString("arm_limit");
    s_reasons[FURUTA_ENV_FELL] = PyUnicode_InternFromString("pendulum_fell");
    return PyModule_Create(&module);
}
