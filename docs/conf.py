"""Sphinx configuration of the furutagen documentation (built by tests/test_docs.py with -W).

Sphinx with numpydoc, because the API already carries numpy-style docstrings (shape and order
of every array); MyST-Parser, so that pages are Markdown like the rest of the project's prose.
The figures and command outputs on the pages are produced by the build itself (matplotlib's
plot directive running furutagen's own plotting code; the ``furutagen-*`` directives of
``_ext/furutagen_docs.py`` running the command line), so they cannot go stale.
"""
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent))   # the package of this checkout, before any installed copy
os.environ.setdefault("MPLBACKEND", "Agg")

from furutagen.core import __version__  # noqa: E402

project = "furutagen"
author = "the furutagen authors"
copyright = "the furutagen authors, BSD-3-Clause"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "matplotlib.sphinxext.plot_directive",
    "furutagen_docs",
    "furutagen_bench",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
html_static_path = ["_static"]
html_theme = "alabaster"
highlight_language = "none"          # a block without a language is shown as it is, not as Python
html_theme_options = {"page_width": "1240px", "sidebar_width": "230px"}

# MyST: ::: fences, definition lists, heading anchors for cross-page links (page.md#section).
# No maths markup: Sphinx would load MathJax from a CDN, and the pages must not contact any
# address (tests/test_docs.py checks that they load nothing from outside).
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

# API reference: one page per module, generated from the docstrings
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "none"           # numpydoc's Parameters sections give the types and shapes
autodoc_member_order = "bysource"
numpydoc_show_class_members = False  # autodoc lists the members; no duplicate autosummary tables
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# matplotlib's plot directive: the figure is drawn by furutagen's own code at build time
plot_formats = [("png", 110)]
plot_html_show_formats = False
plot_html_show_source_link = False
plot_include_source = False

# autosummary writes the module pages into api/ at every build; start from nothing, so that a
# module moved or removed since the last build leaves no stale page behind
import shutil  # noqa: E402

shutil.rmtree(HERE / "api", ignore_errors=True)

# a method without a docstring of its own (gymnasium's Env.step, ...) is not given the base
# class's: third-party docstrings in other styles do not belong in this reference
autodoc_inherit_docstrings = False

# `name` in a docstring is a cross-reference where Sphinx can resolve it, code where it cannot
default_role = "py:obj"


# index.md's toctree ends with every other docs/*.md page (the notes other work adds), filled in
# here rather than by a glob, which would warn while it matches nothing
OTHER_PAGES_MARKER = "<!-- every other docs/*.md page -->"


def _list_other_pages(app, docname, source):
    if docname != root_doc:
        return
    text = source[0]
    listed = {line.strip() for line in text.splitlines()}
    others = sorted(p.stem for p in HERE.glob("*.md") if p.stem not in listed | {root_doc})
    source[0] = text.replace(OTHER_PAGES_MARKER, "\n".join(others))


def _always_reread_index(app, env, added, changed, removed):
    return [root_doc]


def _bars_as_text(app, what, name, obj, options, lines):
    """Docstrings write absolute values and norms as plain text, ``|u| <= u_max``: show the bars.

    reStructuredText would read ``|x|`` as a substitution (none is ever meant here) and fail the
    -W build; outside ``literals`` the bars are escaped. Runs before numpydoc reads the sections.
    """
    for i, line in enumerate(lines):
        parts = line.split("``")
        parts[::2] = [part.replace("|", "\\|") for part in parts[::2]]
        lines[i] = "``".join(parts)


def setup(app):
    app.connect("autodoc-process-docstring", _bars_as_text, priority=100)
    app.connect("source-read", _list_other_pages)
    app.connect("env-get-outdated", _always_reread_index)
