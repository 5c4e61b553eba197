"""Sphinx directives that put the command line's real output on the pages, at build time.

``furutagen-run``
    Runs one command line (the text after ``$ furutagen``) through click's CliRunner in the
    build's process and shows it as a console block: the command, then what it printed. The
    build fails (a warning, and the docs are built with ``-W``) when the exit code is not the
    expected one (``:exit: N``, default 0), so a page can never show a command that no longer
    works. ``:stderr:`` adds what went to stderr (error examples); ``:head: N`` keeps the first
    N lines of the output and marks the cut with ``...``; ``:grep: TEXT`` keeps the lines
    containing TEXT.

``furutagen-commands``
    The reference of one command group, the ``furutagen.cli.<module>`` given as argument
    (``model_commands`` ...): for each command registered by that module, its usage and
    options as ``--help`` prints them. Commands added to the module appear by themselves.

``furutagen-command-table``
    Every command of the click group with its module and first help line: nothing the command
    line offers is left off the documentation.

``furutagen-layers``
    The layer table of `furutagen.core.layers` (the one the import test enforces), bottom layer
    first, each subpackage with the first sentence of its docstring (what it owns) and its
    docstring's ``May import:`` sentence.

Only cheap commands belong in ``furutagen-run`` (derive, linearize, presets, control lqr ...):
the pages are built by the test command.
"""
from __future__ import annotations

import os
import shlex
import time
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive, directives
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: Commands run from the repository's root, so that pages can name its files
#: (``--params examples/qube2-courseware.toml``).
REPO = Path(__file__).resolve().parents[2]


def _walk(group, prefix=()):
    """(path, command) for every command below a click group, sorted by name; path a tuple."""
    import click

    for name in sorted(group.commands):
        cmd = group.commands[name]
        path = (*prefix, name)
        if isinstance(cmd, click.Group):
            yield from _walk(cmd, path)
        else:
            yield path, cmd


def _run(args):
    """Run ``furutagen ARGS`` in process; returns (exit code, stdout, stderr, seconds)."""
    from click.testing import CliRunner

    from furutagen.cli import main

    here = os.getcwd()
    os.chdir(REPO)
    try:
        start = time.perf_counter()
        result = CliRunner().invoke(main, args, prog_name="furutagen", catch_exceptions=True)
        seconds = time.perf_counter() - start
    finally:
        os.chdir(here)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        import traceback

        stderr = "".join(traceback.format_exception(result.exception))
        return 99, result.stdout, stderr, seconds
    return result.exit_code, result.stdout, result.stderr, seconds


def _depends_on_the_package(directive):
    """Re-read the page when any module of the package changes (incremental builds)."""
    env = directive.state.document.settings.env
    for path in sorted((REPO / "furutagen").rglob("*.py")):
        env.note_dependency(str(path))


def _console(text, caption=None):
    """A console literal block, optionally in Sphinx's captioned code-block wrapper."""
    block = nodes.literal_block(text, text)
    block["language"] = "console"
    if caption is None:
        return block
    wrapper = nodes.container("", literal_block=True, classes=["literal-block-wrapper"])
    wrapper += nodes.caption(caption, caption)
    wrapper += block
    return wrapper


#: The caption of every block whose output the build printed.
BUILT = "printed by the command when these pages were built"


class FurutagenRun(Directive):
    """``furutagen-run``: a command and its output, produced by the build."""

    required_arguments = 1
    final_argument_whitespace = True
    option_spec = {"exit": directives.nonnegative_int, "stderr": directives.flag,
                   "head": directives.positive_int, "grep": directives.unchanged_required}

    def run(self):
        _depends_on_the_package(self)
        line = " ".join(self.arguments[0].split())
        args = shlex.split(line)
        code, out, err, seconds = _run(args)
        want = self.options.get("exit", 0)
        if code != want:
            detail = (err or out).strip().splitlines()[-12:]
            raise self.error(f"`furutagen {line}` exited {code}, expected {want}:\n" + "\n".join(detail))
        logger.info(f"furutagen-run: furutagen {line} ({seconds:.1f} s)")
        lines = out.rstrip("\n").splitlines()
        if "grep" in self.options:
            lines = [s for s in lines if self.options["grep"] in s]
        head = self.options.get("head")
        if head is not None and len(lines) > head:
            lines = lines[:head] + ["..."]
        if "stderr" in self.options:
            lines += err.rstrip("\n").splitlines()
        text = f"$ furutagen {line}\n" + "\n".join(lines)
        if code:
            text += f"\n$ echo $?\n{code}"
        return [_console(text, BUILT)]


