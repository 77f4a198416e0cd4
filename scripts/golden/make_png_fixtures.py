#!/usr/bin/python3
"""zlib and PNG fixtures for vlat's PNG/deflate tests, written by Python's zlib (the zlib library).

Run with any python3 (standard library only); CI only reads the committed files:
    python3 scripts/golden/make_png_fixtures.py [out_dir]     (default tests/data/png)

Files:
    data.raw                 12000 bytes: text with repeats, LCG bytes, a zero run, a ramp
    data.z0 / .z9 / .zfixed  zlib.compress at level 0 (stored blocks), level 9 (dynamic Huffman
                             blocks) and strategy Z_FIXED (fixed Huffman blocks) of data.raw
    image_24x16.rgb          24x16 RGB pixels, row-major
    image_24x16.png          the same image as PNG: row y filtered with filter type y % 5
                             (None, Sub, Up, Average, Paeth), the rows compressed by zlib level 9
The tests decode these with the test's own inflater, so that the inflater that checks vlat's
encoder is itself checked against an encoder nobody here wrote.
"""
import os
import struct
import sys
import zlib


def lcg_bytes(n, seed):
    out, x = bytearray(), seed
    for _ in range(n):
        x = (x * 6364136223846793005 + 1442695040888963407) % 2**64
        out.append(x >> 56)
    return bytes(out)


def data_raw():
    text = b"".join(b"the gripper closes on the red bowl %d times; " % (i % 7) for i in range(120))
    d = text[:5000] + lcg_bytes(3000, 7) + bytes(2000) + bytes(i % 251 for i in range(2000))
    assert len(d) == 12000
    return d


def paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def png_bytes(w, h, px):
    raw, prior, row = bytearray(), bytes(3 * w), 3 * w
    for y in range(h):
        cur, f = px[y * row:(y + 1) * row], y % 5
        raw.append(f)
        for i in range(row):
            a = cur[i - 3] if i >= 3 else 0
            b = prior[i]
            c = prior[i - 3] if i >= 3 else 0
            pred = [0, a, b, (a + b) // 2, paeth(a, b, c)][f]
            raw.append((cur[i] - pred) & 0xFF)
        prior = cur

    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(raw), 9)) + chunk(b"IEND", b"")


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/data/png"
    os.makedirs(out, exist_ok=True)
    d = data_raw()
    files = {"data.raw": d, "data.z0": zlib.compress(d, 0), "data.z9": zlib.compress(d, 9)}
    c = zlib.compressobj(9, zlib.DEFLATED, 15, 9, zlib.Z_FIXED)
    files["data.zfixed"] = c.compress(d) + c.flush()
    w, h = 24, 16
    noise = lcg_bytes(w * h * 3, 11)
    px = bytes((x * 10 + (ch * 80) + (y * 5) + (noise[(y * w + x) * 3 + ch] % 9)) % 256
               for y in range(h) for x in range(w) for ch in range(3))
    files["image_24x16.rgb"] = px
    files["image_24x16.png"] = png_bytes(w, h, px)
    for name, b in files.items():
        with open(os.path.join(out, name), "wb") as f:
            f.write(b)
        print(name, len(b))


if __name__ == "__main__":
    main()
