"""The FMU of a rotary chain (issue 40, item 3: ``furutagen fmu --preset double``): the chain's
state, input and per-link parameters in the model description, the wrapper's value references
from the same sizes, and FMPy's co-simulation and model exchange following ``simulate``."""
import re
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner

fmpy = pytest.importorskip("fmpy", reason="the FMU tests need FMPy: pip install 'furutagen[fmu]'")

from fmpy.validation import validate_fmu  # noqa: E402

from conftest import one_error  # noqa: E402

pytestmark = [pytest.mark.needs_cc]

#: The double preset's own experiment: a 0.5 N m pulse for 0.2 s from hanging.
PULSE, WIDTH, T_FINAL = 0.5, 0.2, 3.0


@pytest.fixture(scope="module")
def double():
    from furutagen.model.plant import preset_plant

    return preset_plant("double")


@pytest.fixture(scope="module")
def double_fmu(double, tmp_path_factory):
    from furutagen.interop.fmu import write_fmu

    path = tmp_path_factory.mktemp("fmu") / "double.fmu"
    write_fmu(path, double, kind="both")
    return path


@pytest.fixture(scope="module")
def reference(double):
    """``simulate --preset double --torque pulse:0.5:0.2`` with IDAS at 1e-11."""
    from furutagen.sim.simulation import simulate

    return simulate(double, None, f"pulse:{PULSE}:{WIDTH}", T_FINAL, 301, "idas", rtol=1e-11, atol=1e-11)


def _pulse():
    return np.array([(0.0, PULSE), (WIDTH, PULSE), (WIDTH, 0.0), (T_FINAL, 0.0)],
                    dtype=[("time", float), ("u", float)])


def _states(result, names):
    return np.stack([result[n] for n in names], axis=1)


def test_fmpy_validates_the_double_fmu(double_fmu):
    assert validate_fmu(str(double_fmu)) == []


def test_variables_are_the_chains(double_fmu, double):
    """States from Plant.state_names with rad / rad/s, derivatives pointing at them, the input, and
    every parameter of params.names() (the per-link l2 ... fc2 too) with the plant's start values."""
    from furutagen.interop.fmu import value_references
    from furutagen.model.params import UNITS
    from furutagen.sim.simulation import default_x0

    md = fmpy.read_model_description(str(double_fmu))
    assert md.numberOfContinuousStates == double.nx == 6
    variables = md.modelVariables
    by_name = {v.name: v for v in variables}
    vr = value_references(double.nx)
    nq = double.nq
    for i, name in enumerate(double.state_names):
        v = by_name[name]
        assert (v.valueReference, v.causality) == (vr["x"] + i, "output")
        assert v.unit == ("rad" if i < nq else "rad/s")
        assert float(v.start) == default_x0(double)[i]          # the preset's x0: hanging at rest
        d = by_name[f"der({name})"]
        assert d.valueReference == vr["der"] + i and d.derivative is v
    assert (by_name["u"].valueReference, by_name["u"].causality, by_name["u"].unit) == (vr["u"], "input", "N.m")
    assert by_name["tau"].valueReference == vr["tau"] and by_name["energy"].valueReference == vr["energy"]
    names = double.params.names()
    assert [v.name for v in variables if v.causality == "parameter"] == list(names)
    for i, name in enumerate(names):
        v = by_name[name]
        assert v.valueReference == vr["param"] + i and v.variability == "tunable"
        assert float(v.start) == getattr(double.params, name)
    assert by_name["m2"].unit == "kg" and UNITS["m2"] == "kg" and by_name["b2"].unit == "N.m.s/rad"


