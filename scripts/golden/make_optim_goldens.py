#!/usr/bin/python3
"""Generate the optimizer and loss golden fixtures under tests/data/ with PyTorch.

Run with Debian's system python3 (python3-torch 1.13; a pyenv python3 earlier on PATH has no torch):
    /usr/bin/python3 scripts/golden/make_optim_goldens.py
Writes tests/data/optim_adamw.safetensors, optim_sgd.safetensors and optim_losses.safetensors.
torch 1.13 has no safetensors module, so the files are written with json + struct in the
format's reference layout (header padded with spaces to a multiple of 8).
"""
import json
import os
import struct

import torch

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests", "data")
DT = {torch.float32: "F32", torch.int64: "I64", torch.float64: "F64"}


def save(path, tensors, metadata):
    header, blobs, off = {"__metadata__": metadata}, [], 0
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        b = t.numpy().tobytes()
        header[name] = {"dtype": DT[t.dtype], "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def run_optimizer(make, steps, gen):
    """Two parameters (3,4) and (5,), fixed grads per step; records values after every step."""
    p = torch.nn.Parameter(torch.randn(3, 4, generator=gen))
    b = torch.nn.Parameter(torch.randn(5, generator=gen))
    init = {"p": p.detach().clone(), "b": b.detach().clone()}
    grads_p = torch.randn(steps, 3, 4, generator=gen)
    grads_b = torch.randn(steps, 5, generator=gen) * 10  # a second scale exercises eps and v
    opt = make([p, b])
    after_p, after_b = [], []
    for s in range(steps):
        opt.zero_grad()
        p.grad = grads_p[s].clone()
        b.grad = grads_b[s].clone()
        opt.step()
        after_p.append(p.detach().clone())
        after_b.append(b.detach().clone())
    return {"p.init": init["p"], "b.init": init["b"], "p.grads": grads_p, "b.grads": grads_b,
            "p.after": torch.stack(after_p), "b.after": torch.stack(after_b)}, opt


def main():
    os.makedirs(OUT, exist_ok=True)
    gen = torch.Generator().manual_seed(20240601)
    steps = 5

    tensors, meta = {}, {"generator": "scripts/golden/make_optim_goldens.py", "torch": torch.__version__, "steps": str(steps)}
    configs = {
        "custom": dict(lr=1e-2, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.1),
        "defaults": dict(),
        "openpi": dict(lr=2.5e-5 * 100, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-10),
    }
    for tag, kw in configs.items():
        t, opt = run_optimizer(lambda ps: torch.optim.AdamW(ps, **kw), steps, gen)
        d = opt.defaults
        meta[tag] = json.dumps({"lr": d["lr"], "beta1": d["betas"][0], "beta2": d["betas"][1], "eps": d["eps"],
                                "weight_decay": d["weight_decay"]})
        st = opt.state[opt.param_groups[0]["params"][0]]
        t["p.exp_avg"], t["p.exp_avg_sq"] = st["exp_avg"], st["exp_avg_sq"]
        for k, v in t.items():
            tensors[tag + "." + k] = v
    save(os.path.join(OUT, "optim_adamw.safetensors"), tensors, meta)

    tensors, meta = {}, {"generator": "scripts/golden/make_optim_goldens.py", "torch": torch.__version__, "steps": str(steps)}
    configs = {
        "plain": dict(lr=0.1),
        "momentum": dict(lr=0.05, momentum=0.9, dampening=0.1, weight_decay=0.01),
        "nesterov": dict(lr=0.05, momentum=0.9, nesterov=True, weight_decay=0.01),
    }
    for tag, kw in configs.items():
        t, opt = run_optimizer(lambda ps: torch.optim.SGD(ps, **kw), steps, gen)
        meta[tag] = json.dumps({k: float(v) if not isinstance(v, bool) else v for k, v in kw.items()})
        for k, v in t.items():
            tensors[tag + "." + k] = v
    # clip_grad_norm_ on the same two-parameter layout.
    p = torch.nn.Parameter(torch.zeros(3, 4))
    b = torch.nn.Parameter(torch.zeros(5))
    p.grad = torch.randn(3, 4, generator=gen) * 3
    b.grad = torch.randn(5, generator=gen) * 3
    tensors["clip.p.grad"], tensors["clip.b.grad"] = p.grad.clone(), b.grad.clone()
    norm = torch.nn.utils.clip_grad_norm_([p, b], max_norm=1.5)
    tensors["clip.norm"] = norm.reshape(())
    tensors["clip.p.clipped"], tensors["clip.b.clipped"] = p.grad.clone(), b.grad.clone()
    save(os.path.join(OUT, "optim_sgd.safetensors"), tensors, meta)

    # Losses: values and gradients of the mean loss w.r.t. the prediction / logits.
    F = torch.nn.functional
    tensors = {}
    logits = (torch.randn(7, 5, generator=gen) * 2).requires_grad_()
    targets = torch.tensor([0, 3, -100, 4, 1, -100, 2])
    class_w = torch.tensor([0.5, 1.0, 2.0, 1.5, 0.25])
    tensors["ce.logits"], tensors["ce.targets"], tensors["ce.class_weights"] = logits.detach().clone(), targets, class_w
    for tag, kw in {"plain": {}, "smooth": dict(label_smoothing=0.1), "weighted": dict(weight=class_w)}.items():
        logits.grad = None
        loss = F.cross_entropy(logits, targets, ignore_index=-100, **kw)
        loss.backward()
        tensors["ce." + tag + ".loss"], tensors["ce." + tag + ".grad"] = loss.detach().reshape(()), logits.grad.clone()

    a = (torch.randn(4, 6, generator=gen) * 1.5).requires_grad_()
    q = (torch.randn(4, 6, generator=gen) * 1.5).requires_grad_()
    kl = F.kl_div(F.log_softmax(q, -1), F.log_softmax(a, -1), log_target=True, reduction="batchmean")
    kl.backward()
    tensors.update({"kl.p_logits": a.detach().clone(), "kl.q_logits": q.detach().clone(), "kl.loss": kl.detach().reshape(()),
                    "kl.grad_p": a.grad.clone(), "kl.grad_q": q.grad.clone()})
    a.grad = None
    lp = F.log_softmax(a, -1)
    ent = -(lp.exp() * lp).sum(-1).mean()
    ent.backward()
    tensors.update({"entropy.loss": ent.detach().reshape(()), "entropy.grad": a.grad.clone()})

    pred = (torch.randn(4, 3, generator=gen)).requires_grad_()
    target = torch.randn(4, 3, generator=gen)
    tensors["reg.pred"], tensors["reg.target"] = pred.detach().clone(), target
    for tag, fn in {"mse": lambda: F.mse_loss(pred, target), "l1": lambda: F.l1_loss(pred, target),
                    "huber": lambda: F.huber_loss(pred, target, delta=0.5),
                    "rmse": lambda: torch.sqrt(F.mse_loss(pred, target))}.items():
        pred.grad = None
        loss = fn()
        loss.backward()
        tensors["reg." + tag + ".loss"], tensors["reg." + tag + ".grad"] = loss.detach().reshape(()), pred.grad.clone()
    save(os.path.join(OUT, "optim_losses.safetensors"), tensors,
         {"generator": "scripts/golden/make_optim_goldens.py", "torch": torch.__version__, "huber_delta": "0.5"})
    print("wrote", OUT)


if __name__ == "__main__":
    main()
