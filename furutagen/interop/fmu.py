"""``furutagen fmu``: an FMI 2.0 FMU (model exchange and/or co-simulation) from the generated C.

The FMU holds ``modelDescription.xml`` and ``binaries/linux64/<modelIdentifier>.so``, compiled
from the generated model (`furutagen.codegen.generate`) and the hand-written FMI wrapper
``codegen/templates/fmu/fmi2_furuta.c`` against the FMI 2.0 headers that FMPy ships. With
``sources=True`` it is also a source FMU: ``sources/`` holds every C file of the binary (no
SUNDIALS: the FMU's copy of ``furuta.h`` sets ``FURUTA_HAVE_IDAS 0``) and
``sources/buildDescription.xml`` (the FMI 3.0 build description that FMI 2.0.4 adopted), and the
model description lists the files under ``<SourceFiles>`` (FMI 2.0), so that FMPy
(``fmpy.build.build_platform_binary``), Simulink or any FMI tool compiles it on its platform.

With a ``controller`` (`controller_spec`: kind, sample time, gain, swing-up settings, all from
`furutagen.control`) the FMU is the closed loop, co-simulation only: the generated controller
(``furuta_control.c``) samples the state every ``dt`` from the start time, its input is held
(zero-order hold) between samples, ``u`` becomes an output (the applied input after saturation),
and the inputs ``theta0_ref`` (rad, the arm angle to regulate to) and ``u_ff`` (added to the
controller's input) and the output ``mode`` (0 swing, 1 catch) appear. A sample is taken when
first needed at or after its time (by ``fmi2DoStep`` or by ``fmi2GetReal``), with the inputs set
by then: the outputs at a sample time are those after the sample, as ``simulate`` reports them.

Variables (value references in brackets, `value_references`; ``nx`` = 4 for the single
pendulum, ``2 (n + 1)`` for a rotary chain of n links)::

    theta0 theta1 dtheta0 dtheta1 [0-3]   outputs, the state ``plant.state_names`` (ME: the
                                          continuous states), start = the preset's x0 (or ``x0``)
    der(theta0) ... der(dtheta1)  [4-7]   their derivatives (furuta_fd)
    u                             [8]     input, the actuator's unit (V for a DC motor, else N m)
    tau                           [9]     output, the actuator's torque on the arm, N m
    energy                        [10]    output, T + U, J
    g L0 ... u_max                [100+i] tunable parameters (``plant.params.names()`` order:
                                          `PARAM_NAMES`, then ``l2 L2 m2 ...`` of each further
                                          link), start = the plant's values

For a chain the numbers follow from ``nx``: the state [0, nx), the derivatives [nx, 2 nx), u at
2 nx, tau and energy after it, the parameters still from 100 (the double: theta0 theta1 theta2
dtheta0 dtheta1 dtheta2 [0-5], der(...) [6-11], u [12], tau [13], energy [14]). A chain's closed
loop (``controller``) is its LQR (`check_chain_controller`): the swing-up is one pendulum's.

Co-simulation holds ``u`` over each communication step and integrates it with RK4 substeps of
at most ``dt`` (``method="rk4"``) or with the adaptive Dormand-Prince 5(4) of the generated C
(``method="dopri"``, tolerance ``rtol``/``atol``; a tolerance from fmi2SetupExperiment
replaces ``rtol``). The GUID is a hash of the model description and every C source, so the
same plant and options always give the same GUID.
"""
from __future__ import annotations

import hashlib
import math
import tempfile
import uuid
import zipfile
from importlib import resources
from pathlib import Path
from xml.sax.saxutils import quoteattr

from furutagen.core.errors import InputError, ToolchainError
from furutagen.model.params import DESCRIPTIONS, PRESET_INFO, UNITS

KINDS = ("cs", "me", "both")
METHODS = ("rk4", "dopri")
CONTROLLERS = ("lqr", "swingup")
WRAPPER = "fmi2_furuta.c"
GUID_HEADER = "furuta_fmu_guid.h"
#: The value reference of the first parameter (every size's: 100 > 2 nx + 6 for n <= 4 links).
VR_PARAM = 100
#: The C files of an FMU besides the wrapper (furuta_control.* only in a closed-loop FMU).
HEADERS = ("furuta.h", "furuta_model.h")
CONTROL_FILES = ("furuta_control.c", "furuta_control.h")

