"""URDF writer/reader, the generic chain derivation, and `furutagen check` against Pinocchio."""
import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from click.testing import CliRunner

from furutagen.model.chain import dynamics_from_urdf
from furutagen.cli import main
from furutagen.analysis.crosscheck import check
from furutagen.model.derivation import derive
from furutagen.core.errors import InputError
from furutagen.model.multibody import PinocchioModel
from furutagen.model.numeric import NumericModel
from furutagen.model.params import PRESETS
from furutagen.model.urdf import (committed_urdf_path, is_prototype_shape, params_from_urdf, parse_urdf,
                            prototype_urdf, read_urdf)

P = PRESETS["paper"]


def double_pendulum_path() -> str:
    import example_robot_data

    return example_robot_data.load("double_pendulum").urdf


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_committed_urdf_is_the_writers_output(model):
    assert committed_urdf_path(model).read_text() == prototype_urdf(P, model)


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_urdf_round_trip(model):
    p = P.replace(b0=0.003, b1=0.0001, I1r=1e-5, L0=0.25)
    robot = parse_urdf(prototype_urdf(p, model))
    assert is_prototype_shape(robot)
    back = params_from_urdf(robot, g=p.g)
    expected = p.as_dict()
    if model == "paper":
        expected.update(I1n=0.0, I1r=0.0)
    for name, value in back.as_dict().items():
        assert value == pytest.approx(expected[name], rel=1e-15, abs=1e-18), name


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_generic_derivation_equals_hand_model(model, rng):
    hand = NumericModel(derive(model).dynamics, P)
    urdf = NumericModel(dynamics_from_urdf(parse_urdf(prototype_urdf(P, model)), P.g))
    for _ in range(50):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10, 10, 2)
        assert np.max(np.abs(hand.M(q) - urdf.M(q))) <= 1e-12
        assert np.max(np.abs(hand.C(q, dq) - urdf.C(q, dq))) <= 1e-12
        assert np.max(np.abs(hand.G(q) - urdf.G(q))) <= 1e-12


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_hand_model_agrees_with_pinocchio(model, rng):
    hand = NumericModel(derive(model).dynamics, P)
    pin = PinocchioModel(prototype_urdf(P, model), P.g)
    for _ in range(50):
        q, dq, tau = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10, 10, 2), rng.uniform(-1, 1)
        assert np.max(np.abs(hand.M(q) - pin.M(q))) <= 1e-12
        assert np.max(np.abs(hand.C(q, dq) - pin.C(q, dq))) <= 1e-12  # Christoffel == Pinocchio's C
        assert np.max(np.abs(hand.G(q) - pin.G(q))) <= 1e-12
        assert np.max(np.abs(hand.forward(q, dq, tau, damping=False)
                             - pin.forward(q, dq, tau))) <= 1e-11


def test_generic_derivation_symbolic_identities():
    dyn = dynamics_from_urdf(read_urdf(double_pendulum_path())[1])
    Mdot = sum((dyn.M.diff(qi) * dqi for qi, dqi in zip(dyn.q, dyn.dq)), sp.zeros(2, 2))
    N = Mdot - 2 * dyn.C
    residual = (N + N.T).applyfunc(sp.expand)
    # numeric coefficients: skew up to round-off in the URDF's floats
    coeffs = [c for e in residual for c in sp.Poly(e, *dyn.dq).coeffs()]
    assert all(abs(float(c.subs({q: 0.3 for q in dyn.q}))) < 1e-15 for c in coeffs)


def test_double_pendulum_generic_vs_pinocchio():
    result = check(urdf_text=Path(double_pendulum_path()).read_text(), urdf_source="double_pendulum")
    assert result.passed, result.failures
    assert result.ran == ["urdf vs pinocchio"]
    assert any("prototype's shape" in n for n in result.notes)


