"""The FMI 2.0 FMU (`furutagen.interop.fmu`): FMPy validates it, and its co-simulation and
model-exchange trajectories follow `furutagen.simulate` with the same input."""
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy", reason="the FMU tests need FMPy: pip install 'furutagen[fmu]'")

from fmpy.validation import validate_fmu  # noqa: E402

pytestmark = [pytest.mark.needs_cc, pytest.mark.slow]

STATES = ["theta0", "theta1", "dtheta0", "dtheta1"]
STEP_TIME, STEP_V, T_FINAL = 0.5, 2.0, 3.0


@pytest.fixture(scope="module")
def qube2():
    from furutagen.model.plant import preset_plant

    return preset_plant("qube2")


@pytest.fixture(scope="module")
def qube_fmu(qube2, tmp_path_factory):
    from furutagen.interop.fmu import write_fmu

    path = tmp_path_factory.mktemp("fmu") / "qube2.fmu"
    write_fmu(path, qube2, kind="both")
    return path


@pytest.fixture(scope="module")
def reference(qube2):
    """`furutagen simulate --preset qube2 --voltage step:2:0.5 --t-final 3 --points 301` (IDAS)."""
    from furutagen.sim.simulation import simulate

    return simulate(qube2, None, f"step:{STEP_V}:{STEP_TIME}", T_FINAL, 301, "idas", rtol=1e-11, atol=1e-11)


def _step_input():
    return np.array([(0.0, 0.0), (STEP_TIME, 0.0), (STEP_TIME, STEP_V), (T_FINAL, STEP_V)],
                    dtype=[("time", float), ("u", float)])


def test_fmpy_validates_the_fmu(qube_fmu):
    assert validate_fmu(str(qube_fmu)) == []


def test_layout_variables_and_start_values(qube_fmu, qube2):
    from furutagen.model.params import PARAM_NAMES, PRESET_INFO

    with zipfile.ZipFile(qube_fmu) as z:
        names = sorted(z.namelist())
    md = fmpy.read_model_description(str(qube_fmu))
    ident = md.coSimulation.modelIdentifier
    assert md.modelExchange.modelIdentifier == ident
    assert names == sorted(["modelDescription.xml", f"binaries/linux64/{ident}.so"])
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["u"].causality == "input" and by_name["u"].unit == "V"
    for name in STATES + ["tau", "energy"]:
        assert by_name[name].causality == "output"
    for name, value in zip(STATES, PRESET_INFO["qube2"].x0):
        assert float(by_name[name].start) == value
    for name in PARAM_NAMES:
        v = by_name[name]
        assert (v.causality, v.variability) == ("parameter", "tunable")
        assert float(v.start) == getattr(qube2.params, name)
    assert md.numberOfContinuousStates == 4


def test_guid_is_a_hash_of_the_content(qube2, qube_fmu):
    from furutagen.interop.fmu import fmu_sources

    _, xml, guid, _ = fmu_sources(qube2)
    assert guid == fmpy.read_model_description(str(qube_fmu)).guid   # same plant, same GUID
    assert f'guid="{guid}"' in xml
    heavier = qube2.with_params(qube2.params.replace(m1=0.03))
    others = {fmu_sources(heavier)[2], fmu_sources(qube2, kind="cs")[2], fmu_sources(qube2, dt=5e-4)[2],
              fmu_sources(qube2, x0=(0, 3.0, 0, 0))[2]}
    assert guid not in others and len(others) == 4


def test_only_the_fmi_functions_are_exported(qube_fmu, tmp_path):
    import shutil
    import subprocess

    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) is not installed")
    md = fmpy.read_model_description(str(qube_fmu))
    with zipfile.ZipFile(qube_fmu) as z:
        so = z.extract(f"binaries/linux64/{md.coSimulation.modelIdentifier}.so", tmp_path)
    out = subprocess.run(["nm", "-D", "--defined-only", so], capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in out.splitlines() if line.strip()]
    assert "fmi2DoStep" in names and "fmi2GetDerivatives" in names
    assert [n for n in names if not n.startswith("fmi2")] == []   # two FMUs never clash


