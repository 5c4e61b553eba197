"""``furutagen reproduce``: every step of the paper, as one Markdown report with its figures.

Each section is a function ``(Context) -> str`` (Markdown); it may write figures into the
output folder. `SECTIONS` lists them in the paper's order; the report is written last,
atomically, so a failure never leaves a half-written ``report.md``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .files import prepare_dir, write_text
from .params import Params


@dataclass
class Context:
    out: Path
    params: Params
    model: str
    progress: Callable[[str], None]


def _derivation(ctx: Context) -> str:
    from . import export
    from .derivation import derive

    lines = ["## 1. Euler–Lagrange derivation (paper §5)", "",
             "Generalized coordinates $q = (\\theta_0, \\theta_1)$, $\\theta_1 = 0$ upright. "
             "Each step is derived with sympy from the kinematics (rotations of arm and pendulum), "
             "not typed in.", ""]
    for model in ("paper", "rigid"):
        ctx.progress(f"  deriving the {model} model")
        deriv = derive(model)
        lines += [f"### Model `{model}`", ""]
        for label, eq in export.latex_equations(deriv, steps=(model == "paper")):
            lines += [f"**{label}**", "", "$$" + eq + "$$", ""]
    return "\n".join(lines)


def _errata(ctx: Context) -> str:
    from . import symbols as S
    from .errata import PRINTED, find_errata

    errata = find_errata()
    lines = ["## 2. Errata in the paper", "",
             f"The paper's printed equations ({', '.join(f'({k})' for k in PRINTED)}) were typed in "
             "and compared with the derivation; each difference below is computed "
             "(printed minus derived, simplified).", ""]
    for e in errata:
        nonzero = [d for d in e.difference if d != 0]
        lines.append(f"- **eq. ({e.eq})**: {e.note}")
        lines += [f"  $${S.latex(d)}$$" for d in nonzero]
    lines.append("")
    lines.append(f"{len(errata)} errata found; every other printed equation agrees with the derivation.")
    return "\n".join(lines)


def _crosscheck(ctx: Context) -> str:
    from .crosscheck import QUANTITIES, check

    lines = ["## 3. Pinocchio cross-check (the paper's CAD/multibody validation)", "",
             "The prototype's URDF (`furutagen urdf`) plays the CAD model and Pinocchio the "
             "multibody tool. Max abs errors at 100 seeded random states "
             "(q in [−π, π], q̇ in [−10, 10] rad/s):", ""]
    lines.append("| model | comparison | " + " | ".join(QUANTITIES) + " |")
    lines.append("|---|---|" + "---|" * len(QUANTITIES))
    verdicts = [""]
    for model in ("paper", "rigid"):
        ctx.progress(f"  checking the {model} model against Pinocchio")
        result = check(model, ctx.params)
        for c in result.comparisons:
            lines.append(f"| {model} | {c['a']} vs {c['b']} | "
                         + " | ".join(f"{c['max_abs_error'][q]:.1e}" for q in QUANTITIES) + " |")
        status = "passed" if result.passed else "FAILED: " + "; ".join(result.failures)
        verdicts.append(f"- *{model}*: {status} (tol {result.tol:g}). " + " ".join(result.warnings))
    lines += verdicts + [""]
    lines.append("Damping is not applied by Pinocchio's ABA, so the conservative terms are compared.")
    return "\n".join(lines)


SECTIONS: list[tuple[str, Callable[[Context], str]]] = [
    ("derivation", _derivation),
    ("errata", _errata),
    ("Pinocchio cross-check", _crosscheck),
]


def reproduce(out_dir: str | Path = "results", params: Params | None = None, model: str = "paper",
              progress: Callable[[str], None] = lambda msg: None) -> Path:
    """Run every section and write ``out_dir/report.md``; returns its path."""
    from .params import PRESETS

    out = prepare_dir(out_dir)
    ctx = Context(out, params or PRESETS["paper"], model, progress)
    parts = ["# furutagen: reproduction of *Dynamic Modeling and Simulation of an Underactuated System*",
             "", f"Model `{model}`; parameters: " +
             ", ".join(f"{k} = {v:g}" for k, v in ctx.params.as_dict().items()), ""]
    for i, (name, section) in enumerate(SECTIONS, 1):
        progress(f"[{i}/{len(SECTIONS)}] {name}")
        parts.append(section(ctx))
        parts.append("")
    return write_text(out / "report.md", "\n".join(parts))
