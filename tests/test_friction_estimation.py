"""Issue 20: control that survives fitted Coulomb friction, friction feedforward, Kalman/EKF/LQG,
your own gains and settings — in Python and in the generated C alike."""
import ctypes
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.control import make_controller
from furutagen.control.estimators import (DEFAULT_PROCESS_NOISE, EKFEstimator, KalmanEstimator, design_kalman,
                                          lqg_eigenvalues)
from furutagen.control.friction import design_plant, friction_feedforward
from furutagen.control.lqr import design_lqr
from furutagen.control.place import design_place
from furutagen.model.conventions import get_convention, wrap
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate

QUBE = preset_plant("qube2")


def qube(**changes):
    return QUBE.with_params(QUBE.params.replace(**changes))


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# ---------------------------------------------------------------- design on the smooth plant

def test_coulomb_friction_does_not_enter_the_design():
    base = design_lqr(QUBE, dt=0.002)
    for fc0 in (3e-4, 6e-4):
        d = design_lqr(qube(fc0=fc0, fc1=1e-5), dt=0.002)
        assert np.max(np.abs(d.K - base.K)) < 1e-9
        assert d.design_model["coulomb"] == "excluded" and d.design_model["excluded_fc0"] == fc0
    # the design model is the plant without Coulomb friction, nothing else changed
    smooth = design_plant(qube(fc0=3e-4))
    assert smooth.params == QUBE.params


def test_control_lqr_cli_reports_the_design_model_and_linearize_keeps_the_local_jacobian():
    a = json.loads(invoke("control", "lqr", "--preset", "qube2", "--format", "json").output)
    b = json.loads(invoke("control", "lqr", "--preset", "qube2", "--set", "fc0=3e-4", "--format", "json").output)
    assert np.max(np.abs(np.array(a["K"]) - np.array(b["K"]))) < 1e-9
    assert b["design_model"]["coulomb"] == "excluded"
    text = invoke("control", "lqr", "--preset", "qube2", "--set", "fc0=3e-4").output
    assert "Coulomb friction excluded" in text
    # linearize: the local Jacobian, whose arm damping includes the tanh's slope fc0 / v_eps
    lin = lambda *s: json.loads(invoke("linearize", "--preset", "qube2", "--k", "0", "--format", "json",
                                       *s).output)["equilibria"][0]["A"]
    A0, A1 = np.array(lin()), np.array(lin("--set", "fc0=3e-4"))
    assert abs(A1[2][2] - A0[2][2]) > 1.0


# ---------------------------------------------------------------- friction feedforward

def test_feedforward_amplitude_is_the_coulomb_torque_in_volts():
    p = qube(fc0=3e-4).params
    ff = friction_feedforward(qube(fc0=3e-4))
    assert ff.amplitude == pytest.approx(p.fc0 * p.Rm / (p.eta * p.Kg * p.km), rel=1e-12)
    assert friction_feedforward(QUBE) is None                       # auto: off without friction
    assert friction_feedforward(qube(fc0=3e-4), "off") is None
    paper = preset_plant("paper")
    ff = friction_feedforward(paper.with_params(paper.params.replace(fc0=0.01)))
    assert ff.amplitude == 0.01 and ff([0, 0, 10.0, 0]) == pytest.approx(0.01 * math.tanh(50.0))


@pytest.mark.needs_cc
@pytest.mark.parametrize("fc0", [3e-4, 6e-4])
@pytest.mark.parametrize("comp", ["on", "off"])
def test_lqr_holds_a_tilt_against_coulomb_friction(fc0, comp):
    plant = qube(fc0=fc0, v_eps=0.05, u_max=5.0)
    ctrl = make_controller(plant, "lqr", 0.002, friction_comp=comp)
    r = simulate(plant, x0=(0, 0.2, 0, 0), controller=ctrl, t_final=4.0, engine="c")
    assert abs(wrap(r.x[-1, 1])) < math.radians(1) and abs(r.x[-1, 0]) < 0.3
    assert (np.max(np.abs(r.u_ff)) > 0) == (comp == "on")
    assert np.all(np.abs(r.u) <= 5.0)


@pytest.mark.needs_cc
def test_cli_lqr_with_friction_writes_u_ff(tmp_path):
    out = tmp_path / "s"
    r = invoke("simulate", "--preset", "qube2", "--set", "fc0=3e-4", "--set", "v_eps=0.05", "--controller", "lqr",
               "--x0", "0,0.2,0,0", "--u-max", "5", "--t-final", "4", "--engine", "c", "--no-plots", "--out", out)
    assert r.exit_code == 0, r.output
    X = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert abs(wrap(X["theta1"][-1])) < math.radians(1) and abs(X["theta0"][-1]) < 0.3
    s = json.loads((out / "summary.json").read_text())["controller"]
    assert s["friction_compensation"]["amplitude"] > 0 and np.max(np.abs(X["u_ff"])) > 0
    assert s["design_model"]["coulomb"] == "excluded"


