#!/usr/bin/env python3
"""An independent implementation of safeloop protocol v2 (standard library only).

Usage: vectors.py PROTOCOL_MD. Checks its own HKDF-SHA256 against RFC 5869's test cases,
derives the loop key, encodes the test-vector packets from the field layout of
docs/protocol.md, tags them with hmac, and compares every line of the page's vector block.
Exits 0 when all match, 1 otherwise (printing what differs).
"""

import hashlib
import hmac
import re
import struct
import sys


def hkdf(salt, ikm, info, length):
    if not salt:
        salt = bytes(32)
    prk = hmac.new(salt, ikm, hashlib.sha256).digest()
    out, prev, i = b"", b"", 1
    while len(out) < length:
        prev = hmac.new(prk, prev + info + bytes([i]), hashlib.sha256).digest()
        out += prev
        i += 1
    return out[:length]


RFC5869 = [
    # (ikm, salt, info, length, okm): test cases 1, 2 and 3 of RFC 5869 appendix A.
    (
        bytes([0x0B] * 22),
        bytes(range(0x00, 0x0D)),
        bytes(range(0xF0, 0xFA)),
        42,
        "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf"
        "34007208d5b887185865",
    ),
    (
        bytes(range(0x00, 0x50)),
        bytes(range(0x60, 0xB0)),
        bytes(range(0xB0, 0x100)),
        82,
        "b11e398dc80327a1c8e7f78c596a49344f012eda2d4efad8a050cc4c19afa97c"
        "59045a99cac7827271cb41c65e590e09da3275600c2f09b8367793a9aca3db71"
        "cc30c58179ec3e87c14c01d5c1f3434f1d87",
    ),
    (
        bytes([0x0B] * 22),
        b"",
        b"",
        42,
        "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d"
        "9d201395faa4b61a96c8",
    ),
]

MAGIC, VERSION = b"SLPK", 2
SESSION = 0x0123456789ABCDEF


def loop_key(shared, loop_id):
    return hkdf(b"safeloop protocol v2", shared, b"loop" + struct.pack("<Q", loop_id), 32)


def packet(key, kind, step, payload, session=SESSION, flags=0):
    head = MAGIC + struct.pack("<BBHQQI", VERSION, kind, flags, session, step, len(payload))
    body = head + payload
    return body + hmac.new(key, body, hashlib.sha256).digest()[:16]


def f64s(v):
    return b"".join(struct.pack("<d", x) for x in v)


def vectors(key):
    return {
        "loop-key": key,
        "uplink-empty step=7": packet(key, 2, 7, b""),
        "uplink-input step=42 v=[1.5]": packet(key, 3, 42, struct.pack("<H", 1) + f64s([1.5])),
        "downlink step=41 x=[1,-2] u=[0.5] s=[]": packet(
            key, 1, 41, struct.pack("<HHH", 2, 1, 0) + f64s([1.0, -2.0, 0.5])
        ),
        "uplink-sequence step=43 q=41 U=[[1],[2]]": packet(
            key, 4, 43, struct.pack("<QHH", 41, 2, 1) + f64s([1.0, 2.0])
        ),
        "hello step=0 period_ns=5000000 design=aa*32": packet(
            key, 6, 0, struct.pack("<Q", 5_000_000) + bytes([0xAA] * 32)
        ),
    }


def main():
    ok = True
    for n, (ikm, salt, info, length, okm) in enumerate(RFC5869, 1):
        got = hkdf(salt, ikm, info, length).hex()
        if got != okm:
            print(f"RFC 5869 test case {n}: {got} != {okm}")
            ok = False
    text = open(sys.argv[1], encoding="utf-8").read()
    block = re.search(r"## Test vectors.*?```text\n(.*?)```", text, re.S)
    if not block:
        print("no ```text vector block under '## Test vectors'")
        return 1
    doc = {}
    for line in block.group(1).strip().splitlines():
        name, _, hexa = line.rpartition(": ")
        doc[name] = hexa.strip()
    want = vectors(loop_key(bytes(range(32)), 1))
    if set(doc) != set(want):
        print(f"vector names differ: page {sorted(doc)}, script {sorted(want)}")
        ok = False
    for name, b in want.items():
        if doc.get(name) != b.hex():
            print(f"{name}: page {doc.get(name)}, computed {b.hex()}")
            ok = False
    print(f"{len(want)} vectors and {len(RFC5869)} RFC 5869 cases: {'ok' if ok else 'MISMATCH'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
