"""Golden wire frames: the C and Python codecs must both decode these and re-encode them
byte for byte. They pin COBS, CRC-16/CCITT-FALSE, CRC_EXTRA and the layouts: a spec change
that alters one is a protocol change (bump [protocol] version, then print fresh frames
with `python -m tests.protocol.golden` and review the diff)."""

from __future__ import annotations

GOLDEN: list[tuple[str, int, dict, str]] = [
    ("hello", 0, {"protocol_version": 1, "spec_hash": 305419896},
     "020102010778563412fd6c00"),
    ("setpoint", 7, {"v": 0.25, "w": -0.5, "knee_height": 0.0},
     "0304070103803e010102bf01010103a05500"),
    ("mode", 255, {"mode": 1, "controller": 0},
     "0406ff0103effa00"),
    ("ack", 42, {"msg_id": 8, "seq": 41},
     "070c2a08290baa00"),
    ("nack", 43, {"msg_id": 8, "seq": 42, "code": 4, "reason": "k_alpha > 50"},
     "120d2b082a046b5f616c706861203e20353001010101010101010101010101010101010101036f0f00"),
    ("param_value", 1, {"id": 2, "count": 28, "value": 3.0, "min": 0.0, "max": 50.0,
                        "name": "k_alpha"},
     "040a0102021c010103404001010101010a48426b5f616c70686101010101010101010101010103e45100"),
    ("traj_point", 200, {"t_ms": 123456, "x": 1.0, "y": -2.0, "theta": 0.5, "v": 0.25,
                         "w": 0.5},
     "0605c840e201010103803f010102c00101023f0103803e0101043f570500"),
]

if __name__ == "__main__":
    from balbot.common import protocol as P
    for name, seq, fields, _ in GOLDEN:
        print(name, seq, P.encode(P.BY_NAME[name](**fields), seq).hex())
