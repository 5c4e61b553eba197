"""The compiled Gauss-Newton of `identify`: exact sensitivities, one build per model structure,
and IPOPT when there is no compiler."""
import math

import numpy as np
import pytest

from furutagen.identify import shooting
from furutagen.identify.free_set import DELAY, DELAY_SCALE
from furutagen.identify.log import Log
from furutagen.model.params import PARAM_NAMES
from furutagen.model.plant import preset_plant

PLANT = preset_plant("qube2", "paper")


def _problem(plant, n=121, node_every=25, free=("I1", "b1", "km")):
    rng = np.random.default_rng(20)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.8e-3, 1.2e-3, n - 1)])       # not uniform
    u = rng.uniform(-2, 2, n)
    theta = np.column_stack([rng.normal(0, 0.3, n), math.pi + rng.normal(0, 0.3, n)])
    nodes = list(range(0, n - 1, node_every)) + [n - 1]                   # a short last segment
    idx = [-1 if k == DELAY else PARAM_NAMES.index(k) for k in free]        # -1: the input delay
    scale = np.array([DELAY_SCALE if k == DELAY else getattr(plant.params, k) or 1e-4 for k in free])
    return shooting.Problem(shooting.library(plant, t), plant.params.vector(), idx, scale, t, theta, u, nodes,
                            1e-3), len(nodes), rng


@pytest.mark.needs_cc
@pytest.mark.parametrize("free", [("I1", "b1", "km"), ("I0", "fc0", DELAY)])
def test_sensitivities_are_the_derivatives_of_the_discrete_trajectory(free):
    """S = d x / d(X_j, z) from the C (RK4 on the variational equation, the delay through the
    steps' lengths) against central differences of the trajectory itself, at a seeded random
    point; and the padded steps (h = 0) of the short last segment are identities."""
    prob, nn, rng = _problem(PLANT, free=free)
    z = rng.uniform(0.8, 1.2, prob.nf)
    if DELAY in free:
        z[-1] = 4.0          # a delay of 0.4 ms, inside the samples of about 1 ms
    X = np.column_stack([rng.normal(0, 0.3, nn), math.pi + rng.normal(0, 0.3, nn), rng.normal(0, 2, (nn, 2))])
    r, gaps, xs, S = prob.evaluate(z, X)
    assert r.shape == (2 * len(prob.theta),) and gaps.shape == (nn - 1, 4) and S.shape == (nn - 1, prob.L, 4, 4 + prob.nf)
    eps = 1e-6
    for k in range(4 + prob.nf):
        zp, zm, Xp, Xm = z.copy(), z.copy(), X.copy(), X.copy()
        if k < 4:
            Xp[:-1, k] += eps          # every segment's start state at once: segments are independent
            Xm[:-1, k] -= eps
        else:
            zp[k - 4] += eps
            zm[k - 4] -= eps
        fd = (prob.evaluate(zp, Xp, False)[2] - prob.evaluate(zm, Xm, False)[2]) / (2 * eps)
        assert np.allclose(S[..., k], fd, rtol=1e-6, atol=1e-7), k
    last = np.diff(prob.nodes)[-1]
    assert last < prob.L and np.array_equal(xs[-1, last:], np.repeat(xs[-1, last - 1:last], prob.L - last, 0))


@pytest.mark.needs_cc
def test_condensed_jacobian_is_the_residuals_derivative_along_the_constraints():
    """Along the step that closes the linearized gaps, ``r + a (off + Jc d)`` predicts the
    residuals and ``(1 - a) g`` the gaps to second order in the step length ``a``."""
    prob, nn, rng = _problem(PLANT)
    z = np.ones(prob.nf)
    X = np.column_stack([prob.theta[prob.nodes], rng.normal(0, 1, (nn, 2))])
    r, gaps, _, S = prob.evaluate(z, X)
    off, Jc, c, M = prob.condense(gaps, S)
    d = rng.normal(0, 1, 4 + prob.nf)
    errors = []
    for a in (1e-2, 1e-3):
        r1, g1, _, _ = prob.evaluate(z + a * d[4:], X + a * (c + M @ d))
        errors.append((np.max(np.abs(r1 - (r + a * (off + Jc @ d)))), np.max(np.abs(g1 - (1 - a) * gaps))))
    (er2, eg2), (er3, eg3) = errors
    assert er2 / er3 > 70 and eg2 / eg3 > 70, errors     # quadratic: 100x for 10x shorter
    assert er3 < 1e-3 * a * np.max(np.abs(off + Jc @ d))


