"""Rotary chains (issue 40): the n-link model through parameters, derivation, URDF, check,
linearize and simulate, with the single pendulum (n = 1) unchanged."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import sympy as sp
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.core.errors import InputError
from furutagen.model import symbols as S
from furutagen.model.params import PRESET_INFO, PRESETS, link_names, load_config, params_from_values
from furutagen.model.plant import make_plant, preset_plant
from furutagen.model.rotary_chain import derive_chain, general_chain
from conftest import one_error

DOUBLE = PRESETS["double"]


@pytest.fixture
def runner():
    return CliRunner()


def one_error_line(result, *words):
    """Exit 2 with exactly one ``Error:`` line containing ``words``, and no traceback."""
    return one_error(result, 2, *words)


def json_of(runner, args, tmp_path, name="out.json"):
    """Run a command with ``--out FILE`` and return the JSON it wrote (stderr may carry notes)."""
    out = tmp_path / name
    r = runner.invoke(main, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    return json.loads(out.read_text())


def chain_toml(tmp_path, n_links, name="chain.toml"):
    """A parameter file over the double with links 3..n (decreasing, distinct bodies)."""
    text = ['base = "double"']
    for k in range(3, n_links + 1):
        length = 0.3 / k
        text += [f"[link.{k}]", f"l = {length / 2!r}", f"L = {length!r}", f"m = {0.3 / k!r}",
                 f"I = {0.3 / k * length ** 2 / 12!r}", f"In = {0.3 / k * length ** 2 / 12!r}",
                 "Ir = 1e-6", "b = 0.001"]
    f = tmp_path / name
    f.write_text("\n".join(text) + "\n")
    return f


# ----------------------------------------------------------------------------- parameters

def test_double_preset_has_per_link_parameters_with_units_and_sources(runner, tmp_path):
    assert DOUBLE.n_links == 2
    assert DOUBLE.names()[:19] == PRESETS["paper"].names()
    assert DOUBLE.names()[19:] == link_names(2) == ("l2", "L2", "m2", "I2", "I2n", "I2r", "b2", "fc2")
    assert len(DOUBLE.vector()) == 27 and len(PRESETS["paper"].vector()) == 19
    info = json_of(runner, ["presets", "--format", "json"], tmp_path)["double"]["parameters"]
    assert info["m2"]["unit"] == "kg" and info["I2n"]["unit"] == "kg m^2"
    assert "no published double table" in info["l2"]["source"]
    assert all(info[n]["meaning"] for n in link_names(2))


def test_set_of_a_link_parameter(runner, tmp_path):
    p = load_config("double", None, ["l2=0.1", "m2=0.2"]).params
    assert (p.l2, p.m2, p.L2) == (0.1, 0.2, DOUBLE.L2)
    with pytest.raises(InputError, match="belongs to link 2"):
        load_config("paper", None, ["l2=0.1"])
    with pytest.raises(InputError, match="l2 = 0.5 exceeds link 2's length"):
        load_config("double", None, ["l2=0.5"])
    r = runner.invoke(main, ["linearize", "--preset", "double", "--set", "m3=1"])
    one_error_line(r, "m3", "link 3")


def test_toml_link_tables(tmp_path):
    f = tmp_path / "d.toml"
    f.write_text('base = "paper"\n[link.1]\nm = 0.25\n[link.2]\nl = 0.1\nL = 0.2\nm = 0.1\nI = 3e-4\n')
    p = load_config(None, f).params
    assert p.n_links == 2 and p.m1 == 0.25 and (p.l2, p.L2, p.m2, p.I2) == (0.1, 0.2, 0.1, 3e-4)
    assert (p.I2n, p.I2r, p.b2, p.fc2) == (0.0, 0.0, 0.0, 0.0)
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "double"\n[link.3]\nl = 0.1\n')
    with pytest.raises(InputError, match="link 3 needs L3, m3, I3"):
        load_config(None, bad)
    bad.write_text('base = "double"\n[link.2]\nmass = 0.1\n')
    with pytest.raises(InputError, match="unknown key 'mass'"):
        load_config(None, bad)
    assert params_from_values(DOUBLE.as_dict()) == DOUBLE


def test_a_plant_is_named_by_its_links_when_a_file_changed_them_from_the_preset(tmp_path):
    """`control lqr --params triple.toml` (base double, a [link.3]) said "double / rigid"."""
    from furutagen.model.plant import resolve

    f = tmp_path / "triple.toml"
    f.write_text('base = "double"\n[link.3]\nm = 0.05\nl = 0.1\nL = 0.2\nI = 1e-4\n')
    assert resolve(None, None, f).label == "3-link chain on the double base / rigid"
    assert resolve(None, "double").label == "double / rigid" and resolve("paper", "qube2").label == "qube2 / paper"


@pytest.mark.needs_cc
def test_the_c_engine_runs_a_prototype_shaped_urdf_and_says_what_runs_any_other(runner, tmp_path):
    """A URDF was refused by --engine c ("not URDF mechanics") but taken by fmu --urdf: the c
    engine now runs its rigid model as the FMU does, agreeing with the URDF's own mechanics
    (idas); a URDF off the prototype's shape (a link about y) is refused naming the engines that
    take it."""
    import csv

    urdf = tmp_path / "d.urdf"
    assert runner.invoke(main, ["urdf", "--preset", "double", "--out", str(urdf)]).exit_code == 0
    runs = {}
    for engine in ("c", "idas"):
        r = runner.invoke(main, ["simulate", "--preset", "double", "--urdf", str(urdf), "--engine", engine,
                                 "--x0", "0,0.3,-0.2,0,0,0", "--t-final", "0.5", "--no-plots", "--out",
                                 str(tmp_path / engine)])
        assert r.exit_code == 0, r.output
        with open(tmp_path / engine / "trajectory.csv") as fh:
            rows = list(csv.DictReader(fh))
        runs[engine] = np.array([[float(row[k]) for k in ("theta0", "theta1", "theta2")] for row in rows])
    assert np.max(np.abs(runs["c"] - runs["idas"])) < 1e-6
    text = urdf.read_text().splitlines()
    axes = [i for i, line in enumerate(text) if '<axis xyz="-1 0 0"/>' in line]
    text[axes[-1]] = text[axes[-1]].replace("-1 0 0", "0 1 0")
    bent = tmp_path / "y.urdf"
    bent.write_text("\n".join(text))
    one_error(runner.invoke(main, ["simulate", "--preset", "double", "--urdf", str(bent), "--engine", "c",
                                   "--t-final", "0.5", "--no-plots", "--out", str(tmp_path / "y")]),
              2, "must sit at", "--engine idas, cvodes, scipy or pinocchio run this URDF's own mechanics")
    assert not (tmp_path / "y").exists()


# ----------------------------------------------------------------------------- derivation

@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_general_chain_at_one_link_is_the_paper_derivation(model):
    from furutagen.model.derivation import derive

    a, b = general_chain(1, model), derive(model).dynamics
    for x, y in ((a.M, b.M), (a.C, b.C), (a.G, b.G), (a.D, b.D), (a.B, b.B)):
        assert (x - y).applyfunc(lambda e: sp.simplify(sp.expand(e))) == sp.zeros(*x.shape)
    assert sp.simplify(a.U - b.U) == 0 and sp.simplify(a.T - b.T) == 0
    assert derive_chain(1, model) is b          # n = 1 is today's derivation itself


def _tidy(q):
    rules = {sp.cos(a) ** 2: 1 - sp.sin(a) ** 2 for a in q}
    return lambda e: sp.expand(sp.expand(e).subs(rules))


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_identities_of_the_double_hold_symbolically(model):
    d = derive_chain(2, model)
    tidy = _tidy(d.q)
    n = d.n
    assert d.M == d.M.T
    Mdot = sp.Matrix(n, n, lambda i, j: sum(d.M[i, j].diff(qk) * dqk for qk, dqk in zip(d.q, d.dq)))
    N = (Mdot - 2 * sp.Matrix(d.C)).applyfunc(tidy)
    assert (N + N.T).applyfunc(tidy) == sp.zeros(n, n)                  # dM/dt - 2C skew
    assert (sp.Matrix(d.G) - sp.Matrix([d.U.diff(qi) for qi in d.q])).applyfunc(tidy) == sp.zeros(n, 1)
    v = sp.Matrix(d.dq)
    assert tidy(d.T - (v.T * d.M * v)[0] / 2) == 0
    assert (sp.Matrix(d.C_seed) * v - sp.Matrix(d.C) * v).applyfunc(tidy) == sp.zeros(n, 1)
    assert d.D == sp.diag(*[S.P[f"b{i}"] for i in range(3)]) and list(d.B) == [1, 0, 0]
    assert {s.name for s in d.U.free_symbols} == {"g", "m1", "l1", "m2", "L1", "l2", "theta1", "theta2"}


def test_energy_is_conserved_and_mass_matrix_positive_definite_numerically():
    """At seeded random states of the double and a 3-link chain: dE/dt = 0 without input and
    damping (dE/dt = dq.(M ddq + 1/2 dM/dt dq + G) with ddq from the model), M SPD."""
    from furutagen.model.numeric import NumericModel

    rng = np.random.default_rng(7)
    for n_links, params in ((2, DOUBLE), (3, None)):
        d = derive_chain(n_links, "rigid")
        if params is None:
            params = load_config(None, chain_toml_path(n_links)).params
        num = NumericModel(d, params)
        values = {S.P[k]: v for k, v in params.as_dict().items()}
        Mdot = sp.lambdify([d.q, d.dq], sp.Matrix(d.n, d.n, lambda i, j: sum(
            d.M[i, j].diff(qk) * dqk for qk, dqk in zip(d.q, d.dq))).xreplace(values))
        for _ in range(20):
            q, dq = rng.uniform(-np.pi, np.pi, d.n), rng.uniform(-5, 5, d.n)
            M = num.M(q)
            assert np.allclose(M, M.T, atol=0) and np.linalg.eigvalsh(M).min() > 0
            ddq = num.forward(q, dq, 0.0, damping=False)
            dE = dq @ M @ ddq + 0.5 * dq @ np.array(Mdot(q, dq), float) @ dq + num.G(q) @ dq
            assert abs(dE) <= 1e-12 * max(1.0, abs(dq @ M @ ddq)), (n_links, dE)


_TOML_DIR = {}


def chain_toml_path(n_links):
    import tempfile
    from pathlib import Path

    if n_links not in _TOML_DIR:
        _TOML_DIR[n_links] = chain_toml(Path(tempfile.mkdtemp()), n_links)
    return _TOML_DIR[n_links]


def test_derive_json_of_the_double_parses_back(runner, tmp_path):
    data = json_of(runner, ["derive", "--preset", "double", "--format", "json"], tmp_path)
    assert data["q"] == ["theta0", "theta1", "theta2"] and data["parameters"]["I2n"] == DOUBLE.I2n
    M = sp.Matrix([[sp.sympify(e, locals=S.names_namespace()) for e in row] for row in data["M"]])
    assert (M - derive_chain(2, "rigid").M).applyfunc(sp.expand) == sp.zeros(3, 3)


# ----------------------------------------------------------------------------- URDF and check

#: The double written by hand, differently from furutagen's writer: the frame of joint 2 is
#: turned by pi about z (its axis is then +x of that frame, -x of link 1), and link 2's inertial
#: frame by pi/2 about z (the tensor's first two moments swapped): the same bodies.
def independent_double_urdf(p=DOUBLE) -> str:
    m0 = 3 * p.I0 / p.L0 ** 2
    izz0 = p.I0 - m0 * (p.L0 / 2) ** 2
    return f"""<?xml version="1.0"?>