#: FMI unit names and their SI base-unit exponents.
_UNITS = {
    "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2},
    "m": {"m": 1}, "kg": {"kg": 1}, "m/s2": {"m": 1, "s": -2}, "kg.m2": {"kg": 1, "m": 2},
    "N.m": {"kg": 1, "m": 2, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1},
}
_PARAM_UNIT = {"m/s^2": "m/s2", "m": "m", "kg": "kg", "kg m^2": "kg.m2", "N m s/rad": "N.m.s/rad",
               "N m": "N.m", "rad/s": "rad/s", "ohm": "Ohm", "V s/rad": "V.s/rad", "1": None}


def value_references(nx: int) -> dict:
    """The value references of the FMU's variables for a state of ``nx`` numbers: the state
    ``x`` at [0, nx), ``der`` at [nx, 2 nx), then ``u``, ``tau``, ``energy`` and the closed loop's
    ``ref`` (theta0_ref), ``uff`` (u_ff), ``mode``; ``param`` is parameter 0 (the others follow).
    For the single pendulum (nx = 4) these are the numbers its FMU always had."""
    return {"x": 0, "der": nx, "u": 2 * nx, "tau": 2 * nx + 1, "energy": 2 * nx + 2,
            "ref": 2 * nx + 3, "uff": 2 * nx + 4, "mode": 2 * nx + 5, "param": VR_PARAM}


def fmi_headers() -> Path:
    """The folder of FMPy's copy of the FMI 2.0 headers (``fmi2Functions.h``)."""
    try:
        import fmpy
    except ImportError:
        raise ToolchainError("building an FMU needs the FMI 2.0 headers that FMPy ships: "
                             "pip install 'furutagen[fmu]'") from None
    folder = Path(fmpy.__file__).parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise ToolchainError(f"FMPy's FMI 2.0 headers are missing from {folder}")
    return folder


def _real(x: float) -> str:
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(float(x))


def _identifier(plant) -> str:
    return f"furuta_{plant.preset}_{plant.model}".replace("-", "_")


def check_chain_controller(plant, kind) -> None:
    """A rotary chain's closed-loop FMU runs the chain's LQR (the generated `furuta_control.c`
    is sized by the header); the energy swing-up is one pendulum's law: one `InputError`."""
    if plant.n_links > 1 and kind != "lqr":
        raise InputError(f"the closed-loop FMU of a rotary chain of {plant.n_links} links runs --controller lqr "
                         f"(its LQR at all-up); --controller {kind} is the single pendulum's")


