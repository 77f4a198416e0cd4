#!/usr/bin/env python3
"""Paired per-seed differences in success points between UniVLA variants, from the JSON that
`univla --json FILE` writes (default: univla.json beside this script). Seed k of every variant
shares its LAMs and, where both are pretrained, its pretrained policy, so the differences are
paired by seed; the interval is Student-t 95% over the seeds.

    python3 docs/recipes/results/univla_paired.py [FILE]
"""
import json
import math
import os
import statistics
import sys

T95 = {1: 12.706204736174707, 2: 4.302652729911275, 3: 3.182446305284263, 4: 2.7764451051977987}  # degrees of freedom -> t
PAIRS = [
    ("tc", "tc_ar", "the parallel decoder instead of the autoregressive one (Table IV)"),
    ("tc_novisual", "tc_ar", "the parallel decoder without visual queries instead of the autoregressive one"),
    ("tc", "tc_novisual", "the visual queries (Table IV)"),
    ("tc", "genie", "task-centric instead of Genie codes (Table III)"),
    ("tc", "ti", "task-centric instead of task-irrelevant codes (Table III)"),
    ("tc_history", "tc", "the history action in the prompt (Table V)"),
    ("tc_10", "scratch_10", "latent pretraining, 10% of the labels"),
    ("tc_25", "scratch_25", "latent pretraining, 25% of the labels"),
    ("tc_50", "scratch_50", "latent pretraining, 50% of the labels"),
    ("tc", "scratch_100", "latent pretraining, 100% of the labels"),
]


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(os.path.abspath(__file__)), "univla.json")
    with open(path) as f:
        variants = json.load(f)["variants"]
    print("| what changes | first − second | per seed (points) | mean [t95] | verdict |")
    print("|---|---|---|---|---|")
    for a, b, what in PAIRS:
        if a not in variants or b not in variants:
            continue
        pa, pb = variants[a]["success"]["per_seed"], variants[b]["success"]["per_seed"]
        d = [100 * (x - y) for x, y in zip(pa, pb)]
        m = statistics.mean(d)
        if len(d) >= 2 and len(d) - 1 in T95:
            h = T95[len(d) - 1] * statistics.stdev(d) / math.sqrt(len(d))
            lo, hi = m - h, m + h
            verdict = "helps (interval above 0)" if lo > 0 else "costs (interval below 0)" if hi < 0 else "cannot tell (interval holds 0)"
            cell = f"{m:+.1f} [{lo:.1f}, {hi:.1f}]"
        else:
            verdict, cell = "one seed: no interval", f"{m:+.1f}"
        seeds = " / ".join(f"{x:+.0f}" for x in d)
        print(f"| {what} | {a} − {b} | {seeds} | {cell} | {verdict} |")


if __name__ == "__main__":
    main()
