"""Exports for control toolchains: a python-control ``NonlinearIOSystem`` of the plant and the
CasADi functions serialised as ``.casadi`` files (for CasADi and acados users).

The linearisation about an equilibrium is `furutagen.analysis.linearization.Equilibrium.to_statespace`;
this module gives the nonlinear plant around it. Both read the same CasADi graph
(``plant.casadi``) as every other engine: the input is saturated at ``u_max`` inside it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

STATES = ("theta0", "theta1", "dtheta0", "dtheta1")


def nonlinear_iosystem(plant, name: str = "furuta"):
    """The plant as a python-control ``NonlinearIOSystem`` (continuous time).

    Parameters
    ----------
    plant : a `furutagen.model.plant.Plant` (its parameters are frozen into the system)
    name : the system's name

    Returns
    -------
    control.NonlinearIOSystem — states x = (theta0, theta1, dtheta0, dtheta1) in rad, rad/s
    (theta1 = 0 upright); input ``u`` in the actuator's unit (N m, or V with a motor), saturated
    at ``u_max``; outputs (theta0, theta1), the encoder angles. ``updfcn(t, x, u, params)`` is
    ``plant.casadi.fd(x, u, p)``.
    """
    try:
        import control
    except ImportError:
        raise ImportError("nonlinear_iosystem needs python-control: pip install 'furutagen[control]'") from None
    from furutagen.model.plant import as_plant

    plant = as_plant(plant)
    fd = plant.casadi.fd
    p = np.array(plant.params.vector(), dtype=float)

    def updfcn(t, x, u, params):
        u0 = float(np.asarray(u, dtype=float).reshape(-1)[0])
        return np.array(fd(np.asarray(x, dtype=float), u0, p), dtype=float).reshape(-1)

    def outfcn(t, x, u, params):
        return np.asarray(x, dtype=float)[:2]

    return control.nlsys(updfcn, outfcn, name=name, states=list(STATES), inputs=["u"],
                         outputs=list(STATES[:2]))


def casadi_functions(plant) -> dict:
    """name -> ``casadi.Function`` of the plant's model (fd, residual, jac, mass, coriolis, gravity,
    energy, linear, actuator), named ``furuta_<name>``, inputs in the fixed order ``(x, [xdot,] u, p)``."""
    from furutagen.model.plant import as_plant

    plant = as_plant(plant)
    return {f.name()[len("furuta_"):]: f for f in plant.casadi.functions()}


def save_casadi(plant, out_dir) -> list[Path]:
    """Write every function of `casadi_functions` to ``out_dir/furuta_<name>.casadi``
    (``casadi.Function.save``; read back with ``casadi.Function.load``). Returns the paths."""
    import tempfile

    from furutagen.core.files import write_folder

    files = {}
    with tempfile.TemporaryDirectory() as tmp:   # CasADi writes its own format to a file
        for _name, f in sorted(casadi_functions(plant).items()):
            path = Path(tmp) / f"{f.name()}.casadi"
            f.save(str(path))
            files[path.name] = path.read_bytes()
    return write_folder(out_dir, files)
