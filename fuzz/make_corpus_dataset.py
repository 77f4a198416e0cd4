#!/usr/bin/env python3
"""Write the seed corpus fuzz/corpus/dataset/ for fuzz_dataset: valid demonstration datasets in
the layout of sim/dataset.hpp (with and without images, empty episodes) and one file per
malformed case of the format that applies (truncated, bad lengths, overflowing sizes, duplicate
keys, deep nesting, holes and overlaps, inconsistent episode tables, ...). Python standard
library only.
    python3 fuzz/make_corpus_dataset.py
"""
import os
import struct

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "dataset")
META = '"__metadata__":{"format":"vlat.sim.dataset","version":"1"}'


def tensors(episodes, px=0):
    """episodes: list of (suite, task, init, success, language, steps)."""
    n = sum(e[5] for e in episodes)
    acts = b"".join(struct.pack("<7f", *[0.01 * (t + k) for k in range(7)]) for t in range(n))
    pro = b"".join(struct.pack("<8f", *[0.1 * (t - k) for k in range(8)]) for t in range(n))
    ends, cum = b"", 0
    lang, lends, lcum = b"", b"", 0
    for e in episodes:
        cum += e[5]
        ends += struct.pack("<q", cum)
        lang += e[4].encode()
        lcum += len(e[4].encode())
        lends += struct.pack("<q", lcum)
    t = {
        "actions": ("F32", [n, 7], acts),
        "proprio": ("F32", [n, 8], pro),
        "episode_ends": ("I64", [len(episodes)], ends),
        "episode_task": ("I32", [len(episodes), 2], b"".join(struct.pack("<2i", e[0], e[1]) for e in episodes)),
        "episode_init": ("I32", [len(episodes)], b"".join(struct.pack("<i", e[2]) for e in episodes)),
        "episode_success": ("U8", [len(episodes)], bytes(int(e[3]) for e in episodes)),
        "language_bytes": ("U8", [len(lang)], lang),
        "language_ends": ("I64", [len(episodes)], lends),
    }
    if px:
        frames = bytes((i * 7) & 255 for i in range(n * px * px * 3))
        t["images.agentview"] = ("U8", [n, px, px, 3], frames)
        t["images.wrist"] = ("U8", [n, px, px, 3], frames[::-1])
    return t


def header(t, meta=META, offsets=None):
    parts, off = [meta] if meta else [], 0
    for name in sorted(t):
        dt, shape, data = t[name]
        b, e = (off, off + len(data)) if offsets is None or name not in offsets else offsets[name]
        parts.append('"%s":{"dtype":"%s","shape":[%s],"data_offsets":[%d,%d]}' % (name, dt, ",".join(map(str, shape)), b, e))
        off += len(data)
    return "{" + ",".join(parts) + "}"


SIZE = {"F32": 4, "I32": 4, "I64": 8, "U8": 1}


def reference_file(t, meta=META):
    """The layout of the reference writer (and io::safetensors_writer): tensors by element size,
    largest first, then name."""
    order = sorted(t, key=lambda k: (-SIZE[t[k][0]], k))
    parts, off = [meta], 0
    for name in order:
        dt, shape, data = t[name]
        parts.append('"%s":{"dtype":"%s","shape":[%s],"data_offsets":[%d,%d]}' % (name, dt, ",".join(map(str, shape)), off, off + len(data)))
        off += len(data)
    return pack("{" + ",".join(parts) + "}", b"".join(t[k][2] for k in order))


def pack(h, data, declared=None, pad=True):
    h = h.encode() if isinstance(h, str) else h
    if pad:
        h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h) if declared is None else declared) + h + data


def blob(t):
    return b"".join(t[k][2] for k in sorted(t))


def file(t, **kw):
    return pack(header(t, **{k: v for k, v in kw.items() if k in ("meta", "offsets")}), blob(t))


EPS = [(0, 1, 50, True, "put the bowl on the plate", 3), (2, 0, 51, False, "open the top drawer", 2)]
T = tensors(EPS)
TI = tensors(EPS, px=4)


def modified(**changes):
    t = dict(T)
    for k, v in changes.items():
        t[k] = v
    return t


