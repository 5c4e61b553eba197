"""Issue 36: standard errors that allow for coloured residuals, residual tests and a verdict that
never says "good" beside a failed one, the input delay, the linear start, --max-iter with the
best iterate and a hint, and --plan (the Fisher information before fitting)."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.identify import uncertainty as unc
from furutagen.identify.excite import signal
from furutagen.identify.fit import NotConverged, identify, verdict
from furutagen.identify.log import Log
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate
from furutagen.sim.torque import held

QUBE = preset_plant("qube2")
COUNTS = 2048
Q = 2 * math.pi / COUNTS


def qube_log(true, duration=3.0, delay=0.0, amplitude=1.0, rate=1000.0):
    """A continuous-time log of ``true`` under the multisine, the input ``delay`` s late, quantised."""
    t, u = signal("multisine", amplitude, duration, rate)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t + delay, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-10, atol=1e-10)
    return Log("synthetic", r.t, np.round(r.x[:, :2] / Q) * Q, u)


def write_log(path, log):
    path.write_text("t,theta0,theta1,u\n" + "".join(
        f"{t!r},{a!r},{b!r},{u!r}\n" for t, (a, b), u in zip(log.t.tolist(), log.theta.tolist(), log.u.tolist())))


def ar1(rng, n, a):
    e = rng.normal(size=n)
    for k in range(1, n):
        e[k] = a * e[k - 1] + math.sqrt(1 - a * a) * e[k]
    return e


def test_block_covariance_matches_the_exact_variance_under_ar1_errors_where_the_white_one_does_not():
    """A regression with AR(1) errors (coefficient 0.9), where the estimate's exact variance is
    known in closed form: the batch-means sandwich is within 40 % of it, the white-noise one is
    less than half of it (the factor (1 + a) / (1 - a) = 19 on a slow regressor)."""
    rng = np.random.default_rng(3)
    n, a = 4000, 0.9
    t = np.linspace(0, 1, n)
    X = np.column_stack([np.sin(2 * np.pi * 3 * t), np.cos(2 * np.pi * 2 * t)])   # (n, 2)
    e = ar1(rng, n, a)
    K = np.repeat(X, 2, axis=0) / math.sqrt(2)          # two residuals per sample, as in the fit
    r = np.repeat(e, 2) / math.sqrt(2) - K @ np.linalg.lstsq(K, np.repeat(e, 2) / math.sqrt(2), rcond=None)[0]
    P = np.eye(2)
    lags = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    Sigma = a ** lags                                    # the errors' covariance (unit variance)
    Hi = np.linalg.inv(X.T @ X)
    exact = np.sqrt(np.diag(Hi @ X.T @ Sigma @ X @ Hi))
    block, dof = unc.block_covariance(K, r, P)
    white = unc.white_covariance(K, r, P, float(r @ r) / (len(r) - 2))
    assert dof == unc.BLOCKS - 1
    assert np.all(np.abs(np.sqrt(np.diag(block)) / exact - 1) < 0.4), (np.sqrt(np.diag(block)), exact)
    assert np.all(np.sqrt(np.diag(white)) < 0.5 * exact)


def test_residual_tests_pass_white_noise_and_fail_coloured_or_input_driven_residuals():
    rng = np.random.default_rng(7)
    n = 8000
    u = np.sin(np.linspace(0, 40, n)) + rng.normal(0, 0.3, n)
    white = np.column_stack([rng.normal(size=n), rng.normal(size=n)])
    assert unc.residual_tests(white, u)["pass"]
    coloured = np.column_stack([ar1(rng, n, 0.5), rng.normal(size=n)])
    tests = unc.residual_tests(coloured, u)
    assert not tests["whiteness"]["theta0"]["pass"] and tests["whiteness"]["theta1"]["pass"]
    driven = white + np.column_stack([np.zeros(n), 0.2 * np.roll(u, 3)])       # the input leaks in
    tests = unc.residual_tests(driven, u)
    assert not tests["input"]["theta1"]["pass"] and tests["input"]["theta0"]["pass"] and not tests["pass"]


@pytest.mark.parametrize("ratio, passed, poor", [(0.9, True, False), (0.9, False, False), (3.0, True, False),
                                                 (3.0, False, False), (12.0, True, True), (12.0, False, True)])
def test_verdict_is_good_only_at_the_noise_with_passed_tests(ratio, passed, poor):
    v = verdict({"ratio": ratio, "poor": poor}, {"pass": passed})
    assert (v == "good") == (ratio <= 1.5 and passed and not poor)
    assert (v == "POOR") == poor


def test_input_delay_is_estimated_and_the_parameters_stay_within_their_intervals():
    """A 0.5 ms input delay the model does not have: without the delay the fit puts a parameter
    many standard errors from the truth; with it (the default) the delay comes back and every
    parameter is within 4 of its standard errors (a calibrated error exceeds that once in 16000)."""
    p = QUBE.params
    true = QUBE.with_params(p.replace(I1=p.I1 * 1.1, b1=1e-4, fc0=3e-4))
    log = qube_log(true, duration=4.0, delay=5e-4)
    free = ["I1", "b1", "fc0"]
    fit = identify(QUBE, log, free, encoder_counts=COUNTS)
    assert fit.input_delay["estimate_s"] == pytest.approx(5e-4, abs=3 * fit.input_delay["std_error_s"] + 5e-6)
    for k in free:
        assert abs(fit.estimates[k] - getattr(true.params, k)) < 4 * fit.std_errors[k], (k, fit.estimates[k])
    blind = identify(QUBE, log, free, encoder_counts=COUNTS, fit_delay=False)
    worst = max(abs(blind.estimates[k] - getattr(true.params, k)) / blind.std_errors[k] for k in free)
    assert worst > 4 and blind.input_delay is None
    assert not blind.residual_tests["pass"]


def test_linear_guess_lands_nearer_the_truth_and_predicts_the_log_better_than_the_base():
    """The guess is biased (filtered derivatives, errors in the variables) but lands near what
    the base values miss most, and predicts the log better: the fit then starts from it."""
    from furutagen.identify.fit import DELAY_SCALE
    from furutagen.identify.initial import linear_guess, start_cost

    p = QUBE.params
    true = QUBE.with_params(p.replace(m1=p.m1 * 1.1, I1=p.I1 * 1.3, b1=2e-4, fc0=4e-4))
    log = qube_log(true, duration=4.0)
    free = ["m1", "I1", "b1", "fc0"]
    guess = linear_guess(QUBE, log, free)
    assert set(guess) == set(free)
    for k in ("I1", "b1", "fc0"):
        base_err = abs(getattr(p, k) - getattr(true.params, k))
        assert abs(guess[k] - getattr(true.params, k)) < 0.5 * base_err, (k, guess[k], getattr(true.params, k))
    assert guess["m1"] == pytest.approx(true.params.m1, rel=0.2)
    scale = np.array([p.m1, p.I1, p.b1, 1e-3, DELAY_SCALE])
    z_guess = np.array([guess[k] for k in free] + [0.0]) / scale
    base_cost, guess_cost = start_cost(QUBE, log, free + ["delay"], scale, [np.r_[np.ones(4), 0.0], z_guess])
    assert guess_cost < 0.5 * base_cost


def test_cli_reports_intervals_correlations_tests_and_never_good_beside_a_failed_test(tmp_path):
    p = QUBE.params
    log = qube_log(QUBE.with_params(p.replace(b1=1.5e-4, fc0=3e-4)), duration=2.0)
    f = tmp_path / "log.csv"
    write_log(f, log)
    r = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--data", str(f), "--free", "b1,fc0",
                                  "--encoder-counts", str(COUNTS), "--quiet"])
    assert r.exit_code == 0, r.output
    text = r.output
    assert "95 % [" in text and "correlation:" in text and "residual test theta0" in text
    [quality] = [x for x in text.splitlines() if "fit quality" in x]
    if "FAIL" in text:
        assert "good" not in quality, text
    data = json.loads(CliRunner().invoke(main, ["identify", "--preset", "qube2", "--data", str(f), "--free",
                                                "b1,fc0", "--encoder-counts", str(COUNTS), "--format", "json",
                                                "--quiet"]).output)
    for k in ("b1", "fc0"):
        lo, hi = data["confidence_intervals_95"][k]
        assert lo < data["estimates"][k] < hi
    assert data["quality"]["verdict"] != "good" or data["residual_tests"]["pass"]
    assert data["quality"]["verdict"] in quality
    assert data["uncertainty"]["method"] == "max(batch means, Newey-West)" and data["input_delay"] is not None


def test_max_iter_stops_with_the_best_iterate_a_hint_and_one_error_line(tmp_path):
    p = QUBE.params
    log = qube_log(QUBE.with_params(p.replace(I1=p.I1 * 1.3, b1=2e-4, fc0=4e-4)), duration=2.0)
    f = tmp_path / "log.csv"
    write_log(f, log)
    out = tmp_path / "fit.toml"
    r = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--data", str(f), "--free", "I1,b1,fc0",
                                  "--encoder-counts", str(COUNTS), "--max-iter", "1", "--out", str(out)])
    assert r.exit_code == 1, r.output
    errors = [x for x in r.output.splitlines() if x.startswith("Error:")]
    assert len(errors) == 1 and "did not converge" in errors[0] and "hint:" in errors[0]
    assert "best iterate of I1, b1, fc0" in r.output and "rms residual" in r.output
    # the Error line names every solver that ran, so the best iterate's solver is in it
    [best] = [x for x in r.output.splitlines() if x.startswith("best iterate")]
    assert best.split("NOT converged: ")[1].split()[0] in errors[0]
    assert "iteration   1: cost" in r.output          # progress on stderr (CliRunner mixes it in)
    assert not out.exists()
    with pytest.raises(NotConverged) as info:
        identify(QUBE, log, ["I1", "b1", "fc0"], encoder_counts=COUNTS, max_iter=1)
    assert set(info.value.best["estimates"]) == {"I1", "b1", "fc0"}
    bad = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--data", str(f), "--free", "I1",
                                    "--max-iter", "0"])
    assert bad.exit_code == 2


def test_plan_names_rank_and_warns_about_what_a_log_cannot_identify(tmp_path):
    # the arm held still (a huge I0): the pendulum swings, the arm never reverses
    still = QUBE.with_params(QUBE.params.replace(I0=1e3))
    r = simulate(still, x0=(0, math.pi - 0.5, 0, 0), u="zero", t_final=2.0, points=2001, engine="scipy",
                 method="DOP853", rtol=1e-11, atol=1e-11)
    f = tmp_path / "swing.csv"
    write_log(f, Log("swing", r.t, np.round(r.x[:, :2] / Q) * Q, np.zeros(len(r.t))))
    res = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--set", "I0=1000", "--data", str(f),
                                    "--free", "I1,b1,fc0", "--plan", "--encoder-counts", str(COUNTS),
                                    "--format", "json", "--quiet"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["identifiable"]["I1"] and data["identifiable"]["b1"] and not data["identifiable"]["fc0"]
    assert any(w.startswith("fc0") for w in data["warnings"])
    assert data["rank"] <= 3 and data["expected_std_errors"]["I1"] > 0
    # a planned input (excite's CSV): the default multisine determines the five parameters
    u = tmp_path / "u.csv"
    assert CliRunner().invoke(main, ["excite", "--preset", "qube2", "--amplitude", "1", "--duration", "4",
                                     "--out", str(u), "--quiet"]).exit_code == 0
    res = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--plan", "--input", str(u), "--free",
                                    "m1,I1,b0,b1,fc0", "--encoder-counts", str(COUNTS), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "Fisher rank 5 of 5" in res.output and "NOT identifiable" not in res.output
    # bad combinations and a bad planned input: one Error line, exit 2
    for args in (["--plan"], ["--input", str(u)], ["--plan", "--input", str(u), "--data", str(f)],
                 ["--plan", "--input", str(tmp_path / "missing.csv")]):
        bad = CliRunner().invoke(main, ["identify", "--preset", "qube2", "--free", "I1", *args])
        assert bad.exit_code == 2, (args, bad.output)
        assert len([x for x in bad.output.splitlines() if x.startswith("Error:")]) == 1


def chirp_log(true, duration=3.0, start=0.0):
    """A second experiment: a chirp (not the fit's multisine), from ``start`` s on (moving then)."""
    t, u = signal("chirp", 0.8, duration + start, 1000.0)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-10, atol=1e-10)
    keep = r.t >= start - 1e-12
    return Log("validation", r.t[keep], np.round(r.x[keep, :2] / Q) * Q, u[keep])


