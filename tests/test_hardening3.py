"""Hardening round 3 (issue 21): one test (or a few) per item, each failing before its fix."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main


def run(*args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, **kw)


# ---- 1. Radau: judge the result, not the RuntimeWarnings --------------------------------------

def test_scipy_engine_judges_the_result_not_a_runtime_warning():
    """An overflow in a right-hand side evaluation that the method survives (Radau rejects the
    Newton iterate and retries) used to fail the run because warnings were errors."""
    from furutagen.model.plant import preset_plant
    from furutagen.sim.integrators import _numeric_accel, _ScipyEngine
    from furutagen.sim.torque import parse_torque

    plant = preset_plant("paper")
    accel = _numeric_accel(plant)
    calls = [0]

    def noisy(q, dq, tau):
        calls[0] += 1
        if calls[0] == 5:
            np.float64(1e308) * np.float64(10.0)      # numpy: "overflow encountered in multiply"
        return accel(q, dq, tau)

    seg = parse_torque("zero").pieces(1.0)[0][2]
    times = np.linspace(0.1, 1.0, 10)
    x0 = np.array([0.0, 3.0, 0.0, 0.0])
    quiet = _ScipyEngine(accel, plant, "Radau", 1e-8, 1e-8, 10**6).integrate(x0, 0.0, 1.0, seg, times)
    loud = _ScipyEngine(noisy, plant, "Radau", 1e-8, 1e-8, 10**6).integrate(x0, 0.0, 1.0, seg, times)
    assert calls[0] > 5
    assert np.array_equal(quiet[0], loud[0])


def test_scipy_engine_still_fails_cleanly_on_a_non_finite_solution():
    from furutagen.core.errors import SolverError
    from furutagen.model.plant import preset_plant
    from furutagen.sim.integrators import _ScipyEngine
    from furutagen.sim.torque import parse_torque

    plant = preset_plant("paper")

    def blows_up(q, dq, tau):
        return np.array([np.inf, 0.0])

    seg = parse_torque("zero").pieces(1.0)[0][2]
    with pytest.raises(SolverError, match="scipy"):
        _ScipyEngine(blows_up, plant, "RK45", 1e-8, 1e-8, 1000).integrate(
            np.array([0.0, 3.0, 0.0, 0.0]), 0.0, 1.0, seg, np.linspace(0.1, 1.0, 10))


# ---- 2. check --urdf compares the URDF's bodies with the selected preset -----------------------

def _far_urdf(tmp_path):
    from furutagen.model.urdf import committed_urdf_path

    text = committed_urdf_path("paper").read_text()
    com = '<origin xyz="0.0 0.0 0.154985" rpy="0 0 0"/>\n      <mass'   # the pendulum's COM, l1
    assert text.count(com) == 1
    f = tmp_path / "far.urdf"
    f.write_text(text.replace(com, com.replace("0.154985", "0.162734")))     # 5 % further out
    return f


def test_check_urdf_fails_on_a_body_that_differs_from_the_preset(tmp_path):
    f = _far_urdf(tmp_path)
    r = run("check", "--urdf", f, "--model", "paper", "--samples", 5)
    assert r.exit_code == 1, r.output
    assert "parameter l1: 0.154985 in the selected parameters, 0.162734 in the URDF" in r.output
    assert "l1   selected 0.154985" in r.output and "over" in r.output
    assert r.output.startswith("furutagen check — model 'paper' with the parameters of preset 'paper'")
    data = json.loads(run("check", "--urdf", f, "--model", "paper", "--samples", 5,
                          "--format", "json").stdout)
    assert not data["passed"] and data["model"] == "paper"
    assert data["parameters"]["source"] == "preset"
    [d] = data["parameters"]["differences"]
    assert d["name"] == "l1" and d["preset"] == 0.154985 and d["urdf"] == 0.162734
    assert d["relative"] == pytest.approx((0.162734 - 0.154985) / 0.162734)


def test_check_urdf_params_takes_the_urdfs_own_and_names_the_model_it_compared(tmp_path):
    f = _far_urdf(tmp_path)
    r = run("check", "--urdf", f, "--model", "rigid", "--urdf-params", "--samples", 5,
            "--format", "json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    # the URDF carries the paper model's inertia (I1n = I1r = 0): that model was compared, and the
    # JSON says so (it used to say the selected 'rigid')
    assert data["passed"] and data["model"] == "paper" and data["parameters"]["source"] == "urdf"
    # listed, not failed: l1, and the slender bar's I1n that the paper URDF leaves out
    assert [d["name"] for d in data["parameters"]["differences"]] == ["l1", "I1n"]
    text = run("check", "--urdf", f, "--model", "rigid", "--urdf-params", "--samples", 5).output
    assert text.startswith("furutagen check — model 'paper' with the URDF's own parameters")


def test_check_urdf_passes_the_preset_it_was_written_for_and_tolerance_is_stated(tmp_path):
    from furutagen.model.urdf import committed_urdf_path

    r = run("check", "--urdf", committed_urdf_path("rigid"), "--model", "rigid", "--samples", 5)
    assert r.exit_code == 0, r.output
    assert "relative tolerance 1e-06" in r.output and "all equal" in r.output
    # a loose --param-tol lets the 5 % difference through the parameter test (the dynamics still
    # differ, and say so)
    r = run("check", "--urdf", _far_urdf(tmp_path), "--model", "paper", "--samples", 5,
            "--param-tol", 0.1)
    assert r.exit_code == 1 and "parameter l1" not in r.output and "ddq: hand vs urdf" in r.output
    assert run("check", "--urdf-params").exit_code == 2


# ---- 6. identify checks the log's signs first, and bounds its time ------------------------------

def _qube_log(tmp_path, name="log.csv", edit=None, duration=2.0):
    """A synthetic QUBE log (rigid model, chirp, 500 Hz, 2048-count encoders) written as CSV."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_identify import synthetic_log, write_log

    from furutagen.model.plant import preset_plant

    log, _ = synthetic_log(preset_plant("qube2"), kind="chirp", amplitude=0.6, duration=duration)
    if edit is not None:
        from furutagen.identify.log import Log

        log = Log(log.path, log.t, edit(log.theta.copy()), log.u)
    f = tmp_path / name
    write_log(f, log)
    return f