def _with_tip(text, mass_base, tip_z, tip_mass, tip_inertia="0"):
    """Move part of the pendulum's mass onto a link bolted on by a fixed joint with a rotation."""
    return text.replace('<mass value="0.2866"/>', f'<mass value="{mass_base}"/>').replace(
        "</robot>",
        f"""  <joint name="bolt" type="fixed">
    <parent link="pendulum"/><child link="tip"/>
    <origin xyz="0 0 {tip_z}" rpy="0.3 0 1.5707963267948966"/>
  </joint>
  <link name="tip">
    <inertial><origin xyz="0.01 0 0" rpy="0 0.2 -1.5707963267948966"/><mass value="{tip_mass}"/>
      <inertia ixx="{tip_inertia}" ixy="0" ixz="0" iyy="{tip_inertia}" iyz="0" izz="{tip_inertia}"/>
    </inertial>
  </link>
</robot>""")


def test_fixed_joint_merge_of_an_equivalent_body(rng):
    # Half the pendulum's mass as a point mass at the centre of mass, on a fixed child link whose
    # frame is rotated and offset so that the point lands exactly on (0, 0, l1): same body.
    base = prototype_urdf(P, "rigid")
    split = _with_tip(base, 0.1433, P.l1, 0.1433).replace('<origin xyz="0.01 0 0"', '<origin xyz="0 0 0"')
    a = NumericModel(dynamics_from_urdf(parse_urdf(base), P.g))
    b = NumericModel(dynamics_from_urdf(parse_urdf(split), P.g))
    for _ in range(20):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10, 10, 2)
        assert np.max(np.abs(a.M(q) - b.M(q))) <= 1e-12
        assert np.max(np.abs(a.Cdq(q, dq) - b.Cdq(q, dq))) <= 1e-12
        assert np.max(np.abs(a.G(q) - b.G(q))) <= 1e-12


def test_fixed_joint_rpy_and_offsets_agree_with_pinocchio(rng):
    split = _with_tip(prototype_urdf(P, "rigid"), 0.2, 0.25, 0.05, tip_inertia="1e-5")
    b = NumericModel(dynamics_from_urdf(parse_urdf(split), P.g))
    pin = PinocchioModel(split, P.g)
    for _ in range(20):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10, 10, 2)
        assert np.max(np.abs(b.M(q) - pin.M(q))) <= 1e-12
        assert np.max(np.abs(b.G(q) - pin.G(q))) <= 1e-12
        assert np.max(np.abs(b.Cdq(q, dq) - pin.Cdq(q, dq))) <= 1e-11


