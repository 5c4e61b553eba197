"""The paper's printed equations as data, and the errata found by comparing them with the derivation.

The strings below are typed in from the seed paper exactly as printed (including its slips);
they are the only hand-entered mathematics in furutagen. Every erratum is *computed*: the
printed form minus the derived one, simplified; a non-zero difference is reported with the
equation number. The modelling note (the omitted rotational energy of the pendulum about the
vertical) is computed the same way, from the ``rigid`` model's kinetic energy minus the
``paper`` model's.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from furutagen.model import symbols as S
from furutagen.model.derivation import derive

# Each entry: (paper equation, step of the derivation it states, printed right-hand side(s)).
PRINTED = {
    "11-13": ["L0*cos(theta0) - l1*sin(theta1)*sin(theta0)",
              "L0*sin(theta0) + l1*sin(theta1)*cos(theta0)",
              "l1*cos(theta1)"],
    "17-19": ["-dtheta0*L0*sin(theta0) - l1*(dtheta0*sin(theta1)*cos(theta0)"
              " + dtheta1*cos(theta1)*sin(theta0))",
              "dtheta0*L0*cos(theta0) + l1*(dtheta1*cos(theta1)*cos(theta0)"
              " - dtheta0*sin(theta1)*sin(theta0))",
              "-dtheta1*l1*sin(theta1)"],
    "21-23": ["dtheta0**2*L0**2*sin(theta0)**2 - 2*(dtheta0*L0*sin(theta0))*(l1*(dtheta0*sin(theta1)"
              "*cos(theta0) + dtheta1*cos(theta1)*sin(theta0))) + l1**2*(dtheta0*sin(theta1)"
              "*cos(theta0) + dtheta1*cos(theta1)*sin(theta0))**2",
              "dtheta0**2*L0**2*cos(theta0)**2 + 2*(dtheta0*L0*cos(theta0))*(l1*(dtheta1*cos(theta1)"
              "*cos(theta0) - dtheta0*sin(theta1)*sin(theta0))) + l1**2*(dtheta1*cos(theta1)"
              "*cos(theta0) - dtheta0*sin(theta1)*sin(theta0))**2",
              "dtheta1**2*l1**2*sin(theta1)**2"],
    "24": ["L0**2*dtheta0**2 + l1**2*(dtheta1**2 + dtheta0**2*sin(theta1)**2)"
           " + 2*L0*l1*m1*dtheta0*dtheta1*cos(theta1)"],
    "5": ["I0*dtheta0**2/2"],
    "6": ["m1*({V2})/2 + I1*dtheta1**2/2"],
    "27": ["I0*dtheta0**2/2 + I1*dtheta1**2/2 + m1*(L0**2*dtheta0**2 + l1**2*(dtheta1**2"
           " + dtheta0**2*sin(theta1)**2) + 2*L0*l1*m1*dtheta0*dtheta1*cos(theta1))/2"],
    "10": ["m1*g*l1*(cos(theta1) - 1)"],
    "29": ["I0*dtheta0**2/2 + I1*dtheta1**2/2 + L0**2*m1*dtheta0**2/2 + l1**2*m1*dtheta1**2/2"
           " + l1**2*m1*dtheta0**2*sin(theta1)**2/2 + L0*l1*m1*dtheta0*dtheta1*cos(theta1)"
           " + m1*g*l1*(1 - cos(theta1))"],
    "32": ["I0*ddtheta0 + L0**2*m1*ddtheta0 + l1**2*m1*(ddtheta0*sin(theta1)**2"
           " + 2*dtheta0*dtheta1*sin(theta1)*cos(theta1))"
           " + L0*l1*m1*(ddtheta1*cos(theta1) - dtheta1**2*sin(theta1))"],
    "33": ["I1*ddtheta1 + l1**2*m1*ddtheta1 + L0*l1*m1*ddtheta0*cos(theta1)"
           " - l1**2*m1*dtheta0**2*sin(theta1)*cos(theta1) - m1*g*l1*sin(theta1)"],
    "35 M": ["I0 + m1*L0**2 + l1**2*m1*sin(theta1)**2", "L0*l1*m1*cos(theta1)",
             "L0*l1*m1*cos(theta1)", "I1 + m1*l1**2"],
    "35 C_seed": ["2*l1**2*m1*sin(theta1)*cos(theta1)*dtheta1", "-L0*l1*m1*sin(theta1)*dtheta1",
                  "-l1**2*m1*sin(theta1)*cos(theta1)*dtheta0", "0"],
    "35 G": ["0", "-g*l1*m1*sin(theta1)"],
}


@dataclass(frozen=True)
class Erratum:
    """A computed difference between the paper as printed and the derivation."""

    eq: str
    difference: object   # sympy expression (printed - derived), per component
    note: str

    def __str__(self) -> str:
        return self.note


def printed(eq: str):
    """The paper's printed equation ``eq`` as a sympy Matrix (one row per component)."""
    ns = S.names_namespace()
    texts = PRINTED[eq]
    if eq == "6":  # eq. (6) is stated with the speed of eq. (24) left symbolic
        texts = [t.replace("{V2}", str(derive("paper").step("24").expr)) for t in texts]
    return sp.Matrix([sp.sympify(t, locals=ns) for t in texts])


def _components(expr):
    return sp.Matrix(expr).reshape(len(expr), 1) if isinstance(expr, sp.MatrixBase) else sp.Matrix([expr])


def differences(eq: str, model: str = "paper") -> sp.Matrix:
    """Printed minus derived for equation ``eq``, each component simplified."""
    derived = _components(derive(model).step(eq).expr)
    return (printed(eq) - derived).applyfunc(lambda e: sp.simplify(sp.expand(e)))


def _component_label(eq: str, i: int, n: int) -> str:
    """``("21-23", 0, 3) -> "eq. (21)"``; ``("35 M", 1, 4) -> "eq. (35) M[0,1]"``."""
    if n == 1:
        return f"eq. ({eq})"
    first, _, last = eq.partition("-")
    if last and first.isdigit():
        return f"eq. ({int(first) + i})"
    number, _, name = eq.partition(" ")
    index = f"[{i // 2},{i % 2}]" if n == 4 else f"[{i}]"
    return f"eq. ({number}) {name}{index}"


def _describe(eq: str, diff: sp.Matrix) -> str:
    parts = [f"{_component_label(eq, i, len(diff))} as printed minus as derived = "
             f"{S.unicode(sp.factor(d))}" for i, d in enumerate(diff) if d != 0]
    return "; ".join(parts)


def find_errata() -> list[Erratum]:
    """Compare every printed equation with the paper-model derivation, then note what `rigid` adds."""
    found = []
    for eq in PRINTED:
        diff = differences(eq, "paper")
        if any(d != 0 for d in diff):
            found.append(Erratum(eq, sp.ImmutableMatrix(diff), _describe(eq, diff)))
    missing = sp.factor(sp.simplify(derive("rigid").step("27").expr - derive("paper").step("27").expr))
    if missing != 0:
        found.append(Erratum(
            "6", sp.ImmutableMatrix([missing]),
            "modelling note: the paper's pendulum energy (6) keeps only 1/2 I1 θ̇₁²; the full rigid "
            f"body adds {S.unicode(missing)} (rotation of the pendulum about the vertical), which is "
            "why the equations differ from a multibody (CAD) simulation with real inertia"))
    return found
