"""`Plant`: the mechanics plus actuator, friction and input limit, resolved once at the edge.

Every job (simulate, linearize, phase, check, codegen, sweep, reproduce, control, identify)
takes a `Plant` instead of a model name, as Pinocchio's algorithms take a model and
python-control's functions take a system object. The full equations are

    M(q) ddq + C(q, dq) dq + G(q) = B tau - D dq - Fc(dq),
    Fc(dq) = (fc0 tanh(dtheta0 / v_eps), fc1 tanh(dtheta1 / v_eps)),
    tau = sat(u)                                     (actuator "torque", u in N m)
    tau = eta Kg km (sat(u) - Kg km dtheta0) / Rm    (actuator "dcmotor", u in V)

with ``sat(u) = clip(u, -u_max, u_max)``. The DC motor's armature inductance is neglected
(its electrical time constant, about 0.1 ms on small motors, is far below the mechanics').
Friction and the motor never enter ``C``: ``dM/dt - 2C`` stays skew-symmetric.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from furutagen.core.errors import InputError
from furutagen.model.params import ACTUATORS, MAX_LINKS, PRESET_INFO, Params

MODELS = ("paper", "rigid")


class DeferredDynamics:
    """The hand-derived `Dynamics` of ``model`` for a rotary chain of ``n_links`` links (1: the
    single pendulum), derived (sympy) on first use of an attribute.

    ``model`` and ``n`` (joints, ``n_links + 1``) are known without deriving, so a plant can be
    resolved, validated and simulated from the model cache (`furutagen.model.modelcache`)
    without importing sympy.
    """

    def __init__(self, model: str, n_links: int = 1):
        self.model = model
        self.n_links = n_links
        self.n = n_links + 1
        self._dynamics = None

    @property
    def derived(self) -> bool:
        return self._dynamics is not None

    def get(self):
        if self._dynamics is None:
            from furutagen.model.rotary_chain import derive_chain

            self._dynamics = derive_chain(self.n_links, self.model)
        return self._dynamics

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_dynamics", "n_links", "n", "model"):
            raise AttributeError(name)
        return getattr(self.get(), name)

    def __repr__(self) -> str:
        return f"DeferredDynamics({self.model!r}, n_links={self.n_links}, derived={self.derived})"


@dataclass(frozen=True, eq=False)
class Plant:
    """A resolved plant (see the module docstring).

    Attributes
    ----------
    dynamics : Dynamics or DeferredDynamics
        The mechanics (``paper``/``rigid`` hand derivation or a URDF chain), symbolic in the
        parameter symbols (hand models) or numeric (URDF). `make_plant` gives a
        `DeferredDynamics`: the derivation runs on first use of its expressions.
    params : Params
        Every value: mechanics (used by the hand models), friction, motor, limit.
    actuator : "torque" or "dcmotor"
    preset : the base preset's name
    urdf_text : the URDF the mechanics came from (None for the hand models)
    warnings : messages about the parameters worth telling the user (kept inertias ...)
    """

    dynamics: object
    params: Params
    actuator: str = "torque"
    preset: str = "paper"
    urdf_text: str | None = None
    warnings: tuple = ()

    def __post_init__(self) -> None:
        if self.actuator not in ACTUATORS:
            raise InputError(f"unknown actuator {self.actuator!r}; known actuators: {', '.join(ACTUATORS)}")
        if self.dynamics.n != self.params.n_links + 1:
            raise InputError(f"a rotary chain of {self.params.n_links} link(s) has "
                             f"{self.params.n_links + 1} joints (arm, links); these mechanics have "
                             f"{self.dynamics.n}")
        if self.actuator == "dcmotor":
            for name in ("Rm", "km"):
                if not getattr(self.params, name) > 0:
                    raise InputError(f"parameter {name} must be > 0 for the dcmotor actuator, "
                                     f"got {getattr(self.params, name)!r}")

    # ------------------------------------------------------------------ description
    @property
    def n_links(self) -> int:
        """Number of pendulum links (1: the single pendulum, 2: the double ...)."""
        return self.dynamics.n - 1

    @property
    def label(self) -> str:
        """"preset / model", with the number of links when a parameter file's ``[link.k]`` tables
        changed it from the preset's (a triple built on ``base = "double"`` is no double)."""
        from furutagen.model.params import PRESETS

        base = PRESETS.get(self.preset)
        if base is not None and base.n_links != self.n_links:
            return f"{self.n_links}-link chain on the {self.preset} base / {self.model}"
        return f"{self.preset} / {self.model}"

    @property
    def nq(self) -> int:
        """Number of joints (coordinates): the arm and the links."""
        return self.dynamics.n

    @property
    def nx(self) -> int:
        """State size ``2 nq``: (theta0 .. thetan, dtheta0 .. dthetan)."""
        return 2 * self.dynamics.n

    @property
    def state_names(self) -> tuple:
        """``theta0 .. thetan, dtheta0 .. dthetan`` (today's four names for the single pendulum)."""
        angles = tuple(f"theta{i}" for i in range(self.nq))
        return angles + tuple("d" + a for a in angles)

    def require_single_link(self, what: str) -> None:
        """Refuse a chain of more than one link in a job not yet generalized (issue 40): one
        `InputError` naming ``what``."""
        if self.n_links > 1:
            raise InputError(f"{what} is not yet supported for a rotary chain of {self.n_links} "
                             "links (only n = 1); supported for chains: derive, urdf, check, "
                             "linearize, phase (the torus for n = 2, --link sections for any n), codegen (with its "
                             "LQR, and --nmpc), simulate (open loop and closed loop with --controller "
                             "lqr|trajectory|nmpc, every engine), "
                             "sweep, basin and montecarlo (lqr, trajectory, nmpc), fmu (open loop and --controller lqr), "
                             "firmware (--controller lqr, "
                             "--pil, --sil), control lqr|trajopt (--c-tables too), reproduce, the Double* Gymnasium ids")

    @property
    def model(self) -> str:
        return self.dynamics.model

    @property
    def hand_model(self) -> bool:
        """True for the hand-derived paper/rigid mechanics of `make_plant` (cacheable by name)."""
        return isinstance(self.dynamics, DeferredDynamics)

    @property
    def dynamics_derived(self) -> bool:
        """False while the hand model's derivation has not run (see `DeferredDynamics`)."""
        return getattr(self.dynamics, "derived", True)

    @property
    def input_unit(self) -> str:
        return "V" if self.actuator == "dcmotor" else "N m"

    @property
    def input_flag(self) -> str:
        """The command-line flag that gives this plant's input SPEC."""
        return "--voltage" if self.actuator == "dcmotor" else "--torque"

    @property
    def input_word(self) -> str:
        return "voltage" if self.actuator == "dcmotor" else "torque"

    def describe(self) -> dict:
        """JSON-ready description (summary.json's ``plant``)."""
        return {"model": self.model, "actuator": self.actuator, "preset": self.preset,
                "input_unit": self.input_unit,
                "u_max": None if np.isinf(self.params.u_max) else self.params.u_max,
                "mechanics": "URDF" if self.urdf_text else "hand derivation"}

    def replace(self, **changes) -> "Plant":
        """A copy with other parameters (``params=``) or fields; validated again."""
        return dataclasses.replace(self, **changes)

    def with_params(self, params: Params) -> "Plant":
        return dataclasses.replace(self, params=params)

    # ------------------------------------------------------------------ symbolic
    def torque_expr(self, u=None):
        """Actuator torque on the arm as a sympy expression of the applied input ``u``, N m."""
        return torque_expr(self.actuator, u)

    def friction_expr(self):
        """Friction torques ``D dq + Fc(dq)``, (2, 1) sympy, N m (they oppose the motion)."""
        return friction_expr(self.dynamics)

    def force_expr(self, u=None):
        """Generalized non-conservative force ``B tau(u) - D dq - Fc(dq)``, (2, 1) sympy."""
        import sympy as sp

        return sp.ImmutableMatrix(self.dynamics.B * self.torque_expr(u) - self.friction_expr())

    # ------------------------------------------------------------------ numeric (numpy)
    def saturate(self, u):
        """The applied input ``clip(u, -u_max, u_max)``."""
        return np.clip(u, -self.params.u_max, self.params.u_max)

    def torque(self, u_applied, dtheta0):
        """Actuator torque on the arm for the applied input, N m (numpy, broadcasts)."""
        p = self.params
        if self.actuator == "torque":
            return np.asarray(u_applied, dtype=float) + 0.0 * np.asarray(dtheta0, dtype=float)
        return p.eta * p.Kg * p.km * (np.asarray(u_applied) - p.Kg * p.km * np.asarray(dtheta0)) / p.Rm

    def friction(self, dq):
        """``D dq + Fc(dq)`` for velocities ``dq`` (..., nq), N m."""
        dq = np.asarray(dq, dtype=float)
        p = self.params
        D = self.damping_matrix
        coulomb = np.stack([getattr(p, f"fc{i}") * np.tanh(dq[..., i] / p.v_eps)
                            for i in range(self.nq)], axis=-1)
        return dq @ D.T + coulomb

    @cached_property
    def damping_matrix(self) -> np.ndarray:
        """``D`` with the parameter values, (nq, nq), N m s/rad."""
        if self.hand_model:   # D = diag(b0, b1, ...) (`dynamics.standard_damping_and_input`)
            return np.diag([getattr(self.params, f"b{i}") for i in range(self.nq)]).astype(float)
        from furutagen.model import symbols as S

        values = {S.P[k]: v for k, v in self.params.as_dict().items()}
        return np.array(self.dynamics.D.xreplace(values), dtype=float)

    # ------------------------------------------------------------------ backends
    @cached_property
    def casadi(self):
        """The CasADi Functions of this plant's structure (`furutagen.model.casadi_model.build`),
        from the on-disk model cache when a previous run built them (`furutagen.model.modelcache`)."""
        from furutagen.model import modelcache

        return modelcache.casadi_model(self)

    @cached_property
    def numeric(self):
        """numpy M, C, G with this plant's values: `furutagen.model.numeric.CasadiNumeric` on the
        plant's CasADi graph, built or loaded from the cache — the same graph either way, so a
        run gives the same bits whether the cache was cold or warm (`NumericModel`, sympy's
        lambdify, rounds differently in the last digits and stays for cross-checks)."""
        from furutagen.model.numeric import CasadiNumeric

        return CasadiNumeric(self.casadi, self.params)

    @property
    def urdf(self) -> str:
        """The URDF of the mechanics: the given one, or the prototype's written from ``params``."""
        if self.urdf_text is not None:
            return self.urdf_text
        from furutagen.model.urdf import prototype_urdf

        return prototype_urdf(self.params, self.model)


