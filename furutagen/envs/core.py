"""What the single and the vectorised environments share: the plant, the compiled stepping loop,
the spaces, the sign conventions and the task definitions (initial states, rewards, terminations).

The stepping loop is ``codegen/templates/envs/furuta_env.c`` linked with the generated model
(`furutagen.codegen.generate` of the plant's structure; parameters are a run-time vector), built
once per content hash into ``$FURUTAGEN_CACHE`` and called through ctypes.

Conventions (``convention=``): ``"furutagen"`` observes ``theta1`` (0 upright, pi hanging);
``"quanser"`` observes Quanser's ``alpha = -theta1`` and ``dalpha = -dtheta1`` (the arm angle, its
rate and the input are the same in both). The state the environment integrates, ``env.state``,
is always furutagen's; ``info["state"]`` is in the chosen convention.
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from furutagen.core.errors import InputError

OBS_NAMES = {"trig": ("cos_theta0", "sin_theta0", "cos_theta1", "sin_theta1", "dtheta0", "dtheta1"),
             "angles": ("theta0", "theta1", "dtheta0", "dtheta1")}
CONVENTIONS = ("furutagen", "quanser")
OBSERVATIONS = ("trig", "angles")
ENV_SOURCE = "furuta_env.c"
PY_SOURCE = "furuta_env_py.c"
ENV_FILES = ("furuta_env.h", ENV_SOURCE, PY_SOURCE)
#: info["mode"]: "balance" while |wrap(theta1)| is within this band (gym-brt's 20 deg), else "swing".
MODE_BAND = math.radians(20.0)
#: The "angles" observation clips the unwrapped arm angle to +-ARM_OBS_LIMIT rad (two turns; the
#: arm limit ends an episode long before), so that its box is finite (furuta_env.h's FURUTA_ENV_ARM_OBS).
ARM_OBS_LIMIT = 4 * math.pi
#: Default RK4 step: the substeps per period are ceil(period / 1 ms) unless given.
DEFAULT_RK4_STEP = 1e-3


class EnvContext(ctypes.Structure):
    """Mirror of ``furuta_env`` in furuta_env.c (the single environment's buffers and settings)."""

    _fields_ = [("x", ctypes.c_void_p), ("p", ctypes.c_void_p), ("h", ctypes.c_double), ("n", ctypes.c_int),
                ("quanser", ctypes.c_int), ("angles", ctypes.c_int), ("max_rate", ctypes.c_double),
                ("obs", ctypes.c_void_p), ("aux", ctypes.c_void_p), ("reward_kind", ctypes.c_int),
                ("effort_weight", ctypes.c_double), ("u_max", ctypes.c_double), ("arm_limit", ctypes.c_double),
                ("arm_penalty", ctypes.c_double), ("band", ctypes.c_double),
                ("states", ctypes.c_void_p), ("row", ctypes.c_int), ("steps", ctypes.c_int),
                ("max_steps", ctypes.c_int), ("dt", ctypes.c_double), ("mode_band", ctypes.c_double)]

#: furuta_env_run's codes and the reasons info["termination"] gives for them.
TERMINATIONS = {1: "non_finite", 2: "arm_limit", 3: "pendulum_fell"}
#: the reward formulas furuta_env.c computes (Task.reward_kind), see the tasks below.
REWARD_KINDS = {"constant": 0, "cosine": 1, "qube": 2}


def _sources(model: str, actuator: str) -> dict[str, str]:
    from furutagen import codegen
    from furutagen.codegen.engine import canonical_plant

    files = codegen.generate(canonical_plant(model, actuator))
    for name in ENV_FILES:
        text = resources.files("furutagen.codegen").joinpath("templates", "envs", name).read_text(encoding="utf-8")
        files[name] = codegen.render_template(text, {"BANNER": codegen.BANNER})
    return files


@lru_cache(maxsize=None)
def library(model: str, actuator: str):
    """ctypes handle of the environments' library for this plant structure (built on first use)."""
    from furutagen.codegen.cbuild import cached_shared

    lib = ctypes.CDLL(str(cached_shared(_sources(model, actuator), ENV_SOURCE, "libfuruta_env.so")))
    vp = ctypes.c_void_p
    lib.furuta_env_step.argtypes = [vp, ctypes.c_double, vp, ctypes.c_double, ctypes.c_int]
    lib.furuta_env_step.restype = ctypes.c_int
    lib.furuta_env_step_batch.argtypes = [ctypes.c_int, vp, vp, vp, ctypes.c_int, ctypes.c_double, ctypes.c_int, vp]
    lib.furuta_env_step_batch.restype = ctypes.c_int
    for name in ("furuta_env_run", "furuta_env_observe"):
        getattr(lib, name).argtypes = [vp, ctypes.c_double]
        getattr(lib, name).restype = ctypes.c_int
    return lib


@lru_cache(maxsize=None)
def stepper(model: str, actuator: str):
    """The CPython extension whose ``Stepper(context_address, keep).step(action)`` is the single
    environment's step (``furuta_env_py.c``), or None if it cannot be built here (no Python headers): the
    environment then steps through ctypes (`library`), the same C and the same results."""
    from furutagen.core.errors import ToolchainError
    from furutagen.codegen.cbuild import cached_extension

    try:
        return cached_extension(_sources(model, actuator), (ENV_SOURCE, PY_SOURCE), "furuta_envstep")
    except (ToolchainError, ImportError, OSError):
        return None


#: A rig profile's key (`furutagen.sim.rig_profile`) -> the environments' keyword that takes it;
#: the other keys (the device, the encoders, the estimator, homing) are the rig's own, and
#: ``rate_limit`` (a trip) is not ``max_rate`` (where the observed rates are clipped).
PROFILE_KWARGS = {"preset": "preset", "model": "model", "convention": "convention", "u_max": "u_max",
                  "arm_limit": "arm_limit", "control_dt": "control_dt"}
#: keywords that say what a profile key says another way: given, the profile's value is left out
PROFILE_SAME = {"control_dt": ("control_hz",), "u_max": ("voltage_limit",), "preset": ("plant",),
                "model": ("plant",)}


def reads_rig_profile(init):
    """``rig=PATH`` on an environment's ``__init__``: a rig profile's values for the keywords of
    `PROFILE_KWARGS` the caller did not give, as the CLI's ``--rig FILE`` fills the options not
    typed. A ``preset``, ``model`` or ``plant`` given sets the profile's plant keys (and its
    fit, ``[plant] params``) aside; the fit, when it exists, is the environment's plant."""
    import functools
    import inspect

    signature = inspect.signature(init)

    @functools.wraps(init)
    def wrapper(self, *args, rig=None, **kwargs):
        if rig is not None:
            given = set(signature.bind_partial(self, *args, **kwargs).arguments)
            kwargs.update(profile_kwargs(rig, given, kwargs.get("sets", ())))
        init(self, *args, **kwargs)

    return wrapper


def profile_kwargs(path, given, sets=()) -> dict:
    """The keywords a rig profile gives an environment whose caller gave ``given`` (see
    `reads_rig_profile`); an `InputError` names a bad file or key."""
    import warnings

    from furutagen.sim.rig_profile import read_profile

    if str(path).strip() == "":
        raise InputError("rig= is empty: give a rig profile's path, or leave it out")
    profile = read_profile(path)
    out = {kw: profile.values[key] for key, kw in PROFILE_KWARGS.items()
           if key in profile.values and kw not in given and not given & set(PROFILE_SAME.get(key, ()))}
    fit = profile.params_path
    if fit is not None and not given & {"preset", "model", "plant"}:
        if fit.exists():
            from furutagen.model.plant import resolve

            out["plant"] = resolve(out.pop("model", None), out.pop("preset", None), fit,
                                   (sets,) if isinstance(sets, str) else tuple(sets))
        else:
            warnings.warn(f"rig profile {str(path)!r}: [plant] params {str(fit)!r} does not exist yet "
                          f"(identify --rig writes it): the preset", stacklevel=3)
    return out


def resolve_plant(preset="qube2", model=None, plant=None, sets=(), chains=False):
    """The environment's `Plant`: a given one, or the preset's (with ``--set``-style overrides).

    A rotary chain of more than one link is refused unless ``chains`` (the environments that step
    the plant's CasADi graph, `furutagen.envs.chain`: the compiled loop is the single pendulum's)."""
    if plant is not None:
        from furutagen.model.plant import as_plant

        plant = as_plant(plant)
    else:
        from furutagen.model.plant import resolve

        plant = resolve(model, preset, None, (sets,) if isinstance(sets, str) else tuple(sets))
    if not chains:
        plant.require_single_link("the Gymnasium environments of the single pendulum (Furuta*, Qube*)")
    return plant


def wrap(angle):
    """Angle(s) into (-pi, pi] (scalar: math; arrays: numpy)."""
    if isinstance(angle, float):
        return math.pi - (math.pi - angle) % (2 * math.pi)
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), 2 * math.pi)