@pytest.mark.needs_cc
@pytest.mark.parametrize("fc0", [0.0, 3e-4, 6e-4])
def test_swingup_catches_with_coulomb_friction_in_c(fc0):
    plant = qube(fc0=fc0, u_max=5.0)
    ctrl = make_controller(plant, "swingup", 0.002, friction_comp="on")
    r = simulate(plant, x0=(0, math.pi, 0, 0), controller=ctrl, t_final=8.0, engine="c")
    c = r.controller
    assert c["catch_time"] is not None and c["settled_time"] is not None and c["settled_time"] < 8.0
    assert np.max(np.abs(wrap(r.x[r.t >= c["settled_time"], 1]))) < math.radians(2)


@pytest.mark.needs_cc
@pytest.mark.slow
def test_swingup_with_friction_python_and_c_agree():
    plant = qube(fc0=6e-4, u_max=5.0)
    runs = {}
    for engine in ("scipy", "c"):
        ctrl = make_controller(plant, "swingup", 0.002, friction_comp="on")
        runs[engine] = simulate(plant, x0=(0, math.pi, 0, 0), controller=ctrl, t_final=1.6, engine=engine,
                                rtol=1e-10, atol=1e-10)
    py, c = runs["scipy"], runs["c"]
    assert py.controller["catch_time"] == c.controller["catch_time"] is not None
    assert np.max(np.abs(py.x - c.x)) < 1e-5 and np.max(np.abs(py.u_ff - c.u_ff)) < 1e-5


@pytest.mark.needs_cc
@pytest.mark.slow
def test_identify_then_control_a_rig_with_coulomb_friction():
    """The whole path: a log with Coulomb friction -> identify -> the fitted plant -> a swing-up
    designed on it, run on the *true* plant, catches and holds."""
    from furutagen.identify.excite import signal
    from furutagen.identify.fit import identify
    from furutagen.identify.log import Log
    from furutagen.sim.torque import held

    true = qube(fc0=4e-4, b1=1e-4, u_max=5.0)
    t, u = signal("multisine", 2.0, 4.0, 500.0)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-11, atol=1e-11)
    q = 2 * math.pi / 2048
    log = Log("synthetic", r.t, np.round(r.x[:, :2] / q) * q, u)
    fit = identify(QUBE.with_params(QUBE.params.replace(u_max=5.0)), log, ["fc0", "b0", "b1"], encoder_counts=2048)
    assert fit.converged and fit.estimates["fc0"] == pytest.approx(4e-4, rel=0.2)
    fitted = QUBE.with_params(QUBE.params.replace(u_max=5.0, **fit.estimates))
    ctrl = make_controller(fitted, "swingup", 0.002)            # friction comp on: the fit has fc0 > 0
    assert ctrl.feedforward is not None
    run = simulate(true, x0=(0, math.pi, 0, 0), controller=ctrl, t_final=8.0, engine="c")
    assert run.controller["settled_time"] is not None and run.controller["settled_time"] < 8.0


# ---------------------------------------------------------------- estimators

def test_kalman_design_noise_model_and_lqg_separation():
    kf = design_kalman(QUBE, 0.002, 2048)
    assert kf.R[0, 0] == pytest.approx((2 * math.pi / 2048) ** 2 / 12)
    assert kf.process_noise == DEFAULT_PROCESS_NOISE
    assert np.all(np.abs(kf.eigenvalues) < 1)
    # the steady-state covariance solves the filter's Riccati equation
    P, C, A = kf.P_prior, kf.C, kf.Ad
    P_next = A @ (P - P @ C.T @ np.linalg.solve(C @ P @ C.T + kf.R, C @ P)) @ A.T + kf.Qd
    assert np.max(np.abs(P_next - P)) < 1e-9 * np.max(np.abs(P))
    # LQG: the eigenvalues of plant + filter + feedback, computed on the 8-state closed loop
    lqr = design_lqr(QUBE, dt=0.002)
    K, L, B = np.atleast_2d(lqr.K), kf.L, kf.Bd[:, None]
    LC = L @ C
    big = np.block([[A, -B @ K], [LC @ A, (np.eye(4) - LC) @ (A - B @ K) - LC @ B @ K]])
    direct = np.linalg.eigvals(big)
    _, _, union = lqg_eigenvalues(lqr, kf)
    for z in union:
        assert np.min(np.abs(direct - z)) < 1e-8
    for z in direct:
        assert np.min(np.abs(union - z)) < 1e-8


