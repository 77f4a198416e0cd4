#!/usr/bin/python3
"""Golden fixtures for vlat's layer tests, computed by PyTorch.

Run with Debian's system python3 (python3-torch 1.13); CI only reads the committed files:
    /usr/bin/python3 scripts/golden/make_goldens.py [out_dir]     (default tests/data/layers)

Each fixture is one safetensors file with F32 tensors named
    param.<name>         model parameters under vlat's (= PyTorch state_dict) names
    input.<name>         inputs, and input.dy: the upstream gradient
    output.<name>        forward outputs
    grad.<name>          d/d<input or param> of  L = sum(y * dy)
plus "__metadata__" {"seed", "torch", "description"}. The safetensors bytes are written here
(8-byte little-endian header length, JSON header padded with spaces to 8 bytes, raw data):
torch 1.13 has no safetensors module.
"""
import json
import math
import os
import struct
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

torch.set_default_dtype(torch.float32)


def write_safetensors(path, tensors, metadata):
    header, blobs, offset = {}, [], 0
    for name, t in tensors.items():
        t = t.detach().to(torch.float32).contiguous()
        data = t.numpy().tobytes()  # little-endian on every platform torch supports here
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    header["__metadata__"] = {k: str(v) for k, v in metadata.items()}
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def fixture(out_dir, name, seed, description, module, inputs, forward, extra=None):
    """Runs y = forward(module, **inputs), backprops dy ~ N(0, 1) and saves everything."""
    for t in inputs.values():
        if t.dtype.is_floating_point:
            t.requires_grad_(True)
    y = forward(module, **inputs)
    ys = y if isinstance(y, dict) else {"y": y}
    tensors = {}
    for pname, p in module.named_parameters():
        tensors["param." + pname] = p
    for iname, t in inputs.items():
        tensors["input." + iname] = t
    gen = torch.Generator().manual_seed(seed + 1)
    total = 0
    for oname, out in ys.items():
        dy = torch.randn(out.shape, generator=gen)
        tensors["input.d" + oname] = dy
        tensors["output." + oname] = out
        total = total + (out * dy).sum()
    total.backward()
    for iname, t in inputs.items():
        if t.grad is not None:
            tensors["grad." + iname] = t.grad
    for pname, p in module.named_parameters():
        if p.grad is not None:
            tensors["grad." + pname] = p.grad
    if extra:
        tensors.update(extra(module))
    path = os.path.join(out_dir, name + ".safetensors")
    write_safetensors(path, tensors, {"seed": seed, "torch": torch.__version__, "description": description})
    print(f"{path}: {len(tensors)} tensors, {os.path.getsize(path)} bytes")


def randomize_(module, gen, scale=0.5):
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * scale)


# ---- modules written with vlat's names ---------------------------------------------------------
class Mlp(nn.Module):  # timm Mlp: fc1 -> act -> fc2
    def __init__(self, d_in, hidden, d_out, act):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(d_in, hidden), act, nn.Linear(hidden, d_out)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


def mha_state(prefix, mha):
    """torch.nn.MultiheadAttention parameters under vlat's q/k/v/out_proj names."""
    d = mha.embed_dim
    out = {}
    if mha._qkv_same_embed_dim:
        w = mha.in_proj_weight
        out[prefix + "q_proj.weight"], out[prefix + "k_proj.weight"], out[prefix + "v_proj.weight"] = w[:d], w[d:2 * d], w[2 * d:]
    else:
        out[prefix + "q_proj.weight"] = mha.q_proj_weight
        out[prefix + "k_proj.weight"] = mha.k_proj_weight
        out[prefix + "v_proj.weight"] = mha.v_proj_weight
    b = mha.in_proj_bias
    out[prefix + "q_proj.bias"], out[prefix + "k_proj.bias"], out[prefix + "v_proj.bias"] = b[:d], b[d:2 * d], b[2 * d:]
    out[prefix + "out_proj.weight"] = mha.out_proj.weight
    out[prefix + "out_proj.bias"] = mha.out_proj.bias
    return out


def mha_grads(prefix, mha):
    d = mha.embed_dim
    g = {}
    if mha._qkv_same_embed_dim:
        w = mha.in_proj_weight.grad
        g[prefix + "q_proj.weight"], g[prefix + "k_proj.weight"], g[prefix + "v_proj.weight"] = w[:d], w[d:2 * d], w[2 * d:]
    else:
        g[prefix + "q_proj.weight"] = mha.q_proj_weight.grad
        g[prefix + "k_proj.weight"] = mha.k_proj_weight.grad
        g[prefix + "v_proj.weight"] = mha.v_proj_weight.grad
    b = mha.in_proj_bias.grad
    g[prefix + "q_proj.bias"], g[prefix + "k_proj.bias"], g[prefix + "v_proj.bias"] = b[:d], b[d:2 * d], b[2 * d:]
    g[prefix + "out_proj.weight"] = mha.out_proj.weight.grad
    g[prefix + "out_proj.bias"] = mha.out_proj.bias.grad
    return g


