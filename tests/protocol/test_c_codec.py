"""The generated C codec agrees with the Python codec byte for byte: compiled natively with
-Wall -Wextra -Werror (and sanitizers), a driver decodes Python-encoded streams (golden
frames, every message with random values, garbage, truncations, bit flips) and re-encodes
every frame; both sides must produce the same frames, values and counters. Also compiled
for the OpenCR's Cortex-M7 when arm-none-eabi-gcc is installed."""

from __future__ import annotations

import random
import struct
import subprocess
from pathlib import Path
from typing import Any

import jinja2
import pytest
from balbot.codegen import protocol
from balbot.common import protocol as P

from tests.firmware.build import require_tool
from tests.protocol.golden import GOLDEN

CFLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wconversion",
          "-Wcast-align", "-Wstrict-prototypes", "-Wmissing-prototypes", "-O1", "-g"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
ARM = ["-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-sp-d16", "-mfloat-abi=softfp", "-Os"]


def _compiles(cmd: list[str], tmp: Path) -> bool:
    probe = tmp / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    return subprocess.run([*cmd, str(probe), "-o", str(tmp / "probe")],
                          capture_output=True).returncode == 0


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    require_tool("gcc")
    out = tmp_path_factory.mktemp("c_codec")
    protocol.generate_c(out)
    template = jinja2.Template(Path(__file__).with_name("c_driver.c.j2").read_text(),
                               undefined=jinja2.StrictUndefined, trim_blocks=True,
                               lstrip_blocks=True)
    (out / "driver.c").write_text(template.render(p=protocol.load()))
    flags = CFLAGS + (SANITIZE if _compiles(["gcc", *SANITIZE], out) else [])
    cmd = ["gcc", *flags, f"-I{out}", str(out / "balbot_proto.c"), str(out / "driver.c"),
           "-o", str(out / "driver")]
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out / "driver"


def _run(driver: Path, stream: bytes) -> tuple[list[tuple[str, str]], list[int]]:
    result = subprocess.run([str(driver)], input=stream, capture_output=True, timeout=60)
    assert result.returncode == 0, (result.returncode, result.stderr.decode()[-2000:])
    lines = result.stdout.decode().splitlines()
    stats = [int(x) for x in lines[-1].split()[1:]]
    values = [ln for ln in lines if ln.startswith("V ")]
    frames = [ln[2:] for ln in lines if ln.startswith("F ")]
    assert len(values) == len(frames)
    return list(zip(values, frames, strict=True)), stats


def _values_line(msg: Any) -> str:
    parts = [msg.NAME]
    for f in P.SPEC.by_name[msg.NAME].fields:
        v = getattr(msg, f.name)
        if f.is_string:
            parts.append(struct.pack(f"{f.array_len}s", v.encode()).hex())
        elif f.type.is_float:
            parts.append(f"{v:.9g}")
        else:
            parts.append(str(v))
    return "V " + " ".join(parts)


def _c_float(text: str) -> float:
    return struct.unpack("<f", struct.pack("<f", float(text)))[0]


def _same_values(c_line: str, msg: Any) -> bool:
    """%.9g round-trips an f32 exactly, but Python and C may spell it differently."""
    c, py = c_line.split(), _values_line(msg).split()
    fields = P.SPEC.by_name[msg.NAME].fields
    if c[:2] != py[:2] or len(c) != len(py):
        return False
    for f, a, b in zip(fields, c[2:], py[2:], strict=True):
        if f.type.is_float:
            if _c_float(a) != _c_float(b):
                return False
        elif a != b:
            return False
    return True


def test_c_decodes_and_re_encodes_the_golden_frames(driver: Path) -> None:
    stream = b"".join(bytes.fromhex(g[3]) for g in GOLDEN)
    got, stats = _run(driver, stream)
    assert [f for _, f in got] == [g[3] for g in GOLDEN]
    for (values, _), (name, _, fields, _) in zip(got, GOLDEN, strict=True):
        assert _same_values(values, P.BY_NAME[name](**fields))
    assert stats == [len(GOLDEN), 0, 0, 0, 0]


