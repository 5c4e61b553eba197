"""Closing the loop: LQR against Riccati solutions, the sampled closed loop, swing-up, C, basin."""
import io
import json
import math
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.control.controllers import make_controller
from furutagen.model.conventions import wrap
from furutagen.control.lqr import design_lqr, zoh
from furutagen.control.swingup import pendulum_energy
from furutagen.core.errors import InputError, SolverError
from furutagen.analysis.linearization import linearize
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

#: The courseware's Dp = 5e-4 N m s/rad takes the pendulum's energy away faster than a 5 V motor
#: can pump it in (see the README); the preset has the lighter damping of Quanser's later models.
QUBE_5V = dict(u_max=5.0)     # the target: the qube2 preset as it is, 5 V


@pytest.fixture
def runner():
    return CliRunner()


def qube(**changes):
    p = preset_plant("qube2")
    return p.with_params(p.params.replace(**changes))


@pytest.mark.parametrize("preset", ["qube2", "paper"])
@pytest.mark.parametrize("dt", [None, 0.002])
def test_gain_is_the_riccati_solution(preset, dt):
    import control

    plant = preset_plant(preset)
    d = design_lqr(plant, dt=dt)
    eq = linearize(plant, None, [0])[0]
    if dt is None:
        K, _, _ = control.lqr(eq.A, eq.B, d.Q, d.R)
        cl = np.linalg.eigvals(eq.A - eq.B @ np.atleast_2d(K))
    else:
        Ad, Bd = zoh(eq.A, eq.B, dt)
        sysd = control.c2d(control.ss(eq.A, eq.B, np.eye(4), 0), dt, method="zoh")
        assert np.allclose(sysd.A, Ad, atol=1e-12) and np.allclose(sysd.B, Bd, atol=1e-12)
        K, _, _ = control.dlqr(Ad, Bd, d.Q, d.R)
        cl = np.linalg.eigvals(Ad - Bd @ np.atleast_2d(K))
    assert np.allclose(d.K, np.ravel(K), rtol=1e-8, atol=1e-10)
    assert np.allclose(np.sort_complex(d.closed_loop), np.sort_complex(cl), atol=1e-8)
    assert np.all(d.continuous_equivalent.real < 0)
    m = d.margins
    assert m["gain_margin_low"] < 1 and (m["gain_margin_high"] is None or m["gain_margin_high"] > 1)
    if dt is None:  # LQR's guarantee at the input: phase margin >= 60 deg
        assert m["phase_margin_deg"] is None or m["phase_margin_deg"] >= 60 - 1e-6


def test_margins_are_where_stability_is_lost():
    plant = preset_plant("qube2")
    d = design_lqr(plant, dt=0.002)
    Ad, Bd = zoh(d.A, d.B, 0.002)
    K = np.atleast_2d(d.K)

    def rho(k):
        return np.max(np.abs(np.linalg.eigvals(Ad - k * Bd @ K)))

    lo, hi = d.margins["gain_margin_low"], d.margins["gain_margin_high"]
    assert rho(lo * 1.01) < 1 < rho(lo * 0.99)
    assert rho(hi * 0.99) < 1 < rho(hi * 1.01)


def test_lqr_from_a_tilt_settles_without_saturating_for_long():
    r = simulate(qube(u_max=5.0), x0=(0, 0.2, 0, 0), controller="lqr", t_final=3.0)
    c = r.controller
    assert c["settled_time"] is not None and c["settled_time"] < 1.0
    assert c["saturated_fraction"] < 0.02 and c["peak_u"] <= 5.0


def test_rows_carry_the_held_input_and_the_plant_obeys_it():
    # Re-simulate the logged closed loop interval by interval, open loop, from each logged state
    # with the logged (held) input: the next logged state comes out.
    plant = qube(**QUBE_5V)
    r = simulate(plant, x0=(0, math.pi - 0.05, 0, 0), controller="swingup", t_final=2.0, engine="cvodes")
    dt = r.controller["dt"]
    assert np.allclose(np.diff(r.t), dt)
    for k in range(0, len(r.t) - 1, 37):
        step = simulate(plant, x0=tuple(r.x[k]), u=f"step:{float(r.u[k])!r}:0", t_final=dt, points=2,
                        engine="scipy", method="DOP853", rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(step.x[-1] - r.x[k + 1])) < 1e-7, k
    assert np.all(np.abs(r.u) <= plant.params.u_max)


@pytest.mark.parametrize("preset, changes, offset", [("paper", {}, -0.05), ("qube2", QUBE_5V, -0.05),
                                                     ("qube2", QUBE_5V, 0.01), ("qube2", QUBE_5V, 0.3)])
