"""The Python side's layers point one way (docs/design.md, "Layers"), read from the source:
every import statement of every module, also those inside functions.

    base     balbot (the package root, balbot.paths)
    codegen  the robot description, model, controllers, protocol spec and generators
    common   what host and hil both need: codec runtime, pacing, UMBmark, metrics, truth
    host     | hil        beside each other: neither imports the other
    cli      the command line, the only layer that sees both host and hil

A module may import its own layer or one below; host and hil may not import each other,
and no two modules may import each other, directly or round a longer cycle."""

from __future__ import annotations

import ast
from pathlib import Path

from balbot.paths import PACKAGE_ROOT

#: package -> (rank, source folder); host and hil share a rank: siblings.
LAYERS = {"balbot": (0, "balbot"), "balbot.codegen": (1, "codegen"),
          "balbot.common": (2, "common"), "balbot.host": (3, "host"),
          "balbot.hil": (3, "hil"), "balbot.cli": (4, "cli")}


def modules(root: Path) -> dict[str, Path]:
    """Module name -> file, for every source folder of LAYERS under ``root``."""
    out: dict[str, Path] = {}
    for pkg, (_, folder) in LAYERS.items():
        base = root / folder
        for f in sorted(base.rglob("*.py")):
            rel = f.relative_to(base).with_suffix("").parts
            if rel[-1] == "__init__":
                rel = rel[:-1]
            out[".".join((pkg, *rel))] = f
    return out


def imports(name: str, f: Path, known: set[str]) -> set[str]:
    """The known modules ``name`` (in file ``f``) imports; ``from pkg import mod`` counts
    as importing pkg.mod when that is a module."""
    pkg = name if f.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(f.read_bytes(), str(f))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                base = ".".join([*up, *([base] if base else [])])
            subs = {f"{base}.{a.name}" for a in node.names}
            found |= (subs & known) | ({base} if subs - known else set())
    return {m for m in found if m in known and m != name}


def layer_of(name: str) -> str:
    return max((p for p in LAYERS if name == p or name.startswith(p + ".")), key=len)


def violations(root: Path) -> list[str]:
    """Every import against the layering, and every import cycle, as readable lines."""
    mods = modules(root)
    graph = {n: imports(n, f, set(mods)) for n, f in mods.items()}
    bad = []
    for n, deps in sorted(graph.items()):
        mine = layer_of(n)
        for d in sorted(deps):
            theirs = layer_of(d)
            if n.startswith(d + "."):       # a package's own __init__ (loaded anyway)
                continue
            if LAYERS[theirs][0] > LAYERS[mine][0]:
                bad.append(f"{n} imports {d}: {theirs} is above {mine}")
            elif LAYERS[theirs][0] == LAYERS[mine][0] and theirs != mine:
                bad.append(f"{n} imports {d}: {mine} and {theirs} are siblings")
    bad += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component of more than one module
    (Tarjan), ignoring the edge from a module to its own parent package."""
    edges = {n: {d for d in ds if not n.startswith(d + ".")} for n, ds in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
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
                out.append(_path(edges, sorted(comp)))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def _path(edges: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A cycle from comp[0] back to itself inside the component (breadth first)."""
    start, inside = comp[0], set(comp)
    prev: dict[str, str] = {}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(edges[v] & inside):
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return [*reversed(path), start]
            if w not in prev:
                prev[w] = v
                todo.append(w)
    return comp


def test_the_checkout_keeps_its_layers() -> None:
    assert violations(PACKAGE_ROOT) == []


def _tree(tmp: Path, files: dict[str, str]) -> Path:
    for _, folder in LAYERS.values():
        (tmp / folder).mkdir(parents=True, exist_ok=True)
        (tmp / folder / "__init__.py").write_text("")
    for rel, text in files.items():
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp / rel).write_text(text)
    return tmp


def test_an_upward_import_is_found_even_inside_a_function(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"common/pace.py": "def f():\n    from balbot.cli import main\n",
                            "cli/main.py": "", "codegen/m.py": "import balbot.common.pace\n"})
    assert violations(root) == [
        "balbot.codegen.m imports balbot.common.pace: balbot.common is above balbot.codegen",
        "balbot.common.pace imports balbot.cli.main: balbot.cli is above balbot.common"]


def test_host_and_hil_may_not_import_each_other(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"host/link.py": "from balbot.hil import world\n",
                            "hil/world.py": "", "cli/main.py": "from balbot.hil import world\n"
                            "from balbot.host import link\n"})
    assert violations(root) == [
        "balbot.host.link imports balbot.hil.world: balbot.host and balbot.hil are siblings"]


def test_a_cycle_inside_one_layer_is_found(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"hil/a.py": "from balbot.hil import b\n",
                            "hil/b.py": "from . import c\n",
                            "hil/c.py": "def f():\n    from .a import x\n",
                            "hil/sweep/__init__.py": "from balbot.hil.sweep import d\n",
                            "hil/sweep/d.py": "from balbot.hil.sweep.e import y\n",
                            "hil/sweep/e.py": ""})
    assert violations(root) == [
        "import cycle: balbot.hil.a -> balbot.hil.b -> balbot.hil.c -> balbot.hil.a"]