def _random_message(rng: random.Random, cls: type) -> Any:
    kwargs: dict[str, Any] = {}
    for f in P.SPEC.by_name[cls.NAME].fields:
        if f.is_string:
            n = rng.randint(0, f.array_len or 0)
            kwargs[f.name] = "".join(chr(rng.randint(0x20, 0x7E)) for _ in range(n))
        elif f.type.is_float:
            kwargs[f.name] = _c_float(str(rng.uniform(-1e6, 1e6) * rng.choice((1, 1e-6))))
        else:
            bits = 8 * f.type.size
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if f.type.is_signed \
                else (0, (1 << bits) - 1)
            kwargs[f.name] = rng.choice((lo, hi, 0, rng.randint(lo, hi)))
    return cls(**kwargs)


def test_c_and_python_agree_on_every_message_with_random_values(driver: Path) -> None:
    rng = random.Random(4)
    msgs = [(_random_message(rng, cls), rng.randint(0, 255))
            for _ in range(40) for cls in P.MESSAGES.values()]
    got, stats = _run(driver, b"".join(P.encode(m, s) for m, s in msgs))
    assert len(got) == len(msgs)
    for (values, frame), (msg, seq) in zip(got, msgs, strict=True):
        assert frame == P.encode(msg, seq).hex(), msg.NAME
        assert _same_values(values, msg), (values, msg)
    assert stats == [len(msgs), 0, 0, 0, 0]


def _hostile_stream(rng: random.Random, n: int) -> bytes:
    parts = []
    for _ in range(n):
        msg = _random_message(rng, rng.choice(list(P.MESSAGES.values())))
        wire = bytearray(P.encode(msg, rng.randint(0, 255)))
        kind = rng.random()
        if kind < 0.15:
            parts.append(bytes(rng.randint(0, 255) for _ in range(rng.randint(1, 300))))
        elif kind < 0.3:
            parts.append(bytes(wire[:rng.randint(1, len(wire) - 2)]))       # truncated
        elif kind < 0.45:
            bit = rng.randrange(8 * (len(wire) - 1))
            wire[bit // 8] ^= 1 << (bit % 8)
            parts.append(bytes(wire))
        elif kind < 0.5:
            parts.append(bytes(rng.randint(1, 255) for _ in range(rng.randint(120, 2000))))
        else:
            parts.append(bytes(wire))
    return b"".join(parts)


def test_c_and_python_parsers_agree_on_a_hostile_stream(driver: Path) -> None:
    stream = _hostile_stream(random.Random(11), 3000)
    got, (ok, crc, oversized, malformed, unknown) = _run(driver, stream)
    dec = P.Decoder()
    frames = dec.feed(stream)
    assert [f for _, f in got] == [P.encode(fr.msg, fr.seq).hex() for fr in frames]
    # A part lacking its delimiter takes the next good frame down with it, hence not 1500.
    assert ok == dec.stats.frames > 600
    assert crc == dec.stats.crc_errors > 0 and unknown == dec.stats.unknown_id
    # Garbage longer than any frame is "oversized" for Python as soon as its COBS text is
    # too long, for C when its decoded bytes are: the split may differ, never the total.
    assert oversized + malformed == dec.stats.oversized + dec.stats.malformed


def test_c_parser_resyncs_after_garbage_and_counts_it(driver: Path) -> None:
    good = P.encode(P.AckMsg(msg_id=4, seq=9), 1)
    stream = b"\x00\x00" + b"\x07" * 5000 + b"\x00" + good[:5] + b"\x00" + good
    got, stats = _run(driver, stream)
    assert [f for _, f in got] == [good.hex()]
    assert stats == [1, 0, 1, 1, 0]


@pytest.mark.target
def test_codec_cross_compiles_for_the_opencr_cortex_m7(tmp_path: Path) -> None:
    cc = require_tool("arm-none-eabi-gcc")
    protocol.generate_c(tmp_path)
    for std in ("-std=c99", "-std=c11"):
        result = subprocess.run(
            [cc, std, "-Wall", "-Wextra", "-Werror", "-pedantic", *ARM, "-c",
             str(tmp_path / "balbot_proto.c"), "-o", str(tmp_path / "balbot_proto.o")],
            capture_output=True, text=True)
        assert result.returncode == 0, result.stderr


def test_codec_header_compiles_as_cpp11(tmp_path: Path) -> None:
    """The sketch is C++: the header (and the codec itself) must be valid C++11."""
    require_tool("g++")
    protocol.generate_c(tmp_path)
    result = subprocess.run(["g++", "-x", "c++", "-std=c++11", "-Wall", "-Wextra", "-Werror",
                             "-c", str(tmp_path / "balbot_proto.c"), "-o",
                             str(tmp_path / "p.o")], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
