"""Identification: synthetic logs from known parameters are recovered within their uncertainty."""
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.core.errors import SolverError
from furutagen.identify.fit import identify
from furutagen.identify.excite import signal
from furutagen.identify.log import Log
from furutagen.model.params import load_config
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate
from furutagen.sim.torque import held

BASE = preset_plant("qube2", "paper")   # the model these recoveries were measured on (qube2 defaults to rigid)
COUNTS = 2048
Q = 2 * math.pi / COUNTS


def synthetic_log(true, kind="multisine", amplitude=2.0, duration=4.0, rate=500.0, noise=None, rng=None):
    """Simulate ``true`` under an excitation (tight tolerances), quantise the angles as encoders do."""
    t, u = signal(kind, amplitude, duration, rate)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-11, atol=1e-11)
    theta = np.round(r.x[:, :2] / Q) * Q
    if noise:
        theta = theta + rng.normal(0, noise, theta.shape)
    return Log("synthetic", r.t, theta, u), r


def write_log(path, log):
    path.write_text("t,theta0,theta1,u\n" + "".join(
        f"{t!r},{a!r},{b!r},{u!r}\n" for t, (a, b), u in zip(log.t.tolist(), log.theta.tolist(), log.u.tolist())))


@pytest.mark.slow
def test_changed_inertia_and_friction_recovered_within_uncertainty():
    true = BASE.with_params(BASE.params.replace(I0=BASE.params.I0 * 0.8, I1=BASE.params.I1 * 1.3,
                                                b1=2e-4, fc0=4e-4))
    log, _ = synthetic_log(true)
    fit = identify(BASE, log, ["I0", "I1", "b1", "fc0"], encoder_counts=COUNTS)
    assert fit.converged
    for name in fit.free:
        err = fit.estimates[name] - getattr(true.params, name)
        assert abs(err) < 4 * fit.std_errors[name], (name, err, fit.std_errors[name])
        assert fit.std_errors[name] < 0.05 * abs(getattr(true.params, name))
    assert fit.rms_residual["theta1"] == pytest.approx(Q / math.sqrt(12), rel=0.2)
    corr = np.array(fit.correlation)
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)


def test_pendulum_only_swing_names_what_it_can_see():
    held = BASE.with_params(BASE.params.replace(I0=1e3))   # the arm held still
    r = simulate(held, x0=(0, math.pi - 0.6, 0, 0), u="zero", t_final=2.0, points=1001, engine="scipy",
                 method="DOP853", rtol=1e-12, atol=1e-12)
    log = Log("swing", r.t, r.x[:, :2], np.zeros(len(r.t)))
    with pytest.raises(SolverError) as info:
        identify(held, log, ["I1", "m1", "l1"])
    message = str(info.value)
    assert "not identifiable" in message and "I1 + m1 l1^2" in message and "m1 l1" in message
    fit = identify(held, log, ["I1", "b1"])                 # a seen pair is fitted
    assert fit.estimates["I1"] == pytest.approx(BASE.params.I1, rel=1e-6)


def test_motor_constant_and_gear_are_seen_only_as_a_product():
    r = simulate(BASE, x0=(0, math.pi, 0, 0), u="sine:1.5:1.0", t_final=2.0, points=1001)
    log = Log("k", r.t, r.x[:, :2], r.u)
    with pytest.raises(SolverError, match="eta Kg km / Rm"):
        identify(BASE, log, ["Kg", "km"])


def test_cli_identify_fit_toml_round_trip(tmp_path, rng):
    true = BASE.with_params(BASE.params.replace(b1=2e-4))
    log, _ = synthetic_log(true, duration=2.0, rate=250.0)
    data = tmp_path / "log.csv"
    write_log(data, log)
    fit_file, fig = tmp_path / "fit.toml", tmp_path / "fit.png"
    r = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--model", "paper",   # BASE's model
                                  "--data", str(data), "--free", "b1",
                                  "--encoder-counts", str(COUNTS), "--out", str(fit_file), "--figure",
                                  str(fig), "--format", "json", "--quiet"])
    assert r.exit_code == 0, r.output
    import json

    out = json.loads(r.output)
    for key in ("estimates", "std_errors", "correlation", "rms_residual", "converged", "iterations",
                "wall_time_s"):
        assert key in out
    assert abs(out["estimates"]["b1"] - 2e-4) < 4 * out["std_errors"]["b1"]
    cfg = load_config(None, fit_file)
    assert cfg.base == "qube2" and cfg.actuator == "dcmotor" and cfg.params.b1 == out["estimates"]["b1"]
    assert fig.stat().st_size > 10_000
    sim = CliRunner().invoke(main, ["simulate", "--params", str(fit_file), "--voltage", "step:1:0",
                                    "--t-final", "0.5", "--out", str(tmp_path / "s"), "--no-plots", "--quiet"])
    assert sim.exit_code == 0, sim.output