CASES = {
    "ok_small": file(T),
    "ok_images": file(TI),
    "ok_no_episodes": file(tensors([])),
    "ok_empty_first_episode": file(tensors([(1, 2, 3, False, "", 0)] + EPS, px=2)),
    "ok_unicode_language": file(tensors([(0, 0, 0, True, "pick up the caf\u00e9 mug \u4e2d", 1)])),
    "ok_reference_layout": reference_file(TI),
    "ok_zero_steps_reference_layout": reference_file(tensors([(0, 3, 7, False, "", 0)])),
    "ok_escape_in_metadata": file(T, meta='"__metadata__":{"format":"vlat.sim.d\\u0061taset","version":"\\u0031"}'),
    # header bounds
    "bad_too_small": b"\x05\x00\x00",
    "bad_header_beyond_file": pack("{}", b"", declared=4096),
    "bad_header_overflow": pack("{}", b"", declared=2**64 - 1),
    "bad_header_cap": pack("{}", b"", declared=100_000_001),
    "bad_empty_header": pack("", b""),
    # header JSON
    "bad_truncated_json": pack(header(T)[:-40], blob(T), pad=False),
    "bad_not_json": pack("{x}", b""),
    "bad_top_array": pack("[]", b""),
    "bad_duplicate_key": pack(header(T).replace("{" + META, "{" + META + ',"actions":{}', 1), blob(T)),
    "bad_duplicate_metadata": pack("{" + META + "," + META + "}", b""),
    "bad_deep_nesting": pack('{"a":' + "[" * 20 + "]" * 20 + "}", b""),
    "bad_bad_escape": pack('{"a\\u0041":1}', b""),
    "bad_unterminated_string": pack('{"abc', b""),
    "bad_nan_literal": pack(header(T).replace('"shape":[5,7]', '"shape":[NaN,7]'), blob(T)),
    "bad_negative_number": pack(header(T).replace('"shape":[5,7]', '"shape":[-5,7]'), blob(T)),
    "bad_fraction": pack(header(T).replace('"shape":[5,7]', '"shape":[5.0,7]'), blob(T)),
    "bad_integer_too_long": pack(header(T).replace('"shape":[5,7]', '"shape":[1234567890123456,7]'), blob(T)),
    "bad_utf8_in_key": pack(b'{"a\xc3\x28":1}', b""),
    "bad_trailing_garbage": pack(header(T) + " x", blob(T)),
    # metadata
    "bad_no_metadata": file(T, meta=""),
    "bad_metadata_version": file(T, meta='"__metadata__":{"format":"vlat.sim.dataset","version":"2"}'),
    "bad_metadata_value": file(T, meta='"__metadata__":{"format":"vlat.sim.dataset","version":1}'),
    "bad_metadata_not_object": file(T, meta='"__metadata__":"x"'),
    # tensor table
    "bad_missing_tensor": file({k: v for k, v in T.items() if k != "language_ends"}),
    "bad_unknown_dtype": file(modified(episode_success=("BOOL", [2], b"\x01\x00"))),
    "bad_wrong_dtype": file(modified(episode_init=("F32", [2], struct.pack("<2f", 50, 51)))),
    "bad_wrong_rank": file(modified(actions=("F32", [35], T["actions"][2]))),
    "bad_actions_width": file(modified(actions=("F32", [7, 5], T["actions"][2]))),
    "bad_shape_product": file(modified(actions=("F32", [5, 8], T["actions"][2]))),
    "bad_shape_overflow": file(modified(actions=("F32", [2**40, 2**40], T["actions"][2]))),
    "bad_zero_dim_then_huge": file(modified(actions=("F32", [0, 999999999999999], b""))),
    "bad_hole": file(T, offsets={"actions": (4, 4 + len(T["actions"][2]))}),
    "bad_overlap": file(T, offsets={"episode_ends": (0, 16)}),
    "bad_end_before_begin": file(T, offsets={"actions": (140, 0)}),
    "bad_truncated_data": pack(header(T), blob(T)[:-9]),
    "bad_trailing_data": pack(header(T), blob(T) + b"\x00" * 8),
    # episode tables
    "bad_episode_count": file(modified(episode_init=("I32", [3], struct.pack("<3i", 1, 2, 3)))),
    "bad_ends_decreasing": file(modified(episode_ends=("I64", [2], struct.pack("<2q", 4, 3)))),
    "bad_ends_past_steps": file(modified(episode_ends=("I64", [2], struct.pack("<2q", 3, 99)))),
    "bad_ends_negative": file(modified(episode_ends=("I64", [2], struct.pack("<2q", -1, 5)))),
    "bad_ends_short": file(modified(episode_ends=("I64", [2], struct.pack("<2q", 1, 2)))),
    "bad_language_ends": file(modified(language_ends=("I64", [2], struct.pack("<2q", 10, 2**62)))),
    "bad_no_instruction": file(modified(language_ends=("I64", [2], struct.pack("<2q", 0, len(T["language_bytes"][2]))))),
    "bad_image_shape": file(dict(TI, **{"images.wrist": ("U8", [5, 4, 2, 6], TI["images.wrist"][2])})),
    "bad_image_channels": file(dict(TI, **{"images.agentview": ("U8", [5, 4, 12, 1], TI["images.agentview"][2]),
                                          "images.wrist": ("U8", [5, 4, 12, 1], TI["images.wrist"][2])})),
    "bad_shape_string": pack(header(T)[:-1] + ',"zz":{"dtype":"U8","shape":"","data_offsets":[%d,%d]}}' % (len(blob(T)), len(blob(T)) + 1),
                             blob(T) + b"\x00"),
    "bad_language_not_utf8": file(tensors([(0, 0, 0, True, "pick up the bowl", 1)])).replace(b"pick", b"p\xffck"),
    "bad_image_one_camera": file({k: v for k, v in TI.items() if k != "images.wrist"}),
}


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, data in CASES.items():
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(data)
    print("wrote %d files to %s" % (len(CASES), OUT))


if __name__ == "__main__":
    main()