@dataclass(frozen=True)
class Task:
    """A task: its defaults, initial-state distribution, reward and terminations (`furutagen.envs`).

    The defaults are what ``gymnasium.make(id)`` gives without keyword arguments; every one of
    them can be overridden there (``control_hz=``, ``voltage_limit=``, ``arm_limit=``, ...).
    ``voltage_limit`` None means the plant's ``u_max``.
    """

    name: str = "task"
    max_episode_seconds: float = 10.0
    control_hz: float = 100.0
    voltage_limit: float | None = None
    arm_limit: float | None = math.pi / 2
    arm_penalty: float = 10.0
    observation: str = "trig"
    effort_weight: float = 0.0
    #: the formula of `reward` that furuta_env.c computes for the single environment (REWARD_KINDS);
    #: a subclass with another reward sets it to None and the reward is computed here in Python
    reward_kind: str | None = None
    band: float = math.inf        # rad, |wrap(theta1)| beyond this terminates (`fell`)
    #: the action bound of a plant without a limit of its own (u_max = inf), in its unit; None:
    #: such a plant needs u_max= (the single pendulum's tasks)
    default_u_max: float | None = None

    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def reward(self, th0: float, th1: float, u: float, u_max: float) -> float:
        """Scalar (math) version, the single environment's hot path."""
        raise NotImplementedError

    def rewards(self, X: np.ndarray, U: np.ndarray, u_max: float) -> np.ndarray:
        """Numpy version over the rows (n, 4) of X with inputs U (n,), the vector environment's."""
        raise NotImplementedError

    def fell(self, th1: float) -> bool:
        """The pendulum left the task's band (a termination), scalar."""
        return abs(math.pi - (math.pi - th1) % (2 * math.pi)) > self.band

    def falls(self, X: np.ndarray) -> np.ndarray:
        return np.abs(wrap(X[:, 1])) > self.band