def torque_expr(actuator: str, u=None):
    """The actuator's torque on the arm (sympy) in the applied input ``u`` and ``dtheta0``."""
    from furutagen.model import symbols as S

    u = S.u if u is None else u
    if actuator == "torque":
        return u
    P = S.P
    return P["eta"] * P["Kg"] * P["km"] * (u - P["Kg"] * P["km"] * S.dq[0]) / P["Rm"]


def friction_expr(dyn):
    """``D dq + (fc0 tanh(dtheta0 / v_eps), fc1 tanh(dtheta1 / v_eps), ...)``, (nq, 1) sympy, N m."""
    import sympy as sp

    from furutagen.model import symbols as S

    v = sp.Matrix(dyn.dq)
    coulomb = sp.Matrix([S.P[f"fc{i}"] * sp.tanh(dq / S.P["v_eps"]) for i, dq in enumerate(dyn.dq)])
    return sp.ImmutableMatrix(dyn.D * v + coulomb)


def default_model(preset: str) -> str:
    """The hand model a preset uses when none is asked for (`Preset.default_model`)."""
    info = PRESET_INFO.get(preset)
    if info is None:
        raise InputError(f"unknown preset {preset!r}; known presets: {', '.join(PRESET_INFO)}")
    return info.default_model


def make_plant(model: str | None = None, params: Params | None = None, actuator: str | None = None,
               preset: str = "paper") -> Plant:
    """The hand-derived plant ``model`` with ``params`` (default: the preset's) and actuator.

    ``model`` None is the preset's default model (`default_model`: paper for ``paper``, rigid
    for ``qube2``).

    The derivation is deferred (`DeferredDynamics`): it runs when the expressions are first
    needed, which a command served by the model cache never does.
    """
    info = PRESET_INFO.get(preset)
    if info is None:
        raise InputError(f"unknown preset {preset!r}; known presets: {', '.join(PRESET_INFO)}")
    if model is None:
        model = info.default_model
    if model not in MODELS:
        raise InputError(f"unknown model {model!r}; known models: {', '.join(MODELS)}")
    params = params if params is not None else info.params
    return Plant(DeferredDynamics(model, params.n_links), params, actuator or info.actuator, preset)