def prefix_lm_allowed(ar):
    """openpi make_attn_mask: i sees j iff cumsum(ar)[j] <= cumsum(ar)[i]. ar: (B, T) -> (B, T, T)."""
    c = torch.cumsum(ar, dim=1)
    return c[:, None, :] <= c[:, :, None]


def mha_call(mha, x, src, mask_kind, ar=None, valid=None):
    """Runs torch MHA with vlat's mask semantics; attn_mask True = blocked (torch convention)."""
    B, Tq, Tk, H = x.shape[0], x.shape[1], src.shape[1], mha.num_heads
    attn_mask = None
    if mask_kind == "causal":  # bottom-right aligned: i sees j iff j <= i + (Tk - Tq)
        i = torch.arange(Tq)[:, None]
        j = torch.arange(Tk)[None, :]
        attn_mask = j > i + (Tk - Tq)
    elif mask_kind == "prefix_lm":
        attn_mask = (~prefix_lm_allowed(ar)).repeat_interleave(H, dim=0)  # (B*H, T, T), batch-major
    kpm = None if valid is None else valid == 0
    y, _ = mha(x, src, src, attn_mask=attn_mask, key_padding_mask=kpm, need_weights=False)
    return y


class Block(nn.Module):
    """Pre-LN transformer block (timm ViT Block names; attention is torch.nn.MultiheadAttention)."""

    def __init__(self, d, heads, mlp_dim):
        super().__init__()
        self.norm1 = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d)
        self.mlp = Mlp(d, mlp_dim, d, nn.GELU(approximate="tanh"))

    def forward(self, x, mask_kind="none"):
        h = self.norm1(x)
        x = x + mha_call(self.attn, h, h, mask_kind)
        return x + self.mlp(self.norm2(x))


class LoraLinear(nn.Module):
    """peft LoraLayer semantics written out: y = base(x) + lora_B(lora_A(dropout(x))) * alpha / r."""

    def __init__(self, d_in, d_out, r, alpha):
        super().__init__()
        self.base_layer = nn.Linear(d_in, d_out)
        self.lora_A = nn.Linear(d_in, r, bias=False)
        self.lora_B = nn.Linear(r, d_out, bias=False)
        self.scaling = alpha / r
        for p in self.base_layer.parameters():
            p.requires_grad_(False)

    def forward(self, x):
        return self.base_layer(x) + self.lora_B(self.lora_A(x)) * self.scaling


def posemb_sincos(t, dim, min_period=4e-3, max_period=4.0):  # openpi pi0.py
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float64)
    period = min_period * (max_period / min_period) ** fraction
    s = t.to(torch.float64)[:, None] * (1.0 / period * 2 * math.pi)[None, :]
    return torch.cat([torch.sin(s), torch.cos(s)], dim=-1).to(torch.float32)


