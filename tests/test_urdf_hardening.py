"""Hardening of the URDF path: every bad URDF or option is one clear ``Error:`` line with exit 2,
every accepted chain runs in bounded time (large chains on the numeric CasADi backend)."""
import json
import os

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.model.chain import ChainTooLarge, chain_model, dynamics_from_urdf, numeric_chain
from furutagen.cli import main
from furutagen.analysis.crosscheck import check
from furutagen.core.errors import InputError
from furutagen.model.multibody import PinocchioModel
from furutagen.model.params import PRESETS
from furutagen.model.urdf import parse_urdf, prototype_urdf, read_urdf

P = PRESETS["paper"]
INERTIA = 'ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"'


def serial_chain_urdf(n: int, rotated: bool = False, mass: float | None = None) -> str:
    """``n`` revolute joints in series, links ``l0`` (root, massless) .. ``l{n}``.

    ``rotated``: rpy on every joint origin, tilted axes and off-diagonal inertias with a rotated
    inertial frame (the general case that defeats the symbolic path). ``mass`` overrides every
    link's mass (0 gives a massless chain).
    """
    parts = ['<robot name="chain">', '  <link name="l0"/>']
    for k in range(1, n + 1):
        rpy = f"{0.1 * k} {-0.2 + 0.05 * k} 0.3" if rotated else "0 0 0"
        axis = "0.3 0.4 0.866" if rotated and k % 2 else ("0 0 1" if k == 1 else "1 0 0")
        xyz = "0.1 0.02 0.3" if rotated else ("0 0 0" if k == 1 else "0 0 0.3")
        inertia = ('ixx="0.02" ixy="0.001" ixz="-0.002" iyy="0.03" iyz="0.0015" izz="0.025"'
                   if rotated else INERTIA)
        m = 0.5 + 0.1 * k if mass is None else mass
        parts += [
            f'  <joint name="j{k}" type="revolute"><parent link="l{k - 1}"/><child link="l{k}"/>',
            f'    <origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>',
            '    <limit lower="-1000" upper="1000" effort="10" velocity="100"/></joint>',
            f'  <link name="l{k}"><inertial><origin xyz="0.01 0.02 0.15" '
            f'rpy="{"0.2 0.1 0" if rotated else "0 0 0"}"/>'
            f'<mass value="{m}"/><inertia {inertia}/></inertial></link>']
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


@pytest.fixture
def runner():
    return CliRunner()


def run_check(runner, tmp_path, text_or_bytes, *args, name="robot.urdf"):
    f = tmp_path / name
    if isinstance(text_or_bytes, bytes):
        f.write_bytes(text_or_bytes)
    else:
        f.write_text(text_or_bytes)
    return runner.invoke(main, ["check", "--urdf", str(f), *args])


def assert_refused(r, *fragments):
    """Exit 2, one ``Error:`` line naming the problem, no traceback."""
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert "Traceback" not in r.output
    errors = [line for line in r.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, r.output
    for fragment in fragments:
        assert fragment in errors[0], errors[0]


# ----------------------------------------------------------------------------- structure

def _two_links(joints: str, links=("a", "b")) -> str:
    body = "".join(f'<link name="{n}"><inertial><mass value="1"/><inertia {INERTIA}/></inertial></link>'
                   for n in links)
    return f'<robot name="r">{body}{joints}</robot>'


def _joint(name, parent, child, jtype="revolute"):
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            '<axis xyz="0 0 1"/></joint>')


