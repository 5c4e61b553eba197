"""Control of a rotary chain (issue 40, items 4 and 5): the double's LQR at its equilibria, the
closed loop on the Python engines, the trajopt + TVLQR swing-up and the Gymnasium tasks."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.control.controllers import make_controller
from furutagen.control.lqr import design_lqr
from furutagen.core.errors import InputError
from furutagen.model.plant import preset_plant
from furutagen.sim.closed_loop import CAPTURE_ANGLE, link_angles
from furutagen.sim.simulation import simulate
from conftest import one_error

DT = 0.002


@pytest.fixture(scope="module")
def double():
    return preset_plant("double")


@pytest.fixture
def runner():
    return CliRunner()


def one_error_line(result, *words):
    """Exit 2 with exactly one ``Error:`` line containing ``words``, and no traceback."""
    return one_error(result, 2, *words)


def relative(absolute):
    """Joint angles (theta1 .. thetan) of links at the absolute angles ``absolute`` (rad)."""
    absolute = np.asarray(absolute, dtype=float)
    return np.diff(np.concatenate([[0.0], absolute]))


# ----------------------------------------------------------------------------- LQR


def test_the_double_lqr_is_sized_from_the_plant_and_stabilizes_its_linearization(double):
    design = design_lqr(double)
    assert design.K.shape == (double.nx,) and design.Q.shape == (double.nx, double.nx)
    assert design.upright and np.all(design.x_eq == 0)
    # the closed-loop eigenvalues are those of A - B K, recomputed here from the design's matrices
    own = np.sort_complex(np.linalg.eigvals(design.A - design.B @ design.K[None, :]))
    assert np.allclose(np.sort_complex(design.closed_loop), own, atol=1e-9)
    assert np.all(own.real < 0)
    # the open loop has an unstable pole per link at the all-up point (two for the double)
    assert int(np.sum(np.linalg.eigvals(design.A).real > 1e-6)) == double.n_links
    # LQR's guaranteed margins at the input: gain down to 1/2 and 60 degrees
    m = design.margins
    assert m["gain_margin_low"] < 0.5 and m["gain_margin_high"] is None and m["phase_margin_deg"] > 60


@pytest.mark.parametrize("absolute", [(0.05, 0.05), (0.05, -0.05), (-0.05, 0.05)])
def test_the_double_lqr_holds_from_a_005_rad_perturbation_of_every_link(double, absolute):
    """Each link 0.05 rad from up (absolute), the arm 0.05 rad off: back within 2 deg and at rest."""
    x0 = (0.05, *relative(absolute), 0.0, 0.0, 0.0)
    ctrl = make_controller(double, "lqr", DT)
    r = simulate(double, x0=x0, controller=ctrl, t_final=4.0, engine="cvodes")
    final = r.x[-1]
    assert np.all(np.abs(link_angles(final)) < CAPTURE_ANGLE / 20), np.degrees(link_angles(final))
    assert np.all(np.abs(final[double.nq:]) < 0.01)
    assert r.controller["captured_at_end"] and r.controller["settled_time"] < 3.0
    assert len(r.controller["final_link_angles_deg"]) == double.n_links


def test_the_chain_closed_loop_agrees_across_the_python_engines(double):
    x0 = (0.0, 0.05, -0.05, 0.0, 0.0, 0.0)
    ctrl = make_controller(double, "lqr", DT)
    runs = {e: simulate(double, x0=x0, controller=ctrl, t_final=1.0, engine=e, rtol=1e-10, atol=1e-10)
            for e in ("idas", "cvodes")}
    assert np.max(np.abs(runs["idas"].x - runs["cvodes"].x)) < 1e-6
    # each row's input is the law applied to that row's state (zero-order hold at the samples)
    r = runs["cvodes"]
    for k in (0, 100, 400):
        e = r.x[k] - ctrl.x_eq
        e[:double.nq] = (e[:double.nq] + math.pi) % (2 * math.pi) - math.pi
        assert r.u[k] == pytest.approx(-ctrl.K @ e, rel=1e-12, abs=1e-14)


def test_the_chain_closed_loop_figure_shows_the_chains_energy_and_every_joint(double):
    """control.png's energy panel is the chain's T + U (it was link 1's formula fed the arm's rate)
    and its angle panel draws every joint."""
    from furutagen.output.sim_files import figure_jobs

    ctrl = make_controller(double, "lqr", DT)
    r = simulate(double, x0=(0.0, 0.05, -0.05, 0.0, 0.0, 0.0), controller=ctrl, t_final=0.2, engine="cvodes")
    job = next(j for j in figure_jobs(r, []) if j.name == "control.png")
    np.testing.assert_array_equal(job.args[3], r.energy)
    assert len(job.kwargs["links"]) == double.n_links and "chain energy" in job.kwargs["energy_label"]
    for k, angle in enumerate(job.kwargs["links"], start=1):
        np.testing.assert_array_equal(angle, r.x[:, k])


def test_lqr_at_another_equilibrium_of_the_chain(double):
    """--at down,down: x_eq = (0, pi, 0, ...): the gain holds the hanging chain from a tilt."""
    design = design_lqr(double, dt=DT, at=("down", "down"))
    assert design.links == ("down", "down")
    assert np.allclose(design.x_eq, [0, math.pi, 0, 0, 0, 0])
    assert np.all(np.abs(design.closed_loop) < 1)
    ctrl = make_controller(double, "lqr", DT, at=("down", "down"))
    x0 = (0.0, math.pi + 0.1, -0.1, 0.0, 0.0, 0.0)
    r = simulate(double, x0=x0, controller=ctrl, t_final=4.0, engine="cvodes")
    assert np.max(np.abs(r.x[-1] - [r.x[-1][0], math.pi, 0, 0, 0, 0])) < 1e-3
    with pytest.raises(InputError, match="--at expects 2"):
        design_lqr(double, at=("up",))


def test_control_lqr_cli_for_the_double(runner, tmp_path, double):
    out = tmp_path / "lqr.json"
    r = runner.invoke(main, ["control", "lqr", "--preset", "double", "--format", "json", "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert len(data["K"]) == 6 and len(data["Q"]) == 6 and data["state"] == list(double.state_names)
    assert data["x_eq"] == [0.0] * 6 and data["equilibrium_links"] == ["up", "up"]
    assert all(z["re"] < 0 for z in data["closed_loop_eigenvalues"])
    assert np.allclose(data["K"], design_lqr(double).K, rtol=1e-12)
    text = runner.invoke(main, ["control", "lqr", "--preset", "double", "--at", "up,down", "--dt", "0.002"])
    assert text.exit_code == 0, text.output
    assert "links up, down" in text.output and "u = -K (x - x_eq)" in text.output
    one_error_line(runner.invoke(main, ["control", "lqr", "--preset", "double", "--q", "1,2,3,4"]),
                   "--q", "6 comma-separated")
    one_error_line(runner.invoke(main, ["control", "lqr", "--preset", "double", "--at", "up,sideways"]), "--at")


def test_simulate_cli_closes_the_loop_on_the_double(runner, tmp_path):
    out = tmp_path / "s"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "lqr", "--x0",
                             "0.05,0.05,0,0,0,0", "--t-final", "3", "--engine", "cvodes", "--no-plots",
                             "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"]["kind"] == "lqr" and len(summary["controller"]["K"]) == 6
    assert summary["controller"]["captured_at_end"]
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith("t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u,tau,energy")
    # no --x0: link 1 tilted 0.1 rad, the rest at rest
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "lqr", "--t-final", "1",
                             "--engine", "cvodes", "--no-plots", "--out", str(tmp_path / "d")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "d" / "summary.json").read_text())["x0"] == [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]


def test_what_the_chain_controllers_still_refuse(runner, tmp_path):
    sim = ["simulate", "--preset", "double", "--no-plots", "--out", str(tmp_path / "s"), "--t-final", "1"]
    one_error_line(runner.invoke(main, [*sim, "--controller", "swingup"]), "--controller swingup",
                   "trajopt")
    one_error_line(runner.invoke(main, [*sim, "--controller", "lqr", "--encoder-counts", "2048"]),
                   "--encoder-counts")
    # the NMPC holds a chain (tests/test_chain_nmpc.py) within the input limit it needs
    one_error_line(runner.invoke(main, [*sim, "--controller", "nmpc"]), "finite input limit", "--u-max")
    trajopt = ["control", "trajopt", "--preset", "double", "--u-max", "2", "--out", str(tmp_path / "t")]
    one_error_line(runner.invoke(main, [*trajopt, "--min-time", "--starts", "pump,energy"]), "--starts line")
    one_error_line(runner.invoke(main, [*trajopt, "--t-final", "2", "--from", "0,pi,0,0"]), "--from", "6 numbers")
    assert not (tmp_path / "t").exists()


# ----------------------------------------------------------------------------- trajopt + TVLQR

#: A coarse transcription (30 knots, 4 RK4 sub-steps): the smallest that keeps the test to seconds;
#: the docs' defaults (60 knots, 10 sub-steps) are finer.
SWING = dict(u_max=1.6, t_final=2.0, knots=30, substeps=4)
LIMIT = 2.0


@pytest.fixture(scope="module")
def swing(double):
    from furutagen.control.trajopt import optimise

    plant = double.with_params(double.params.replace(u_max=LIMIT))
    u_max = SWING["u_max"]
    return plant, optimise(plant, u_max, t_final=SWING["t_final"], knots=SWING["knots"],
                           substeps=SWING["substeps"])


def test_the_double_swing_up_trajectory_meets_its_constraints(swing):
    plant, traj = swing
    assert traj.success and traj.x.shape == (SWING["knots"] + 1, plant.nx)
    assert np.allclose(traj.x[0], [0, math.pi, 0, 0, 0, 0])
    assert np.max(np.abs(traj.u)) <= SWING["u_max"] * (1 + 1e-6)
    end = traj.x[-1]
    assert np.all(np.abs(link_angles(end)) < 1e-8) and np.all(np.abs(end[plant.nq:]) < 1e-8)
    # the knots solve the plant's equations interval by interval (RK4 error of 4 sub-steps), but the
    # all-up point is so unstable that the whole open-loop replay leaves them: flagged, not hidden
    assert traj.replay_ok is False
    assert traj.extra["interval_replay_max_error"] < 0.1
    assert traj.replay_max_error > 10 * traj.extra["interval_replay_max_error"]
    back = type(traj).from_json(json.loads(json.dumps(traj.to_json())))
    assert np.array_equal(back.x, traj.x) and back.state_names == list(plant.state_names)


def test_trajopt_plus_tvlqr_swings_the_double_up_within_2_deg_by_its_horizon(swing):
    from furutagen.control.tvlqr import trajectory_controller

    plant, traj = swing
    ctrl = trajectory_controller(plant, traj, DT)
    assert ctrl.schedule.K.shape[1] == plant.nx
    r = simulate(plant, x0=traj.x[0], controller=ctrl, t_final=traj.t_final + 1.0, engine="cvodes")
    at_horizon = r.x[np.searchsorted(r.t, traj.t_final)]
    assert np.all(np.abs(link_angles(at_horizon)) < math.radians(2.0)), np.degrees(link_angles(at_horizon))
    assert r.controller["settled_time"] is not None and r.controller["settled_time"] <= traj.t_final
    assert np.max(np.abs(r.u)) <= LIMIT
    assert np.all(np.abs(link_angles(r.x[-1])) < math.radians(0.1))


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_the_tvlqr_in_generated_c_tracks_the_double_as_the_python_law_does(swing):
    """The gain schedule as C tables (furuta_tvlqr.c, sized by the schedule) inside the generated C
    closed loop (kind FURUTA_CTRL_EXTERNAL) against the Python law on Python's IDAS: measured 3.1e-9
    over the 3 s from hanging at 1e-12 tolerances (the integrators' errors), asserted 1e-8."""
    from furutagen.codegen.gain_schedule import CTrajectoryController, render_gain_schedule
    from furutagen.control.tvlqr import trajectory_controller
    from furutagen.sim.closed_loop import closed_loop

    plant, traj = swing
    py = trajectory_controller(plant, traj, DT)
    c = CTrajectoryController(trajectory_controller(plant, traj, DT))
    assert f"K[{py.schedule.samples}][6]" in render_gain_schedule(py.schedule)["furuta_tvlqr.c"]
    a = closed_loop(plant, py, traj.x[0], traj.t_final + 1.0, engine="idas", rtol=1e-12, atol=1e-12)
    b = closed_loop(plant, c, traj.x[0], traj.t_final + 1.0, engine="c", method="dopri", rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(a.x - b.x)) <= 1e-8 and np.max(np.abs(a.u - b.u)) <= 1e-8
    assert b.controller["settled_time"] is not None and b.controller["settled_time"] <= traj.t_final
    assert b.mode[-1] == "catch"


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_the_basin_of_the_double_tvlqr_in_generated_c(swing):
    """basin's chunks run the chain's TVLQR (its C tables) in the C loop: cells about the hanging
    start are held, and a cell equals the one-run C closed loop (the same law, integrator and step)."""
    from furutagen.codegen.gain_schedule import CTrajectoryController
    from furutagen.control.tvlqr import trajectory_controller
    from furutagen.scale.basin import basin_section
    from furutagen.sim.closed_loop import captured, closed_loop

    plant, traj = swing
    c = CTrajectoryController(trajectory_controller(plant, traj, DT))
    r = basin_section(plant, c, grid=3, ranges={"theta1": (math.pi - 0.1, math.pi + 0.1), "theta2": (-0.1, 0.1)},
                      t_final=traj.t_final + 1.0)
    assert r.captured.all() and r.rules is None
    x0 = [0.0, math.pi - 0.1, 0.1, 0.0, 0.0, 0.0]
    one = closed_loop(plant, c, x0, traj.t_final + 1.0, engine="c", method="rk4", step=1e-3)
    assert np.max(np.abs(one.x[-1] - r.final[0, 2])) <= 1e-12 and captured(one.x[-1])


def test_basin_says_when_its_section_misses_the_trajectorys_start(swing, runner, tmp_path):
    """The chain's default section is about all-up; a swing-up starts hanging: it mapped 0 % in
    silence (the new-user review). Now a warning names the start; a section about it says nothing."""
    plant, traj = swing
    f = tmp_path / "trajectory.json"
    f.write_text(json.dumps(traj.to_json()))
    base = ["basin", "--preset", "double", "--set", f"u_max={LIMIT}", "--controller", "trajectory",
            "--trajectory", str(f), "--grid", "2", "--t-final", "0.1", "--no-plots"]
    r = runner.invoke(main, [*base, "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert "warning: the trajectory starts at theta1 = 3.142" in r.output and "--span" in r.output
    r = runner.invoke(main, [*base, "--span", "theta1=3,3.3", "--span", "theta2=-0.1,0.1", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert "warning: the trajectory starts" not in r.output


def test_simulate_tracks_a_chain_trajectory_file(swing, runner, tmp_path):
    plant, traj = swing
    f = tmp_path / "trajectory.json"
    f.write_text(json.dumps(traj.to_json()))
    out = tmp_path / "s"
    base = ["--preset", "double", "--set", f"u_max={LIMIT}"]
    r = runner.invoke(main, ["simulate", *base, "--controller", "trajectory", "--trajectory", str(f),
                             "--t-final", "2.5", "--engine", "cvodes", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"]["kind"] == "trajectory" and summary["controller"]["captured_at_end"]
    # the same file on the single pendulum: one line naming the sizes
    one_error_line(runner.invoke(main, ["simulate", "--model", "rigid", "--controller", "trajectory",
                                        "--trajectory", str(f), "--no-plots", "--out", str(tmp_path / "x")]),
                   "6 states", "this plant 4")


def test_control_trajopt_cli_writes_a_chain_trajectory(swing, runner, tmp_path, monkeypatch):
    """The command's files and messages for a chain (the solve itself: the fixture's, tested above)."""
    from furutagen.control import trajopt

    plant, traj = swing
    seen = {}

    def solved(p, u_max, **kw):
        seen.update(kw, nx=p.nx, u_max=u_max)
        return traj

    monkeypatch.setattr(trajopt, "optimise", solved)
    out = tmp_path / "t"
    r = runner.invoke(main, ["control", "trajopt", "--preset", "double", "--set", f"u_max={LIMIT}", "--u-max",
                             str(SWING["u_max"]), "--t-final", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert seen["nx"] == 6 and list(seen["x0"]) == [0.0, math.pi, 0.0, 0.0, 0.0, 0.0]
    data = json.loads((out / "trajectory.json").read_text())
    assert data["state"] == list(plant.state_names) and len(data["x"][0]) == 6
    assert data["replay_ok"] is False and data["interval_replay_max_error"] < data["replay_max_error"]
    assert data["time_within_2deg"] <= traj.t_final
    assert (out / "trajectory.png").stat().st_size > 0 and (out / "input.csv").read_text().startswith("t,u\n")
    assert "instability multiplies it" in r.output and "--controller trajectory" in r.output
    # --c-tables: the TVLQR's schedule as C tables sized by the chain (6 states), compiled strictly
    r = runner.invoke(main, ["control", "trajopt", "--preset", "double", "--set", f"u_max={LIMIT}", "--u-max",
                             str(SWING["u_max"]), "--t-final", "2", "--c-tables", "--no-plots", "--out",
                             str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    c_text = (tmp_path / "c" / "furuta_tvlqr.c").read_text()
    assert "K_final[6]" in c_text and "theta2" in (tmp_path / "c" / "furuta_tvlqr.h").read_text()
    import subprocess

    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", "-o",
                    str(tmp_path / "c" / "t.o"), str(tmp_path / "c" / "furuta_tvlqr.c")], check=True)


# ----------------------------------------------------------------------------- Gymnasium


@pytest.mark.parametrize("env_id", ["furutagen/DoubleSwingup-v0", "furutagen/DoubleBalance-v0"])
def test_the_double_environments_pass_gymnasiums_checker(env_id):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import furutagen.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make(env_id)
    plant = env.unwrapped.plant
    assert env.observation_space.shape == (3 * plant.nq,)
    assert env.action_space.shape == (1,) and env.action_space.high[0] == pytest.approx(2.0)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_a_seeded_episode_repeats_and_steps_the_plant(double):
    import gymnasium

    import furutagen.envs  # noqa: F401

    def episode(seed):
        env = gymnasium.make("furutagen/DoubleSwingup-v0")
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        rows = [obs]
        for _ in range(20):
            obs, reward, term, trunc, info = env.step(env.action_space.sample())
            rows.append(obs)
        return np.array(rows), info

    a, info_a = episode(7)
    b, _ = episode(7)
    c, _ = episode(8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # the start: hanging (link 1 down, link 2 straight on) within the task's 0.05 noise
    assert abs(math.atan2(a[0][3], a[0][2]) - math.pi) < 0.05 or abs(math.atan2(a[0][3], a[0][2]) + math.pi) < 0.05
    assert info_a["time"] == pytest.approx(0.2) and info_a["state"].shape == (6,)
    # energy: no damping in the double preset, so over a step with u held the energy changes by the
    # arm's work only; at u = 0 it is conserved to the RK4 error
    env = gymnasium.make("furutagen/DoubleSwingup-v0")
    _, info = env.reset(seed=1)
    e0 = info["energy"]
    for _ in range(50):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert abs(info["energy"] - e0) < 1e-6


def test_the_lqr_balances_double_balance_for_its_whole_episode(double):
    """A physics check of the task: the discrete LQR at 100 Hz (the task's rate) keeps every link up."""
    import gymnasium

    import furutagen.envs  # noqa: F401

    env = gymnasium.make("furutagen/DoubleBalance-v0")
    ctrl = make_controller(double, "lqr", env.unwrapped.setup.control_dt)
    _, info = env.reset(seed=0)
    steps, total = 0, 0.0
    while True:
        u = np.clip(ctrl(info["state"]), -2.0, 2.0)
        _, reward, term, trunc, info = env.step(np.array([u], dtype=np.float32))
        steps, total = steps + 1, total + reward
        if term or trunc:
            break
    assert trunc and not term and info["truncation"] == "time_limit"
    assert steps == env.unwrapped.setup.max_steps == 500
    assert np.all(np.abs(info["link_angles"]) < math.radians(1.0))


def test_simulate_a_chain_other_than_the_design_and_refuse_another_size(runner, tmp_path):
    """--plant-set on a chain simulates the changed chain (it was refused as if simulate itself
    took no chains); a true plant with another number of links is refused in one line."""
    out = tmp_path / "mismatch"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "lqr", "--x0", "0,0.05,0.05,0,0,0",
                             "--plant-set", "m2=0.35", "--t-final", "1", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["m2"] == 0.35
    single = tmp_path / "single.toml"
    single.write_text("[parameters]\nm1 = 0.03\n")
    one_error_line(runner.invoke(main, ["simulate", "--preset", "double", "--controller", "lqr", "--x0",
                                        "0,0.05,0.05,0,0,0", "--plant-params", str(single), "--t-final", "1",
                                        "--no-plots", "--out", str(tmp_path / "no")]),
                   "the simulated plant has 1 link(s), the design's 2")


def test_a_double_environment_refuses_another_convention_by_name():
    """convention='quanser' was a bare TypeError from ChainEnv.__init__ (the new-user review)."""
    import gymnasium

    import furutagen.envs  # noqa: F401  (registers the ids)

    with pytest.raises(ValueError, match="furutagen's convention"):
        gymnasium.make("furutagen/DoubleBalance-v0", convention="quanser")
    env = gymnasium.make("furutagen/DoubleBalance-v0", convention="furutagen")
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape
