"""The documentation site (docs/): built warning-free with -W, its figure and command outputs made
by the build, and the getting-started page checked in Debian's headless Chromium.

The build takes about a minute (it imports every module for the API reference and runs the cheap
commands on the pages), so it runs once per module and every test here reads its output.
"""
from __future__ import annotations

import html
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

pytestmark = pytest.mark.slow

# furutagen.output.drawings colours the arm and the pendulum with these (tab:blue, tab:red); the
# page's theme uses neither, so on a screenshot they are the drawing
ARM_RGB = (0x1F, 0x77, 0xB4)
PENDULUM_RGB = (0xD6, 0x27, 0x28)

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Build the site with ``sphinx-build -W -b html docs OUT``; a warning fails the build."""
    pytest.importorskip("sphinx", reason="the docs need the test extra (sphinx, numpydoc, myst-parser)")
    pytest.importorskip("numpydoc", reason="the docs need the test extra (numpydoc)")
    pytest.importorskip("myst_parser", reason="the docs need the test extra (myst-parser)")
    out = tmp_path_factory.mktemp("html")
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           "-d", str(out / ".doctrees"), str(DOCS), str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, f"sphinx-build -W failed:\n{proc.stderr[-6000:]}"
    return out


def _text(page: Path) -> str:
    """The visible text of an HTML page (tags dropped, entities decoded)."""
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text(encoding="utf-8")))


def _image(path):
    """An image file as an (h, w, 3) float array in 0..255."""
    from matplotlib.image import imread

    img = imread(str(path))
    if img.dtype != np.uint8:
        img = img * 255.0
    return np.asarray(img[..., :3], dtype=float)


def _colour_mask(img, rgb, tol=40.0):
    return np.all(np.abs(img - np.array(rgb, dtype=float)) <= tol, axis=-1)


def _drawing_region(img):
    """The bounding box (r0, r1, c0, c1) of the drawing's arm and pendulum pixels, or None.

    Both colours must be there in a few hundred pixels each (the arm and the pendulum are thick
    lines), so neither a link nor a stray pixel counts as the drawing.
    """
    arm, pendulum = _colour_mask(img, ARM_RGB), _colour_mask(img, PENDULUM_RGB)
    if arm.sum() < 150 or pendulum.sum() < 150:
        return None
    rows, cols = np.nonzero(arm | pendulum)
    return rows.min(), rows.max() + 1, cols.min(), cols.max() + 1


def test_pages_are_built(site):
    for page in ["index", "getting-started", "conventions", "plants", "python", "design",
                 "performance", "api", "commands/index", "commands/model", "commands/simulation",
                 "commands/analysis", "commands/control", "commands/identify", "commands/codegen",
                 "commands/report"]:
        assert (site / f"{page}.html").is_file(), page
    # the API reference: a page per subpackage (autosummary, recursive)
    for package in ["core", "model", "sim", "analysis", "control", "identify", "codegen", "interop",
                    "envs", "scale", "output", "cli"]:
        assert (site / "api" / f"furutagen.{package}.html").is_file(), package
    # numpydoc rendered a Parameters section of a docstring
    page = _text(site / "api" / "furutagen.output.drawings.html")
    assert "Parameters" in page and "theta0, theta1" in page


def test_command_outputs_on_the_pages_are_the_commands_outputs(site):
    """A `furutagen-run` block is what the command prints: compare with a run now."""
    from click.testing import CliRunner

    from furutagen.cli import main

    result = CliRunner().invoke(main, ["presets"])
    assert result.exit_code == 0
    page = _text(site / "plants.html")
    assert "$ furutagen presets" in page
    for line in result.stdout.splitlines():
        assert line.strip() in page, line
    # the --help reference of a command group lists its commands' options
    control = _text(site / "commands" / "control.html")
    assert "furutagen control lqr --help" in control and "--dt" in control
    # a session (furutagen-session) ran in order in one folder: the fit found the log simulate wrote
    identify = _text(site / "commands" / "identify.html")
    assert "$ furutagen identify --preset qube2 --data sim/encoder_log.csv" in identify
    assert "converged" in identify and "Fisher rank 6 of 6" in identify
    # every command of the group is in the table of commands
    table = _text(site / "commands" / "index.html")
    for name in main.commands:
        assert f"furutagen {name}" in table, name


@pytest.mark.needs_cc
def test_a_numbers_table_on_a_page_is_what_the_command_writes(site, tmp_path):
    """docs/firmware.md's size table is made by the build (`furutagen-table`): the image flash of
    each target on the page is the SIZE.json of a run now (the build ran it with --pil; the image
    is the same)."""
    import json

    from click.testing import CliRunner

    from furutagen.cli import main
    from furutagen.core import system

    if not system.have("arm-none-eabi-gcc"):
        pytest.skip("arm-none-eabi-gcc is not installed")
    out = tmp_path / "fw"
    r = CliRunner().invoke(main, ["firmware", "--preset", "qube2", "--target", "cortex-m7", "--out", str(out),
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    size = json.loads((out / "SIZE.json").read_text())
    page = (site / "firmware.html").read_text(encoding="utf-8")
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", page, flags=re.S)
    cells = [[_text_of(c) for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", row, flags=re.S)] for row in rows]
    header = next(c for c in cells if "image flash, B" in c)
    m7 = next(c for c in cells if c and c[0] == "cortex-m7" and len(c) == len(header))
    assert int(m7[header.index("image flash, B")]) == size["image"]["flash"]
    assert int(m7[header.index("board files in the image, B")]) == size["board_linked_total"]["flash"]
    assert "$ furutagen firmware --preset qube2 --target cortex-m7 --pil" in _text(site / "firmware.html")


def _text_of(fragment: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", fragment)).strip()


def test_the_snippet_runner_finds_every_block_and_fails_a_broken_one(tmp_path):
    """The build runs every ```python block of the pages (docs/_ext): its parser reads the notes
    above a block, a continuation runs after what it continues, and a failing block is reported."""
    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        import furutagen_docs as ext
    finally:
        sys.path.remove(str(DOCS / "_ext"))
    page = tmp_path / "page.md"
    page.write_text("text\n\n```python\nx = 41\n```\n\n<!-- snippet: after the previous -->\n```python\n"
                    "assert x + 1 == 42\n```\n\n<!-- snippet: furutagen presets -->\n```python\n"
                    "raise SystemExit('broken on purpose')\n```\n<!-- snippet: skip needs a rig -->\n"
                    "```python\nimport serial\n```\n")
    snippets = ext.python_snippets(page)
    assert [s["line"] for s in snippets] == [3, 8, 13, 17]
    assert snippets[1]["after"] and snippets[2]["setup"] == [["presets"]] and snippets[3]["skip"] == "needs a rig"
    assert ext.run_snippet(page, snippets, 0) is None
    assert ext.run_snippet(page, snippets, 1) is None            # x comes from the block it continues
    failure = ext.run_snippet(page, snippets, 2)
    assert failure is not None and "broken on purpose" in failure
    # every page's blocks parse, and the pages have some
    assert sum(len(ext.python_snippets(p)) for p in DOCS.rglob("*.md")) >= 7