@pytest.mark.parametrize("preset", ["qube2", "double"])
def test_wrapper_value_references_match_the_description(preset):
    """The C wrapper's #defines and the XML come from one `value_references`: for the single
    pendulum they are the layout its FMU always had (0-3, 4-7, 8, 9, 10, parameters from 100)."""
    from furutagen.interop.fmu import fmu_sources, value_references
    from furutagen.model.plant import preset_plant

    plant = preset_plant(preset)
    files, xml, _, _ = fmu_sources(plant, kind="both")
    defines = dict(re.findall(r"#define VR_(\w+) (\d+)u", files["fmi2_furuta.c"]))
    vr = value_references(plant.nx)
    assert {k: int(v) for k, v in defines.items()} == {
        "X": vr["x"], "DX": vr["der"], "U": vr["u"], "TAU": vr["tau"], "ENERGY": vr["energy"],
        "REF": vr["ref"], "UFF": vr["uff"], "MODE": vr["mode"], "P": vr["param"]}
    xml_vrs = {name: int(ref) for name, ref in re.findall(r'name="([^"]+)" valueReference="(\d+)"', xml)}
    assert xml_vrs["u"] == vr["u"] and xml_vrs[plant.state_names[-1]] == plant.nx - 1
    assert f"the model has {plant.nx} states" in files["fmi2_furuta.c"]
    if preset == "qube2":   # the documented single-pendulum layout, unchanged by the chain's sizes
        assert (vr["der"], vr["u"], vr["tau"], vr["energy"], vr["ref"], vr["uff"], vr["mode"]) == \
            (4, 8, 9, 10, 11, 12, 13)


def test_co_simulation_follows_simulate(double_fmu, double, reference):
    """RK4 at 1 ms inside the FMU equals the C engine's RK4 at 1 ms to round-off (measured 6e-13
    over 3 s) and IDAS at 1e-11 to the RK4 error (measured 9e-8); energy after the pulse is
    conserved (the double is undamped) to RK4's drift."""
    from furutagen.sim.simulation import simulate

    names = list(double.state_names)
    res = fmpy.simulate_fmu(str(double_fmu), fmi_type="CoSimulation", input=_pulse(), stop_time=T_FINAL,
                            output_interval=0.01, output=names + ["energy", "tau"])
    assert np.allclose(res["time"], reference.t)
    x = _states(res, names)
    rk4 = simulate(double, None, f"pulse:{PULSE}:{WIDTH}", T_FINAL, 301, "c", method="rk4", dt=1e-3)
    assert np.max(np.abs(x - rk4.x)) < 1e-10
    assert np.max(np.abs(x - reference.x)) < 1e-6
    assert np.max(np.ptp(reference.x[:, :double.nq], axis=0)) > 1.0      # it moved: not a resting test
    assert np.max(np.abs(res["energy"] - reference.energy)) < 1e-8
    after = res["time"] > WIDTH + 1e-9
    assert np.ptp(res["energy"][after]) < 1e-8 < np.ptp(res["energy"])   # pulse adds energy, then none


def test_model_exchange_follows_simulate(double_fmu, double, reference):
    names = list(double.state_names)
    res = fmpy.simulate_fmu(str(double_fmu), fmi_type="ModelExchange", input=_pulse(), stop_time=T_FINAL,
                            output_interval=0.01, relative_tolerance=1e-10, output=names)
    t = res["time"]
    keep = np.r_[np.diff(t) > 0, True]   # the pulse's end is an event: two rows at t = 0.2
    x = np.stack([np.interp(reference.t, t[keep], res[n][keep]) for n in names], axis=1)
    assert np.max(np.abs(x - reference.x)) < 1e-6      # measured 1e-7 (CVode at 1e-10)


def test_dopri_co_simulation_of_the_double(double, reference, tmp_path):
    """The adaptive Dormand-Prince co-simulation, co-simulation only, follows IDAS (measured 5e-8)."""
    from furutagen.interop.fmu import write_fmu

    path = tmp_path / "dopri.fmu"
    write_fmu(path, double, kind="cs", method="dopri", rtol=1e-10, atol=1e-10)
    assert validate_fmu(str(path)) == []
    assert fmpy.read_model_description(str(path)).modelExchange is None
    names = list(double.state_names)
    res = fmpy.simulate_fmu(str(path), input=_pulse(), stop_time=T_FINAL, output_interval=0.01, output=names)
    assert np.max(np.abs(_states(res, names) - reference.x)) < 1e-6


