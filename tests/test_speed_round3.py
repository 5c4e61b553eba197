"""Issue 27's speed-ups keep their outputs: batches bit for bit, fits within their standard
errors, and the fixed-layout figures keep every label on the canvas."""
import math

import numpy as np
import pytest

from furutagen.sim.batch import simulate_batch


@pytest.mark.parametrize("method", ["dopri", "rk4"])
@pytest.mark.parametrize("u", [None, "sine:0.3:1.7"])
def test_keep_final_is_the_last_row_of_the_full_grid_bit_for_bit(method, u):
    rng = np.random.default_rng(27)
    x0 = np.column_stack([rng.uniform(-1, 1, 60), rng.uniform(0, 6.3, 60), rng.normal(0, 2, 60),
                          rng.normal(0, 3, 60)])
    final = simulate_batch(x0, method=method, u=u, keep="final", t_final=2.0, points=501)
    full = simulate_batch(x0, method=method, u=u, keep="full", t_final=2.0, points=501)
    assert final.t.tolist() == [2.0] and final.x.shape == (60, 1, 4)
    assert np.array_equal(final.x[:, 0], full.x[:, -1])
    assert np.array_equal(final.energy[:, 0], full.energy[:, -1])
    assert np.array_equal(final.stats, full.stats)       # the same steps, not just the same end


def test_simulate_figures_have_fixed_layouts_with_everything_on_the_canvas():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from furutagen.model.plant import preset_plant
    from furutagen.output import plots
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("qube2"), controller="swingup", t_final=2.0, engine="c")
    figs = {"state": plots.state(r.t, r.x[:, 2], "dtheta0", "run"),
            "input": plots.motor_input(r.t, r.u, r.tau),
            "torque": plots.torque(r.t, r.tau),
            "control": plots.closed_loop(r.t, r.u, r.mode, r.x[:, 3], 0.0, 10.0, "V"),
            "poses": plots.poses([0.0, 1.0, 2.0], r.x[[0, 500, -1]], 0.085, 0.129)}
    for name, fig in figs.items():
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        # the box of everything drawn (what a tight crop would keep), in inches, lies on the canvas
        drawn = fig.get_tightbbox(canvas.get_renderer())
        w, h = fig.get_size_inches()
        assert drawn.x0 >= -0.01 and drawn.y0 >= -0.01 and drawn.x1 <= w + 0.01 and drawn.y1 <= h + 0.01, \
            (name, drawn, (w, h))
        png = plots.png(fig, tight=False)        # rendered once, at the figure's own size
        w, h = (int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big"))
        assert (w, h) == tuple(round(v * plots.DPI) for v in fig.get_size_inches())


def test_identify_gauss_newton_and_ipopt_agree_within_standard_errors():
    """The compiled Gauss-Newton (the default) and the interpreted IPOPT path solve the same
    problem: the same estimates to far below their standard errors, the same covariance."""
    from furutagen.identify.excite import signal
    from furutagen.identify.fit import identify
    from furutagen.identify.log import Log
    from furutagen.identify.shooting import compiler
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import simulate
    from furutagen.sim.torque import held

    if compiler() is None:
        pytest.skip("no C compiler: identify uses IPOPT only")
    base = preset_plant("qube2")
    true = base.with_params(base.params.replace(I1=base.params.I1 * 1.2, b1=2e-4))
    t, u = signal("multisine", 2.0, 2.0, 500.0)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-11, atol=1e-11)
    q = 2 * math.pi / 2048
    log = Log("synthetic", r.t, np.round(r.x[:, :2] / q) * q, u)
    fast = identify(base, log, ["I1", "b1"], encoder_counts=2048)
    slow = identify(base, log, ["I1", "b1"], encoder_counts=2048, solver="ipopt", jit=False)
    assert fast.converged and slow.converged and (fast.solver, slow.solver) == ("Gauss-Newton", "IPOPT")
    for name in fast.free:
        assert abs(fast.estimates[name] - slow.estimates[name]) < 1e-3 * slow.std_errors[name]
        assert fast.std_errors[name] == pytest.approx(slow.std_errors[name], rel=1e-6)
        assert abs(fast.estimates[name] - getattr(true.params, name)) < 4 * fast.std_errors[name]


def test_only_the_command_line_process_sets_its_blas_threads_and_freezes_at_exit(monkeypatch):
    """`Group.__call__` (the console script) runs OpenBLAS on one thread unless the user set it,
    and skips the interpreter's last garbage collection by freezing every object at exit;
    click's test runner calls `main` and must not freeze this test process (its cycles would
    never be collected again)."""
    import gc
    import subprocess
    import sys

    from click.testing import CliRunner

    from furutagen.cli import main

    assert CliRunner().invoke(main, ["--version"]).exit_code == 0
    assert gc.get_freeze_count() == 0
    code = ("import atexit, gc, os, sys; from furutagen.cli import main\n"
            "atexit.register(lambda: print('frozen', gc.get_freeze_count() > 0, os.environ['OPENBLAS_NUM_THREADS']))\n"
            "main(['--version'])")
    # registered before main's handler, so it runs after it (atexit is last in, first out)
    for preset, seen in ((None, "1"), ("2", "2")):
        if preset is None:
            monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
        else:
            monkeypatch.setenv("OPENBLAS_NUM_THREADS", preset)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert "furutagen" in out and out.strip().endswith(f"frozen True {seen}")
