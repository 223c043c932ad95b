"""Parse and validate codegen/protocol.toml into a :class:`~codegen.protocol.model.Protocol`.

Every error names ``file:line`` of the offending entry. tomllib keeps no positions, so the
line is found in the text by the entry's table header and key (good enough for a spec whose
messages are ``[[message]]`` tables with one field per line).
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from pathlib import Path
from typing import Any

from balbot.codegen.protocol.model import (
    TYPES,
    Constant,
    Enum,
    EnumValue,
    Field,
    Message,
    Protocol,
    crc_extra,
)

__all__ = ["SpecError", "parse", "parse_text"]

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_TYPE = re.compile(r"^(?P<base>[a-z0-9]+)(\[(?P<n>\d+)\])?$")
_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\"]+)\s*\]\]?")
_SENDERS = ("host", "robot")


class SpecError(ValueError):
    """A malformed protocol spec; ``str()`` is ``file:line: message``."""

    def __init__(self, path: str, line: int, message: str) -> None:
        super().__init__(f"{path}:{line}: {message}")
        self.path, self.line, self.message = path, line, message


class _Lines:
    """Finds the line of a table or key in the spec text (1-based)."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.headers: list[tuple[int, str]] = []
        for i, line in enumerate(self.lines, 1):
            m = _HEADER.match(line)
            if m:
                self.headers.append((i, m.group(1)))

    def table(self, name: str, index: int = 0) -> tuple[int, int]:
        """(first, last) line of the ``index``-th table named ``name``."""
        hits = [k for k, (_, n) in enumerate(self.headers) if n == name]
        if index >= len(hits):
            return (1, len(self.lines))
        k = hits[index]
        first = self.headers[k][0]
        last = self.headers[k + 1][0] - 1 if k + 1 < len(self.headers) else len(self.lines)
        return first, last

    def find(self, span: tuple[int, int], pattern: str, nth: int = 0) -> int:
        rx = re.compile(pattern)
        for i in range(span[0], span[1] + 1):
            if rx.search(self.lines[i - 1].split("#", 1)[0]):
                if nth == 0:
                    return i
                nth -= 1
        return span[0]

    def key(self, span: tuple[int, int], key: str) -> int:
        return self.find(span, rf"^\s*{re.escape(key)}\s*=")

    def field(self, span: tuple[int, int], name: str, nth: int = 0) -> int:
        """Line of the ``nth`` field named ``name``: searched from the ``fields`` key on,
        so the message's own ``name`` is not mistaken for a field."""
        start = self.key(span, "fields")
        return self.find((start, span[1]), rf"name\s*=\s*\"{re.escape(name)}\"", nth)


def parse(path: Path | str) -> Protocol:
    """Read, validate and lay out the spec at ``path``."""
    path = Path(path)
    data = path.read_bytes()
    return parse_text(data.decode(), str(path), hashlib.sha256(data).hexdigest())


def parse_text(text: str, path: str = "<spec>", source_sha256: str = "") -> Protocol:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise SpecError(path, int(m.group(1)) if m else 1, f"TOML syntax: {exc}") from None
    lines = _Lines(text)

    def err(line: int, msg: str) -> SpecError:
        return SpecError(path, line, msg)

    known_top = {"protocol", "limits", "constants", "enums", "message"}
    for key in raw:
        if key not in known_top:
            raise err(lines.table(key)[0], f"unknown table [{key}]; expected one of "
                      f"{sorted(known_top)}")

    proto = raw.get("protocol", {})
    pspan = lines.table("protocol")
    name, version = proto.get("name"), proto.get("version")
    if not isinstance(name, str) or not _NAME.match(name):
        raise err(lines.key(pspan, "name"), f"[protocol] name must be an identifier, got {name!r}")
    if not isinstance(version, int) or isinstance(version, bool) or not 0 < version < 65536:
        raise err(lines.key(pspan, "version"),
                  f"[protocol] version must be an integer 1..65535, got {version!r}")

    limits = raw.get("limits", {})
    lspan = lines.table("limits")
    lim: dict[str, int] = {}
    for key, lo, hi in (("max_payload", 1, 250), ("usb_tx_buffer", 64, 1 << 20),
                        ("tx_frames_per_period", 0, 64)):
        value = limits.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
            raise err(lines.key(lspan, key) if key in limits else lspan[0],
                      f"[limits] {key} must be an integer {lo}..{hi}, got {value!r}")
        lim[key] = value

    constants = _parse_constants(raw.get("constants", {}), lines, err)
    enums = _parse_enums(raw.get("enums", {}), lines, err)
    messages = _parse_messages(raw.get("message", []), enums, lim["max_payload"], lines, err)
    if not messages:
        raise err(1, "the spec defines no [[message]]")

    model = Protocol(
        name=name, version=version, max_payload=lim["max_payload"],
        usb_tx_buffer=lim["usb_tx_buffer"], tx_frames_per_period=lim["tx_frames_per_period"],
        enums=enums, messages=tuple(sorted(messages, key=lambda m: m.id)),
        spec_hash=0, source=path, source_sha256=source_sha256, constants=constants,
    )
    burst = model.tx_burst_max()
    if burst > model.usb_tx_buffer:
        raise err(lines.key(lspan, "usb_tx_buffer"),
                  f"one control period may send {burst} bytes (telemetry + "
                  f"{model.tx_frames_per_period} replies) but the USB TX buffer holds "
                  f"{model.usb_tx_buffer}: writes would block")
    for required in ("hello", "hello_reply"):
        msg = model.by_name.get(required)
        head = [(f.name, f.spec_type) for f in msg.fields[:2]] if msg else []
        if head != [("protocol_version", "u16"), ("spec_hash", "u32")]:
            raise err(msg.line if msg else 1, f"message {required!r} must exist and start "
                      "with protocol_version u16, spec_hash u32 (the handshake layout)")
    return _with_hash(model)