def preset_plant(preset: str = "paper", model: str | None = None) -> Plant:
    """The plant of a preset, e.g. ``preset_plant("qube2")`` (its default model unless ``model``)."""
    return make_plant(model, None, None, preset)


def resolve(model: str | None = None, preset: str | None = None, params_file=None, sets=(),
            urdf_file=None) -> Plant:
    """The model options of every command (the design contract) resolved into one `Plant`.

    ``model`` None is the default model of the base preset (the parameter file's ``base``, else
    ``preset``): see `default_model`. ``preset`` None is "not given" (`load_config`: the default
    preset, or the file's base).

    With ``urdf_file`` the mechanics (masses, lengths, inertias, joint damping) come from the
    URDF, the motor on its first joint; gravity, Coulomb friction, motor and limit from the rest.
    """
    from furutagen.model.params import load_config

    cfg = load_config(preset, params_file, sets)
    if model is None:
        model = default_model(cfg.base)
    if urdf_file is None:
        plant = make_plant(model, cfg.params, cfg.actuator, cfg.base)
        return dataclasses.replace(plant, warnings=cfg.warnings)
    from furutagen.model.chain import dynamics_from_urdf
    from furutagen.model.urdf import read_urdf

    text, robot = read_urdf(urdf_file)
    n_links = rotary_chain_links(robot, str(urdf_file))
    params, notes = params_for_links(cfg.params, n_links)
    dyn = dynamics_from_urdf(robot, params.g, params)
    return Plant(dyn, params, cfg.actuator, cfg.base, text, cfg.warnings + notes)


