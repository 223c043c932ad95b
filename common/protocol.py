"""The host's protocol codec, built from the same model as the firmware's C codec.

    from balbot.common import protocol as P
    frame = P.encode(P.SetpointMsg(v=0.2, w=0.0, knee_height=0.0), seq=7)   # bytes on the wire
    dec = P.Decoder()
    for f in dec.feed(data):          # any chunking; garbage, truncation, bit flips survived
        f.seq, f.msg                  # f.msg is a *Msg dataclass (TelemetryMsg, AckMsg, ...)
    dec.stats                         # frames, crc_errors, oversized, malformed, unknown_id

Layouts (message classes, enums, ids, CRC_EXTRA) come from codegen/protocol.toml, rendered
by codegen.protocol.emit_py into common/protocol_messages.py (``make protocol``); only the
framing (COBS, CRC, delimiter) is written here, and it mirrors the C template byte for byte
(tests/protocol check both against golden frames).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from balbot.codegen import protocol as _spec
from balbot.codegen.protocol.model import crc16
from balbot.common import protocol_messages as _gen
from balbot.common.protocol_messages import *  # noqa: F403  (HelloMsg, TelemetryMsg, Mode, ...)
from balbot.common.protocol_messages import (
    MAX_FRAME,
    MAX_RAW,
    MESSAGES,
    PROTOCOL_VERSION,
    SPEC_HASH,
    Fault,
    Mode,
    NackCode,
)

SPEC = _spec.load()
if _gen.SOURCE_SHA256 != SPEC.source_sha256:
    raise ImportError("common/protocol_messages.py was rendered from another "
                      "codegen/protocol.toml: run `make protocol` to render it again")

BY_NAME: dict[str, type] = {cls.NAME: cls for cls in MESSAGES.values()}
ENUMS: dict[str, type] = {e.name: getattr(_gen, e.class_name) for e in SPEC.enums.values()}

# The spec's [constants] (PARAM_COMMIT_CONFIRM, ...), under the generated module's names.
CONSTANTS: dict[str, int] = {c.name.upper(): getattr(_gen, c.name.upper()) for c in SPEC.constants}

__all__ = ["SPEC", "PROTOCOL_VERSION", "SPEC_HASH", "MAX_FRAME", "MAX_RAW", "MESSAGES", "BY_NAME",
           "ENUMS", "CONSTANTS", "Mode", "Fault", "NackCode", "Frame", "Decoder", "DecoderStats",
           "encode", "encode_payload", "decode_raw", "cobs_encode", "cobs_decode", "crc16",
           "frame_crc", "fault_names", "enum_name", "enum_by_text", "to_dict", "FrameError",
           "decode_batch", "Batch", "record_dtype", "encode_many", *_gen.__all__]


class FrameError(ValueError):
    """A raw frame that is not a valid message; ``kind`` names the counter it bumps."""

    def __init__(self, kind: str, message: str, msg_id: int | None = None) -> None:
        super().__init__(message)
        self.kind, self.msg_id = kind, msg_id


# --- framing ------------------------------------------------------------------------------

def cobs_encode(data: bytes) -> bytes:
    """COBS without the delimiter; the same block splitting as the C encoder (a run of
    254 non-zero bytes closes a 0xFF block, and the next block starts after it)."""
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises FrameError("malformed") on bad input.

    Hops from code byte to code byte only: each code position becomes the zero that
    precedes its block (none after a full 0xFF block), then the first byte is dropped."""
    out = bytearray(data)
    drop: list[int] = []
    i, n, after_ff = 0, len(data), False
    while i < n:
        code = data[i]
        if code == 0:
            raise FrameError("malformed", "zero byte inside a COBS frame")
        if i + code > n:
            raise FrameError("malformed", "COBS block runs past the end of the frame")
        if after_ff:
            drop.append(i)
        out[i] = 0
        after_ff = code == 0xFF
        i += code
    for j in reversed(drop):
        del out[j]
    return bytes(out[1:])


