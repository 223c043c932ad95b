"""C backend: the firmware's codec, balbot_proto.{h,c}, from the protocol model."""

from __future__ import annotations

from pathlib import Path

from codegen.protocol.model import Protocol
from codegen.protocol.render import environment, source_name, write

__all__ = ["generate", "OUTPUTS"]

# (template, output) pairs, listed explicitly.
OUTPUTS = (("balbot_proto.h.j2", "balbot_proto.h"), ("balbot_proto.c.j2", "balbot_proto.c"))


def generate(model: Protocol, outdir: Path) -> list[Path]:
    env = environment()
    ctx = {"p": model, "source": source_name(model), "source_sha256": model.source_sha256}
    return [write(Path(outdir) / out, env.get_template(tpl).render(**ctx))
            for tpl, out in OUTPUTS]