def _filter_inputs(n=400, seed=3):
    rng = np.random.default_rng(seed)
    q = 2 * math.pi / 2048
    angles = np.cumsum(rng.normal(0, 0.002, (n, 2)), axis=0) + [0.1, 0.05]
    return np.round(angles / q) * q, rng.uniform(-3, 3, n)


@pytest.mark.needs_cc
def test_kalman_filter_python_and_c_agree_per_step():
    from furutagen.codegen.engine import _bind_control, _Controller, c_controller, load
    from furutagen.sim.closed_loop import Encoders

    kf = KalmanEstimator(design_kalman(QUBE, 0.002, 2048))
    lib = _bind_control(load(QUBE.model, QUBE.actuator))
    c = c_controller(make_controller(QUBE, "lqr", 0.002), Encoders(2048), kf)
    state = (ctypes.c_char * 4096)()            # furuta_controller_state (opaque here, ample room)
    dbl = ctypes.POINTER(ctypes.c_double)
    lib.furuta_estimator_reset.argtypes = [ctypes.POINTER(_Controller), ctypes.c_void_p, dbl]
    lib.furuta_estimator_update.argtypes = [ctypes.POINTER(_Controller), ctypes.c_void_p, dbl, ctypes.c_double, dbl]
    Q, U = _filter_inputs()
    q0 = np.ascontiguousarray(Q[0])
    lib.furuta_estimator_reset(ctypes.byref(c), state, q0.ctypes.data_as(dbl))
    kf.reset(Q[0])
    worst = 0.0
    for k in range(1, len(Q)):
        qk, out = np.ascontiguousarray(Q[k]), np.zeros(4)
        lib.furuta_estimator_update(ctypes.byref(c), state, qk.ctypes.data_as(dbl), float(U[k - 1]),
                                    out.ctypes.data_as(dbl))
        worst = max(worst, float(np.max(np.abs(out - kf.update(Q[k], U[k - 1])))))
    assert worst < 1e-9


@pytest.mark.needs_cc
def test_kalman_halves_the_velocity_error_of_the_filtered_difference_and_meets_its_prediction():
    runs = {est: simulate(QUBE, x0=(0, 0.2, 0, 0), controller="lqr", t_final=4.0, engine="c",
                          encoder_counts=2048, estimator=est) for est in ("diff", "kalman")}
    d, k = (runs[e].controller["estimator"] for e in ("diff", "kalman"))
    assert d["kind"] == "diff" and k["kind"] == "kalman"
    for v in ("dtheta0", "dtheta1"):
        assert k["rms_error"][v] <= 0.5 * d["rms_error"][v]
        assert abs(k["rms_error"][v] / k["predicted_rms_error"][v] - 1) < 0.3, (v, k)
    # the measured error is the error of the estimate the controller used, against the true state
    r = runs["kalman"]
    assert k["rms_error"]["dtheta1"] == pytest.approx(float(np.sqrt(np.mean((r.estimate[:, 3] - r.x[:, 3]) ** 2))))


@pytest.mark.needs_cc
def test_kalman_in_python_and_c_closed_loops_agree():
    py = simulate(QUBE, x0=(0, 0.2, 0, 0), controller="lqg", t_final=0.5, engine="scipy", encoder_counts=2048,
                  rtol=1e-11, atol=1e-11)
    c = simulate(QUBE, x0=(0, 0.2, 0, 0), controller="lqg", t_final=0.5, engine="c", encoder_counts=2048,
                 rtol=1e-11, atol=1e-11)
    assert py.controller["kind"] == c.controller["kind"] == "lqg"
    assert np.max(np.abs(py.estimate - c.estimate)) < 1e-6 and np.max(np.abs(py.x - c.x)) < 1e-6


def test_ekf_tracks_a_swing_and_kalman_is_refused_on_the_c_engine_for_ekf():
    ekf = EKFEstimator(QUBE, 0.002, 2048)
    r = simulate(QUBE, x0=(0, math.pi - 1.0, 0, 0), u="zero", t_final=1.0, points=501, engine="scipy",
                 method="DOP853", rtol=1e-10, atol=1e-10)
    q = 2 * math.pi / 2048
    Q = np.round(r.x[:, :2] / q) * q
    x = ekf.reset(Q[0])
    errs = []
    for k in range(1, len(Q)):
        x = ekf.update(Q[k], 0.0)
        errs.append(np.abs(x - r.x[k]))
    late = np.array(errs[100:])
    assert np.max(late[:, 3]) < 0.2      # rad/s, a swing of 1 rad (peak rate ~ 8 rad/s)
    with pytest.raises(Exception, match="diff and kalman"):
        simulate(QUBE, x0=(0, 0.2, 0, 0), controller="lqr", t_final=0.1, engine="c", encoder_counts=2048,
                 estimator="ekf")