def frame_crc(msg_id: int, seq: int, payload: bytes, extra: int) -> int:
    return crc16(bytes((extra,)), crc16(bytes((msg_id, seq)) + payload))


def encode_payload(msg_id: int, seq: int, payload: bytes) -> bytes:
    """Frame a raw payload of message ``msg_id`` (COBS + delimiter)."""
    cls = MESSAGES[msg_id]
    if len(payload) != cls.LENGTH:
        raise ValueError(f"{cls.NAME}: payload is {len(payload)} bytes, expected {cls.LENGTH}")
    crc = frame_crc(msg_id, seq & 0xFF, payload, cls.CRC_EXTRA)
    raw = bytes((msg_id, seq & 0xFF)) + payload + crc.to_bytes(2, "little")
    return cobs_encode(raw) + b"\x00"


def encode(msg: Any, seq: int) -> bytes:
    """Wire bytes of one message (a *Msg instance) with sequence number ``seq``."""
    return encode_payload(msg.ID, seq, msg.pack())


def encode_many(cls: Any, columns: Mapping[str, Any], seqs: Any) -> list[bytes]:
    """Wire bytes of many messages of one type at once (numpy): for each row ``i`` the bytes
    of ``encode(cls(**{f: columns[f][i]}), seqs[i])``. Payloads are packed through
    :func:`record_dtype` (the spec's layout), the CRC by the same per-byte tables as
    :func:`decode_batch`, COBS as array operations (frames shorter than one 254-byte block:
    every zero becomes the distance to the next one)."""
    import numpy as np

    seqs = np.asarray(seqs, dtype=np.int64) & 0xFF
    n, length = len(seqs), cls.LENGTH
    m = length + 4                                     # id, seq, payload, crc
    dt = record_dtype(cls.ID)
    if m > 253 or any(dt[f].kind == "S" for f in cls.FIELDS):
        return [encode(cls(**{f: columns[f][i] for f in cls.FIELDS}), int(seqs[i]))
                for i in range(n)]
    rec = np.zeros(n, dtype=dt)
    for f in cls.FIELDS:
        rec[f] = columns[f]
    # ext (one column per frame): a zero standing for the leading code byte, the raw frame,
    # a zero at the end
    ext = np.zeros((m + 2, n), dtype=np.int16)
    ext[1] = cls.ID
    ext[2] = seqs
    ext[3:3 + length] = rec.view(np.uint8).reshape(n, length).T
    table, base = _crc_table(cls.ID)
    crc = np.bitwise_xor.reduce(table[np.arange(length + 2)[:, None], ext[1:3 + length]],
                                axis=0) ^ base
    ext[3 + length], ext[4 + length] = crc & 0xFF, crc >> 8
    pos = np.arange(m + 2, dtype=np.int16)[:, None]
    nxt = np.minimum.accumulate(np.where(ext == 0, pos, m + 1)[::-1], axis=0)[::-1]
    body = ext[:m + 1]
    out = np.zeros((n, m + 2), dtype=np.uint8)         # m + 1 COBS bytes, the delimiter
    out[:, :m + 1] = np.where(body == 0, nxt[1:] - pos[:m + 1], body).T
    flat = out.tobytes()
    w = m + 2
    return [flat[i * w:(i + 1) * w] for i in range(n)]


@dataclass(frozen=True)
class Frame:
    seq: int
    msg: Any

    @property
    def name(self) -> str:
        return self.msg.NAME


def decode_raw(raw: bytes) -> Frame:
    """Validate one COBS-decoded frame (id, seq, payload, crc) -> Frame, or FrameError."""
    if len(raw) < 4:
        raise FrameError("malformed", f"frame of {len(raw)} bytes is shorter than 4")
    msg_id, seq = raw[0], raw[1]
    cls = MESSAGES.get(msg_id)
    if cls is None:
        raise FrameError("unknown_id", f"unknown message id {msg_id}", msg_id)
    payload = raw[2:-2]
    if len(payload) != cls.LENGTH:
        raise FrameError("malformed", f"{cls.NAME}: payload {len(payload)} bytes, expected "
                         f"{cls.LENGTH}", msg_id)
    if int.from_bytes(raw[-2:], "little") != frame_crc(msg_id, seq, payload, cls.CRC_EXTRA):
        raise FrameError("crc_errors", f"{cls.NAME}: CRC mismatch", msg_id)
    return Frame(seq, cls.unpack(payload))