@dataclass(frozen=True)
class Balance(Task):
    """Keep the pendulum up: start near the upright, +1 per step minus effort, end outside the band."""

    name: str = "balance"
    max_episode_seconds: float = 5.0
    reward_kind: str | None = "constant"
    band: float = 0.35            # rad, |wrap(theta1)| beyond this terminates (about 20 deg)
    effort_weight: float = 0.1
    init_angle: float = 0.1       # rad, theta0 and theta1 uniform in +-init_angle
    init_rate: float = 0.05       # rad/s

    def initial_state(self, rng):
        a, r = self.init_angle, self.init_rate
        return rng.uniform([-a, -a, -r, -r], [a, a, r, r])

    def reward(self, th0, th1, u, u_max):
        return 1.0 - self.effort_weight * (u / u_max) ** 2

    def rewards(self, X, U, u_max):
        return 1.0 - self.effort_weight * (U / u_max) ** 2


@dataclass(frozen=True)
class Swingup(Task):
    """Swing up from hanging: reward upright-ness (1 + cos theta1) / 2 minus effort; time limit only."""

    name: str = "swingup"
    max_episode_seconds: float = 10.0
    reward_kind: str | None = "cosine"
    effort_weight: float = 0.05
    init_angle: float = 0.05
    init_rate: float = 0.05

    def initial_state(self, rng):
        a, r = self.init_angle, self.init_rate
        return np.array([0.0, math.pi, 0.0, 0.0]) + rng.uniform([-a, -a, -r, -r], [a, a, r, r])

    def reward(self, th0, th1, u, u_max):
        return 0.5 * (1.0 + math.cos(th1)) - self.effort_weight * (u / u_max) ** 2

    def rewards(self, X, U, u_max):
        return 0.5 * (1.0 + np.cos(X[:, 1])) - self.effort_weight * (U / u_max) ** 2


