"""The TVLQR gain schedule as C tables: renders the tables it is given (it designs nothing).

``render_gain_schedule(schedule)`` takes the plain data of `furutagen.control.tvlqr.GainSchedule`
(``dt``, ``x_nom`` (M+1, 4), ``u_nom`` (M,), ``K`` (M, 4), ``K_final`` (4,)) and returns
``{PREFIX.h, PREFIX.c}``: const tables and ``double PREFIX_u(long j, const double *x)``, the same
law as `furutagen.control.tvlqr.TrajectoryController` (C99, libm only, no allocation).
"""
from __future__ import annotations

import numpy as np

from furutagen.codegen import render_template, template_text, check_prefix


def _num(v: float) -> str:
    return repr(float(v))


def render_gain_schedule(schedule, prefix: str = "furuta_tvlqr", unit: str = "V") -> dict[str, str]:
    """The C files of ``schedule`` (any object with dt, x_nom, u_nom, K, K_final): name -> text."""
    prefix = check_prefix(prefix)
    K = np.asarray(schedule.K, dtype=float)
    x_nom = np.asarray(schedule.x_nom, dtype=float)
    u_nom = np.asarray(schedule.u_nom, dtype=float)
    m = len(u_nom)
    if K.shape != (m, 4) or x_nom.shape != (m + 1, 4) or m < 1:
        raise ValueError(f"a gain schedule needs K (M, 4), x_nom (M+1, 4), u_nom (M,); got {K.shape}, "
                         f"{x_nom.shape}, {u_nom.shape}")
    rows = lambda a: ",\n".join("  { " + ", ".join(_num(v) for v in r) + " }" for r in a)  # noqa: E731
    context = {"prefix": prefix, "upper": prefix.upper(), "guard": prefix.upper() + "_H", "samples": m,
               "dt": _num(schedule.dt), "unit": unit, "K": rows(K), "x_nom": rows(x_nom),
               "u_nom": ",\n".join("  " + _num(v) for v in u_nom),
               "K_final": ", ".join(_num(v) for v in np.asarray(schedule.K_final, dtype=float))}
    return {f"{prefix}.h": render_template(template_text("furuta_tvlqr.h"), context),
            f"{prefix}.c": render_template(template_text("furuta_tvlqr.c"), context)}
