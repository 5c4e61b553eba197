"""``simulate(accuracy=TOL)`` / ``--accuracy``: the achieved final-state error is within TOL.

Held-out cases (none of them tuned the rule): seeded random initial states of both models, free
and forced, up to 8 s, the horizon where the fixed defaults stop meeting 1e-6. Reference:
DOP853 at rtol = atol = 1e-13.
"""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.model.params import PRESETS
from furutagen.sim.simulation import simulate


def _cases():
    rng = np.random.default_rng(7_013)
    out = []
    for i, (model, u, t_final) in enumerate([("rigid", "zero", 5.0), ("rigid", "zero", 8.0),
                                             ("paper", "sine:0.3:0.7", 8.0),
                                             ("rigid", "step:0.2:1.3", 6.0)]):
        x0 = tuple(float(v) for v in rng.uniform([-1, -math.pi, -3, -6], [1, math.pi, 3, 6]))
        out.append(dict(plant=model, x0=x0, u=u, t_final=t_final, points=101))
    # the held-out state quoted in issue 13 (cvodes 2.2e-6 at 5 s on the defaults)
    out.append(dict(plant="rigid", x0=(1.0, math.pi, 2.0, -3.0), u="zero", t_final=5.0, points=101,
                    params=PRESETS["paper"].replace(I1n=0.0023)))
    return out


CASES = _cases()


@pytest.fixture(scope="module")
def references():
    return [simulate(engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13, **kw) for kw in CASES]


RK = [("scipy", "RK45"), ("scipy", "DOP853"), ("c", "dopri")]
BDF = [("idas", None), ("cvodes", None), ("c", "idas")]


@pytest.mark.parametrize("engine, method, tol", [(*e, t) for e in RK for t in (1e-6, 1e-8)]
                         + [(*e, t) for e in BDF for t in (1e-6, 1e-7)])
def test_accuracy_meets_its_target_on_held_out_states(engine, method, tol, references):
    for case, ref in zip(CASES, references):
        r = simulate(engine=engine, method=method, accuracy=tol, **case)
        err = float(np.max(np.abs(r.final_state - ref.final_state)))
        assert err <= tol, (case, engine, method, r.rtol, err)
        assert r.accuracy["target"] == tol and r.accuracy["rtol"] == r.rtol


def test_an_unreachable_target_fails_honestly(references):
    """CVODES cannot certify 1e-9 over 8 s of a free rigid motion even at rtol 1e-14: exit 1."""
    from furutagen.core.errors import SolverError

    with pytest.raises(SolverError, match="do not agree"):
        simulate(engine="cvodes", accuracy=1e-9, **CASES[1])


def test_accuracy_conflicts_with_explicit_tolerances():
    from furutagen.core.errors import InputError

    with pytest.raises(InputError, match="accuracy"):
        simulate(accuracy=1e-6, rtol=1e-8)
    with pytest.raises(InputError, match="accuracy"):
        simulate(accuracy=0.0)


def test_cli_accuracy_is_reported(tmp_path):
    out = tmp_path / "sim"
    res = CliRunner().invoke(main, ["simulate", "--engine", "scipy", "--accuracy", "1e-7", "--no-plots",
                                    "--t-final", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["accuracy"]["target"] == 1e-7
    assert summary["accuracy"]["estimated_error"] <= 1e-7
    assert summary["rtol"] == summary["accuracy"]["rtol"]
    res = CliRunner().invoke(main, ["simulate", "--accuracy", "1e-7", "--rtol", "1e-9", "--no-plots",
                                    "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "--accuracy" in res.output