def main():
    out_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..", "tests", "data", "layers")
    os.makedirs(out_dir, exist_ok=True)

    torch.manual_seed(1)
    lin = nn.Linear(6, 4)
    fixture(out_dir, "linear", 1, "nn.Linear(6, 4), x (5, 6)", lin, {"x": torch.randn(5, 6)}, lambda m, x: m(x))

    torch.manual_seed(2)
    ln = nn.LayerNorm(8)
    randomize_(ln, torch.Generator().manual_seed(20))
    with torch.no_grad():
        ln.weight += 1.0
    fixture(out_dir, "layer_norm", 2, "nn.LayerNorm(8), eps 1e-5, x (6, 8) with offset 3",
            ln, {"x": torch.randn(6, 8) * 2 + 3}, lambda m, x: m(x))

    torch.manual_seed(3)
    mlp = Mlp(8, 16, 5, nn.GELU())
    fixture(out_dir, "mlp", 3, "Mlp fc1 (8->16), exact GELU, fc2 (16->5), x (7, 8)", mlp, {"x": torch.randn(7, 8)}, lambda m, x: m(x))

    torch.manual_seed(4)
    seq = nn.Sequential(nn.Linear(6, 10), nn.ReLU(), nn.Linear(10, 3))
    fixture(out_dir, "sequential", 4, "nn.Sequential(Linear(6,10), ReLU, Linear(10,3)), x (4, 6)", seq,
            {"x": torch.randn(4, 6)}, lambda m, x: m(x))

    # Attention: self-attention under each mask, and cross-attention of another width.
    torch.manual_seed(5)
    B, T, D, H = 2, 5, 8, 2
    mha = nn.MultiheadAttention(D, H, batch_first=True)
    randomize_(mha, torch.Generator().manual_seed(50), 0.4)
    ar = torch.tensor([[0, 0, 1, 0, 1], [0, 1, 1, 0, 0]], dtype=torch.float32)
    valid = torch.tensor([[1, 1, 1, 0, 1], [1, 1, 1, 1, 0]], dtype=torch.float32)
    x = torch.randn(B, T, D)

    def attn_forward(m, x, ar, valid):
        return {"none": mha_call(m, x, x, "none"),
                "causal": mha_call(m, x, x, "causal"),
                "prefix_lm": mha_call(m, x, x, "prefix_lm", ar=ar),
                "padding": mha_call(m, x, x, "none", valid=valid),
                "causal_padding": mha_call(m, x, x, "causal", valid=valid)}

    fixture(out_dir, "attention", 5, "nn.MultiheadAttention(8, 2) self-attention, B 2, T 5, each mask; "
            "params under q/k/v/out_proj names plus torch.in_proj_*; grad.x sums all five outputs",
            mha, {"x": x, "ar": ar, "valid": valid}, attn_forward,
            extra=lambda m: {**{"param." + k: v for k, v in mha_state("", m).items()},
                             **{"grad." + k: v for k, v in mha_grads("", m).items()}})

    torch.manual_seed(6)
    Tq, Tk, Dkv = 3, 6, 6
    cross = nn.MultiheadAttention(D, 4, kdim=Dkv, vdim=Dkv, batch_first=True)
    randomize_(cross, torch.Generator().manual_seed(60), 0.4)
    valid_k = torch.tensor([[1, 1, 0, 1, 1, 1], [1, 1, 1, 1, 1, 0]], dtype=torch.float32)
    fixture(out_dir, "cross_attention", 6, "nn.MultiheadAttention(8, 4, kdim=vdim=6) cross-attention, Tq 3, Tk 6, key padding",
            cross, {"x": torch.randn(B, Tq, D), "src": torch.randn(B, Tk, Dkv), "valid": valid_k},
            lambda m, x, src, valid: mha_call(m, x, src, "none", valid=valid),
            extra=lambda m: {**{"param." + k: v for k, v in mha_state("", m).items()},
                             **{"grad." + k: v for k, v in mha_grads("", m).items()}})

    torch.manual_seed(7)
    blk = Block(16, 4, 32)
    randomize_(blk, torch.Generator().manual_seed(70), 0.3)
    with torch.no_grad():
        blk.norm1.weight += 1.0
        blk.norm2.weight += 1.0

    def block_state(m, grads):
        pick = (lambda p: p.grad) if grads else (lambda p: p)
        out = {}
        for k, p in m.named_parameters():
            if not k.startswith("attn."):
                out[k] = pick(p)
        out.update(mha_grads("attn.", m.attn) if grads else mha_state("attn.", m.attn))
        return out

    fixture(out_dir, "transformer_block", 7, "pre-LN block D 16, 4 heads, MLP 32 GELU(tanh), B 2, T 6, causal",
            blk, {"x": torch.randn(2, 6, 16)}, lambda m, x: m(x, "causal"),
            extra=lambda m: {**{"param." + k: v for k, v in block_state(m, False).items()},
                             **{"grad." + k: v for k, v in block_state(m, True).items()}})

    torch.manual_seed(8)
    lora = LoraLinear(6, 4, 2, 8)
    with torch.no_grad():  # a trained adapter: B no longer zero
        lora.lora_B.weight.copy_(torch.randn(4, 2) * 0.3)
    fixture(out_dir, "lora_linear", 8, "peft LoRA on nn.Linear(6, 4), r 2, alpha 8 (scaling 4), x (5, 6)",
            lora, {"x": torch.randn(5, 6)}, lambda m, x: m(x))

    torch.manual_seed(9)
    conv = nn.Conv1d(3, 4, 3, stride=2, padding=1)
    fixture(out_dir, "conv1d", 9, "nn.Conv1d(3, 4, 3, stride 2, padding 1); x stored (B, T, C) channels-last, B 2, T 8",
            conv, {"x": torch.randn(2, 8, 3)}, lambda m, x: m(x.transpose(1, 2)).transpose(1, 2))

    torch.manual_seed(10)
    pe = nn.Module()
    pe.proj = nn.Conv2d(3, 8, 4, stride=4)
    fixture(out_dir, "patch_embedding", 10, "Conv2d(3, 8, kernel 4, stride 4) on (2, 3, 8, 8) images -> (2, 4, 8) tokens",
            pe, {"img": torch.randn(2, 3, 8, 8)}, lambda m, img: m.proj(img).flatten(2).transpose(1, 2))

    t = torch.tensor([0.0, 0.001, 0.25, 0.5, 0.999, 1.0])
    write_safetensors(os.path.join(out_dir, "posemb_sincos.safetensors"),
                      {"input.t": t, "output.y": posemb_sincos(t, 16)},
                      {"seed": 0, "torch": torch.__version__, "description": "openpi posemb_sincos(t, 16, 4e-3, 4.0)"})
    print("posemb_sincos done")


if __name__ == "__main__":
    main()
