"""basin's early exit (issue 27): runs stopped once caught or fallen keep the full-horizon labels."""
import functools
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.control.controllers import make_controller
from furutagen.sim.closed_loop import CAPTURE_ANGLE, CAPTURE_RATE, wrap
from furutagen.model.plant import preset_plant
from furutagen.scale.basin import basin, decision_rules, mirror_cells, odd_closed_loop


def qube(**changes):
    p = preset_plant("qube2")
    return p.with_params(p.params.replace(**changes)) if changes else p


@functools.lru_cache(maxsize=None)
def full_horizon_lqr_map():
    """(plant, controller, the 24 x 20 LQR map with every run to 5 s), shared by two tests."""
    plant = qube()
    ctrl = make_controller(plant, "lqr", 0.002)
    return plant, ctrl, basin(plant, ctrl, grid=(24, 20), t_final=5.0, early_exit=False)


@pytest.mark.parametrize("kind, changes, grid", [("lqr", {}, (24, 20)), ("swingup", {"u_max": 5.0}, (12, 10))])
# (the lqr case's map is full_horizon_lqr_map's)
def test_early_exit_labels_equal_the_full_horizon(kind, changes, grid):
    if kind == "lqr":
        plant, ctrl, full = full_horizon_lqr_map()
    else:
        plant = qube(**changes)
        ctrl = make_controller(plant, kind, 0.002)
        full = basin(plant, ctrl, grid=grid, t_final=5.0, early_exit=False)
    fast = basin(plant, ctrl, grid=grid, t_final=5.0)
    assert np.all(full.decision == 0) and full.rules is None
    differ = fast.captured != full.captured
    # the bound: at most 0.1 % of the cells may differ, and those are listed as uncertain
    assert differ.sum() <= 1e-3 * differ.size
    assert np.all(fast.uncertain[differ])
    # the rules decide most runs early (not a speed-up in name only) ...
    assert np.sum(fast.decision == 1) > 0
    if kind == "lqr":
        assert np.sum(fast.decision == 2) > 0 and np.sum(fast.decision == 3) > 0
    else:   # the swing-up saturates by design while it pumps: no saturated rule
        assert fast.rules["saturated_hold"] == 0 and not np.any(fast.decision == 3)
    assert np.mean(fast.t_stop) < 0.6 * 5.0
    # ... and the runs they do not decide are the same computation, bit for bit
    end = (fast.decision == 0) & ~fast.mirrored
    assert np.array_equal(fast.final[end], full.final[end])
    # the LQR on the true state is odd: one cell of each mirror pair is run, the other is its
    # negation (the swing-up's kick picks a side: every cell is run)
    mirror = mirror_cells(fast.theta1, fast.dtheta1).ravel()
    if kind == "lqr":
        assert fast.mirrored.sum() == np.sum(np.arange(mirror.size) > mirror) > 0.4 * differ.size
        m = fast.mirrored.ravel()
        assert np.array_equal(fast.final.reshape(-1, 4)[m], -fast.final.reshape(-1, 4)[mirror[m]])
        assert np.array_equal(fast.captured.ravel()[m], fast.captured.ravel()[mirror[m]])
    else:
        assert not fast.mirrored.any()
    # an early "caught" is a captured run, an early "fallen" or "saturated" is not
    assert np.all(full.captured[fast.decision == 1]) and not np.any(full.captured[fast.decision >= 2])


