#!/usr/bin/env python3
"""Prints docs/recipes/diva.md's combined Table 2 from two runs of examples/diva.

diva.json holds the default run of the five original variants (a26b5e9); diva_ablation.json holds
the six variants added after it, run with --only on the same settings (the original variants'
code and results are unchanged: the CI-sized run prints the same losses to the last digit). Both
runs pair their seeds in the same way (seed k: the same tokenizer, initial weights and batches),
so the per-seed differences below are paired.

usage: python3 diva_combine.py [diva.json diva_ablation.json]
"""
import json
import math
import os
import sys

T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}


def t95(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan"), float("nan")
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    h = T975[n - 1] * sd / math.sqrt(n)
    return m, m - h, m + h


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    a = sys.argv[1] if len(sys.argv) > 2 else os.path.join(here, "diva.json")
    b = sys.argv[2] if len(sys.argv) > 2 else os.path.join(here, "diva_ablation.json")
    var = {}
    for path in (a, b):
        with open(path) as f:
            for k, v in json.load(f)["variants"].items():
                var[k] = v
    order = ["plain-conv", "plain-dp", "tokens", "tokens-reg-conv", "tokens-reg-dp", "tokens-recon", "latent-conv",
             "latent-dp", "pre-plain-conv", "pre-latent-conv", "pre-words-latent-conv"]
    print("| model | success [Wilson 95%] | seed mean [t95] | per seed % | L_ce | L_recon | L_reg |")
    print("|---|---|---|---|---|---|---|")
    for k in order:
        if k not in var:
            continue
        v = var[k]
        s = v["success"]
        m, lo, hi = t95(s["per_seed"])
        lo_w, hi_w = s["wilson95"]
        cells = [v["label"], "%.1f%% [%.1f, %.1f]" % (100 * s["success_rate"], 100 * lo_w, 100 * hi_w),
                 "%.1f%% ± %.1f" % (100 * m, 50 * (hi - lo)), " / ".join("%.0f" % (100 * x) for x in s["per_seed"]),
                 "%.3f" % v["ce"] if v["ce"] else "-", "%.3f" % v["recon"] if v["recon"] else "-",
                 "%.4f" % v["reg"] if v["reg"] else "-"]
        print("| " + " | ".join(cells) + " |")
    print()
    steps = [("plain-conv", "tokens-reg-conv", "action tokens (DAT), conv head"),
             ("plain-dp", "tokens-reg-dp", "action tokens (DAT), DP head"),
             ("tokens-reg-conv", "latent-conv", "L_recon (LDPL), conv head"),
             ("tokens-reg-dp", "latent-dp", "L_recon (LDPL), DP head"),
             ("tokens", "tokens-recon", "L_recon without a head"),
             ("plain-conv", "latent-conv", "full DIVA over the baseline, conv head"),
             ("plain-dp", "latent-dp", "full DIVA over the baseline, DP head"),
             ("plain-conv", "pre-plain-conv", "the pretrained backbone, baseline"),
             ("latent-conv", "pre-latent-conv", "the pretrained backbone, full DIVA"),
             ("pre-plain-conv", "pre-latent-conv", "full DIVA over the baseline, mini-VLM backbone"),
             ("pre-latent-conv", "pre-words-latent-conv", "codes = word rows instead of a separate codebook")]
    print("| change | variants | per seed (points) | mean [t95] | verdict |")
    print("|---|---|---|---|---|")
    for f, t, what in steps:
        if f not in var or t not in var:
            continue
        d = [100 * (y - x) for x, y in zip(var[f]["success"]["per_seed"], var[t]["success"]["per_seed"])]
        m, lo, hi = t95(d)
        verdict = "adds (interval above 0)" if lo > 0 else "costs (interval below 0)" if hi < 0 else "cannot tell (interval holds 0)"
        print("| %s | %s - %s | %s | %.1f [%.1f, %.1f] | %s |" % (what, t, f, " / ".join("%.0f" % x for x in d), m, lo, hi, verdict))


if __name__ == "__main__":
    main()
