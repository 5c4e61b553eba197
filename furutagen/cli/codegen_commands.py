"""The commands codegen and fmu: generated C and the FMU."""
from __future__ import annotations

import click

from furutagen.cli.common import (any_design_option, control_dt_help, convention_option, design_kwargs,
                                  design_options, get_convention, handle_errors, model_options, parse_x0,
                                  plant_label, refuse_empty_path, resolve_plant, rig_profile_option,
                                  urdf_option)
from furutagen.cli.group import main
from furutagen.cli.common import u_max_option, with_u_max  # the limits group (tests/test_option_table.py)


@main.command()
@model_options
@click.option("--out", "out_dir", default="generated", show_default=True, type=click.Path(file_okay=False),
              help="Output folder of the C sources and build files (with --check: the folder compared).")
@click.option("--float", "single", is_flag=True, help="Single precision (for microcontrollers; no IDAS).")
@click.option("--check", is_flag=True, help="Regenerate in memory; exit 1 if DIR differs.")
@click.option("--prefix", default="furuta", show_default=True, metavar="NAME",
              help="Prefix of every C symbol, macro, header and library (NAME_fd, NAME.h, libNAME.a, "
                   "CMake target NAME), so two models link into one program.")
@click.option("--casadi", "casadi_dir", default=None, type=click.Path(file_okay=False), metavar="DIR",
              help="Also write the CasADi functions as serialised DIR/NAME.casadi files (casadi.Function.load).")
@click.option("--force", is_flag=True,
              help="Replace the generated files of another model (or preset, parameters, precision, "
                   "prefix) in --out; without it such a folder is refused.")
@click.option("--nmpc", is_flag=True,
              help="Add the generated NMPC (default settings, the plant's u_max): make furuta_sim_nmpc "
                   "builds furuta_sim with --controller nmpc.")
@convention_option
@design_options
@u_max_option
@handle_errors
@rig_profile_option
def codegen(model, preset, params_file, sets, out_dir, single, check, prefix, casadi_dir, force, nmpc, convention,
            q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets, u_max):
    """Emit C code and its build files.

    Model functions, IDAS simulator, dependency-free integrators, build files.

    The parameters stay a run-time vector; the preset (with --params/--set) gives its defaults
    and the actuator (--preset qube2: the input is a motor voltage). A rotary chain (--preset
    double, [link.k] tables) gets the model, the integrators, IDAS, the LQR at all-up and its
    closed loop, sized by the header (FURUTA_NX), and with --nmpc its NMPC; the swing-up is the
    single pendulum's.
    """
    from furutagen import codegen as cg
    from furutagen.control import controller_spec
    from furutagen.core.errors import InputError

    cg.check_prefix(prefix)
    if nmpc and (single or prefix != cg.DEFAULT_PREFIX or check):
        raise InputError("--nmpc adds double-precision C with the furuta prefix: not with --float, --prefix "
                         "or --check")
    sets = with_u_max(sets, u_max)
    plant = resolve_plant(model, preset, params_file, sets, chains=True)
    conv = get_convention(convention).for_plant(plant)
    # the default controller is designed here and rendered by codegen (which never designs)
    spec = controller_spec(plant, plant_label=plant_label(plant, params_file, sets),
                           **design_kwargs(plant, conv, params_file, q_text, r_value, gain_text, poles_text,
                                           friction_comp, swingup_sets))
    if check:
        if casadi_dir is not None:
            raise InputError("--check compares the C folder; give --casadi without --check")
        cg.check(out_dir, plant, single, prefix, spec)
        click.echo(f"{out_dir} is up to date", err=True)
        return
    from furutagen.core.files import check_output_dir, write_folder

    check_output_dir(out_dir)
    if casadi_dir is not None:
        check_output_dir(casadi_dir)
    files = cg.generate(plant, single, prefix, spec)
    if nmpc:    # designed here (codegen renders the problem it is given)
        from furutagen.codegen.nmpc import generate_program
        from furutagen.control.nmpc import build_problem

        files = generate_program(build_problem(plant), files)
    if not force:
        _refuse_another_model(out_dir, files["MANIFEST.json"])
    paths = write_folder(out_dir, files)
    click.echo(f"wrote {len(paths)} files to {out_dir}; build with: make -C {out_dir}"
               + (f" (and make -C {out_dir} furuta_sim_nmpc)" if nmpc else ""), err=True)
    if casadi_dir is not None:
        from furutagen.interop.control import save_casadi

        saved = save_casadi(plant, casadi_dir)
        click.echo(f"wrote {len(saved)} CasADi functions to {casadi_dir} (casadi.Function.load)", err=True)


#: What makes generated files another model's: the MANIFEST.json keys that shape the code.
_IDENTITY = ("model", "preset", "actuator", "precision", "prefix", "parameters")