def test_pages_load_nothing_from_outside(site):
    """No script, style sheet or image from another address (MathJax's CDN, web fonts ...)."""
    for page in site.rglob("*.html"):
        text = page.read_text(encoding="utf-8")
        remote = re.findall(r"<(?:script|img|link)\b[^>]*(?:src|href)=\"(?:https?:)?//[^\"]*\"", text)
        assert not remote, (page.relative_to(site), remote)


def test_getting_started_has_the_conventions_drawing(site):
    page = (site / "getting-started.html").read_text(encoding="utf-8")
    sources = re.findall(r"<img[^>]*src=\"([^\"]+)\"", page)
    drawings = [s for s in sources if "getting-started" in s and s.endswith(".png")]
    assert drawings, sources
    img = _image(site / drawings[0])
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img.std() > 20.0                   # not a blank (one-colour) image
    assert _drawing_region(img) is not None   # the arm and the pendulum are drawn


def _screenshot(chromium, url, png, profile):
    proc = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                           f"--screenshot={png}", "--window-size=1280,1400", url],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0 and png.is_file(), proc.stderr[-3000:]
    return _image(png)


def test_getting_started_screenshot_in_headless_chromium(site, tmp_path):
    """The page renders in Debian's Chromium and the drawing on it is not blank."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium; "
                    "scripts/install-system-deps.sh installs it as root)")
    shot = _screenshot(chromium, (site / "getting-started.html").as_uri(), tmp_path / "page.png",
                       tmp_path / "profile")
    assert shot.shape[:2] == (1400, 1280)
    # the page rendered: text on a light background, not an empty or an error page
    assert shot.mean() > 180 and shot.std() > 20
    region = _drawing_region(shot)
    assert region is not None, "the conventions drawing is not on the screenshot"
    r0, r1, c0, c1 = region
    assert r1 - r0 > 150 and c1 - c0 > 300, region
    assert shot[r0:r1, c0:c1].std() > 20.0, "the drawing's region of the screenshot is blank"

    # the check can fail: the same page with its image's file missing shows no drawing
    broken = tmp_path / "broken"
    shutil.copytree(site, broken, ignore=shutil.ignore_patterns("_images"))
    empty = _screenshot(chromium, (broken / "getting-started.html").as_uri(), tmp_path / "broken.png",
                        tmp_path / "profile2")
    assert _drawing_region(empty) is None


def _ext(name):
    """A module of docs/_ext (the build's extensions), imported from there."""
    import importlib

    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(DOCS / "_ext"))