def test_from_the_far_ellipsoid_every_run_is_captured_in_the_promised_time():
    """The caught rule's premise: from V = far_level the closed loop reaches the capture box
    within the samples the decay rate promises (seeded points on the ellipsoid's surface)."""
    from furutagen.codegen.engine import load
    from furutagen.sim.closed_loop import Encoders
    from furutagen.scale.closed_loop import controller_task, run_basin_chunk

    plant = qube()
    ctrl = make_controller(plant, "lqr", 0.002)
    rules = decision_rules(plant, ctrl)
    P = np.array(rules["P"])
    assert 0 < rules["caught_level"] < rules["far_level"] and 0 < rules["decay"] < 1
    rng = np.random.default_rng(27)
    d = rng.normal(size=(40, 4))
    e = d * np.sqrt(rules["far_level"] / np.einsum("ij,jk,ik->i", d, P, d))[:, None]   # V(e) = far_level
    need = math.ceil(math.log(rules["caught_level"] / rules["far_level"]) / math.log(rules["decay"]))
    t_final = (need + 1) * ctrl.dt
    load(plant.model, plant.actuator)
    task = {"model": plant.model, "actuator": plant.actuator, "controller": controller_task(ctrl, Encoders()),
            "t_final": t_final, "method": "rk4", "rtol": 1e-6, "atol": 1e-8, "step": 1e-3,
            "max_steps": 500_000, "P": plant.params.vector(), "rules": None, "X0": e}
    out = run_basin_chunk(task)
    assert np.all(out["rc"] == 0) and np.all(out["decision"] == 0)
    x = out["final"]
    assert np.all(np.abs(wrap(x[:, 1])) < CAPTURE_ANGLE) and np.all(np.abs(x[:, 3]) < CAPTURE_RATE)
    V = np.einsum("ij,jk,ik->i", np.column_stack([wrap(x[:, 0]), wrap(x[:, 1]), x[:, 2], x[:, 3]]), P,
                  np.column_stack([wrap(x[:, 0]), wrap(x[:, 1]), x[:, 2], x[:, 3]]))
    assert np.all(V < rules["caught_level"])


def test_captured_runs_are_never_saturated_for_as_long_as_the_saturated_rule_waits():
    """The saturated rule's premise, with a margin: on a seeded sample of the LQR map's cells, every
    run the full horizon captures has its input at +-u_max for at most half of SATURATED_HOLD at a
    stretch (a saturated catch), and the map's other runs do sit saturated that long."""
    from furutagen.codegen.engine import run_closed_loop
    from furutagen.scale.basin import SATURATED_HOLD
    from furutagen.sim.closed_loop import Encoders

    plant, ctrl, full = full_horizon_lqr_map()
    rng = np.random.default_rng(3)
    cells = np.argwhere(full.captured)
    cells = np.concatenate([cells, np.argwhere(~full.captured)[rng.choice(np.sum(~full.captured), 40, replace=False)]])

    def longest_saturation(i, j):
        x0 = [0.0, full.theta1[i], 0.0, full.dtheta1[j]]
        _, U, *_ = run_closed_loop(plant, ctrl, Encoders(), x0, 5.0, "rk4", 1e-6, 1e-8, 500_000, 1e-3)
        sat = np.concatenate([[0], (np.abs(U[:-1]) >= plant.params.u_max).astype(np.int8), [0]])
        edges = np.diff(sat)
        return float(np.max(np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0], initial=0)) * ctrl.dt

    streaks = np.array([longest_saturation(i, j) for i, j in cells])
    captured = full.captured[cells[:, 0], cells[:, 1]]
    assert captured.sum() > 20 and np.all(streaks[captured] <= 0.5 * SATURATED_HOLD)
    assert np.sum(streaks[~captured] >= SATURATED_HOLD) > 10


def test_no_fallen_rule_without_an_input_limit():
    plant = preset_plant("paper")     # a torque source without u_max: nothing limits the arm's speed
    rules = decision_rules(plant, make_controller(plant, "lqr", 0.002))
    assert rules["spin_rate"] == 0.0 and rules["saturated_hold"] == 0.0 and rules["caught_level"] > 0