def _check(plant, x0, kind, method, dt, rtol, atol, identifier, controller=None):
    if controller is not None:
        check_chain_controller(plant, controller.get("kind"))
        if controller.get("kind") not in CONTROLLERS:
            raise InputError(f"unknown FMU controller {controller.get('kind')!r}; choose from {', '.join(CONTROLLERS)}")
        if kind != "cs":
            raise InputError("the closed-loop FMU (a sampled controller inside) is co-simulation only: --kind cs")
        if method != "rk4":
            raise InputError("the closed-loop FMU integrates with rk4 between the samples: --method rk4")
    if kind not in KINDS:
        raise InputError(f"unknown FMU kind {kind!r}; choose from {', '.join(KINDS)}")
    if method not in METHODS:
        raise InputError(f"unknown co-simulation method {method!r}; choose from {', '.join(METHODS)}")
    for name, v in (("dt", dt), ("rtol", rtol), ("atol", atol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"the FMU's {name} must be a number > 0, got {v!r}")
    if not (identifier.isidentifier() and identifier.isascii()):
        raise InputError(f"the FMU's model identifier must be a C identifier, got {identifier!r}")
    if len(x0) != plant.nx or not all(math.isfinite(v) for v in x0):
        raise InputError(f"x0 must be {plant.nx} finite numbers ({', '.join(plant.state_names)}), got {x0!r}")


def model_description(plant, x0, kind: str, identifier: str, guid: str, method: str, dt: float,
                      controller: dict | None = None, source_files=()) -> str:
    """The ``modelDescription.xml`` text (FMI 2.0) for ``plant``; see the module docstring.
    ``source_files``: the names under ``sources/`` to list (a source FMU), else none."""
    from furutagen.codegen.sizes import size_context

    unit_u = "V" if plant.actuator == "dcmotor" else "N.m"
    info = PRESET_INFO[plant.preset]
    names, nq = plant.state_names, plant.nq
    rows = []   # (name, attributes, Real attributes, description)
    for i, name in enumerate(names):
        rows.append((name, 'causality="output" variability="continuous" initial="exact"',
                     f'unit="{"rad" if i < nq else "rad/s"}" start="{_real(x0[i])}"', _state_description(plant, i)))
    for i, name in enumerate(names):
        rows.append((f"der({name})", 'causality="local" variability="continuous"',
                     f'unit="{"rad/s" if i < nq else "rad/s2"}" derivative="{i + 1}"', f"d{name}/dt"))
    if controller is None:
        rows.append(("u", 'causality="input" variability="continuous"', f'unit="{unit_u}" start="0.0"',
                     f"input ({plant.input_word}, {plant.input_unit}), saturated at u_max inside the model"))
    else:
        rows.append(("u", 'causality="output" variability="continuous" initial="calculated"', f'unit="{unit_u}"',
                     f"the applied input ({plant.input_word}, {plant.input_unit}): the {controller['kind']} "
                     f"controller's, sampled every {controller['dt']:g} s and held, plus u_ff, saturated at u_max"))
    rows.append(("tau", 'causality="output" variability="continuous" initial="calculated"', 'unit="N.m"',
                 "actuator torque on the arm"))
    rows.append(("energy", 'causality="output" variability="continuous" initial="calculated"', 'unit="J"',
                 f"total energy T + U, U = {size_context(plant)['POTENTIAL_DOC']}"))
    if controller is not None:
        rows.append(("theta0_ref", 'causality="input" variability="continuous"', 'unit="rad" start="0.0"',
                     "arm angle the controller regulates to (read at each sample)"))
        rows.append(("u_ff", 'causality="input" variability="continuous"', f'unit="{unit_u}" start="0.0"',
                     "added to the controller's input at each sample (feedforward or disturbance)"))
        rows.append(("mode", 'causality="output" variability="continuous" initial="calculated"', "",
                     "controller mode: 0 swing (energy pumping), 1 catch (LQR)"))
    values = plant.params.as_dict()
    for name in plant.params.names():
        unit = unit_u if name == "u_max" else _PARAM_UNIT[UNITS[name]]
        unit_attr = f'unit="{unit}" ' if unit else ""
        rows.append((name, 'causality="parameter" variability="tunable" initial="exact"',
                     f'{unit_attr}start="{_real(values[name])}"', DESCRIPTIONS[name]))
    vr = value_references(plant.nx)
    vrs = list(range(2 * plant.nx)) + [vr["u"], vr["tau"], vr["energy"]] \
        + ([vr["ref"], vr["uff"], vr["mode"]] if controller else []) \
        + [vr["param"] + i for i in range(len(plant.params.names()))]
    solver = (f"RK4, substeps of at most {dt:g} s" if method == "rk4" else "adaptive Dormand-Prince 5(4)")
    if controller is not None:
        solver += f"; closed loop with the {controller['kind']} controller sampled every {controller['dt']:g} s"
    files = "".join(f'<File name="{name}"/>' for name in source_files)
    listing = f"><SourceFiles>{files}</SourceFiles></" if source_files else "/>"
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<fmiModelDescription fmiVersion="2.0"',
           f'  modelName="furuta_{plant.preset}_{plant.model}"',
           f'  guid="{guid}"',
           f'  description={quoteattr(f"{_plant_words(plant)}, {plant.model} model, preset {plant.preset} ({plant.actuator}); co-simulation: {solver}, input held over each step")}',
           '  generationTool="furutagen"',
           '  variableNamingConvention="structured"',
           '  numberOfEventIndicators="0">']
    if kind in ("me", "both"):
        out.append(f'  <ModelExchange modelIdentifier="{identifier}" completedIntegratorStepNotNeeded="true" '
                   f'canGetAndSetFMUstate="true"{listing}{"ModelExchange>" if source_files else ""}')
    if kind in ("cs", "both"):
        out.append(f'  <CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="true" '
                   f'canGetAndSetFMUstate="true"{listing}{"CoSimulation>" if source_files else ""}')
    out.append("  <UnitDefinitions>")
    for unit in sorted(_UNITS):
        exps = " ".join(f'{k}="{v}"' for k, v in _UNITS[unit].items())
        out.append(f'    <Unit name="{unit}"><BaseUnit {exps}/></Unit>')
    out += ["  </UnitDefinitions>",
            '  <LogCategories>', '    <Category name="logError" description="errors"/>', '  </LogCategories>',
            f'  <DefaultExperiment startTime="0.0" stopTime="{_real(info.t_final)}" stepSize="0.001"/>',
            "  <ModelVariables>"]
    for index, ((name, attrs, real, desc), vr) in enumerate(zip(rows, vrs), start=1):
        out += [f'    <!-- index {index} -->',
                f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}" {attrs} description={quoteattr(desc)}>',
                f"      <Real {real}/>", "    </ScalarVariable>"]
    index = {name: i for i, (name, *_rest) in enumerate(rows, start=1)}
    outputs = [index[n] for n, attrs, *_ in rows if 'causality="output"' in attrs]
    calculated = [index[n] for n, attrs, *_ in rows if 'initial="calculated"' in attrs]
    derivatives = [index[f"der({n})"] for n in names]
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ["    </Outputs>", "    <Derivatives>"]
    out += [f'      <Unknown index="{i}"/>' for i in derivatives]
    out += ["    </Derivatives>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{i}"/>' for i in sorted(derivatives + calculated)]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def symbolic_plant(plant):
    """The plant whose generated C an FMU holds: ``plant`` itself, or for URDF mechanics
    (``--urdf``) the rigid model with the URDF's parameters (`furutagen.model.urdf.chain_params_from_urdf`:
    a URDF of the shape ``furutagen urdf`` writes, up to 4 links; another shape is refused with one
    `InputError` naming the joint or link), gravity, friction, motor and limit from the rest."""
    if plant.urdf_text is None:
        return plant
    from furutagen.model.plant import make_plant
    from furutagen.model.urdf import chain_params_from_urdf, parse_urdf

    params = chain_params_from_urdf(parse_urdf(plant.urdf_text, "the URDF"), plant.params, "the URDF")
    return make_plant("rigid", params, plant.actuator, plant.preset)


def plant_of_urdf(plant, urdf_file):
    """``fmu --urdf FILE``: the rigid model of the URDF file's mechanics with ``plant``'s gravity,
    friction, motor and limit (`furutagen.model.plant.rigid_plant_of_urdf`)."""
    from furutagen.core.errors import InputError
    from furutagen.model.plant import rigid_plant_of_urdf
    from furutagen.model.urdf import read_urdf

    _text, robot = read_urdf(urdf_file)
    try:
        return rigid_plant_of_urdf(robot, plant, str(urdf_file))
    except InputError as exc:
        raise InputError(f"{exc}; the FMU runs the generated model (simulate's idas, cvodes, scipy and "
                         f"pinocchio engines run this URDF's own mechanics)") from None


def _plant_words(plant) -> str:
    """What the FMU models, in its description: the single pendulum's words for n = 1."""
    return "Furuta pendulum" if plant.n_links == 1 else f"rotary chain of {plant.n_links} links on a Furuta arm"


def _state_description(plant, i: int) -> str:
    """The description of state ``i`` (`Plant.state_names` order): the arm, each link's joint
    angle (relative to the link before, docs/design.md "Rotary chains"), their rates."""
    names, nq = plant.state_names, plant.nq
    if i >= nq:
        return f"rate of {names[i - nq]}"
    if i == 0:
        return "arm angle"
    if plant.n_links == 1:
        return "pendulum angle (0 upright, pi hanging)"
    if i == 1:
        return "link 1's joint angle (0 upright, pi hanging)"
    return f"link {i}'s joint angle relative to link {i - 1} (0 in line)"


def _controller_doc(controller) -> str:
    """The closed loop's one-line description in the wrapper's header comment."""
    if controller is None:
        return "none (u is the input)."
    return (f"the {controller['kind']} controller of furutagen.control sampled every {controller['dt']!r} s, "
            f"K = ({', '.join(f'{k:.6g}' for k in controller['K'])}) (furuta_default_controller).")


def controller_spec(plant, kind: str, dt: float | None = None, **design_options) -> dict:
    """What a closed-loop FMU needs of a controller: `furutagen.control.controller_spec` (the
    plant's default LQR gain for the sample time ``dt``, default 0.002 s, or the gain the
    ``design_options`` give — ``q``, ``r``, ``gain``, ``poles``, ``settings``, ``friction_comp``,
    ``plant_label`` — and its swing-up settings: ``{"K", "dt", "design", "settings"}``) with
    ``"kind"``: "lqr" or "swingup"."""
    from furutagen.control import controller_spec as design

    check_chain_controller(plant, kind)
    if kind not in CONTROLLERS:
        raise InputError(f"unknown FMU controller {kind!r}; choose from {', '.join(CONTROLLERS)}")
    if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise InputError(f"--control-dt must be a sample time > 0 s, got {dt!r}")
    return {**design(plant, dt, **design_options), "kind": kind}


def _wrapper_source(plant, x0, kind, method, dt, rtol, atol, controller=None) -> str:
    from furutagen.codegen import BANNER, c_number, comment_text, render_template

    text = resources.files("furutagen.codegen").joinpath("templates", "fmu", WRAPPER).read_text(encoding="utf-8")
    ctrl_kind = {"lqr": "FURUTA_CTRL_LQR", "swingup": "FURUTA_CTRL_SWINGUP"}.get((controller or {}).get("kind"), "0")
    return render_template(text, {**_size_words(plant),
        "CONTROLLER": int(controller is not None), "CONTROLLER_KIND": ctrl_kind,
        "CONTROLLER_DOC": comment_text(_controller_doc(controller)),
        "BANNER": BANNER, "INPUT_UNIT": plant.input_unit,
        "CAN_ME": int(kind in ("me", "both")), "CAN_CS": int(kind in ("cs", "both")),
        "METHOD": 2 if method == "rk4" else 1,
        "METHOD_DOC": (f"classic RK4 substeps of at most {dt!r} s (furuta_rk4_step)" if method == "rk4"
                       else f"adaptive Dormand-Prince 5(4) (furuta_dopri_segment), rtol {rtol!r}, atol {atol!r}"),
        "DT": c_number(dt, False), "RTOL": c_number(rtol, False), "ATOL": c_number(atol, False),
        "X0": ", ".join(c_number(v, False) for v in x0),
    })


def _doc_columns(refs: str, name: str) -> str:
    """The value-reference and name columns of a line of the wrapper's header comment."""
    return f"{refs:<6}{name:<29}  "


def _size_words(plant) -> dict:
    """The wrapper's value references and the words of its comments and messages that follow
    from the state's size (`value_references`); for nx = 4 exactly the text it held before chains."""
    nx, names = plant.nx, plant.state_names
    vr = value_references(nx)
    context = {f"VR_{key.upper()}": value for key, value in vr.items() if key not in ("x", "param")}
    context.update({
        "NX": nx,
        "DOC_X": _doc_columns(f"0..{nx - 1}", " ".join(names)),
        "DOC_DER": _doc_columns(f"{nx}..{2 * nx - 1}", f"der({names[0]}) .. der({names[-1]})"),
        **{f"DOC_{key.upper()}": _doc_columns(str(vr[key]), label) for key, label in
           (("u", "u"), ("tau", "tau"), ("energy", "energy"), ("ref", "theta0_ref"), ("uff", "u_ff"),
            ("mode", "mode"))},
    })
    return context


def _without_idas(header: str) -> str:
    """The FMU's copy of furuta.h: no IDAS (an FMU needs only libm; see furuta.h's FURUTA_HAVE_IDAS)."""
    marker = "#ifndef FURUTA_HAVE_IDAS\n"
    if marker not in header:
        raise RuntimeError("furuta.h no longer has its FURUTA_HAVE_IDAS switch")
    return header.replace(marker, "/* FMU build: no SUNDIALS */\n#define FURUTA_HAVE_IDAS 0\n" + marker, 1)


def fmu_sources(plant, x0=None, kind: str = "both", method: str = "rk4", dt: float = 1e-3,
                rtol: float = 1e-9, atol: float = 1e-9, identifier: str | None = None,
                controller: dict | None = None, sources: bool = False):
    """What `build_fmu` compiles and zips, without compiling: (C files, modelDescription.xml,
    GUID, modelIdentifier). The C files are exactly the FMU's (``sources/`` of a source FMU):
    the generated model without IDAS, the integrators, the wrapper, the GUID header and, with a
    controller, ``furuta_control.c/.h``. The GUID hashes the description (before the GUID goes
    in) and every C source, so it changes with any parameter's start value, option or generated line."""
    from furutagen import codegen
    from furutagen.codegen.cbuild import MODEL_SOURCES

    from furutagen.sim.simulation import default_x0

    plant = symbolic_plant(plant)
    x0 = tuple(float(v) for v in (default_x0(plant) if x0 is None else x0))
    identifier = _identifier(plant) if identifier is None else identifier   # "" is refused, not the default
    _check(plant, x0, kind, method, dt, rtol, atol, identifier, controller)
    generated = codegen.generate(plant, controller=controller)
    names = list(MODEL_SOURCES) + list(HEADERS) + (list(CONTROL_FILES) if controller else [])
    files = {name: generated[name] for name in names}
    files["furuta.h"] = _without_idas(files["furuta.h"])
    files[WRAPPER] = _wrapper_source(plant, x0, kind, method, dt, rtol, atol, controller)
    listed = sorted([*files, GUID_HEADER]) if sources else []
    placeholder = model_description(plant, x0, kind, identifier, "@GUID@", method, dt, controller, listed)
    digest = hashlib.sha256("".join(f"{k}\0{v}\0" for k, v in sorted({**files, "md": placeholder}.items()))
                            .encode()).digest()
    guid = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    from furutagen.codegen import BANNER

    files[GUID_HEADER] = (f"/* {BANNER} */\n/* The GUID of the FMU these sources belong to (a hash of its model "
                          f"description and sources). */\n#define FURUTA_FMU_GUID \"{guid}\"\n")
    return dict(sorted(files.items())), placeholder.replace("@GUID@", guid), guid, identifier


def build_description(identifier: str, files) -> str:
    """``sources/buildDescription.xml``: every ``.c`` file of ``files`` in one C99 source file set."""
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<fmiBuildDescription fmiVersion="3.0">',
           f'  <BuildConfiguration modelIdentifier="{identifier}" description="furutagen: the generated model, '
           'its integrators and the FMI 2.0 wrapper; needs only the C standard library and libm">',
           '    <SourceFileSet language="C99">']
    out += [f'      <SourceFile name="{name}"/>' for name in sorted(files) if name.endswith(".c")]
    out += ["    </SourceFileSet>", "  </BuildConfiguration>", "</fmiBuildDescription>", ""]
    return "\n".join(out)


