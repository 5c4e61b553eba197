"""The package's imports go one way (issue 22): no circles, no import up a layer.

The graph is read from the source with ``ast`` (every ``import``, also inside functions), the
layers from `furutagen.core.layers`. A planted violation must be caught (the checker is tested too).
"""
from __future__ import annotations

import ast
from pathlib import Path

from furutagen.core.layers import LAYERS, layer_of

PACKAGE = Path(__file__).resolve().parents[1] / "furutagen"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool, modules=()) -> set[str]:
    """Every furutagen module ``module`` imports (relative imports resolved; ``from pkg import
    name`` counts as an import of ``pkg.name`` when that is one of ``modules``, else of ``pkg``)."""
    out = set()
    base = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "furutagen")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                target = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "furutagen":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.add(sub if sub in modules else target)
    return out


def graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    files = {module_name(p, root): p for p in root.rglob("*.py")}
    g = {}
    for mod, path in files.items():
        found = imports_of(path.read_text(), mod, path.name == "__init__.py", files)
        g[mod] = {m for m in found if m in files and m != mod}
    return g


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def _sub(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None      # None: the package root (composition root)


def upward(g: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Imports from a lower layer into a higher one, or across sibling subpackages of a layer."""
    bad = []
    for a, targets in g.items():
        sa = _sub(a)
        if sa is None:
            continue                                   # the root may import anything
        for b in targets:
            sb = _sub(b)
            if sb is None:
                bad.append((a, b))                     # nothing below imports the root
            elif sb != sa and layer_of(sb) >= layer_of(sa):
                bad.append((a, b))
    return sorted(bad)


def test_every_subpackage_is_in_the_layer_table():
    subs = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    known = {n for names in LAYERS for n in names}
    assert subs <= known, f"subpackages missing from furutagen.core.layers: {sorted(subs - known)}"


def test_no_circles():
    assert cycles(graph()) == []


def test_no_import_runs_up_a_layer():
    assert upward(graph()) == []


def test_the_checker_catches_planted_violations(tmp_path):
    root = tmp_path / "furutagen"
    for sub, text in {"core": "", "model": "from furutagen.cli import group\n",
                      "sim": "from furutagen.sim import b\n", "cli": "import furutagen.model.a\n"}.items():
        (root / sub).mkdir(parents=True)
        (root / sub / "__init__.py").write_text("")
        (root / sub / "a.py").write_text(text)
    (root / "__init__.py").write_text("")
    (root / "cli" / "group.py").write_text("from furutagen.model import a\n")
    (root / "sim" / "b.py").write_text("from . import a\n")           # a relative import back
    g = graph(root)
    assert ("furutagen.model.a", "furutagen.cli.group") in upward(g)
    assert ["furutagen.cli.group", "furutagen.model.a"] in cycles(g)
    assert ["furutagen.sim.a", "furutagen.sim.b"] in cycles(g)
    assert ("furutagen.cli.a", "furutagen.model.a") not in upward(g)   # downward is fine
