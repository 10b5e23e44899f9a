#!/usr/bin/env python3
"""Writes the malformed native (.skyc) files of this corpus, independently of the Rust writer.

The layout is docs/native-format.md's. Run from anywhere: python3 make_native_corpus.py
"""
import os
import struct
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))


def header(entries):
    body = struct.pack("<I", len(entries))
    for k, v in entries:
        for s in (k.encode(), v.encode()):
            body += struct.pack("<I", len(s)) + s
    raw = b"SKYCLOCK" + struct.pack("<II", 1, 0) + b"\0\0\0\0" + body
    raw += b"\0" * (-len(raw) % 8)
    raw = raw[:12] + struct.pack("<I", len(raw)) + raw[16:]
    crc = zlib.crc32(raw[:16] + b"\0\0\0\0" + raw[20:])
    return raw[:16] + struct.pack("<I", crc) + raw[20:]


def chunk(kind, channel, times, epoch=1, seq=(0, 0), end=None, count=None, first=None, last=None):
    payload = b"".join(struct.pack("<Q", t) for t in times)
    first = times[0] if first is None else first
    last = times[-1] if last is None else last
    end = last + 1 if end is None else end
    count = len(times) if count is None else count
    head = b"SKCH" + bytes([kind, channel, 0, 0]) + struct.pack("<I", len(payload)) + b"\0\0\0\0"
    head += struct.pack("<7Q", epoch, seq[0], seq[1], first, last, end, count)
    crc = zlib.crc32(head[:12] + b"\0\0\0\0" + head[16:] + payload)
    return head[:12] + struct.pack("<I", crc) + head[16:] + payload


H = header([("run", "corpus"), ("party", "a"), ("channel.0", "local")])
GOOD = chunk(1, 0, [100, 200, 300])
FILES = {
    # Header: magic SKYCLOCX.
    "native_wrong_magic.skyc": b"SKYCLOCX" + H[8:] + GOOD,
    # A header length (bytes 12-15) of 4096 in a 120-byte file (CRC left as written).
    "native_header_past_end.skyc": H[:12] + struct.pack("<I", 4096) + H[16:],
    # One good chunk, then a chunk cut 30 bytes into its 72-byte header.
    "native_truncated_chunk.skyc": H + GOOD + chunk(1, 0, [400, 500])[:30],
    # The second timestamp of the chunk changed after its CRC was computed.
    "native_bad_crc.skyc": H + GOOD[:72 + 8] + struct.pack("<Q", 250) + GOOD[72 + 16:],
    # A chunk of kind 9.
    "native_unknown_chunk.skyc": H + GOOD + chunk(9, 0, [400]),
    # Channel 0 at 100..300, then a chunk starting at 250.
    "native_time_backwards.skyc": H + GOOD + chunk(1, 0, [250, 260], seq=(1, 1)),
    # A chunk that announces 2^20 timestamps (its payload length field says 8 MiB) with 8 present.
    "native_count_past_end.skyc": H
    + chunk(1, 0, [100])[:8]
    + struct.pack("<I", 8 << 20)
    + chunk(1, 0, [100])[12:64]
    + struct.pack("<Q", 1 << 20)
    + chunk(1, 0, [100])[72:],
}

for name, data in FILES.items():
    with open(os.path.join(HERE, name), "wb") as f:
        f.write(data)
    print(f"{name}: {len(data)} bytes")