@dataclass(frozen=True)
class QubeTask(Task):
    """gym-brt's QUBE tasks: 250 Hz, 3 V, the arm within +-pi/2, 2048 steps (8.192 s), Gaussian
    start noise of 0.01 on every coordinate, observations (theta, alpha, theta_dot, alpha_dot) in
    Quanser's signs, reward ``max(0, 1 - (0.8 |alpha| + 0.2 |theta|) / pi) - w_u (u / V_lim)^2``
    (gym-brt's shape; ``effort_weight=0`` is gym-brt's reward exactly)."""

    max_episode_seconds: float = 2048 / 250
    control_hz: float = 250.0
    voltage_limit: float | None = 3.0
    arm_limit: float | None = math.pi / 2
    arm_penalty: float = 10.0
    observation: str = "angles"
    effort_weight: float = 0.05
    reward_kind: str | None = "qube"
    start: float = 0.0            # theta1 of the start, rad
    noise: float = 0.01           # standard deviation of the start noise, rad and rad/s

    def initial_state(self, rng):
        return np.array([0.0, self.start, 0.0, 0.0]) + self.noise * rng.standard_normal(4)

    def reward(self, th0, th1, u, u_max):
        alpha = abs(math.pi - (math.pi - th1) % (2 * math.pi))
        return max(0.0, 1.0 - (0.8 * alpha + 0.2 * abs(th0)) / math.pi) - self.effort_weight * (u / u_max) ** 2

    def rewards(self, X, U, u_max):
        shape = 1.0 - (0.8 * np.abs(wrap(X[:, 1])) + 0.2 * np.abs(X[:, 0])) / math.pi
        return np.maximum(0.0, shape) - self.effort_weight * (U / u_max) ** 2


@dataclass(frozen=True)
class QubeSwingup(QubeTask):
    """gym-brt's QubeSwingupEnv: start hanging; terminated only by the arm limit."""

    name: str = "qube-swingup"
    start: float = math.pi


@dataclass(frozen=True)
class QubeBalance(QubeTask):
    """gym-brt's QubeBalanceEnv: start upright; also terminated when |alpha| > 20 deg."""

    name: str = "qube-balance"
    start: float = 0.0
    band: float = math.radians(20.0)


TASKS = {"balance": Balance, "swingup": Swingup, "qube-swingup": QubeSwingup, "qube-balance": QubeBalance}


def _positive(name, value, unit):
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a number > 0 {unit}, got {value!r}")
    return float(value)


_UNSET = object()
#: The shortest control period (1 µs, control_hz = 1e6) and the most steps in one episode (the C
#: context's int step counter: beyond it the episode would truncate at its first step).
MIN_CONTROL_DT = 1e-6
MAX_EPISODE_STEPS = 2**31 - 2