def test_runtime_checks(qube_fmu, tmp_path):
    """Wrong GUID refused, invalid parameters refused, FMU state saved and restored."""
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(str(qube_fmu))
    folder = extract(str(qube_fmu), unzipdir=str(tmp_path / "unzipped"))
    vr = {v.name: v.valueReference for v in md.modelVariables}

    def slave(guid=md.guid):
        s = FMU2Slave(guid=guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate()
        return s

    with pytest.raises(Exception):
        slave(guid="{00000000-0000-0000-0000-000000000000}")
    s = slave()
    s.setupExperiment(startTime=0.0)
    s.setReal([vr["m1"]], [-1.0])
    s.enterInitializationMode()
    with pytest.raises(FMICallException):
        s.exitInitializationMode()          # m1 < 0 fails furuta_check_params
    s.freeInstance()
    s = slave()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.setReal([vr["u"]], [3.0])
    with pytest.raises(FMICallException):
        s.setReal([vr["Rm"]], [0.0])        # tunable, but still validated: Rm must be > 0
    saved = s.getFMUstate()
    s.doStep(0.0, 0.1)
    x1 = s.getReal([vr[n] for n in STATES])
    s.setFMUstate(saved)
    s.doStep(0.0, 0.1)
    assert s.getReal([vr[n] for n in STATES]) == x1
    s.freeFMUstate(saved)
    s.terminate()
    s.freeInstance()


def test_co_simulation_follows_simulate(qube_fmu, reference):
    res = fmpy.simulate_fmu(str(qube_fmu), fmi_type="CoSimulation", input=_step_input(), stop_time=T_FINAL,
                            output_interval=0.01, output=STATES + ["tau", "energy", "u"])
    assert np.allclose(res["time"], reference.t)
    x = np.stack([res[n] for n in STATES], axis=1)
    # RK4 with 1 ms substeps against IDAS at 1e-11: the error is a few 1e-9 here
    assert np.max(np.abs(x - reference.x)) < 1e-6
    assert np.max(np.abs(res["energy"] - reference.energy)) < 1e-8
    # FMPy records u before it applies the step's new input at the step time: compare tau
    # wherever the recorded input equals the reference's
    same = res["u"] == reference.u
    assert same.sum() >= 300
    assert np.max(np.abs(res["tau"][same] - reference.tau[same])) < 1e-6


def test_model_exchange_follows_simulate(qube_fmu, reference):
    res = fmpy.simulate_fmu(str(qube_fmu), fmi_type="ModelExchange", input=_step_input(), stop_time=T_FINAL,
                            output_interval=0.01, relative_tolerance=1e-10, output=STATES)
    t = res["time"]
    keep = np.r_[np.diff(t) > 0, True]   # the input step is an event: two rows at t = 0.5
    x = np.stack([np.interp(reference.t, t[keep], res[n][keep]) for n in STATES], axis=1)
    assert np.max(np.abs(x - reference.x)) < 1e-6


def test_parameters_are_tunable(qube_fmu, qube2):
    """A lower u_max (a start value) caps the torque the motor gives at rest: tau = km u / Rm."""
    p = qube2.params
    res = fmpy.simulate_fmu(str(qube_fmu), fmi_type="CoSimulation", input=_step_input(), stop_time=1.0,
                            output_interval=0.01, start_values={"u_max": 1.0}, output=["tau"])
    assert np.max(np.abs(res["tau"])) <= p.km * 1.0 / p.Rm + 1e-12


def test_dopri_co_simulation_and_cs_only(qube2, reference, tmp_path):
    from furutagen.interop.fmu import write_fmu

    path = tmp_path / "cs.fmu"
    write_fmu(path, qube2, kind="cs", method="dopri", rtol=1e-10, atol=1e-10)
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.modelExchange is None and md.coSimulation is not None
    res = fmpy.simulate_fmu(str(path), input=_step_input(), stop_time=T_FINAL, output_interval=0.01,
                            output=STATES)
    x = np.stack([res[n] for n in STATES], axis=1)
    assert np.max(np.abs(x - reference.x)) < 1e-6


def test_cli_fmu(tmp_path):
    from click.testing import CliRunner

    from furutagen.cli import main

    out = tmp_path / "paper.fmu"
    res = CliRunner().invoke(main, ["fmu", "--preset", "paper", "--kind", "me", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert validate_fmu(str(out)) == []
    md = fmpy.read_model_description(str(out))
    assert md.coSimulation is None
    u = {v.name: v for v in md.modelVariables}["u"]
    assert u.unit == "N.m"
    bad = CliRunner().invoke(main, ["fmu", "--dt", "-1", "--out", str(tmp_path / "x.fmu")])
    assert bad.exit_code == 2 and "dt" in bad.output
    assert not (tmp_path / "x.fmu").exists()


# ---------------------------------------------------------------- issue 26: source FMU, tau, closed loop

def test_source_fmu_rebuilt_by_fmpy_follows_simulate(qube2, reference, tmp_path):
    """The packed sources alone (binary deleted) compiled by FMPy's CMake build follow simulate."""
    import shutil

    from fmpy import extract
    from fmpy.model_description import read_build_description

    from furutagen.interop.fmu import write_fmu

    if shutil.which("cmake") is None:
        pytest.skip("FMPy's build_platform_binary needs cmake")
    from fmpy.build import build_platform_binary

    path = tmp_path / "src.fmu"
    write_fmu(path, qube2, kind="both", sources=True)
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    ident = md.coSimulation.modelIdentifier
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    listed = {f"sources/{n}" for n in md.buildConfigurations[0].sourceFileSets[0].sourceFiles}
    assert listed and listed <= names and not any("idas" in n for n in names)
    folder = Path(extract(str(path), unzipdir=str(tmp_path / "unzipped")))
    # the build description validates against FMI 3.0's schema (the format FMI 2.0.4 adopted)
    configs = read_build_description(str(folder / "sources" / "buildDescription.xml"))
    assert configs[0].modelIdentifier == ident
    assert sorted(f"sources/{n}" for n in configs[0].sourceFileSets[0].sourceFiles) == \
        sorted(n for n in listed if n.endswith(".c"))
    shutil.rmtree(folder / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "build")
    assert (folder / "binaries" / "linux64" / f"{ident}.so").is_file()
    res = fmpy.simulate_fmu(str(folder), fmi_type="CoSimulation", input=_step_input(), stop_time=T_FINAL,
                            output_interval=0.01, output=STATES)
    x = np.stack([res[n] for n in STATES], axis=1)
    assert np.max(np.abs(x - reference.x)) < 1e-6


def test_tau_at_an_input_jump_is_the_post_jump_value(qube_fmu, reference, tmp_path):
    """At t = 0.5 simulate reports the torque of the new input (2 V); so does the FMU once the
    importer has set that input (FMI: outputs are functions of the current inputs)."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(str(qube_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(qube_fmu), unzipdir=str(tmp_path / "u")),
                  modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    t = 0.0
    for _ in range(50):
        s.doStep(t, 0.01)
        t += 0.01
    j = int(np.argmin(np.abs(reference.t - STEP_TIME)))
    assert reference.t[j] == STEP_TIME and reference.u[j] == STEP_V       # simulate's row: post-jump
    before = s.getReal([vr["tau"]])[0]
    s.setReal([vr["u"]], [STEP_V])
    after = s.getReal([vr["tau"]])[0]
    assert abs(after - reference.tau[j]) < 1e-6
    assert abs(before - reference.tau[j]) > 1e-3                          # the jump is visible
    s.terminate()
    s.freeInstance()
    # model exchange through FMPy: the input step is an event, the row after it is post-jump
    res = fmpy.simulate_fmu(str(qube_fmu), fmi_type="ModelExchange", input=_step_input(), stop_time=1.0,
                            output_interval=0.01, relative_tolerance=1e-10, output=["tau", "u"])
    rows = np.nonzero(np.isclose(res["time"], STEP_TIME))[0]
    assert len(rows) == 2 and res["u"][rows[-1]] == STEP_V
    assert abs(res["tau"][rows[-1]] - reference.tau[j]) < 1e-6


@pytest.fixture(scope="module")
def lqr_fmu(qube2, tmp_path_factory):
    from furutagen.interop.fmu import controller_spec, write_fmu

    path = tmp_path_factory.mktemp("cl") / "lqr.fmu"
    spec = controller_spec(qube2, "lqr")
    write_fmu(path, qube2, kind="cs", controller=spec, x0=(0.0, 0.2, 0.0, 0.0))
    return path, spec


def test_closed_loop_fmu_holds_the_pendulum_from_a_tilt(qube2, lqr_fmu):
    """FMPy runs the closed-loop FMU from a 0.2 rad tilt: upright and at rest after 3 s, and the
    same trajectory as furutagen's closed loop with the same controller (sampled, held)."""
    from furutagen.control import make_controller
    from furutagen.sim.closed_loop import closed_loop

    path, spec = lqr_fmu
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    assert md.modelExchange is None
    assert by_name["u"].causality == "output"
    assert by_name["theta0_ref"].causality == "input" and by_name["u_ff"].causality == "input"
    res = fmpy.simulate_fmu(str(path), stop_time=3.0, output_interval=spec["dt"], output=STATES + ["u", "mode"])
    x = np.stack([res[n] for n in STATES], axis=1)
    assert abs(x[0, 1] - 0.2) < 1e-15
    assert np.all(np.abs(x[-1]) < 1e-4) and np.all(res["mode"] == 1)
    ref = closed_loop(qube2, make_controller(qube2, "lqr", spec["dt"]), (0.0, 0.2, 0.0, 0.0), 3.0, "idas",
                      rtol=1e-11, atol=1e-11)
    n = min(len(ref.t), len(res["time"]))
    assert np.allclose(res["time"][:n], ref.t[:n])
    assert np.max(np.abs(x[:n] - ref.x[:n])) < 1e-6
    assert np.max(np.abs(res["u"][:n] - ref.u[:n])) < 1e-5     # the applied input, post-sample at each row


def test_closed_loop_fmu_follows_its_reference_input(lqr_fmu):
    """theta0_ref moves the arm: the LQR regulates theta0 to the reference, the pendulum stays up."""
    path, _ = lqr_fmu
    signal = np.array([(0.0, 0.0), (0.5, 0.0), (0.5, 0.3), (4.0, 0.3)], dtype=[("time", float), ("theta0_ref", float)])
    res = fmpy.simulate_fmu(str(path), stop_time=4.0, output_interval=0.01, input=signal,
                            output=["theta0", "theta1"])
    assert abs(res["theta0"][-1] - 0.3) < 1e-3 and abs(res["theta1"][-1]) < 1e-3


def test_cli_fmu_sources_and_controller(tmp_path):
    from click.testing import CliRunner

    from furutagen.cli import main

    out = tmp_path / "sw.fmu"
    res = CliRunner().invoke(main, ["fmu", "--preset", "qube2", "--controller", "swingup", "--sources",
                                    "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert validate_fmu(str(out)) == []
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
    assert {"sources/buildDescription.xml", "sources/furuta_control.c", "sources/fmi2_furuta.c"} <= names
    # swing-up from hanging inside the FMU: caught and upright within 10 s
    r = fmpy.simulate_fmu(str(out), stop_time=10.0, output_interval=0.01, output=["theta1", "mode"])
    assert r["mode"][-1] == 1 and abs(np.pi - (np.pi - r["theta1"][-1]) % (2 * np.pi)) < 0.05
    bad = CliRunner().invoke(main, ["fmu", "--controller", "lqr", "--kind", "me", "--out", str(tmp_path / "x.fmu")])
    assert bad.exit_code == 2 and "co-simulation" in bad.output
    bad = CliRunner().invoke(main, ["fmu", "--control-dt", "0.01", "--out", str(tmp_path / "y.fmu")])
    assert bad.exit_code == 2 and "--controller" in bad.output
    assert not (tmp_path / "x.fmu").exists() and not (tmp_path / "y.fmu").exists()