def test_link_parameters_are_tunable(double_fmu, double):
    """A heavier second link as a start value gives simulate's trajectory with --set m2=..."""
    from furutagen.sim.simulation import simulate

    names = list(double.state_names)
    heavier = double.with_params(double.params.replace(m2=0.4))
    res = fmpy.simulate_fmu(str(double_fmu), fmi_type="CoSimulation", input=_pulse(), stop_time=1.0,
                            output_interval=0.01, start_values={"m2": 0.4}, output=names)
    ref = simulate(heavier, None, f"pulse:{PULSE}:{WIDTH}", 1.0, 101, "idas", rtol=1e-11, atol=1e-11)
    same = simulate(double, None, f"pulse:{PULSE}:{WIDTH}", 1.0, 101, "idas", rtol=1e-11, atol=1e-11)
    x = _states(res, names)
    assert np.max(np.abs(x - ref.x)) < 1e-6 < np.max(np.abs(x - same.x))


def test_cli_fmu_of_the_double(tmp_path):
    from furutagen.cli import main

    runner = CliRunner()
    out = tmp_path / "double.fmu"
    res = runner.invoke(main, ["fmu", "--preset", "double", "--kind", "cs", "--x0", "0,3,0.1,0,0,0",
                               "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "double" in res.output
    md = fmpy.read_model_description(str(out))
    assert md.modelExchange is None
    start = {v.name: v.start for v in md.modelVariables}
    assert [float(start[n]) for n in ("theta0", "theta1", "theta2", "dtheta0")] == [0.0, 3.0, 0.1, 0.0]
    with zipfile.ZipFile(out) as z:
        assert sorted(z.namelist()) == ["binaries/linux64/furuta_double_rigid.so", "modelDescription.xml"]
    short = tmp_path / "short.fmu"
    one_error(runner.invoke(main, ["fmu", "--preset", "double", "--x0", "0,3,0,0", "--out", str(short)]),
              2, "--x0", "6 numbers th0,th1,th2,dth0,dth1,dth2")
    loop = tmp_path / "loop.fmu"
    # the chain's closed loop is its LQR (test_closed_loop_fmu_of_the_double_holds_it); the swing-up is not
    one_error(runner.invoke(main, ["fmu", "--preset", "double", "--controller", "swingup", "--out", str(loop)]),
              2, "closed-loop FMU", "2 links", "--controller lqr")
    assert not short.exists() and not loop.exists()


def test_fmu_of_a_chain_urdf_follows_the_urdf_mechanics(double, tmp_path):
    """``fmu --urdf`` of the double's URDF: the generated (symbolic, rigid) model of the URDF's
    parameters, whose start values are the double's again, follows ``simulate --urdf --engine
    pinocchio`` (Pinocchio's ABA on the same file, an independent implementation) to the
    integrators' errors (measured 3e-7 over 3 s)."""
    from furutagen.cli import main
    from furutagen.interop.fmu import plant_of_urdf
    from furutagen.model.urdf import prototype_urdf
    from furutagen.sim.simulation import simulate

    urdf = tmp_path / "double.urdf"
    urdf.write_text(prototype_urdf(double.params, "rigid"), encoding="utf-8")
    out = tmp_path / "urdf.fmu"
    res = CliRunner().invoke(main, ["fmu", "--preset", "double", "--urdf", str(urdf), "--kind", "cs", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert validate_fmu(str(out)) == []
    md = fmpy.read_model_description(str(out))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    assert start == double.params.as_dict()           # the URDF's numbers round-trip bit for bit
    names = list(double.state_names)
    x0 = (0.0, 3.0, 0.2, 0.0, 0.0, 0.0)
    res = fmpy.simulate_fmu(str(out), input=_pulse(), stop_time=T_FINAL, output_interval=0.01, output=names,
                            start_values=dict(zip(names, x0)))
    fmu_plant = plant_of_urdf(double, urdf)
    assert fmu_plant.urdf == urdf.read_text(encoding="utf-8")   # so Pinocchio below reads this very file
    ref = simulate(fmu_plant, x0, f"pulse:{PULSE}:{WIDTH}", T_FINAL, 301, "pinocchio", rtol=1e-11, atol=1e-11)
    assert np.max(np.abs(_states(res, names) - ref.x)) < 1e-6


def test_fmu_refuses_a_urdf_of_another_shape(double, tmp_path):
    from furutagen.cli import main
    from furutagen.model.urdf import prototype_urdf

    text = prototype_urdf(double.params, "rigid")
    start = text.index('<joint name="theta2"')
    turned = text[:start] + text[start:].replace('rpy="0 0 0"', 'rpy="0.1 0 0"', 1)
    urdf = tmp_path / "turned.urdf"
    urdf.write_text(turned, encoding="utf-8")
    out = tmp_path / "x.fmu"
    one_error(CliRunner().invoke(main, ["fmu", "--urdf", str(urdf), "--out", str(out)]), 2, "'theta2'")
    assert not out.exists()


def test_chain_params_from_urdf_is_params_from_urdf_for_one_link():
    """The chain's URDF reader agrees with the single pendulum's on the prototype's URDF."""
    from furutagen.model.params import PRESETS
    from furutagen.model.urdf import chain_params_from_urdf, params_from_urdf, parse_urdf, prototype_urdf

    for preset in ("paper", "qube2"):
        base = PRESETS[preset]
        robot = parse_urdf(prototype_urdf(base, "rigid"))
        mine, theirs = chain_params_from_urdf(robot, base).as_dict(), params_from_urdf(robot, base.g).as_dict()
        for name in ("L0", "I0", "l1", "L1", "m1", "I1", "I1n", "I1r", "b0", "b1"):
            assert mine[name] == theirs[name], name


def test_closed_loop_fmu_of_the_double_holds_it(double, tmp_path):
    """``fmu --preset double --controller lqr``: the chain's LQR inside the FMU (co-simulation), run
    by FMPy from a 0.05 rad tilt of each link, follows furutagen's closed loop with the same gain."""
    from furutagen.control import make_controller
    from furutagen.interop.fmu import controller_spec, write_fmu
    from furutagen.sim.closed_loop import closed_loop

    x0 = (0.05, 0.05, -0.1, 0.0, 0.0, 0.0)          # links at +0.05 and -0.05 rad absolute
    spec = controller_spec(double, "lqr")
    path = tmp_path / "double_lqr.fmu"
    write_fmu(path, double, kind="cs", controller=spec, x0=x0)
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["u"].causality == "output" and by_name["theta0_ref"].causality == "input"
    names = list(double.state_names)
    res = fmpy.simulate_fmu(str(path), stop_time=3.0, output_interval=spec["dt"], output=names + ["u"])
    x = _states(res, names)
    assert np.allclose(x[0], x0, atol=1e-15)
    ref = closed_loop(double, make_controller(double, "lqr", spec["dt"]), x0, 3.0, "idas", rtol=1e-11, atol=1e-11)
    n = min(len(ref.t), len(res["time"]))
    assert n > 1000 and np.allclose(res["time"][:n], ref.t[:n])
    assert np.max(np.abs(x[:n] - ref.x[:n])) < 1e-6
    assert np.max(np.abs(res["u"][:n] - ref.u[:n])) < 1e-5
    assert np.all(np.abs(x[-1]) < 1e-3)                # back at all-up, at rest
    with pytest.raises(Exception, match="--controller lqr"):
        controller_spec(double, "swingup")
