#!/usr/bin/env python3
"""Write the seed corpus fuzz/corpus/json/ for fuzz_json: valid checkpoint config, normalizer and
trainer-state JSON as vlat writes them, and one file per malformed case that applies to JSON text
(truncated, duplicate keys, deep nesting, bad UTF-8, NaN/Infinity literals, overflowing numbers,
bad escapes, ...). Python standard library only.
    python3 fuzz/make_corpus_json.py
"""
import os

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "json")

NORM7 = ('{"mode":"q01_q99","mean":[0,0,0,0,0,0,0.5],"std":[1,1,1,1,1,1,0.5],'
         '"q01":[-1,-1,-1,-1,-1,-1,0],"q99":[1,1,1,1,1,1,1],"mask":[true,true,true,true,true,true,false]}')
NORM8 = ('{"mode":"mean_std","mean":[0,0,0,0,0,0,0,0],"std":[1,1,1,1,1,1,1,1],'
         '"q01":[-1,-1,-1,-1,-1,-1,-1,-1],"q99":[1,1,1,1,1,1,1,1],"mask":[true,true,true,true,true,true,true,true]}')
CASES = {
    # accepted documents, as the library writes them
    "ok_config": '{"d_model":64,"heads":4,"blocks":2,"wrist":true,"activation":"gelu","vocab_size":97}',
    "ok_normalizer": NORM7,
    "ok_normalization": '{"action":' + NORM7 + ',"proprio":' + NORM8 + '}',
    "ok_trainer_state": '{"step":2,"rng":[1,2,3,4],"steps":4,"ema_decay":0,"best":{"mse":0.25}}',
    "ok_optimizer_steps": '{"w":2}',
    "ok_empty_object": "{}",
    "ok_numbers": '{"a":[0,-0,1.5e-3,-2E+10,1e-400,123456789012345678901234567890]}',
    "ok_unicode": '{"k\\u00e9":"v\\ud83d\\ude00","raw":"\u00e9\u4e2d"}',
    "ok_escapes": '{"s":"\\"\\\\\\/\\b\\f\\n\\r\\t\\u0001"}',
    "ok_whitespace": ' \t\r\n{ "a" : [ 1 , 2 ] }\n ',
    "ok_top_scalar": '"text"',
    # malformed JSON text
    "bad_truncated": '{"action":{"mode":"q01_q99","mean":[0,',
    "bad_truncated_string": '{"a":"abc',
    "bad_truncated_escape": '{"a":"\\u00',
    "bad_empty": "",
    "bad_duplicate_key": '{"step":1,"step":2,"rng":[1,2,3,4]}',
    "bad_duplicate_nested": '{"action":{"mode":"q01_q99","mode":"mean_std"}}',
    "bad_deep_nesting": "[" * 100 + "]" * 100,
    "bad_deep_objects": '{"a":' * 70 + "1" + "}" * 70,
    "bad_utf8_invalid": b'{"a\xc3\x28":1}',
    "bad_utf8_overlong": b'{"\xc0\xaf":1}',
    "bad_utf8_surrogate": b'{"\xed\xa0\x80":1}',
    "bad_utf8_truncated": b'{"a":"\xe4\xb8"}',
    "bad_utf8_above_max": b'{"a":"\xf4\x90\x80\x80"}',
    "bad_lone_high_surrogate": '{"a":"\\ud800"}',
    "bad_lone_low_surrogate": '{"a":"\\udc00"}',
    "bad_nan_literal": '{"mean":[NaN]}',
    "bad_infinity_literal": '{"mean":[Infinity,-Infinity]}',
    "bad_nul_raw": b'{"a":1}\x00',
    "bad_nul_in_string": b'{"a":"x\x00y"}',
    "bad_nul_escape": '{"a\\u0000":1}',
    "bad_control_char": '{"a":"x\ty"}',
    "bad_trailing_garbage": '{} x',
    "bad_trailing_comma": '{"a":[1,2,],}',
    "bad_single_quotes": "{'a':1}",
    "bad_leading_zero": '{"a":01}',
    "bad_plus_sign": '{"a":+1}',
    "bad_bare_dot": '{"a":1.}',
    "bad_exponent": '{"a":1e}',
    "bad_hex": '{"a":0x10}',
    "bad_bom": b'\xef\xbb\xbf{}',
    "bad_comment": '{"a":1 /* c */}',
    "bad_escape": '{"a":"\\x41"}',
    "bad_literal": '{"a":tru}',
    # JSON that parses, rejected by the readers built on it
    "bad_norm_nonfinite": NORM7.replace('"mean":[0,', '"mean":[1e999,'),
    "bad_norm_float_overflow": NORM7.replace('"std":[1,', '"std":[1e300,'),
    "bad_norm_negative_std": NORM7.replace('"std":[1,', '"std":[-1,'),
    "bad_norm_q99_below_q01": NORM7.replace('"q99":[1,', '"q99":[-2,'),
    "bad_norm_length_mismatch": NORM7.replace('"q01":[-1,', '"q01":['),
    "bad_norm_mode": NORM7.replace('q01_q99', 'minmax'),
    "bad_norm_mask_type": NORM7.replace('"mask":[true,', '"mask":[1,'),
    "bad_norm_empty": '{"mode":"q01_q99","mean":[],"std":[],"q01":[],"q99":[],"mask":[]}',
    "bad_state_step_negative": '{"step":-1,"rng":[1,2,3,4]}',
    "bad_state_step_fraction": '{"step":1.5,"rng":[1,2,3,4]}',
    "bad_state_step_over_u64": '{"step":18446744073709551616,"rng":[1,2,3,4]}',
    "bad_state_step_past_end": '{"step":5,"rng":[1,2,3,4]}',
    "bad_state_rng_zero": '{"step":1,"rng":[0,0,0,0]}',
    "bad_state_rng_short": '{"step":1,"rng":[1,2,3]}',
    "bad_state_best_string": '{"step":1,"rng":[1,2,3,4],"best":{"mse":"low"}}',
    "bad_state_best_huge": '{"step":1,"rng":[1,2,3,4],"best":{"mse":1e400}}',
    "bad_steps_string": '{"w":"2"}',
    "bad_top_array": '[1,2,3]',
}


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, data in CASES.items():
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(data if isinstance(data, bytes) else data.encode())
    print("wrote %d files to %s" % (len(CASES), OUT))


if __name__ == "__main__":
    main()