@dataclass
class DecoderStats:
    frames: int = 0
    crc_errors: int = 0
    oversized: int = 0
    malformed: int = 0
    unknown_id: int = 0
    # Ids of frames rejected for CRC or length: a different spec's hello_reply shows here.
    rejected_ids: dict[int, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.crc_errors + self.oversized + self.malformed + self.unknown_id


class Decoder:
    """Stream decoder: feed any chunks, get validated frames. Memory is bounded: bytes
    beyond the largest possible frame are discarded (and counted once) until the next 0x00."""

    def __init__(self, on_error: Callable[[FrameError], None] | None = None) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.stats = DecoderStats()
        self._on_error = on_error

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data[start:])
                return frames
            self._append(data[start:end])
            chunk, overflow = bytes(self._buf), self._overflow
            self._buf.clear()
            self._overflow = False
            start = end + 1
            if overflow:
                self._error(FrameError("oversized", "frame longer than any message"))
            elif chunk:    # empty: a bare delimiter (flush), not an error
                try:
                    frame = decode_raw(cobs_decode(chunk))
                except FrameError as exc:
                    self._error(exc)
                else:
                    self.stats.frames += 1
                    frames.append(frame)

    def _append(self, data: bytes) -> None:
        if self._overflow:
            return
        self._buf += data
        if len(self._buf) > MAX_FRAME - 1:   # longest COBS frame without its delimiter
            self._buf.clear()
            self._overflow = True

    def _error(self, exc: FrameError) -> None:
        setattr(self.stats, exc.kind, getattr(self.stats, exc.kind) + 1)
        if exc.msg_id is not None and exc.kind in ("crc_errors", "malformed"):
            self.stats.rejected_ids[exc.msg_id] = self.stats.rejected_ids.get(exc.msg_id, 0) + 1
        if self._on_error:
            self._on_error(exc)


# --- presentation ------------------------------------------------------------------------

def enum_name(enum: str, value: int) -> str:
    """``enum_name("mode", 1) -> "balance"``; unknown values as ``"?(7)"``."""
    ev = SPEC.enums[enum].by_value(value)
    return ev.name if ev else f"?({value})"


def enum_text(enum: str, value: int) -> str:
    """The wire text (protocol.toml ``text``) of a value, else its name:
    ``enum_text("servo_setup", 2) -> "not an XM430-W350"``."""
    ev = SPEC.enums[enum].by_value(value)
    return (ev.text or ev.name) if ev else f"?({value})"


def servo_setup_summary(info: Any) -> str:
    """What a hello_reply says of the servos: ``"servo 3: not an XM430-W350"``, or
    ``"set up (1 reboot recovered)"``."""
    n = int(info.servo_reboots)
    if info.servo_setup == 0:
        return "set up" + (f" ({n} reboot{'s' if n != 1 else ''} recovered)" if n else "")
    return f"servo {info.servo_setup_id}: {enum_text('servo_setup', info.servo_setup)}"


def enum_by_text(enum: str, text: str) -> int | None:
    """The value of ``enum`` whose wire text (protocol.toml ``text``) is ``text``, or None:
    ``enum_by_text("mode_refusal", "not upright") -> ModeRefusal.NOT_UPRIGHT``."""
    for v in SPEC.enums[enum].values:
        if v.text and v.text == text:
            return v.value
    return None


def fault_names(bits: int) -> list[str]:
    """``fault_names(0x3) -> ["tilt", "host_timeout"]``; unknown bits as hex."""
    names = [v.name for v in SPEC.enums["fault"].values if bits & v.value]
    rest = bits & ~sum(v.value for v in SPEC.enums["fault"].values)
    return names + ([f"0x{rest:x}"] if rest else [])


