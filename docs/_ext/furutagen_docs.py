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

``furutagen-table``
    A table of numbers read from the JSON files a command writes: the argument is one command
    line with ``{out}`` (a fresh folder) and ``{row}`` (each of ``:rows:``) in it; the command
    runs once per row, and each line of the body is a column, ``HEADER | SOURCE [FORMAT]
    [*SCALE]``: SOURCE is ``{row}`` or ``FILE dotted.path`` in the row's output folder
    (``SIZE.json image.flash``), FORMAT a Python format spec (``,.0f``), SCALE a factor applied
    first (``*1e-6``). ``:setup: LINE`` runs one command before the rows, in a folder the rows
    name ``{tmp}`` (``control trajopt ... --out {tmp}/traj``). The command lines are shown under
    the table. A missing field or a failed command fails the build, so a page's table is what
    the command prints today.

``furutagen-layers``
    The layer table of `furutagen.core.layers` (the one the import test enforces), bottom layer
    first, each subpackage with the first sentence of its docstring (what it owns) and its
    docstring's ``May import:`` sentence.

``furutagen-session``
    A session of command lines run one after the other in one fresh folder (each body line
    ``$ furutagen ARGS``; the folder is the working directory, so later commands read what
    earlier ones wrote): each command and what it printed (stdout and stderr as a terminal shows
    them). ``:head: N`` keeps each command's first N lines; ``:grep:`` is not offered (a session
    reads as a whole). Any exit code but 0 fails the build, except the last command's when
    ``:exit: N`` expects it (an error example after the commands that prepare it).