def _hanging_zero(theta):
    theta[:, 1] -= math.pi
    return theta


def _quanser_hanging_zero(theta):      # a QUBE's raw pendulum encoder: Quanser's sign, zero hanging
    theta[:, 1] = math.pi - theta[:, 1]
    return theta


@pytest.mark.parametrize("edit, args, fix", [
    (_hanging_zero, (), "give --pendulum-zero hanging"),
    (lambda th: th * np.array([1, -1]), (), "give --convention quanser"),
    (_quanser_hanging_zero, (), "give --pendulum-zero hanging and --convention quanser"),
    (lambda th: th * np.array([-1, 1]), (), "give the theta0 column negated"),
    (lambda th: -th, (), "give the u column negated"),
])
def test_identify_names_the_option_that_fixes_a_log_in_the_wrong_convention(tmp_path, edit, args, fix):
    f = _qube_log(tmp_path, edit=edit)
    r = run("identify", "--preset", "qube2", "--data", f, "--free", "b1", "--encoder-counts", 2048, *args)
    assert r.exit_code == 2, r.output
    [line] = [x for x in r.output.splitlines() if x.startswith("Error:")]
    assert "does not match the model's signs" in line and line.endswith(fix), line


def test_identify_reads_a_quanser_log_zeroed_hanging_with_the_named_options(tmp_path):
    f = _qube_log(tmp_path, edit=_quanser_hanging_zero, duration=1.0)
    r = run("identify", "--preset", "qube2", "--data", f, "--free", "b1", "--encoder-counts", 2048,
            "--pendulum-zero", "hanging", "--convention", "quanser", "--format", "json", "--quiet")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["estimates"]["b1"] == pytest.approx(5e-5, rel=0.2)
    assert data["quality"]["ratio"] < 3 and not data["quality"]["poor"]