def test_swingup_catches_and_holds_the_upright(preset, changes, offset):
    plant = preset_plant(preset)
    plant = plant.with_params(plant.params.replace(**changes))
    r = simulate(plant, x0=(0, math.pi + offset, 0, 0), controller="swingup", t_final=8.0, engine="c")
    c = r.controller
    assert c["captured_at_end"] and c["settled_time"] is not None and c["settled_time"] < 8.0
    assert c["catch_time"] is not None and c["catch_time"] <= c["settled_time"]
    assert np.max(np.abs(wrap(r.x[r.t >= c["settled_time"], 1]))) < math.radians(2)
    # the energy pumping never loses ground: the pendulum's energy at each pass through the
    # bottom grows until the catch
    E = pendulum_energy(plant.params, r.x[:, 1], r.x[:, 3])
    before = r.t < c["catch_time"]
    b = wrap(r.x[before, 1] - math.pi)
    passes = np.nonzero((np.sign(b[1:]) != np.sign(b[:-1])) & (np.abs(b[1:]) < 1))[0]
    # (the kick from the hanging rest can make the first pass the last one before the catch)
    assert len(passes) >= 1 and np.all(np.diff(E[before][passes]) > 0)


@pytest.mark.parametrize("kind, x0, changes", [
    ("lqr", (0.3, 0.15, 0.0, -0.5), {"u_max": 5.0}),
    ("swingup", (0, math.pi - 0.05, 0, 0), QUBE_5V),
])
def test_c_and_python_closed_loops_agree(kind, x0, changes):
    plant = qube(**changes)
    py = simulate(plant, x0=x0, controller=kind, t_final=3.0, engine="cvodes")
    c = simulate(plant, x0=x0, controller=kind, t_final=3.0, engine="c", method="idas")
    assert np.array_equal(py.t, c.t) and list(py.mode) == list(c.mode)
    assert np.max(np.abs(py.x - c.x)) < 1e-6 and np.max(np.abs(py.u - c.u)) < 1e-5
    assert py.controller["catch_time"] == c.controller["catch_time"]


def test_encoders_quantise_what_the_controller_sees():
    plant = qube(u_max=5.0)
    fine = simulate(plant, x0=(0, 0.1, 0, 0), controller="lqr", t_final=2.0, encoder_counts=2048)
    assert fine.controller["encoders"]["counts_per_rev"] == 2048
    assert fine.controller["captured_at_end"]
    exact = simulate(plant, x0=(0, 0.1, 0, 0), controller="lqr", t_final=2.0)
    assert np.max(np.abs(fine.u - exact.u)) > 1e-3          # the quantisation shows in the input
    c = simulate(plant, x0=(0, 0.1, 0, 0), controller="lqr", t_final=2.0, encoder_counts=2048, engine="c",
                 method="idas")
    # Quantised feedback is discontinuous: once the two integrators' 1e-10 differences put one
    # sample on the other side of an encoder count, the runs part by a count. Until then they
    # are the same controller; both catch.
    assert np.allclose(c.u[:20], fine.u[:20], atol=1e-6) and c.controller["captured_at_end"]


def test_callable_controller_is_sampled():
    plant = qube(u_max=5.0)
    lqr = make_controller(plant, "lqr", 0.002)
    r = simulate(plant, x0=(0, 0.1, 0, 0), controller=lambda t, x: lqr(x), control_dt=0.002, t_final=1.0)
    ref = simulate(plant, x0=(0, 0.1, 0, 0), controller=lqr, t_final=1.0)
    assert np.allclose(r.x, ref.x, atol=1e-12) and r.controller["kind"] == "callable"


@pytest.mark.parametrize("args, message", [
    (["--q", "1,-1,0,0"], "positive semi-definite"),
    (["--q", "1,2"], "expects 4"),
    (["--r", "0"], "R must be positive definite"),
    (["--dt", "0"], "sample time > 0"),
    (["--dt", "1"], "too coarse"),
    (["--set", "L0=0.2", "--q", "nan,1,1,1"], "positive semi-definite"),
])
def test_control_lqr_bad_input_exits_2(runner, args, message):
    r = runner.invoke(main, ["control", "lqr", "--preset", "qube2", *args])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output


def test_uncontrollable_plant_is_refused(monkeypatch):
    from furutagen.control import lqr as lqr_module
    from furutagen.analysis.linearization import Equilibrium

    plant = preset_plant("qube2")
    eq = linearize(plant, None, [0])[0]
    monkeypatch.setattr("furutagen.analysis.linearization.linearize",
                        lambda *a, **k: [Equilibrium(**{**eq.__dict__, "controllable": False})])
    with pytest.raises(InputError, match="not controllable"):
        lqr_module.design_lqr(plant)


