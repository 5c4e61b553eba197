"""The on-disk model cache (`furutagen.model.modelcache`): a warm command line imports no sympy.

No timings are asserted here (bench/warm_cli.py measures them); these tests check what is
imported, what is rebuilt and that a cached model computes what the derived one does.
"""
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from furutagen.model import modelcache
from furutagen.model.params import PRESETS

ROOT = Path(__file__).resolve().parents[1]

#: Runs one furutagen command in a fresh interpreter and prints whether sympy got imported.
RUNNER = """
import sys
from furutagen.cli import main
try:
    main(sys.argv[1:], standalone_mode=False)
finally:
    print("SYMPY_IMPORTED=%s" % ("sympy" in sys.modules), flush=True)
"""


def run_cli(args, cache):
    env = dict(os.environ, FURUTAGEN_CACHE=str(cache), PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-c", RUNNER, *args], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("furutagen-cache")


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
@pytest.mark.parametrize("engine", ["c", "idas", "scipy"])
def test_second_simulate_imports_no_sympy(engine, tmp_path):
    cold = tmp_path / "cache"          # its own, empty cache: the first run really is cold
    args = ["simulate", "--engine", engine, "--no-plots", "--out", str(tmp_path / "a")]
    first = run_cli(args, cold)
    second = run_cli([*args[:-1], str(tmp_path / "b")], cold)
    assert "SYMPY_IMPORTED=False" in second.stdout, second.stderr
    assert "deriving" not in second.stderr
    # the same trajectory to the bit, cold or warm
    assert (tmp_path / "a" / "trajectory.csv").read_text() == (tmp_path / "b" / "trajectory.csv").read_text()
    assert "deriving the paper model" in first.stderr and "(cached for next time)" in first.stderr


def test_phase_is_the_same_cold_or_warm(tmp_path):
    cold = tmp_path / "cache"
    args = ["phase", "--preset", "qube2", "--trajectories", "60", "--out"]
    run_cli([*args, str(tmp_path / "a")], cold)
    run_cli([*args, str(tmp_path / "b")], cold)
    assert (tmp_path / "a" / "phase.json").read_bytes() == (tmp_path / "b" / "phase.json").read_bytes()


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_warm_simulate_with_figures_imports_no_sympy(cache, tmp_path):
    run_cli(["simulate", "--engine", "c", "--no-plots", "--out", str(tmp_path / "a")], cache)
    proc = run_cli(["simulate", "--engine", "c", "--out", str(tmp_path / "b")], cache)
    assert "SYMPY_IMPORTED=False" in proc.stdout
    assert (tmp_path / "b" / "poses.png").stat().st_size > 1000


def test_no_plots_does_not_import_matplotlib(cache, tmp_path):
    code = ("import sys; from furutagen.cli import main\n"
            "main(['simulate', '--no-plots', '--quiet', '--out', sys.argv[1]], standalone_mode=False)\n"
            "print('MPL=%s' % ('matplotlib' in sys.modules))")
    env = dict(os.environ, FURUTAGEN_CACHE=str(cache), PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "o")], capture_output=True,
                          text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "MPL=False" in proc.stdout


# ----------------------------------------------------------------------------- in process

@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FURUTAGEN_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _built(monkeypatch):
    """Count the derivations modelcache performs."""
    calls = []
    real = modelcache._build_functions
    monkeypatch.setattr(modelcache, "_build_functions", lambda *a: calls.append(a) or real(*a))
    return calls


def test_cached_model_equals_derived_model(fresh_cache, rng):
    from furutagen.model import casadi_model
    from furutagen.model.plant import make_plant

    for model, actuator, preset in (("paper", "torque", "paper"), ("rigid", "dcmotor", "qube2")):
        plant = make_plant(model, preset=preset)
        derived = casadi_model.build(plant)
        modelcache.casadi_model(plant)                       # builds and saves
        cached = modelcache.casadi_model(make_plant(model, preset=preset))   # loads
        assert cached.loaded_from_cache
        p = plant.params.replace(b0=0.01, fc1=0.002, u_max=1.5).vector()
        for _ in range(20):
            x, u = rng.normal(size=4) * 2, float(rng.normal())
            for name in ("fd", "mass", "coriolis", "gravity", "energy", "actuator"):
                fa, fb = getattr(derived, name), getattr(cached, name)
                args = [x, u, p] if fa.n_in() == 3 else [x, p]
                for a, b in zip(fa.call(args), fb.call(args)):
                    assert np.array_equal(np.array(a), np.array(b))