def build_fmu(plant, x0=None, kind: str = "both", method: str = "rk4", dt: float = 1e-3,
              rtol: float = 1e-9, atol: float = 1e-9, identifier: str | None = None,
              controller: dict | None = None, sources: bool = False) -> bytes:
    """The FMU (zip bytes) of ``plant``; see the module docstring.

    Parameters
    ----------
    plant : Plant (its parameters are the parameters' start values; actuator and model fixed);
        a plant of URDF mechanics gives the rigid model of its URDF's parameters (`symbolic_plant`)
    x0 : (nx,) start state ``plant.state_names`` (theta0 .. thetan, dtheta0 .. dthetan), rad,
        rad/s; default the preset's (`furutagen.sim.simulation.default_x0`)
    kind : "cs", "me" or "both" (a closed loop: "cs")
    method, dt, rtol, atol : the co-simulation integrator (see the module docstring)
    identifier : modelIdentifier (default ``furuta_<preset>_<model>``)
    controller : None (the open plant, input ``u``) or a `controller_spec` (the closed loop)
    sources : also pack ``sources/`` and ``sources/buildDescription.xml`` (a source FMU)
    """
    from furutagen.codegen.cbuild import MODEL_SOURCES, compile_shared

    files, xml, _, identifier = fmu_sources(plant, x0, kind, method, dt, rtol, atol, identifier,
                                            controller, sources)
    extra = [n for n in files if n.endswith(".c") and n not in (WRAPPER, *MODEL_SOURCES)]
    with tempfile.TemporaryDirectory(prefix="furutagen-fmu-") as tmp:
        so = compile_shared(files, WRAPPER, Path(tmp) / f"{identifier}.so", include_dirs=[fmi_headers()],
                            extra_sources=extra)
        binary = so.read_bytes()
    entries = {"modelDescription.xml": xml.encode(), f"binaries/linux64/{identifier}.so": binary}
    if sources:
        entries.update({f"sources/{name}": text.encode() for name, text in files.items()})
        entries["sources/buildDescription.xml"] = build_description(identifier, files).encode()
    return _zip(entries)


def _zip(entries: dict[str, bytes]) -> bytes:
    """A deterministic zip: sorted names, fixed time stamps."""
    import io

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            z.writestr(info, entries[name])
    return buf.getvalue()


def write_fmu(path, plant, **options) -> Path:
    """`build_fmu` written atomically to ``path`` (through `furutagen.core.files.write_file`)."""
    from furutagen.core.files import check_output_file, write_file

    check_output_file(path)   # an unwritable --out fails before the build
    data = build_fmu(plant, **options)
    return write_file(path, data)