<robot name="double_by_hand">
  <link name="world"/>
  <link name="rotor"><inertial><origin xyz="{p.L0 / 2!r} 0 0"/><mass value="{m0!r}"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="{izz0!r}" iyz="0" izz="{izz0!r}"/></inertial></link>
  <link name="lower"><inertial><origin xyz="0 0 {p.l1!r}"/><mass value="{p.m1!r}"/>
    <inertia ixx="{p.I1!r}" ixy="0" ixz="0" iyy="{p.I1n!r}" iyz="0" izz="{p.I1r!r}"/></inertial></link>
  <link name="upper"><inertial><origin xyz="0 0 {p.l2!r}" rpy="0 0 {math.pi / 2!r}"/>
    <mass value="{p.m2!r}"/>
    <inertia ixx="{p.I2n!r}" ixy="0" ixz="0" iyy="{p.I2!r}" iyz="0" izz="{p.I2r!r}"/></inertial></link>
  <joint name="motor" type="revolute"><parent link="world"/><child link="rotor"/>
    <axis xyz="0 0 1"/><limit lower="-1e3" upper="1e3" effort="1" velocity="1"/></joint>
  <joint name="hinge1" type="revolute"><parent link="rotor"/><child link="lower"/>
    <origin xyz="{p.L0!r} 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-1e3" upper="1e3" effort="0" velocity="1"/></joint>
  <joint name="hinge2" type="revolute"><parent link="lower"/><child link="upper"/>
    <origin xyz="0 0 {p.L1!r}" rpy="0 0 {math.pi!r}"/><axis xyz="1 0 0"/>
    <limit lower="-1e3" upper="1e3" effort="0" velocity="1"/></joint>