def rotary_chain_links(robot, source: str = "URDF") -> int:
    """The number of pendulum links of a URDF rotary chain: its movable joints minus the arm's.

    `furutagen.model.urdf.parse_urdf` has refused trees, prismatic and floating joints and
    links without an inertial; a chain of more than `MAX_LINKS` links is refused here, naming
    the first joint beyond the limit.
    """
    movable = robot.movable
    if len(movable) < 2:
        raise InputError(f"{source}: a rotary chain needs the arm joint and at least one link "
                         f"joint; joint {movable[0].name!r} is the only movable one")
    if len(movable) - 1 > MAX_LINKS:
        raise InputError(f"{source}: joint {movable[MAX_LINKS + 1].name!r} moves link "
                         f"{movable[MAX_LINKS + 1].child!r}, link {MAX_LINKS + 1} of the chain: "
                         f"furutagen's rotary chains have at most {MAX_LINKS} links")
    return len(movable) - 1


def rigid_plant_of_urdf(robot, plant: "Plant", source: str = "URDF") -> "Plant":
    """The rigid model of a URDF's masses, lengths, inertias and damping, with ``plant``'s gravity,
    friction, motor and limit: what the generated C (an FMU, the c engine) runs for a URDF. The
    URDF must have the prototype's shape (`furutagen.model.urdf.chain_params_from_urdf`; an
    `InputError` names what is off it); its own derivation is not run."""
    from furutagen.model.urdf import chain_params_from_urdf

    base, _notes = params_for_links(plant.params, rotary_chain_links(robot, source))
    return make_plant("rigid", chain_params_from_urdf(robot, base, source), plant.actuator, plant.preset)


def params_for_links(params: Params, n_links: int) -> tuple:
    """``params`` with ``n_links`` links, for mechanics that come from a URDF: links the
    parameters lack repeat link 1's bodies (unused: the URDF's are) with no friction.

    Returns (Params, notes): a note for each link added or dropped."""
    if params.n_links == n_links:
        return params, ()
    from furutagen.model.params import LINK_KEYS, link_names, params_from_values

    values = params.as_dict()
    one = params.link(1)
    notes = []
    for k in range(2, MAX_LINKS + 1):
        for key, name in zip(LINK_KEYS, link_names(k)):
            if k <= n_links and name not in values:
                values[name] = 0.0 if key in ("b", "fc") else one[key]
            elif k > n_links:
                values.pop(name, None)
    notes.append(f"the URDF has {n_links} link(s), the parameters {params.n_links}: the "
                 "masses, lengths, inertias and joint damping are the URDF's; the Coulomb friction "
                 f"of a link the parameters lack is 0 (a --preset or --params of {n_links} link(s), "
                 f"e.g. --preset double for 2, gives them)")
    return params_from_values(values, n_links), tuple(notes)


def as_plant(plant, params: Params | None = None) -> Plant:
    """Accept a `Plant`, a model name (with ``params``) or a `Dynamics` (torque actuator)."""
    if isinstance(plant, Plant):
        return plant.with_params(params) if params is not None else plant
    if isinstance(plant, str):
        return make_plant(plant, params)   # a model name: of the paper preset unless params say
    from furutagen.model.dynamics import Dynamics

    if isinstance(plant, Dynamics):
        from furutagen.model.params import PRESETS

        return Plant(plant, params or plant.params or PRESETS["paper"])
    raise InputError(f"expected a Plant or a model name, got {plant!r}")
