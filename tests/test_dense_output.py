"""Dense output of the generated explicit integrators.

DOPRI5 steps by its tolerance only and interpolates the outputs with its 4th-order continuous
extension; RK4 takes fixed steps of (at most) ``dt`` and interpolates by cubic Hermite. So the
steps, and the state at the end of each segment, do not depend on the output grid.
"""
import ctypes
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from furutagen import codegen
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]
TIMEOUT = 300


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("dense")
    codegen.write(d, codegen.generate())
    proc = subprocess.run(["make", "-s", "-C", str(d), "furuta_sim", "libfuruta.so"], capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    return d


def sim(d: Path, *args):
    proc = subprocess.run([str(d / "furuta_sim"), *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT)
    return proc


def table(proc) -> np.ndarray:
    assert proc.returncode == 0, proc.stderr
    return np.loadtxt(proc.stdout.splitlines()[1:], delimiter=",", ndmin=2)


def steps(proc) -> tuple:
    words = proc.stderr.strip().splitlines()[-1].split()   # a long run says its estimate first
    return int(words[1]), int(words[3])   # "furuta_sim: N steps, M rhs/residual evaluations, ..."


def tail(proc) -> str:
    return proc.stdout.rstrip("\n").rsplit("\n", 1)[-1]


@pytest.fixture(scope="module")
def reference():
    return simulate(engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13, points=5001)


def test_dopri_interpolated_outputs_meet_1e6(built, reference):
    X = table(sim(built, "--method", "dopri", "--points", "5001"))
    assert np.max(np.abs(X[:, 1:5] - reference.x)) <= 1e-6


@pytest.mark.parametrize("rtol", ["1e-6", "1e-8"])
def test_dopri_interpolant_is_as_good_as_the_steps(built, reference, rtol):
    """At matched tolerance the interpolated rows are no worse than ~10x the step ends' error."""
    dense = table(sim(built, "--method", "dopri", "--rtol", rtol, "--atol", rtol, "--points", "5001"))
    err_all = np.max(np.abs(dense[:, 1:5] - reference.x))
    err_end = np.max(np.abs(dense[-1, 1:5] - reference.x[-1]))
    assert err_all <= 10 * max(err_end, float(rtol))


@pytest.mark.parametrize("method", ["dopri", "rk4"])
def test_steps_and_final_state_do_not_depend_on_the_output_grid(built, method):
    runs = [sim(built, "--method", method, "--points", n) for n in (2, 11, 1001, 100001)]
    counts = [steps(p) for p in runs]
    assert len({n for n, _ in counts}) == 1
    # dopri's interpolant needs no evaluation; rk4's one f(x(b)) per segment with outputs inside
    # its last step (2 segments here)
    evals = [e for _, e in counts]
    assert max(evals) - min(evals) <= (0 if method == "dopri" else 2)
    assert len({tail(p).split(",", 1)[1] for p in runs}) == 1   # the final row, bit for bit


def test_dopri_paper_experiment_needs_few_steps(built):
    n, _ = steps(sim(built, "--method", "dopri"))
    assert n < 700   # it stepped onto each of the 1001 outputs before (1066 steps)


def test_a_million_output_points(built, reference):
    proc = subprocess.run([str(built / "furuta_sim"), "--method", "dopri", "--points", "1000001"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split(b"\n")
    assert len(lines) == 1000001 + 2 and lines[-1] == b""
    last = np.array([float(v) for v in lines[-2].split(b",")[1:5]])
    assert np.max(np.abs(last - reference.final_state)) <= 1e-6


def test_t_final_5000_with_the_default_step_budget(built):
    proc = sim(built, "--method", "dopri", "--t-final", "5000", "--points", "11")
    X = table(proc)
    assert X.shape == (11, 8) and X[-1, 0] == 5000 and np.all(np.isfinite(X))
    n, _ = steps(proc)
    assert n > 500_000   # past the old default budget


def test_python_simulate_t_final_5000_with_the_default_step_budget():
    # the same default budget from Python: the c engine's dopri needs about 6e5 steps here
    r = simulate(preset_plant("paper"), t_final=5000.0, points=11, engine="c", method="dopri")
    assert r.t[-1] == 5000.0 and np.all(np.isfinite(r.x)) and r.stats["steps"] > 500_000


def test_budget_counts_steps_not_outputs(built):
    n, _ = steps(sim(built, "--method", "dopri", "--points", "2"))
    # the longer segment needs most of the n steps: a budget of n passes whatever the grid ...
    assert sim(built, "--method", "dopri", "--points", "200001", "--max-steps", n).returncode == 0
    # ... and a budget far below it fails with the reason
    proc = sim(built, "--method", "dopri", "--points", "2", "--max-steps", n // 4)
    assert proc.returncode == 1 and "steps" in proc.stderr


def test_rk4_interpolated_outputs(built, reference):
    X = table(sim(built, "--method", "rk4", "--points", "5001"))     # 1 ms steps, 1 ms outputs
    assert np.max(np.abs(X[:, 1:5] - reference.x)) <= 1e-4
    odd = simulate(engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13, points=3333)
    Y = table(sim(built, "--method", "rk4", "--points", "3333"))     # outputs between the steps
    assert np.max(np.abs(Y[:, 1:5] - odd.x)) <= 1e-4


def test_rk4_step_count_is_set_by_dt(built):
    # [0, 0.2] and [0.2, 5] at dt = 1 ms: 200 + 4800 steps, whatever the grid
    assert steps(sim(built, "--method", "rk4", "--points", "7"))[0] == 5000
    assert steps(sim(built, "--method", "rk4", "--dt", "0.0007", "--points", "7"))[0] == 286 + 6858


@pytest.mark.parametrize("fn", ["furuta_dopri_segment", "furuta_rk4_segment"])
def test_an_output_at_the_segment_end_is_the_end_state(built, fn):
    """The control loop asks for one output, at b: it must be the state the segment ends in."""
    from furutagen.codegen.engine import _Options, _Segment, _Stats

    lib = ctypes.CDLL(str(built / "libfuruta.so"))
    dbl = ctypes.POINTER(ctypes.c_double)
    p = np.array(preset_plant("paper").params.vector())
    for a, b in ((0.0, 0.002), (0.3, 0.3 + 1e-3 / 3), (1.0, 2.7)):
        x = np.array([0.1, 3.0, 0.5, -0.2])
        times = np.array([b])
        out = np.full((1, 4), np.nan)
        err = ctypes.create_string_buffer(256)
        rc = getattr(lib, fn)(x.ctypes.data_as(dbl), ctypes.c_double(a), ctypes.c_double(b),
                              ctypes.byref(_Segment(0.0, math.inf, 0.1, 0.05, 2.0)), p.ctypes.data_as(dbl),
                              times.ctypes.data_as(dbl), 1, out.ctypes.data_as(dbl),
                              ctypes.byref(_Options(1, 1e-9, 1e-9, 1e-3, 100000)), ctypes.byref(_Stats()),
                              err, len(err))
        assert rc == 0, err.value
        assert np.array_equal(out[0], x)


def test_python_c_engine_matches_furuta_sim(built):
    X = table(sim(built, "--method", "dopri", "--points", "777"))
    r = simulate(engine="c", method="dopri", points=777)
    assert np.array_equal(r.x, X[:, 1:5])
