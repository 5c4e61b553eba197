"""The default engine on valid inputs it used to fail, and held-out agreement between engines."""
import math
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from furutagen.cli import main
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

PAPER = preset_plant("paper")
HAVE_CC = shutil.which("gcc") is not None


def test_idas_far_from_theta0_zero():
    # IDACalcIC's line search failed here; theta0 is cyclic, so the physics equals theta0 = 0.
    a = simulate(PAPER, x0=(11.5, 4.04, 9.57, -0.55), torque="step:0.1:0", t_final=0.1)
    b = simulate(PAPER, x0=(0.0, 4.04, 9.57, -0.55), torque="step:0.1:0", t_final=0.1)
    assert np.allclose(a.x[:, 1:], b.x[:, 1:], atol=1e-9)
    assert np.allclose(a.x[:, 0] - 11.5, b.x[:, 0], atol=1e-9)


@pytest.mark.parametrize("rate_hz", [100, 1000])
def test_logged_constant_torque_equals_the_step(tmp_path, rate_hz):
    # A constant 0.1 N m logged at 100 Hz / 1 kHz: every sample is a breakpoint (it used to fail
    # at t = 2.04 s); the run equals the single step.
    f = tmp_path / "log.csv"
    t = np.arange(0, 5.0, 1.0 / rate_hz)
    f.write_text("t,tau\n" + "".join(f"{float(v)!r},0.1\n" for v in t))
    logged = simulate(PAPER, torque=f"csv:{f}", t_final=5.0, points=501)
    step = simulate(PAPER, torque="step:0.1:0", t_final=5.0, points=501)
    assert logged.stats["segments"] == len(t)
    assert np.max(np.abs(logged.x - step.x)) < 1e-6


@pytest.mark.parametrize("engine, method", [("idas", None), ("cvodes", None), ("scipy", None)]
                         + ([("c", "idas"), ("c", "dopri"), ("c", "rk4")] if HAVE_CC else []))
def test_output_one_ulp_after_a_breakpoint(engine, method):
    # t_i = 0.05 * 3 / 1000 is one ulp above the pulse's end 0.00015
    r = simulate(PAPER, torque="pulse:0.5:0.00015", t_final=0.05, engine=engine, method=method)
    assert np.all(np.isfinite(r.x))
    ref = simulate(PAPER, torque="pulse:0.5:0.00015", t_final=0.05, engine="scipy", method="DOP853",
                   rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(r.x - ref.x)) < (1e-5 if method == "rk4" else 1e-7)


@pytest.mark.needs_cc
@pytest.mark.parametrize("method", ["dopri", "idas"])
def test_sweep_with_an_output_just_after_the_breakpoint(tmp_path, method):
    out = tmp_path / "s.npz"
    r = CliRunner().invoke(main, ["sweep", "--grid", "m1=0.2,0.3", "--t-final", "1.1", "--torque",
                                  "pulse:0.5:0.11", "--method", method, "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert np.all(np.isfinite(np.load(out)["x"]))


ENGINES = [("idas", None), ("cvodes", None), ("scipy", "RK45"), ("scipy", "DOP853"), ("pinocchio", None)]
if HAVE_CC:
    ENGINES += [("c", "idas"), ("c", "dopri")]

states = st.tuples(st.floats(-20, 20), st.floats(-math.pi, math.pi), st.floats(-5, 5), st.floats(-5, 5))
torques = st.one_of(
    st.just("zero"),
    st.builds(lambda a, w: f"pulse:{a!r}:{w!r}", st.floats(-0.5, 0.5), st.floats(1e-4, 0.9)),
    st.builds(lambda a, t0: f"step:{a!r}:{t0!r}", st.floats(-0.3, 0.3), st.floats(0, 0.9)),
    st.builds(lambda a, f: f"sine:{a!r}:{f!r}", st.floats(-0.3, 0.3), st.floats(0, 5)))


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(x0=states, torque=torques, points=st.integers(2, 400), t_final=st.floats(0.05, 1.0))
def test_every_engine_succeeds_and_agrees_on_held_out_inputs(x0, torque, points, t_final):
    """A held-out random property: where one engine succeeds, all do, and they agree."""
    kw = dict(x0=x0, torque=torque, t_final=t_final, points=points)
    ref = simulate(PAPER, engine="scipy", method="DOP853", rtol=1e-12, atol=1e-12, **kw)
    for engine, method in ENGINES:
        r = simulate(PAPER, engine=engine, method=method, **kw)
        assert np.max(np.abs(r.x - ref.x)) < 1e-6, (engine, method)