def test_identify_max_time_bounds_the_solver(tmp_path):
    f = _qube_log(tmp_path, duration=1.0)
    r = run("identify", "--preset", "qube2", "--data", f, "--free", "b1,I1", "--max-time", 1e-3)
    assert r.exit_code == 1, r.output
    assert "did not finish within --max-time 0.001 s" in r.output
    assert run("identify", "--preset", "qube2", "--data", f, "--free", "b1", "--max-time", 0).exit_code == 2


def test_identify_keeps_estimates_inside_their_bounds(tmp_path):
    """IPOPT may end a hair below a bound of 0 (b1 = -4.86e-13 was refused as bad input)."""
    from furutagen.identify.fit import identify
    from furutagen.identify.log import read_log
    from furutagen.model.plant import preset_plant

    log = read_log(_qube_log(tmp_path, duration=1.0))
    plant = preset_plant("qube2")
    plant = plant.with_params(plant.params.replace(b1=0.0, fc1=0.0))
    fit = identify(plant, log, ["fc1"], encoder_counts=2048)     # no pendulum friction in the log
    assert fit.estimates["fc1"] >= 0.0


# ---- 7. a fit far above the encoder noise is a poor fit ----------------------------------------

def test_identify_reports_a_poor_fit_with_its_ratio_and_exit_1(tmp_path):
    f = _qube_log(tmp_path, duration=1.0)
    out = tmp_path / "fit.toml"
    # the fixed pendulum mass is 25 % heavier than the log's: the fitted b1 cannot make up for it
    # (IPOPT says Solve_Succeeded; the residual is ~50x the quantisation noise)
    r = run("identify", "--preset", "qube2", "--set", "m1=0.03", "--data", f, "--free", "b1",
            "--encoder-counts", 2048, "--out", out)
    assert r.exit_code == 1, r.output
    assert "fit quality: rms residual / encoder noise" in r.output and "POOR" in r.output
    [line] = [x for x in r.output.splitlines() if x.startswith("Error:")]
    assert "poor fit: the rms residual" in line and "x the encoder noise" in line
    assert line.endswith(f"{out} not written")          # said even with --quiet (it is the Error line)
    assert not out.exists()


# ---- 9. a CSV input sets the default duration and says so -------------------------------------

def _u_csv(tmp_path, t_end=8.0):
    f = tmp_path / "u.csv"
    f.write_text("t,u\n" + "".join(f"{k * 0.5!r},{0.2 * (-1) ** k}\n" for k in range(int(t_end / 0.5) + 1)))
    return f


def test_csv_input_runs_to_its_own_end_and_says_so(tmp_path):
    f = _u_csv(tmp_path)
    r = run("simulate", "--preset", "qube2", "--voltage", f"csv:{f}", "--points", 81, "--no-plots",
            "--out", tmp_path / "s")
    assert r.exit_code == 0, r.output
    assert f"the input csv:{f} lasts 8 s: simulating to t = 8 s" in r.output
    data = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert data["t_final"] == 8.0
    r = run("simulate", "--preset", "qube2", "--voltage", f"csv:{f}", "--t-final", 3, "--points", 31,
            "--no-plots", "--out", tmp_path / "s2")
    assert r.exit_code == 0 and "lasts 8 s; simulating only to --t-final 3 s" in r.output


def test_python_simulate_runs_a_csv_input_to_its_end(tmp_path):
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("qube2"), u=f"csv:{_u_csv(tmp_path, 2.0)}", points=21, engine="cvodes")
    assert r.t_final == 2.0 and r.t[-1] == 2.0


# ---- 13. --quiet keeps the result line; voltage errors say voltage -----------------------------

def test_quiet_simulate_keeps_the_result_line_only(tmp_path):
    r = run("simulate", "--preset", "qube2", "--t-final", 0.2, "--points", 11, "--no-plots", "--quiet",
            "--set", "m1=0.03", "--out", tmp_path / "s")       # m1 alone warns about kept inertias
    assert r.exit_code == 0, r.output
    [line] = r.stderr.splitlines()
    assert line.startswith("idas: 11 points to t = 0.2 s") and "final state" in line


