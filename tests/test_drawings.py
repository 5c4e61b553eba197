"""The drawing of the conventions (furutagen.output.drawings): labelled, and true to eqs. (11)-(13)."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from furutagen.output.drawings import ARM_COLOUR, PENDULUM_COLOUR, conventions_figure
from furutagen.output.plots import pendulum_points


def _line(ax, colour, lw):
    """The (2, 2) end points of the one thick line of that colour (a body) on the axes."""
    from matplotlib.colors import to_rgba

    found = [ln for ln in ax.get_lines()
             if to_rgba(ln.get_color()) == to_rgba(colour) and ln.get_linewidth() == lw]
    assert len(found) == 1, [ln.get_label() for ln in found]
    return np.column_stack(found[0].get_data())


def test_axes_units_and_legends():
    fig = conventions_figure()
    top, side = fig.axes[:2]
    for ax in (top, side):
        assert "[m]" in ax.get_xlabel() and "[m]" in ax.get_ylabel()
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert any("pendulum" in s for s in labels)
    assert any("theta_0 = 0" in t.get_text() for t in top.get_legend().get_texts())
    assert any("theta_1 = 0" in t.get_text() and "upright" in t.get_text()
               for t in side.get_legend().get_texts())
    assert any("theta_1 = \\pi" in t.get_text() and "hanging" in t.get_text()
               for t in side.get_legend().get_texts())


def test_draws_on_given_axes():
    fig = Figure()
    axes = fig.subplots(1, 2)
    assert conventions_figure(axes) is fig
    assert all(ax.get_lines() for ax in axes)


@pytest.mark.parametrize("theta0, theta1", [(0.7, 0.6), (2.0, 1.2), (-0.4, 0.3)])
def test_the_bodies_are_where_the_model_puts_them(theta0, theta1):
    """Top view = (x, y) of pendulum_points (eqs. 11-13); side view = (along the tip's travel, z)."""
    L0, L1 = 0.201, 0.30997
    fig = conventions_figure(theta0=theta0, theta1=theta1, L0=L0, L1=L1)
    top, side = fig.axes[:2]
    base, tip, end = pendulum_points((theta0, theta1), L0, L1)
    np.testing.assert_allclose(_line(top, ARM_COLOUR, 5), [base[:2], tip[:2]], atol=1e-12)
    np.testing.assert_allclose(_line(top, PENDULUM_COLOUR, 4), [tip[:2], end[:2]], atol=1e-12)
    travel = np.array([-np.sin(theta0), np.cos(theta0), 0.0])   # d(tip)/d(theta0), normalised
    rod = end - tip
    np.testing.assert_allclose(_line(side, PENDULUM_COLOUR, 5),
                               [[0, 0], [rod @ travel, rod[2]]], atol=1e-12)