def test_changed_key_inputs_rebuild(fresh_cache, monkeypatch):
    from furutagen.model.plant import make_plant

    calls = _built(monkeypatch)
    modelcache.casadi_model(make_plant("paper"))
    modelcache.casadi_model(make_plant("paper"))
    assert len(calls) == 1
    key = modelcache.model_key()
    monkeypatch.setattr(modelcache, "_versions", lambda: {"furutagen": "0.0.0-other", "casadi": "x",
                                                          "sympy": "y"})
    assert modelcache.model_key() != key
    modelcache.casadi_model(make_plant("paper"))
    assert len(calls) == 2
    monkeypatch.setattr(modelcache, "_source_bytes", lambda names, root=None: b"changed source")
    modelcache.casadi_model(make_plant("paper"))
    assert len(calls) == 3


def test_corrupted_cache_file_is_rebuilt(fresh_cache, monkeypatch):
    from furutagen.model.plant import make_plant

    calls = _built(monkeypatch)
    first = modelcache.casadi_model(make_plant("paper"))
    path = modelcache.model_path("paper", "torque")
    for garbage in (b"", b"not a casadi file", path.read_bytes()[: len(path.read_bytes()) // 2]):
        path.write_bytes(garbage)
        again = modelcache.casadi_model(make_plant("paper"))
        assert not again.loaded_from_cache
        x, p = np.array([0.1, 0.2, 0.3, 0.4]), PRESETS["paper"].vector()
        assert np.array_equal(np.array(first.fd(x, 0.1, p)), np.array(again.fd(x, 0.1, p)))
    assert len(calls) == 4
    assert modelcache.casadi_model(make_plant("paper")).loaded_from_cache


def _write_many(args):
    cache, n = args
    os.environ["FURUTAGEN_CACHE"] = cache
    from furutagen.model import modelcache as mc
    from furutagen.model.plant import make_plant

    plant = make_plant("paper")
    fns = mc._build_functions(plant)
    for _ in range(n):
        mc.save_functions(mc.model_path("paper", "torque"), fns)
    return True


def test_concurrent_writers_leave_a_valid_file(fresh_cache):
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(3) as pool:
        assert all(pool.map(_write_many, [(str(fresh_cache), 15)] * 3))
    path = modelcache.model_path("paper", "torque")
    assert modelcache.load_functions(path) is not None
    assert [f.name for f in path.parent.iterdir() if f.name.startswith(".tmp")] == []


def test_lazy_plant_derives_only_when_asked(fresh_cache):
    from furutagen.model.plant import make_plant

    plant = make_plant("paper")
    assert not plant.dynamics_derived
    assert plant.model == "paper" and plant.dynamics.n == 2
    assert np.array_equal(plant.damping_matrix, np.zeros((2, 2)))
    assert not plant.dynamics_derived
    M = plant.dynamics.M                                      # derives now
    assert plant.dynamics_derived and M.shape == (2, 2)


def test_scipy_engine_on_cached_model_matches_lambdify(fresh_cache):
    from furutagen.model.plant import make_plant
    from furutagen.sim.simulation import simulate

    modelcache.casadi_model(make_plant("rigid"))              # warm the cache
    warm = make_plant("rigid", PRESETS["paper"].replace(b0=0.01, fc0=0.003))
    cold = make_plant("rigid", PRESETS["paper"].replace(b0=0.01, fc0=0.003))
    cold.dynamics.M                                           # derived: lambdify backend
    a = simulate(warm, engine="scipy", x0=(0.1, 2.0, 0.3, -1.0), t_final=1.0, points=11)
    b = simulate(cold, engine="scipy", x0=(0.1, 2.0, 0.3, -1.0), t_final=1.0, points=11)
    assert not warm.dynamics_derived
    assert np.max(np.abs(a.x - b.x)) < 1e-9


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_a_recorded_library_is_bound_without_generating(fresh_cache, monkeypatch):
    """After one cold load, a new process's load binds the recorded library: no generate()."""
    from furutagen import codegen
    from furutagen.codegen import engine

    engine.load.cache_clear()
    lib = engine.load("paper", "torque")
    assert modelcache.recorded_c_library("paper", "torque") is not None
    engine.load.cache_clear()
    monkeypatch.setattr(codegen, "generate", lambda *a, **k: pytest.fail("regenerated a recorded library"))
    warm = engine.load("paper", "torque")
    for name in ("furuta_simulate", "furuta_fd", "furuta_energy_rows", "furuta_actuator"):
        assert getattr(lib, name).argtypes == getattr(warm, name).argtypes, name
    # a record pointing nowhere is rebuilt, not a crash
    modelcache.record_c_library("paper", "torque", fresh_cache / "nowhere.so")
    assert modelcache.recorded_c_library("paper", "torque") is None
    engine.load.cache_clear()
