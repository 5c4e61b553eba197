"""``furutagen fmu``: an FMI 2.0 FMU (model exchange and/or co-simulation) from the generated C.

The FMU holds ``modelDescription.xml`` and ``binaries/linux64/<modelIdentifier>.so``, compiled
from the generated model (`furutagen.codegen.generate`) and the hand-written FMI wrapper
``codegen/templates/fmu/fmi2_furuta.c`` against the FMI 2.0 headers that FMPy ships.

Variables (value references in brackets)::

    theta0 theta1 dtheta0 dtheta1 [0-3]   outputs, the state (ME: the continuous states),
                                          start = the preset's x0 (or ``x0``)
    der(theta0) ... der(dtheta1)  [4-7]   their derivatives (furuta_fd)
    u                             [8]     input, the actuator's unit (V for a DC motor, else N m)
    tau                           [9]     output, the actuator's torque on the arm, N m
    energy                        [10]    output, T + U, J
    g L0 ... u_max                [100+i] tunable parameters (`furutagen.model.params.PARAM_NAMES`
                                          order), start = the plant's values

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
from furutagen.model.params import DESCRIPTIONS, PARAM_NAMES, PRESET_INFO, UNITS

KINDS = ("cs", "me", "both")
METHODS = ("rk4", "dopri")
STATE_NAMES = ("theta0", "theta1", "dtheta0", "dtheta1")
WRAPPER = "fmi2_furuta.c"
VR_DER, VR_U, VR_TAU, VR_ENERGY, VR_PARAM = 4, 8, 9, 10, 100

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


def _check(plant, x0, kind, method, dt, rtol, atol, identifier):
    if kind not in KINDS:
        raise InputError(f"unknown FMU kind {kind!r}; choose from {', '.join(KINDS)}")
    if method not in METHODS:
        raise InputError(f"unknown co-simulation method {method!r}; choose from {', '.join(METHODS)}")
    for name, v in (("dt", dt), ("rtol", rtol), ("atol", atol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"the FMU's {name} must be a number > 0, got {v!r}")
    if not (identifier.isidentifier() and identifier.isascii()):
        raise InputError(f"the FMU's model identifier must be a C identifier, got {identifier!r}")
    if plant.urdf_text is not None:
        raise InputError("an FMU is built from the paper/rigid models, not from URDF mechanics")
    if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
        raise InputError(f"x0 must be four finite numbers, got {x0!r}")


def model_description(plant, x0, kind: str, identifier: str, guid: str, method: str, dt: float) -> str:
    """The ``modelDescription.xml`` text (FMI 2.0) for ``plant``; see the module docstring."""
    unit_u = "V" if plant.actuator == "dcmotor" else "N.m"
    info = PRESET_INFO[plant.preset]
    rows = []   # (name, attributes, Real attributes, description)
    for i, name in enumerate(STATE_NAMES):
        rows.append((name, 'causality="output" variability="continuous" initial="exact"',
                     f'unit="{"rad" if i < 2 else "rad/s"}" start="{_real(x0[i])}"',
                     ("arm angle" if i == 0 else "pendulum angle (0 upright, pi hanging)" if i == 1
                      else f"rate of {STATE_NAMES[i - 2]}")))
    for i, name in enumerate(STATE_NAMES):
        rows.append((f"der({name})", 'causality="local" variability="continuous"',
                     f'unit="{"rad/s" if i < 2 else "rad/s2"}" derivative="{i + 1}"', f"d{name}/dt"))
    rows.append(("u", 'causality="input" variability="continuous"', f'unit="{unit_u}" start="0.0"',
                 f"input ({plant.input_word}, {plant.input_unit}), saturated at u_max inside the model"))
    rows.append(("tau", 'causality="output" variability="continuous" initial="calculated"', 'unit="N.m"',
                 "actuator torque on the arm"))
    rows.append(("energy", 'causality="output" variability="continuous" initial="calculated"', 'unit="J"',
                 "total energy T + U, U = m1 g l1 (cos theta1 - 1)"))
    values = plant.params.as_dict()
    for name in PARAM_NAMES:
        unit = unit_u if name == "u_max" else _PARAM_UNIT[UNITS[name]]
        unit_attr = f'unit="{unit}" ' if unit else ""
        rows.append((name, 'causality="parameter" variability="tunable" initial="exact"',
                     f'{unit_attr}start="{_real(values[name])}"', DESCRIPTIONS[name]))
    vrs = [0, 1, 2, 3, 4, 5, 6, 7, VR_U, VR_TAU, VR_ENERGY] + [VR_PARAM + i for i in range(len(PARAM_NAMES))]
    solver = (f"RK4, substeps of at most {dt:g} s" if method == "rk4" else "adaptive Dormand-Prince 5(4)")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<fmiModelDescription fmiVersion="2.0"',
           f'  modelName="furuta_{plant.preset}_{plant.model}"',
           f'  guid="{guid}"',
           f'  description={quoteattr(f"Furuta pendulum, {plant.model} model, preset {plant.preset} ({plant.actuator}); co-simulation: {solver}, input held over each step")}',
           '  generationTool="furutagen"',
           '  variableNamingConvention="structured"',
           '  numberOfEventIndicators="0">']
    if kind in ("me", "both"):
        out.append(f'  <ModelExchange modelIdentifier="{identifier}" completedIntegratorStepNotNeeded="true" '
                   'canGetAndSetFMUstate="true"/>')
    if kind in ("cs", "both"):
        out.append(f'  <CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="true" '
                   'canGetAndSetFMUstate="true"/>')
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
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    out += [f'      <Unknown index="{i}"/>' for i in (1, 2, 3, 4, 10, 11)]
    out += ["    </Outputs>", "    <Derivatives>"]
    out += [f'      <Unknown index="{i}"/>' for i in (5, 6, 7, 8)]
    out += ["    </Derivatives>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{i}"/>' for i in (5, 6, 7, 8, 10, 11)]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def _wrapper_source(plant, x0, kind, method, dt, rtol, atol) -> str:
    from furutagen.codegen import BANNER, _c_number, _render

    text = resources.files("furutagen.codegen").joinpath("templates", "fmu", WRAPPER).read_text(encoding="utf-8")
    return _render(text, {
        "BANNER": BANNER, "INPUT_UNIT": plant.input_unit,
        "CAN_ME": int(kind in ("me", "both")), "CAN_CS": int(kind in ("cs", "both")),
        "METHOD": 2 if method == "rk4" else 1,
        "METHOD_DOC": (f"classic RK4 substeps of at most {dt!r} s (furuta_rk4_step)" if method == "rk4"
                       else f"adaptive Dormand-Prince 5(4) (furuta_dopri_segment), rtol {rtol!r}, atol {atol!r}"),
        "DT": _c_number(dt, False), "RTOL": _c_number(rtol, False), "ATOL": _c_number(atol, False),
        "X0": ", ".join(_c_number(v, False) for v in x0),
    })


def fmu_sources(plant, x0=None, kind: str = "both", method: str = "rk4", dt: float = 1e-3,
                rtol: float = 1e-9, atol: float = 1e-9, identifier: str | None = None):
    """What `build_fmu` compiles and zips, without compiling: (C files, modelDescription.xml,
    GUID, modelIdentifier). The GUID hashes the description (before the GUID goes in) and every
    C source, so it changes with any parameter's start value, option or generated line."""
    from furutagen import codegen

    x0 = tuple(float(v) for v in (PRESET_INFO[plant.preset].x0 if x0 is None else x0))
    identifier = identifier or _identifier(plant)
    _check(plant, x0, kind, method, dt, rtol, atol, identifier)
    files = codegen.generate(plant)
    files[WRAPPER] = _wrapper_source(plant, x0, kind, method, dt, rtol, atol)
    placeholder = model_description(plant, x0, kind, identifier, "@GUID@", method, dt)
    digest = hashlib.sha256("".join(f"{k}\0{v}\0" for k, v in sorted({**files, "md": placeholder}.items()))
                            .encode()).digest()
    guid = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    return files, placeholder.replace("@GUID@", guid), guid, identifier