</robot>
"""


def _max_errors(a, b, n, samples=50, seed=3):
    rng = np.random.default_rng(seed)
    err = 0.0
    for _ in range(samples):
        q, dq, tau = rng.uniform(-np.pi, np.pi, n), rng.uniform(-10, 10, n), rng.uniform(-1, 1)
        for x, y in ((a.M(q), b.M(q)), (a.C(q, dq), b.C(q, dq)), (a.G(q), b.G(q)),
                     (a.forward(q, dq, tau, damping=False), b.forward(q, dq, tau, damping=False))):
            err = max(err, float(np.max(np.abs(np.asarray(x) - np.asarray(y)))))
    return err


def test_double_against_pinocchio_on_an_independent_urdf():
    from furutagen.model.chain import chain_model
    from furutagen.model.multibody import PinocchioModel
    from furutagen.model.numeric import NumericModel
    from furutagen.model.urdf import parse_urdf

    text = independent_double_urdf()
    hand = NumericModel(derive_chain(2, "rigid"), DOUBLE)
    generic, _ = chain_model(parse_urdf(text), DOUBLE.g)
    pin = PinocchioModel(text, DOUBLE.g)
    assert pin.n == 3
    assert _max_errors(hand, pin, 3) <= 1e-12
    assert _max_errors(hand, generic, 3) <= 1e-12


def test_check_preset_double_passes_at_1e_12(runner, tmp_path):
    data = json_of(runner, ["check", "--preset", "double", "--tol", "1e-12", "--format", "json"], tmp_path)
    assert data["passed"] and data["ran"] == ["hand vs urdf", "hand vs pinocchio", "urdf vs pinocchio"]
    assert max(max(c["max_abs_error"].values()) for c in data["comparisons"]) <= 1e-12


def assert_mechanics_agree(data, tol=1e-12):
    """M, C, C dq and G of every pair within ``tol``; ddq, which M^-1 amplifies (cond(M) ~ 1e3
    for the light third and fourth links), within the check's own --tol."""
    assert data["passed"], data["failures"]
    for c in data["comparisons"]:
        for quantity in ("M", "C", "Cdq", "G"):
            assert c["max_abs_error"][quantity] <= tol, (c["a"], c["b"], quantity)


