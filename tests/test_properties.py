"""Property-based checks (hypothesis) over random valid prototypes and states."""
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from furutagen.model import casadi_model
from furutagen.model.plant import as_plant
from furutagen.model.derivation import derive
from furutagen.model.params import PRESETS
from furutagen.sim.torque import parse_torque

positive = st.floats(min_value=1e-3, max_value=2.0, allow_nan=False)
angle = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
rate = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False)
CM = casadi_model.build(as_plant(derive("rigid").dynamics))


@st.composite
def prototypes(draw):
    L1 = draw(st.floats(min_value=0.05, max_value=1.0))
    return PRESETS["paper"].replace(
        L0=draw(st.floats(min_value=0.02, max_value=1.0)), L1=L1,
        l1=draw(st.floats(min_value=0.05, max_value=1.0)) * L1, m1=draw(positive),
        I0=draw(positive) * 1e-2, I1=draw(positive) * 1e-2, I1n=draw(positive) * 1e-2,
        I1r=draw(st.floats(min_value=0.0, max_value=1e-2)))


@settings(max_examples=60, deadline=None)
@given(prototypes(), angle, angle, rate, rate)
def test_mass_matrix_spd_and_skew_identity_for_any_prototype(params, th0, th1, v0, v1):
    x, p = np.array([th0, th1, v0, v1]), params.vector()
    M = np.array(CM.mass(x, p))
    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0
    # dM/dt = C + C^T along (v0, v1): central difference of M in theta1 times v1
    h = 1e-6
    dM = (np.array(CM.mass(x + [0, h, 0, 0], p)) - np.array(CM.mass(x - [0, h, 0, 0], p))) / (2 * h) * v1
    C = np.array(CM.coriolis(x, p))
    assert np.allclose(dM, C + C.T, atol=1e-6 * max(1.0, np.abs(dM).max()))


@settings(max_examples=60, deadline=None)
@given(prototypes(), angle, angle, rate, rate)
def test_power_balance_for_any_prototype(params, th0, th1, v0, v1):
    # dE/dt = tau * dtheta0 - dq^T D dq along the forward dynamics
    params = params.replace(b0=0.01, b1=0.002)
    x, p, tau = np.array([th0, th1, v0, v1]), params.vector(), 0.3
    xdot = np.array(CM.fd(x, tau, p)).ravel()
    h = 1e-7
    dE = (float(CM.energy(x + h * xdot, p)) - float(CM.energy(x - h * xdot, p))) / (2 * h)
    expected = tau * v0 - params.b0 * v0**2 - params.b1 * v1**2
    assert math.isclose(dE, expected, rel_tol=1e-5, abs_tol=1e-6)


@given(st.floats(min_value=-5, max_value=5, allow_nan=False), st.floats(min_value=1e-3, max_value=10),
       st.floats(min_value=0, max_value=20))
def test_pulse_is_amp_before_width_and_zero_after(amp, width, t):
    value = parse_torque(f"pulse:{amp!r}:{width!r}").value([t])[0]
    assert value == (amp if t < width else 0.0)
