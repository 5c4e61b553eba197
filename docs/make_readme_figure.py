"""Write docs/_static/conventions.png, the README's picture, with the function the docs build runs.

A README cannot run code, so its drawing is committed; tests/test_readme.py redraws it and fails
when the committed file is no longer what `conventions_figure` draws. Run from the repository:
``python docs/make_readme_figure.py``.
"""
from pathlib import Path

from furutagen.core.files import write_file
from furutagen.output.drawings import conventions_figure
from furutagen.output.plots import png

PICTURE = Path(__file__).resolve().parent / "_static" / "conventions.png"


def readme_figure_png() -> bytes:
    """The README's picture as PNG bytes."""
    return png(conventions_figure())


if __name__ == "__main__":
    write_file(PICTURE, readme_figure_png())
    print(f"wrote {PICTURE}")