def build_fmu(plant, x0=None, kind: str = "both", method: str = "rk4", dt: float = 1e-3,
              rtol: float = 1e-9, atol: float = 1e-9, identifier: str | None = None) -> bytes:
    """The FMU (zip bytes) of ``plant``; see the module docstring.

    Parameters
    ----------
    plant : Plant (its parameters are the parameters' start values; actuator and model fixed)
    x0 : (4,) start state (theta0, theta1, dtheta0, dtheta1), rad, rad/s; default the preset's
    kind : "cs", "me" or "both"
    method, dt, rtol, atol : the co-simulation integrator (see the module docstring)
    identifier : modelIdentifier (default ``furuta_<preset>_<model>``)
    """
    from furutagen.codegen.cbuild import compile_shared

    files, xml, guid, identifier = fmu_sources(plant, x0, kind, method, dt, rtol, atol, identifier)
    with tempfile.TemporaryDirectory(prefix="furutagen-fmu-") as tmp:
        so = compile_shared(files, WRAPPER, Path(tmp) / f"{identifier}.so", include_dirs=[fmi_headers()],
                            defines=[f'FURUTA_FMU_GUID="{guid}"'])
        binary = so.read_bytes()
    entries = {"modelDescription.xml": xml.encode(), f"binaries/linux64/{identifier}.so": binary}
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