def test_estimator_input_errors_exit_2(tmp_path):
    for args, message in ((["--estimator", "kalman"], "encoder-counts"),
                          (["--encoder-counts", "2048", "--process-noise", "5"], "--estimator"),
                          (["--estimator", "kalman", "--encoder-counts", "2048", "--process-noise", "-1"],
                           "process-noise")):
        r = invoke("simulate", "--preset", "qube2", "--controller", "lqr", "--engine", "c", "--t-final", "0.1",
                   "--no-plots", "--out", tmp_path / "x", *args)
        assert r.exit_code == 2 and message in r.output, (args, r.output)
    r = invoke("control", "kalman", "--preset", "qube2", "--encoder-counts", "2")
    assert r.exit_code == 2


def test_control_kalman_json():
    d = json.loads(invoke("control", "kalman", "--preset", "qube2", "--format", "json").output)
    assert np.array(d["L"]).shape == (4, 2) and len(d["estimator_eigenvalues"]) == 4
    assert set(d["predicted_rms_error"]) == {"theta0", "theta1", "dtheta0", "dtheta1"}
    assert len(d["lqg"]["closed_loop_eigenvalues"]) == 8
    q = json.loads(invoke("control", "kalman", "--preset", "qube2", "--format", "json",
                          "--convention", "quanser").output)
    S = np.diag([1, -1, 1, -1.0])
    assert np.allclose(np.array(q["L"]), S @ np.array(d["L"]) @ S[:2, :2])


# ---------------------------------------------------------------- your own gains and settings

def test_pole_placement_places_the_poles():
    poles = [-5, -6, -20 + 5j, -20 - 5j]
    for dt in (None, 0.002):
        d = design_place(QUBE, poles, dt)
        got = np.sort_complex(np.asarray(d.continuous_equivalent))
        assert np.allclose(got, np.sort_complex(np.array(poles, dtype=complex)), atol=1e-6)
    r = invoke("control", "place", "--preset", "qube2", "--poles=-5,-6,-20+5j,-20-5j", "--format", "json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["design_model"]["coulomb"] == "excluded"
    assert invoke("control", "place", "--preset", "qube2", "--poles=1,-6,-7,-8").exit_code == 2
    assert invoke("control", "place", "--preset", "qube2", "--poles=-5,-6,-20+5j,-7").exit_code == 2


@pytest.mark.needs_cc
def test_simulate_with_your_own_gain_in_the_quanser_convention(tmp_path):
    lqr = design_lqr(QUBE, dt=0.002)
    K_q = get_convention("quanser").gain_out(lqr.K)
    out = tmp_path / "g"
    r = invoke("simulate", "--preset", "qube2", "--controller", "lqr", "--engine", "c", "--t-final", "1",
               "--no-plots", "--convention", "quanser", "--gain", ",".join(repr(float(k)) for k in K_q),
               "--x0", "0,-0.1,0,0", "--out", out)
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())["controller"]
    assert s["gain_source"] == "given" and np.allclose(s["K"], K_q)   # summary in the file's convention
    assert invoke("simulate", "--preset", "qube2", "--controller", "lqr", "--gain", "1,2,3",
                  "--out", tmp_path / "h").exit_code == 2
    assert invoke("simulate", "--preset", "qube2", "--controller", "lqr", "--gain", "1,2,3,4", "--q", "1,1,1,1",
                  "--out", tmp_path / "h").exit_code == 2


def test_swingup_settings_from_the_command_line_and_the_parameter_file(tmp_path):
    from furutagen.cli.common import swingup_settings

    f = tmp_path / "p.toml"
    f.write_text('base = "qube2"\n[parameters]\nfc0 = 3e-4\n[swingup]\nenergy_gain = 800\ncatch_angle = 0.25\n')
    s = swingup_settings(QUBE, str(f), ("catch_angle=0.2",))
    assert s.energy_gain == 800 and s.catch_angle == 0.2           # the command line wins
    with pytest.raises(Exception, match="unknown swing-up setting"):
        swingup_settings(QUBE, None, ("nonsense=1",))
    r = invoke("simulate", "--preset", "qube2", "--controller", "swingup", "--swingup", "release_angle=0.1",
               "--out", tmp_path / "x")
    assert r.exit_code == 2 and "release_angle" in r.output