@pytest.mark.parametrize("spec, fragment", [
    ("pulse:1", "malformed voltage spec 'pulse:1'"),
    ("csv:/nonexistent.csv", "voltage file '/nonexistent.csv'"),
    ("step:x:0", "voltage 'step:x:0': AMP"),
])
def test_voltage_errors_call_it_voltage(tmp_path, spec, fragment):
    r = run("simulate", "--preset", "qube2", "--voltage", spec, "--no-plots", "--out", tmp_path / "s")
    assert r.exit_code == 2
    assert fragment in r.output and "torque" not in r.output, r.output


# ---- 10. parameter files: base rules, conflicts, kept l1, magnitudes, degrees ---------------------

def test_a_file_without_base_warns_that_it_lays_over_paper(tmp_path):
    from furutagen.model.params import load_config

    f = tmp_path / "nobase.toml"
    f.write_text("[parameters]\nb0 = 1e-4\n")
    r = run("linearize", "--params", f, "--k", 1)
    assert r.exit_code == 0, r.output
    assert "has no base = \"PRESET\" line: its values are laid over the default preset 'paper'" in r.output
    # a given --preset is the base: nothing to warn about
    assert load_config("qube2", f).base == "qube2" and not load_config("qube2", f).warnings


def test_preset_conflicting_with_the_files_base_is_refused(tmp_path):
    f = tmp_path / "q.toml"
    f.write_text('base = "qube2"\n[parameters]\nb0 = 1e-4\n')
    r = run("linearize", "--preset", "paper", "--params", f, "--k", 1)
    assert r.exit_code == 2 and "--preset paper conflicts with base = \"qube2\"" in r.output
    assert run("linearize", "--preset", "qube2", "--params", f, "--k", 1).exit_code == 0
    assert run("linearize", "--params", f, "--k", 1).exit_code == 0


def test_kept_inertia_warning_names_l1_when_the_rod_length_changes(tmp_path):
    from furutagen.model.params import load_config

    f = tmp_path / "rod.toml"
    f.write_text('base = "qube2"\n[parameters]\nL1 = 0.2\n')
    [w] = load_config(None, f).warnings
    assert "the pendulum's L1 changed but l1, I1, I1n, I1r are kept" in w


@pytest.mark.parametrize("table, fragment", [
    ("[pendulum]\nmass = 24\nlength = 0.129\n", "m1 = 24 kg"),
    ("[pendulum]\nmass = 0.024\nlength = 129\n", "L1 = 129 m"),
    ("[arm]\nlength = 85\n", "L0 = 85 m"),
])
def test_implausible_magnitudes_warn_about_units(tmp_path, table, fragment):
    f = tmp_path / "units.toml"
    f.write_text('base = "qube2"\n' + table)
    r = run("linearize", "--params", f, "--k", 1)
    assert r.exit_code == 0, r.output
    assert fragment in r.output and "by mistake?" in r.output


def test_x0_in_degrees_warns(tmp_path):
    r = run("simulate", "--x0", "0,180,0,0", "--t-final", 0.05, "--points", 3, "--no-plots",
            "--out", tmp_path / "s")
    assert r.exit_code == 0
    assert "warning: --x0 th1 = 180 rad is more than a turn: degrees by mistake?" in r.output
    r = run("simulate", "--x0", "0,pi,0,0", "--t-final", 0.05, "--points", 3, "--no-plots",
            "--out", tmp_path / "s")
    assert "warning" not in r.output


# ---- 11. --points equal to the number of sample times is accepted with a controller -------------

def test_points_equal_to_the_sample_count_is_accepted_with_a_controller(tmp_path):
    args = ("simulate", "--preset", "qube2", "--controller", "lqr", "--x0", "0,0.1,0,0", "--t-final", 0.1,
            "--no-plots", "--quiet")
    r = run(*args, "--points", 51, "--out", tmp_path / "ok")     # 0.1 s / 0.002 s + 1
    assert r.exit_code == 0, r.output
    assert len((tmp_path / "ok" / "trajectory.csv").read_text().splitlines()) == 1 + 51
    r = run(*args, "--points", 50, "--out", tmp_path / "bad")
    assert r.exit_code == 2 and "the 51 sample times" in r.output and not (tmp_path / "bad").exists()


