"""The generated C of a rotary chain (issue 40, item 3): one set of templates for every n, the
sizes from the header, the CasADi graph's right-hand side, the C engine and furuta_sim, with the
single pendulum's folder unchanged."""
from __future__ import annotations

import ctypes
import json
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen import codegen
from furutagen.cli import main
from furutagen.core.errors import InputError
from furutagen.model.plant import preset_plant, resolve
from conftest import one_error

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]

@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def rng():
    return np.random.default_rng(40_3)


def one_error_line(result, *words):
    """Exit 2 with exactly one ``Error:`` line containing ``words``, and no traceback."""
    return one_error(result, 2, *words)


def three_link_plant(tmp_path):
    """The double with a third, shorter link from a ``[link.3]`` table."""
    f = tmp_path / "three.toml"
    f.write_text('base = "double"\n[link.3]\nl = 0.05\nL = 0.1\nm = 0.1\nI = 8.3e-05\nIn = 8.3e-05\n'
                 "Ir = 1e-6\nb = 0.001\n")
    return resolve(None, None, str(f), ())


def built(plant, tmp_path):
    """The model functions of ``plant``'s generated C (furuta.c, furuta_model.c) compiled with the
    strict flags of its Makefile, -O0 (the three-link model is 0.7 MB of C: -O2 takes a minute, the
    C engine's tests build the whole library with its Makefile), and bound with ctypes."""
    files = codegen.generate(plant)
    for name in ("furuta.h", "furuta.c", "furuta_model.h", "furuta_model.c"):
        (tmp_path / name).write_text(files[name])
    lib_path = tmp_path / "libmodel.so"
    subprocess.run(["gcc", "-std=c99", "-O0", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared",
                    "-o", str(lib_path), str(tmp_path / "furuta.c"), str(tmp_path / "furuta_model.c"), "-lm"],
                   check=True, capture_output=True)
    lib = ctypes.CDLL(str(lib_path))
    dbl = ctypes.POINTER(ctypes.c_double)
    lib.furuta_fd.argtypes = [dbl, ctypes.c_double, dbl, dbl]
    lib.furuta_energy.argtypes = [dbl, dbl]
    lib.furuta_energy.restype = ctypes.c_double
    assert lib.furuta_check_work() == 0
    for name in ("furuta_mass", "furuta_gravity"):
        getattr(lib, name).argtypes = [dbl, dbl, dbl]
    return lib


def ptr(a):
    return np.ascontiguousarray(a, dtype=float).ctypes.data_as(ctypes.POINTER(ctypes.c_double))


# ----------------------------------------------------------------------------- the C = the graph

