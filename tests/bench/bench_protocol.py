"""Protocol figures for `make bench`: host decode throughput and the telemetry frame size
(against what one control period may write into the OpenCR's USB TX buffer)."""

from __future__ import annotations

import time

from host import protocol as P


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
    start = time.perf_counter()
    for seq in range(5000):
        P.encode(tel, seq)
    encode_s = time.perf_counter() - start
    spec = P.SPEC
    return {
        "host_decode_frames_per_s": round(n / elapsed),
        "host_encode_frames_per_s": round(5000 / encode_s),
        "telemetry_frame_bytes": len(frames[0]),
        "telemetry_frame_max_bytes": spec.by_name["telemetry"].frame_max,
        "telemetry_payload_bytes": spec.by_name["telemetry"].payload_len,
        "tx_burst_max_bytes": spec.tx_burst_max(),
        "usb_tx_buffer_bytes": spec.usb_tx_buffer,
        "telemetry_bytes_per_s_at_200hz": 200 * spec.by_name["telemetry"].frame_max,
    }


if __name__ == "__main__":
    print(run())
