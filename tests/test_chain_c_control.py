"""The closed loop of a rotary chain in the generated C (issue 40, items 3-4): the LQR (and the TVLQR,
tests/test_chain_control.py) in furuta_control.c sized by the header, agreeing with the Python
engines' closed loop; codegen's chain folder with its LQR in furuta_sim; what stays the single
pendulum's refused in one line."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.codegen.engine import c_controller
from furutagen.control.controllers import controller_spec, make_controller
from furutagen.core.errors import InputError
from furutagen.model.plant import preset_plant
from furutagen.sim.closed_loop import CAPTURE_ANGLE, Encoders, closed_loop, link_angles
from conftest import one_error

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]

DT = 0.002
#: Tight tolerances on both sides: the two loops then differ by their integrators' errors only
#: (measured over 2 s from the tilt below: 2.3e-9 dopri vs Python IDAS, 1.6e-9 C IDAS vs Python
#: IDAS, and 2.8e-9 between Python's own IDAS and CVODES), so 1e-8 is the agreement asserted.
TOL = 1e-12
AGREE = 1e-8


@pytest.fixture(scope="module")
def double():
    return preset_plant("double")


@pytest.fixture
def runner():
    return CliRunner()


def test_the_c_closed_loop_of_the_double_agrees_with_the_python_engine(double):
    ctrl = make_controller(double, "lqr", DT)
    x0 = [0.05, 0.05, -0.05, 0.0, 0.0, 0.0]
    py = closed_loop(double, ctrl, x0, 2.0, engine="idas", rtol=TOL, atol=TOL)
    for method in ("dopri", "idas"):
        c = closed_loop(double, ctrl, x0, 2.0, engine="c", method=method, rtol=TOL, atol=TOL)
        assert c.x.shape == py.x.shape == (1001, 6)
        assert np.max(np.abs(c.x - py.x)) <= AGREE, (method, np.max(np.abs(c.x - py.x)))
        assert np.max(np.abs(c.u - py.u)) <= AGREE, method
        assert c.controller["K"] == py.controller["K"] and len(c.controller["K"]) == 6
    # and it balances: every link within 2 deg of up and at rest at the end
    assert np.all(np.abs(link_angles(py.x[-1])) < CAPTURE_ANGLE) and py.controller["captured_at_end"]


def test_what_the_c_loop_of_a_chain_refuses(double):
    lqr = make_controller(double, "lqr", DT)
    with pytest.raises(InputError, match="single pendulum's"):
        c_controller(lqr, Encoders(2048), nx=6)
    at = make_controller(double, "lqr", DT, at=("up", "down"))
    with pytest.raises(InputError, match="about the upright"):
        closed_loop(double, at, [0.0, 0.0, np.pi, 0.0, 0.0, 0.0], 0.1, engine="c")


def test_codegen_of_the_double_bakes_its_lqr_into_furuta_sim(double, runner, tmp_path):
    """codegen designs the chain's LQR (6 gains) and furuta_sim --controller lqr holds the double with
    it: its rows are the Python closed loop's with the same gain."""
    out = tmp_path / "dbl"
    r = runner.invoke(main, ["codegen", "--preset", "double", "--out", str(out)])
    assert r.exit_code == 0, r.output
    spec = controller_spec(double)
    assert len(spec["K"]) == 6 and spec["settings"] == {}
    assert "{" + ", ".join(repr(k) for k in spec["K"]) + "}" in (out / "furuta_control.c").read_text()
    subprocess.run(["make", "-s", "-j2", "-C", str(out), "furuta_sim"], check=True, capture_output=True)
    x0 = [0.0, 0.05, 0.05, 0.0, 0.0, 0.0]
    run = subprocess.run([str(out / "furuta_sim"), "--controller", "lqr", "--x0", ",".join(map(str, x0)),
                          "--t-final", "2", "--method", "dopri", "--rtol", "1e-12", "--atol", "1e-12"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0] == "t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u,tau,energy"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    ctrl = make_controller(double, "lqr", DT, gain=spec["K"])
    py = closed_loop(double, ctrl, x0, 2.0, engine="idas", rtol=TOL, atol=TOL)
    assert rows.shape == (1001, 10)
    assert np.max(np.abs(rows[:, 1:7] - py.x)) <= AGREE
    assert np.max(np.abs(rows[:, 7] - py.u)) <= AGREE
    assert np.all(np.abs(link_angles(rows[-1, 1:7])) < CAPTURE_ANGLE)
    bad = subprocess.run([str(out / "furuta_sim"), "--controller", "swingup"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--controller must be lqr" in bad.stderr


def test_the_chain_refusals_of_codegen_and_simulate(runner, tmp_path):
    base = ["--preset", "double"]
    one_error(runner.invoke(main, ["codegen", *base, "--nmpc", "--out", str(tmp_path / "c")]), 2,
              "finite input limit")      # the chain's NMPC: tests/test_chain_nmpc.py
    one_error(runner.invoke(main, ["codegen", *base, "--swingup", "energy_gain=1", "--out", str(tmp_path / "c")]),
              2, "--swingup", "single pendulum's")
    sim = ["simulate", *base, "--no-plots", "--out", str(tmp_path / "s"), "--engine", "c", "--t-final", "0.1"]
    one_error(runner.invoke(main, [*sim, "--controller", "swingup"]), 2, "--controller swingup", "trajopt")
    one_error(runner.invoke(main, [*sim, "--controller", "lqr", "--encoder-counts", "1024"]), 2,
              "--encoder-counts")
    one_error(runner.invoke(main, [*sim, "--controller", "lqg"]), 2, "--controller lqg", "--controller lqr")
    one_error(runner.invoke(main, [*sim, "--controller", "lqr", "--estimator", "kalman"]), 2, "kalman estimator",
              "true state")
    assert not (tmp_path / "c").exists() and not (tmp_path / "s").exists()


# ----------------------------------------------------------------------------- basin of the double

def test_the_double_basin_early_exit_agrees_with_the_full_horizon_and_python(double):
    """The LQR's basin over (theta1, theta2), the other states 0: the early exit's labels equal the
    full horizon's, and a few cells equal the Python engine's closed loop (a run the integrator gives
    up on counts as not captured, as the C's)."""
    from furutagen.core.errors import SolverError
    from furutagen.scale.basin import basin_section
    from furutagen.sim.closed_loop import captured

    ctrl = make_controller(double, "lqr", DT)
    span = {"theta1": (-0.45, 0.45), "theta2": (-0.45, 0.45)}
    fast = basin_section(double, ctrl, grid=7, ranges=span, t_final=3.0)
    full = basin_section(double, ctrl, grid=7, ranges=span, t_final=3.0, early_exit=False)
    assert fast.axes == ("theta1", "theta2") and fast.final.shape == (7, 7, 6)
    assert np.array_equal(fast.captured, full.captured)
    assert fast.rules is not None and np.sum(fast.decision == 1) > 0     # the shortcut was taken
    assert fast.captured[3, 3] and 0 < fast.fraction < 1
    # link 2 held up (theta2 = -theta1) is held far out; link 2 bent the same way as link 1 is not
    assert fast.captured[5, 1] and not fast.captured[5, 5]
    for i, j in ((3, 3), (5, 1), (5, 5), (4, 3)):
        x0 = np.zeros(6)
        x0[1], x0[2] = fast.a[i], fast.b[j]
        try:
            label = captured(closed_loop(double, ctrl, x0, 3.0, engine="cvodes", max_steps=100_000).x[-1])
        except SolverError:        # it spun up past the step budget: not captured
            label = False
        assert label == bool(fast.captured[i, j]), (x0, label)


def test_basin_cli_of_the_double_writes_the_section(runner, tmp_path):
    out = tmp_path / "b"
    r = runner.invoke(main, ["basin", "--preset", "double", "--grid", "5", "--t-final", "1", "--span",
                             "theta2=-0.3,0.3", "--theta1", "-0.3,0.3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "25 runs (rk4) over (theta1, theta2)" in r.output
    import json

    data = json.loads((out / "basin.json").read_text())
    assert data["axes"] == ["theta1", "theta2"] and data["theta2"][0] == -0.3 and len(data["captured"]) == 5
    assert len(data["K"]) == 6 and 0 < data["fraction"] <= 1
    assert (out / "basin_plane.png").stat().st_size > 10_000
    r = runner.invoke(main, ["basin", "--preset", "double", "--grid", "3", "--t-final", "0.2", "--axes",
                             "theta1,dtheta2", "--no-plots", "--out", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "r" / "basin.json").read_text())["axes"] == ["theta1", "dtheta2"]
    for args, words in ((["--axes", "theta1,theta9"], ("--axes", "theta2")),
                        (["--span", "dtheta0=-1,1"], ("dtheta0", "not an axis")),
                        (["--controller", "swingup"], ("--controller swingup",)),
                        (["--controller", "nmpc"], ("finite input limit",))):
        one_error(runner.invoke(main, ["basin", "--preset", "double", *args, "--out", str(tmp_path / "x")]), 2,
                  *words)
    assert not (tmp_path / "x").exists()
    # the single pendulum's map is the cylinder's, unless a section is asked for
    one_error(runner.invoke(main, ["basin", "--span", "theta0=-1,1", "--out", str(tmp_path / "x")]), 2, "--axes")


# ----------------------------------------------------------------------------- montecarlo of the double

def test_the_double_montecarlo_runs_match_the_python_closed_loop(double):
    """Link 2's mass and centre drawn: each run is the generated C closed loop of its drawn plant; a few
    runs against the Python engine on the same drawn plant (measured 2e-9 to 5e-9 apart at t_final)."""
    from furutagen.scale.montecarlo import montecarlo
    from furutagen.sim.closed_loop import captured

    ctrl = make_controller(double, "lqr", DT)
    x0 = [0.0, 0.1, -0.05, 0.0, 0.0, 0.0]
    vary = {"m2": ("uniform", 0.05, 0.4), "l2": ("normal", double.params.l2, 0.02)}
    r = montecarlo(double, ctrl, vary, 12, x0, t_final=3.0, seed=3)
    names = double.params.names()
    assert r.params.shape == (12, len(names)) and r.final.shape == (12, 6)
    assert len(set(r.params[:, names.index("m2")])) == 12          # drawn per run
    assert "every link" in r.summary()["criterion"]
    for i in range(3):
        drawn = double.with_params(double.params.replace(m2=r.params[i, names.index("m2")],
                                                         l2=r.params[i, names.index("l2")]))
        py = closed_loop(drawn, ctrl, x0, 3.0, engine="cvodes", rtol=1e-10, atol=1e-10)
        assert np.max(np.abs(py.x[-1] - r.final[i])) <= 1e-6
        assert captured(py.x[-1]) == bool(r.success[i])


def test_montecarlo_cli_of_the_double(runner, tmp_path):
    out = tmp_path / "mc"
    r = runner.invoke(main, ["montecarlo", "--preset", "double", "--vary", "m2=uniform:0.2:0.35", "--runs", "6",
                             "--t-final", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "6 runs in" in r.output
    import json

    summary = json.loads((out / "montecarlo.json").read_text())
    assert summary["runs"] == 6 and summary["x0"] == [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]
    assert summary["successes"] == 6            # a mild spread of link 2's mass: the LQR holds every run
    saved = np.load(out / "runs.npz")
    assert "m2" in list(saved["param_names"]) and saved["final"].shape == (6, 6)
    assert (out / "montecarlo.png").is_file()
    one_error(runner.invoke(main, ["montecarlo", "--preset", "double", "--vary", "m9=uniform:0:1",
                                   "--out", str(tmp_path / "x")]), 2, "--vary m9: not a parameter of this plant", "m2")
    one_error(runner.invoke(main, ["montecarlo", "--preset", "double", "--vary", "m2=uniform:0.2:0.3",
                                   "--controller", "swingup", "--out", str(tmp_path / "x")]), 2,
              "--controller swingup")
    one_error(runner.invoke(main, ["montecarlo", "--preset", "double", "--vary", "m2=uniform:0.2:0.3",
                                   "--x0", "0,0.1,0,0", "--out", str(tmp_path / "x")]), 2, "--x0", "6")
    assert not (tmp_path / "x").exists()
