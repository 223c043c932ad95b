"""protocol.encode_many (the sweep's host loop encodes a run's messages at once) against the
one-message encoder, and through the streaming decoder back to the messages."""

from __future__ import annotations

from typing import Any

import numpy as np
from balbot.common import protocol as P
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.protocol.strategies import messages


@st.composite
def batches(draw: Any) -> tuple[Any, list[Any], list[int]]:
    name = draw(st.sampled_from([m.name for m in P.SPEC.messages]))
    msgs = draw(st.lists(messages(name), min_size=1, max_size=20))
    seqs = draw(st.lists(st.integers(0, 1000), min_size=len(msgs), max_size=len(msgs)))
    return P.BY_NAME[name], msgs, seqs


@settings(max_examples=300, deadline=None)
@given(batches())
def test_encode_many_gives_the_bytes_of_encode(batch) -> None:
    cls, msgs, seqs = batch
    cols = {f: [getattr(m, f) for m in msgs] for f in cls.FIELDS}
    out = P.encode_many(cls, cols, np.array(seqs))
    assert out == [P.encode(m, s) for m, s in zip(msgs, seqs, strict=True)]
    frames = P.Decoder().feed(b"".join(out))
    assert [(f.seq, f.msg.pack()) for f in frames] == [(s & 0xFF, m.pack())
                                                       for m, s in zip(msgs, seqs, strict=True)]


def test_zeros_everywhere_are_stuffed() -> None:
    # all-zero payloads (and a zero seq): every COBS block is one byte, the worst case
    cls = P.TrajPointMsg
    out = P.encode_many(cls, {f: np.zeros(3) for f in cls.FIELDS}, np.zeros(3, int))
    assert out == [P.encode(cls(t_ms=0, x=0.0, y=0.0, theta=0.0, v=0.0, w=0.0), 0)] * 3
    assert all(b.count(0) == 1 and b.endswith(b"\0") for b in out)
