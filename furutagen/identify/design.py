"""Designed excitation (``excite --design d-optimal|minimax``): a multisine whose spectrum maximises
the information a log carries about a chosen free set, within the input, swing and arm limits.

The criterion is D-optimality (Kiefer & Wolfowitz; for inputs, Goodwin & Payne, *Dynamic System
Identification*, 1977, ch. 6): maximise ``log det F`` of the free parameters' Fisher information —
the volume of their confidence ellipsoid shrinks — with ``F`` exactly as ``identify --plan``
computes it (the fit's multiple-shooting sensitivities, initial state and input delay eliminated,
each parameter relative to its base value), on the log the signal gives when simulated from
hanging at rest with the fit's own RK4 step.

The classical design over candidate lines assumes the lines' information adds (a linear plant).
It does not here: measured on qube2 at 1 V, the sum of 40 single-line informations misses the
multisine's own by factors 0.25 to 8.7 on the diagonal (Coulomb friction, gravity's sine, the arm's
drift), and a design built on it came out worse than the flat multisine. So the spectrum is
optimised on the exact information instead: the lines' log-amplitudes are a smooth function of
log-frequency (``KNOTS`` hat functions over the band, so a handful of unknowns), the phases are
Schroeder's for that spectrum (low crest factor), the signal is scaled to the peak
``--amplitude`` and then down until the pendulum stays within ``--max-swing`` of hanging and the
arm's travel within ``--max-arm``, and Nelder–Mead searches the coefficients. All coefficients zero
is the default multisine itself (equal lines and Schroeder's phases), the search's start, so the
result is never worse than the default on this criterion; the D-efficiency
``(det F_design / det F_default)^(1/p)`` is reported (the factor by which the default experiment
would have to be longer to carry the same information volume), with each parameter's expected
standard error under both.

D-optimality shrinks the ellipsoid's volume, not each of its axes: on qube2 (m1, I1, b0, b1, fc0
free) its design cuts m1's, b0's and fc0's expected errors by half or more but raises b1's by
1.6x, and on synthetic rigs the true errors of I1 and b1 grew by a third. The ``minimax``
criterion protects every parameter instead: it maximises the *smallest* gain,
``min_k log(se_default_k / se_k)`` (each parameter's expected standard error against the default
multisine's, on the same search), with a small share of the D value only to order designs that
already improve every parameter. The default scores 0 on it, so the result improves every
parameter's expected error or is the default itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furutagen.core.errors import InputError

#: Hat functions over log-frequency that shape the spectrum (the search's unknowns).
KNOTS = 5
#: Evaluations of the exact information the search may make (each about 0.5 s on an idle core).
EVALUATIONS = 60
#: Bisection steps on the scale when a limit binds (a relative resolution of 2^-12).
SCALE_STEPS = 12
#: Parameters a design may be made robust over (``--design-range``; 2^3 corners, 9 plants).
MAX_RANGES = 3


@dataclass
class Design:
    """A designed excitation and its comparison with the default multisine."""

    t: np.ndarray
    u: np.ndarray
    frequencies: list          # Hz, the lines
    powers: list               # their share of the signal's power (sums to 1)
    swing: float               # largest swing from hanging, rad (simulated)
    arm_range: float           # the arm's travel (max - min of theta0), rad
    d_efficiency: float        # (det F_design / det F_default)^(1/p)
    design_se: dict            # expected standard errors (plan, white encoder noise), designed signal
    default_se: dict           # the same, the default multisine at the same peak, length and limits
    default_scale: float       # the factor the default multisine was scaled by to keep the limits
    default_arm_range: float   # the default's arm travel, rad
    evaluations: int           # exact information evaluations made by the search
    criterion: str = "d-optimal"   # what the search maximised (`CRITERIA`)
    # the plants it was judged on (`scenarios`): each one's range values and expected standard
    # errors designed / default (the base plant first; design_se and default_se are its)
    scenarios: list = None


def _free_run(plant, t, u):
    """Angles (n, 2) of the plant from hanging at rest under the held samples ``u``: the fit's RK4
    steps (`shooting.substeps_for` the signal's rate) run as one shooting segment."""
    from furutagen.identify import shooting

    prob = shooting.Problem(shooting.library(plant, t), plant.params.vector(), [], np.zeros(0), t,
                            np.zeros((t.size, 2)), u, [0, t.size - 1], 1.0)
    X = np.array([[0.0, math.pi, 0.0, 0.0], [0.0, math.pi, 0.0, 0.0]])
    _, _, xs, _ = prob.evaluate(np.zeros(0), X, sensitivities=False)
    return np.vstack([X[:1, :2], xs[0, :, :2]])


def _excursions(plant, t, u):
    """(largest swing from hanging, arm travel max - min), rad, from hanging at rest."""
    from furutagen.model.conventions import wrap

    theta = _free_run(plant, t, u)
    return float(np.max(np.abs(wrap(theta[:, 1] - math.pi)))), float(np.ptp(theta[:, 0]))


def _information(plant, free, t, u, encoder_counts):
    """The plan's relative Fisher matrix (p, p) and expected standard errors (parameter units)."""
    from furutagen.identify.log import Log
    from furutagen.identify.plan import plan

    res = plan(plant, Log("design", t, _free_run(plant, t, u), u), free, encoder_counts)
    return np.array(res["fisher_relative"]), res["expected_std_errors"]


def schroeder(t, freqs, powers):
    """A multisine with the given line powers and Schroeder's phases for an arbitrary spectrum,
    ``phi_k = -2 pi sum_{l<k} (k - l) p_l`` (equal powers give ``-pi k (k - 1) / L``), unscaled."""
    p = np.asarray(powers, float) / np.sum(powers)
    k = np.arange(1, p.size + 1)
    phases = np.array([-2 * math.pi * np.sum((kk - k[:kk - 1]) * p[:kk - 1]) for kk in k])
    return (np.sqrt(2 * p)[None, :] * np.sin(2 * math.pi * np.outer(t, freqs) + phases)).sum(axis=1)


def spectrum(coefficients, freqs):
    """Line powers (sum 1) whose log-amplitudes are ``sum_j c_j hat_j(log f)``."""
    x = np.log(freqs)
    knots = np.linspace(x[0], x[-1], len(coefficients))
    width = knots[1] - knots[0]
    hats = np.clip(1.0 - np.abs(x[None, :] - knots[:, None]) / width, 0.0, None)   # (KNOTS, L)
    log_amp = np.asarray(coefficients) @ hats
    power = np.exp(2 * (log_amp - log_amp.max()))
    return power / power.sum()


def _into_limits(plant, t, shape, amplitude, max_swing, max_arm):
    """``shape`` scaled to peak ``amplitude``, then down until the swing is within ``max_swing``
    and the arm's travel within ``max_arm``; returns (u, swing, arm travel, scale)."""
    base = shape * (amplitude / np.max(np.abs(shape)))

    def within(scale):
        swing, arm = _excursions(plant, t, scale * base)
        return swing <= max_swing and arm <= max_arm

    lo = 1.0
    if not within(1.0):
        lo, hi = 0.0, 1.0
        for _ in range(SCALE_STEPS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if within(mid) else (lo, mid)
        if lo == 0.0:
            raise InputError(f"no scale of the signal keeps the pendulum within --max-swing {max_swing:g} rad "
                             f"and the arm within --max-arm {max_arm:g} rad")
    return (lo * base, *_excursions(plant, t, lo * base), lo)


#: The design criteria (``excite --design``): what the search maximises, from the plan's relative
#: Fisher matrix ``F`` (p, p) and expected standard errors ``se`` against the default's ``se0``.
CRITERIA = ("d-optimal", "minimax")


def criterion_value(criterion, F, se, se0) -> float:
    """``d-optimal``: ``log det F / p``. ``minimax``: the smallest ``log(se0_k / se_k)`` over the
    free parameters (the worst parameter's gain); where it is positive, plus 1e-3 of the D value
    to break ties (so no signal that loses a parameter outranks the default, whose gain is 0)."""
    sign, logdet = np.linalg.slogdet(F)
    d_value = logdet / F.shape[0] if sign > 0 else -math.inf
    if criterion == "d-optimal":
        return d_value
    if criterion == "minimax":
        gains = [math.log(se0[k] / se[k]) if se[k] > 0 and se0[k] > 0 else -math.inf for k in se]
        worst = min(gains)
        return worst + 1e-3 * d_value if worst > 0 and math.isfinite(d_value) else worst
    raise ValueError(f"unknown design criterion {criterion!r}")


def parse_ranges(items, plant) -> dict:
    """``NAME=LOW:HIGH`` texts (``--design-range``) as {name: (low, high)}: model parameters of
    ``plant``, each at most once, finite, ``0 <= LOW < HIGH``; every corner a valid plant."""
    from furutagen.identify.free_set import FITTABLE
    from furutagen.model.params import PARAM_NAMES

    ranges = {}
    for item in items:
        name, sep, span = item.partition("=")
        name = name.strip()
        low, colon, high = span.partition(":")
        if not (sep and colon):
            raise InputError(f"--design-range {item!r}: expected NAME=LOW:HIGH, e.g. fc0=1e-4:6e-4")
        if name not in PARAM_NAMES:
            raise InputError(f"--design-range: unknown parameter {name!r}")
        if name not in FITTABLE:       # g, L1, v_eps, u_max: no rig has them unknown
            raise InputError(f"--design-range: {name} is fixed by structure; a range is for a parameter "
                             f"a fit may take: {', '.join(FITTABLE)}")
        if name in ranges:
            raise InputError(f"--design-range: {name} given twice")
        try:
            lo, hi = float(low), float(high)
        except ValueError:
            raise InputError(f"--design-range {item!r}: LOW and HIGH must be numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise InputError(f"--design-range {item!r}: needs finite 0 <= LOW < HIGH")
        ranges[name] = (lo, hi)
    scenarios(plant, ranges)               # every corner a valid plant (the parameter checks)
    return ranges


def scenarios(plant, ranges: dict | None) -> list:
    """The plants a design is judged on: ``plant`` itself, then every corner of the box
    ``ranges`` (name -> (low, high)) with the other parameters at their base values."""
    from itertools import product

    if not ranges:
        return [plant]
    if len(ranges) > MAX_RANGES:
        raise InputError(f"--design-range: at most {MAX_RANGES} parameters (2^{MAX_RANGES} corners), "
                         f"got {len(ranges)}")
    names = list(ranges)
    corners = [dict(zip(names, values)) for values in product(*(ranges[n] for n in names))]
    return [plant] + [plant.with_params(plant.params.replace(**c)) for c in corners]


def designed_multisine(plant, free, amplitude, duration, rate, max_swing, max_arm=math.inf,
                       encoder_counts=None, progress=None, evaluations: int = EVALUATIONS,
                       criterion: str = "d-optimal", ranges: dict | None = None) -> Design:
    """The multisine for ``free`` that maximises ``criterion`` (see the module docstring) on the
    worst of the plants `scenarios` gives (``ranges``: a maximin design over a parameter box)."""
    from scipy.optimize import minimize

    from furutagen.identify.excite import MULTISINE_STEP, multisine_band, signal

    if criterion not in CRITERIA:
        raise InputError(f"unknown --design {criterion!r}; one of {', '.join(CRITERIA)}")
    if not free:
        raise InputError(f"--design {criterion} needs --free NAME,...: the parameters to design for")
    if duration < 1.0 / MULTISINE_STEP:
        raise InputError(f"--duration {duration:g} s is shorter than one period of the lowest line "
                         f"({1 / MULTISINE_STEP:g} s)")
    plants = scenarios(plant, ranges)
    t, _ = signal("multisine", amplitude, duration, rate)
    freqs = multisine_band(rate)
    seen, default_info = {}, []

    def evaluate(c):
        key = tuple(np.round(c, 12))
        if key not in seen:
            shape = schroeder(t, freqs, spectrum(c, freqs))
            # the limits on the base plant (the user's model; the check before writing uses it too)
            u, swing, arm, scale = _into_limits(plant, t, shape, amplitude, max_swing, max_arm)
            info = [_information(pl, free, t, u, encoder_counts) for pl in plants]
            if not default_info:                                # the first is the default multisine
                default_info.extend(info)
            value = min(criterion_value(criterion, F, se, se0)
                        for (F, se), (_, se0) in zip(info, default_info))
            seen[key] = (value, u, swing, arm, scale, info)
            if progress:
                progress(f"  evaluation {len(seen)}/{evaluations}: {criterion} criterion = {value:.5g}")
        return seen[key]

    start = np.zeros(KNOTS)
    default = evaluate(start)                                   # the default multisine, in the limits
    simplex = np.vstack([start, start + np.eye(KNOTS)])        # a factor e in one region's amplitude
    minimize(lambda c: -evaluate(c)[0], start, method="Nelder-Mead",
             options={"maxfev": evaluations, "initial_simplex": simplex, "xatol": 1e-2, "fatol": 1e-4})
    best_key = max(seen, key=lambda k: seen[k][0])
    _, u, swing, arm, _, info = seen[best_key]
    (F, se), (F0, se0) = info[0], default_info[0]
    d_value, d0 = criterion_value("d-optimal", F, se, se0), criterion_value("d-optimal", F0, se0, se0)
    eff = math.exp(d_value - d0) if math.isfinite(d_value) and math.isfinite(d0) else float("nan")
    judged = [{"values": {n: float(getattr(pl.params, n)) for n in (ranges or {})},
               "se_ratio": {k: info[i][1][k] / default_info[i][1][k] if default_info[i][1][k] else math.nan
                            for k in free}} for i, pl in enumerate(plants)]
    return Design(t, u, freqs.tolist(), spectrum(np.array(best_key), freqs).tolist(), swing, arm, eff, se,
                  se0, default[4], default[3], len(seen), criterion, judged)