def test_basin_cli_reports_the_rule_and_full_horizon_flag(tmp_path):
    runner = CliRunner()
    args = ["basin", "--preset", "qube2", "--grid", "9", "--t-final", "3", "--no-plots", "--quiet"]
    r = runner.invoke(main, [*args, "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    fast = json.loads((tmp_path / "a" / "basin.json").read_text())
    ee = fast["early_exit"]
    assert ee["caught_early"] + ee["fallen_early"] + ee["saturated_early"] + ee["ran_to_t_final"] == 81
    assert ee["mirrored"] == 40 and "odd" in ee["mirror_rule"]
    assert isinstance(fast["uncertain"], list) and "caught" in ee["rule"]
    r = runner.invoke(main, [*args, "--full-horizon", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    full = json.loads((tmp_path / "b" / "basin.json").read_text())
    assert full["early_exit"] is None and full["uncertain"] == []
    assert full["captured"] == fast["captured"]


def test_the_basin_rk4_sample_is_furuta_closed_loop_bit_for_bit():
    """The basin's runs integrate their samples as furuta_closed_loop does: the same bits, also
    with a short last sample (t_final off the dt grid)."""
    from furutagen.codegen.engine import load
    from furutagen.sim.closed_loop import Encoders
    from furutagen.scale.closed_loop import controller_task, run_basin_chunk, run_closed_loop_chunk

    plant = qube()
    ctrl = make_controller(plant, "lqr", 0.002)
    load(plant.model, plant.actuator)
    rng = np.random.default_rng(11)
    X0 = np.column_stack([rng.uniform(-1, 1, 30), rng.uniform(-np.pi, np.pi, 30), rng.normal(size=30),
                          rng.uniform(-20, 20, 30)])
    for t_final in (0.6, 0.4567):
        task = {"model": plant.model, "actuator": plant.actuator, "controller": controller_task(ctrl, Encoders()),
                "t_final": t_final, "method": "rk4", "rtol": 1e-6, "atol": 1e-8, "step": 7e-4,
                "max_steps": 500_000, "P": np.array([plant.params.vector()]), "rules": None, "X0": X0}
        basin_runs, loop_runs = run_basin_chunk(task), run_closed_loop_chunk(task)
        assert np.all(basin_runs["rc"] == 0) and np.all(loop_runs["rc"] == 0)
        assert np.array_equal(basin_runs["final"], loop_runs["final"])


def test_mirror_cells_only_on_a_grid_symmetric_about_the_origin():
    n, m = 8, 5
    th = -math.pi + 2 * math.pi * np.arange(n) / n
    v = np.linspace(-3.0, 3.0, m)
    mirror = mirror_cells(th, v)
    i, j = np.divmod(mirror, m)
    # an involution onto (-theta1 modulo a turn, -dtheta1)
    assert np.array_equal(mirror.ravel()[mirror.ravel()], np.arange(n * m))
    gap = np.mod(th[i] + th[:, None] + math.pi, 2 * math.pi) - math.pi
    assert np.allclose(gap, 0, atol=1e-12) and np.allclose(v[j], -v[None, :])
    assert mirror_cells(th, np.linspace(-3.0, 4.0, m)) is None          # speeds off centre
    assert mirror_cells(np.linspace(-1.0, 1.0, n), v) is None           # part of a turn
    assert mirror_cells(th + 0.1, v) is None                            # a turn not centred on 0


def test_odd_closed_loop_checks_the_plant_and_the_controller(monkeypatch):
    plant = qube()
    assert odd_closed_loop(plant, make_controller(plant, "lqr", 0.002))
    assert not odd_closed_loop(plant, make_controller(plant, "swingup", 0.002))
    # a right-hand side with a one-sided term is caught by the seeded check
    import furutagen.codegen.engine as engine

    real = engine.load(plant.model, plant.actuator)

    class OneSided:
        def furuta_fd(self, x, u, p, dx):
            real.furuta_fd(x, u, p, dx)
            dx[3] = dx[3] + 1e-3        # e.g. a constant torque on the pendulum

        def __getattr__(self, name):
            return getattr(real, name)

    monkeypatch.setattr(engine, "load", lambda model, actuator: OneSided())
    assert not odd_closed_loop(plant, make_controller(plant, "lqr", 0.002))
