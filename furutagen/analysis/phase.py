"""``furutagen.phase_portrait``: the potential (paper Fig. 20) and the pendulum's phase space (Fig. 21).

The arm is free, so the pendulum's phase plane (theta1, dtheta1) is the reduced system at a
fixed arm momentum ``p0 = M00 dtheta0 + M01 dtheta1`` (conserved when b0 = 0, tau = 0): with
``dtheta0 = (p0 - M01 dtheta1) / M00`` the energy is

    E(theta1, dtheta1) = 1/2 m_eff(theta1) dtheta1^2 + U_amended(theta1),
    m_eff = M11 - M01^2 / M00,   U_amended = U + p0^2 / (2 M00).

Its level sets are the orbits. With ``arm_locked`` the arm is held still and the pendulum is
a simple pendulum, ``m_eff = I1 + m1 l1^2``, ``U_amended = U``. Trajectories of the full
4-state model are simulated and overlaid; they must lie on their levels. The topologically
correct phase space is the cylinder S^1 x R: theta1 around it, dtheta1 along its axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from furutagen.core.errors import InputError
from furutagen.model.params import Params


@dataclass
class Trajectory:
    x0: tuple                 # (theta0, theta1, dtheta0, dtheta1)
    energy: float             # reduced energy E at the start, J
    kind: str                 # libration | rotation | separatrix
    period: float | None      # measured from the simulation, s
    energy_drift: float       # max |E(t) - E(0)| / |E_sep - E_min|
    t: np.ndarray = field(repr=False, default=None)
    theta1: np.ndarray = field(repr=False, default=None)
    dtheta1: np.ndarray = field(repr=False, default=None)

    def to_json(self) -> dict:
        return {"x0": list(self.x0), "energy": self.energy, "class": self.kind,
                "period_s": self.period, "relative_energy_drift": self.energy_drift}


@dataclass
class PhasePortrait:
    model: str
    params: Params
    p0: float
    arm_locked: bool
    theta_range: tuple
    critical_points: list
    separatrix_energy: float
    minimum_energy: float
    trajectories: list
    small_oscillation: dict
    m_eff: object = field(repr=False, default=None)         # theta1 -> kg m^2
    u_amended: object = field(repr=False, default=None)     # theta1 -> J
    potential: object = field(repr=False, default=None)     # theta1 -> J (U itself)
    integrator: str = ""                                    # what simulated the trajectories

    def energy(self, theta1, dtheta1):
        """Reduced energy E on arrays (broadcast), J."""
        return _reduced_energy(self.m_eff, self.u_amended, theta1, dtheta1)

    def to_json(self) -> dict:
        return {"model": self.model, "parameters": self.params.as_json(), "p0": self.p0,
                "arm_locked": self.arm_locked, "theta1_range": list(self.theta_range),
                "critical_points": self.critical_points, "separatrix_energy": self.separatrix_energy,
                "trajectories": [t.to_json() for t in self.trajectories],
                "small_oscillation": self.small_oscillation, "integrator": self.integrator}


def _theta_function(plant, p0: float = 0.0, arm_locked: bool = False, outputs=range(5)):
    """CasADi Function theta1 -> (m_eff, U_amended, U, U_amended'', h'') with the plant's numbers.

    M depends on theta1 only; h = 1/(2 M00) and U_amended = U + p0^2 h. The curvatures are exact
    (CasADi's AD), so no sympy and no finite difference is needed. With the arm locked the
    reduced inertia is M11 and there is no p0 term. ``outputs`` keeps some of them, in that
    order: a Function of fewer outputs evaluates only what they need, on the same expressions
    (so to the same bits).
    """
    import casadi as ca

    params = plant.params
    th = ca.SX.sym("theta1")
    M = plant.casadi.mass(ca.vertcat(0, th, 0, 0), params.vector())
    U = params.m1 * params.g * params.l1 * (ca.cos(th) - 1)
    h = 1 / (2 * M[0, 0])
    h2 = ca.jacobian(ca.jacobian(h, th), th)
    if arm_locked:
        m_eff, u_am = M[1, 1], U
    else:
        m_eff, u_am = M[1, 1] - M[0, 1] ** 2 / M[0, 0], U + p0 ** 2 * h
    d2 = ca.jacobian(ca.jacobian(u_am, th), th)
    out = [m_eff, u_am, U, d2, h2]
    return ca.Function("reduced", [th], [out[k] for k in outputs])


class _OnArrays:
    """The outputs of a scalar CasADi Function of theta1, evaluated over numpy arrays.

    Converting millions of samples to CasADi's DM and back costs more than evaluating them,
    so the Function, mapped over a block of samples, reads and writes numpy memory through a
    FunctionBuffer. A map is built once per block size (the build grows with the size: hence
    blocks). The last array's outputs are kept: the outputs asked for on one array share one
    evaluation.
    """

    BLOCK = 4096

    def __init__(self, f):
        self.f, self.maps, self.last = f, {}, (None, None)

    def _evaluate(self, flat, outs):
        n = flat.size
        if n not in self.maps:
            self.maps[n] = self.f.map(n).buffer()
        buf, run = self.maps[n]
        buf.set_arg(0, memoryview(flat))
        for k, o in enumerate(outs):
            buf.set_res(k, memoryview(o))
        run()

    def values(self, th):
        if self.last[0] is th:
            return self.last[1]
        arr = np.asarray(th, dtype=float)
        flat = np.ascontiguousarray(arr).ravel()
        outs = [np.empty(flat.size) for _ in range(self.f.n_out())]
        for a in range(0, flat.size, self.BLOCK):
            b = min(a + self.BLOCK, flat.size)
            self._evaluate(flat[a:b], [o[a:b] for o in outs])
        outs = [o.reshape(arr.shape) if arr.shape else float(o[0]) for o in outs]
        self.last = (th, outs)
        return outs

    def output(self, k: int):
        return lambda th: self.values(th)[k]


def p0_limit(plant) -> float:
    """Largest ``|p0|`` for which theta1 = 0 stays a maximum and theta1 = pi a minimum of U_amended.

    U_amended'' = U'' + p0^2 h'' at theta1 = k pi (exact, CasADi's AD). For the paper model
    h'' < 0 at pi: the arm's rotation flattens the well until, at this p0, the hanging
    position turns into a saddle (the pendulum swings outwards); the levels then change
    topology, which this portrait does not draw. Returns inf if there is no such limit.
    """
    f = _theta_function(plant)
    mgl = plant.params.m1 * plant.params.g * plant.params.l1
    limit = math.inf
    for point, sign in ((0.0, -1.0), (math.pi, 1.0)):  # want sign * U_amended'' > 0
        u2 = sign * (-mgl * math.cos(point))
        h2 = sign * float(f(point)[4])
        if h2 < 0:
            limit = min(limit, math.sqrt(max(u2, 0.0) / -h2))
    return limit


def _reduced(plant, p0: float, arm_locked: bool):
    """(m_eff, U_amended, U, NumericModel, U_amended''): vectorized numpy functions of theta1.

    The last is the exact second derivative of the amended potential (CasADi's AD).
    """
    # the energy of every sample needs m_eff and U_amended only: the curvatures would double its cost
    energy = _OnArrays(_theta_function(plant, p0, arm_locked, (0, 1)))
    other = _OnArrays(_theta_function(plant, p0, arm_locked, (2, 3)))
    return energy.output(0), energy.output(1), other.output(0), plant.numeric, other.output(1)


def _reduced_energy(m_eff, u_am, theta1, dtheta1):
    """E = 1/2 m_eff(theta1) dtheta1^2 + U_amended(theta1), J."""
    return 0.5 * m_eff(theta1) * np.asarray(dtheta1) ** 2 + u_am(theta1)


def _crossing_times(t, y, level=0.0, upward=True):
    """Times where y crosses ``level`` (upward or downward), linear interpolation."""
    s = y - level
    idx = np.nonzero((s[:-1] < 0) & (s[1:] >= 0) if upward else (s[:-1] > 0) & (s[1:] <= 0))[0]
    return t[idx] - s[idx] * (t[idx + 1] - t[idx]) / (s[idx + 1] - s[idx])


def _period(t, th, dth, kind, th_start):
    if kind == "libration":
        # Zeros of dtheta1 are the turning points, half a period apart (undamped, the way back
        # is the way there reversed in time); a start at rest is one. Two give a period, so a
        # libration shorter than the run is measured even with a single upward crossing.
        turns = np.sort(np.concatenate([_crossing_times(t, dth, 0.0, upward=True),
                                        _crossing_times(t, dth, 0.0, upward=False),
                                        t[:1] if dth[0] == 0 else []]))
        return float(2 * np.mean(np.diff(turns))) if len(turns) >= 2 else None
    if kind == "rotation":
        turns = np.sign(dth[0] or 1.0) * (th - th_start) / (2 * np.pi)
        # the first upward crossing of each whole turn n = 1, 2, ... (interpolated as in
        # `_crossing_times`): turns start at 0, so every n up to the most reached is crossed,
        # first in the step that ends at the first sample of the running maximum past n
        n = np.arange(1.0, np.floor(np.max(turns)) + 1)
        i = np.searchsorted(np.maximum.accumulate(turns), n) - 1   # turns[i] < n <= turns[i + 1]
        s0, s1 = turns[i] - n, turns[i + 1] - n
        times = np.concatenate([[0.0], t[i] - s0 * (t[i + 1] - t[i]) / (s1 - s0)])
        return float(np.mean(np.diff(times))) if len(times) >= 2 else None
    return None


def _simulate_locked(params, x1, t_final, points):
    from scipy.integrate import solve_ivp

    J = params.I1 + params.m1 * params.l1**2
    mgl = params.m1 * params.g * params.l1
    t = np.linspace(0, t_final, points)
    sol = solve_ivp(lambda _, y: [y[1], (mgl * np.sin(y[0]) - params.b1 * y[1]) / J], (0, t_final), x1,
                    method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t)
    return t, sol.y[0], sol.y[1]


def default_initial_states(phase_minimum_energy, sep, u_am, m_eff):
    """theta1 = pi with energies spanning librations and rotations, and one on the separatrix.

    All start at the hanging position (the minimum of U_amended, which `phase_portrait`
    checks), where E - U_amended(pi) >= 0. The separatrix start has exactly the speed that
    carries the pendulum up to the upright: its energy equals the separatrix's to round-off.
    """
    def speed(E):
        return math.sqrt(max(0.0, 2 * (E - float(u_am(math.pi))) / float(m_eff(math.pi))))

    out = [(math.pi, speed(phase_minimum_energy + frac * (sep - phase_minimum_energy)))
           for frac in (0.1, 0.35, 0.65, 0.9, 1.15, 1.5)]
    out.append((math.pi, speed(sep)))
    return out


# Relative to E_sep - E_min: the round-off of evaluating E (a few 1e-16), with room to spare;
# a start released 1 mrad off the upright is 2.5e-7 below and is a libration.
SEPARATRIX_TOL = 1e-9

# The trajectories' samples (4 float64 states per point and run) must fit in memory.
MAX_SAMPLE_BYTES = 2e9


def phase_portrait(plant="paper", params: Params | None = None, p0: float = 0.0,
                   arm_locked: bool = False, theta_range=(-3 * math.pi, 3 * math.pi),
                   initial_states=None, t_final: float = 5.0, points_per_second: int = 1000,
                   extra_trajectories: int = 0) -> PhasePortrait:
    """Compute the portrait: critical points, separatrix, simulated and classified trajectories.

    Parameters
    ----------
    p0 : arm angular momentum, N m s (ignored with ``arm_locked``)
    theta_range : (lo, hi), rad — the theta1 window of the figures
    initial_states : list of (theta1, dtheta1); default spans librations and rotations
    extra_trajectories : a further grid of about this many starts over the window, for a dense
        portrait (simulated as one batch on the generated C engine)

    The plant runs with zero input (a DC motor then brakes the arm through its back-EMF).
    """
    from furutagen.model.plant import as_plant

    plant = as_plant(plant, params)
    params, model = plant.params, plant.model
    lo, hi = (float(v) for v in theta_range)
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        raise InputError(f"--range must be two finite numbers lo < hi, got {theta_range!r} (empty range)")
    if not math.isfinite(p0):
        raise InputError(f"--p0 must be finite, got {p0!r}")
    if arm_locked and p0 != 0:
        raise InputError("--p0 has no meaning with --arm-locked (the arm does not move)")
    if not (t_final > 0 and math.isfinite(t_final)):
        raise InputError(f"t-final must be > 0, got {t_final!r}")
    if t_final > 1e12:  # the memory check below names the size of anything smaller
        raise InputError(f"t-final = {t_final:g} s is beyond what furutagen simulates")
    if not arm_locked:
        limit = p0_limit(plant)
        if not abs(p0) < limit:
            raise InputError(
                f"--p0 = {p0:g} N m s is out of range: this portrait needs |p0| < {limit:.4g} N m s "
                f"for this plant; beyond it the hanging position theta1 = pi is no longer a minimum "
                f"of the amended potential U + p0^2/(2 M00) (the arm's rotation swings the pendulum "
                f"outwards) and the portrait's levels change topology")
    n_runs = len(initial_states) if initial_states else 7
    if extra_trajectories:
        n_runs += max(1, int(round(math.sqrt(extra_trajectories)))) ** 2  # as _grid_states makes
    points = int(t_final * points_per_second) + 1
    need = 4 * 8.0 * n_runs * points  # (runs, points, 4) float64, what the batch returns
    if need > MAX_SAMPLE_BYTES:
        raise InputError(
            f"{n_runs} trajectories x {points} points need about {need / 1e9:.3g} GB of memory "
            f"(limit {MAX_SAMPLE_BYTES / 1e9:g} GB): lower --t-final or --trajectories")
    m_eff, u_am, U, num, d2u = _reduced(plant, p0, arm_locked)
    grid = np.linspace(-math.pi, math.pi, 4001)
    values = u_am(grid)
    # The portrait's classes assume the separatrix level at the upright and the bottom of the
    # well at the hanging position; the p0 limit guarantees it locally, this check globally.
    sep, e_min = float(u_am(0.0)), float(u_am(math.pi))
    if np.max(values) > sep + 1e-12 * abs(sep - e_min) or np.min(values) < e_min - 1e-12 * abs(sep - e_min):
        raise InputError(f"the amended potential of this plant at p0 = {p0:g} N m s has its extrema "
                         f"away from theta1 = 0 and pi; this portrait cannot be drawn for it")
    crit = []
    for k in range(math.ceil(lo / math.pi - 1e-9), math.floor(hi / math.pi + 1e-9) + 1):
        th = k * math.pi
        d2 = float(d2u(th))
        crit.append({"k": k, "theta1": th, "type": "saddle" if d2 < 0 else "center",
                     "potential": "maximum" if d2 < 0 else "minimum", "energy": float(u_am(th))})
    starts = list(initial_states or default_initial_states(e_min, sep, u_am, m_eff))
    if extra_trajectories:
        starts += _grid_states(extra_trajectories, sep, e_min, m_eff)
    if arm_locked:
        runs = [_simulate_locked(params, [th1, dth1], t_final, points) for th1, dth1 in starts]
        x0s = [(0.0, th1, 0.0, dth1) for th1, dth1 in starts]
        integrator = "scipy DOP853 on the arm-locked pendulum, rtol = atol = 1e-12"
    else:
        x0s, runs, integrator = _simulate_free(plant, p0, num, starts, t_final, points)
    trajectories = []
    scale = sep - e_min
    for x0, (t, th, dth) in zip(x0s, runs):
        E = _reduced_energy(m_eff, u_am, th, dth)
        E0 = float(E[0])
        # the class is the start's energy level; "separatrix" only within round-off of it
        kind = ("separatrix" if abs(E0 - sep) <= SEPARATRIX_TOL * scale
                else "libration" if E0 < sep else "rotation")
        trajectories.append(Trajectory(x0, E0, kind, _period(t, th, dth, kind, x0[1]),
                                       float(np.max(np.abs(E - E0)) / scale), t, th, dth))
    small = _small_oscillation(plant, p0, arm_locked, m_eff, d2u, num)
    return PhasePortrait(model, params, float(p0), arm_locked, (lo, hi), crit, sep, e_min,
                         trajectories, small, m_eff, u_am, U, integrator)


def _grid_states(n: int, sep: float, e_min: float, m_eff) -> list:
    """About n starts on a (theta1, dtheta1) grid covering librations and rotations."""
    side = max(1, int(round(math.sqrt(n))))
    vmax = 1.3 * math.sqrt(2 * (sep - e_min) / float(m_eff(math.pi)))
    ths = np.linspace(-math.pi, math.pi, side, endpoint=False) + math.pi / side
    vs = np.linspace(-vmax, vmax, side)
    return [(float(a), float(v)) for a in ths for v in vs]


def _simulate_free(plant, p0, num, starts, t_final, points):
    """Full 4-state runs from (theta1, dtheta1) starts at arm momentum p0.

    One batch on the generated C engine (DOPRI5, tol 1e-10); without a C toolchain, CVODES
    through CasADi one run at a time.
    """
    from furutagen.core.errors import ToolchainError

    x0s = []
    for th1, dth1 in starts:
        M = num.M(np.array([0.0, th1]))
        x0s.append((0.0, float(th1), float((p0 - M[0, 1] * dth1) / M[0, 0]), float(dth1)))
    try:
        from furutagen.sim.batch import simulate_batch

        r = simulate_batch(x0s, plant=plant, u="zero", t_final=t_final, points=points, method="dopri",
                           rtol=1e-10, atol=1e-10, with_energy=False)
        return (x0s, [(r.t, r.x[i, :, 1], r.x[i, :, 3]) for i in range(len(x0s))],
                "the generated C's DOPRI5 (one batch), rtol = atol = 1e-10")
    except ToolchainError:
        pass
    from furutagen.sim.simulation import simulate

    runs = []
    for x0 in x0s:
        r = simulate(plant, x0, "zero", t_final, points, engine="cvodes", rtol=1e-12, atol=1e-12)
        runs.append((r.t, r.x[:, 1], r.x[:, 3]))
    return x0s, runs, "CVODES through CasADi (no C toolchain here), rtol = atol = 1e-12"


def _small_oscillation(plant, p0, arm_locked, m_eff, d2u, num):
    """Period of a 1 mrad oscillation about the hanging position, measured, against 2 pi / omega.

    omega^2 = U_amended''(pi) / m_eff(pi), the curvature exact (``d2u``). An overdamped
    pendulum does not oscillate: the measured period and the difference are then None.
    """
    from furutagen.sim.simulation import simulate

    params = plant.params
    omega = math.sqrt(float(d2u(math.pi)) / float(m_eff(math.pi)))
    amplitude, t_final = 1e-3, 10 * 2 * math.pi / omega
    points = 20001
    if arm_locked:
        t, th, dth = _simulate_locked(params, [math.pi + amplitude, 0.0], t_final, points)
    else:
        M = num.M(np.array([0.0, math.pi + amplitude]))
        r = simulate(plant, (0.0, math.pi + amplitude, p0 / M[0, 0], 0.0), "zero", t_final,
                     points, engine="cvodes", rtol=1e-12, atol=1e-14)
        t, th, dth = r.t, r.x[:, 1], r.x[:, 3]
    measured = _period(t, th, dth, "libration", math.pi)
    linear = 2 * math.pi / omega
    out = {"amplitude_rad": amplitude, "measured_period_s": measured,
           "linearized_period_s": linear, "omega_rad_s": omega,
           "relative_difference": None if measured is None else abs(measured - linear) / linear}
    if not arm_locked and p0 == 0:
        # the full 4-state linearization at hanging (CasADi's exact Jacobian of the dynamics)
        A, _ = plant.casadi.linear([0.0, math.pi, 0.0, 0.0], 0.0, plant.params.vector())
        w = max(abs(z.imag) for z in np.linalg.eigvals(np.array(A)))
        out["linearize_omega_rad_s"] = float(w)
    return out