class Setup:
    """The resolved plant, limits, timing, conventions and spaces of one environment (shared by
    its copies). See `furutagen.envs` for the keyword arguments."""

    def __init__(self, task: Task, preset="qube2", model=None, plant=None, sets=(), u_max=None,
                 control_dt=None, substeps=None, max_rate: float = 100.0, *, control_hz=None,
                 voltage_limit=_UNSET, arm_limit=_UNSET, arm_penalty=None, max_episode_seconds=None,
                 convention: str = "furutagen", observation: str | None = None, effort_weight=None,
                 compiled: bool = True):
        from dataclasses import replace

        from gymnasium import spaces

        changes = {k: v for k, v in (("arm_penalty", arm_penalty), ("effort_weight", effort_weight))
                   if v is not None}
        if changes:
            task = replace(task, **changes)
        self.task = task
        # compiled: the single pendulum's C stepping loop; else the caller steps the plant's CasADi
        # graph (`furutagen.envs.chain`, any rotary chain)
        self.plant = resolve_plant(preset, model, plant, sets, chains=not compiled)
        if self.plant.urdf_text is not None:
            raise InputError("the environments step the generated paper/rigid models, not URDF mechanics")
        # the action bound: u_max (any actuator) or voltage_limit (a motor), else the task's, else the plant's
        if voltage_limit is not _UNSET and voltage_limit is not None:
            if u_max is not None:
                raise InputError("give voltage_limit= or u_max=, not both")
            if self.plant.actuator != "dcmotor":
                raise InputError("voltage_limit= bounds a motor's voltage; this plant takes a torque: give u_max=")
            limit = _positive("voltage_limit", voltage_limit, "V")
        elif u_max is not None:
            limit = _positive("u_max", u_max, self.plant.input_unit)
        elif voltage_limit is _UNSET and task.voltage_limit is not None and self.plant.actuator == "dcmotor":
            limit = task.voltage_limit
        elif task.default_u_max is not None and math.isinf(self.plant.params.u_max):
            limit = task.default_u_max
        else:
            limit = self.plant.params.u_max
        if not (math.isfinite(limit) and limit > 0):
            raise InputError(f"the environment's action is bounded: give u_max=... (the plant's u_max is "
                             f"{self.plant.params.u_max!r} {self.plant.input_unit})")
        limit = min(limit, self.plant.params.u_max) if voltage_limit is _UNSET and u_max is None else limit
        # timing: control_hz or control_dt (the older name), substeps of at most 1 ms by default
        if control_hz is not None and control_dt is not None:
            raise InputError("give control_hz= or control_dt=, not both")
        if control_dt is not None:
            self.control_dt = _positive("control_dt", control_dt, "s")
        else:
            self.control_dt = 1.0 / _positive("control_hz", task.control_hz if control_hz is None else control_hz, "Hz")
        if self.control_dt < MIN_CONTROL_DT:
            raise InputError(f"the control period {self.control_dt:g} s is below {MIN_CONTROL_DT:g} s "
                             f"(control_hz above {1 / MIN_CONTROL_DT:g} Hz): give a slower control_hz")
        if substeps is None:
            substeps = max(1, math.ceil(self.control_dt / DEFAULT_RK4_STEP - 1e-9))
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 100_000:
            raise InputError(f"substeps must be an integer in [1, 100000], got {substeps!r}")
        self.max_rate = _positive("max_rate", max_rate, "rad/s")
        self.substeps = substeps
        self.h = self.control_dt / substeps
        seconds = task.max_episode_seconds if max_episode_seconds is None else max_episode_seconds
        self.max_episode_seconds = _positive("max_episode_seconds", seconds, "s")
        #: the truncation step: the first step whose end time reaches max_episode_seconds
        steps = self.max_episode_seconds / self.control_dt
        if steps > MAX_EPISODE_STEPS:       # the C context counts steps in an int
            raise InputError(f"max_episode_seconds {self.max_episode_seconds:g} s at {1 / self.control_dt:g} Hz is "
                             f"{steps:.3g} steps, more than the limit of {MAX_EPISODE_STEPS} an episode")
        self.max_steps = max(1, math.ceil(steps - 1e-9))
        arm = task.arm_limit if arm_limit is _UNSET else arm_limit
        self.arm_limit = math.inf if arm is None else _positive("arm_limit", arm, "rad")
        if not (isinstance(task.arm_penalty, (int, float)) and math.isfinite(task.arm_penalty)):
            raise InputError(f"arm_penalty must be a finite number, got {task.arm_penalty!r}")
        w = task.effort_weight
        if isinstance(w, bool) or not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
            raise InputError(f"effort_weight must be a finite number >= 0, got {w!r}")
        if convention not in CONVENTIONS:
            raise InputError(f"convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
        self.convention = convention
        self.sign = -1.0 if convention == "quanser" else 1.0
        self.observation = task.observation if observation is None else observation
        if self.observation not in OBSERVATIONS:
            raise InputError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {self.observation!r}")
        self.u_max = limit
        if limit != self.plant.params.u_max:
            self.plant = self.plant.with_params(self.plant.params.replace(u_max=limit))
        self.p = np.ascontiguousarray(self.plant.params.vector(), dtype=float)
        self.lib = library(self.plant.model, self.plant.actuator) if compiled else None
        r = self.max_rate
        nq = self.plant.nq            # 2 for the single pendulum; the arm and n links for a chain
        if self.observation == "trig":  # cos and sin of every angle, then every rate
            high = np.array([1] * (2 * nq) + [r] * nq, dtype=np.float32)
        else:   # the arm angle unwrapped (clipped to two turns), the link angles wrapped to [-pi, pi)
            high = np.array([ARM_OBS_LIMIT] + [np.pi] * (nq - 1) + [r] * nq, dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(np.float32(-limit), np.float32(limit), shape=(1,), dtype=np.float32)

    def describe(self) -> dict:
        """The settings in effect (what the documentation lists per id)."""
        return {"task": self.task.name, "control_hz": 1.0 / self.control_dt, "substeps": self.substeps,
                "u_max": self.u_max, "input_unit": self.plant.input_unit, "arm_limit": self.arm_limit,
                "arm_penalty": self.task.arm_penalty, "max_episode_seconds": self.max_episode_seconds,
                "max_steps": self.max_steps, "convention": self.convention, "observation": self.observation}


def observe(X: np.ndarray, max_rate: float, sign: float = 1.0, kind: str = "trig") -> np.ndarray:
    """Observations (n, 6) or (n, 4) float32 of furutagen states X (n, 4).

    ``kind="trig"``: (cos th0, sin th0, cos a, sin a, d0, da); ``kind="angles"``: (th0 clipped to
    +-ARM_OBS_LIMIT, a wrapped to [-pi, pi), d0, da); ``a = sign * theta1`` (sign -1: Quanser's alpha), rates clipped to
    +-max_rate. The same values as furuta_env.c's furuta_env_observe.
    """
    a = sign * X[:, 1]
    da = sign * X[:, 3]
    if kind == "trig":
        out = np.empty((len(X), 6), dtype=np.float32)
        out[:, 0] = np.cos(X[:, 0])
        out[:, 1] = np.sin(X[:, 0])
        out[:, 2] = np.cos(a)
        out[:, 3] = np.sin(a)
        out[:, 4] = np.clip(X[:, 2], -max_rate, max_rate)
        out[:, 5] = np.clip(da, -max_rate, max_rate)
        return out
    out = np.empty((len(X), 4), dtype=np.float32)
    out[:, 0] = np.clip(X[:, 0], -ARM_OBS_LIMIT, ARM_OBS_LIMIT)
    out[:, 1] = np.mod(a + math.pi, 2 * math.pi) - math.pi
    out[:, 2] = np.clip(X[:, 2], -max_rate, max_rate)
    out[:, 3] = np.clip(da, -max_rate, max_rate)
    return out
