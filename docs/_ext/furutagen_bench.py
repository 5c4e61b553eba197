"""Benchmark numbers on the pages, rendered by the docs build from the JSON a ``bench/`` script wrote.

The benchmarks take minutes to hours, and the docs are built by the test command, so the build
does not rerun them; it reads the JSON their run committed, so a page cannot drift from it.

``furutagen-bench``
    A table. The argument is the JSON (``bench/X.json``), ``:script:`` the command line that
    wrote it (its first ``bench/*.py`` word must be a script of ``bench/``), ``:header:`` the column
    headers separated by ``|``, and each body line one row, its cells separated by ``|``: text in
    which ``{=PATH}`` is the JSON's value at the dotted PATH (a list item by its index:
    ``rows.0.held``; a key holding dots is matched whole, longest first), ``{=PATH*100:.1f}``
    the value scaled, then formatted (a Python format spec), ``{=OTHER.json#PATH}`` a value of
    another JSON of ``bench/``; ``{=rows.*.T@median}`` an aggregate (median, max, min, count,
    sum, mean, true: how many are true) of a field over a list's items, those without it left
    out; a recorded null shows as a dash, and so does a missing field marked optional
    (``{=per_case.2.settled_time?}``). ``:rows: KEY=LABEL; KEY=LABEL`` repeats every body line once per
    row with ``{row}`` and ``{label}`` replaced. Under the table, for every JSON it read: the
    script, the JSON's date (its ``date`` field, else the date of the commit that last changed
    the file) and the machine load it recorded (every ``load...`` number in it, or that it
    recorded none). A missing file, path or script fails the build (a warning, built with -W).

``{bench}`` role
    One number inline in the prose: ``{bench}`bench/X.json#PATH*SCALE:FMT```, the same
    PATH, scale and format as a table's ``{=...}``; the paragraph names the script.
"""
from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive, directives

REPO = Path(__file__).resolve().parents[2]
BENCH = REPO / "bench"

#: ``{=PATH}``, ``{=FILE#PATH*SCALE:FMT}`` inside a cell
_REFERENCE = re.compile(r"\{=([^{}]+)\}")


class BenchError(ValueError):
    """A reference the JSON cannot satisfy (no file, no such path, not a number to format)."""


def _load(name: str) -> dict:
    """The JSON ``bench/NAME`` (``NAME`` with or without the ``bench/`` prefix), parsed."""
    path = (REPO / name) if name.startswith("bench/") else (BENCH / name)
    if not path.is_file() or BENCH not in path.resolve().parents:
        raise BenchError(f"no benchmark JSON {name!r} in bench/")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise BenchError(f"{name}: not JSON ({exc})") from None


def _at(data, path: str, where: str):
    """``data``'s value at the dotted ``path``: dict keys (longest match first, so keys holding
    dots work) and list indices."""
    value, rest = data, path
    while rest:
        head, _, tail = rest.partition(".")
        if head == "*":                         # every item of a list (or value of a dict), in order
            items = value if isinstance(value, list) else list(value.values()) if isinstance(value, dict) else None
            if items is None:
                raise BenchError(f"{where}: {path!r}: '*' below a value")
            return [_at_or_none(item, tail, where) for item in items] if tail else list(items)
        if isinstance(value, list):
            head, _, tail = rest.partition(".")
            try:
                value = value[int(head)]
            except (ValueError, IndexError):
                raise BenchError(f"{where}: {path!r}: no item {head!r} in a list of {len(value)}") from None
            rest = tail
            continue
        if not isinstance(value, dict):
            raise BenchError(f"{where}: {path!r} goes below a value")
        key = next((k for k in sorted(value, key=len, reverse=True)
                    if rest == k or rest.startswith(k + ".")), None)
        if key is None:
            raise BenchError(f"{where}: no {rest!r} (keys: {', '.join(sorted(value))[:300]})")
        value, rest = value[key], rest[len(key) + 1:]
    return value


def _at_or_none(data, path: str, where: str):
    """An item's value below a ``*``; None when that item lacks it (a case without a trajectory),
    which an aggregate leaves out."""
    try:
        return _at(data, path, where)
    except BenchError:
        return None


#: what ``PATH.*.FIELD@NAME`` makes of the values a ``*`` collects (None, a run without it, left out)
AGGREGATES = {"median": lambda v: float(_median(v)), "max": max, "min": min, "count": len, "sum": sum,
              "mean": lambda v: sum(v) / len(v), "true": lambda v: sum(1 for x in v if x is True)}