def test_python_simulate_accepts_the_sample_count_as_points():
    from furutagen.core.errors import InputError
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import simulate

    plant = preset_plant("qube2")
    r = simulate(plant, x0=(0, 0.1, 0, 0), controller="lqr", t_final=0.1, points=51, engine="cvodes")
    assert len(r.t) == 51
    with pytest.raises(InputError, match="must be 51 or left out"):
        simulate(plant, x0=(0, 0.1, 0, 0), controller="lqr", t_final=0.1, points=1001, engine="cvodes")


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_furuta_sim_accepts_the_sample_count_as_points(tmp_path):
    import subprocess

    from furutagen import codegen

    codegen.write(tmp_path, codegen.generate())
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path), "furuta_sim"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    sim = [str(tmp_path / "furuta_sim"), "--controller", "lqr", "--x0", "0,0.1,0,0", "--t-final", "0.1",
           "--method", "dopri"]
    ok = subprocess.run([*sim, "--points", "51"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert len(ok.stdout.splitlines()) == 1 + 51
    bad = subprocess.run([*sim, "--points", "50"], capture_output=True, text=True)
    assert bad.returncode == 2 and "the 51 sample times" in bad.stderr


# ---- 12. codegen refuses a folder holding another model's files without --force ------------------

def test_codegen_refuses_to_overwrite_another_models_files(tmp_path):
    out = tmp_path / "gen"
    assert run("codegen", "--out", out).exit_code == 0
    before = (out / "MANIFEST.json").read_text()
    r = run("codegen", "--preset", "qube2", "--out", out)
    assert r.exit_code == 2
    assert "holds the generated files of another model (model paper, preset paper, torque" in r.output
    assert "give --force" in r.output and (out / "MANIFEST.json").read_text() == before
    assert run("codegen", "--out", out).exit_code == 0                 # the same model: fine
    r = run("codegen", "--preset", "qube2", "--out", out, "--force")
    assert r.exit_code == 0 and '"preset": "qube2"' in (out / "MANIFEST.json").read_text()


# ---- 8. open-loop --encoder-counts writes the encoder log; the shipped sample log is ours --------

def test_open_loop_encoder_counts_writes_the_log_identify_reads(tmp_path):
    from furutagen.identify.log import read_log

    r = run("simulate", "--preset", "qube2", "--voltage", "sine:1:2", "--t-final", 0.5, "--points", 251,
            "--encoder-counts", 1024, "--no-plots", "--quiet", "--convention", "quanser", "--out", tmp_path / "s")
    assert r.exit_code == 0, r.output
    log = read_log(tmp_path / "s" / "encoder_log.csv")
    counts = log.theta / (2 * math.pi / 1024)
    assert np.allclose(counts, np.round(counts), rtol=0, atol=1e-9) and log.n == 251
    traj = np.loadtxt(tmp_path / "s" / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(log.theta - traj[:, 1:3])) <= math.pi / 1024 + 1e-12   # half a count, same convention
    assert np.array_equal(log.u, traj[:, 5])
    assert json.loads((tmp_path / "s" / "summary.json").read_text())["encoder_counts"] == 1024


def test_shipped_sample_log_is_the_simulators_output(tmp_path):
    """examples/qube2-log.csv: the commands of docs/hardening-notes.md, rerun (counts may differ by
    one at a handful of samples where a solver's last digits land on a count's edge)."""
    from pathlib import Path

    from furutagen.identify.log import read_log

    root = Path(__file__).resolve().parents[1]
    u = tmp_path / "u.csv"
    assert run("excite", "--preset", "qube2", "--kind", "chirp", "--amplitude", 0.6, "--duration", 4,
               "--rate", 500, "--out", u, "--quiet").exit_code == 0
    r = run("simulate", "--preset", "qube2", "--set", "I1=4.3e-5", "--set", "b1=2e-4", "--set", "fc0=4e-4",
            "--voltage", f"csv:{u}", "--encoder-counts", 2048, "--points", 2001, "--no-plots", "--quiet",
            "--out", tmp_path / "s")
    assert r.exit_code == 0, r.output
    ours, shipped = read_log(tmp_path / "s" / "encoder_log.csv"), read_log(root / "examples" / "qube2-log.csv")
    assert np.array_equal(ours.t, shipped.t) and np.array_equal(ours.u, shipped.u)
    off = np.abs(ours.theta - shipped.theta) / (2 * math.pi / 2048)
    assert off.max() <= 1 + 1e-9 and np.mean(off > 0.5) < 0.005


# ---- 14. figures: pi axes with reference lines, legends naming what ran, limits, panels ----------

def _hlines(ax):
    return {round(float(line.get_ydata()[0]), 12) for line in ax.lines
            if len(set(np.asarray(line.get_ydata(), float).tolist())) == 1 and len(line.get_ydata()) == 2}


def test_angle_axes_are_in_multiples_of_pi_with_reference_lines():
    from furutagen.output import plots

    t = np.linspace(0, 1, 50)
    ax = plots.state(t, np.pi + 0.8 * np.sin(6 * t), "theta1", "run").axes[0]
    labels = [tick.get_text() for tick in ax.get_yticklabels()]
    assert "π" in labels and "π/2" in labels and "0" in labels
    assert {0.0, round(np.pi, 12)} <= _hlines(ax)
    ax = plots.state(t, 25 * t, "theta0", "run").axes[0]
    labels = [tick.get_text() for tick in ax.get_yticklabels()]
    assert "8π" in labels and len(labels) <= 9 and 0.0 in _hlines(ax)


def test_simulate_figures_name_the_preset_and_model_run_and_control_png_shows_the_pendulum():
    from furutagen.model.plant import preset_plant
    from furutagen.output import plots
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("qube2"), t_final=0.2, points=21, engine="cvodes")
    from furutagen.output.sim_files import _label

    assert _label(r) == "qube2 preset, rigid model, cvodes"
    t = np.linspace(0, 1, 11)
    fig = plots.closed_loop(t, np.zeros(11), ["swing"] * 11, np.zeros(11), 0.02, 10.0, "V",
                            theta1=np.full(11, np.pi), swing_limit=5.0)
    assert len(fig.axes) == 3 and "θ₁" in fig.axes[0].get_ylabel()
    legend = [x.get_text() for x in fig.axes[1].get_legend().get_texts()]
    assert any("±10 V" in x for x in legend) and any("swing limit ±5 V" in x for x in legend)
    # one mode all along: nothing shaded, no shading in the legend
    assert not any("shaded" in x.get_text() for x in fig.axes[0].get_legend().get_texts())
    # a voltage input adds the torque panel; a run that changes mode shades its catch samples
    modes = ["swing"] * 6 + ["catch"] * 5
    fig = plots.closed_loop(t, np.zeros(11), modes, np.zeros(11), 0.02, 10.0, "V",
                            theta1=np.full(11, np.pi), tau=np.zeros(11))
    assert [ax.get_ylabel() for ax in fig.axes] == ["θ₁ [rad]", "input u [V]", "torque τ [N m]", "energy E [J]"]
    top = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert "shaded: catch (balancing); unshaded: swing" in top
    for ax in fig.axes:                 # the shading spans the catch samples only, on every panel
        (shade,) = ax.collections
        xs = np.concatenate([path.vertices[:, 0] for path in shade.get_paths()])
        assert np.isclose(xs.min(), t[6]) and np.isclose(xs.max(), t[-1])


def test_identify_figure_has_the_input_panel_and_a_readable_residual_panel():
    from furutagen.output.identify_plots import fit_figure

    t = np.linspace(0, 2, 1001)
    rng = np.random.default_rng(3)
    log = np.column_stack([np.sin(t), -np.pi + 0.1 * np.sin(5 * t)])
    fig = fit_figure(t, log, log + rng.normal(0, 1e-3, log.shape), u=np.sign(np.sin(3 * t)), unit="V",
                     names=("arm theta", "pendulum alpha"), convention="quanser", sigma=9e-4)
    assert len(fig.axes) == 4 and fig.axes[2].get_ylabel() == "input $u$ [V]"
    assert "quanser convention" in fig.axes[0].get_legend().get_texts()[0].get_text()
    res = fig.axes[3]
    assert any(line.get_linestyle() == "None" and line.get_marker() == "." for line in res.lines)
    rms = [line for line in res.lines if line.get_linestyle() == "-"]
    assert len(rms) == 2 and all(np.nanmax(line.get_ydata()) < 3e-3 for line in rms)   # the RMS, not noise


def test_basin_plane_has_its_pi_tick_at_the_right_edge():
    from types import SimpleNamespace

    from furutagen.output.control_plots import basin_plane

    th = np.linspace(-np.pi, np.pi, 8, endpoint=False)           # periodic grid, as basin() makes
    cap = np.zeros((8, 5), bool)
    cap[4, 2] = True
    result = SimpleNamespace(theta1=th, dtheta1=np.linspace(-1, 1, 5), captured=cap, fraction=cap.mean(),
                             controller={"kind": "lqr"}, t_final=1.0)
    ax = basin_plane(result).axes[0]
    assert ax.get_xlim()[1] == pytest.approx(np.pi)
    assert ax.get_xticks()[-1] == pytest.approx(np.pi) and ax.get_xticklabels()[-1].get_text() == "π"


# ---- 5. the corrected README descriptions (docs/hardening-notes.md) hold ------------------------

def test_swingup_description_starts_in_swing_centres_on_the_wrapped_arm_and_inverts_with_damping():
    from furutagen.control.controllers import make_controller
    from furutagen.model.plant import preset_plant

    plant = preset_plant("qube2")
    ctrl = make_controller(plant, "swingup", 0.002)
    ctrl.reset()
    assert ctrl.mode == "swing"
    x = np.array([0.3, math.pi - 0.2, 0.5, -1.0])
    assert ctrl(x) == pytest.approx(ctrl(x + np.array([2 * math.pi, 0, 0, 0])), abs=1e-12)   # wrap(theta0)
    # the inverse includes the damping: another b1 gives another input for the same acceleration
    damped = make_controller(plant.with_params(plant.params.replace(b1=5e-3)), "swingup", 0.002)
    assert damped.input_for_arm_acceleration(x, 1.0) != pytest.approx(ctrl.input_for_arm_acceleration(x, 1.0))
    # order of the limits: the swing limit applies after the acceleration limit (u never beyond it)
    far = np.array([0.0, math.pi, 0.0, 20.0])
    assert abs(ctrl(far)) <= ctrl.settings.swing_limit + 1e-12


def test_cvodes_on_the_free_rigid_state_of_the_paper_preset():
    from furutagen.model.plant import make_plant
    from furutagen.sim.simulation import simulate

    kw = dict(x0=(1, math.pi, 2, -3), u="zero", t_final=5.0, points=101)
    plant = make_plant("rigid", preset="paper")
    ref = simulate(plant, engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13, **kw)
    err = np.max(np.abs(simulate(plant, engine="cvodes", **kw).x[-1] - ref.x[-1]))
    assert 1e-9 < err < 1e-7          # 3.7e-8 measured (docs/hardening-notes.md), not 2.2e-6


def test_a_failed_check_leaves_out_as_it_was_and_prints_its_report(tmp_path):
    out = tmp_path / "report.txt"
    out.write_text("previous\n")
    r = run("check", "--urdf", _far_urdf(tmp_path), "--model", "paper", "--samples", 3, "--out", out)
    assert r.exit_code == 1 and out.read_text() == "previous\n"
    assert "l1   selected 0.154985" in r.stdout and f"{out} not written" in r.stderr