def to_dict(msg: Any) -> dict[str, Any]:
    return {name: getattr(msg, name) for name in msg.FIELDS}


# --- batch decoding (logs) ----------------------------------------------------------------

def record_dtype(msg_id: int) -> Any:
    """The numpy record layout of one message's payload, from the spec's fields (the same
    model the struct formats come from: packed, little-endian, char[N] as bytes)."""
    import numpy as np

    m = SPEC.by_name[MESSAGES[msg_id].NAME]
    dt = np.dtype([(f.name, f"S{f.array_len}" if f.is_string else f"<{f.type.struct}")
                   for f in m.fields])
    assert dt.itemsize == m.payload_len, m.name        # packed exactly as on the wire
    return dt


_CRC_TABLES: dict[int, tuple[Any, int]] = {}


def _crc_table(msg_id: int) -> tuple[Any, int]:
    """(table, base) with frame_crc(id, seq, payload) == XOR_j table[j, byte_j] ^ base over
    the bytes id, seq, payload: built from crc16 itself, byte by byte (CRC is linear over
    GF(2) for a fixed length, the init value and CRC_EXTRA only add a constant)."""
    if msg_id not in _CRC_TABLES:
        import numpy as np

        cls = MESSAGES[msg_id]
        n = cls.LENGTH + 2
        extra = bytes((cls.CRC_EXTRA,))
        zero = bytearray(n)
        base = crc16(extra, crc16(bytes(zero)))
        table = np.zeros((n, 256), dtype=np.uint16)
        for j in range(n):
            for b in range(1, 256):
                zero[j] = b
                table[j, b] = crc16(extra, crc16(bytes(zero))) ^ base
            zero[j] = 0
        _CRC_TABLES[msg_id] = (table, base)
    return _CRC_TABLES[msg_id]


@dataclass
class Batch:
    """What :func:`decode_batch` found: per message name a numpy record array of the
    payloads (``records``) and the frames' ``seq``; ``order`` is (msg_id, row) of every
    valid frame in stream order; ``stats`` counts as the streaming Decoder would; ``rest``
    is the bytes after the last delimiter (the start of a frame still to come); ``ends``
    the offset in the data of each ``order`` frame's delimiter (when it was complete)."""
    records: dict[str, Any]
    seq: dict[str, Any]
    order: Any                  # (n, 2) int array: msg_id, row
    stats: DecoderStats
    rest: bytes
    ends: Any = None            # (n,) int array

    def frames(self) -> list[Frame]:
        """The frames as the streaming decoder returns them (slow: for checks)."""
        rows = {name: (BY_NAME[name], recs) for name, recs in self.records.items()}
        out = []
        for msg_id, row in self.order.tolist():
            cls, recs = rows[MESSAGES[msg_id].NAME]
            rec = recs[row]
            values = [_text_of(rec[n]) if isinstance(rec[n], bytes) else rec[n].item()
                      for n in cls.FIELDS]
            out.append(Frame(int(self.seq[cls.NAME][row]), cls(*values)))
        return out