def _median(values):
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def _aggregate(value, name: str, where: str):
    if name not in AGGREGATES:
        raise BenchError(f"{where}: unknown @{name} (known: {', '.join(AGGREGATES)})")
    if not isinstance(value, list):
        raise BenchError(f"{where}: @{name} needs a '*' in the path (a list of values)")
    present = [v for v in value if v is not None]
    if name not in ("true", "count") and not all(_is_number(v) for v in present):
        raise BenchError(f"{where}: @{name} of values that are not all numbers")
    if not present and name not in ("count", "true"):
        raise BenchError(f"{where}: @{name} of no values")
    return AGGREGATES[name](present)


def resolve(reference: str, default_file: str | None) -> tuple[str, str]:
    """(JSON file name, the formatted value) of one ``[FILE#]PATH[@AGG][*SCALE][:FMT]`` reference."""
    spec, _, fmt = reference.strip().partition(":")
    file_name, hash_, path = spec.rpartition("#")
    if not hash_:
        file_name, path = default_file, spec
    if not file_name:
        raise BenchError(f"{reference!r}: name the JSON (FILE#PATH)")
    file_name = file_name if file_name.startswith("bench/") else f"bench/{file_name}"
    path, star, scale_text = _split_scale(path.strip())
    path, bar, aggregate = path.partition("@")
    path = path.strip()
    optional = path.endswith("?")                   # a field some items lack: a dash where missing
    path = path.rstrip("?")
    value = (_at_or_none if optional else _at)(_load(file_name), path, file_name)
    if bar:
        value = _aggregate(value, aggregate.strip(), f"{file_name}: {path!r}")
    if value is None:
        return file_name, "—"               # recorded as no value (a run that never got there)
    if star:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise BenchError(f"{file_name}: {path!r} is {value!r}, not a number to scale")
        value = value * float(scale_text)
    if fmt:
        try:
            return file_name, _short_exponent(format(value, fmt))
        except (TypeError, ValueError) as exc:
            raise BenchError(f"{file_name}: {path!r} = {value!r} does not take the format {fmt!r} ({exc})") from None
    if isinstance(value, float):
        return file_name, f"{value:.4g}"
    if isinstance(value, (dict, list)):
        raise BenchError(f"{file_name}: {path!r} is a {type(value).__name__}, not a value")
    return file_name, str(value)


def _split_scale(path: str) -> tuple[str, str, str]:
    """``PATH*100`` -> (PATH, "*", "100"); a ``*`` that is a path part (``rows.*.x``) is not a scale."""
    head, star, tail = path.rpartition("*")
    if star and tail and not tail.startswith(".") and not tail.startswith("@"):
        return head, star, tail
    return path, "", ""


def _short_exponent(text: str) -> str:
    """``5.9e-05`` -> ``5.9e-5``, ``1.2e+06`` -> ``1.2e6``: exponents as the pages write them."""
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), text)


def _cell(text: str):
    """A table cell's paragraph: ```code``` spans as literals (no smart quotes in options), the rest text."""
    para = nodes.paragraph()
    for k, part in enumerate(text.split("`")):
        if k % 2:
            para += nodes.literal(text=part)
            continue
        for j, piece in enumerate(_OPTION.split(part)):      # --engine stays --engine, not an en dash
            if piece:
                para += nodes.literal(text=piece) if j % 2 else nodes.Text(piece)
    return para


#: a command-line option inside a cell's text
_OPTION = re.compile(r"(--[A-Za-z][\w-]*)")


def fill(text: str, default_file: str | None) -> tuple[str, set]:
    """``text`` with every ``{=...}`` replaced by its value; and the JSON files it read."""
    used = set()

    def value(match):
        name, shown = resolve(match.group(1), default_file)
        used.add(name)
        return shown

    return _REFERENCE.sub(value, text), used


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _one_minute_loads(value) -> list:
    """The 1-minute load averages below a load key: a number, the first of a list of numbers
    (``os.getloadavg()``'s 1, 5, 15 minutes), or those inside a dict (``before``, ``after``)."""
    if _is_number(value):
        return [float(value)]
    if isinstance(value, list) and value and all(_is_number(v) for v in value):
        return [float(value[0])]
    if isinstance(value, dict):
        return [x for v in value.values() for x in _one_minute_loads(v)]
    return []


def _loads_recorded(data, found=None, depth=0) -> list:
    """Every load average under a key naming the load (``load``, ``load_at_start``,
    ``load_average_1_5_15`` ...), a few levels deep."""
    found = [] if found is None else found
    if depth > 4:
        return found
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else []
    for key, value in items:
        if isinstance(key, str) and "load" in key.lower() and "download" not in key.lower():
            found += _one_minute_loads(value)
        elif isinstance(value, (dict, list)):
            _loads_recorded(value, found, depth + 1)
    return found