class FurutagenCommands(Directive):
    """``furutagen-commands MODULE``: the ``--help`` of every command a cli module registers."""

    required_arguments = 1

    def run(self):
        import furutagen.cli as cli
        from furutagen.cli import main

        _depends_on_the_package(self)
        module = f"{cli.__name__}.{self.arguments[0]}"
        found = [(path, cmd) for path, cmd in _walk(main)
                 if getattr(cmd.callback, "__module__", None) == module
                 or getattr(getattr(cmd.callback, "__wrapped__", None), "__module__", None) == module]
        if not found:
            raise self.error(f"no furutagen command is registered by {module}")
        out = []
        for path, _ in found:
            name = " ".join(path)
            code, text, err, _ = _run([*path, "--help"])
            if code != 0:
                raise self.error(f"`furutagen {name} --help` exited {code}: {err.strip()}")
            out.append(nodes.rubric(f"furutagen {name}", f"furutagen {name}"))
            out.append(_console(f"$ furutagen {name} --help\n{text.rstrip()}", BUILT))
        return out


class FurutagenCommandTable(Directive):
    """``furutagen-command-table``: every command with its cli module and first help line."""

    def run(self):
        from furutagen.cli import main

        _depends_on_the_package(self)
        rows = []
        for path, cmd in _walk(main):
            fn = getattr(cmd.callback, "__wrapped__", cmd.callback)
            module = getattr(fn, "__module__", "?").rsplit(".", 1)[-1]
            rows.append([_code_paragraph("furutagen " + " ".join(path)), module,
                         cmd.get_short_help_str(limit=120)])
        return [_table(["command", "cli module", "what it does"], rows, (22, 22, 56))]


def _table(header, rows, widths):
    """A docutils table: ``header`` and each row a list of cells (str or a paragraph node)."""
    table = nodes.table()
    group = nodes.tgroup(cols=len(header))
    table += group
    for width in widths:
        group += nodes.colspec(colwidth=width)
    head, body = nodes.thead(), nodes.tbody()
    group += head
    group += body
    for cells, parent in [(header, head)] + [(r, body) for r in rows]:
        row = nodes.row()
        for cell in cells:
            entry = nodes.entry()
            entry += cell if isinstance(cell, nodes.Node) else nodes.paragraph(text=cell)
            row += entry
        parent += row
    return table


def _plain(text):
    """Docstring text without its inline markup (``code``, `refs`, *emphasis*)."""
    return text.replace("`", "").replace("*", "")


def _code_paragraph(text):
    para = nodes.paragraph()
    para += nodes.literal(text=text)
    return para


class FurutagenLayers(Directive):
    """``furutagen-layers``: the layer table of `furutagen.core.layers`, bottom first.

    For each subpackage of each layer (those present in this checkout): what it owns, the first
    sentence of its docstring, and its docstring's ``May import:`` sentence.
    """

    def run(self):
        import importlib
        import importlib.util

        from furutagen.core.layers import LAYERS

        _depends_on_the_package(self)
        rows = []
        for i, names in enumerate(LAYERS):
            for short in names:
                name = f"furutagen.{short}"
                if importlib.util.find_spec(name) is None:
                    continue            # a layer's slot for a subpackage this checkout lacks
                module = importlib.import_module(name)
                doc = " ".join((module.__doc__ or "").split())
                if not doc:
                    raise self.error(f"{name} has no docstring saying what it owns")
                owns = doc.split(". ")[0].rstrip(".") + "."
                may = doc.split("May import:", 1)[1].strip() if "May import:" in doc else "(not stated)"
                rows.append([str(i), _code_paragraph(name), _plain(owns), _plain(may)])
        return [_table(["layer", "subpackage", "owns", "may import"], rows, (6, 20, 50, 24))]


def setup(app):
    app.add_directive("furutagen-layers", FurutagenLayers)
    app.add_directive("furutagen-run", FurutagenRun)
    app.add_directive("furutagen-commands", FurutagenCommands)
    app.add_directive("furutagen-command-table", FurutagenCommandTable)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