@pytest.mark.parametrize("text, message", [
    ("", "is empty"),
    ("t,theta0,theta1,u\n", "only the header"),
    ("t,theta0,u\n0,0,0\n", "missing column(s) theta1"),
    ("t,theta0,theta1,u\n" + "".join(f"{k * 0.01},0,3,0\n" for k in range(30)) + "0.1,0,3,0\n",
     "strictly increasing"),
    ("t,theta0,theta1,u\n0,0,3,0\n0,0,3,0\n" + "".join(f"{k * 0.01},0,3,0\n" for k in range(1, 30)),
     "strictly increasing"),
    ("t,theta0,theta1,u\n" + "".join(f"{k * 0.01},0,nan,0\n" for k in range(30)), "must be finite"),
    ("t,theta0,theta1,u\n" + "".join(f"{k * 0.01},0,3,0\n" for k in range(5)), "too short"),
    ("t,theta0,theta1,u\n" + "".join(f"{k * 0.01},0,x,0\n" for k in range(30)), "not a number"),
])
def test_bad_logs_exit_2(tmp_path, text, message):
    data = tmp_path / "log.csv"
    data.write_text(text)
    out = tmp_path / "fit.toml"
    r = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--data", str(data), "--free", "b1",
                                  "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output and not out.exists()


@pytest.mark.parametrize("free, message", [("mass", "unknown parameter"), ("g", "fixed by structure"),
                                           ("v_eps", "fixed by structure"), ("I1n", "paper model has no"),
                                           ("b1,b1", "twice"), ("", "at least one")])
def test_bad_free_sets_exit_2(tmp_path, free, message):
    data = tmp_path / "log.csv"
    data.write_text("t,theta0,theta1,u\n" + "".join(f"{k * 0.01},0,3,0\n" for k in range(30)))
    # --model paper: qube2's default model is rigid (issue 21), which has I1n
    r = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--model", "paper", "--data", str(data),
                                  "--free", free])
    assert r.exit_code == 2 and message in r.output


def test_excite_writes_a_signal_that_keeps_the_pendulum_near_hanging(tmp_path):
    for kind in ("chirp", "multisine", "prbs"):
        out = tmp_path / f"{kind}.csv"
        r = CliRunner().invoke(main, ["excite", "--preset", "qube2", "--kind", kind, "--amplitude", "1",
                                      "--duration", "2", "--out", str(out), "--quiet"])
        assert r.exit_code == 0, r.output
        rows = np.loadtxt(out, delimiter=",", skiprows=1)
        assert out.read_text().startswith("t,u\n") and np.max(np.abs(rows[:, 1])) <= 1.0 + 1e-12
        assert np.allclose(np.diff(rows[:, 0]), 1e-3)
    too_big = CliRunner().invoke(main, ["excite", "--preset", "qube2", "--amplitude", "9", "--duration", "4",
                                        "--max-swing", "0.1", "--out", str(tmp_path / "big.csv")])
    assert too_big.exit_code == 1 and "lower --amplitude" in too_big.output
    over = CliRunner().invoke(main, ["excite", "--preset", "qube2", "--amplitude", "20", "--out",
                                     str(tmp_path / "o.csv")])
    assert over.exit_code == 2 and "u_max" in over.output
    assert not (tmp_path / "big.csv").exists() and not (tmp_path / "o.csv").exists()


def test_free_run_follows_a_log_that_does_not_start_at_zero():
    from furutagen.identify.fit import free_run

    log, _ = synthetic_log(BASE, duration=1.0, rate=250.0)
    fit = identify(BASE, log, ["b1"], encoder_counts=COUNTS)
    shifted = Log("later", log.t + 2.5, log.theta, log.u)     # the rig's clock started earlier
    t0, y0, sim0 = free_run(fit, log)
    t1, y1, sim1 = free_run(fit, shifted)
    assert np.allclose(t1, t0 + 2.5) and np.allclose(sim1, sim0, atol=1e-12)
    assert np.max(np.abs(sim0 - y0)) < 5 * Q
