"""Physics of the hand derivation: symbolic identities assert that a difference simplifies to 0."""
import numpy as np
import pytest
import sympy as sp

from furutagen.model import symbols as S
from furutagen.model.derivation import derive
from furutagen.model.dynamics import assert_positive_definite
from furutagen.model.errata import PRINTED, differences, find_errata
from furutagen.core.errors import InputError
from furutagen.model.params import PRESETS

MODELS = ["paper", "rigid"]


def is_zero(e) -> bool:
    return sp.simplify(sp.expand(e)) == 0


def all_zero(m) -> bool:
    return all(is_zero(e) for e in sp.Matrix(m))


@pytest.mark.parametrize("model", MODELS)
def test_mass_matrix_symmetric_and_is_hessian_of_T(model):
    d = derive(model).dynamics
    assert all_zero(d.M - d.M.T)
    v = sp.Matrix(d.dq)
    assert is_zero(d.T - (v.T * d.M * v)[0] / 2)


@pytest.mark.parametrize("model", MODELS)
def test_mass_matrix_positive_definite_at_sampled_angles(model, rng):
    d = derive(model).dynamics.substitute(PRESETS["paper"])
    M = sp.lambdify([d.q], d.M, "numpy")
    for q in rng.uniform(-np.pi, np.pi, size=(200, 2)):
        m = np.array(M(q), float)
        assert np.allclose(m, m.T) and np.linalg.eigvalsh(m).min() > 0
    assert_positive_definite(d)  # the library's own check agrees


@pytest.mark.parametrize("model", MODELS)
def test_Mdot_minus_2C_is_skew(model):
    d = derive(model).dynamics
    Mdot = sum((d.M.diff(qi) * dqi for qi, dqi in zip(d.q, d.dq)), sp.zeros(2, 2))
    N = Mdot - 2 * d.C
    assert all_zero(N + N.T)
    assert all_zero(Mdot - d.C - d.C.T)  # Pinocchio's identity dM/dt = C + C^T


@pytest.mark.parametrize("model", MODELS)
def test_seed_and_christoffel_give_same_Cdq(model):
    d = derive(model).dynamics
    v = sp.Matrix(d.dq)
    assert all_zero(d.C * v - d.C_seed * v)
    assert not all_zero(d.C - d.C_seed)  # different matrices, as the paper's (35) is not Christoffel


@pytest.mark.parametrize("model", MODELS)
def test_G_is_gradient_of_U(model):
    d = derive(model).dynamics
    assert all_zero(d.G - sp.Matrix([d.U.diff(qi) for qi in d.q]))


@pytest.mark.parametrize("model", MODELS)
def test_euler_lagrange_equals_matrix_form(model):
    deriv = derive(model)
    d = deriv.dynamics
    el = sp.Matrix([deriv.step("32").expr, deriv.step("33").expr])
    matrix_form = d.M * sp.Matrix(S.ddq) + d.C * sp.Matrix(d.dq) + d.G
    assert all_zero(el - matrix_form)


def test_potential_is_paper_eq_9():
    U = derive("paper").dynamics.U
    m1, g, l1 = S.P["m1"], S.P["g"], S.P["l1"]
    assert is_zero(U - m1 * g * l1 * (sp.cos(S.q[1]) - 1))


def test_paper_model_has_no_I1n_I1r():
    d = derive("paper").dynamics
    assert S.P["I1n"] not in d.M.free_symbols | d.T.free_symbols
    assert S.P["I1r"] not in d.M.free_symbols | d.T.free_symbols


def test_rigid_reduces_to_paper():
    rigid, paper = derive("rigid").dynamics, derive("paper").dynamics
    zero = {S.P["I1n"]: 0, S.P["I1r"]: 0}
    for a, b in [(rigid.M, paper.M), (rigid.C, paper.C), (rigid.C_seed, paper.C_seed),
                 (rigid.G, paper.G)]:
        assert all_zero(a.xreplace(zero) - b)
    assert is_zero(rigid.T.xreplace(zero) - paper.T)


def test_rigid_adds_the_full_rotational_energy():
    rigid, paper = derive("rigid").dynamics, derive("paper").dynamics
    s, c = sp.sin(S.q[1]), sp.cos(S.q[1])
    extra = (S.P["I1n"] * s**2 + S.P["I1r"] * c**2) * S.dq[0] ** 2 / 2
    assert is_zero(rigid.T - paper.T - extra)


@pytest.mark.parametrize("model", MODELS)
def test_arm_locked_is_a_simple_pendulum(model):
    # With dtheta0 = ddtheta0 = 0 the pendulum's equation is (I1 + m1 l1^2) ddth1 - m1 g l1 sin th1.
    eq33 = derive(model).step("33").expr
    locked = eq33.xreplace({S.dq[0]: 0, S.ddq[0]: 0})
    P = S.P
    simple = (P["I1"] + P["m1"] * P["l1"] ** 2) * S.ddq[1] - P["m1"] * P["g"] * P["l1"] * sp.sin(S.q[1])
    assert is_zero(locked - simple)


def test_centre_of_mass_is_eqs_11_to_13():
    assert all_zero(differences("11-13"))


@pytest.mark.parametrize("eq", [k for k in PRINTED if k not in ("21-23", "24", "27")])
def test_printed_equation_matches_derivation(eq):
    assert all_zero(differences(eq))


def test_errata_are_the_known_slips():
    found = {e.eq: e for e in find_errata()}
    assert set(found) == {"21-23", "24", "27", "6"}
    m1, L0, l1 = S.P["m1"], S.P["L0"], S.P["l1"]
    cross = L0 * l1 * S.dq[0] * S.dq[1] * sp.cos(S.q[1])
    # (24): the cross term carries a spurious m1; (27) inherits it inside 1/2 m1 {...}.
    assert is_zero(found["24"].difference[0] - 2 * cross * (m1 - 1))
    assert is_zero(found["27"].difference[0] - m1 * cross * (m1 - 1))
    # (21): the middle term's sign is wrong (Xx' = -A - B squares to A^2 + 2AB + B^2).
    assert not is_zero(found["21-23"].difference[0])
    assert all(is_zero(e) for e in found["21-23"].difference[1:])
    # The modelling note: the rotational energy of the pendulum about the vertical.
    s, c = sp.sin(S.q[1]), sp.cos(S.q[1])
    assert is_zero(found["6"].difference[0]
                   - (S.P["I1n"] * s**2 + S.P["I1r"] * c**2) * S.dq[0] ** 2 / 2)
    assert "eq. (24)" in found["24"].note and "m₁ - 1" in found["24"].note


def test_unknown_model():
    with pytest.raises(InputError, match="known models"):
        derive("flexible")


def test_not_positive_definite_mass_matrix_is_input_error():
    d = derive("paper").dynamics
    bad = type(d)(d.model, d.q, d.dq, -d.M, d.C, d.C_seed, d.G, d.D, d.B, d.T, d.U, PRESETS["paper"])
    with pytest.raises(InputError, match="not positive definite"):
        assert_positive_definite(bad)
