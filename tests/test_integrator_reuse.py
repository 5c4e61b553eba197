"""The CasADi engines' sampled-closed-loop path (issue 27, item 4): one integrator per interval
length, built once, instead of one per sample — the same results to the integrator's tolerance."""
import numpy as np
import pytest

from furutagen.model.plant import preset_plant
from furutagen.sim.integrators import python_engine
from furutagen.sim.results import default_tolerances
from furutagen.sim.torque import Segment


def _intervals(n=25, seed=27):
    """Seeded (x, a, b, segment): states all around the circle, fast, constant and sine inputs."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        x = rng.uniform([-3, -3, -20, -20], [3, 3, 20, 20])
        a = 0.002 * int(rng.integers(0, 1500))
        amp, freq = (0.0, 0.0) if k % 2 else (rng.uniform(1, 5), rng.uniform(0.5, 20))
        yield x, a, a + 0.002, Segment(a, a + 0.002, rng.uniform(-8, 8), amp, freq)


@pytest.mark.parametrize("plugin", ["idas", "cvodes"])
def test_reused_integrator_agrees_with_one_built_per_call(plugin):
    plant = preset_plant("qube2")
    rtol, atol = default_tolerances(plugin)
    eng = python_engine(plant, plugin, None, rtol, atol, 500_000)
    truth = python_engine(plant, "cvodes", None, 1e-14, 1e-15, 500_000)
    new_err, old_err, diff = [], [], []
    for x, a, b, seg in _intervals():
        T = np.array([b])
        X, x_new, st = eng.integrate(x, a, b, seg, T)
        _, x_old, _ = eng.integrate(x, a, b, seg, T, reuse=False)
        _, x_true, _ = truth.integrate(x, a, b, seg, T, reuse=False)
        scale = rtol * np.abs(x_true) + atol       # the error test's weights
        assert X.shape == (1, 4) and np.array_equal(X[0], x_new) and st["steps"] > 0
        new_err.append(np.max(np.abs(x_new - x_true) / scale))
        old_err.append(np.max(np.abs(x_old - x_true) / scale))
        diff.append(np.max(np.abs(x_new - x_old) / scale))
    assert len(eng._reused) == 1          # 25 intervals of one length: one integrator
    # both are as far from a 1e-14 solution as a local error test at (rtol, atol) leaves them
    # (global errors of a few to a few tens of units), and no farther than each other
    assert max(new_err) <= 1.5 * max(old_err) and np.median(new_err) <= 1.5 * np.median(old_err)
    assert max(diff) < 40, diff


def test_closed_loop_on_idas_follows_a_tight_solution():
    from furutagen.sim.simulation import simulate

    plant = preset_plant("qube2")
    r = simulate(plant, controller="swingup", engine="idas", t_final=1.0)
    tight = simulate(plant, controller="swingup", engine="cvodes", t_final=1.0, rtol=1e-13, atol=1e-14)
    assert r.x.shape == (501, 4) and np.max(np.abs(r.x - tight.x)) < 1e-6
