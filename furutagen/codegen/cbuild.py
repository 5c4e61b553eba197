"""Compile a self-contained shared library from the generated C plus one extra source.

The FMU and the Gymnasium environments link the generated model (``furuta.c``,
``furuta_model.c``) and the explicit integrators (``furuta_integrators.c``,
``furuta_torque.c``) with a wrapper of their own. They never need SUNDIALS: the library is
built with hidden visibility and ``--gc-sections``, so only the wrapper's exported functions
and what they reach are kept (``furuta_simulate.c``, the one user of IDAS, is not linked), and
``--no-undefined`` proves that nothing outside libc and libm is left to resolve at load time.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from furutagen.core.errors import ToolchainError

#: The generated sources the wrappers link (no IDAS, no controller, no furuta_sim).
MODEL_SOURCES = ("furuta.c", "furuta_model.c", "furuta_integrators.c", "furuta_torque.c")
#: Flags of every build: optimised, position independent, only the exported API visible.
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-ffunction-sections", "-fdata-sections")
LDFLAGS = ("-shared", "-Wl,--gc-sections", "-Wl,--no-undefined")
#: The wrapper itself is compiled with the generated code's strict warnings.
STRICT = ("-Wall", "-Wextra", "-Werror", "-pedantic")


def compiler() -> str:
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise ToolchainError(f"building the library needs a C compiler ({cc} not found)")
    return cc


def compile_shared(files: dict[str, str], wrapper: str, out: Path, include_dirs=(), defines=()) -> Path:
    """Compile ``MODEL_SOURCES`` of ``files`` and the source named ``wrapper`` into ``out``.

    Parameters
    ----------
    files : name -> text; the generated C (`furutagen.codegen.generate`) plus the wrapper
    wrapper : the name in ``files`` of the wrapper source (strict warnings apply to it)
    out : the shared library to write (its folder must exist)
    include_dirs : extra ``-I`` folders (e.g. the FMI headers)
    defines : ``-D`` arguments, e.g. ``('FURUTA_FMU_GUID="{...}"',)``
    """
    cc = compiler()
    with tempfile.TemporaryDirectory(prefix="furutagen-cc-") as tmp:
        for name, text in files.items():
            Path(tmp, name).write_text(text)
        flags = [*CFLAGS, *(f"-I{d}" for d in include_dirs), f"-I{tmp}", *(f"-D{d}" for d in defines)]
        objects = []
        for name in (*MODEL_SOURCES, wrapper):
            obj = str(Path(tmp, name[:-2] + ".o"))
            extra = STRICT if name == wrapper else ()
            _run([cc, *flags, *extra, "-c", str(Path(tmp, name)), "-o", obj])
            objects.append(obj)
        _run([cc, *LDFLAGS, "-o", str(out), *objects, "-lm"])
    return out


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise ToolchainError(f"compiling failed ({' '.join(cmd[:2])} ...):\n{proc.stderr.strip()[-2000:]}")


def cached_shared(files: dict[str, str], wrapper: str, target: str) -> Path:
    """`compile_shared` into the content-hash build cache, built once per content."""
    from furutagen.codegen.engine import cached_build

    key = "".join(f"{k}\0{v}\0" for k, v in sorted(files.items())) + " ".join(CFLAGS + LDFLAGS)
    return cached_build(f"{target}\0{key}", target, lambda folder: compile_shared(files, wrapper, folder / target))
