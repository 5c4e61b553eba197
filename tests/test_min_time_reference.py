"""The seeds and the second try of bench/min_time_reference.py (issue 37.1's bang-bang reference):
the pump pattern with its chatter removed, and the projection of a seed onto the end constraint.
The full table is ``python bench/min_time_reference.py`` (minutes); these check its parts in seconds."""
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import min_time_reference as ref  # noqa: E402

from furutagen.control.trajopt import optimisation_params  # noqa: E402


def test_chatter_is_dropped_and_its_neighbours_joined():
    arcs = [0.02, 0.3, 0.01, 0.05, 0.2, 0.25, 0.03]
    # the first and the last arc stay however short; the 10 ms arc goes, 0.3 and 0.05 join
    assert ref.without_chatter(arcs, short=0.06) == [0.02, 0.35, 0.2, 0.25, 0.03]
    assert ref.without_chatter([0.1, 0.2, 0.3]) == [0.1, 0.2, 0.3]


def test_the_cleaned_pump_at_2_5_volt_alternates_whole_swings():
    """At 2.5 V from hanging the pump law chatters once at an apex (two arcs of about 50 ms); the
    cleaned pattern keeps its arcs' sign alternation, loses only the dropped arc's time, and every
    inner arc is a swing's (longer than the chatter bound)."""
    plant = ref.qube(2.5)
    durations, sign, target1 = ref.pump_pattern(plant, optimisation_params(plant), 2.5, ref.HANGING, 1.0)
    cleaned = ref.without_chatter(durations)
    assert sign == 1.0 and target1 in (0.0, 2 * math.pi)
    assert len(cleaned) < len(durations) and (len(durations) - len(cleaned)) % 2 == 0
    assert all(d >= ref.CHATTER_S for d in cleaned[1:-1])
    dropped = sum(durations) - sum(cleaned)
    assert 0.0 < dropped < ref.CHATTER_S * (len(durations) - len(cleaned)) / 2 + 1e-12


def test_a_perturbed_seed_is_projected_onto_the_upright_and_solved():
    """From the 5 V bang-bang family's arcs, each 10 % short (so the end misses the upright by
    far), the second try lands on the end constraint and returns a feasible swing-up: its arcs
    within their bounds, summing to its T, and the arcs' own end map at the upright at rest. A
    coarse arc (40 RK4 steps) keeps this fast; it is the same map the solve constrains."""
    plant = ref.qube(5.0)
    p = optimisation_params(plant)
    arc = ref.arc_function(plant, 40)
    seed = list(0.9 * np.array([0.124, 0.247, 0.162, 0.040]))
    end, _ = ref.end_map(arc, p, 5.0, ref.HANGING, 4, -1.0)
    miss = np.array(end(seed)).reshape(-1)[1:] - [2 * math.pi, 0.0, 0.0]
    assert np.max(np.abs(miss)) > 0.1
    got = ref.projected_solve(arc, p, 5.0, ref.HANGING, 2 * math.pi, 4, -1.0, seed)
    assert got is not None
    T, durations, status = got
    assert np.all(durations >= 0.0) and np.all(durations <= ref.ARC_MAX)
    assert math.isclose(T, float(np.sum(durations)), rel_tol=1e-12)
    reached = np.array(end(durations)).reshape(-1)
    assert np.max(np.abs(reached[1:] - [2 * math.pi, 0.0, 0.0])) < 1e-8, (status, reached)
