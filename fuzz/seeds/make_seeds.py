#!/usr/bin/env python3
"""Writes the seed corpus of the `checkpoint_decode` fuzz target.

Built from the format spec in src/train/checkpoint_file.rs and postcard's wire format,
independently of the Rust code. The first byte is the target's mode (0: whole file,
1: payload to be wrapped in a valid header). Run: python3 make_seeds.py
"""
import hashlib
import os
import struct

SCHEMA = 3
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "checkpoint_decode")


def varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def zigzag(n):
    return (n << 1) ^ (n >> 63)


def payload(count, floats, text, pairs, flag, streams):
    """postcard bytes of (u32, Vec<f32>, String, Vec<(u8, Option<i64>)>, bool, Vec<StreamState>)."""
    p = bytearray(varint(count))
    p += varint(len(floats)) + b"".join(struct.pack("<f", f) for f in floats)
    t = text.encode()
    p += varint(len(t)) + t
    p += varint(len(pairs))
    for byte, opt in pairs:
        p.append(byte)
        p += b"\x00" if opt is None else b"\x01" + varint(zigzag(opt) & (2**64 - 1))
    p.append(1 if flag else 0)
    p += varint(len(streams))
    for key, stream, word_pos in streams:
        p += bytes(key) + varint(stream) + varint(word_pos)
    return bytes(p)


def file_of(p, schema=SCHEMA, version=1):
    h = b"OAC2CKPT" + struct.pack("<IIIIQ", version, 1, schema, 0, len(p))
    return h + hashlib.sha256(p + h).digest() + p


def main():
    os.makedirs(OUT, exist_ok=True)
    small = payload(0, [], "", [], False, [])
    rich = payload(
        123456,
        [0.0, -1.5, 3.25, float("inf")],
        "critic1.layer0.weight",
        [(7, None), (255, -42), (0, 2**40)],
        True,
        [(range(32), 5, 2**100 + 1)],
    )
    seeds = {
        "file_empty_payload": b"\x00" + file_of(small),
        "file_rich": b"\x00" + file_of(rich),
        "file_wrong_schema": b"\x00" + file_of(rich, schema=4),
        "file_version_2": b"\x00" + file_of(rich, version=2),
        "file_truncated": b"\x00" + file_of(rich)[:-5],
        "file_flipped": b"\x00" + file_of(rich)[:70] + b"\xff" + file_of(rich)[71:],
        "payload_rich": b"\x01" + rich,
        "payload_huge_len": b"\x01" + varint(1) + varint(2**62) + b"\x00" * 8,
        "payload_bad_utf8": b"\x01" + varint(1) + varint(0) + varint(2) + b"\xc3\x28",
    }
    for name, data in seeds.items():
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(data)


if __name__ == "__main__":
    main()
