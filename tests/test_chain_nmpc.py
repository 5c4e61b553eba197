"""The NMPC of a rotary chain (issue 40, item 4): the transcription sized by the plant's state,
the Riccati terminal that makes its short horizon hold the unstable double, the input limit, the
command line."""
from __future__ import annotations

import io
import json
import math
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.control.lqr import design_lqr
from furutagen.control.nmpc import NMPCController, NMPCSettings, build_problem, shift
from furutagen.model.plant import preset_plant
from furutagen.sim.closed_loop import link_angles
from furutagen.sim.simulation import simulate
from conftest import one_error

U_MAX = 2.0         # N m: the double has no limit of its own; the LQR's peak from 0.1 rad is 1.68 N m
#: a start the double's LQR holds (simulate --controller lqr's default start for a chain)
NEAR_UP = (0.0, 0.1, 0.0, 0.0, 0.0, 0.0)
HOLD_BY = 2.0       # s
HOLD_DEG = 1.0      # every link's absolute angle within this from HOLD_BY on


def limited(name, u_max=U_MAX):
    base = preset_plant(name)
    return base.with_params(base.params.replace(u_max=u_max))


@pytest.fixture(scope="module")
def double():
    return limited("double")


@pytest.fixture(scope="module")
def double_problem(double):
    return build_problem(double, NMPCSettings())


def test_the_transcription_is_sized_by_the_state(double_problem, double):
    pr, N = double_problem, NMPCSettings().horizon
    assert pr.nx == double.nx == 6 and pr.stride == 7
    assert pr.nw == 7 * N + 6 and pr.ng == 6 * (N + 1)
    assert pr.settings.terminal_cost == "riccati" and pr.terminal_P.shape == (6, 6)
    # the bounds: the arm angle of every stage and the input of every stage, nothing else
    finite = np.flatnonzero(np.isfinite(pr.ubx))
    assert set(finite) == {7 * i for i in range(N + 1)} | {7 * i + 6 for i in range(N)}
    assert np.all(pr.ubx[[7 * i + 6 for i in range(N)]] == U_MAX)
    # the shift moves every stage one on (x_1 to the front) and keeps the last
    w = np.arange(pr.nw, dtype=float)
    lx, lg = w.copy(), np.arange(pr.ng, dtype=float)
    shift(pr, w, lx, lg)
    assert w[0] == 7 and w[7 * N - 2] == pr.nw - 1 and w[7 * N - 1] == 7 * N - 1 and w[-1] == pr.nw - 1
    assert lg[0] == 6 and lg[-1] == pr.ng - 1
    # the first guess: the measured state in every state block, the kick in every input
    g = pr.first_guess(np.array(NEAR_UP))
    assert np.allclose(g[7 * N:], NEAR_UP) and np.allclose(g[6:7 * N:7], 0.3 * U_MAX)


def test_the_riccati_terminal_is_the_lqr_cost_to_go():
    """For the single pendulum, whose stage cost is diagonal in its state, the gain of the
    terminal's P (K = (R + B'PB)^-1 B'PA on the RK4 map) is the project's discrete LQR gain of the
    same weights (a ZOH design on the continuous linearization): they differ by RK4's error."""
    plant = limited("qube2", 5.0)
    s = NMPCSettings(terminal_cost="riccati")
    pr = build_problem(plant, s)
    P = pr.terminal_P
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # the stage cost's quadratic part at the upright: q0 theta0^2 + q1 * 2 (1 - cos) ~ q1 theta1^2 ...
    q = (s.q[0], s.q[1], s.q[2], s.q[3])
    lqr = design_lqr(plant, q=q, r=s.r, dt=s.dt)
    A, B = _rk4_linearization(plant, s)
    K = np.linalg.solve(s.r + B.T @ P @ B, B.T @ P @ A).ravel()
    assert np.allclose(K, lqr.K, rtol=1e-3), (K, lqr.K)
    # and P solves the Riccati equation of that map
    Q = np.diag(q)
    rhs = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(s.r + B.T @ P @ B, B.T @ P @ A)
    assert np.allclose(P, rhs, rtol=1e-8, atol=1e-8 * np.max(np.abs(P)))


