"""Batch simulation on the generated C engine, the sweep command, and the benchmark smoke test."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import furutagen
from furutagen.cli import main
from furutagen.core.errors import InputError
from furutagen.model.params import PRESETS
from furutagen.sim.simulation import simulate

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]
P = PRESETS["paper"]
X0S = np.column_stack([np.zeros(12), np.linspace(0.2, 6.0, 12), np.linspace(-1, 1, 12), np.zeros(12)])


@pytest.mark.parametrize("method", ["dopri", "idas", "rk4"])
def test_batch_equals_single_runs(method):
    batch = furutagen.simulate_batch(X0S[:4], P, method=method, t_final=2.0, points=201)
    for i in range(4):
        single = simulate(engine="c", method=method, x0=tuple(X0S[i]), t_final=2.0, points=201)
        assert np.array_equal(batch.x[i], single.x)
        assert np.allclose(batch.energy[i], single.energy, rtol=0, atol=1e-12)
    assert np.array_equal(batch.t, single.t)


def test_jobs_do_not_change_results():
    one = furutagen.simulate_batch(X0S, P, jobs=1, t_final=2.0, points=101)
    two = furutagen.simulate_batch(X0S, P, jobs=2, t_final=2.0, points=101)
    assert np.array_equal(one.x, two.x) and np.array_equal(one.stats, two.stats)


def test_batch_over_parameter_sets():
    plist = [P.replace(m1=m) for m in (0.2, 0.25, 0.3)]
    r = furutagen.simulate_batch([0, 3.0, 0, 0], plist, t_final=1.0, points=51)
    assert r.x.shape == (3, 51, 4) and r.params[:, 4].tolist() == [0.2, 0.25, 0.3]
    single = simulate(engine="c", method="dopri", params=plist[2], x0=(0, 3.0, 0, 0), t_final=1.0, points=51)
    assert np.array_equal(r.x[2], single.x)


def test_batch_bad_input():
    with pytest.raises(InputError):
        furutagen.simulate_batch(np.zeros((3, 3)))
    with pytest.raises(InputError):
        furutagen.simulate_batch(X0S[:2], [P, P, P])
    with pytest.raises(InputError, match="jobs"):
        furutagen.simulate_batch(X0S[:2], jobs=0)


def test_sweep_cli_writes_an_indexed_npz(tmp_path):
    out = tmp_path / "runs.npz"
    r = CliRunner().invoke(main, ["sweep", "--grid", "theta1=0.5:2.5:3", "--grid", "m1=0.2,0.3",
                                  "--t-final", "1", "--points", "21", "--jobs", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = np.load(out)
    assert d["x"].shape == (6, 21, 4)
    assert d["index_theta1"].tolist() == [0.5, 0.5, 1.5, 1.5, 2.5, 2.5]
    assert d["index_m1"].tolist() == [0.2, 0.3] * 3
    assert np.allclose(d["x"][:, 0, 1], d["index_theta1"]) and np.allclose(d["params"][:, 4], d["index_m1"])


@pytest.mark.parametrize("args", [["--grid", "mass=1:2:3"], ["--grid", "theta1=a:b:3"], [],
                                  ["--grid", "m1=-1,0.2"]])
def test_sweep_bad_input_exits_2(args, tmp_path):
    r = CliRunner().invoke(main, ["sweep", *args, "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 2, r.output
    assert not (tmp_path / "x.npz").exists()


def test_phase_uses_the_batch_for_a_dense_portrait(tmp_path):
    r = CliRunner().invoke(main, ["phase", "--trajectories", "49", "--t-final", "2", "--out", str(tmp_path / "p")])
    assert r.exit_code == 0, r.output
    data = json.loads((tmp_path / "p" / "phase.json").read_text())
    assert len(data["trajectories"]) == 7 + 49
    assert max(t["relative_energy_drift"] for t in data["trajectories"]) <= 1e-6


@pytest.mark.slow
def test_benchmark_quick_smoke(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(Path(__file__).parent.parent / "bench" / "run.py"), "--quick",
                           "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| scipy RK45 |" in proc.stdout and "speed-up vs scipy RK45" in proc.stdout
    data = json.loads(out.read_text())
    assert {r["engine"] for r in data["engines"]} >= {"scipy RK45", "CasADi IDAS", "C DOPRI5 (furuta_sim)"}
    assert all(r["final_state_error"] <= 1e-6 for r in data["engines"])
    assert "generated C, C loop" in data["forward_dynamics_ns"]