def test_check_three_link_chain_hand_derivation_against_pinocchio(runner, tmp_path):
    f = chain_toml(tmp_path, 3)
    data = json_of(runner, ["check", "--params", str(f), "--tol", "1e-10", "--samples", "30",
                            "--format", "json"], tmp_path)
    assert data["ran"][1] == "hand vs pinocchio"
    assert_mechanics_agree(data)


@pytest.mark.parametrize("n_links", [3, 4])
def test_check_urdf_of_n_links_against_pinocchio(runner, tmp_path, n_links):
    f = chain_toml(tmp_path, n_links)
    urdf = tmp_path / "chain.urdf"
    r = runner.invoke(main, ["urdf", "--params", str(f), "--out", str(urdf)])
    assert r.exit_code == 0, r.output
    assert urdf.read_text().count("<joint ") == n_links + 1 and f"theta{n_links}" in urdf.read_text()
    assert_mechanics_agree(json_of(runner, ["check", "--urdf", str(urdf), "--tol", "1e-10",
                                            "--samples", "30", "--format", "json"], tmp_path))


def test_urdf_of_the_single_pendulum_is_unchanged():
    from furutagen.model.urdf import committed_urdf_path, prototype_urdf

    for model in ("paper", "rigid"):
        assert prototype_urdf(PRESETS["paper"], model) == committed_urdf_path(model).read_text()