@pytest.mark.parametrize("links", [2, 3])
def test_generated_c_equals_the_casadi_graph_at_random_states(links, rng, tmp_path):
    plant = preset_plant("double") if links == 2 else three_link_plant(tmp_path)
    assert plant.n_links == links
    nq, nx = plant.nq, plant.nx
    files = codegen.generate(plant)
    assert f"#define FURUTA_NX {nx}\n" in files["furuta.h"] and f"#define FURUTA_NQ {nq}\n" in files["furuta.h"]
    assert f"#define FURUTA_NP {len(plant.params.names())}\n" in files["furuta.h"]
    lib = built(plant, tmp_path)
    cm = plant.casadi
    p0 = np.array(plant.params.vector())
    worst = {"fd": 0.0, "M": 0.0, "G": 0.0, "E": 0.0}
    for i in range(40):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, nq), rng.uniform(-3, 3, nq)])
        u = float(rng.uniform(-1, 1))
        # the parameters are a run-time vector: another valid one (heavier links, some damping)
        p = p0 * (1 + 0.2 * (i % 2))
        xdot = np.zeros(nx)
        assert lib.furuta_fd(ptr(x), u, ptr(p), xdot.ctypes.data_as(ctypes.POINTER(ctypes.c_double))) == 0
        worst["fd"] = max(worst["fd"], np.max(np.abs(xdot - np.array(cm.fd(x, u, p)).ravel())))
        M, G = np.zeros(nq * nq), np.zeros(nq)
        lib.furuta_mass(ptr(x), ptr(p), M.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        lib.furuta_gravity(ptr(x), ptr(p), G.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        worst["M"] = max(worst["M"], np.max(np.abs(M - np.array(cm.mass(x, p)).ravel(order="F"))))
        worst["G"] = max(worst["G"], np.max(np.abs(G - np.array(cm.gravity(x, p)).ravel())))
        worst["E"] = max(worst["E"], abs(lib.furuta_energy(ptr(x), ptr(p)) - float(cm.energy(x, p))))
    assert all(v <= 1e-10 for v in worst.values()), worst


def test_chain_folder_has_the_model_integrators_and_lqr_without_the_pendulum_parts():
    files = codegen.generate(preset_plant("double"))
    for name in codegen.PENDULUM_FILES:          # the rig: its protocol's four states
        assert name not in files
    assert {"furuta_board.h", "furuta_board.c"} <= set(files)   # one encoder per joint (test_chain_firmware)
    assert set(codegen.CONTROLLER_FILES) <= set(files)
    assert {"furuta_idas.c", "furuta_integrators.c", "furuta_simulate.c", "furuta_sim.c", "Makefile",
            "CMakeLists.txt", "furuta_lean.c"} <= set(files)
    assert "furuta_ekf_predict" not in files["furuta.h"]
    # the NMPC's target is every plant's (its sources come with codegen --nmpc: tests/test_chain_nmpc.py)
    assert "furuta_sim_nmpc:" in files["Makefile"] and "furuta_nmpc.c" not in files
    # the swing-up and the estimators are the single pendulum's: a chain's C has NaN in their place
    assert "input_for_arm_acceleration" not in files["furuta_control.c"]
    assert "ekf_update" not in files["furuta_control.c"]
    assert "@@" not in "".join(files.values())
    manifest = json.loads(files["MANIFEST.json"])
    assert manifest["board_files"] == list(codegen.BOARD_FILES)      # the encoders of every joint too
    assert manifest["parameters"]["l2"] == preset_plant("double").params.l2
    # the integrators call CasADi's furuta_fd for a chain (the lean step is the single pendulum's)
    assert "furuta_fd(x, u, pre->c, xdot);" in files["furuta_lean.c"]
    # one library for every n: the same template text for the integrators and the IDAS simulator
    single = codegen.generate(preset_plant("paper"))
    for name in ("furuta_integrators.c", "furuta_idas.c", "furuta_simulate.c", "furuta_torque.c"):
        assert files[name] == single[name], name


def test_a_controller_of_another_size_is_refused_at_the_library():
    with pytest.raises(InputError, match="4 entries, the plant 6 states"):
        codegen.generate(preset_plant("double"), controller={"K": [0.0] * 4, "dt": 0.002, "design": "x",
                                                             "settings": {}})


def test_template_sections_keep_or_drop_their_lines():
    text = "a\n@@IF X@@\nb @@V@@\n@@ELSE X@@\nc\n@@ENDIF X@@\nd\n"
    assert codegen.render_template(text, {"X": True, "V": 1}) == "a\nb 1\nd\n"
    assert codegen.render_template(text, {"X": False, "V": 1}) == "a\nc\nd\n"
    with pytest.raises(RuntimeError, match="section X"):
        codegen.render_template(text, {"V": 1})


# ----------------------------------------------------------------------------- the C engine

def test_c_engine_agrees_with_idas_for_the_double():
    from furutagen.sim.simulation import simulate

    plant = preset_plant("double")
    ref = simulate(plant, t_final=2.0, points=201, engine="idas", rtol=1e-11, atol=1e-11)
    for method, tol in (("idas", 1e-6), ("dopri", 1e-5), ("rk4", 1e-5)):
        c = simulate(plant, t_final=2.0, points=201, engine="c", method=method,
                     **({"dt": 1e-4} if method == "rk4" else {"rtol": 1e-11, "atol": 1e-11}))
        assert c.x.shape == (201, 6)
        err = np.max(np.abs(c.x - ref.x))
        assert err <= tol, (method, err)
    assert np.max(np.abs(ref.x[:, 2])) > 0.1            # the second link moved


def test_generated_idas_conserves_the_double_energy_over_100_s():
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("double"), x0=(0, 2.5, -1.0, 0.5, 0, 0), u="zero", t_final=100.0,
                 points=2001, engine="c", method="idas", rtol=1e-12, atol=1e-12)
    drift = np.max(np.abs(r.energy - r.energy[0]))
    assert drift <= 1e-6, drift
    assert np.max(np.abs(r.x[:, 2])) > 1.0              # a real motion, not a rest


# ----------------------------------------------------------------------------- the CLI

def test_codegen_of_the_double_builds_and_runs_furuta_sim(runner, tmp_path):
    out = tmp_path / "dbl"
    r = runner.invoke(main, ["codegen", "--preset", "double", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "furuta.h").is_file() and (out / "furuta_control.c").is_file()
    assert (out / "furuta_board.c").is_file() and not (out / "furuta_rig.c").exists()
    r = runner.invoke(main, ["codegen", "--preset", "double", "--out", str(out), "--check"])
    assert r.exit_code == 0 and "up to date" in r.output, r.output
    (out / "furuta_sim.c").write_text((out / "furuta_sim.c").read_text() + "\n")
    r = runner.invoke(main, ["codegen", "--preset", "double", "--out", str(out), "--check"])
    assert r.exit_code == 1 and "furuta_sim.c" in r.output, r.output
    runner.invoke(main, ["codegen", "--preset", "double", "--out", str(out), "--force"])
    subprocess.run(["make", "-s", "-j2", "-C", str(out), "furuta_sim"], check=True, capture_output=True)
    sim = str(out / "furuta_sim")
    run = subprocess.run([sim, "--points", "3", "--method", "dopri"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0] == "t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u,tau,energy"
    row = [float(v) for v in lines[1].split(",")]
    assert len(row) == 10 and row[1:7] == pytest.approx([0, np.pi, 0, 0, 0, 0])
    # furuta_sim's run equals the C engine's (the same library) at its last row
    from furutagen.sim.simulation import simulate

    py = simulate(preset_plant("double"), points=3, engine="c", method="dopri", rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(np.array([float(v) for v in lines[-1].split(",")][1:7]) - py.x[-1])) <= 1e-12
    for args, words in ((["--x0", "0,3,0,0"], "six finite numbers"), (["--controller", "swingup"], "must be lqr"),
                        (["--controller", "lqr", "--encoder-counts", "2048"], "the encoders are the single"),
                        (["--controller", "lqr", "--gain", "1,2,3,4"], "six finite numbers K0,K1,K2,K3,K4,K5"),
                        (["--set", "l2=0.5"], "l2 exceeds link 2's length"), (["--set", "m2=-1"], "m2 must be > 0")):
        bad = subprocess.run([sim, *args], capture_output=True, text=True)
        assert bad.returncode == 2 and words in bad.stderr and bad.stdout == "", bad.stderr
    assert "th0,th1,th2,dth0,dth1,dth2" in subprocess.run([sim, "--help"], capture_output=True, text=True).stdout


def test_simulate_engine_c_and_sweep_of_the_double(runner, tmp_path):
    out = tmp_path / "sim"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--engine", "c", "--method", "dopri",
                             "--t-final", "1", "--points", "11", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "trajectory.csv").read_text().splitlines()[0] == \
        "t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u,tau,energy"
    npz = tmp_path / "sweep.npz"
    r = runner.invoke(main, ["sweep", "--preset", "double", "--grid", "m2=0.2,0.3", "--grid", "theta2=0,0.1",
                             "--t-final", "0.5", "--points", "6", "--out", str(npz)])
    assert r.exit_code == 0, r.output
    data = np.load(npz)
    assert data["x"].shape == (4, 6, 6)
    assert list(data["state_names"])[2] == "theta2" and "m2" in list(data["param_names"])
    assert list(data["index_m2"]) == [0.2, 0.2, 0.3, 0.3]
    # each run is the single simulation of its parameters
    from furutagen.sim.simulation import simulate

    plant = preset_plant("double")
    one = simulate(plant.with_params(plant.params.replace(m2=0.3)), x0=(0, np.pi, 0.1, 0, 0, 0), t_final=0.5,
                   points=6, engine="c", method="dopri")
    assert np.max(np.abs(data["x"][3] - one.x)) <= 1e-12
    one_error_line(runner.invoke(main, ["sweep", "--preset", "double", "--grid", "l2=0.1,0.4", "--t-final", "0.5",
                                        "--out", str(tmp_path / "bad.npz")]), "l2")
    one_error_line(runner.invoke(main, ["sweep", "--preset", "double", "--grid", "theta3=0,1",
                                        "--out", str(tmp_path / "bad.npz")]), "theta3")


def test_what_the_chain_c_still_refuses(runner, tmp_path):
    base = ["--preset", "double"]
    # the NMPC is generated for a chain (tests/test_chain_nmpc.py), given the input limit it needs
    one_error_line(runner.invoke(main, ["codegen", *base, "--nmpc", "--out", str(tmp_path / "n")]),
                   "finite input limit", "--u-max")
    one_error_line(runner.invoke(main, ["codegen", *base, "--q", "1,1,1,1", "--out", str(tmp_path / "q")]),
                   "--q", "6")
    # the open plant's FMU is a chain's, and its LQR's closed loop (tests/test_chain_fmu.py); the swing-up's is not
    one_error_line(runner.invoke(main, ["fmu", *base, "--controller", "swingup", "--out", str(tmp_path / "a.fmu")]),
                   "closed-loop FMU", "--controller lqr")
    one_error_line(runner.invoke(main, ["simulate", *base, "--engine", "c", "--controller", "swingup", "--no-plots",
                                        "--out", str(tmp_path / "s")]), "--controller swingup")
    with pytest.raises(InputError, match="FMU"):
        from furutagen.interop.fmu import fmu_sources

        fmu_sources(preset_plant("double"), kind="cs", controller={"kind": "swingup", "dt": 0.002})
    assert not any((tmp_path / d).exists() for d in ("n", "q", "s"))
    # the committed single-pendulum folder is never overwritten by a chain's files unasked
    paper = tmp_path / "paper"
    paper.mkdir()
    (paper / "MANIFEST.json").write_text((codegen.committed_dir() / "MANIFEST.json").read_text())
    one_error_line(runner.invoke(main, ["codegen", *base, "--out", str(paper)]), "another model", "--force")
    assert sorted(p.name for p in paper.iterdir()) == ["MANIFEST.json"]


def test_single_pendulum_folder_is_still_up_to_date(runner):
    r = runner.invoke(main, ["codegen", "--out", str(codegen.committed_dir()), "--check"])
    assert r.exit_code == 0 and "up to date" in r.output, r.output


def test_single_precision_chain_compiles_without_double(tmp_path):
    """--float of the double: no IDAS, the board files of the model only, and the model and
    integrators clean under -Wdouble-promotion -Werror; its dopri run stays near the double one."""
    files = codegen.generate(preset_plant("double"), single=True)
    assert "furuta_idas.c" not in files and "#define FURUTA_SINGLE_PRECISION 1" in files["furuta.h"]
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    sources = [str(tmp_path / n) for n in ("furuta.c", "furuta_model.c", "furuta_lean.c", "furuta_integrators.c",
                                            "furuta_torque.c", "furuta_simulate.c", "furuta_control.c",
                                            "furuta_loop.c", "furuta_sim.c")]
    exe = tmp_path / "sim"
    subprocess.run(["gcc", "-std=c99", "-O0", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
                    "-o", str(exe), *sources, "-lm"], check=True, capture_output=True)
    run = subprocess.run([str(exe), "--points", "2", "--t-final", "1"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    last = np.array([float(v) for v in run.stdout.splitlines()[-1].split(",")[1:7]])
    from furutagen.sim.simulation import simulate

    ref = simulate(preset_plant("double"), t_final=1.0, points=2, engine="idas", rtol=1e-11, atol=1e-11)
    assert np.max(np.abs(last - ref.x[-1])) <= 1e-4       # float arithmetic (tolerance 3e-7) over a second
    # the chain's LQR in single precision holds the double too (the board's arithmetic; this folder was
    # generated without a design, so its default gain is zero and the gain is given)
    from furutagen.control.controllers import controller_spec

    gain = ",".join(repr(k) for k in controller_spec(preset_plant("double"))["K"])
    run = subprocess.run([str(exe), "--controller", "lqr", "--gain", gain, "--x0", "0,0.05,0.05,0,0,0",
                          "--t-final", "3"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    last = np.array([float(v) for v in run.stdout.splitlines()[-1].split(",")[1:7]])
    assert np.all(np.abs(np.cumsum(last[1:3])) < np.radians(2.0)), last


def test_a_motor_driven_chain_from_a_toml_runs_on_the_c_engine(tmp_path):
    """[link.2] over qube2: a voltage input, the base's start padded for the added joint, and the
    C engine (its own library: dcmotor, 2 links) equal to the idas engine."""
    from furutagen.sim.simulation import default_x0, simulate

    f = tmp_path / "q2d.toml"
    f.write_text('base = "qube2"\n[link.2]\nl = 0.0645\nL = 0.129\nm = 0.024\nI = 3.3e-5\n')
    plant = resolve(None, None, str(f), ())
    assert (plant.n_links, plant.actuator) == (2, "dcmotor")
    q2 = default_x0(preset_plant("qube2"))
    assert default_x0(plant) == q2[:2] + (0.0,) + q2[2:] + (0.0,)
    c = simulate(plant, t_final=1.0, points=11, engine="c", method="dopri", rtol=1e-11, atol=1e-11)
    ref = simulate(plant, t_final=1.0, points=11, engine="idas", rtol=1e-11, atol=1e-11)
    assert np.max(np.abs(c.x - ref.x)) <= 1e-7
    assert np.max(np.abs(c.tau - ref.tau)) <= 1e-7 and np.max(np.abs(c.tau)) > 0    # the motor drove it
