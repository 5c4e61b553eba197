"""The one place where furutagen's sympy symbols are made, with their fixed orderings.

Plain symbols (no assumptions) so that ``sympy.sympify`` of an exported expression gives
back exactly these symbols. Time-dependent coordinates ``theta0(t)``, ``theta1(t)`` are used
during the derivation only; `to_plain` replaces them (and their derivatives) by the plain
symbols ``theta0, dtheta0, ddtheta0, ...``.
"""
from __future__ import annotations

import sympy as sp

from furutagen.model.params import KNOWN_NAMES, PARAM_NAMES

t = sp.Symbol("t")

#: Generalized coordinates, velocities, accelerations: (theta0, theta1), rad, rad/s, rad/s^2.
q = sp.symbols("theta0 theta1")
dq = sp.symbols("dtheta0 dtheta1")
ddq = sp.symbols("ddtheta0 ddtheta1")
#: Actuator torque on the arm, N m.
tau = sp.Symbol("tau")
#: Input in the actuator's unit (torque source: N m; DC motor: V), after saturation.
u = sp.Symbol("u")

#: Parameter symbols in `PARAM_NAMES` order.
params = tuple(sp.Symbol(name) for name in PARAM_NAMES)


class _ParameterSymbols(dict):
    """name -> Symbol: `PARAM_NAMES`, and the extra links' names (``l2``, ``m3`` ...) on first use."""

    def __missing__(self, name):
        if name not in KNOWN_NAMES:
            raise KeyError(name)
        self[name] = sp.Symbol(name)
        return self[name]


P = _ParameterSymbols(zip(PARAM_NAMES, params))


def parameter_symbols(names) -> tuple:
    """The Symbols of ``names`` (e.g. `furutagen.model.params.Params.names`), in that order."""
    return tuple(P[n] for n in names)

#: Coordinates as functions of time, for differentiating positions and the Lagrangian.
q_of_t = tuple(sp.Function(str(s))(t) for s in q)


def coordinate_symbols(n: int):
    """(q, dq, ddq) for an n-joint chain: theta0.., dtheta0.., ddtheta0.. (the first two are `q`...)."""
    names = [f"theta{i}" for i in range(n)]
    return (tuple(sp.Symbol(s) for s in names),
            tuple(sp.Symbol("d" + s) for s in names),
            tuple(sp.Symbol("dd" + s) for s in names))


def to_plain(expr):
    """Replace theta_i(t) and its first two time derivatives by plain symbols."""
    subs = {}
    for f, ds, dds in zip(q_of_t, dq, ddq):
        subs[f.diff(t, 2)] = dds
        subs[f.diff(t)] = ds
    out = expr.subs(subs)  # derivatives first (dict order), then the functions themselves
    return out.subs(dict(zip(q_of_t, q)))


def names_namespace() -> dict:
    """The name -> symbol table that `sympy.sympify` needs to parse exported expressions."""
    chain_q, chain_dq, chain_ddq = coordinate_symbols(5)   # up to 4 links
    table = {str(s): s for s in (*chain_q, *chain_dq, *chain_ddq, tau, u,
                                 *parameter_symbols(KNOWN_NAMES))}
    return table


# Display names: dot notation for time derivatives, subscripts for indices.
_LATEX = {
    **{s: rf"\theta_{{{i}}}" for i, s in enumerate(q)},
    **{s: rf"\dot{{\theta}}_{{{i}}}" for i, s in enumerate(dq)},
    **{s: rf"\ddot{{\theta}}_{{{i}}}" for i, s in enumerate(ddq)},
    P["L0"]: "L_{0}", P["l1"]: "l_{1}", P["L1"]: "L_{1}", P["m1"]: "m_{1}",
    P["I0"]: "I_{0}", P["I1"]: "I_{1}", P["I1n"]: "I_{1n}", P["I1r"]: "I_{1r}",
    P["b0"]: "b_{0}", P["b1"]: "b_{1}", P["g"]: "g", tau: r"\tau", u: "u",
    P["fc0"]: "f_{c0}", P["fc1"]: "f_{c1}", P["v_eps"]: r"v_{\varepsilon}", P["Rm"]: "R_{m}",
    P["km"]: "k_{m}", P["Kg"]: "K_{g}", P["eta"]: r"\eta", P["u_max"]: r"u_{\max}",
}

_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_UNICODE = {
    **{s: "θ" + str(i).translate(_SUB) for i, s in enumerate(q)},
    **{s: "θ̇" + str(i).translate(_SUB) for i, s in enumerate(dq)},
    **{s: "θ̈" + str(i).translate(_SUB) for i, s in enumerate(ddq)},
    **{s: s.name[0] + s.name[1:].translate(_SUB) for s in params[:11] if s.name != "g"},
    P["fc0"]: "fc₀", P["fc1"]: "fc₁",      # as a chain's fc₂ .. (the derive text said fc0 beside fc₂)
    P["v_eps"]: "v_ε", P["eta"]: "η",
    tau: "τ",
}
# the further joints and links of a rotary chain (theta2 .., l2 ..)
for _i, (_q, _dq, _ddq) in enumerate(zip(*coordinate_symbols(5))):
    _UNICODE.setdefault(_q, "θ" + str(_i).translate(_SUB))
    _UNICODE.setdefault(_dq, "θ̇" + str(_i).translate(_SUB))
    _UNICODE.setdefault(_ddq, "θ̈" + str(_i).translate(_SUB))
for _name in KNOWN_NAMES[len(PARAM_NAMES):]:
    _head = _name.rstrip("0123456789nr") if _name[-1] in "nr" else _name.rstrip("0123456789")
    _UNICODE.setdefault(P[_name], _head + _name[len(_head):].translate(_SUB))


def latex(expr) -> str:
    """LaTeX with dot notation for time derivatives (``\\dot{\\theta}_{0}``)."""
    return sp.latex(expr, symbol_names=_LATEX)


def unicode(expr) -> str:
    """One-line readable unicode (θ₀, θ̇₁, L₀ ...)."""
    text = sp.sstr(expr.xreplace({s: sp.Symbol(n) for s, n in _UNICODE.items()}))
    return text.replace("**2", "²").replace("**", "^").replace("*", "·")