Python snippets
    Every ```` ```python ```` block of every page is run by the build (in a fresh folder, each
    in its own interpreter, this checkout first on the path); one that raises fails the build.
    HTML comments just above a block prepare it: ``<!-- snippet: furutagen ARGS -->`` runs a
    command in the folder first (``codegen --casadi DIR``), ``<!-- snippet: after the previous
    -->`` runs the page's previous block before it (a continuation), ``<!-- snippet: skip
    REASON -->`` leaves it out and says why in the build's log.

``furutagen-bench`` and ``{bench}``
    A benchmark's numbers, rendered from its committed JSON: ``_ext/furutagen_bench.py``.

Only cheap commands belong in ``furutagen-run`` (derive, linearize, presets, control lqr ...):
the pages are built by the test command.
"""
from __future__ import annotations

import os
import re
import shlex
import time
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive, directives
from sphinx.util import logging

from furutagen_bench import BenchError, _at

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


def _invoke(args, cwd):
    """Run ``furutagen ARGS`` in process in the folder ``cwd``: (click's result, the traceback of an
    exception that is not an exit, or "", seconds)."""
    from click.testing import CliRunner

    from furutagen.cli import main

    here = os.getcwd()
    os.chdir(cwd)
    try:
        start = time.perf_counter()
        result = CliRunner().invoke(main, args, prog_name="furutagen", catch_exceptions=True)
        seconds = time.perf_counter() - start
    finally:
        os.chdir(here)
    trace = ""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        import traceback

        trace = "".join(traceback.format_exception(result.exception))
    return result, trace, seconds


def _run(args):
    """Run ``furutagen ARGS`` in process from the repository; (exit code, stdout, stderr, seconds)."""
    result, trace, seconds = _invoke(args, REPO)
    if trace:
        return 99, result.stdout, trace, seconds
    return result.exit_code, result.stdout, result.stderr, seconds


def _run_in(args, cwd):
    """Run ``furutagen ARGS`` in process in ``cwd``; (exit code, what it printed as a terminal
    shows stdout and stderr together, seconds)."""
    result, trace, seconds = _invoke(args, cwd)
    return (99 if trace else result.exit_code), result.output + trace, seconds


class FurutagenSession(Directive):
    """``furutagen-session``: command lines run in sequence in one fresh folder, as a transcript.

    ``:exit: N`` is the exit code expected of the last command (an error example after the
    commands that prepare it); every other command must exit 0. ``:files: PATH, PATH`` copies
    files of the repository into the folder first, at the same relative paths (a page's
    ``--urdf examples/...``).
    """

    has_content = True
    option_spec = {"head": directives.positive_int, "exit": directives.nonnegative_int,
                   "files": directives.unchanged_required}

    def run(self):
        import tempfile

        _depends_on_the_package(self)
        lines = [" ".join(line.split()) for line in self.content if line.strip()]
        if not lines or not all(line.startswith("$ furutagen ") for line in lines):
            raise self.error("furutagen-session: every line is '$ furutagen ARGS'")
        head = self.options.get("head")
        shown = []
        with tempfile.TemporaryDirectory(prefix="furutagen-docs-session-") as tmp:
            import shutil

            for name in [f.strip() for f in self.options.get("files", "").split(",") if f.strip()]:
                source = (REPO / name).resolve()
                if REPO not in source.parents or not source.is_file():
                    raise self.error(f"furutagen-session :files: no file {name!r} in the repository")
                (Path(tmp) / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, Path(tmp) / name)
                self.state.document.settings.env.note_dependency(str(source))
            for k, line in enumerate(lines):
                args = shlex.split(line[len("$ furutagen "):])
                code, out, seconds = _run_in(args, tmp)
                want = self.options.get("exit", 0) if k == len(lines) - 1 else 0
                if code != want:
                    detail = out.strip().splitlines()[-12:]
                    raise self.error(f"`{line[2:]}` exited {code}, expected {want}:\n" + "\n".join(detail))
                logger.info(f"furutagen-session: {line[2:]} ({seconds:.1f} s)")
                printed = out.rstrip("\n").splitlines()
                if head is not None and len(printed) > head:
                    printed = printed[:head] + ["..."]
                shown += [line, *printed]
                if code:
                    shown += ["$ echo $?", str(code)]
        return [_console("\n".join(shown), BUILT)]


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


def _fill(line: str, **paths) -> str:
    """``line`` with ``{name}`` replaced by ``paths[name]``; a None path drops ``{name}/``."""
    for name, value in paths.items():
        line = line.replace(f"{{{name}}}/", "") if value is None else line.replace(f"{{{name}}}", value)
    return line


#: command line -> {JSON file name: its data}, for the tables of one build
_JSON_OUTPUTS: dict = {}


class FurutagenTable(Directive):
    """``furutagen-table``: a command's JSON numbers as a table, one command run per row."""

    required_arguments = 1
    final_argument_whitespace = True
    has_content = True
    option_spec = {"rows": directives.unchanged_required, "setup": directives.unchanged_required}

    def _command(self, line: str, **paths) -> dict:
        """Run ``furutagen LINE`` (``{out}``, ``{tmp}`` filled from ``paths``); its output folder's
        JSON files, by name (``{out}``'s; ``{}`` for a setup line)."""
        import json

        code, text, err, seconds = _run(shlex.split(_fill(line, **paths)))
        if code != 0:
            detail = (err or text).strip().splitlines()[-12:]
            raise self.error(f"`furutagen {line}` exited {code}:\n" + "\n".join(detail))
        logger.info(f"furutagen-table: furutagen {line} ({seconds:.1f} s)")
        out = Path(paths["out"]) if "out" in paths else None
        return {f.name: json.loads(f.read_text()) for f in out.glob("*.json")} if out else {}

    def run(self):
        import json
        import tempfile

        _depends_on_the_package(self)
        template = " ".join(self.arguments[0].split())
        rows = [r.strip() for r in self.options.get("rows", "").split(",") if r.strip()] or [""]
        columns = []
        for line in self.content:
            if not line.strip():
                continue
            header, _, spec = (part.strip() for part in line.partition("|"))
            parts = spec.split()
            scale = float(parts.pop()[1:]) if len(parts) > 1 and parts[-1].startswith("*") else 1.0
            columns.append((header, parts, scale))
        if not columns:
            raise self.error("furutagen-table needs one 'HEADER | SOURCE' line per column")
        setup = " ".join(self.options.get("setup", "").split())
        body, shown = [], []
        shown_paths = {"out": "out", "tmp": None}      # as a user would type them: --out out, traj/...
        if setup:
            shown.append(f"$ furutagen {_fill(setup, **shown_paths)}")
        with tempfile.TemporaryDirectory(prefix="furutagen-docs-") as shared:
            for row in rows:
                line = template.replace("{row}", row)
                key = (setup, line)
                if key not in _JSON_OUTPUTS:         # a second table of the same command reads the first run
                    if setup and (setup, None) not in _JSON_OUTPUTS:
                        self._command(setup, tmp=shared)
                        _JSON_OUTPUTS[(setup, None)] = {}
                    with tempfile.TemporaryDirectory(prefix="furutagen-docs-") as tmp:
                        _JSON_OUTPUTS[key] = self._command(line, out=str(Path(tmp) / "out"), tmp=shared)
                files = _JSON_OUTPUTS[key]
                shown.append(f"$ furutagen {_fill(line, **shown_paths)}")
                body.append(self._cells(columns, row, line, files))
        width = max(4, 100 // len(columns))
        return [_table([c[0] for c in columns], body, [width] * len(columns)), _console("\n".join(shown), BUILT)]

    def _cells(self, columns, row, line, files) -> list:
        """One row's cells: the row's name or its JSON fields, formatted."""
        cells = []
        for header, parts, scale in columns:
            if parts == ["{row}"]:
                cells.append(row)
                continue
            if len(parts) not in (2, 3):
                raise self.error(f"column {header!r}: SOURCE must be {{row}} or 'FILE dotted.path [FORMAT]'")
            name, path, fmt = (parts + [""])[:3]
            if name not in files:
                raise self.error(f"column {header!r}: `furutagen {line}` wrote no {name} "
                                 f"(it wrote {', '.join(sorted(files)) or 'no JSON'})")
            try:
                value = _at(files[name], path, name)      # the bench tables' dotted-path reader
            except BenchError as exc:
                raise self.error(f"column {header!r}: {exc}") from None
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = value * scale if scale != 1.0 else value
                cells.append(format(value, fmt) if fmt else (f"{value:.4g}" if isinstance(value, float)
                                                           else str(value)))
            else:
                cells.append(str(value))
        return cells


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


#: the HTML comment that prepares the ```python block below it
_SNIPPET_NOTE = re.compile(r"^<!--\s*snippet:\s*(.*?)\s*-->\s*$")