def _rk4_linearization(plant, s):
    import casadi as ca

    from furutagen.control.transcription import optimisation_params, rk4_interval

    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u")
    nxt = rk4_interval(plant, s.substeps)(x, u, s.dt, optimisation_params(plant))
    f = ca.Function("f", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u)])
    A, B = f(np.zeros(plant.nx), 0.0)
    return np.array(A), np.array(B)


def test_the_single_pendulum_keeps_its_stage_terminal():
    pr = build_problem(limited("qube2", 5.0), NMPCSettings(horizon=8))
    assert pr.settings.terminal_cost == "stage" and pr.terminal_P is None and pr.nx == 4
    assert pr.settings.convexify == "eigen-clip" and pr.build_c_solver is None


def test_nmpc_holds_the_double_from_near_upright_within_its_input_limit(double, double_problem):
    """From the LQR's start (link 1 tilted 0.1 rad), every link within 1 degree by 2 s and on to 3 s
    (with eigen-clip convexification the solver failed near the upright and the double fell at
    2.6 s), |u| <= u_max, no failed solve."""
    ctrl = NMPCController(double_problem)
    r = simulate(double, x0=NEAR_UP, controller=ctrl, t_final=HOLD_BY + 1.0, engine="cvodes")
    angles = np.degrees(np.array([link_angles(x) for x in r.x]))
    late = r.t >= HOLD_BY - 1e-9
    assert late.sum() >= 30
    assert np.max(np.abs(angles[late])) < HOLD_DEG, np.max(np.abs(angles[late]), axis=0)
    assert np.max(np.abs(r.u)) <= U_MAX * (1 + 1e-12)
    assert np.max(np.abs(r.x[:, 0])) <= NMPCSettings().arm_limit
    assert r.controller["kind"] == "nmpc" and r.controller["settings"]["terminal_cost"] == "riccati"
    assert r.controller["settings"]["convexify"] == "none" and r.controller["solver_failures"] == 0
    assert len(r.controller["final_link_angles_deg"]) == 2


@pytest.fixture
def runner():
    return CliRunner()


def test_simulate_double_nmpc_cli(runner, tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "nmpc", "--u-max", "2",
                             "--x0", "0,0.1,0,0,0,0", "--t-final", "0.3", "--nmpc-horizon", "10",
                             "--engine", "cvodes", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    c = summary["controller"]
    assert c["kind"] == "nmpc" and c["settings"]["horizon"] == 10 and c["u_max"] == 2.0
    assert c["settings"]["terminal_cost"] == "riccati" and len(c["solve_time_s"]["per_sample"]) >= 30
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith("t,theta0,theta1,theta2,dtheta0,dtheta1,dtheta2,u")


def test_simulate_double_nmpc_needs_an_input_limit(runner, tmp_path):
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "nmpc", "--x0", "0,0.1,0,0,0,0",
                             "--t-final", "0.1", "--no-plots", "--out", str(tmp_path / "run")])
    one_error(r, 2, "finite input limit", "--u-max")
    assert not (tmp_path / "run").exists()