def test_validation_scores_the_fitted_model_above_the_base_on_a_second_experiment():
    """Issue 36.6: the true model predicts a second, different experiment (a chirp, started while
    moving) to within the encoder's quantisation; the base values, 30 % off in I1, predict it worse;
    the start's velocities come from the log (a start at rest would miss the motion)."""
    from furutagen.identify.validate import initial_state, normalised_fit, validate

    p = QUBE.params
    true = QUBE.with_params(p.replace(I1=p.I1 * 1.3, b1=2e-4))
    log = chirp_log(true, duration=3.0, start=0.7)
    x_true = simulate(true, x0=(0, math.pi, 0, 0), u=held(*signal("chirp", 0.8, 3.7, 1000.0)), t_final=0.7,
                      points=2, engine="scipy", method="DOP853", rtol=1e-10, atol=1e-10).x[-1]
    rough, x0 = initial_state(log), initial_state(log, true)
    assert np.allclose(x0[2:], x_true[2:], atol=5e-3, rtol=5e-3), (x0, x_true)
    assert np.max(np.abs(np.subtract(x0[2:], x_true[2:]))) < np.max(np.abs(np.subtract(rough[2:], x_true[2:])))
    good = validate(true, log)
    base = validate(QUBE, log)
    assert min(good.fit_percent) > 95.0, good.fit_percent
    assert all(g > b for g, b in zip(good.fit_percent, base.fit_percent)), (good.fit_percent, base.fit_percent)
    assert max(good.rms) < 10 * Q
    y = np.sin(np.linspace(0, 6, 200))
    assert normalised_fit(y, y) == 100.0 and normalised_fit(y, np.full_like(y, y.mean())) == pytest.approx(0.0)


def test_cli_validate_prints_the_score_writes_its_figure_and_refuses_what_cannot_be_run(tmp_path):
    from conftest import one_error

    p = QUBE.params
    true = QUBE.with_params(p.replace(b1=1.5e-4, fc0=3e-4))
    fit_log, check = tmp_path / "fit.csv", tmp_path / "check.csv"
    write_log(fit_log, qube_log(true, duration=2.0))
    write_log(check, chirp_log(true, duration=2.0, start=0.3))
    base = ["identify", "--preset", "qube2", "--data", str(fit_log), "--free", "b1,fc0", "--encoder-counts",
            str(COUNTS), "--quiet"]
    r = CliRunner().invoke(main, [*base, "--validate", str(check), "--validate-figure", str(tmp_path / "v.png")])
    assert r.exit_code == 0, r.output
    [line] = [x for x in r.output.splitlines() if "validation on" in x]
    assert str(check) in line and "fit theta0" in line
    assert (tmp_path / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(CliRunner().invoke(main, [*base, "--validate", str(check), "--format", "json"]).output)
    v = data["validation"]
    assert v["log"] == str(check) and min(v["fit_percent"].values()) > 90.0, v
    one_error(CliRunner().invoke(main, [*base, "--validate-figure", str(tmp_path / "w.png")]), 2, "--validate")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,theta0,theta1,u\n0,0,nan,0\n")
    one_error(CliRunner().invoke(main, [*base, "--validate", str(bad)]), 2)
    assert not (tmp_path / "w.png").exists()


def test_design_starts_from_the_default_multisine_and_is_never_worse_than_it():
    """Issue 36.5: zero coefficients are the default multisine (equal lines, Schroeder's phases),
    so the search's start is the default and the designed signal's D-efficiency is >= 1; the
    design keeps the peak, the swing and the arm limits."""
    from furutagen.identify.design import designed_multisine, schroeder, spectrum
    from furutagen.identify.excite import multisine_band

    t, default = signal("multisine", 1.0, 5.0, 200.0)
    freqs = multisine_band(200.0)
    flat = schroeder(t, freqs, spectrum(np.zeros(5), freqs))
    assert np.allclose(flat / np.max(np.abs(flat)), default / np.max(np.abs(default)), atol=1e-12)
    made = designed_multisine(QUBE, ["m1", "b0", "b1"], 1.0, 5.0, 200.0, max_swing=0.4, max_arm=2.0, evaluations=10)
    assert made.d_efficiency >= 1.0 and made.evaluations <= 11
    assert np.max(np.abs(made.u)) <= 1.0 + 1e-12 and made.swing <= 0.4 and made.arm_range <= 2.0
    assert sum(made.powers) == pytest.approx(1.0)
    # the report's standard errors are identify --plan's on the written signal
    from furutagen.identify.design import _free_run
    from furutagen.identify.plan import plan

    res = plan(QUBE, Log("x", made.t, _free_run(QUBE, made.t, made.u), made.u), ["m1", "b0", "b1"], None)
    assert res["expected_std_errors"] == pytest.approx(made.design_se, rel=1e-9)


def test_cli_design_writes_the_signal_and_refuses_what_it_cannot_design(tmp_path):
    from conftest import one_error

    base = ["excite", "--preset", "qube2", "--amplitude", "1", "--out", str(tmp_path / "u.csv")]
    one_error(CliRunner().invoke(main, [*base, "--design", "d-optimal"]), 2, "--free")
    one_error(CliRunner().invoke(main, [*base, "--free", "m1"]), 2, "--design")
    one_error(CliRunner().invoke(main, [*base, "--design", "d-optimal", "--free", "m1", "--kind", "chirp"]), 2,
              "--kind chirp")
    one_error(CliRunner().invoke(main, [*base, "--design", "d-optimal", "--free", "m1", "--max-arm", "-1"]), 2,
              "--max-arm")
    one_error(CliRunner().invoke(main, [*base, "--design", "d-optimal", "--free", "nope"]), 2, "nope")
    one_error(CliRunner().invoke(main, [*base, "--evaluations", "8"]), 2, "--design")
    r = CliRunner().invoke(main, [*base, "--design", "d-optimal", "--free", "m1", "--evaluations", "3"])
    assert r.exit_code == 2 and "--evaluations" in r.output
    assert not (tmp_path / "u.csv").exists()


def test_cli_design_search_stops_at_its_evaluations(tmp_path):
    """--evaluations caps the search (the docs build runs the design at a size of seconds): the
    report counts at most that many (Nelder-Mead may stop on its tolerance first) and the signal is
    written."""
    import re

    out = tmp_path / "u.csv"
    r = CliRunner().invoke(main, ["excite", "--preset", "qube2", "--amplitude", "1", "--duration", "5", "--rate",
                                  "100", "--design", "d-optimal", "--free", "b0", "--evaluations", "7", "--quiet",
                                  "--out", str(out)])
    assert r.exit_code == 0, r.output
    made = int(re.search(r"(\d+) evaluations of the Fisher information", r.output).group(1))
    assert 1 <= made <= 7
    assert out.is_file() and out.read_text().startswith("t,u\n")


def test_the_fits_jit_leaves_nothing_in_the_working_folder(tmp_path, monkeypatch):
    """CasADi's JIT writes jit_tmp*.c and objects to the current folder unless given a directory
    (they were once committed by accident): the fit's go to a private temporary folder."""
    from furutagen.identify.fit import _jit_options

    opts = _jit_options()
    if not opts:
        pytest.skip("no C compiler: the step is interpreted")
    import casadi as ca

    monkeypatch.chdir(tmp_path)
    x = ca.SX.sym("x")
    f = ca.Function("square", [x], [x * x], opts)
    assert float(f(3.0)) == 9.0
    assert list(tmp_path.iterdir()) == []


def test_minimax_design_improves_every_parameters_expected_error():
    """The minimax criterion protects every parameter: its design's expected standard errors
    are each below the default multisine's (the criterion is the worst gain, a log ratio; the D
    value only orders designs that improve every parameter)."""
    from furutagen.identify.design import criterion_value, designed_multisine

    F = np.diag([4.0, 1.0])
    assert criterion_value("d-optimal", F, {}, {}) == pytest.approx(math.log(4.0) / 2)
    se0 = {"a": 1.0, "b": 1.0}
    assert criterion_value("minimax", F, {"a": 0.5, "b": 1.1}, se0) == pytest.approx(math.log(1 / 1.1))
    better = criterion_value("minimax", F, {"a": 0.5, "b": 0.8}, se0)
    assert better == pytest.approx(math.log(1 / 0.8) + 1e-3 * math.log(4.0) / 2)
    assert criterion_value("minimax", F, se0, se0) == 0.0            # the default scores 0
    free = ["m1", "I1", "b0", "b1", "fc0"]
    made = designed_multisine(QUBE, free, 1.0, 5.0, 200.0, max_swing=0.5, evaluations=25, criterion="minimax")
    assert made.criterion == "minimax"
    ratios = [made.design_se[k] / made.default_se[k] for k in free]
    assert max(ratios) < 1.0, ratios
    assert np.max(np.abs(made.u)) <= 1.0 + 1e-12 and made.swing <= 0.5


def test_a_design_judged_over_a_range_improves_every_parameter_on_every_corner():
    """--design-range: the minimax design is judged on the model and each corner of the box (the
    worst plant counts), so every expected error shrinks on each of them; ranges are validated."""
    from conftest import one_error

    from furutagen.identify.design import designed_multisine, parse_ranges

    free = ["m1", "b0", "fc0"]
    ranges = parse_ranges(["fc0=1e-4:6e-4"], QUBE)
    made = designed_multisine(QUBE, free, 1.0, 5.0, 200.0, max_swing=0.5, evaluations=20, criterion="minimax",
                              ranges=ranges)
    assert [sc["values"] for sc in made.scenarios] == [{"fc0": 0.0}, {"fc0": 1e-4}, {"fc0": 6e-4}]
    assert max(sc["se_ratio"][k] for sc in made.scenarios for k in free) < 1.0, made.scenarios
    assert made.scenarios[0]["se_ratio"] == {k: made.design_se[k] / made.default_se[k] for k in free}
    base = ["excite", "--preset", "qube2", "--amplitude", "1", "--design", "minimax", "--free", "m1"]
    for bad, said in (("fc0=1e-4", "NAME=LOW:HIGH"), ("nope=1:2", "nope"), ("fc0=2:1", "LOW < HIGH"),
                      ("m1=0:1", "m1"), ("g=9:10", "fixed by structure")):
        one_error(CliRunner().invoke(main, [*base, "--design-range", bad, "--out", "never.csv"]), 2, said)


def test_a_log_in_degrees_is_refused_at_once_and_named(tmp_path):
    """Angles in degrees: sin() of them is no pendulum's, the fit wandered for a minute through
    NaNs; the log check sees gravity's sign only with the angles times pi/180 and says so."""
    from conftest import one_error

    log = qube_log(QUBE, duration=2.0)
    rad, deg = tmp_path / "rad.csv", tmp_path / "deg.csv"
    write_log(rad, log)
    write_log(deg, Log("deg", log.t, np.degrees(log.theta), log.u))
    base = ["identify", "--preset", "qube2", "--free", "b1", "--encoder-counts", str(COUNTS), "--quiet"]
    one_error(CliRunner().invoke(main, [*base, "--data", str(deg)]), 2, "looks like degrees")
    r = CliRunner().invoke(main, [*base, "--data", str(rad)])
    assert r.exit_code == 0 and "looks like degrees" not in r.output, r.output
