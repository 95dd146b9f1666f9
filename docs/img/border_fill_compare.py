#!/usr/bin/env python3
"""The CT head side by side of docs/BENCHMARKS.md "Border fills": zero border | default fill |
|difference| x 8 (per 8-bit channel, clamped), for the bone and skin presets, anterior and left.

usage: python3 docs/img/border_fill_compare.py BIN_DIR CT_HEAD.nrrd OUT_DIR [OLD_FILL]

BIN_DIR holds fv-prep and fv-render (e.g. target/release). Prints the largest 8-bit difference of
each pair; with OLD_FILL (e.g. slope) also that of the default against `--border-fill OLD_FILL`.
Needs only python3 (PNG decoded and written here: 8-bit RGB, non-interlaced, as fv-render writes)."""
import os, struct, subprocess, sys, tempfile, zlib


def read_png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos : pos + 8])
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and ctype == 2 and interlace == 0, f"{path}: not 8-bit RGB"
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride, bpp = zlib.decompress(idat), w * 3, 3
    out, prev = bytearray(), bytearray(stride)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        out += line
        prev = line
    return w, h, bytes(out)


def write_png(path, w, h, px):
    raw = b"".join(b"\x00" + px[y * w * 3 : (y + 1) * w * 3] for y in range(h))
    chunk = lambda t, b: struct.pack(">I", len(b)) + t + b + struct.pack(">I", zlib.crc32(t + b) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    open(path, "wb").write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def main():
    bin_dir, ct, out_dir = sys.argv[1:4]
    old = sys.argv[4] if len(sys.argv) > 4 else None
    tmp = tempfile.mkdtemp()
    preps = {"zero": ["--border-fill", "zero", "--border", "1"], "default": []}
    if old:
        preps[old] = ["--border-fill", old]
    for name, args in preps.items():
        subprocess.run([os.path.join(bin_dir, "fv-prep"), ct, "-o", f"{tmp}/{name}.fvs", "-q"] + args, check=True)
    names = {("ct-bone", "anterior"): "border-fill-ct-bone", ("ct-bone", "left"): "border-fill-ct-bone-side",
             ("ct-skin", "anterior"): "border-fill-ct-skin", ("ct-skin", "left"): "border-fill-ct-skin-side"}
    for (tf, view), stem in names.items():
        img = {}
        for name in preps:
            png = f"{tmp}/{name}-{tf}-{view}.png"
            subprocess.run([os.path.join(bin_dir, "fv-render"), f"{tmp}/{name}.fvs", "-o", png, "--tf", tf,
                            "--view", view, "--zoom", "1"], check=True, capture_output=True)
            img[name] = read_png(png)
        (w, h, a), (_, _, b) = img["zero"], img["default"]
        diff = bytes(min(255, 8 * abs(x - y)) for x, y in zip(a, b))
        rows = b"".join(a[y * w * 3 : (y + 1) * w * 3] + b[y * w * 3 : (y + 1) * w * 3] + diff[y * w * 3 : (y + 1) * w * 3] for y in range(h))
        write_png(os.path.join(out_dir, stem + ".png"), 3 * w, h, rows)
        line = f"{tf} {view}: largest 8-bit difference zero | default {max(abs(x - y) for x, y in zip(a, b))}"
        if old:
            c = img[old][2]
            line += f", {old} | default {max(abs(x - y) for x, y in zip(c, b))}"
            line += f" ({sum(1 for k in range(0, len(b), 3) if max(abs(b[k + i] - c[k + i]) for i in range(3)) > 8)} pixels > 8)"
        print(line)


if __name__ == "__main__":
    main()