@pytest.fixture
def runner():
    return CliRunner()


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_cli_check_passes(runner, model):
    r = runner.invoke(main, ["check", "--model", model, "--format", "json", "--samples", "30"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["passed"] and data["samples"] == 30 and data["tol"] == 1e-10
    assert {(c["a"], c["b"]) for c in data["comparisons"]} == {
        ("hand", "urdf"), ("hand", "pinocchio"), ("urdf", "pinocchio")}
    for c in data["comparisons"]:
        assert set(c["max_abs_error"]) == {"M", "C", "Cdq", "G", "ddq"}
        assert max(c["max_abs_error"].values()) <= 1e-10
    if model == "paper":
        assert any("triangle inequality" in w for w in data["warnings"])


def test_cli_check_double_pendulum(runner):
    r = runner.invoke(main, ["check", "--urdf", double_pendulum_path(), "--samples", "20"])
    assert r.exit_code == 0, r.output
    assert "urdf vs pinocchio" in r.output and "hand vs" not in r.output


@pytest.mark.parametrize("old, new", [
    ('<mass value="0.2866"/>', '<mass value="0.3"/>'),
    ('<origin xyz="0.0 0.0 0.154985"', '<origin xyz="0.0 0.0 0.16"'),
])
def test_check_urdf_uses_the_urdfs_own_bodies(runner, tmp_path, old, new):
    # A URDF with another mass or centre of mass is another (valid) pendulum: with --urdf-params
    # all three backends take its own bodies, so they agree. (Without it, the URDF is compared
    # with the preset and the difference fails: tests/test_hardening3.py, item 2.)
    text = prototype_urdf(P, "paper")
    assert old in text
    f = tmp_path / "other.urdf"
    f.write_text(text.replace(old, new))
    r = runner.invoke(main, ["check", "--urdf", str(f), "--urdf-params", "--samples", "10",
                             "--format", "json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert [c["a"] + " vs " + c["b"] for c in data["comparisons"]] == [
        "hand vs urdf", "hand vs pinocchio", "urdf vs pinocchio"]


def test_check_exits_1_naming_the_quantity_over_tol(runner):
    # Round-off between backends (~1e-17) is above an impossible tolerance: the failure names it.
    r = runner.invoke(main, ["check", "--samples", "5", "--tol", "1e-300"])
    assert r.exit_code == 1
    assert "M: hand vs urdf" in r.output or "C: hand vs urdf" in r.output


def test_qube2_urdf_passes_check(runner, tmp_path):
    f = tmp_path / "qube2.urdf"
    for model in ("paper", "rigid"):
        r = runner.invoke(main, ["urdf", "--preset", "qube2", "--model", model, "--out", str(f)])
        assert r.exit_code == 0, r.output
        # the URDF is compared with the preset and model it was written for
        r = runner.invoke(main, ["check", "--urdf", str(f), "--preset", "qube2", "--model", model,
                                 "--samples", "20"])
        assert r.exit_code == 0, r.output
        assert "PASSED" in r.output


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("</robot>", ""), "malformed XML"),
    (lambda t: t.replace('<inertial>\n      <origin xyz="0.0 0.0 0.154985"', '<nothing>\n      <origin xyz="0.0 0.0 0.154985"', 1)
     .replace("</inertial>\n    <visual>\n      <origin xyz=\"0.0 0.0 0.15", "</nothing>\n    <visual>\n      <origin xyz=\"0.0 0.0 0.15"),
     "has no <inertial>"),
    (lambda t: t.replace('name="theta1" type="revolute"', 'name="theta1" type="prismatic"'), "prismatic"),
    (lambda t: t.replace('name="theta1" type="revolute"', 'name="theta1" type="floating"'), "floating"),
    (lambda t: t.replace('<mass value="0.2866"/>', '<mass value="heavy"/>'), "mass"),
    (lambda t: t.replace('<robot name="furuta_paper">', '<robot name="x"><link name="extra"/>'),
     "one root link"),
])
def test_bad_urdf_exits_2(runner, tmp_path, edit, message):
    f = tmp_path / "bad.urdf"
    f.write_text(edit(prototype_urdf(P, "paper")))
    r = runner.invoke(main, ["check", "--urdf", str(f)])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output


def test_branching_chain_rejected():
    text = prototype_urdf(P, "rigid").replace("</robot>", """  <joint name="other" type="revolute">
    <parent link="arm"/><child link="second"/><axis xyz="1 0 0"/>
  </joint>
  <link name="second"><inertial><mass value="1"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
</robot>""")
    with pytest.raises(InputError, match="branching"):
        parse_urdf(text)


def test_wrong_number_of_joints_for_prototype_params():
    robot = read_urdf(double_pendulum_path())[1]
    with pytest.raises(InputError, match="prototype's shape"):
        params_from_urdf(robot)


def test_negative_inertia_is_not_positive_definite():
    text = prototype_urdf(P, "rigid").replace('ixx="0.0023"', 'ixx="-0.5"')
    with pytest.raises(InputError, match="not positive definite"):
        dynamics_from_urdf(parse_urdf(text), P.g)


def test_missing_urdf_file(runner):
    r = runner.invoke(main, ["check", "--urdf", "/nonexistent.urdf"])
    assert r.exit_code == 2 and "does not exist" in r.output


@pytest.mark.parametrize("args", [["--samples", "0"], ["--tol", "-1"], ["--tol", "nan"]])
def test_bad_check_options(runner, args):
    r = runner.invoke(main, ["check", *args])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_cli_urdf_writes_file(runner, tmp_path):
    out = tmp_path / "f.urdf"
    r = runner.invoke(main, ["urdf", "--model", "rigid", "--set", "m1=0.3", "--out", str(out)])
    assert r.exit_code == 0
    assert params_from_urdf(parse_urdf(out.read_text())).m1 == 0.3
