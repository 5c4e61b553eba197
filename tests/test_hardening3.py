"""Hardening round 3 (issue 21): one test (or a few) per item, each failing before its fix."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main


def run(*args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, **kw)


# ---- 1. Radau: judge the result, not the RuntimeWarnings --------------------------------------

def test_scipy_engine_judges_the_result_not_a_runtime_warning():
    """An overflow in a right-hand side evaluation that the method survives (Radau rejects the
    Newton iterate and retries) used to fail the run because warnings were errors."""
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import _numeric_accel, _ScipyEngine
    from furutagen.sim.torque import parse_torque

    plant = preset_plant("paper")
    accel = _numeric_accel(plant)
    calls = [0]

    def noisy(q, dq, tau):
        calls[0] += 1
        if calls[0] == 5:
            np.float64(1e308) * np.float64(10.0)      # numpy: "overflow encountered in multiply"
        return accel(q, dq, tau)

    seg = parse_torque("zero").pieces(1.0)[0][2]
    times = np.linspace(0.1, 1.0, 10)
    x0 = np.array([0.0, 3.0, 0.0, 0.0])
    quiet = _ScipyEngine(accel, plant, "Radau", 1e-8, 1e-8, 10**6).integrate(x0, 0.0, 1.0, seg, times)
    loud = _ScipyEngine(noisy, plant, "Radau", 1e-8, 1e-8, 10**6).integrate(x0, 0.0, 1.0, seg, times)
    assert calls[0] > 5
    assert np.array_equal(quiet[0], loud[0])


def test_scipy_engine_still_fails_cleanly_on_a_non_finite_solution():
    from furutagen.core.errors import SolverError
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import _ScipyEngine
    from furutagen.sim.torque import parse_torque

    plant = preset_plant("paper")

    def blows_up(q, dq, tau):
        return np.array([np.inf, 0.0])

    seg = parse_torque("zero").pieces(1.0)[0][2]
    with pytest.raises(SolverError, match="scipy"):
        _ScipyEngine(blows_up, plant, "RK45", 1e-8, 1e-8, 1000).integrate(
            np.array([0.0, 3.0, 0.0, 0.0]), 0.0, 1.0, seg, np.linspace(0.1, 1.0, 10))
