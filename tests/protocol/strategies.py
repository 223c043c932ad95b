"""Hypothesis strategies for messages, derived from the protocol model (not hand-listed)."""

from __future__ import annotations

from typing import Any

from balbot.codegen.protocol.model import Field
from balbot.common import protocol as P
from hypothesis import strategies as st

_INT_RANGES = {"u8": (0, 0xFF), "i8": (-0x80, 0x7F), "u16": (0, 0xFFFF),
               "i16": (-0x8000, 0x7FFF), "u32": (0, 0xFFFFFFFF),
               "i32": (-0x80000000, 0x7FFFFFFF)}


def field_values(f: Field) -> st.SearchStrategy[Any]:
    if f.is_string:
        # ASCII without NUL: NUL ends the text on decode, so it could not round-trip.
        return st.text(st.characters(min_codepoint=1, max_codepoint=0x7E),
                       max_size=f.array_len or 0)
    if f.type.is_float:
        # f32-representable finite values round-trip exactly (NaN payloads need not).
        return st.floats(width=32, allow_nan=False)
    lo, hi = _INT_RANGES[f.type.name]
    return st.integers(lo, hi)


def messages(name: str | None = None) -> st.SearchStrategy[Any]:
    specs = [P.SPEC.by_name[name]] if name else list(P.SPEC.messages)
    return st.one_of([
        st.builds(P.MESSAGES[m.id], **{f.name: field_values(f) for f in m.fields})
        for m in specs
    ])


def frames() -> st.SearchStrategy[tuple[Any, int]]:
    return st.tuples(messages(), st.integers(0, 255))