@pytest.mark.needs_cc
def test_step_library_is_built_once_and_keyed_by_its_source(tmp_path, monkeypatch):
    monkeypatch.setenv("FURUTAGEN_CACHE", str(tmp_path))
    calls = []
    run = shooting.run_child          # the compiler runs as a child process group (core.children)

    def counting(cmd, **kw):
        calls.append(cmd)
        return run(cmd, **kw)

    monkeypatch.setattr(shooting, "run_child", counting)
    t = np.arange(0.0, 0.01, 1e-3)
    first = shooting.library(PLANT, t)
    again = shooting.library(PLANT.with_params(PLANT.params.replace(I1=1e-3)), t)   # same structure
    assert len(calls) == 1 and first is again
    assert len(list(tmp_path.glob("*/libfuruta_shoot.so"))) == 1
    # the key is the source, which holds the model's graph: another model is another library
    assert shooting.source(preset_plant("qube2", "rigid")) != shooting.source(PLANT)


def test_without_a_compiler_ipopt_fits_and_says_so(monkeypatch):
    from furutagen.identify.fit import identify
    from furutagen.sim.simulation import simulate

    r = simulate(PLANT, x0=(0, math.pi - 0.3, 0, 0), u="sine:1.0:2.0", t_final=0.5, points=251)
    log = Log("k", r.t, r.x[:, :2], r.u)
    gn = identify(PLANT, log, ["b1"]) if shooting.compiler() else None
    monkeypatch.setattr(shooting, "compiler", lambda: None)
    fit = identify(PLANT, log, ["b1"], jit=False)           # (no compiler: no JIT either)
    assert fit.solver == "IPOPT" and fit.converged and any("no C compiler" in n for n in fit.notes)
    assert fit.estimates["b1"] == pytest.approx(PLANT.params.b1, rel=0.05)      # (RK4 at 2 ms vs the log)
    if gn is not None:                                      # the same discrete problem, solved twice
        assert gn.solver == "Gauss-Newton" and abs(gn.estimates["b1"] - fit.estimates["b1"]) < 1e-3 * fit.std_errors["b1"]


def test_savgol_is_scipys_without_importing_it():
    from scipy.signal import savgol_filter

    from furutagen.identify.sanity import savgol

    rng = np.random.default_rng(27)
    for n in (5, 7, 51):
        y = np.cumsum(rng.normal(size=200))
        for deriv in (1, 2):
            ours, theirs = savgol(y, n, 3, deriv, 1e-3), savgol_filter(y, n, 3, deriv=deriv, delta=1e-3)
            assert np.max(np.abs(ours - theirs)) < 1e-12 * np.max(np.abs(theirs)), (n, deriv)


@pytest.mark.needs_cc
@pytest.mark.parametrize("rate, steps", [(1000.0, 2), (500.0, 4), (250.0, 8)])
def test_a_coarser_log_gets_more_rk4_steps_and_both_paths_take_the_same(rate, steps):
    """Steps of at most MAX_STEP whatever the log's rate (two 1 ms steps at 500 Hz biased b0 and
    fc0 by several standard errors); the compiled step (Gauss-Newton) and the CasADi graph
    (IPOPT) integrate one interval identically, and differ from the 2-step integration there."""
    import casadi as ca

    from furutagen.identify.fit import _rk4_step

    t = np.arange(0.0, 0.2, 1.0 / rate)
    assert shooting.substeps_for(t) == steps
    assert shooting.substeps_for(np.r_[t, t[-1] + 2.6 / rate]) == max(2, math.ceil(2.6 / rate / shooting.MAX_STEP))
    plant = PLANT.with_params(PLANT.params.replace(fc0=4e-4))
    n = len(t)
    u = np.full(n, 1.5)
    theta = np.column_stack([np.zeros(n), np.full(n, math.pi)])
    prob = shooting.Problem(shooting.library(plant, t), plant.params.vector(), [], np.zeros(0), t, theta, u,
                            [0, 1], 1.0)
    x0 = np.array([0.1, math.pi - 0.2, 3.0, -2.0])
    _, _, xs, _ = prob.evaluate(np.zeros(0), np.vstack([x0, x0]), sensitivities=False)
    h = 1.0 / rate
    graph = np.array(_rk4_step(plant, t, jit=False)(x0, 1.5, 0.0, plant.params.vector(), h, 0.0)).ravel()
    assert np.allclose(xs[0, 0], graph, rtol=0, atol=1e-13)
    x, uu, up, p, hh, d, xn = shooting.rk4_step_graph(plant, 2)
    two = np.array(ca.Function("two", [x, uu, up, p, hh, d], [xn])(x0, 1.5, 0.0, plant.params.vector(), h, 0.0)).ravel()
    assert (np.max(np.abs(two - graph)) > 1e-12) == (steps > 2)
