"""The batch decoder (logs) against the streaming Decoder on the same bytes: the same
frames in the same order, the same counters and errors, through garbage, bit flips,
truncation, oversized runs and resynchronisation."""

from __future__ import annotations

import numpy as np
from balbot.common import protocol as P
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.protocol.strategies import frames


def key(f: P.Frame) -> tuple[int, int, bytes]:
    return f.seq, f.msg.ID, f.msg.pack()     # bytes: NaN compares equal to itself here


def same_as_streaming(data: bytes) -> P.Batch:
    errors_stream: list[tuple[str, str]] = []
    errors_batch: list[tuple[str, str]] = []
    dec = P.Decoder(on_error=lambda e: errors_stream.append((e.kind, str(e))))
    streamed = dec.feed(data)
    batch = P.decode_batch(data, on_error=lambda e: errors_batch.append((e.kind, str(e))))
    assert [key(f) for f in batch.frames()] == [key(f) for f in streamed]
    assert batch.stats == dec.stats
    assert errors_batch == errors_stream
    if len(batch.rest) <= P.MAX_FRAME - 1:
        assert batch.rest == bytes(dec._buf)    # the unfinished frame it keeps for later
    # ends: where each frame was complete, i.e. the byte whose arrival makes the streaming
    # decoder return it (fed one byte at a time)
    one = P.Decoder()
    done = [i for i in range(len(data)) for _ in one.feed(data[i:i + 1])]
    assert batch.ends.tolist() == done
    return batch


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(frames(), st.binary(max_size=40), st.integers(0, 3),
                          st.integers(0, 10_000)), max_size=12))
def test_batch_equals_streaming_on_frames_with_garbage(items) -> None:
    data = bytearray()
    for (msg, seq), garbage, damage, where in items:
        frame = bytearray(P.encode(msg, seq))
        if damage == 1:                           # a bit flip somewhere in the frame
            frame[where % len(frame)] ^= 1 << (where % 8)
        elif damage == 2:                         # cut short
            frame = frame[:where % len(frame)]
        data += garbage + frame
    same_as_streaming(bytes(data))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=2000))
def test_batch_equals_streaming_on_noise(data) -> None:
    same_as_streaming(data)


def test_oversized_runs_and_resync() -> None:
    tel = P.TelemetryMsg(t_us=7, pitch=0.25)
    good = P.encode(tel, 3)
    data = good + b"\x01" * 300 + b"\x00" + good + b"\xff" * 10 + b"\x00" + good[:-1]
    batch = same_as_streaming(data)
    assert batch.stats.oversized == 1 and batch.stats.frames == 2
    assert batch.stats.malformed == 1                  # the 0xFF block runs past its end
    assert batch.rest == good[:-1]                     # the last frame has no delimiter yet


def test_records_hold_the_fields_as_sent() -> None:
    sent = [P.TelemetryMsg(t_us=1000 * i, mode=1, faults=0x40, pitch=0.5 * i, x=-1.25,
                           wheel_goal_l=-7 * i, battery_mv=12000 + i) for i in range(5)]
    sent_log = P.LogMsg(level=2, text="low battery")
    data = b"".join(P.encode(m, i) for i, m in enumerate(sent)) + P.encode(sent_log, 9)
    batch = same_as_streaming(data)
    tel = batch.records["telemetry"]
    # The values written above, read back column-wise (f32: 0.5 * i is exact).
    assert tel["t_us"].tolist() == [0, 1000, 2000, 3000, 4000]
    assert tel["pitch"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert tel["wheel_goal_l"].tolist() == [0, -7, -14, -21, -28]
    assert tel["battery_mv"].dtype == np.dtype("<u2")
    assert batch.seq["telemetry"].tolist() == [0, 1, 2, 3, 4]
    assert batch.records["log"]["text"][0].rstrip(b"\0") == b"low battery"
    assert batch.order.tolist() == [[11, i] for i in range(5)] + [[14, 0]]  # ids 11, 14
