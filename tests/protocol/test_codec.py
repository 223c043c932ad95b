"""The host's Python codec: every message round-trips; the stream decoder survives garbage,
truncation and bit flips, never crashes, and resynchronises on the next good frame."""

from __future__ import annotations

import struct

import pytest
from balbot.codegen.protocol.model import cobs_max_len
from balbot.common import protocol as P
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.protocol.golden import GOLDEN
from tests.protocol.strategies import frames, messages


@pytest.mark.parametrize("name", sorted(P.BY_NAME))
@given(data=st.data())
@settings(max_examples=60, deadline=None)
def test_every_message_round_trips_through_a_frame(name: str, data: st.DataObject) -> None:
    msg = data.draw(messages(name))
    seq = data.draw(st.integers(0, 255))
    wire = P.encode(msg, seq)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert len(wire) <= P.SPEC.by_name[name].frame_max
    (frame,) = P.Decoder().feed(wire)
    assert frame.seq == seq and frame.msg == msg


@given(st.binary(max_size=600))
def test_cobs_round_trips_any_bytes(data: bytes) -> None:
    enc = P.cobs_encode(data)
    assert b"\x00" not in enc
    assert len(enc) <= cobs_max_len(len(data))
    assert P.cobs_decode(enc) == data


@pytest.mark.parametrize("data", [b"", b"\x00", b"\x01" * 253, b"\x01" * 254,
                                  b"\x01" * 254 + b"\x00", b"\x02" * 255, b"\x03" * 508,
                                  b"\x00" * 300, (b"\x05" * 254 + b"\x00") * 3])
def test_cobs_block_boundaries(data: bytes) -> None:
    enc = P.cobs_encode(data)
    assert b"\x00" not in enc and P.cobs_decode(enc) == data
    assert len(enc) <= cobs_max_len(len(data))


@pytest.mark.parametrize(("n", "encoded"), [(0, 1), (253, 254), (254, 256), (508, 511)])
def test_cobs_bound_is_exact_for_non_zero_runs(n: int, encoded: int) -> None:
    """All-non-zero input is COBS's worst case; a full 254-byte block costs two code bytes."""
    assert len(P.cobs_encode(b"\x01" * n)) == encoded == cobs_max_len(n)


def test_crc_is_ccitt_false() -> None:
    assert P.crc16(b"123456789") == 0x29B1     # the catalogue check value