def _refuse_another_model(out_dir, manifest_text: str) -> None:
    """An `InputError` when ``out_dir`` holds the generated files of another model (its
    MANIFEST.json differs in `_IDENTITY`): running ``codegen`` from the repository root would
    otherwise overwrite the committed ``generated/`` with, say, the qube2 model."""
    import json
    from pathlib import Path

    from furutagen.core.errors import InputError

    path = Path(out_dir) / "MANIFEST.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        raise InputError(f"{out_dir} holds a MANIFEST.json that is not furutagen's: give --force "
                         "to write the generated files there anyway, or another --out") from None
    new = json.loads(manifest_text)
    if not isinstance(old, dict):
        old = {}
    differ = [k for k in _IDENTITY if old.get(k) != new.get(k)]
    if not differ:
        return

    def show(m):
        return (f"model {m.get('model')}, preset {m.get('preset')}, {m.get('actuator')}, "
                f"{m.get('precision')}, prefix {m.get('prefix')}")

    what = ", ".join(differ)
    raise InputError(f"{out_dir} holds the generated files of another model ({show(old)}; this run: "
                     f"{show(new)}; they differ in {what}): give --force to replace them, or another --out")


@main.command()
@model_options
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The FMU file to write (FILE.fmu).")
@click.option("--kind", type=click.Choice(["cs", "me", "both"]), default=None,
              help="cs: co-simulation; me: model exchange; both: one FMU with both "
                   "[default: both; with --controller: cs, the only choice].")
@click.option("--x0", default=None,
              help="Start values of the state th0,th1,dth0,dth1 (a chain: th0..thn,dth0..dthn; default: the preset's).")
@click.option("--method", type=click.Choice(["rk4", "dopri"]), default="rk4", show_default=True,
              help="Co-simulation integrator within each communication step (input held).")
@click.option("--dt", default=1e-3, show_default=True, type=float, help="Largest RK4 substep, s.")
@click.option("--rtol", default=1e-9, show_default=True, type=float, help="dopri relative tolerance.")
@click.option("--atol", default=1e-9, show_default=True, type=float, help="dopri absolute tolerance.")
@click.option("--identifier", default=None, help="modelIdentifier (default furuta_PRESET_MODEL).")
@click.option("--sources", is_flag=True,
              help="Also pack the C sources and sources/buildDescription.xml (a source FMU that FMPy, "
                   "Simulink or any FMI tool compiles on its own platform, e.g. Windows).")
@click.option("--controller", type=click.Choice(["lqr", "swingup"]), default=None,
              help="Export the closed loop: furutagen's controller (default design for the plant) sampled "
                   "inside the FMU; inputs theta0_ref and u_ff, outputs u (applied) and mode.")
@click.option("--control-dt", default=None, type=float,
              help=control_dt_help(what="The controller's sample time, s"))
@urdf_option
@convention_option
@design_options
@u_max_option
@handle_errors
def fmu(model, preset, params_file, sets, urdf_file, out, kind, x0, method, dt, rtol, atol, identifier, sources, controller,
        control_dt, convention, q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets, u_max):
    """Build an FMI 2.0 FMU from the generated C.

    Linux x86-64 binary (with --sources also the C sources, for any platform); input u (V or N m),
    outputs the state (theta0 theta1 dtheta0 dtheta1; a rotary chain's theta0..thetan,
    dtheta0..dthetan), tau, energy, every parameter tunable (a chain's per link: l2 L2 m2 ...),
    the plant's values as start values. With --controller, the closed loop (single pendulum). Simulink: FMU Import block; OpenModelica:
    importFMU("FILE.fmu"). With --urdf, the rigid model of the URDF's masses, lengths, inertias
    and damping (a URDF of the shape 'furutagen urdf' writes, up to 4 links).
    """
    from furutagen.core.errors import InputError
    from furutagen.core.files import check_output_file

    check_output_file(out, suffixes=(".fmu",))   # FMI tools open an FMU by its name: refused before any work
    sets = with_u_max(sets, u_max)
    refuse_empty_path(urdf_file, "--urdf")
    plant = resolve_plant(model, preset, params_file, sets, chains=True)   # a chain: the open loop
    from furutagen.interop.fmu import check_chain_controller, controller_spec, plant_of_urdf, write_fmu

    if urdf_file is not None:         # the rigid model of the URDF's parameters
        plant = plant_of_urdf(plant, urdf_file)
    if controller is not None:
        check_chain_controller(plant, controller)   # before any design

    if controller is None and control_dt is not None:
        raise InputError("--control-dt is the sample time of --controller: give --controller lqr|swingup")
    designed = any_design_option(q_text, r_value, gain_text, poles_text, friction_comp, swingup_sets)
    if controller is None and designed:
        raise InputError("the design options shape the closed loop: give --controller lqr|swingup")
    conv = get_convention(convention)
    spec = controller_spec(plant, controller, control_dt, plant_label=plant_label(plant, params_file, sets),
                           **design_kwargs(plant, conv, params_file, q_text, r_value, gain_text, poles_text,
                                           friction_comp, swingup_sets)) if controller else None
    kind = kind or ("cs" if controller else "both")
    state = parse_x0(x0, get_convention("furutagen").for_plant(plant)) if x0 is not None else None
    write_fmu(out, plant, x0=state, kind=kind, method=method, dt=dt, rtol=rtol, atol=atol,
              identifier=identifier, controller=spec, sources=sources)
    what = f"closed loop with {controller} at {spec['dt']:g} s" if spec else f"input in {plant.input_unit}"
    click.echo(f"wrote {out} ({kind}, {plant.preset} {plant.model}, {what}"
               f"{', with sources' if sources else ''})", err=True)
