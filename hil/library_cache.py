"""The emulator libraries a sweep runs on, built once per key and cached on disk: the key is
the two robots' digests and the content of everything the library is generated from
(:func:`sources_key`: the generators' import closure, their data files, the firmware tree,
the compiler and flags), never a hand-kept list of files."""

from __future__ import annotations

import fcntl
import functools
import json
import shutil
from pathlib import Path
from typing import Any

from balbot.codegen.robot import Robot, load

from balbot.paths import build_dir

__all__ = ["plant_library", "import_closure", "sources_key", "nominal_robot", "GENERATORS"]


@functools.lru_cache(maxsize=1)
def nominal_robot() -> Robot:
    """robot.toml as loaded once per process: the firmware every run of a sweep carries."""
    return load()


_LIBS: dict[tuple[str, str, str], Path] = {}
_CORES: dict[str, Any] = {}


#: The modules a library is generated from; everything they import within the checkout
#: (found by sources_key) belongs to it too.
GENERATORS = ("balbot.hil.build", "balbot.hil.library_cache")


def _module_file(root: Path, name: str) -> Path | None:
    """``balbot.a.b`` -> root/a/b.py or root/a/b/__init__.py (balbot.paths: root/balbot/)."""
    parts = name.split(".")
    if parts[0] != "balbot" or len(parts) < 2:
        return None
    for base in (root, root / "balbot"):
        p = base.joinpath(*parts[1:])
        for f in (p.with_suffix(".py"), p / "__init__.py"):
            if f.is_file():
                return f
    return None


def import_closure(root: Path, modules: tuple[str, ...] = GENERATORS) -> list[Path]:
    """The checkout's Python files that ``modules`` import, directly or not, found from the
    source (every import statement, also those inside functions: CasADi is imported lazily)
    rather than sys.modules, so the answer does not depend on what a process ran before."""
    import ast

    seen: dict[str, Path] = {}
    todo = list(modules)
    while todo:
        name = todo.pop()
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(2, len(parts))]  # its packages' __init__
        f = _module_file(root, name)
        if f is None or name in seen:
            continue
        seen[name] = f
        pkg = name if f.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_bytes(), str(f))):
            if isinstance(node, ast.Import):
                todo += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                    base = ".".join([*up, *([base] if base else [])])
                todo.append(base)
                todo += [f"{base}.{a.name}" for a in node.names]   # `from pkg import mod`
    return sorted(set(seen.values()))


def sources_key(root: Path) -> str:
    """Hash of everything a library is generated from besides the two robots: the import
    closure of the generating modules (hil/build.py, this file: the plant, model,
    controllers, codec...), the data files beside them (templates, robot.toml,
    protocol.toml), every file of the firmware tree, and the compiler and extra flags. Any
    edit of any of them gives a new key, so no cached library can be stale; an edit that
    leaves the generated C alone costs a render (hil/build.py's own key, the C text and the
    flags, then skips the compile)."""
    import hashlib
    import os

    code = import_closure(root)
    data = {f for d in {c.parent for c in code} for f in d.rglob("*")
            if f.is_file() and f.suffix not in (".py", ".pyc")}
    files = sorted({*code, *data, *(f for f in (root / "firmware").rglob("*") if f.is_file())}
                   - {f for f in data if "__pycache__" in f.parts})
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    for var in ("CC", "BALBOT_EMU_CFLAGS"):
        h.update(f"{var}={os.environ.get(var, '')}\0".encode())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def _sources_key() -> str:
    from balbot.paths import PACKAGE_ROOT

    return sources_key(PACKAGE_ROOT)


def _firmware(nominal: Robot, out: Path) -> Any:
    """The rendered firmware sources, rendered once for all processes: rendering replaces
    the sketch folder, so it must not run while another process compiles from it."""
    from balbot.hil.build import FirmwareSources, firmware_sources

    key = f"{nominal.digest()}-{_sources_key()}"
    if key in _CORES:
        return _CORES[key]
    done = out / f"firmware-{key}.json"
    with open(out / ".firmware.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        if done.exists():
            d = json.loads(done.read_text())
            core = FirmwareSources([Path(p) for p in d["sources"]],
                                   [Path(p) for p in d["include_dirs"]],
                                   Path(d["sketch_dir"]) if d["sketch_dir"] else None)
        else:
            core = firmware_sources(nominal, out / f"firmware-{key}")
            done.write_text(json.dumps({"sources": [str(p) for p in core.sources],
                                        "include_dirs": [str(p) for p in core.include_dirs],
                                        "sketch_dir": str(core.sketch_dir or "")}))
    _CORES[key] = core
    return core


def _build_key(lib: Path) -> str | None:
    try:
        return json.loads((lib.parent / "manifest.json").read_text()).get("key")
    except (OSError, ValueError):
        return None


def _marked(marker: Path) -> Path | None:
    """The library ``marker`` names, if it is still the one built then."""
    try:
        m = json.loads(marker.read_text())
        lib = Path(m["lib"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return lib if lib.exists() and m["key"] is not None and _build_key(lib) == m["key"] else None


def plant_library(nominal: Robot, plant: Robot, out: Path | None = None) -> Path:
    """The emulator library with ``nominal``'s firmware and a plant for ``plant``: one
    library serves every plant that differs from ``nominal`` only in run-time parameters
    (hil.plant.RUNTIME, which the world passes at run time: ``World.create(plant_robot=)``),
    so a sweep builds one; a compile-time one (hil.plant.COMPILE_TIME) keys its own. Built
    once per key, under a lock (pool workers may ask for the same one).

    hil/build.py's own up-to-date check renders the plant (~0.5 s of CasADi); a marker
    keyed by both robots and the sources (``_sources_key``) skips that for a library any
    process has built already."""
    from balbot.hil.build import build_emulator
    from balbot.hil.plant import compiled_robot

    compiled = compiled_robot(plant, nominal).digest()
    key = (nominal.digest(), compiled, str(out))
    if key in _LIBS and _LIBS[key].exists():
        return _LIBS[key]
    out = out or build_dir() / "sweep-emu"
    out.mkdir(parents=True, exist_ok=True)
    marker = out / f"built-{nominal.digest()}-{compiled}-{_sources_key()}"
    # The library's path is the same for every version of the sources: the marker holds the
    # build's own key (hil/build.py's manifest: the C inputs and flags), so a library rebuilt
    # from other sources since is not taken for this one.
    hit = _marked(marker)
    if hit is not None:
        _LIBS[key] = hit
        return hit
    core = _firmware(nominal, out)
    with open(out / f".{compiled}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        b = build_emulator(nominal, out, plant_robot=plant, core=core, jobs=1)
        # objects are only needed to relink; the manifest alone keeps the build current
        shutil.rmtree(b.path.parent / "obj", ignore_errors=True)
        marker.write_text(json.dumps({"lib": str(b.path), "key": _build_key(b.path)}))
    _LIBS[key] = b.path
    return b.path
