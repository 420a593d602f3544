"""The package's layers (issue 27): every module sits in one, imports only its own layer and the
ones below it, and the import graph has no circle (docs/decisions.md, "Architecture")."""

from __future__ import annotations

import ast
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

import ddrive

PACKAGE = Path(ddrive.__file__).parent

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "rng", "faults"),
    ("sim",),
    ("learn",),
    ("evaluate",),
    ("store",),
    ("runs",),
    ("sweep",),
    ("report", "export"),
    ("pipeline", "cli", "integrations", "__main__"),
)
LAYER_NAMES = ("foundation", "simulation", "learning", "judging", "storage", "runs", "sweeps", "products", "front ends")
"""Bottom to top, as docs/decisions.md draws them: a module may import from its own layer and the
ones before it. ``ddrive`` itself (the version and the Gymnasium registration) and ``ddrive.data``
(files, no code) stand outside."""


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name)."""
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ["ddrive", *path.relative_to(PACKAGE).with_suffix("").parts]
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports(name: str, path: Path, known: set[str], typing: bool) -> Iterator[str]:
    """The ddrive modules that ``name`` imports, at its top and inside its functions; those of
    ``if TYPE_CHECKING:`` blocks too with ``typing``. ``from a import b`` imports a.b when that is a
    module (importing a module runs its parent packages' ``__init__``, which is not counted)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def owner(dotted: str) -> str | None:
        while dotted and dotted not in known:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    def visit(node: ast.AST) -> Iterator[str]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test) and not typing:
                continue
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [alias.name for alias in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                submodules = [f"{base}.{alias.name}" for alias in child.names if f"{base}.{alias.name}" in known]
                targets = submodules + ([base] if len(submodules) < len(child.names) else [])
            for target in targets:
                module = owner(target)
                if module and module != name and module != "ddrive":
                    yield module
            yield from visit(child)

    yield from visit(ast.parse(path.read_text()))


def graph(typing: bool) -> dict[str, set[str]]:
    known = modules()
    return {name: set(imports(name, path, set(known), typing)) for name, path in known.items()}


def layer_of(module: str) -> int | None:
    top = module.split(".")[1] if module.count(".") else ""
    return next((i for i, names in enumerate(LAYERS) if top in names), None)


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in edges.get(v, ()):
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return found


def test_the_cycle_finder_finds_a_circle_and_only_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_a_function_level_import_counts_and_a_type_only_one_does_not(tmp_path):
    source = tmp_path / "m.py"
    source.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ddrive.learn.config import TrainConfig\n"
        "def f():\n    from ddrive.sim.env import RobotSpec\n    from ddrive.learn import native\n"
    )
    known = {"ddrive.learn.config", "ddrive.sim.env", "ddrive.learn", "ddrive.learn.native"}
    assert set(imports("ddrive.x.m", source, known, typing=False)) == {"ddrive.sim.env", "ddrive.learn.native"}
    assert set(imports("ddrive.x.m", source, known, typing=True)) == {"ddrive.sim.env", "ddrive.learn.native", "ddrive.learn.config"}


def test_the_import_graph_has_no_circle():
    assert cycles(graph(typing=False)) == []


def test_every_module_sits_in_a_layer():
    unplaced = [m for m in modules() if m not in ("ddrive", "ddrive.data") and layer_of(m) is None]
    assert not unplaced, f"place these in LAYERS and in docs/decisions.md: {unplaced}"


@pytest.mark.parametrize("typing", [False, True], ids=["runtime", "type-only"])
def test_no_module_imports_one_from_a_later_layer(typing):
    upward = []
    for module, targets in graph(typing).items():
        here = layer_of(module)
        if here is None:
            continue
        upward += [f"{module} -> {t}" for t in sorted(targets) if (layer_of(t) or 0) > here]
    assert not upward, upward


def test_no_two_modules_of_the_package_share_a_file_name():
    names: dict[str, list[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        if path.name != "__init__.py":
            names.setdefault(path.name, []).append(str(path.relative_to(PACKAGE)))
    assert {n: p for n, p in names.items() if len(p) > 1} == {}


def test_the_layers_of_the_decisions_are_the_layers_checked_here():
    """docs/decisions.md names the folders of each layer, bottom to top, as LAYERS does."""
    text = (PACKAGE.parent / "docs" / "decisions.md").read_text()
    section = text[text.index("## Architecture") :]
    rows = [line.split("|") for line in section.split("\n\n| layer")[1].split("\n\n")[0].splitlines()[2:] if line.startswith("| ")]
    assert [row[1].strip() for row in rows] == [f"{i} {name}" for i, name in enumerate(LAYER_NAMES)]
    documented = [tuple(sorted(re.findall(r"`([a-z_]+)(?:\.py|/)`", row[2]))) for row in rows]
    assert documented == [tuple(sorted(names)) for names in LAYERS]


# --- the diagram of the README's Layout section ---------------------------------------------------

DIAGRAM_START, DIAGRAM_END = "<!-- layers: generated by python tests/test_layers.py -->", "<!-- end of layers -->"


def folder_edges() -> set[tuple[str, str]]:
    """Which folder imports which, the foundation left out, transitive edges removed."""
    edges = set()
    for module, targets in graph(typing=False).items():
        for target in targets:
            if layer_of(module) and layer_of(target):  # neither the foundation nor ddrive itself
                a, b = module.split(".")[1], target.split(".")[1]
                if a != b:
                    edges.add((a, b))
    reach = {a: {b for x, b in edges if x == a} for a, _ in edges}
    changed = True
    while changed:
        changed = False
        for a in reach:
            more = set().union(*(reach.get(b, set()) for b in reach[a])) - reach[a]
            if more:
                reach[a] |= more
                changed = True
    return {(a, b) for a, b in edges if not any(b in reach.get(c, set()) for x, c in edges if x == a and c != b)}


def diagram() -> str:
    """The layers as a Mermaid flowchart, bottom to top, with the folders' direct imports."""
    lines = [DIAGRAM_START, "```mermaid", "flowchart BT"]
    for i, names in enumerate(LAYERS[1:], start=1):
        lines.append(f"  subgraph L{i}[{i} {LAYER_NAMES[i]}]")
        lines += [f"    {n}[{n}{'/' if (PACKAGE / n).is_dir() else '.py'}]" for n in names if n != "__main__"]
        lines.append("  end")
    lines += [f"  {a.strip('_')} --> {b.strip('_')}" for a, b in sorted(folder_edges()) if "__main__" not in (a, b)]
    lines += ["```", "Every folder may also use layer 0 (`errors.py`, `rng.py`, `faults.py`). An arrow is a direct import; one implied by a longer path is left out.", DIAGRAM_END]
    return "\n".join(lines)


def test_the_readme_diagram_is_the_import_graph():
    readme = (PACKAGE.parent / "README.md").read_text()
    shown = readme[readme.index(DIAGRAM_START) : readme.index(DIAGRAM_END) + len(DIAGRAM_END)]
    assert shown == diagram(), "rebuild it: python tests/test_layers.py"


if __name__ == "__main__":  # rewrite the README's diagram from the package as it is
    readme_path = PACKAGE.parent / "README.md"
    readme = readme_path.read_text()
    start, end = readme.index(DIAGRAM_START), readme.index(DIAGRAM_END) + len(DIAGRAM_END)
    readme_path.write_text(readme[:start] + diagram() + readme[end:])
    sys.exit(0)
