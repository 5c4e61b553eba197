"""The FMI 2.0 FMU (`furutagen.interop.fmu`): FMPy validates it, and its co-simulation and
model-exchange trajectories follow `furutagen.simulate` with the same input."""
import zipfile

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
