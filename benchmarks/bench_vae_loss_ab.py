"""In-process A/B of encoder training on the 8-D MLP VAE: a base tree's ``train_step`` and
``train_encoder`` against this tree's, and all of them against the bare PyTorch loop.

On a shared machine two processes run under different loads, so a before/after pair of
``bench_train_step.py`` runs differs by more than a few-percent change (session 10: the
same two trees gave 0.85 -> 0.92 in one A/B and 0.92 -> 0.91 in the next). Here every loop
runs in one process, in a new shuffled order each round:

- ``bare``: the bare step of ``bench_train_step.py`` (trunk -> Gaussian head -> sample ->
  decoder -> Gaussian NLL + KL, ``torch.optim.Adam`` as it comes: torch's per-tensor loop);
- ``bare_foreach``: the same with ``Adam(foreach=True)`` (what the framework used before
  ``FlatOptimizer``; the same numbers);
- ``ts_old`` / ``ts_new``: ``train_step`` + ``loss.step()`` of the base tree / this tree
  (``VAELoss``, ``make_optimizer``'s default Adam);
- ``te_old`` / ``te_new``: the whole ``train_encoder`` loop (csv logging every
  ``--log-every`` steps), timed from its first batch to its last.

The base tree (``git archive <commit> | tar -x -C DIR``) is imported beside this one: its
``trl_staterep`` package is copied to a temporary folder as ``trl_staterep_base`` with its
imports renamed, so both trees' modules (losses, loop, optimiser) are live in one process.
Each tree trains its own copy of the same initial model. Before timing, the script checks
that both trees give bit-identical outputs, gradients and weights for one ``train_step``,
and the same history and weights for a 14-step ``train_encoder`` run.

Each loop is timed by the wall clock and by the thread's CPU time (``time.thread_time``),
which a busy machine inflates less. Prints per loop the median us/step, and the per-round
ratios bare/loop and old/new with their medians (> 1: new is faster).

Run: ``python benchmarks/bench_vae_loss_ab.py --base-tree /tmp/base --steps 100 --rounds 21``
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import random
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

LOOPS = ("bare", "bare_foreach", "ts_old", "ts_new", "te_old", "te_new")


def _base_package(base_tree: str, into: str) -> str:
    """Copies ``base_tree/trl_staterep`` to ``into/trl_staterep_base``, imports renamed."""
    src = Path(base_tree) / "trl_staterep"
    if not src.is_dir():
        raise FileNotFoundError(f"--base-tree {base_tree!r} holds no trl_staterep/ package.")
    dst = Path(into) / "trl_staterep_base"
    shutil.copytree(src, dst)
    word = re.compile(r"\btrl_staterep\b")
    for path in dst.rglob("*.py"):
        path.write_text(word.sub("trl_staterep_base", path.read_text()))
    return "trl_staterep_base"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base-tree", required=True)
    p.add_argument("--steps", type=int, default=100, help="steps per loop per round")
    p.add_argument("--rounds", type=int, default=21)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--loops", default=",".join(LOOPS), help=f"a subset of {','.join(LOOPS)}")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    loops = args.loops.split(",")
    unknown = sorted(set(loops) - set(LOOPS))
    if unknown or "bare" not in loops:
        raise SystemExit(f"--loops: {unknown} not in {list(LOOPS)} (bare is needed)")
    torch.set_num_threads(1)
    tmp = tempfile.mkdtemp(prefix="vae_ab_")
    sys.path.insert(0, tmp)
    trees = {"new": "trl_staterep", "old": _base_package(os.path.abspath(args.base_tree), tmp)}
    mods = {
        k: {n: importlib.import_module(f"{pkg}.{n}") for n in ("modules", "objectives", "training")}
        | {"loggers": importlib.import_module(f"{pkg}.loggers")}
        for k, pkg in trees.items()
    }

    cfg = {"family": "mlp", "latent_dim": 32, "input_dim": 8}
    torch.manual_seed(0)
    x = torch.randn(args.batch_size, 8)
    batch = TensorDict({"pixels": x}, [args.batch_size])
    s = {}
    for k in trees:
        torch.manual_seed(0)
        enc = mods[k]["modules"].build_encoder(cfg)
        dec = mods[k]["modules"].build_decoder(cfg)
        params = [*enc.parameters(), *dec.parameters()]
        opt = mods[k]["training"].make_optimizer({"name": "adam", "lr": 1e-4}, params)
        loss = mods[k]["objectives"].VAELoss(enc, dec, beta=1.0)
        s[k] = {"enc": enc, "dec": dec, "params": params, "opt": opt, "loss": loss}

    def weights(k):
        return [q.detach().clone() for q in s[k]["params"]]

    got = {}
    for k in trees:
        torch.manual_seed(1)
        out, _ = mods[k]["training"].train_step(s[k]["loss"], batch, s[k]["opt"], step=1)
        grads = [q.grad.clone() for q in s[k]["params"]]
        got[k] = ({n: out.get(n) for n in out.keys()}, grads, weights(k))
    (oa, ga, wa), (ob, gb, wb) = got["new"], got["old"]
    same_step = (
        sorted(oa) == sorted(ob)
        and all(torch.equal(oa[n], ob[n]) for n in oa)
        and all(torch.equal(a, b) for a, b in zip(ga + wa, gb + wb, strict=True))
    )
    hist = {}
    for k in trees:
        torch.manual_seed(2)
        with tempfile.TemporaryDirectory() as d:
            logger = mods[k]["loggers"].RunLogger(d, "ab", backends=("csv",))
            r = mods[k]["training"].train_encoder(
                s[k]["loss"], [batch] * 7, run_dir=d, epochs=2, optimizer=s[k]["opt"],
                logger=logger, log_every=3, visuals=False, progress=False,
            )  # fmt: skip
        hist[k] = (
            [{n: v for n, v in row.items() if n != "time_s"} for row in r.history],
            weights(k),
        )
    same_loop = hist["new"][0] == hist["old"][0] and all(
        torch.equal(a, b) for a, b in zip(hist["new"][1], hist["old"][1], strict=True)
    )
    print(f"old and new: one train_step bit-identical (outputs, gradients, weights): {same_step}")
    print(f"old and new: 14-step train_encoder identical (history, weights): {same_loop}")

    var = 0.05
    enc, dec = s["new"]["enc"], s["new"]["dec"]
    bare_opts = {
        "bare": torch.optim.Adam(s["new"]["params"], lr=1e-4),
        "bare_foreach": torch.optim.Adam(s["new"]["params"], lr=1e-4, foreach=True),
    }

    def make_bare(opt):
        def run():
            for _ in range(args.steps):
                loc, scale = enc.head(enc.trunk(x))
                z = loc + scale * torch.randn_like(loc)
                out = dec.net(z)
                rec = 0.5 * ((x - out) ** 2 / var + math.log(2 * math.pi * var)).sum(-1)
                v = scale**2
                kl = 0.5 * (loc**2 + v - 1.0 - torch.log(v)).sum(-1)
                total = rec.mean() + kl.mean()
                opt.zero_grad(set_to_none=True)
                total.backward()
                opt.step()

        return run

    def make_ts(k):
        loss, opt, step_fn = s[k]["loss"], s[k]["opt"], mods[k]["training"].train_step

        def run():
            for i in range(args.steps):
                step_fn(loss, batch, opt, step=i + 1)
                loss.step()

        return run

    def make_te(k):
        loss, opt = s[k]["loss"], s[k]["opt"]
        train_encoder, run_logger = mods[k]["training"].train_encoder, mods[k]["loggers"].RunLogger

        def run():
            stamp = {}

            def batches(epoch):
                stamp["wall"], stamp["cpu"] = time.perf_counter(), time.thread_time()
                for _ in range(args.steps):
                    yield batch
                stamp["wall"] = time.perf_counter() - stamp["wall"]
                stamp["cpu"] = time.thread_time() - stamp["cpu"]

            with tempfile.TemporaryDirectory() as d:
                train_encoder(
                    loss, batches, run_dir=d, epochs=1, optimizer=opt,
                    logger=run_logger(d, "b", backends=("csv",)), log_every=args.log_every,
                    visuals=False, progress=False,
                )  # fmt: skip
            return stamp["wall"], stamp["cpu"]

        return run

    def timed(fn):
        def run():
            wall, cpu = time.perf_counter(), time.thread_time()
            got = fn()
            return (
                got if got is not None else (time.perf_counter() - wall, time.thread_time() - cpu)
            )

        return run

    makers = {
        "bare": lambda: make_bare(bare_opts["bare"]),
        "bare_foreach": lambda: make_bare(bare_opts["bare_foreach"]),
        "ts_old": lambda: make_ts("old"),
        "ts_new": lambda: make_ts("new"),
        "te_old": lambda: make_te("old"),
        "te_new": lambda: make_te("new"),
    }
    runs = {k: timed(makers[k]()) for k in loops}
    for fn in runs.values():  # warm-up (allocator, first-call costs)
        fn()
    wall = {k: [] for k in runs}
    cpu = {k: [] for k in runs}
    loads = []
    rng = random.Random(0)
    for _ in range(args.rounds):
        order = list(runs)
        rng.shuffle(order)
        for k in order:
            w, c = runs[k]()
            wall[k].append(w / args.steps * 1e6)
            cpu[k].append(c / args.steps * 1e6)
        loads.append(os.getloadavg()[0])
    ratios = {}
    for clock, t in (("wall", wall), ("cpu", cpu)):
        for k in runs:
            if k != "bare":
                ratios[f"bare/{k} {clock}"] = [b / f for b, f in zip(t["bare"], t[k], strict=True)]
        for a, b in (("ts_old", "ts_new"), ("te_old", "te_new")):
            if a in runs and b in runs:
                ratios[f"{a}/{b} {clock}"] = [o / n for o, n in zip(t[a], t[b], strict=True)]
    res = {
        "base_tree": args.base_tree,
        "steps": args.steps,
        "rounds": args.rounds,
        "log_every": args.log_every,
        "bit_identical_train_step": same_step,
        "identical_train_encoder": same_loop,
        "wall_us_per_step": wall,
        "cpu_us_per_step": cpu,
        "ratio_per_round": ratios,
        "ratio_median": {k: statistics.median(v) for k, v in ratios.items()},
        "load1_per_round": loads,
    }
    for k in runs:
        print(
            f"  {k:12s} median wall {statistics.median(wall[k]):8.1f} us/step, "
            f"cpu {statistics.median(cpu[k]):8.1f} us/step"
        )
    for k, v in ratios.items():
        print(
            f"  {k:24s} median {statistics.median(v):.3f}  rounds {' '.join(f'{r:.3f}' for r in v)}"
        )
    print(f"  load {min(loads):.2f}-{max(loads):.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