def _write(tmp_path, text, name="bad.urdf"):
    f = tmp_path / name
    f.write_text(text)
    return str(f)


def _serial(n_joints, joint_type="revolute", drop_inertial=None):
    links = ['<link name="base"/>']
    joints = []
    for k in range(n_joints):
        inertial = "" if k == drop_inertial else (
            '<inertial><origin xyz="0 0 0.05"/><mass value="0.1"/>'
            '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-5"/></inertial>')
        links.append(f'<link name="link{k}">{inertial}</link>')
        parent = "base" if k == 0 else f"link{k - 1}"
        axis = "0 0 1" if k == 0 else "-1 0 0"
        jt = joint_type if k == 1 else "revolute"
        joints.append(f'<joint name="j{k}" type="{jt}"><parent link="{parent}"/><child link="link{k}"/>'
                      f'<origin xyz="0 0 0.1"/><axis xyz="{axis}"/>'
                      '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>')
    return '<robot name="r">' + "".join(links + joints) + "</robot>"


def test_unsupported_urdfs_are_one_error_line(runner, tmp_path):
    cases = {
        "tree": (_serial(3).replace("</robot>", '<link name="extra"><inertial><mass value="0.1"/>'
                 '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-5"/></inertial></link>'
                 '<joint name="branch" type="revolute"><parent link="link0"/><child link="extra"/>'
                 '<axis xyz="1 0 0"/></joint></robot>'), ("link0", "branch")),
        "prismatic": (_serial(3, "prismatic"), ("j1", "prismatic")),
        "floating": (_serial(3, "floating"), ("j1", "floating")),
        "inertial": (_serial(3, drop_inertial=2), ("link2", "j2", "inertial")),
        "five links": (_serial(6), ("j5", "link5", "at most 4 links")),
    }
    for name, (text, words) in cases.items():
        r = runner.invoke(main, ["linearize", "--urdf", _write(tmp_path, text, f"{name}.urdf")])
        one_error_line(r, *words)


