"""In-process A/B of ``train_step`` on the 8-D MLP VAE: this tree's ``VAELoss`` against an
older tree's, and both against the bare PyTorch loop of ``bench_train_step.py``.

On a shared machine two processes run under different loads, so a before/after pair of
``bench_train_step.py`` runs differs by more than a few-percent change (session 10: the
same two trees gave 0.85 -> 0.92 in one A/B and 0.92 -> 0.91 in the next). Here the three
loops run in one process, in alternating order, round after round:

- ``bare``: the bare step (trunk -> Gaussian head -> sample -> decoder -> Gaussian NLL + KL,
  ``torch.optim.Adam`` as it comes);
- ``new``: ``train_step`` on this tree's ``VAELoss`` (``make_optimizer``'s Adam);
- ``old``: the same on the ``VAELoss`` of ``--base-tree`` (its ``objectives/common.py`` and
  ``objectives/vae.py`` loaded as separate modules, and its ``StateEncoder._encode_checked``
  swapped in for its rounds), the same encoder, decoder, batch and optimiser.

It first checks that old and new give the same loss outputs and gradients, bit for bit.
Prints the median us/step of each and the median over rounds of bare/old, bare/new and
old/new (> 1: new is faster).

Run: ``python benchmarks/bench_vae_loss_ab.py --base-tree /tmp/base --steps 200 --rounds 21``
(``/tmp/base``: ``git archive <commit> | tar -x -C /tmp/base``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import sys
import time
import types

import torch
from tensordict import TensorDict

from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.modules.encoder import StateEncoder
from trl_staterep.objectives import VAELoss
from trl_staterep.training import train_step
from trl_staterep.training.encoder import make_optimizer


def _load(name: str, path: str, subs: list[tuple[str, str]]) -> types.ModuleType:
    src = open(path).read()
    for a, b in subs:
        src = src.replace(a, b)
    mod = types.ModuleType(name)
    mod.__file__ = path
    sys.modules[name] = mod
    exec(compile(src, path, "exec"), mod.__dict__)
    return mod


def _old_loss_class(base: str):
    """The base tree's VAELoss (and its ``_encode_checked``), importable beside this tree's."""
    _load("_old_common", f"{base}/trl_staterep/objectives/common.py", [])
    old_vae = _load(
        "_old_vae",
        f"{base}/trl_staterep/objectives/vae.py",
        [
            ("trl_staterep.objectives.common", "_old_common"),
            ("register_loss_family(", "(lambda *a, **k: None)("),  # no second "vae" family
        ],
    )
    src = open(f"{base}/trl_staterep/modules/encoder.py").read()
    m = re.search(r"    def _encode_checked\(self.*?\n(?=    def )", src, re.S)
    ns: dict = {}
    exec(
        "from trl_staterep.modules.encoder import *\n"
        "from trl_staterep.modules.encoder import flatten_batch\nclass _T:\n" + m.group(0),
        ns,
    )
    return old_vae.VAELoss, ns["_T"]._encode_checked


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base-tree", required=True)
    p.add_argument("--steps", type=int, default=200, help="steps per loop per round")
    p.add_argument("--rounds", type=int, default=21)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    OldVAELoss, old_encode_checked = _old_loss_class(os.path.abspath(args.base_tree))
    new_encode_checked = StateEncoder._encode_checked

    cfg = {"family": "mlp", "latent_dim": 32, "input_dim": 8}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    x = torch.randn(args.batch_size, 8)
    batch = TensorDict({"pixels": x}, [args.batch_size])
    losses = {"new": VAELoss(enc, dec, beta=1.0), "old": OldVAELoss(enc, dec, beta=1.0)}
    params = [*enc.parameters(), *dec.parameters()]
    opt_bare = torch.optim.Adam(params, lr=1e-4)
    opt_fw = make_optimizer({"name": "adam", "lr": 1e-4}, params)

    outs = {}
    for kind, loss in losses.items():
        StateEncoder._encode_checked = old_encode_checked if kind == "old" else new_encode_checked
        torch.manual_seed(1)
        o = loss(batch)
        outs[kind] = (o, torch.autograd.grad(o["loss_reconstruction"] + o["loss_kl"], params))
    StateEncoder._encode_checked = new_encode_checked
    (a, ga), (b, gb) = outs["new"], outs["old"]
    same = (
        sorted(a.keys()) == sorted(b.keys())
        and all(torch.equal(a[k], b[k]) for k in a.keys())
        and all(torch.equal(g, h) for g, h in zip(ga, gb, strict=True))
    )
    print("old and new: outputs and gradients bit-identical:", same)

    var = 0.05

    def bare_step() -> None:
        loc, scale = enc.head(enc.trunk(x))
        z = loc + scale * torch.randn_like(loc)
        out = dec.net(z)
        rec = 0.5 * ((x - out) ** 2 / var + math.log(2 * math.pi * var)).sum(-1)
        v = scale**2
        kl = 0.5 * (loc**2 + v - 1.0 - torch.log(v)).sum(-1)
        total = rec.mean() + kl.mean()
        opt_bare.zero_grad(set_to_none=True)
        total.backward()
        opt_bare.step()

    def run(kind: str) -> float:
        if kind == "old":
            StateEncoder._encode_checked = old_encode_checked
        t = time.perf_counter()
        if kind == "bare":
            for _ in range(args.steps):
                bare_step()
        else:
            loss = losses[kind]
            for i in range(args.steps):
                train_step(loss, batch, opt_fw, step=i + 1)
                loss.step()
        dt = time.perf_counter() - t
        StateEncoder._encode_checked = new_encode_checked
        return dt

    kinds = ["bare", "old", "new"]
    for k in kinds:  # warm-up
        run(k)
    times: dict[str, list[float]] = {k: [] for k in kinds}
    loads = []
    for r in range(args.rounds):
        for k in kinds if r % 2 == 0 else kinds[::-1]:
            times[k].append(run(k))
        loads.append(os.getloadavg()[0])
    ratio = {
        "bare/old": [b_ / o for b_, o in zip(times["bare"], times["old"], strict=True)],
        "bare/new": [b_ / n for b_, n in zip(times["bare"], times["new"], strict=True)],
        "old/new": [o / n for o, n in zip(times["old"], times["new"], strict=True)],
    }
    res = {
        "steps": args.steps,
        "rounds": args.rounds,
        "base_tree": args.base_tree,
        "bit_identical": same,
        "us_per_step": {k: [t / args.steps * 1e6 for t in v] for k, v in times.items()},
        "ratio_per_round": ratio,
        "ratio_median": {k: statistics.median(v) for k, v in ratio.items()},
        "load1_per_round": loads,
    }
    for k in kinds:
        print(f"  {k:5s} median {statistics.median(res['us_per_step'][k]):8.1f} us/step")
    print(
        "  median round: "
        + ", ".join(f"{k} {v:.3f}" for k, v in res["ratio_median"].items())
        + f"  (load {min(loads):.1f}-{max(loads):.1f})"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
