"""The README: short, its commands still work, its output still printed, its picture up to date.

A README block preceded by a ``<!-- tests/test_readme.py runs ... -->`` comment is run here: every
``$ furutagen ...`` line through click's CliRunner (in a temporary folder), expecting exit code 0
or the one its comment names ("exit code 2"); in a block whose comment says "output lines", the
lines after a command are what it must still print.
"""
from __future__ import annotations

import importlib.util
import io
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MARKER = "<!-- tests/test_readme.py runs"


def _checked_blocks():
    """(marker comment, [(command line, expected output lines)]) for every marked console block."""
    lines = README.read_text(encoding="utf-8").splitlines()
    blocks = []
    for i, line in enumerate(lines):
        if not line.startswith(MARKER):
            continue
        assert lines[i + 1] == "```console", f"README line {i + 2}: a marked block must follow its marker"
        commands = []
        j = i + 2
        while lines[j] != "```":
            if lines[j].startswith("$ "):
                commands.append((lines[j][2:], []))
            else:
                assert commands, f"README line {j + 1}: output before any command"
                commands[-1][1].append(lines[j])
            j += 1
        blocks.append((line, commands))
    return blocks


def _invoke(line):
    """Run one ``furutagen ...`` line of the README; (expected exit code, click Result)."""
    comment = line.split("#", 1)[1] if "#" in line else ""
    args = shlex.split(line, comments=True)
    assert args[0] == "furutagen" and not {"&&", "|", ">", ";"} & set(args), \
        f"a checked README line must be one furutagen command: {line}"
    match = re.search(r"exit code (\d+)", comment)
    return (int(match.group(1)) if match else 0), CliRunner().invoke(main, args[1:])


def test_readme_fits_on_a_screen():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 250


def test_the_two_commands_are_unchanged():
    text = README.read_text(encoding="utf-8")
    assert "make run     # installs into .venv and runs `furutagen reproduce` -> results/report.md" in text
    assert "make test    # installs everything" in text
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert "run: install\n\t$(BIN)/furutagen reproduce --out results" in makefile
    assert "test: install-test system-deps\n\t$(BIN)/python -m pytest" in makefile


def test_readme_links_point_at_files():
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#\s]+)\)", text)
    assert len(targets) >= 10
    for target in targets:
        assert (ROOT / target).exists(), target


def test_readme_has_checked_blocks():
    blocks = _checked_blocks()
    assert len(blocks) >= 2
    assert sum(len(commands) for _, commands in blocks) >= 6


@pytest.mark.parametrize("block", range(2))
def test_readme_console_blocks_run(block, tmp_path, monkeypatch):
    """Every command of a marked block exits as the README says; output lines still printed."""
    monkeypatch.chdir(tmp_path)   # commands that write (simulate --out sim) write here
    marker, commands = _checked_blocks()[block]
    for line, expected in commands:
        code, result = _invoke(line)
        assert result.exit_code == code, f"{line}: exit {result.exit_code}\n{result.output[-2000:]}"
        if code == 2:
            assert result.stderr.startswith("Error: ") and len(result.stderr.splitlines()) == 1
        if "output lines" in marker:
            assert expected, f"{line}: the block shows no output to check"
            printed = result.stdout.splitlines()
            for want in expected:
                assert want in printed, f"{line} no longer prints: {want}"


def test_readme_picture_is_what_the_drawing_function_draws():
    """docs/_static/conventions.png is conventions_figure's output (python docs/make_readme_figure.py)."""
    from matplotlib.image import imread

    spec = importlib.util.spec_from_file_location("make_readme_figure", ROOT / "docs" / "make_readme_figure.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert "](docs/_static/conventions.png)" in README.read_text(encoding="utf-8")
    committed = imread(str(module.PICTURE))
    drawn = imread(io.BytesIO(module.readme_figure_png()))
    assert committed.shape == drawn.shape, "redraw it: python docs/make_readme_figure.py"
    # compared as pixels, not bytes (PNG metadata carries matplotlib's version); the same
    # libraries draw it identically (0), and turning the arm by 0.05 rad moves the mean by 1.6e-3
    difference = float(np.abs(committed.astype(float) - drawn.astype(float)).mean())
    assert difference < 5e-4, f"mean pixel difference {difference:.4f}: python docs/make_readme_figure.py"
    assert committed[..., :3].std() > 0.05          # and it is not blank