def _rows_of(page: Path) -> list:
    """Every table row of an HTML page as a list of its cells' texts."""
    text = page.read_text(encoding="utf-8")
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", text, flags=re.S)
    return [[_text_of(c) for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", row, flags=re.S)] for row in rows]


def test_a_benchmark_table_on_a_page_is_its_committed_json(site):
    """furutagen-bench tables are the bench JSON: identify's coverage shares (seed 2) and the
    chain's held-out study, read from the JSON here and compared cell by cell; the page names the
    script and the JSON's date."""
    import json

    coverage = json.loads((ROOT / "bench" / "identify_coverage.json").read_text())["summary"]["coverage"]
    rows = _rows_of(site / "commands" / "identify.html")
    stated = next(r for r in rows if r and r[0].startswith("stated by identify"))
    header = next(r for r in rows if r and r[0] == "intervals (seed 2)")
    for name in ["m1", "I1", "b0", "b1", "fc0"]:
        share = coverage["stated"][name]
        lo, hi = coverage["stated"][name]["wilson95"]
        cell = stated[header.index(name)]
        assert cell == f"{share['share'] * 100:.0f} % ({lo * 100:.0f}–{hi * 100:.0f})", (name, cell)
    page = _text(site / "commands" / "identify.html")
    assert "python bench/identify_coverage.py --rigs 100 --seed 2" in page and "committed 20" in page

    chain = json.loads((ROOT / "bench" / "chain_swingup.json").read_text())
    rows = _rows_of(site / "chains-control.html")
    for want in chain["rows"]:
        got = next(r for r in rows if r and r[0] == want["row"])
        assert got[1] == f"{want['held']} / {want['starts']}"
        assert got[3] == f"{want['settled_median_s']:.3f} s ({want['settled_max_s']:.3f} s)"


def test_the_error_example_of_a_session_is_run_with_its_exit_code(site):
    """identify's --max-iter example is a furutagen-session whose last command exits 1: the page
    shows the best iterate, the one Error: line and the exit code."""
    page = _text(site / "commands" / "identify.html")
    at = page.index("--max-iter 2 --quiet")
    shown = page[at:at + 3000]
    assert "best iterate of m1, I1, b0, b1, fc0" in shown and "NOT converged" in shown
    assert "Error: the fit did not converge" in shown and "$ echo $?\n1" in shown


def test_a_bench_reference_resolves_formats_aggregates_and_fails_loudly():
    """The {=...} references of furutagen-bench and the {bench} role: a dotted path, list items,
    a scale and a format, an aggregate over a list; a missing file, path or script is an error
    (which fails the -W build), never a blank cell."""
    import json

    bench = _ext("furutagen_bench")
    data = json.loads((ROOT / "bench" / "chain_swingup.json").read_text())
    name, text = bench.resolve("bench/chain_swingup.json#rows.2.held", None)
    assert name == "bench/chain_swingup.json" and text == str(data["rows"][2]["held"])
    assert bench.resolve("chain_swingup.json#rows.0.ci95.1*100:.0f", None)[1] == \
        f"{data['rows'][0]['ci95'][1] * 100:.0f}"
    held = sum(run["held"] is True for run in data["runs"]["tracked_0.5"])
    assert bench.resolve("bench/chain_swingup.json#runs.tracked_0.5.*.held@true", None)[1] == str(held)
    peak = max(run["peak_u"] for run in data["runs"]["tracked_0.5"])
    assert bench.resolve("bench/chain_swingup.json#runs.tracked_0.5.*.peak_u@max:.6g", None)[1] == f"{peak:.6g}"
    assert bench.resolve("bench/chain_swingup.json#rows.0.nothing?", None)[1] == "—"
    assert bench._short_exponent("5.9e-05") == "5.9e-5"
    text, used = bench.fill("{=rows.0.held} / {=rows.0.starts}", "bench/chain_swingup.json")
    assert text == f"{data['rows'][0]['held']} / {data['rows'][0]['starts']}" and used == {"bench/chain_swingup.json"}
    for broken in ["bench/chain_swingup.json#rows.9.held", "bench/chain_swingup.json#no.such.path",
                   "bench/no_such_file.json#a", "bench/chain_swingup.json#rows.0.row:.2f",
                   "bench/chain_swingup.json#rows@median", "rows.0.held"]:
        with pytest.raises(bench.BenchError):
            bench.resolve(broken, None)
    with pytest.raises(bench.BenchError):
        bench._script_of("python bench/no_such_script.py")
    assert "load averages" in bench.provenance("bench/basin_numba_results.json")
    assert "machine load not recorded" in bench.provenance("bench/chain_swingup.json")


def test_a_broken_benchmark_row_fails_the_build(tmp_path):
    """A small site with the extension: a table whose reference the JSON satisfies builds with
    -W; the same table with one path wrong, or a missing script, fails the build naming it."""
    pytest.importorskip("sphinx", reason="the docs need the test extra (sphinx, myst-parser)")
    pytest.importorskip("myst_parser", reason="the docs need the test extra (myst-parser)")

    def build(body, name):
        src = tmp_path / name
        src.mkdir()
        (src / "conf.py").write_text(
            "import sys\n"
            f"sys.path.insert(0, {str(DOCS / '_ext')!r})\n"
            f"sys.path.insert(0, {str(ROOT)!r})\n"
            "extensions = ['myst_parser', 'furutagen_bench']\n"
            "myst_enable_extensions = ['colon_fence']\n")
        (src / "index.md").write_text("# A page\n\n" + body)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        return subprocess.run([sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html", str(src), str(src / "_out")],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)

    table = ("```{furutagen-bench} bench/chain_swingup.json\n:script: python bench/chain_swingup.py\n"
             ":header: starts | held\n:rows: 0; 1\n{=rows.{row}.row} | {=rows.{row}.%s}\n```\n\n"
             "Held: {bench}`bench/chain_swingup.json#rows.0.held`.\n")
    good = build(table % "held", "good")
    assert good.returncode == 0, good.stderr[-3000:]
    html_text = _text(tmp_path / "good" / "_out" / "index.html")
    assert "bench/chain_swingup.json" in html_text and "python bench/chain_swingup.py" in html_text
    bad = build(table % "helt", "bad")
    assert bad.returncode != 0 and "helt" in bad.stderr
    no_script = build(table.replace("bench/chain_swingup.py", "bench/gone.py") % "held", "noscript")
    assert no_script.returncode != 0 and "bench/gone.py" in no_script.stderr