def test_a_urdf_chain_is_a_plant(runner, tmp_path):
    """linearize --urdf of a 3-link chain: the mechanics from the URDF, 2^3 equilibria."""
    out = tmp_path / "lin.json"
    r = runner.invoke(main, ["linearize", "--urdf", _write(tmp_path, _serial(4), "c.urdf"),
                             "--format", "json", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "the URDF has 3 link(s)" in r.output          # the warning on stderr
    data = json.loads(out.read_text())
    assert len(data["equilibria"]) == 8 and data["morse"]["passed"]
    assert data["morse"]["indices"] == [0, 1, 1, 1, 2, 2, 2, 3]


# ----------------------------------------------------------------------------- linearize

def test_linearize_double_finds_four_equilibria_with_morse_indices(runner, tmp_path):
    data = json_of(runner, ["linearize", "--preset", "double", "--format", "json"], tmp_path)
    eqs = data["equilibria"]
    assert data["state"] == ["theta0", "theta1", "theta2", "dtheta0", "dtheta1", "dtheta2"]
    assert [e["links"] for e in eqs] == [["up", "up"], ["up", "down"], ["down", "up"], ["down", "down"]]
    assert [e["morse_index"] for e in eqs] == [2, 1, 1, 0]
    pi = math.pi
    assert [e["q"] for e in eqs] == [[0, 0, 0], [0, 0, pi], [0, pi, pi], [0, pi, 0]]
    assert [e["absolute_angles"] for e in eqs] == [[0, 0], [0, pi], [pi, 2 * pi], [pi, pi]]
    assert data["morse"] == {"critical_points": 4, "expected_critical_points": 4, "complete": True,
                             "sum_minus_one_to_index": 0, "euler_characteristic": 0,
                             "indices": [0, 1, 1, 2], "passed": True}
    assert eqs[0]["type"] == "saddle" and eqs[0]["controllable"]
    assert eqs[3]["type"] == "center" and eqs[3]["stability"] == "marginally stable"
    assert all(e["k"] is None and len(e["A"]) == 6 for e in eqs)
    r = runner.invoke(main, ["linearize", "--preset", "double", "--k", "0"])
    one_error_line(r, "--k", "2^2 = 4 equilibria")


def test_chain_linearization_matches_finite_differences_and_the_potential():
    """A of the double (CasADi AD) against central differences of the sympy model's forward
    dynamics; U at each equilibrium against the graph's energy."""
    from furutagen.analysis.linearization import linearize
    from furutagen.model.numeric import NumericModel

    plant = preset_plant("double")
    num = NumericModel(derive_chain(2, "rigid"), DOUBLE)
    for e in linearize(plant):
        x0 = np.array([*e.q, 0, 0, 0])

        def f(x):
            return np.concatenate([x[3:], num.forward(x[:3], x[3:], 0.0)])

        h = 1e-6
        A = np.column_stack([(f(x0 + h * ei) - f(x0 - h * ei)) / (2 * h) for ei in np.eye(6)])
        assert np.max(np.abs(A - e.A)) <= 1e-6 * max(1.0, np.max(np.abs(e.A))), e.links
        assert e.potential == pytest.approx(float(plant.casadi.energy(x0, DOUBLE.vector())), abs=1e-14)


def test_single_pendulum_linearize_only_gains_fields(runner, tmp_path):
    data = json_of(runner, ["linearize", "--format", "json"], tmp_path)
    assert [e["k"] for e in data["equilibria"]] == [-2, -1, 0, 1, 2]
    assert [e["morse_index"] for e in data["equilibria"]] == [1, 0, 1, 0, 1]
    assert data["morse"]["passed"] and data["morse"]["critical_points"] == 2
    assert data["state"] == ["theta0", "theta1", "dtheta0", "dtheta1"]
    assert "potential_critical_points" in data
    one = json_of(runner, ["linearize", "--k", "0", "--format", "json"], tmp_path, "k0.json")
    assert one["morse"]["passed"] is None                      # one of two points: no verdict


# ----------------------------------------------------------------------------- simulate

def test_double_conserves_energy_undamped_with_idas():
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("double"), x0=(0, 2.5, -1.0, 0.5, 0, 0), u="zero", t_final=10.0,
                 points=1001, engine="idas", rtol=1e-10, atol=1e-10)
    assert r.x.shape == (1001, 6)
    assert np.max(np.abs(r.energy - r.energy[0])) <= 1e-6
    assert np.max(np.abs(r.x[:, 2])) > 1.0            # the second link really moved


def test_double_engines_agree_and_write_the_chain_csv(runner, tmp_path):
    out = tmp_path / "sim"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--t-final", "1", "--points", "101",
                             "--no-plots", "--out", str(out), "--compare", "scipy",
                             "--compare", "pinocchio", "--compare", "cvodes"])
    assert r.exit_code == 0, r.output
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u,tau,energy"
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["final_state"]) == ["theta0", "theta1", "theta2", "dtheta0", "dtheta1", "dtheta2"]
    for c in json.loads((out / "comparison.json").read_text())["comparisons"]:
        assert max(c["max_abs_error"].values()) < 1e-5, c