def provenance(file_name: str) -> str:
    """Where a JSON's numbers come from: its date and the machine load it recorded."""
    data = _load(file_name)
    date = data.get("date") if isinstance(data, dict) else None
    if isinstance(date, str) and date:
        when = f"dated {date[:10]}"
    else:
        done = subprocess.run(["git", "log", "-1", "--format=%cs", "--", file_name], cwd=REPO,
                              capture_output=True, text=True)
        day = done.stdout.strip() if done.returncode == 0 else ""
        when = f"committed {day}" if day else "not yet committed"
    loads = _loads_recorded(data)
    if not loads:
        load = "machine load not recorded in it"
    elif min(loads) == max(loads):
        load = f"load average {loads[0]:.1f} recorded in it (2 cores)"
    else:
        load = f"load averages {min(loads):.1f}–{max(loads):.1f} recorded in it (2 cores)"
    return f"{file_name} ({when}; {load})"


def _script_of(command: str) -> str:
    """The ``bench/*.py`` script a ``:script:`` command line runs; BenchError when there is none."""
    script = next((word for word in command.split() if word.startswith("bench/") and word.endswith(".py")), None)
    if script is None or not (REPO / script).is_file():
        raise BenchError(f":script: {command!r} names no script of bench/")
    return script


def _split(line: str) -> list:
    """A line's cells, separated by ``|``; ``\\|`` is a bar inside a cell (``\\|u\\|``)."""
    return [cell.strip().replace("\x00", "|") for cell in line.replace("\\|", "\x00").split("|")]


def _rows(option: str) -> list:
    """``KEY=LABEL; KEY`` -> [(key, label)]; no option: one row without a key."""
    rows = []
    for item in (option or "").split(";"):
        if item.strip():
            key, eq, label = item.partition("=")
            rows.append((key.strip(), label.strip() if eq else key.strip()))
    return rows or [(None, None)]


class FurutagenBench(Directive):
    """``furutagen-bench FILE``: a table of a benchmark's committed JSON, with its provenance."""

    required_arguments = 1
    has_content = True
    option_spec = {"script": directives.unchanged_required, "header": directives.unchanged_required,
                   "rows": directives.unchanged_required}

    def run(self):
        from furutagen_docs import _table

        env = self.state.document.settings.env
        default_file = self.arguments[0].strip()
        if "script" not in self.options or "header" not in self.options:
            raise self.error("furutagen-bench needs :script: (the command that wrote the JSON) and :header:")
        body, used = [], {f"bench/{default_file}" if not default_file.startswith("bench/") else default_file}
        try:
            header = []
            for cell in _split(self.options["header"]):       # a header may quote the JSON too
                text, files = fill(cell, default_file)
                used |= files
                header.append(text)
            script = _script_of(self.options["script"])
            for key, label in _rows(self.options.get("rows")):
                for line in self.content:
                    if not line.strip():
                        continue
                    if key is not None:
                        line = line.replace("{row}", key).replace("{label}", label)
                    cells = _split(line)
                    if len(cells) != len(header):
                        raise BenchError(f"row {line.strip()!r} has {len(cells)} cells for {len(header)} headers")
                    row = []
                    for cell in cells:
                        text, files = fill(cell, default_file)
                        used |= files
                        row.append(_cell(text))
                    body.append(row)
            if not body:
                raise BenchError("no rows")
            sources = [provenance(name) for name in sorted(used)]
        except BenchError as exc:
            raise self.error(f"furutagen-bench {default_file}: {exc}") from None
        for name in used:
            env.note_dependency(str(REPO / name))
        env.note_dependency(str(REPO / script))
        width = max(4, 100 // len(header))
        note = nodes.paragraph()
        note += nodes.emphasis(text="Rendered by the docs build from the benchmark's JSON: ")
        note += nodes.literal(text=self.options["script"])
        note += nodes.Text(" wrote " + "; ".join(sources) + ".")
        return [_table([_cell(h) for h in header], body, [width] * len(header)), note]


def bench_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    """``{bench}`FILE#PATH*SCALE:FMT```: one number of a benchmark's JSON, inline."""
    try:
        file_name, shown = resolve(text, None)
    except BenchError as exc:
        message = inliner.reporter.error(f"bench role: {exc}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, message)], [message]
    inliner.document.settings.env.note_dependency(str(REPO / file_name))
    if "--" in shown:                        # a command line: literal, so --t-final keeps its dashes
        return [nodes.literal(text=shown)], []
    return [nodes.Text(shown)], []


def setup(app):
    app.add_directive("furutagen-bench", FurutagenBench)
    app.add_role("bench", bench_role)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
