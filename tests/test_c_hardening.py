"""Hardening of the generated C: exit codes, step budgets, breakpoints, input grammar, sanitizers.

Exit codes of furuta_sim: 0 ok, 1 solver failure (a non-finite state, an exhausted step budget,
an output write error), 2 bad flags or input; every failure says why in one line on stderr.
Most cases run on a build under AddressSanitizer and UndefinedBehaviorSanitizer (gcc's
``undefined`` leaves out float-to-integer overflow, so it is asked for by name), and every run
asserts that no sanitizer report appeared.
"""
import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from furutagen import codegen
from furutagen.core.errors import InputError
from furutagen.model.plant import preset_plant
from furutagen.sim.torque import parse_torque

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]
SANITIZE = ("CFLAGS=-O1 -g -fsanitize=address,undefined,float-cast-overflow "
            "-fno-sanitize-recover=all -fno-omit-frame-pointer")
SAN_REPORT = ("runtime error", "AddressSanitizer", "LeakSanitizer", "UndefinedBehaviorSanitizer")
TIMEOUT = 120


def _build(tmp: Path, plant=None, single=False, sanitize=True, target="furuta_sim") -> Path:
    codegen.write(tmp, codegen.generate(plant, single=single))
    flags = SANITIZE if sanitize else "CFLAGS=-O1 -g"
    proc = subprocess.run(["make", "-s", "-C", str(tmp), flags, target], capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    return tmp


@pytest.fixture(scope="module")
def san(tmp_path_factory):
    """furuta_sim of the default (torque) variant under ASan + UBSan."""
    return _build(tmp_path_factory.mktemp("san"))


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """libfuruta.so of the default variant (no sanitizer: it is loaded into this process)."""
    d = _build(tmp_path_factory.mktemp("lib"), sanitize=False, target="libfuruta.so")
    return ctypes.CDLL(str(d / "libfuruta.so"))


def sim(d: Path, *args, stdout=subprocess.PIPE):
    proc = subprocess.run([str(d / "furuta_sim"), *map(str, args)], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=TIMEOUT)
    for word in SAN_REPORT:
        assert word not in proc.stderr, proc.stderr
    return proc


def failed(proc, code: int, *words):
    """Exit ``code``, nothing on stdout, one line on stderr that names ``words``."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert not (proc.stdout or "").strip(), proc.stdout[:200]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def rows(proc) -> np.ndarray:
    assert proc.returncode == 0, proc.stderr
    X = np.loadtxt(proc.stdout.splitlines()[1:], delimiter=",", ndmin=2)
    assert np.all(np.isfinite(X))
    return X


# ---- 1. step budgets, float-to-integer overflow, non-finite states, output errors ----

def test_rk4_tiny_dt_is_refused_as_bad_input(san):
    failed(sim(san, "--method", "rk4", "--dt", "1e-300"), 2, "--dt")


def test_rk4_honours_the_step_budget(san):
    failed(sim(san, "--method", "rk4", "--dt", "1e-7", "--max-steps", "1000"), 1, "rk4", "steps")


def test_rk4_segment_with_a_tiny_dt_fails_without_overflow(lib):
    """The library call itself (no flag checks in front): dt = 1e-300 exhausts the budget."""
    from furutagen.codegen.engine import _Options, _Segment, _Stats

    dbl = ctypes.POINTER(ctypes.c_double)
    x = np.array([0.0, 3.0, 0.0, 0.0])
    times = np.array([0.5, 1.0])
    out = np.full((2, 4), np.nan)
    err = ctypes.create_string_buffer(512)
    p = np.array(preset_plant("paper").params.vector())
    rc = lib.furuta_rk4_segment(x.ctypes.data_as(dbl), ctypes.c_double(0.0), ctypes.c_double(1.0),
                                ctypes.byref(_Segment(0.0, math.inf, 0.0, 0.0, 0.0)), p.ctypes.data_as(dbl),
                                times.ctypes.data_as(dbl), 2, out.ctypes.data_as(dbl),
                                ctypes.byref(_Options(2, 1e-9, 1e-9, 1e-300, 1000)), ctypes.byref(_Stats()),
                                err, len(err))
    assert rc != 0 and b"steps" in err.value


@pytest.mark.parametrize("args", [["--t-final", "1e308"], ["--t-final", "1e7"], ["--t-final", "inf"]])
def test_huge_t_final_is_bad_input(san, args):
    failed(sim(san, "--method", "rk4", *args), 2, "--t-final")


def test_furuta_simulate_refuses_a_grid_that_overflows(lib):
    from furutagen.codegen.engine import _Options, _Segment, _Stats, _Torque

    dbl = ctypes.POINTER(ctypes.c_double)
    seg = (_Segment * 1)(_Segment(0.0, math.inf, 0.0, 0.0, 0.0))
    x0 = np.array([0.0, 3.0, 0.0, 0.0])
    p = np.array(preset_plant("paper").params.vector())
    out = np.zeros((1001, 4))
    err = ctypes.create_string_buffer(512)
    lib.furuta_simulate.argtypes = [dbl, dbl, ctypes.POINTER(_Torque), ctypes.c_double, ctypes.c_int,
                                    ctypes.POINTER(_Options), dbl, ctypes.POINTER(_Stats),
                                    ctypes.c_char_p, ctypes.c_size_t]
    rc = lib.furuta_simulate(x0.ctypes.data_as(dbl), p.ctypes.data_as(dbl), ctypes.byref(_Torque(1, seg)),
                             1e308, 1001, ctypes.byref(_Options(2, 1e-9, 1e-9, 1e-3, 1000)),
                             out.ctypes.data_as(dbl), ctypes.byref(_Stats()), err, len(err))
    assert rc != 0 and err.value


@pytest.mark.parametrize("method", ["idas", "dopri", "rk4"])
def test_a_non_finite_state_is_a_solver_failure(san, method):
    failed(sim(san, "--method", method, "--torque", "pulse:1e300:0.2"), 1, "solver failure")


def test_write_error_on_stdout_is_exit_1(san):
    with open("/dev/full", "w") as full:
        proc = sim(san, "--points", "11", "--t-final", "0.1", stdout=full)
    failed(proc, 1, "writ")
    with open("/dev/full", "w") as full:
        assert sim(san, "--help", stdout=full).returncode == 1


def test_idas_failures_free_the_flag_name_and_print_one_line(san):
    """LeakSanitizer would report IDAGetReturnFlagName's string; SUNDIALS' own print is off."""
    line = failed(sim(san, "--method", "idas", "--max-steps", "3"), 1, "IDAS", "IDA_TOO_MUCH_WORK")
    assert "[IDAS ERROR]" not in line


@pytest.mark.parametrize("value", ["9223372036854775808", "18446744073709551617", "0", "-1",
                                   "1000000001", "1e3", "", "12x"])
def test_max_steps_out_of_range_is_bad_input(san, value):
    failed(sim(san, "--max-steps", value), 2, "--max-steps")


def test_max_steps_upper_bound_is_accepted(san):
    rows(sim(san, "--max-steps", "1000000000", "--points", "3", "--t-final", "0.01"))


@pytest.mark.parametrize("value", ["1,2,3,4,", ",1,2,3,4", "1,,2,3", "1,2,3", "1,2,3,4,5", "0x1p1,0,0,0",
                                   "1e7,0,0,0", "nan,0,0,0", "1,2,3,4 x"])
def test_x0_grammar(san, value):
    failed(sim(san, "--x0", value), 2, "--x0")


@pytest.mark.parametrize("spec", ["pulse:0x1p-2:0.1", "pulse:1:inf", "pulse:1:0.1:", "step:1:-1", "bogus:1:2"])
def test_bad_specs(san, spec):
    with pytest.raises(InputError):
        parse_torque(spec)
    failed(sim(san, "--torque", spec), 2)


# ---- CSV input: one grammar with furutagen.sim.torque._from_csv ----

CSV_CASES = {
    "plain": b"t,tau\n0,0.1\n0.5,0\n",
    "bom": b"\xef\xbb\xbft,tau\n0,0.1\n",
    "crlf": b"t,tau\r\n0,0.1\r\n0.5,0\r\n",
    "cr": b"t,tau\r0,0.1\r0.5,0\r",
    "quoted": b'"t","tau"\n"0","0.1"\n',
    "quote-at-eof": b't,tau\n0,"0.1',
    "quote-then-text": b't,tau\n0,"0.1"x\n',
    "quote-not-first": b't,tau\n0, "0.1"\n',
    "newline-in-quotes": b't,tau\n0,"0.\n1"\n',
    "blank-lines": b"\n t , tau \n\n  \n 0 , 0.1 \n,\n\t,\n",
    "unicode-blank-row": "t,tau\n0,1\n \u00a0,\u2028\n".encode(),
    "unicode-space-in-number": "t,tau\n0,\u00a01\u3000\n".encode(),
    "ascii-separator-blank-row": b"t,tau\n0,1\n\x1c,\x1d\n",
    "ascii-separator-in-number": b"t,tau\n0,1\x1c\n",
    "underscores": b"t,tau\n1_0,2_000.5\n",
    "double-underscore": b"t,tau\n1__0,2\n",
    "leading-underscore": b"t,tau\n_1,2\n",
    "underflow": b"t,tau\n0,1e-400\n1e-310,2\n",
    "forms": b"t,tau\n+0,.5\n5.,-0\n6e0,1E+1\n",
    "dot": b"t,tau\n0,.\n",
    "exp-only": b"t,tau\n0,e5\n",
    "exp-empty": b"t,tau\n0,1e\n",
    "hex": b"t,tau\n0,0x1p-2\n",
    "inf": b"t,tau\n0,inf\n",
    "nan": b"t,tau\n0,nan\n",
    "overflow": b"t,tau\n0,1e400\n",
    "nul": b"t,tau\n0,0.1\x00\n",
    "nul-blank-line": b"t,tau\n0,0.1\n\x00\n",
    "latin1": b"t,tau\n0,0.1\n0.5,\xff\n",
    "latin1-blank-row": b"t,tau\n0,0.1\n\xa0,\n",
    "overlong-utf8": b"t,tau\n0,0.1\n\xc0\xa0,\n",
    "surrogate-utf8": b"t,tau\n0,0.1\n\xed\xa0\x80,\n",
    "trailing-comma": b"t,tau\n0,0.1,\n",
    "one-column": b"t,tau\n0\n",
    "header-t-u": b"t,u\n0,0.1\n",
    "header-t-V": b"t,V\n0,0.1\n",
    "header-extra": b"t,tau,x\n0,0.1\n",
    "only-header": b"t,tau\n",
    "empty": b"",
    "whitespace": b" \n\t\n",
    "not-increasing": b"t,tau\n0,1\n0,2\n",
    "negative-time": b"t,tau\n-1,1\n",
    "long-line-of-spaces": b"t,tau\n0," + b" " * 300 + b"0.1\n",
    "long-number": b"t,tau\n0,0.1" + b"0" * 1000 + b"\n",
    "field-over-limit": b"t,tau\n0,0.1" + b"0" * 131072 + b"\n",
    "field-at-limit": b"t,tau\n0,0.1" + b"0" * 131069 + b"\n",
}


@pytest.mark.parametrize("name", sorted(CSV_CASES))
def test_csv_reader_accepts_what_python_accepts(san, tmp_path, name):
    path = tmp_path / "u.csv"
    path.write_bytes(CSV_CASES[name])
    try:
        parse_torque(f"csv:{path}")
        python_ok = True
    except InputError:
        python_ok = False
    proc = sim(san, "--torque", f"csv:{path}", "--method", "rk4", "--t-final", "0.01", "--points", "2")
    if python_ok:
        rows(proc)
    else:
        failed(proc, 2, "u.csv")


def test_csv_values_agree_with_python(san, tmp_path):
    path = tmp_path / "u.csv"
    path.write_bytes(b"t,tau\n0,0.05\n0.002,1_0e-3\n0.004, -0.02 \n")
    ref = parse_torque(f"csv:{path}")
    proc = sim(san, "--torque", f"csv:{path}", "--method", "rk4", "--t-final", "0.006", "--points", "7")
    X = rows(proc)
    assert np.array_equal(X[:, 5], ref.value(X[:, 0]))


# ---- 2. an output one floating-point step after (or before) a breakpoint ----

@pytest.mark.parametrize("method", ["idas", "dopri", "rk4"])
@pytest.mark.parametrize("case", [("pulse:0.5:0.11", "1.1", "1001"), ("pulse:0.5:0.00015", "0.05", "1001"),
                                  ("pulse:0.5:0.00935", "0.05", "1001")])
def test_outputs_next_to_a_breakpoint(san, method, case):
    spec, t_final, points = case
    X = rows(sim(san, "--method", method, "--torque", spec, "--t-final", t_final, "--points", points))
    assert X.shape == (int(points), 8)


def test_outputs_next_to_a_breakpoint_agree_between_methods(san):
    args = ["--torque", "pulse:0.5:0.11", "--t-final", "1.1", "--points", "1001"]
    a = rows(sim(san, "--method", "idas", *args))
    b = rows(sim(san, "--method", "dopri", *args))
    assert np.max(np.abs(a[:, 1:5] - b[:, 1:5])) <= 1e-6


@pytest.mark.parametrize("method", ["idas", "dopri", "rk4"])
@pytest.mark.parametrize("gap", ["5e-13", "3e-11"])
def test_very_short_segments(san, tmp_path, method, gap):
    """A segment shorter than the snap tolerance is skipped; a slightly longer one integrates."""
    path = tmp_path / "u.csv"
    path.write_text(f"t,tau\n0,0.1\n0.1,0.2\n{0.1 + float(gap)!r},0\n")
    rows(sim(san, "--method", method, "--torque", f"csv:{path}", "--t-final", "0.2", "--points", "21"))


@pytest.mark.parametrize("fn", ["furuta_idas_segment", "furuta_dopri_segment", "furuta_rk4_segment"])
def test_segment_functions_snap_outputs_to_the_segment_start(lib, fn):
    from furutagen.codegen.engine import _Options, _Segment, _Stats

    dbl = ctypes.POINTER(ctypes.c_double)
    a, b = 0.11, 0.2
    x = np.array([0.0, 3.0, 0.5, 0.0])
    x_a = x.copy()
    times = np.array([np.nextafter(a, 1), 0.15, np.nextafter(b, 0)])
    out = np.full((3, 4), np.nan)
    err = ctypes.create_string_buffer(512)
    p = np.array(preset_plant("paper").params.vector())
    rc = getattr(lib, fn)(x.ctypes.data_as(dbl), ctypes.c_double(a), ctypes.c_double(b),
                          ctypes.byref(_Segment(0.11, math.inf, 0.1, 0.0, 0.0)), p.ctypes.data_as(dbl),
                          times.ctypes.data_as(dbl), 3, out.ctypes.data_as(dbl),
                          ctypes.byref(_Options(0, 1e-9, 1e-9, 1e-3, 100000)), ctypes.byref(_Stats()),
                          err, len(err))
    assert rc == 0, err.value
    assert np.array_equal(out[0], x_a)
    assert np.all(np.isfinite(out)) and np.max(np.abs(out[2] - x)) <= 1e-6


# ---- 3. the step budget counts steps, never outputs ----

@pytest.mark.parametrize("method", ["idas", "dopri", "rk4"])
def test_dense_grid_does_not_use_up_the_budget(san, method):
    # 20000 outputs, 10000 steps allowed: rk4 at 1 ms needs 4800 on the longer segment, idas
    # about 6000 in all, dopri about 1000 (on a 1001-point grid)
    X = rows(sim(san, "--method", method, "--points", "20001", "--max-steps", "10000"))
    assert X.shape == (20001, 8)


def test_rk4_budget_counts_its_steps(san):
    failed(sim(san, "--method", "rk4", "--points", "11", "--max-steps", "4000"), 1, "rk4", "4000")


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("plain"), sanitize=False)


def test_a_very_dense_dopri_grid(plain):
    proc = sim(plain, "--method", "dopri", "--points", "1500000", stdout=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("args", [["--method", "idas", "--max-steps", "3"],
                                  ["--method", "rk4", "--points", "2", "--t-final", "1e6"],
                                  ["--method", "idas", "--points", "11", "--t-final", "0.3"]])
def test_valgrind_sees_no_error_and_no_leak(plain, args):
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    proc = subprocess.run(["valgrind", "-q", "--error-exitcode=99", "--leak-check=full",
                           "--errors-for-leak-kinds=definite", str(plain / "furuta_sim"), *args],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=TIMEOUT)
    assert proc.returncode in (0, 1, 2), proc.stderr   # rk4 over 1e6 s: refused by the step budget
    assert "==" not in proc.stderr, proc.stderr


# ---- 4. batch validation ----

@pytest.mark.parametrize("kw", [dict(dt=0.0), dict(dt=-1.0), dict(dt=math.nan), dict(dt=math.inf),
                                dict(max_steps=0), dict(max_steps=2**63), dict(max_steps=10**9 + 1),
                                dict(max_steps=1.5), dict(max_steps=True), dict(rtol=math.nan),
                                dict(atol=0.0), dict(rtol=1e-16), dict(atol=1.0)])
def test_simulate_batch_validates_options(kw):
    from furutagen.sim.batch import simulate_batch

    with pytest.raises(InputError):
        simulate_batch([[0, 3.0, 0, 0]], method="rk4", t_final=0.1, points=11, **kw)


@pytest.mark.parametrize("dt", ["0", "-1", "nan"])
def test_sweep_bad_dt_exits_2(tmp_path, dt):
    from click.testing import CliRunner

    from furutagen.cli import main

    res = CliRunner().invoke(main, ["sweep", "--method", "rk4", "--dt", dt, "--grid", "theta1=3:3.1:2",
                                    "--t-final", "0.1", "--points", "11", "--out", str(tmp_path / "s.npz")])
    assert res.exit_code == 2, res.output


# ---- 5. the other variants: a motor (--voltage) and single precision ----

@pytest.fixture(scope="module")
def motor(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("motor"), plant=preset_plant("qube2"))


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("single"), single=True)


def test_motor_variant(motor):
    rows(sim(motor, "--voltage", "step:1:0.11", "--t-final", "1.1", "--method", "idas"))
    rows(sim(motor, "--voltage", "step:1:0.11", "--t-final", "1.1", "--method", "dopri"))
    failed(sim(motor, "--voltage", "pulse:1e300:0.2", "--set", "u_max=inf", "--method", "dopri"), 1)
    failed(sim(motor, "--torque", "zero"), 2, "--voltage")
    with open("/dev/full", "w") as full:
        failed(sim(motor, "--points", "11", "--t-final", "0.1", stdout=full), 1)


def test_single_precision_variant(single):
    rows(sim(single, "--torque", "pulse:0.5:0.11", "--t-final", "1.1"))
    rows(sim(single, "--torque", "pulse:0.5:0.00935", "--t-final", "0.05", "--method", "rk4"))
    failed(sim(single, "--torque", "pulse:1e300:0.2"), 1)
    failed(sim(single, "--method", "idas"), 2)
    failed(sim(single, "--method", "rk4", "--dt", "1e-7", "--max-steps", "1000"), 1, "rk4")
    with open("/dev/full", "w") as full:
        failed(sim(single, "--points", "11", "--t-final", "0.1", stdout=full), 1)
