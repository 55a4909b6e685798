#!/usr/bin/env python3
"""Seeds for fuzz_targets/kortex_decode.rs, hand-encoded from the field
numbers in src/sources/kortex/wire.rs (FACTS.md's): a BaseCyclic feedback
datagram of the 7-joint arm, one in fault, a CreateSession request and its
reply, each also as a TCP stream frame (magic, big-endian length)."""
import os
import struct

MAGIC = bytes([0x07, 0x78, 0x45, 0x74, 0x52, 0x6F, 0x4B, 0x07])


def varint(n):
    out = b""
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out += bytes([b | 0x80])
        else:
            return out + bytes([b])


def fixed32(field, v):
    return varint(field << 3 | 5) + struct.pack("<I", v)


def f32(field, v):
    return varint(field << 3 | 5) + struct.pack("<f", v)


def uint(field, v):
    return varint(field << 3) + varint(v)


def nested(field, body):
    return varint(field << 3 | 2) + varint(len(body)) + body


def frame(frame_type, uid, session, message, payload, error=0):
    frame_info = 1 << 28 | frame_type << 24 | (error & 0xF) << 12
    header = (fixed32(1, frame_info) + fixed32(2, session << 16 | message)
              + fixed32(3, 1 << 28 | uid) + fixed32(4, len(payload)))
    return nested(1, header) + nested(2, payload)


def feedback(frame_id, fault):
    base = uint(2, 4 if fault else 7) + f32(25, 1.5) + f32(27, -9.8) + (fixed32(31, 1) if fault else b"")
    body = fixed32(1, frame_id) + nested(2, base)
    for j in range(7):
        act = f32(4, [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0][j]) + f32(6, 0.5 * j - 1.0)
        if fault and j == 3:
            act += fixed32(11, 1)
        body += nested(3, act)
    return body


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    # CreateSessionInfo: username, session timeout, password, connection timeout.
    login = nested(1, b"admin") + uint(2, 2000) + nested(3, b"admin") + uint(4, 2000)
    seeds = {
        "feedback": frame(3, 0x30003, 7, 42, feedback(42, False)),
        "feedback_fault": frame(3, 0x30003, 7, 43, feedback(43, True)),
        "create_session": frame(1, 0x10001, 0, 1, login),
        "create_session_refused": frame(3, 0x10001, 0, 1, b"", error=1),
    }
    for name, data in list(seeds.items()):
        seeds[name + "_stream"] = MAGIC + struct.pack(">I", len(data)) + data
    for name, data in seeds.items():
        with open(os.path.join(here, name), "wb") as f:
            f.write(data)


main()