def _text_of(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def decode_batch(data: bytes, on_error: Callable[[FrameError], None] | None = None) -> Batch:
    """Decode a whole buffer at once (a log): the same frames, in the same order, and the
    same counters as ``Decoder().feed(data)``, but COBS, length and id checks run as numpy
    operations over all frames together and payloads land in record arrays. Frames the
    vectorised path does not accept go through the streaming path's own code, so garbage
    is classified exactly as there."""
    import numpy as np

    buf = np.frombuffer(data, dtype=np.uint8)
    delims = np.flatnonzero(buf == 0)
    stats = DecoderStats()
    rest = bytes(data[delims[-1] + 1:]) if len(delims) else bytes(data)
    starts = np.concatenate(([0], delims[:-1] + 1)) if len(delims) else np.zeros(0, np.int64)
    ends = delims
    lengths = ends - starts
    keep = lengths > 0                                   # a bare delimiter is a flush
    oversized = lengths > MAX_FRAME - 1
    s, e = starts[keep & ~oversized], ends[keep & ~oversized]
    # COBS: walk every frame's chain of code bytes in lockstep; a frame is well formed when
    # its chain lands exactly on its delimiter (codes are never 0 inside a frame). A chain
    # at its delimiter stays there (the code read there is 0); one that overshoots is
    # stopped at it and marked.
    is_code = np.zeros(len(buf), dtype=bool)
    code = buf.astype(np.int64)
    pos = s.astype(np.int64)
    over = np.zeros(len(s), dtype=bool)
    ff = np.zeros(len(s), dtype=bool)
    for hop in range(MAX_FRAME):
        is_code[pos] = True
        c = code[pos]
        ff |= c == 0xFF                              # 0xFF blocks: left to the scalar path
        pos += c
        past = pos > e
        if past.any():
            over |= past
            np.minimum(pos, e, out=pos)
        if hop % 8 == 7 and (pos == e).all():
            break
    is_code[e] = False
    dec = buf.copy()
    dec[is_code] = 0
    raw_len = e - s - 1
    ok = ~over & ~ff & (raw_len >= 4)
    ids = np.where(ok, dec[np.minimum(s + 1, len(buf) - 1)], 0)
    want = np.full(256, -1, dtype=np.int64)
    for msg_id, cls in MESSAGES.items():
        want[msg_id] = cls.LENGTH + 4
    ok &= want[ids] == raw_len
    # CRC and payloads per message id (all its frames have one length): the CRC of a fixed
    # length is affine over GF(2), so it is the XOR of one table entry per byte position.
    good = np.zeros(len(s), dtype=bool)
    records: dict[str, Any] = {}
    seqs: dict[str, Any] = {}
    row_of = np.full(len(s), -1, dtype=np.int64)
    for msg_id, cls in MESSAGES.items():
        sel = np.flatnonzero(ok & (ids == msg_id))
        if not len(sel):
            continue
        n = cls.LENGTH + 2                                  # id, seq, payload
        raw = dec[(s[sel] + 1)[:, None] + np.arange(n + 2)[None, :]]
        table, base = _crc_table(msg_id)
        crc = np.bitwise_xor.reduce(table[np.arange(n)[None, :], raw[:, :n]], axis=1) ^ base
        stored = raw[:, n].astype(np.uint16) | (raw[:, n + 1].astype(np.uint16) << 8)
        fine = crc == stored
        sel, raw = sel[fine], raw[fine]
        good[sel] = True
        records[cls.NAME] = np.ascontiguousarray(raw[:, 2:n]).reshape(-1).view(
            record_dtype(msg_id))
        seqs[cls.NAME] = raw[:, 1].copy()
        row_of[sel] = np.arange(len(sel))
    # Every rejected chunk, in stream order, classified by the streaming path's own code.
    def error(exc: FrameError) -> None:
        setattr(stats, exc.kind, getattr(stats, exc.kind) + 1)
        if exc.msg_id is not None and exc.kind in ("crc_errors", "malformed"):
            stats.rejected_ids[exc.msg_id] = stats.rejected_ids.get(exc.msg_id, 0) + 1
        if on_error:
            on_error(exc)

    kept = np.flatnonzero(keep & ~oversized)
    for c in np.sort(np.concatenate((kept[~good], np.flatnonzero(oversized)))).tolist():
        a, b = int(starts[c]), int(ends[c])
        if oversized[c]:
            error(FrameError("oversized", "frame longer than any message"))
        else:
            try:
                frame = decode_raw(cobs_decode(data[a:b]))
            except FrameError as exc:
                error(exc)
            else:
                raise AssertionError(f"batch decoder refused a valid frame: {frame}")
    order = np.column_stack([ids[good], row_of[good]])
    stats.frames = len(order)
    return Batch(records, seqs, order, stats, rest, e[good])
