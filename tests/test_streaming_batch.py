"""Batches that stream: keep="full"|"final"|"every:N", chunked runs, energy from the C library."""
import tracemalloc

import numpy as np
import pytest
from click.testing import CliRunner

import furutagen
from furutagen.cli import main
from furutagen.core.errors import InputError
from furutagen.model.params import PRESETS

pytestmark = [pytest.mark.needs_cc, pytest.mark.needs_sundials]
P = PRESETS["paper"]
X0S = np.column_stack([np.zeros(10), np.linspace(0.2, 6.0, 10), np.linspace(-1, 1, 10), np.zeros(10)])


@pytest.mark.parametrize("method", ["dopri", "rk4"])
def test_final_is_the_last_row_of_full(method):
    full = furutagen.simulate_batch(X0S, P, method=method, t_final=1.0, points=101, keep="full")
    final = furutagen.simulate_batch(X0S, P, method=method, t_final=1.0, points=101, keep="final",
                                     chunk_runs=3)
    assert final.x.shape == (10, 1, 4) and final.energy.shape == (10, 1)
    assert np.array_equal(final.x[:, 0], full.x[:, -1])
    assert np.array_equal(final.energy[:, 0], full.energy[:, -1])
    assert np.array_equal(final.t, full.t[-1:]) and np.array_equal(final.stats, full.stats)


def test_every_n_keeps_every_nth_sample():
    full = furutagen.simulate_batch(X0S[:4], P, t_final=1.0, points=101)
    every = furutagen.simulate_batch(X0S[:4], P, t_final=1.0, points=101, keep="every:10")
    assert every.x.shape == (4, 11, 4)
    assert np.array_equal(every.x, full.x[:, ::10]) and np.array_equal(every.t, full.t[::10])
    assert np.array_equal(every.u, full.u[::10]) and np.array_equal(every.energy, full.energy[:, ::10])


def test_energy_comes_from_the_c_library_and_matches_casadi():
    r = furutagen.simulate_batch(X0S[:3], P, t_final=0.5, points=11)
    from furutagen.model.plant import preset_plant

    cm = preset_plant("paper").casadi
    for i in range(3):
        expected = np.array(cm.energy.map(11)(r.x[i].T, P.vector())).ravel()
        assert np.allclose(r.energy[i], expected, rtol=0, atol=1e-12)


def test_jobs_and_chunks_do_not_change_results():
    one = furutagen.simulate_batch(X0S, P, t_final=1.0, points=51, keep="final", jobs=1, chunk_runs=4)
    two = furutagen.simulate_batch(X0S, P, t_final=1.0, points=51, keep="final", jobs=2, chunk_runs=7)
    assert np.array_equal(one.x, two.x) and np.array_equal(one.energy, two.energy)
    assert np.array_equal(one.stats, two.stats)


def test_memory_of_keep_final_is_bounded_by_the_chunk():
    """2000 runs on 2001 points: full would hold 2000 x 2001 x 5 doubles (160 MB)."""
    from furutagen.sim.batch import CHUNK_BYTES

    x0 = np.column_stack([np.zeros(2000), np.linspace(0.1, 6.2, 2000), np.zeros(2000), np.zeros(2000)])
    furutagen.simulate_batch(x0[:2], P, t_final=0.2, points=2001, keep="final")   # warm (build, load)
    peaks = {}
    for chunk in (64, None):
        tracemalloc.start()
        r = furutagen.simulate_batch(x0, P, t_final=0.2, points=2001, keep="final", jobs=2, chunk_runs=chunk)
        peaks[chunk] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert r.x.shape == (2000, 1, 4)
    chunk_bytes = 64 * 2001 * 4 * 8
    assert peaks[64] < chunk_bytes + 4 * 2**20, peaks      # one chunk buffer, the result, the index
    assert peaks[None] < CHUNK_BYTES + 4 * 2**20, peaks


@pytest.mark.parametrize("keep", ["last", "every:0", "every:x", "every:", 3])
def test_bad_keep_is_refused(keep):
    with pytest.raises(InputError, match="keep"):
        furutagen.simulate_batch(X0S[:2], P, t_final=0.1, points=11, keep=keep)


def test_sweep_keep_final(tmp_path):
    out = tmp_path / "runs.npz"
    r = CliRunner().invoke(main, ["sweep", "--grid", "theta1=0.5:2.5:3", "--t-final", "1", "--points", "21",
                                  "--keep", "final", "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    d = np.load(out)
    assert d["x"].shape == (3, 1, 4) and d["t"].tolist() == [1.0] and str(d["keep"]) == "final"
    full = tmp_path / "full.npz"
    CliRunner().invoke(main, ["sweep", "--grid", "theta1=0.5:2.5:3", "--t-final", "1", "--points", "21",
                              "--out", str(full), "--quiet"])
    assert np.array_equal(np.load(full)["x"][:, -1:], d["x"])