def _parse_constants(raw: Any, lines: _Lines, err: Any) -> tuple[Constant, ...]:
    span = lines.table("constants")
    if not isinstance(raw, dict):
        raise err(span[0], "[constants] must be a table of { value = N, doc = \"...\" }")
    out: list[Constant] = []
    for cname, item in raw.items():
        line = lines.key(span, cname)
        if not _NAME.match(cname):
            raise err(line, f"constant {cname!r} is not a lower-case identifier")
        if not isinstance(item, dict) or set(item) - {"value", "doc"}:
            raise err(line, f"constant {cname}: expected {{ value = N, doc = \"...\" }}")
        value = item.get("value")
        if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 1 << 32:
            raise err(line, f"constant {cname}: value must be a u32, got {value!r}")
        out.append(Constant(cname, value, str(item.get("doc", ""))))
    return tuple(out)


def _parse_enums(raw: Any, lines: _Lines, err: Any) -> dict[str, Enum]:
    enums: dict[str, Enum] = {}
    if not isinstance(raw, dict):
        raise err(1, "[enums] must be a table of tables")
    for ename, table in raw.items():
        span = lines.table(f"enums.{ename}")
        if not _NAME.match(ename) or not isinstance(table, dict):
            raise err(span[0], f"enum {ename!r}: expected [enums.<identifier>] table")
        bits = table.get("bits", False)
        values: list[EnumValue] = []
        seen: dict[int, str] = {}
        for vname, item in table.items():
            if vname in ("doc", "bits"):
                continue
            line = lines.key(span, vname)
            if not isinstance(item, dict) or set(item) - {"value", "doc", "text"}:
                raise err(line, f"enum {ename}.{vname}: expected {{ value = N, doc = \"...\" }}")
            text = item.get("text", "")
            if not isinstance(text, str) or '"' in text or "\\" in text:
                raise err(line, f"enum {ename}.{vname}: text must be a plain string")
            value = item.get("value")
            if not _NAME.match(vname):
                raise err(line, f"enum {ename}: {vname!r} is not a lower-case identifier")
            if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 1 << 32:
                raise err(line, f"enum {ename}.{vname}: value must be a u32, got {value!r}")
            if bits and (value == 0 or value & (value - 1)):
                raise err(line, f"enum {ename}.{vname}: bit enum values must be single bits, "
                          f"got {value:#x}")
            if value in seen:
                raise err(line, f"enum {ename}.{vname}: value {value} already used by "
                          f"{seen[value]!r}")
            seen[value] = vname
            values.append(EnumValue(vname, value, str(item.get("doc", "")), text))
        if not values:
            raise err(span[0], f"enum {ename!r} has no values")
        enums[ename] = Enum(ename, str(table.get("doc", "")), bool(bits), tuple(values))
    return enums


