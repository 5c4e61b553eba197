"""``furutagen check``: the hand derivation, the generic URDF derivation and Pinocchio, compared.

The paper validates its equations against a CAD model in a multibody tool; here the URDF
plays the CAD model and Pinocchio the multibody tool. At seeded random states
(q in [-pi, pi], dq in [-10, 10], tau in [-1, 1]) each pair of backends is compared on
M, C, C dq, G and the forward dynamics. Pinocchio's ABA does not apply joint damping, so the
conservative terms are compared (D = 0 everywhere).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from furutagen.core.errors import InputError
from furutagen.model.multibody import PinocchioModel
from furutagen.model.params import Params

QUANTITIES = ("M", "C", "Cdq", "G", "ddq")


@dataclass
class CheckResult:
    """Outcome of `check`: ``comparisons`` is a list of ``{a, b, max_abs_error: {M, C, Cdq, G, ddq}}``."""

    passed: bool
    tol: float
    samples: int
    seed: int
    model: str
    urdf: str
    ran: list
    comparisons: list
    failures: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)


def physical_inertia_warnings(robot) -> list[str]:
    """Links whose principal moments break the triangle inequality (not a physical body)."""
    out = []
    for name, inertial in robot.inertials.items():
        ixx, ixy, ixz, iyy, iyz, izz = inertial.inertia
        eig = np.linalg.eigvalsh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
        tol = 1e-12 * max(1e-30, eig.max())
        if eig.min() < -tol or any(eig[i] > eig[(i + 1) % 3] + eig[(i + 2) % 3] + tol for i in range(3)):
            out.append(f"link {name!r}: principal inertias {np.round(eig, 12).tolist()} break the "
                       "triangle inequality: not a physical rigid body (the paper model's implicit "
                       "inertia is like this)")
    return out


def _max_errors(a, b, states) -> dict:
    err = dict.fromkeys(QUANTITIES, 0.0)
    for q, dq, tau in states:
        values = {
            "M": (a.M(q), b.M(q)), "C": (a.C(q, dq), b.C(q, dq)),
            "Cdq": (a.Cdq(q, dq), b.Cdq(q, dq)), "G": (a.G(q), b.G(q)),
            "ddq": (a.forward(q, dq, tau, damping=False), b.forward(q, dq, tau, damping=False)),
        }
        for k, (x, y) in values.items():
            err[k] = max(err[k], float(np.max(np.abs(np.asarray(x) - np.asarray(y)))))
    return err


def _round_off_scale(model, states) -> str:
    """What round-off alone gives at these states: ``eps cond(M) |ddq|`` (`tol` is absolute)."""
    cond = ddq = 0.0
    for q, dq, tau in states:
        cond = max(cond, float(np.linalg.cond(model.M(q))))
        ddq = max(ddq, float(np.max(np.abs(model.forward(q, dq, tau)))))
    return (f"for scale: cond(M) up to {cond:.3g} and |ddq| up to {ddq:.3g} at these states, so "
            f"round-off alone gives errors in ddq of about {np.finfo(float).eps * cond * ddq:.2g}; "
            "tol is absolute")


def check(plant="paper", params: Params | None = None, urdf_text: str | None = None,
          urdf_source: str | None = None, samples: int = 100, seed: int = 0,
          tol: float = 1e-10) -> CheckResult:
    """Compare (a) the hand model, (b) the generic URDF derivation, (c) Pinocchio on the URDF.

    Without ``urdf_text`` the prototype's URDF is written for the plant's model and parameters
    (for the paper preset it equals the committed ``urdf/furuta_<model>.urdf``). With a URDF, its
    own masses, lengths and inertias are used throughout: (a) runs only when the URDF has the
    prototype's shape, with the parameters read back from it.
    """
    from furutagen.model.chain import chain_model
    from furutagen.model.derivation import derive
    from furutagen.model.numeric import NumericModel
    from furutagen.model.plant import as_plant
    from furutagen.model.urdf import is_prototype_shape, params_from_urdf, parse_urdf

    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= 100_000:
        raise InputError(f"--samples must be an integer in [1, 100000], got {samples!r}")
    if not (tol > 0 and np.isfinite(tol)):
        raise InputError(f"--tol must be a positive number, got {tol!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {seed!r}")
    plant = as_plant(plant, params)
    params, model = plant.params, plant.model
    if urdf_text is None and plant.urdf_text is not None:
        urdf_text = plant.urdf_text
    from_file = urdf_text is not None
    if urdf_text is None:
        urdf_text = plant.urdf
        urdf_source = urdf_source or f"prototype URDF ({model} model, written from the parameters)"
    robot = parse_urdf(urdf_text, urdf_source or "URDF")

    backends = {}
    if is_prototype_shape(robot):
        hand_model, hand_params = model, params
        if from_file:  # the URDF's own bodies; its pendulum inertia says which hand model it is
            hand_params = params_from_urdf(robot, params.g)
            hand_model = "paper" if hand_params.I1n == 0 and hand_params.I1r == 0 else "rigid"
        backends["hand"] = NumericModel(derive(hand_model).dynamics, hand_params)
    backends["urdf"], backend_note = chain_model(robot, params.g)
    backends["pinocchio"] = PinocchioModel(urdf_text, params.g)
    n = backends["urdf"].n
    if backends["pinocchio"].n != n:
        raise InputError(f"Pinocchio reads {backends['pinocchio'].n} joints, furutagen {n}")

    rng = np.random.default_rng(seed)
    states = [(rng.uniform(-np.pi, np.pi, n), rng.uniform(-10, 10, n), rng.uniform(-1, 1))
              for _ in range(samples)]
    names = list(backends)
    comparisons, failures = [], []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            err = _max_errors(backends[a], backends[b], states)
            comparisons.append({"a": a, "b": b, "max_abs_error": err})
            failures += [f"{k}: {a} vs {b} max abs error {v:.3g} > tol {tol:g}"
                         for k, v in err.items() if not v <= tol]
    notes = ["damping is not applied by Pinocchio's ABA: the conservative terms are compared (D = 0)",
             backend_note]
    if failures:
        notes.append(_round_off_scale(backends["pinocchio"], states))
    if "hand" not in backends:
        notes.append("the URDF does not have the prototype's shape (arm about the vertical, pendulum "
                     "about the arm): only the generic derivation against Pinocchio was compared")
    return CheckResult(passed=not failures, tol=tol, samples=samples, seed=seed, model=model,
                       urdf=urdf_source or "URDF", ran=[f"{c['a']} vs {c['b']}" for c in comparisons],
                       comparisons=comparisons, failures=failures,
                       warnings=physical_inertia_warnings(robot), notes=notes)


def format_table(result: CheckResult) -> str:
    """Readable table: one row per comparison, one column per quantity."""
    head = f"{'comparison':<22}" + "".join(f"{q:>11}" for q in QUANTITIES)
    rows = [head, "-" * len(head)]
    for c in result.comparisons:
        rows.append(f"{c['a'] + ' vs ' + c['b']:<22}"
                    + "".join(f"{c['max_abs_error'][q]:>11.2e}" for q in QUANTITIES))
    lines = [f"furutagen check — model {result.model!r}, {result.urdf}",
             f"{result.samples} seeded random states (seed {result.seed}); max abs errors:", "",
             *rows, ""]
    lines += [f"note: {n}" for n in result.notes]
    lines += [f"warning: {w}" for w in result.warnings]
    lines.append(f"PASSED (all errors <= {result.tol:g})" if result.passed
                 else "FAILED:\n" + "\n".join(f"  {f}" for f in result.failures))
    return "\n".join(lines) + "\n"
