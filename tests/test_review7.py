"""Review 7: what a new user saw in the closed-loop figure (control.png), fixed.

Each test draws the figure (Agg, no file) and checks what the review found wrong: text cut off
at the figure's edges, an "energy reference" line for controllers that have none, and an NMPC
run whose printed catch time had no mark on the figure.
"""
from __future__ import annotations

import numpy as np
import pytest

from furutagen.output import plots

# the longest label a run's figure gets (a rig run through the simulated device)
LONG_TITLE = ("Closed loop: swingup, sampled every 0.002 s\n"
              "qube2 preset, rigid model, rig (virtual (as fast as possible))")


def _overhang(fig) -> float:
    """How far, inches, what ``fig`` draws (titles, axis and tick labels, offsets, legends:
    matplotlib's tight box of the drawn artists) reaches beyond the figure's edges; 0 inside."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()
    drawn = fig.get_tightbbox(fig.canvas.get_renderer())          # inches
    w, h = fig.get_size_inches()
    return max(0.0, -drawn.x0, -drawn.y0, drawn.x1 - w, drawn.y1 - h)


def _lqr_like(n=301):
    """A balance run's traces: t (n,) s, u (n,) V, tau (n,) N m, energy (n,) J of order 1e-4
    (the size whose tick labels, 0.00010, pushed the energy axis label out of the figure),
    theta1 (n,) rad."""
    t = np.linspace(0.0, 3.0, n)
    decay = np.exp(-8 * t)
    energy = np.interp(t, [0.0, 0.05, 0.15, 0.4, 3.0], [-7.5e-5, 1.35e-4, -1.5e-5, 0.0, 0.0])   # an lqr run's
    return t, 2.4 * decay * np.cos(9 * t), 0.012 * decay, energy, 0.1 * decay


def test_closed_loop_figure_keeps_every_text_inside_for_long_titles_and_tiny_energies():
    t, u, tau, energy, theta1 = _lqr_like()
    fig = plots.closed_loop(t, u, ["balance"] * len(t), energy, None, 10.0, "V", title=LONG_TITLE,
                            theta1=theta1, tau=tau)
    assert _overhang(fig) < 0.01
    # the energy axis carries an offset (x10^-4) instead of six-character tick labels
    ax_e = fig.axes[-1]
    assert ax_e.get_ylabel() == "energy E [J]" and ax_e.yaxis.get_offset_text().get_text()


def test_energy_reference_drawn_only_for_a_controller_that_has_one():
    t, u, tau, energy, theta1 = _lqr_like(51)

    def energy_legend(ref):
        fig = plots.closed_loop(t, u, ["swing"] * len(t), energy, ref, 10.0, "V", theta1=theta1)
        return [x.get_text() for x in fig.axes[-1].get_legend().get_texts()]

    assert energy_legend(None) == ["pendulum energy E", "upright at rest (0 J)"]
    assert "swing-up energy reference" in energy_legend(0.025)


def test_a_one_mode_run_with_a_catch_time_has_it_marked_and_a_shaded_run_does_not():
    t, u, tau, energy, theta1 = _lqr_like(51)
    fig = plots.closed_loop(t, u, ["nmpc"] * len(t), energy, None, 5.0, "V", theta1=theta1, tau=tau,
                            catch_time=0.64)
    for ax in fig.axes:                 # a vertical line at 0.64 s on every panel
        assert any(np.allclose(line.get_xdata(), 0.64) for line in ax.lines)
    assert "caught at 0.64 s" in [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    modes = ["swing"] * 30 + ["catch"] * 21
    fig = plots.closed_loop(t, u, modes, energy, 0.025, 5.0, "V", theta1=theta1, catch_time=float(t[30]))
    assert not any("caught at" in x.get_text() for x in fig.axes[0].get_legend().get_texts())
    assert all(len(ax.collections) == 1 for ax in fig.axes)     # the shading says it instead


@pytest.mark.parametrize("kind", ["lqr", "swingup"])
def test_simulate_figure_job_passes_the_controllers_own_energy_reference_and_catch_time(kind):
    from furutagen.control.controllers import make_controller
    from furutagen.model.plant import preset_plant
    from furutagen.output.sim_files import figure_jobs
    from furutagen.sim.closed_loop import closed_loop

    plant = preset_plant("qube2")
    x0 = (0.0, 0.1, 0.0, 0.0) if kind == "lqr" else (0.0, np.pi - 0.05, 0.0, 0.0)
    r = closed_loop(plant, make_controller(plant, kind, 0.002), x0, 0.1, engine="c")
    (job,) = [j for j in figure_jobs(r, []) if j.name == "control.png"]
    energy_ref = job.args[4]
    settings = r.controller.get("settings") or {}
    assert energy_ref == settings.get("energy_ref")
    assert (energy_ref is None) == (kind == "lqr")
    assert job.kwargs["catch_time"] == r.controller["catch_time"]
    assert job.kwargs["title"].count("\n") == 1


def test_a_batch_rows_failure_reason_shows_the_number_as_python_writes_it():
    # was: "parameter m1 must be > 0, got np.float64(-0.0066)" in montecarlo's runs.npz `failure`
    from furutagen.model.params import PARAM_NAMES, PRESETS, invalid_rows

    P = np.tile(np.array([getattr(PRESETS["qube2"], n) for n in PARAM_NAMES], dtype=float), (3, 1))
    P[1, PARAM_NAMES.index("m1")] = -0.0066
    P[2, PARAM_NAMES.index("eta")] = 1.5
    assert invalid_rows(P, "dcmotor") == [None, "parameter m1 must be > 0, got -0.0066",
                                          "parameter eta must be <= 1, got 1.5"]


def test_bad_input_to_a_balance_controller_without_x0_is_the_error_alone(tmp_path):
    # was: "no --x0: starting 0.1 rad from upright" printed, then the Error: line
    from click.testing import CliRunner
    from conftest import one_error

    from furutagen.cli import main

    r = CliRunner().invoke(main, ["simulate", "--preset", "qube2", "--controller", "lqr", "--control-dt", "0",
                                  "--no-plots", "--out", str(tmp_path / "s")])
    assert one_error(r, 2, "--control-dt") == r.output.strip()


def test_only_the_papers_kind_of_run_calls_its_poses_paper_fig_5():
    # was: "Pose of arm and pendulum (paper Fig. 5)" over a qube2 swing-up's poses at 0, 1.6, ... 8 s
    from furutagen.control.controllers import make_controller
    from furutagen.model.plant import preset_plant
    from furutagen.output.sim_files import figure_jobs
    from furutagen.sim.closed_loop import closed_loop
    from furutagen.sim.simulation import simulate

    def poses_title(result):
        (job,) = [j for j in figure_jobs(result, []) if j.name == "poses.png"]
        return job.kwargs["title"]

    qube = preset_plant("qube2")
    swing = closed_loop(qube, make_controller(qube, "swingup", 0.002), (0.0, np.pi, 0.0, 0.0), 0.1, engine="c")
    assert poses_title(swing) == "Pose of arm and pendulum"
    paper = simulate(preset_plant("paper"), t_final=0.2, points=21, engine="cvodes")
    assert poses_title(paper) == "Pose of arm and pendulum (paper Fig. 5)"