def test_simulate_nmpc_from_a_urdf_chain(runner, tmp_path):
    """--urdf: the chain's URDF written by `urdf` runs the same NMPC (sized from the file)."""
    urdf = tmp_path / "double.urdf"
    r = runner.invoke(main, ["urdf", "--preset", "double", "--out", str(urdf)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "run"
    r = runner.invoke(main, ["simulate", "--urdf", str(urdf), "--controller", "nmpc", "--u-max", "2",
                             "--x0", "0,0.1,0,0,0,0", "--t-final", "0.1", "--nmpc-horizon", "6",
                             "--engine", "cvodes", "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    c = json.loads((out / "summary.json").read_text())["controller"]
    assert c["kind"] == "nmpc" and math.isfinite(c["peak_u"]) and c["peak_u"] <= 2.0


# ----------------------------------------------------------------------------- the generated C

#: rad, rad/s, input unit: C vs Python NMPC on the double over the same 3 s closed loop. Measured
#: 1.8e-9 in the states and 2.2e-9 N m in the input (the same NLP; the C's stage calls the dynamics,
#: the Python one inlines them: their roundings differ, and the unstable loop amplifies them); the
#: single pendulum's C NMPC is held to the same 1e-6 (tests/test_nmpc_c.py).
C_AGREE = 1e-6
C_T_FINAL = 3.0


@pytest.fixture(scope="module")
def c_runs(double, double_problem):
    """The Python NMPC stepped on the generated plant (engine c) and the generated NMPC inside the
    generated closed loop, from the same start with the same problem (the CLI's defaults)."""
    from furutagen.codegen.nmpc import CNMPCController

    py = simulate(double, x0=NEAR_UP, controller=NMPCController(double_problem), t_final=C_T_FINAL, engine="c")
    ctrl = CNMPCController(double_problem)
    c = simulate(double, x0=NEAR_UP, controller=ctrl, t_final=C_T_FINAL, engine="c")
    return py, c


@pytest.mark.needs_cc
def test_the_generated_nmpc_of_the_double_agrees_with_python(c_runs):
    py, c = c_runs
    assert np.max(np.abs(c.x - py.x)) < C_AGREE and np.max(np.abs(c.u - py.u)) < C_AGREE
    ctl = c.controller
    assert ctl["backend"].startswith("generated C") and ctl["solver_failures"] == 0
    assert ctl["iterations"]["per_sample"] == py.controller["iterations"]["per_sample"]
    assert all(v > 0 for v in ctl["solve_cpu_time_s"]["per_sample"])
    angles = np.degrees(np.array([link_angles(x) for x in c.x]))
    assert np.max(np.abs(angles[c.t >= HOLD_BY - 1e-9])) < HOLD_DEG
    assert np.max(np.abs(c.u)) <= U_MAX * (1 + 1e-12)


@pytest.mark.needs_cc
def test_the_generated_nmpc_of_the_double_is_sized_from_the_state(double_problem):
    from furutagen.codegen.nmpc import generate_nmpc

    files = generate_nmpc(double_problem)
    h, c = files["furuta_nmpc.h"], files["furuta_nmpc.c"]
    assert "#define FURUTA_NMPC_NW (7 * FURUTA_NMPC_HORIZON + 6)" in h and "xhat[6 + FURUTA_NMPC_NP]" in h
    assert "#define NX 6\n" in c and "theta0, theta1, theta2, dtheta0, dtheta1, dtheta2" in c
    assert f"#define FURUTA_NMPC_NP {len(double_problem.params)} " in h


@pytest.mark.needs_cc
def test_furuta_sim_nmpc_of_the_double_equals_the_engine(double, double_problem, c_runs):
    from furutagen.codegen.nmpc import build_program

    _, c = c_runs
    exe = build_program(double_problem, double)
    args = [str(exe), "--controller", "nmpc", "--x0", ",".join(str(v) for v in NEAR_UP), "--t-final", str(C_T_FINAL),
            "--method", "dopri"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = np.loadtxt(io.StringIO(proc.stdout), delimiter=",", skiprows=1)
    assert rows.shape == (len(c.t), 1 + double.nx + 3)
    assert np.max(np.abs(rows[:, 1:1 + double.nx] - c.x)) < C_AGREE
    assert "nmpc closed loop, 300 samples of 0.01 s" in proc.stderr and "0 solver failures" in proc.stderr
    plain = subprocess.run([str(exe.with_name("furuta_sim")), "--controller", "nmpc"], capture_output=True, text=True)
    assert plain.returncode == 2 and "make furuta_sim_nmpc" in plain.stderr


def test_codegen_nmpc_for_the_double(runner, tmp_path):
    out = tmp_path / "gen"
    r = runner.invoke(main, ["codegen", "--preset", "double", "--u-max", "2", "--nmpc", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "furuta_sim_nmpc" in r.output and "furuta_sim_nmpc:" in (out / "Makefile").read_text()
    assert "#define FURUTA_NMPC_NW (7 * FURUTA_NMPC_HORIZON + 6)" in (out / "furuta_nmpc.h").read_text()
    assert "--controller lqr|nmpc" in (out / "furuta_sim.c").read_text()
    r = runner.invoke(main, ["codegen", "--preset", "double", "--nmpc", "--out", str(tmp_path / "x")])
    one_error(r, 2, "finite input limit")
    assert not (tmp_path / "x").exists()


@pytest.mark.needs_cc
def test_basin_and_montecarlo_run_the_double_nmpc(runner, tmp_path):
    """The chunks of basin and montecarlo run the generated NMPC of the chain in the generated loop."""
    r = runner.invoke(main, ["basin", "--preset", "double", "--controller", "nmpc", "--u-max", "2", "--grid", "3",
                             "--span", "theta1=-0.05,0.05", "--span", "theta2=-0.05,0.05", "--t-final", "1",
                             "--no-plots", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    data = json.loads((tmp_path / "b" / "basin.json").read_text())
    assert data["axes"] == ["theta1", "theta2"] and data["failed_runs"] == 0
    assert data["captured"][1][1] and data["fraction"] > 0.5     # from within 0.05 rad of up: held
    r = runner.invoke(main, ["montecarlo", "--preset", "double", "--controller", "nmpc", "--u-max", "2",
                             "--x0", "0,0.1,0,0,0,0", "--vary", "m2=uniform:0.25:0.32", "--runs", "3",
                             "--t-final", "2.5", "--no-plots", "--out", str(tmp_path / "m")])
    assert r.exit_code == 0, r.output
    mc = json.loads((tmp_path / "m" / "montecarlo.json").read_text())
    assert mc["runs"] == 3 and mc["successes"] == 3 and not mc["failed_runs"]
    assert mc["x0"] == [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]


def test_the_chains_nmpc_starts_near_upright_unasked(runner, tmp_path):
    """A chain's NMPC only balances: without --x0 it starts where the LQR does, not hanging."""
    out = tmp_path / "run"
    r = runner.invoke(main, ["simulate", "--preset", "double", "--controller", "nmpc", "--u-max", "2",
                             "--t-final", "0.05", "--nmpc-horizon", "5", "--engine", "cvodes", "--no-plots",
                             "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "no --x0: starting 0.1 rad from upright" in r.output
    assert json.loads((out / "summary.json").read_text())["x0"] == list(NEAR_UP)


@pytest.mark.needs_cc
@pytest.mark.parametrize("absolute", [(0.05, 0.05), (0.05, -0.05), (-0.05, 0.05)])
def test_the_generated_nmpc_holds_the_double_from_the_lqrs_perturbations(double, double_problem, absolute):
    """The LQR's acceptance starts (each link 0.05 rad from up, absolute; the arm 0.05 rad off):
    every link within 1 degree from 2 s on (measured: from 0.56-0.58 s, at most 0.08 degree after 2 s)."""
    from furutagen.codegen.nmpc import CNMPCController

    x0 = (0.05, *np.diff(np.concatenate([[0.0], absolute])), 0.0, 0.0, 0.0)
    r = simulate(double, x0=x0, controller=CNMPCController(double_problem), t_final=3.0, engine="c")
    angles = np.degrees(np.array([link_angles(x) for x in r.x]))
    assert np.max(np.abs(angles[r.t >= HOLD_BY - 1e-9])) < HOLD_DEG
    assert np.max(np.abs(r.u)) <= U_MAX * (1 + 1e-12) and r.controller["solver_failures"] == 0