def test_single_pendulum_csv_header_is_unchanged(runner, tmp_path):
    out = tmp_path / "sim"
    r = runner.invoke(main, ["simulate", "--t-final", "0.1", "--points", "11", "--no-plots",
                             "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "trajectory.csv").read_text().splitlines()[0] == "t,theta0,theta1,dtheta0,dtheta1,u,tau,energy"


def test_what_a_chain_cannot_do_yet_is_refused(runner, tmp_path):
    base = ["--preset", "double"]
    sim = ["simulate", *base, "--no-plots", "--out", str(tmp_path / "s")]
    one_error_line(runner.invoke(main, [*sim, "--x0", "0,pi,0,0"]), "--x0", "6 numbers")
    # the LQR's closed loop runs on every engine, the generated C's included (tests/test_chain_control.py,
    # tests/test_chain_c_control.py); the energy swing-up and the encoders stay the single pendulum's
    one_error_line(runner.invoke(main, [*sim, "--controller", "swingup"]), "--controller swingup")
    one_error_line(runner.invoke(main, [*sim, "--controller", "lqr", "--encoder-counts", "1024"]),
                   "--encoder-counts", "2 links")
    one_error_line(runner.invoke(main, [*sim, "--controller", "swingup", "--engine", "c"]), "--controller swingup")
    one_error_line(runner.invoke(main, [*sim, "--convention", "quanser"]), "quanser")
    # codegen, --engine c and sweep run a chain (tests/test_chain_codegen.py); its C controllers do not
    one_error_line(runner.invoke(main, ["codegen", *base, "--nmpc", "--out", str(tmp_path / "c")]),
                   "finite input limit")     # the chain's NMPC needs one (tests/test_chain_nmpc.py)
    one_error_line(runner.invoke(main, ["fmu", *base, "--controller", "swingup", "--out", str(tmp_path / "a.fmu")]),
                   "closed-loop FMU", "2 links")
    # control lqr and trajopt design for a chain; pole placement and the Kalman filter do not yet
    one_error_line(runner.invoke(main, ["control", "place", *base, "--poles", "-1,-2,-3,-4"]),
                   "'furutagen control place'", "not yet supported")
    one_error_line(runner.invoke(main, ["control", "kalman", *base]), "'furutagen control kalman'")
    # the firmware runs the chain's LQR (tests/test_chain_firmware.py), not the energy swing-up
    one_error_line(runner.invoke(main, ["firmware", *base, "--out", str(tmp_path / "f")]), "firmware",
                   "--controller swingup", "--controller lqr")
    # phase draws the double's potential on the torus (tests/test_phase_torus.py); the plane's options
    # are the single pendulum's
    one_error_line(runner.invoke(main, ["phase", *base, "--p0", "0.1", "--out", str(tmp_path / "p")]), "--p0")
    with pytest.raises(InputError, match="Gymnasium environments of the single pendulum"):
        from furutagen.envs.core import resolve_plant

        resolve_plant("double")    # the compiled Furuta/Qube tasks; the Double* ids step the chain


def test_plant_sizes_follow_the_chain():
    plant = make_plant("paper", DOUBLE)
    assert (plant.n_links, plant.nq, plant.nx) == (2, 3, 6)
    assert plant.casadi.nx == 6 and int(plant.casadi.fd.size1_in(2)) == 27
    single = preset_plant("paper")
    assert single.state_names == ("theta0", "theta1", "dtheta0", "dtheta1")
    assert int(single.casadi.fd.size1_in(2)) == 19
    assert PRESET_INFO["double"].x0 == (0.0, math.pi, 0.0, 0.0, 0.0, 0.0)


def test_linearize_latex_of_a_chain_is_refused_before_the_symbolic_work(monkeypatch):
    """It was refused after minutes of the symbolic inverse (the new-user review killed it at 90 s):
    now before the linearization runs at all."""
    from furutagen.analysis import linearization

    def never(*args, **kwargs):
        raise AssertionError("the linearization ran before the refusal")

    monkeypatch.setattr(linearization, "linearize", never)
    r = CliRunner().invoke(main, ["linearize", "--preset", "double", "--format", "latex"])
    one_error_line(r, "--format latex prints the symbolic A and B of the single pendulum")


def test_a_parameter_files_links_name_the_files_keys_and_no_link_is_left_out(tmp_path):
    """[link.4] without [link.3] said 'link 3 needs l3, ...' (as if link 3 were half given) and a missing key named m3 where the
    file's key is m (the new-user review): both now say what the file must have."""
    gap = tmp_path / "gap.toml"
    gap.write_text("[link.2]\nl = 0.1\nL = 0.2\nm = 0.1\nI = 0.001\n[link.4]\nl = 0.1\nL = 0.2\nm = 0.1\nI = 0.001\n")
    one_error_line(CliRunner().invoke(main, ["linearize", "--params", str(gap)]),
                   "link 3 is missing, but link 4 is given", "[link.3] with l, L, m, I")
    short = tmp_path / "short.toml"
    short.write_text("[link.2]\nl = 0.1\nL = 0.2\n")
    one_error_line(CliRunner().invoke(main, ["linearize", "--params", str(short)]),
                   "link 2 needs m2, I2", "m, I of [link.2]")
