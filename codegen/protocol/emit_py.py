"""Python backend: message dataclasses, enums and constants (balbot_proto.py).

The package carries the rendered module as common/protocol_messages.py (:data:`MODULE`,
written by :func:`write_module`, ``make protocol``), so editors and type checkers see
``TelemetryMsg`` and its fields; common/protocol.py refuses a copy rendered from another
spec file (tests/protocol check it is the render of today's spec). :func:`generate`
writes the same text anywhere (use outside this repository, inspection).
"""

from __future__ import annotations

from pathlib import Path

from balbot.codegen.protocol.model import Protocol
from balbot.codegen.protocol.render import environment, source_name, write

__all__ = ["generate", "render", "write_module", "MODULE"]

#: Where the package keeps the rendered module (imported as balbot.common.protocol_messages).
MODULE = Path(__file__).resolve().parents[2] / "common" / "protocol_messages.py"


def render(model: Protocol) -> str:
    ctx = {"p": model, "source": source_name(model), "source_sha256": model.source_sha256}
    return environment().get_template("balbot_proto.py.j2").render(**ctx)


def generate(model: Protocol, outdir: Path) -> list[Path]:
    return [write(Path(outdir) / "balbot_proto.py", render(model))]


def write_module(model: Protocol, path: Path = MODULE) -> Path:
    """Render ``model`` into the package's module (``make protocol``)."""
    return write(Path(path), render(model))