def python_snippets(page: Path) -> list:
    """The page's ```python blocks as dicts: ``line`` (1-based), ``code``, ``setup`` (furutagen
    command lines), ``after`` (run the previous block first), ``skip`` (the reason, or None)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found, i = [], 0
    while i < len(lines):
        if lines[i].strip() != "```python":
            i += 1
            continue
        notes, j = [], i - 1
        while j >= 0 and _SNIPPET_NOTE.match(lines[j].strip()):
            notes.insert(0, _SNIPPET_NOTE.match(lines[j].strip()).group(1))
            j -= 1
        end = next((k for k in range(i + 1, len(lines)) if lines[k].strip() == "```"), len(lines))
        snippet = {"line": i + 1, "code": "\n".join(lines[i + 1:end]) + "\n", "setup": [], "after": False,
                   "skip": None}
        for note in notes:
            if note.startswith("furutagen "):
                snippet["setup"].append(shlex.split(note)[1:])
            elif note == "after the previous":
                snippet["after"] = True
            elif note.startswith("skip"):
                snippet["skip"] = note[4:].strip() or "no reason given"
            else:
                raise ValueError(f"{page.name}:{j + 1}: unknown snippet note {note!r}")
        found.append(snippet)
        i = end + 1
    return found


def run_snippet(page: Path, snippets: list, k: int) -> str | None:
    """Run ``snippets[k]`` of ``page`` in a fresh folder; None when it ran, else what failed."""
    import subprocess
    import sys
    import tempfile

    snippet = snippets[k]
    code = snippet["code"]
    j = k
    while snippets[j]["after"] and j > 0:        # a continuation: the blocks it continues, first
        j -= 1
        code = snippets[j]["code"] + code
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    with tempfile.TemporaryDirectory(prefix="furutagen-snippet-") as tmp:
        for args in [a for s in snippets[j:k + 1] for a in s["setup"]]:
            done = subprocess.run([sys.executable, "-m", "furutagen.cli", *args], cwd=tmp, env=env,
                                  capture_output=True, text=True, timeout=600)
            if done.returncode != 0:
                return f"its setup `furutagen {shlex.join(args)}` exited {done.returncode}: {done.stderr.strip()[-800:]}"
        done = subprocess.run([sys.executable, "-c", code], cwd=tmp, env=env, capture_output=True, text=True,
                              timeout=600)
    if done.returncode != 0:
        return f"it exited {done.returncode}:\n{done.stderr.strip()[-1500:]}"
    return None


def _run_every_snippet(app):
    """builder-inited: run every page's Python blocks; a failure is a warning (the -W build fails)."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = []
    for page in sorted(Path(app.srcdir).rglob("*.md")):
        if "_build" in page.parts:
            continue
        try:
            snippets = python_snippets(page)
        except ValueError as exc:
            logger.warning(str(exc))
            continue
        for k, snippet in enumerate(snippets):
            if snippet["skip"]:
                logger.info(f"snippet {page.name}:{snippet['line']} not run: {snippet['skip']}")
            else:
                jobs.append((page, snippets, k))
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda job: run_snippet(*job), jobs))
    for (page, snippets, k), failure in zip(jobs, results):
        if failure:
            logger.warning(f"the Python snippet at {page.relative_to(app.srcdir)}:{snippets[k]['line']} failed: {failure}")
    logger.info(f"ran {len(jobs)} Python snippets of the pages ({time.perf_counter() - start:.1f} s)")


def setup(app):
    app.connect("builder-inited", _run_every_snippet)
    app.add_directive("furutagen-layers", FurutagenLayers)
    app.add_directive("furutagen-run", FurutagenRun)
    app.add_directive("furutagen-table", FurutagenTable)
    app.add_directive("furutagen-session", FurutagenSession)
    app.add_directive("furutagen-commands", FurutagenCommands)
    app.add_directive("furutagen-command-table", FurutagenCommandTable)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