@pytest.mark.parametrize("text, fragments", [
    (serial_chain_urdf(2, mass=0.0).replace(INERTIA, 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"'),
     ["zero total mass"]),
    (_two_links(_joint("j", "a", "b") + _joint("self", "b", "b")), ["joint 'self'", "itself"]),
    (_two_links(_joint("j1", "a", "b") + _joint("j2", "b", "a")), ["kinematic loop"]),
    (_two_links(_joint("j1", "a", "b") + _joint("j2", "c", "d"), links=("a", "b", "c", "d"))
     .replace('<joint name="j2"', _joint("j3", "d", "c") + '<joint name="j2"'), ["kinematic loop"]),
    (_two_links(_joint("j", "a", "b") + _joint("j", "a", "b")), ["duplicate joint name 'j'"]),
    (_two_links(_joint("j", "a", "b"), links=("a", "b", "b")), ["duplicate link name 'b'"]),
    (_two_links(_joint("j", "a", "b", "floating")), ["joint 'j'", "floating"]),
    (_two_links(_joint("j", "a", "b").replace('xyz="0 0 1"', 'xyz="0 0 0"')), ["joint 'j'", "zero"]),
    (_two_links(_joint("j", "a", "b").replace('xyz="0 0 1"', 'xyz="0 nan 1"')), ["joint 'j' axis", "finite"]),
    (_two_links(_joint("j", "a", "b")).replace('<mass value="1"/>', '<mass value="-1"/>'),
     ["link 'a'", "negative mass"]),
    (_two_links(_joint("j", "a", "b")).replace('<mass value="1"/>', '<mass value="nan"/>'),
     ["link 'a' mass", "finite"]),
    (_two_links(_joint("j", "a", "b")).replace('ixx="0.01"', 'ixx="-0.01"'),
     ["link 'a'", "inertia", "negative"]),
    (_two_links(_joint("j", "a", "b")).replace('ixy="0"', 'ixy="0.5"'), ["link 'a'", "inertia", "negative"]),
    (_two_links(_joint("j", "a", "b"), links=("a",)).replace("</robot>", '<link name="b"/></robot>'),
     ["link 'b'", "no <inertial>"]),
    (_two_links(_joint("j", "a", "b").replace("<axis", '<dynamics damping="-1"/><axis')),
     ["joint 'j' damping", "negative"]),
])
def test_structural_problems_are_refused(runner, tmp_path, text, fragments):
    with pytest.raises(InputError):
        parse_urdf(text)
    assert_refused(run_check(runner, tmp_path, text), *fragments)


def test_self_loop_does_not_exhaust_memory():
    # a link that is its own parent (and the only joint): today the chain walk never ended
    text = _two_links(_joint("self", "a", "a"), links=("a",))
    with pytest.raises(InputError, match="itself"):
        parse_urdf(text)


def test_urdfdom_reason_is_one_line(runner, tmp_path, capfd):
    # urdfdom writes its reasons to file descriptor 2; they come back as the one Error line
    text = serial_chain_urdf(1).replace(
        '<limit lower="-1000" upper="1000" effort="10" velocity="100"/>', "")
    assert_refused(run_check(runner, tmp_path, text), "Pinocchio cannot read the URDF",
                   "does not specify limits")
    assert "Error" not in capfd.readouterr().err


def test_single_movable_joint_runs(runner, tmp_path):
    r = run_check(runner, tmp_path, serial_chain_urdf(1), "--samples", "10", "--format", "json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["passed"] and data["ran"] == ["urdf vs pinocchio"]


# ----------------------------------------------------------------------------- malformed files

@pytest.mark.parametrize("content, fragments", [
    ("this is not XML", ["malformed XML"]),
    (b"<robot name='x'>\xff\xfe</robot>", ["not UTF-8"]),
    (bytes(range(256)) * 4, ["not UTF-8"]),
    ("\x00\x01\x02 binary \x7f", ["malformed XML"]),
    ("", ["empty"]),
    ("   \n", ["empty"]),
    ("<robot name='x'></robot>", ["no revolute or continuous joint"]),
    ("<html/>", ["<html>", "not <robot>"]),
])
def test_malformed_files_are_refused(runner, tmp_path, content, fragments):
    assert_refused(run_check(runner, tmp_path, content), *fragments)


def test_directory_and_missing_file_are_refused(runner, tmp_path):
    assert_refused(runner.invoke(main, ["check", "--urdf", str(tmp_path)]), "directory")
    assert_refused(runner.invoke(main, ["check", "--urdf", str(tmp_path / "none.urdf")]), "does not exist")
    with pytest.raises(InputError, match="directory"):
        read_urdf(tmp_path)


# ----------------------------------------------------------------------------- options

@pytest.mark.parametrize("args, fragment", [
    (["--seed", "-1"], "--seed"),
    (["--samples", "0"], "--samples"),
    (["--samples", "-3"], "--samples"),
    (["--tol", "nan"], "--tol"),
    (["--tol", "-1"], "--tol"),
    (["--tol", "inf"], "--tol"),
])
def test_bad_check_options_are_refused(runner, args, fragment):
    assert_refused(runner.invoke(main, ["check", *args]), fragment)


def test_seed_validation_at_library_level():
    with pytest.raises(InputError, match="seed"):
        check(seed=-1, samples=2)


# ----------------------------------------------------------------------------- prototype writer

@pytest.mark.parametrize("sets, fragments", [
    (["L0=1e-200"], ["L0"]),
    (["L0=1e200"], ["L0"]),
])
def test_prototype_writer_refuses_degenerate_arm(runner, sets, fragments):
    args = ["urdf"] + [a for s in sets for a in ("--set", s)]
    assert_refused(runner.invoke(main, args), *fragments)
    assert_refused(runner.invoke(main, ["check", *args[1:]]), *fragments)


def test_prototype_writer_guard_at_library_level():
    with pytest.raises(InputError, match="L0"):
        prototype_urdf(P.replace(L0=1e-200))


# ----------------------------------------------------------------------------- large chains

def test_rotated_three_joint_chain_symbolic_work_is_bounded():
    robot = parse_urdf(serial_chain_urdf(3, rotated=True))
    with pytest.raises(ChainTooLarge, match="terms"):
        dynamics_from_urdf(robot)


def test_numeric_chain_equals_symbolic_chain(rng):
    # the two evaluations of the same derivation agree where both run
    for text in (serial_chain_urdf(3), prototype_urdf(P, "rigid")):
        robot = parse_urdf(text)
        sym, note = chain_model(robot, P.g)
        assert "sympy" in note  # within the symbolic budget
        num = numeric_chain(robot, P.g)
        for _ in range(10):
            q, dq = rng.uniform(-np.pi, np.pi, num.n), rng.uniform(-10, 10, num.n)
            assert np.max(np.abs(sym.M(q) - num.M(q))) <= 1e-12
            assert np.max(np.abs(sym.C(q, dq) - num.C(q, dq))) <= 1e-11
            assert np.max(np.abs(sym.G(q) - num.G(q))) <= 1e-12
            assert np.max(np.abs(sym.forward(q, dq, 0.3) - num.forward(q, dq, 0.3))) <= 1e-10


def test_rotated_chain_checks_against_pinocchio(runner, tmp_path):
    r = run_check(runner, tmp_path, serial_chain_urdf(3, rotated=True), "--samples", "20",
                  "--format", "json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["passed"] and data["ran"] == ["urdf vs pinocchio"]
    assert any("CasADi" in n for n in data["notes"])


def test_numeric_chain_identities(rng):
    # C from the Christoffel symbols: dM/dt - 2C is skew; C dq and G agree with Pinocchio's RNEA
    text = serial_chain_urdf(5, rotated=True)
    num, pin = numeric_chain(parse_urdf(text), P.g), PinocchioModel(text, P.g)
    for _ in range(5):
        q, dq = rng.uniform(-np.pi, np.pi, 5), rng.uniform(-3, 3, 5)
        h = 1e-6
        Mdot = (num.M(q + h * dq) - num.M(q - h * dq)) / (2 * h)
        N = Mdot - 2 * num.C(q, dq)
        assert np.max(np.abs(N + N.T)) <= 1e-6
        assert np.max(np.abs(num.Cdq(q, dq) - pin.Cdq(q, dq))) <= 1e-10
        assert np.max(np.abs(num.G(q) - pin.G(q))) <= 1e-10


@pytest.mark.slow
def test_forty_link_chain_runs(runner, tmp_path):
    text = serial_chain_urdf(40)
    r = run_check(runner, tmp_path, text, "--samples", "5", "--tol", "1e-6", "--format", "json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["passed"] and data["ran"] == ["urdf vs pinocchio"]
    assert any("CasADi" in n for n in data["notes"])
    # At the default absolute tol the ill-conditioned M (cond ~ 1e5, |ddq| ~ 1e4) fails on
    # round-off alone; the report says so instead of leaving a bare mismatch.
    r = run_check(runner, tmp_path, text, "--samples", "5")
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "ddq: urdf vs pinocchio" in r.output and "round-off alone" in r.output


def test_chain_beyond_the_joint_limit_is_refused(runner, tmp_path):
    from furutagen.model.chain import MAX_JOINTS

    r = run_check(runner, tmp_path, serial_chain_urdf(MAX_JOINTS + 1), "--samples", "2")
    assert_refused(r, f"{MAX_JOINTS + 1} movable joints", f"limit of {MAX_JOINTS}")


# ----------------------------------------------------------------------------- real robots

def _erd_path(name: str) -> str:
    erd = pytest.importorskip("example_robot_data")
    loader = erd.ROBOTS[name]
    rel = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    return os.path.join(erd.getModelPath(rel), rel)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["z1", "so100", "finger_edu"])
def test_real_serial_robots_run_bounded(runner, name):
    r = runner.invoke(main, ["check", "--urdf", _erd_path(name), "--samples", "5", "--format", "json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["passed"] and data["ran"] == ["urdf vs pinocchio"]


@pytest.mark.parametrize("name, fragment", [
    ("talos", "branching"),
    ("panda", "prismatic"),
    ("hector", "no revolute or continuous joint"),
])
def test_real_robots_out_of_scope_are_refused(runner, name, fragment):
    assert_refused(runner.invoke(main, ["check", "--urdf", _erd_path(name)]), fragment)
