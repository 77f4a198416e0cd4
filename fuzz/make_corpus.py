#!/usr/bin/env python3
"""Write the seed corpus fuzz/corpus/safetensors/: one file per malformed case of the format
reference (docs/io.md lists them) plus valid files and edge cases. Python standard library only.
    python3 fuzz/make_corpus.py
The found_* files next to them are inputs libFuzzer discovered (minimised with -merge=1); they
are kept so that every build replays the coverage the fuzzer reached.
"""
import os
import struct

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "safetensors")


def st(header, data=b"", declared=None):
    h = header.encode() if isinstance(header, str) else header
    n = len(h) if declared is None else declared
    return struct.pack("<Q", n) + h + data


T1 = '"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}'
CASES = {
    # valid files and accepted edge cases
    "ok_empty": st("{}"),
    "ok_metadata_only": st('{"__metadata__":{"format":"pt","k\\u00e9":"v\\ud83d\\ude00"}}'),
    "ok_two_tensors": st('{"w":{"dtype":"F32","shape":[2,2],"data_offsets":[0,16]},"b":{"dtype":"F16","shape":[2],"data_offsets":[16,20]}}      ',
                         struct.pack("<4f", 1, 2, 3, 4) + b"\x00\x3c\x00\xc0"),
    "ok_whitespace": st(' \t\r\n{"a":{"dtype":"U8","shape":[3],"data_offsets":[0,3]}}\n ', b"abc"),
    "ok_scalar": st('{"s":{"dtype":"F64","shape":[],"data_offsets":[0,8]}}', struct.pack("<d", 3.5)),
    "ok_zero_dims": st('{"z":{"dtype":"F32","shape":[0,4],"data_offsets":[0,0]},"y":{"dtype":"BF16","shape":[3,0],"data_offsets":[0,0]}}'),
    "ok_extra_fields": st('{"a":{"dtype":"I32","shape":[1],"data_offsets":[0,4],"foo":{"x":1},"bar":[1]}}', b"\x01\x00\x00\x00"),
    "ok_any_order": st('{"b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]},"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}', bytes(8)),
    "ok_f4": st('{"q":{"dtype":"F4","shape":[2,2],"data_offsets":[0,2]}}', b"\x12\x34"),
    "ok_all_dtypes": st('{' + ','.join('"%s":{"dtype":"%s","shape":[1],"data_offsets":[%d,%d]}' % (d, d, i * 8, i * 8 + b)
                                      for i, (d, b) in enumerate([("F64", 8), ("I64", 8), ("U64", 8), ("C64", 8)])) + '}', bytes(32)),
    "ok_empty_name": st('{"":{"dtype":"BOOL","shape":[1],"data_offsets":[0,1]}}', b"\x01"),
    # a policy file's vocabulary of 400 words over an embedding of 3 rows: the reader accepts it,
    # policies::load_policy refuses it before sizing anything (tests/policies/checkpoint_test.cpp)
    "ok_vocabulary_bomb": st('{"__metadata__":{"vocabulary":"' + "\\n".join("w%d" % i for i in range(400)) + '"},'
                             '"backbone.text_embed.weight":{"dtype":"F32","shape":[3,2],"data_offsets":[0,24]}}',
                             struct.pack("<6f", *range(6))),
    # non-finite weights: parsed as they are, skipped by load_params unless allowed
    "ok_nan_weights": st('{"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]},"h":{"dtype":"F16","shape":[3],"data_offsets":[16,22]},'
                         '"ok":{"dtype":"BF16","shape":[1],"data_offsets":[22,24]}}',
                         struct.pack("<4f", 1.0, float("nan"), float("inf"), float("-inf")) + struct.pack("<3H", 0x7E00, 0x7C00, 0x3C00) +
                         struct.pack("<H", 0x3F80)),
    # a large header for its file: 60 empty tensors at one offset, and one entry with 1500 dims
    "ok_many_tensors": st("{" + ",".join('"t%d":{"dtype":"F32","shape":[0],"data_offsets":[0,0]}' % i for i in range(60)) + "}"),
    "ok_wide_shape": st('{"a":{"dtype":"U8","shape":[' + ",".join(["1"] * 1500) + '],"data_offsets":[0,1]}}', b"\x07"),
    "bad_huge_header_values": st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4],"x":[' + ",".join(["0"] * 1500) + ']}}', bytes(8)),
    # malformed: one per row of the reference table
    "bad_too_small": b"\x05\x00\x00",
    "bad_header_cap": st("{}", declared=100_000_001),
    "bad_header_beyond_file": st("{}", declared=64),
    "bad_header_overflow": st("{}", declared=2**64 - 1),
    "bad_empty_header": st(""),
    "bad_utf8": st(b'{"a\xc3\x28":{}}'),
    "bad_utf8_overlong": st(b'{"\xc0\xaf":1}'),
    "bad_utf8_surrogate": st(b'{"\xed\xa0\x80":1}'),
    "bad_nul": st(b"{}\x00xyz"),
    "bad_not_json": st("{x}"),
    "bad_trailing_garbage": st("{} x"),
    "bad_truncated_json": st('{"a":'),
    "bad_top_array": st("[]"),
    "bad_top_number": st("1"),
    "bad_duplicate_tensor": st("{" + T1 + "," + T1 + "}", bytes(8)),
    "bad_duplicate_metadata": st('{"__metadata__":{},"__metadata__":{}}'),
    "bad_duplicate_metadata_key": st('{"__metadata__":{"k":"1","k":"2"}}'),
    "bad_metadata_not_object": st('{"__metadata__":"x"}'),
    "bad_metadata_value": st('{"__metadata__":{"unquoted_int":0}}'),
    "bad_entry_not_object": st('{"a":[1]}'),
    "bad_missing_dtype": st('{"a":{"shape":[],"data_offsets":[0,4]}}', bytes(4)),
    "bad_missing_shape": st('{"a":{"dtype":"F32","data_offsets":[0,4]}}', bytes(4)),
    "bad_missing_offsets": st('{"a":{"dtype":"F32","shape":[]}}', bytes(4)),
    "bad_unknown_dtype": st('{"a":{"dtype":"F33","shape":[],"data_offsets":[0,4]}}', bytes(4)),
    "bad_dtype_case": st('{"a":{"dtype":"f32","shape":[],"data_offsets":[0,4]}}', bytes(4)),
    "bad_negative_dim": st('{"a":{"dtype":"F32","shape":[1,-2],"data_offsets":[0,4]}}', bytes(4)),
    "bad_fractional_dim": st('{"a":{"dtype":"F32","shape":[2.0],"data_offsets":[0,8]}}', bytes(8)),
    "bad_exponent_dim": st('{"a":{"dtype":"F32","shape":[1e1],"data_offsets":[0,40]}}', bytes(40)),
    "bad_dim_over_u64": st('{"a":{"dtype":"F32","shape":[18446744073709551616],"data_offsets":[0,4]}}', bytes(4)),
    "bad_offsets_three": st('{"a":{"dtype":"F32","shape":[],"data_offsets":[0,4,8]}}', bytes(4)),
    "bad_offsets_negative": st('{"a":{"dtype":"F32","shape":[],"data_offsets":[-1,4]}}', bytes(4)),
    "bad_end_before_begin": st('{"a":{"dtype":"U8","shape":[0],"data_offsets":[4,0]}}', bytes(4)),
    "bad_numel_overflow": st('{"a":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,4]}}', bytes(4)),
    "bad_bits_overflow": st('{"a":{"dtype":"F64","shape":[2305843009213693952,2],"data_offsets":[0,4]}}', bytes(4)),
    "bad_sub_byte": st('{"a":{"dtype":"F4","shape":[3],"data_offsets":[0,1]}}', bytes(1)),
    "bad_byte_count": st('{"a":{"dtype":"F32","shape":[2,2],"data_offsets":[0,4]}}', bytes(4)),
    "bad_overlap": st('{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}', bytes(8)),
    "bad_hole": st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[8,12]}}', bytes(12)),
    "bad_first_not_zero": st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}', bytes(8)),
    "bad_alias": st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}', bytes(4)),
    "bad_trailing_data": st('{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}', bytes(6)),
    "bad_truncated_data": st('{"a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}}', bytes(10)),
    "bad_nesting": st('{"a":{"shape":[[1]]}}'),
    "bad_nul_escape": st('{"a\\u0000b":{"dtype":"F32","shape":[],"data_offsets":[0,4]}}', bytes(4)),
    "bad_lone_surrogate": st('{"\\ud800":{}}'),
    "bad_control_char": st(b'{"a\tb":1}'),
    "bad_leading_zero": st('{"a":{"dtype":"F32","shape":[01],"data_offsets":[0,4]}}', bytes(4)),
    # plain JSON documents for the JSON half of the target
    "json_nested": b'{"a":[1,-2.5e3,true,false,null,{"b":"\\u00e9\\n"}],"c":{}}',
}


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, data in CASES.items():
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(data)
    print("wrote %d files to %s" % (len(CASES), OUT))


if __name__ == "__main__":
    main()