def _parse_messages(raw: Any, enums: dict[str, Enum], max_payload: int, lines: _Lines,
                    err: Any) -> list[Message]:
    if not isinstance(raw, list):
        raise err(1, "messages must be [[message]] tables")
    out: list[Message] = []
    names: dict[str, int] = {}
    ids: dict[int, str] = {}
    for index, table in enumerate(raw):
        span = lines.table("message", index)
        unknown = set(table) - {"name", "id", "from", "doc", "fields"}
        if unknown:
            raise err(span[0], f"message: unknown keys {sorted(unknown)}")
        name = table.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise err(lines.key(span, "name"), f"message name must be a lower-case identifier, "
                      f"got {name!r}")
        if name in names:
            raise err(lines.key(span, "name"), f"duplicate message name {name!r} "
                      f"(first defined at line {names[name]})")
        mid = table.get("id")
        if not isinstance(mid, int) or isinstance(mid, bool) or not 1 <= mid <= 255:
            raise err(lines.key(span, "id"), f"message {name}: id must be an integer 1..255, "
                      f"got {mid!r}")
        if mid in ids:
            raise err(lines.key(span, "id"), f"message {name}: duplicate id {mid} "
                      f"(already used by {ids[mid]!r})")
        sender = table.get("from")
        if sender not in _SENDERS:
            raise err(lines.key(span, "from") if "from" in table else span[0],
                      f"message {name}: from must be one of {_SENDERS}, got {sender!r}")
        fields = _parse_fields(name, table.get("fields"), enums, span, lines, err)
        size = sum(f.size for f in fields)
        if size > max_payload:
            over = next(f for f in fields if f.offset + f.size > max_payload)
            raise err(over.line, f"message {name}: payload is {size} bytes, more than "
                      f"max_payload = {max_payload} (field {over.name!r} ends at byte "
                      f"{over.offset + over.size})")
        names[name] = span[0]
        ids[mid] = name
        extra = crc_extra(name, [(f.spec_type, f.name) for f in fields])
        out.append(Message(name, mid, sender, str(table.get("doc", "")), tuple(fields), extra,
                           span[0]))
    return out


def _parse_fields(mname: str, raw: Any, enums: dict[str, Enum], span: tuple[int, int],
                  lines: _Lines, err: Any) -> list[Field]:
    if not isinstance(raw, list) or not raw:
        raise err(span[0], f"message {mname}: fields must be a non-empty list of "
                  "{ name, type } tables")
    fields: list[Field] = []
    offset = 0
    for item in raw:
        fname = item.get("name") if isinstance(item, dict) else None
        nth = sum(f.name == fname for f in fields)
        line = lines.field(span, fname, nth) if isinstance(fname, str) else span[0]
        if not isinstance(item, dict) or set(item) - {"name", "type", "enum", "unit", "doc"}:
            raise err(line, f"message {mname}: a field must be {{ name, type [, enum, unit, "
                      f"doc] }}, got {item!r}")
        if not isinstance(fname, str) or not _NAME.match(fname):
            raise err(line, f"message {mname}: field name must be a lower-case identifier, "
                      f"got {fname!r}")
        if any(f.name == fname for f in fields):
            raise err(line, f"message {mname}: duplicate field {fname!r}")
        spec_type = item.get("type")
        m = _TYPE.match(spec_type) if isinstance(spec_type, str) else None
        wire = TYPES.get(m.group("base")) if m else None
        if wire is None:
            raise err(line, f"message {mname}.{fname}: unknown type {spec_type!r}; known: "
                      f"{', '.join(t for t in TYPES if t != 'char')}, char[N]")
        n = int(m.group("n")) if m and m.group("n") else None
        if (wire.name == "char") != (n is not None) or n == 0:
            raise err(line, f"message {mname}.{fname}: {spec_type!r}: only char takes a "
                      "length, and it needs one (char[N], N >= 1)")
        enum = item.get("enum")
        if enum is not None:
            if enum not in enums:
                raise err(line, f"message {mname}.{fname}: unknown enum {enum!r}; known: "
                          f"{', '.join(enums) or 'none'}")
            top = max(v.value for v in enums[enum].values)
            unsigned_int = not (wire.is_float or wire.is_signed or wire.name == "char")
            if not unsigned_int or top >= 1 << (8 * wire.size):
                raise err(line, f"message {mname}.{fname}: enum {enum} (up to {top}) does not "
                          f"fit type {spec_type}")
        fields.append(Field(fname, wire, n, offset, enum, str(item.get("unit", "")),
                            str(item.get("doc", "")), line))
        offset += fields[-1].size
    return fields


def _with_hash(model: Protocol) -> Protocol:
    """The spec hash covers everything that changes the wire meaning (names, ids, types,
    enums, units), not comments or docs. [constants] are left out so that naming a value
    there (issue 23) kept the hash, and with it every stored EEPROM table, valid; a host and
    a robot that disagree on one still find out: the robot nacks the command carrying it."""
    canon = {
        "name": model.name, "version": model.version,
        "enums": {e.name: [e.bits, [[v.name, v.value, *([v.text] if v.text else [])]
                                    for v in e.values]]
                  for e in model.enums.values()},
        "messages": [[m.id, m.name, m.sender,
                      [[f.name, f.spec_type, f.enum or "", f.unit] for f in m.fields]]
                     for m in model.messages],
    }
    digest = hashlib.sha256(json.dumps(canon, sort_keys=True).encode()).digest()
    return Protocol(
        name=model.name, version=model.version, max_payload=model.max_payload,
        usb_tx_buffer=model.usb_tx_buffer, tx_frames_per_period=model.tx_frames_per_period,
        enums=model.enums, messages=model.messages, spec_hash=int.from_bytes(digest[:4], "big"),
        source=model.source, source_sha256=model.source_sha256, constants=model.constants,
    )