def test_cli_control_lqr_json_and_text(runner):
    r = runner.invoke(main, ["control", "lqr", "--preset", "qube2", "--dt", "0.002", "--format", "json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    for key in ("K", "Q", "R", "dt", "closed_loop_eigenvalues", "margins"):
        assert key in data
    assert len(data["K"]) == 4 and data["dt"] == 0.002
    assert np.allclose(data["K"], design_lqr(preset_plant("qube2"), dt=0.002).K)
    q = runner.invoke(main, ["control", "lqr", "--preset", "qube2", "--convention", "quanser", "--format",
                             "json"])
    Kq = json.loads(q.output)["K"]
    Kf = json.loads(runner.invoke(main, ["control", "lqr", "--preset", "qube2", "--format", "json"]).output)["K"]
    assert np.allclose(Kq, np.array(Kf) * [1, -1, 1, -1])
    text = runner.invoke(main, ["control", "lqr"]).output
    assert "K = [" in text and "phase margin" in text
    sw = runner.invoke(main, ["control", "swingup", "--preset", "qube2", "--format", "json"])
    assert sw.exit_code == 0 and json.loads(sw.output)["settings"]["swing_limit"] == 5.0


def test_cli_simulate_with_controller(runner, tmp_path):
    out = tmp_path / "cl"
    r = runner.invoke(main, ["simulate", "--preset", "qube2", "--controller", "swingup",
                             "--u-max", "5", "--x0", "0,pi-0.05,0,0", "--t-final", "4",
                             "--engine", "c", "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())["controller"]
    for key in ("kind", "K", "u_max", "dt", "catch_time", "peak_u", "arm_excursion"):
        assert key in summary
    assert summary["u_max"] == 5.0 and summary["catch_time"] is not None
    assert (out / "control.png").stat().st_size > 10_000
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.allclose(np.diff(rows[:, 0]), 0.002) and np.max(np.abs(rows[:, 5])) <= 5.0
    for args, message in ((["--torque", "zero"], "not both"), (["--control-dt", "0.01"], "need --controller")):
        bad = runner.invoke(main, ["simulate", "--out", str(tmp_path / "x"), "--no-plots", *args]
                            + (["--controller", "lqr"] if "not both" in message else []))
        assert bad.exit_code == 2 and message in bad.output
    assert not (tmp_path / "x").exists()


@pytest.mark.needs_cc
def test_furuta_sim_closed_loop_matches_python(runner, tmp_path):
    out = tmp_path / "q"
    assert runner.invoke(main, ["codegen", "--preset", "qube2", "--out", str(out)]).exit_code == 0
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    for kind, x0 in (("lqr", (0, 0.2, 0, 0)), ("swingup", (0, math.pi - 0.05, 0, 0))):
        proc = subprocess.run([str(out / "furuta_sim"), "--controller", kind, "--x0", ",".join(map(repr, x0)),
                               "--t-final", "3", "--u-max", "5", "--method", "dopri"],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        X = np.loadtxt(io.StringIO(proc.stdout), delimiter=",", skiprows=1)
        ref = simulate(qube(u_max=5.0), x0=x0, controller=kind, t_final=3.0, engine="c", method="dopri")
        # the generated default gain is the design to 10 significant digits
        assert X.shape == (1501, 8) and np.max(np.abs(X[:, 1:5] - ref.x)) < 1e-6, kind
        assert np.max(np.abs(X[:, 5] - ref.u)) < 1e-6 and np.max(np.abs(X[:, 5])) <= 5.0
    bad = subprocess.run([str(out / "furuta_sim"), "--controller", "lqr", "--voltage", "zero"],
                         capture_output=True, text=True)
    assert bad.returncode == 2


def test_basin_cli_and_thread_independence(runner, tmp_path):
    from furutagen.scale.basin import basin

    plant = qube(u_max=5.0)
    ctrl = make_controller(plant, "lqr", 0.002)
    one = basin(plant, ctrl, grid=(9, 7), t_final=2.0, jobs=1)
    two = basin(plant, ctrl, grid=(9, 7), t_final=2.0, jobs=2)
    assert np.array_equal(one.final, two.final) and np.array_equal(one.captured, two.captured)
    assert 0 < one.fraction < 1      # the upright is caught, the far side is not
    # spot-check one grid point against the single-run closed loop
    i, j = 4, 3
    single = simulate(plant, x0=(0, one.theta1[i], 0, one.dtheta1[j]), controller="lqr", t_final=2.0,
                      engine="c", method="rk4")
    assert np.allclose(single.x[-1], one.final[i, j], atol=1e-12)
    out = tmp_path / "basin"
    r = runner.invoke(main, ["basin", "--preset", "qube2", "--u-max", "5", "--grid", "11", "--t-final", "2",
                             "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "basin.json").read_text())
    for key in ("theta1", "dtheta1", "captured", "K", "dt", "u_max", "t_final", "fraction"):
        assert key in data
    assert len(data["captured"]) == 11 and len(data["captured"][0]) == 11
    assert data["fraction"] == pytest.approx(np.mean(data["captured"]))
    assert (out / "basin_plane.png").exists() and (out / "basin_cylinder.png").exists()
    bad = runner.invoke(main, ["basin", "--grid", "0", "--out", str(tmp_path / "b2")])
    assert bad.exit_code == 2 and not (tmp_path / "b2").exists()


@pytest.mark.needs_cc
def test_generated_readme_controller_example_compiles(tmp_path):
    from furutagen import codegen

    files = codegen.generate(preset_plant("qube2"))
    code = files["README.md"].split("## The controller on the board")[1].split("```c")[1].split("```")[0]
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    stubs = ("void read_state(furuta_real x[FURUTA_NX]) { (void)x; }\n"
             "void write_input(furuta_real u) { (void)u; }\nvoid wait_for_tick(void) {}\n")
    (tmp_path / "example.c").write_text(code + stubs)
    proc = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c",
                           str(tmp_path / "example.c"), "-I", str(tmp_path), "-o", str(tmp_path / "e.o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_unweighted_arm_angle_is_a_design_failure(runner):
    # the cyclic arm angle with zero weight keeps its eigenvalue at 0: no asymptotic stability
    for dt in ([], ["--dt", "0.002"]):
        r = runner.invoke(main, ["control", "lqr", "--preset", "qube2", "--q", "0,20,0.1,0.1", *dt])
        assert r.exit_code == 1 and "not asymptotically stable" in r.output and "theta0" in r.output


@pytest.mark.parametrize("engine", ["idas", "scipy"])
def test_a_nan_from_the_controller_or_input_stops_the_run(engine):
    nan = lambda t, x: float("nan")    # noqa: E731
    with pytest.raises(SolverError, match="controller returned nan at t = 0"):
        simulate(qube(), x0=(0, 0.2, 0, 0), controller=nan, t_final=0.1, engine=engine)
    with pytest.raises(SolverError, match="input u\\(t, x\\) is nan"):
        simulate(qube(), x0=(0, 0.2, 0, 0), u=nan, t_final=0.1, engine="scipy")


def test_a_controller_is_neither_changed_nor_run_at_another_sample_time():
    plant = qube()
    ctrl = make_controller(plant, "lqr", 0.002)
    with pytest.raises(InputError, match="designed for control-dt = 0.002"):
        simulate(plant, x0=(0, 0.2, 0, 0), controller=ctrl, control_dt=0.01, t_final=0.5)
    assert ctrl.dt == 0.002
    r = simulate(plant, x0=(0, 0.2, 0, 0), controller=ctrl, control_dt=0.002, t_final=0.5)
    assert np.allclose(np.diff(r.t), 0.002)


def test_closed_loop_options_are_checked_and_named(runner, tmp_path):
    cases = [(["simulate", "--controller", "lqr", "--t-final", "nan"], "t-final"),
             (["simulate", "--controller", "lqr", "--control-dt", "0"], "--control-dt must be"),
             (["simulate", "--controller", "lqr", "--control-dt", "0.5"], "--control-dt 0.5 s is too coarse"),
             (["basin", "--control-dt", "0", "--grid", "5"], "--control-dt must be"),
             (["simulate", "--controller", "lqr", "--points", "50"], "--points does not apply"),
             (["simulate", "--controller", "lqr", "--engine", "c", "--method", "rk4", "--dt", "0"], "dt must be")]
    for args, message in cases:
        r = runner.invoke(main, [*args, "--preset", "qube2", "--out", str(tmp_path / "x")])
        assert r.exit_code == 2 and message in r.output, (args, r.output)
        assert not (tmp_path / "x").exists()


@pytest.mark.needs_cc
def test_closed_loop_rk4_takes_the_given_step():
    steps = {dt: simulate(qube(), x0=(0, 0.2, 0, 0), controller="lqr", t_final=1.0, engine="c", method="rk4",
                          dt=dt).stats["steps"] for dt in (1e-4, 1e-3, 0.01)}
    assert steps == {1e-4: 10000, 1e-3: 1000, 0.01: 500}     # 0.01 s: no longer than a 2 ms sample


def test_summary_gain_follows_the_convention(runner, tmp_path):
    out = tmp_path / "q"
    r = runner.invoke(main, ["simulate", "--preset", "qube2", "--controller", "lqr", "--x0", "0,-0.2,0,0",
                             "--convention", "quanser", "--t-final", "0.5", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    K = json.loads((out / "summary.json").read_text())["controller"]["K"]
    lqr = json.loads(runner.invoke(main, ["control", "lqr", "--preset", "qube2", "--dt", "0.002",
                                          "--convention", "quanser", "--format", "json"]).output)["K"]
    assert np.allclose(K, lqr, rtol=1e-12) and K[1] > 0     # alpha = -theta1 flips the pendulum's gains
