"""The package's message module (common/protocol_messages.py) is the render of today's
spec, and a copy rendered from another spec is refused at import with what to run."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from balbot.codegen import protocol
from balbot.codegen.protocol import emit_py


def test_the_checked_in_module_is_the_render_of_the_spec() -> None:
    assert emit_py.MODULE.read_text() == emit_py.render(protocol.load()), \
        "common/protocol_messages.py is stale: run `make protocol`"


def test_every_message_is_a_class_an_editor_can_see() -> None:
    """Defined in the file by a class statement (not filled into globals at run time), for
    each message of the spec, with its fields as annotated attributes."""
    tree = ast.parse(emit_py.MODULE.read_text())
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    for m in protocol.load().messages:
        assert m.class_name in classes, m.name
        attrs = {a.target.id for a in classes[m.class_name].body
                 if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)}
        assert {f.name for f in m.fields} <= attrs, m.name
    assert {"TelemetryMsg", "Mode", "Fault"} <= set(classes)


def test_a_module_from_another_spec_is_refused(tmp_path: Path) -> None:
    """A copy of the package whose module says another spec file: importing the codec
    names the file and the make target."""
    import shutil

    from balbot.paths import PACKAGE_ROOT

    root = tmp_path / "pkg"
    (root / "balbot").mkdir(parents=True)
    for d in ("codegen", "common"):
        shutil.copytree(PACKAGE_ROOT / d, root / "balbot" / d,
                        ignore=shutil.ignore_patterns("__pycache__"))
    for f in ("__init__.py", "paths.py"):
        shutil.copy(PACKAGE_ROOT / "balbot" / f, root / "balbot" / f)
    mod = root / "balbot" / "common" / "protocol_messages.py"
    text = mod.read_text()
    sha = protocol.load().source_sha256
    assert f'SOURCE_SHA256 = "{sha}"' in text
    mod.write_text(text.replace(f'SOURCE_SHA256 = "{sha}"', 'SOURCE_SHA256 = "0" * 64'))
    r = subprocess.run([sys.executable, "-c", "import balbot.common.protocol"], cwd=root,
                       capture_output=True, text=True, env={"PYTHONPATH": str(root)})
    assert r.returncode != 0
    assert "make protocol" in r.stderr and "protocol_messages.py" in r.stderr