@pytest.mark.parametrize("name, seq, fields, wire_hex", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_frames_decode_and_re_encode_byte_for_byte(name: str, seq: int, fields: dict,
                                                           wire_hex: str) -> None:
    wire = bytes.fromhex(wire_hex)
    (frame,) = P.Decoder().feed(wire)
    assert frame.name == name and frame.seq == seq
    assert P.to_dict(frame.msg) == pytest.approx(fields)
    assert P.encode(frame.msg, seq) == wire


@given(garbage=st.binary(max_size=400), good=frames())
@settings(max_examples=300)
def test_decoder_resyncs_after_garbage(garbage: bytes, good: tuple) -> None:
    msg, seq = good
    dec = P.Decoder()
    out = dec.feed(garbage + b"\x00" + P.encode(msg, seq))
    assert out[-1].msg == msg and out[-1].seq == seq


@given(good=frames(), cut=st.integers(1, 200), chunks=st.lists(st.integers(1, 50), max_size=20))
@settings(max_examples=300)
def test_truncated_frame_is_dropped_and_the_next_one_decodes(good: tuple, cut: int,
                                                               chunks: list[int]) -> None:
    msg, seq = good
    wire = P.encode(msg, seq)
    truncated = wire[:min(cut, len(wire) - 2)]        # lose the tail, delimiter included
    stream = truncated + b"\x00" + wire
    dec = P.Decoder()
    got: list[P.Frame] = []
    pos = 0
    for n in chunks:                                   # arbitrary USB packet boundaries
        got += dec.feed(stream[pos:pos + n])
        pos += n
    got += dec.feed(stream[pos:])
    assert [(f.seq, f.msg) for f in got] == [(seq, msg)]
    assert dec.stats.dropped == 1


@given(good=frames(), bit=st.integers(0, 10_000))
@settings(max_examples=500)
def test_a_flipped_bit_never_yields_a_wrong_frame(good: tuple, bit: int) -> None:
    msg, seq = good
    wire = bytearray(P.encode(msg, seq))
    bit %= 8 * (len(wire) - 1)                        # any bit but the final delimiter's
    wire[bit // 8] ^= 1 << (bit % 8)
    dec = P.Decoder()
    got = dec.feed(bytes(wire) + P.encode(msg, seq))
    # A flip that creates a 0x00 splits the frame: both halves are rejected. Either way the
    # corrupted frame never comes out and the good one that follows always does.
    assert [(f.seq, f.msg) for f in got] == [(seq, msg)]
    assert dec.stats.dropped >= 1


@given(st.lists(st.one_of(st.binary(max_size=300), frames().map(lambda f: P.encode(*f))),
                max_size=30))
@settings(max_examples=200)
def test_decoder_never_raises_on_any_stream(parts: list[bytes]) -> None:
    dec = P.Decoder()
    for f in dec.feed(b"".join(parts)):
        assert f.msg.ID in P.MESSAGES


def test_oversized_frame_is_counted_once_and_memory_stays_bounded() -> None:
    dec = P.Decoder()
    good = P.encode(P.AckMsg(msg_id=4, seq=9), 1)
    assert dec.feed(b"\x01" * 100_000) == []
    assert len(dec._buf) < P.MAX_FRAME
    assert [f.msg for f in dec.feed(b"\x00" + good)] == [P.AckMsg(msg_id=4, seq=9)]
    assert dec.stats.oversized == 1 and dec.stats.dropped == 1


def test_frame_with_a_valid_crc_but_wrong_length_is_malformed() -> None:
    ack = P.SPEC.by_name["ack"]
    payload = b"\x04\x09\x00"                          # one byte too many
    raw = bytes((ack.id, 0)) + payload
    raw += P.frame_crc(ack.id, 0, payload, ack.crc_extra).to_bytes(2, "little")
    dec = P.Decoder()
    assert dec.feed(P.cobs_encode(raw) + b"\x00") == []
    assert dec.stats.malformed == 1 and dec.stats.rejected_ids == {ack.id: 1}


def test_unknown_id_and_bare_delimiters() -> None:
    dec = P.Decoder()
    assert dec.feed(b"\x00\x00" + P.cobs_encode(b"\xee\x00\x00\x00") + b"\x00") == []
    assert dec.stats.unknown_id == 1 and dec.stats.dropped == 1


def test_strings_are_truncated_to_their_field_and_nul_padded() -> None:
    msg = P.LogMsg(level=2, text="x" * 100)
    assert P.LogMsg.unpack(msg.pack()).text == "x" * 48
    assert P.NackMsg(msg_id=1, seq=2, code=4, reason="é" * 40).pack()[3:].decode() == "é" * 16


def test_out_of_range_values_are_refused_when_packing() -> None:
    with pytest.raises(struct.error):
        P.ModeMsg(mode=300, controller=0).pack()


def test_enum_helpers_name_values_and_fault_bits() -> None:
    assert P.enum_name("mode", 3) == "track" and P.enum_name("mode", 9) == "?(9)"
    assert P.fault_names(P.Fault.TILT | P.Fault.OVERRUN) == ["tilt", "overrun"]
    assert P.Mode.ONBOARD == 4 and P.NackCode.OUT_OF_RANGE.name == "OUT_OF_RANGE"


def test_the_standalone_generated_module_is_the_codec_the_host_uses(tmp_path) -> None:
    import importlib.util

    from balbot.codegen import protocol
    (path,) = protocol.generate_py(tmp_path)
    spec = importlib.util.spec_from_file_location("balbot_proto_file", path)
    assert spec and spec.loader
    import sys
    mod = importlib.util.module_from_spec(spec)
    sys.modules["balbot_proto_file"] = mod
    spec.loader.exec_module(mod)
    assert mod.SPEC_HASH == P.SPEC_HASH
    for msg_id, cls in mod.MESSAGES.items():
        host_cls = P.MESSAGES[msg_id]
        assert (cls.NAME, cls.CRC_EXTRA, cls.STRUCT.format) == \
            (host_cls.NAME, host_cls.CRC_EXTRA, host_cls.STRUCT.format)
        assert cls().pack() == host_cls().pack()
