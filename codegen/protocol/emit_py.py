"""Python backend: message dataclasses, enums and constants (balbot_proto.py).

common/protocol.py loads this module straight from the model (:func:`load_module`), so the
host never needs a generation step; :func:`generate` writes the same text to a file for
use outside this repository and for inspection.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

from balbot.codegen.protocol.model import Protocol
from balbot.codegen.protocol.render import environment, source_name, write

__all__ = ["generate", "render", "load_module"]


def render(model: Protocol) -> str:
    ctx = {"p": model, "source": source_name(model), "source_sha256": model.source_sha256}
    return environment().get_template("balbot_proto.py.j2").render(**ctx)


def generate(model: Protocol, outdir: Path) -> list[Path]:
    return [write(Path(outdir) / "balbot_proto.py", render(model))]


def load_module(model: Protocol, name: str = "balbot_proto_generated") -> types.ModuleType:
    """Render and import the generated module in memory (registered in sys.modules,
    which dataclasses need)."""
    module = types.ModuleType(name)
    module.__file__ = f"<generated from {source_name(model)}>"
    sys.modules[name] = module
    exec(compile(render(model), module.__file__, "exec"), module.__dict__)  # noqa: S102
    return module
