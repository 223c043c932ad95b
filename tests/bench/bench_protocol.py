"""Protocol figures for `make bench`: host decode throughput (batch, for logs, and
streaming, for the live link) and the telemetry frame size
(against what one control period may write into the OpenCR's USB TX buffer)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from balbot.codegen import protocol
from balbot.common import protocol as P

ARM = ["-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-sp-d16", "-mfloat-abi=softfp", "-Os"]


def _cortex_m7_sizes() -> dict:
    """Flash (text) of the codec and RAM of one parser, as the OpenCR build would see them."""
    cc, nm = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-nm")
    if not cc or not nm:
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        protocol.generate_c(out)
        (out / "probe.c").write_text('#include "balbot_proto.h"\n'
                                     "char parser_size[sizeof(balbot_parser_t)];\n")
        sizes: dict[str, dict[str, tuple[int, str]]] = {}
        for src in ("balbot_proto.c", "probe.c"):
            obj = out / (src + ".o")
            subprocess.run([cc, "-std=c11", *ARM, f"-I{out}", "-c", str(out / src), "-o",
                            str(obj)], check=True, capture_output=True)
            lines = subprocess.run([nm, "-S", str(obj)], check=True, capture_output=True,
                                   text=True).stdout.splitlines()
            sizes[src] = {w[3]: (int(w[1], 16), w[2]) for w in map(str.split, lines)
                          if len(w) == 4}
        text = sum(n for n, kind in sizes["balbot_proto.c"].values() if kind in "tT")
        parser = sizes["probe.c"]["parser_size"][0]
    return {"c_codec_text_bytes_cortex_m7": text, "c_parser_ram_bytes_cortex_m7": parser}


def run() -> dict:
    tel = P.TelemetryMsg(t_us=123456, mode=1, faults=0x40, pitch=0.01, pitch_rate=-0.2,
                         x=1.5, y=-0.25, v=0.25, wheel_goal_l=123, wheel_goal_r=-120,
                         loop_time_us=850, battery_mv=12100)
    frames = [P.encode(tel, seq & 0xFF) for seq in range(2000)]
    stream = b"".join(frames)
    chunks = [stream[i:i + 64] for i in range(0, len(stream), 64)]   # USB FS packet size
    dec = P.Decoder()
    n = 0
    rounds = 0
    start = time.perf_counter()
    while time.perf_counter() - start < 0.5 or rounds < 2:
        for c in chunks:
            n += len(dec.feed(c))
        rounds += 1
    elapsed = time.perf_counter() - start
    assert dec.stats.dropped == 0
    # The batch path (a whole log at once) on the same stream: frames per second.
    P.decode_batch(stream)                   # builds its CRC tables once
    nb = rounds_b = 0
    start = time.perf_counter()
    while time.perf_counter() - start < 0.5 or rounds_b < 2:
        batch = P.decode_batch(stream)
        nb += len(batch.order)
        rounds_b += 1
    batch_s = time.perf_counter() - start
    assert batch.stats.dropped == 0 and len(batch.order) == len(frames)
    start = time.perf_counter()
    for seq in range(5000):
        P.encode(tel, seq)
    encode_s = time.perf_counter() - start
    spec = P.SPEC
    return {
        "host_decode_frames_per_s": round(nb / batch_s),        # batch: P.decode_batch
        "host_stream_decode_frames_per_s": round(n / elapsed),  # P.Decoder.feed, 64 B chunks
        "host_encode_frames_per_s": round(5000 / encode_s),
        "telemetry_frame_bytes": len(frames[0]),
        "telemetry_frame_max_bytes": spec.by_name["telemetry"].frame_max,
        "telemetry_payload_bytes": spec.by_name["telemetry"].payload_len,
        "tx_burst_max_bytes": spec.tx_burst_max(),
        "usb_tx_buffer_bytes": spec.usb_tx_buffer,
        "telemetry_bytes_per_s_at_200hz": 200 * spec.by_name["telemetry"].frame_max,
        **_cortex_m7_sizes(),
    }


if __name__ == "__main__":
    print(run())
