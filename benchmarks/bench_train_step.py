"""Training-step throughput: the framework's loop against a bare PyTorch loop.

Same model (the project's conv VAE encoder/decoder on images, or ``--family mlp`` on 8-D
state vectors, where a step is so cheap that per-step overhead shows), same batch, same
optimiser settings, run one after the other in one process, interleaved ``--repeats`` times
(best of each kept):

- ``bare``: a hand-written step: trunk -> Gaussian head -> reparameterised sample -> decoder
  -> BCE(sum) (images) or fixed-variance Gaussian NLL(sum) (vectors) + KL(sum), batch mean,
  ``zero_grad`` / ``backward`` / ``Adam.step`` with ``torch.optim.Adam(params, lr)`` as it
  comes (on CPU: torch's per-tensor loop);
- ``bare_foreach``: the same with ``Adam(..., foreach=True)`` (the multi-tensor kernels: the
  same numbers, what the framework's ``make_optimizer`` built before session 11);
- ``train_step``: :func:`trl_staterep.training.train_step` on ``VAELoss`` (the loss's input
  checks, the NaN check, summing the ``loss_*`` terms), with the optimiser ``train_encoder``
  builds by default (:func:`~trl_staterep.training.make_optimizer`: Adam run flat by
  :class:`~trl_staterep.training.flat.FlatOptimizer`, the same numbers again;
  ``--bare-optimizer``: the bare loop's ``torch.optim.Adam`` instead);
- ``train_encoder``: the whole loop of :func:`trl_staterep.training.train_encoder` (also the
  loss schedule step, running means of every term, csv logging every ``--log-every`` steps),
  timed from its first batch to its last, so the end-of-run checkpoint is not counted.

Prints samples/s of each and the ratios framework / bare and framework / bare_foreach
(issue 16's target: >= 0.95 against ``bare`` on the 8-D MLP VAE).

Run: ``python benchmarks/bench_train_step.py [--image-size 64 --batch-size 64 --steps 20]``
and ``python benchmarks/bench_train_step.py --family mlp --steps 2000``
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from trl_staterep.loggers import RunLogger
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives import VAELoss
from trl_staterep.training import train_encoder, train_step
from trl_staterep.training.encoder import make_optimizer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--family", choices=["conv", "mlp"], default="conv")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--input-dim", type=int, default=8, help="vector length (mlp)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--latent-dim", type=int, default=32)
    parser.add_argument("--width", type=int, default=None, help="default: the family's")
    parser.add_argument("--steps", type=int, default=20, help="steps per timed run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--log-every", type=int, default=10)
    parser.add_argument(
        "--no-validate-inputs", action="store_true", help="VAELoss(validate_inputs=False)"
    )
    parser.add_argument(
        "--bare-optimizer",
        action="store_true",
        help="the framework loops use the bare loop's torch.optim.Adam, not make_optimizer's",
    )
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    dev = torch.device(args.device)
    image = args.family == "conv"
    cfg = {"family": args.family, "latent_dim": args.latent_dim, "width": args.width}
    cfg = {k: v for k, v in cfg.items() if v is not None}
    if image:
        cfg["image_size"] = args.image_size
        x = torch.rand(args.batch_size, 3, args.image_size, args.image_size, device=dev)
    else:
        cfg["input_dim"] = args.input_dim
        x = torch.randn(args.batch_size, args.input_dim, device=dev)
    enc, dec = build_encoder(cfg).to(dev), build_decoder(cfg).to(dev)
    batch = TensorDict({"pixels": x}, [args.batch_size], device=dev)
    variance = 0.05
    params = list(enc.parameters()) + list(dec.parameters())
    loss = VAELoss(enc, dec, beta=1.0, validate_inputs=not args.no_validate_inputs)
    opt_bare = torch.optim.Adam(params, lr=1e-4)
    opt_bare_foreach = torch.optim.Adam(params, lr=1e-4, foreach=True)
    opt_fw = (
        torch.optim.Adam(params, lr=1e-4)
        if args.bare_optimizer
        else make_optimizer({"name": "adam", "lr": 1e-4}, params)
    )

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    def bare_step(opt: torch.optim.Optimizer) -> None:
        h = enc.trunk(x)
        loc, scale = enc.head(h)
        z = loc + scale * torch.randn_like(loc)
        out = dec.net(z)
        if image:
            rec = F.binary_cross_entropy_with_logits(out, x, reduction="none").sum((1, 2, 3))
        else:
            rec = 0.5 * ((x - out) ** 2 / variance + math.log(2 * math.pi * variance)).sum(-1)
        var = scale**2
        kl = 0.5 * (loc**2 + var - 1.0 - torch.log(var)).sum(-1)
        total = rec.mean() + kl.mean()
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    def run_bare(opt: torch.optim.Optimizer = opt_bare) -> float:
        sync()
        t = time.perf_counter()
        for _ in range(args.steps):
            bare_step(opt)
        sync()
        return time.perf_counter() - t

    def run_train_step() -> float:
        sync()
        t = time.perf_counter()
        for i in range(args.steps):
            train_step(loss, batch, opt_fw, step=i + 1)
            loss.step()
        sync()
        return time.perf_counter() - t

    def run_train_encoder() -> float:
        stamps: dict[str, float] = {}

        def batches(epoch: int):
            sync()
            stamps["start"] = time.perf_counter()
            for _ in range(args.steps):
                yield batch
            sync()  # the generator resumes here after the last step's update
            stamps["end"] = time.perf_counter()

        with tempfile.TemporaryDirectory() as d:
            logger = RunLogger(d, "bench", backends=("csv",))
            train_encoder(
                loss,
                batches,
                run_dir=d,
                epochs=1,
                optimizer=opt_fw,
                logger=logger,
                log_every=args.log_every,
                visuals=False,
                progress=False,
            )
        return stamps["end"] - stamps["start"]

    runs = {
        "bare": run_bare,
        "bare_foreach": lambda: run_bare(opt_bare_foreach),
        "train_step": run_train_step,
        "train_encoder": run_train_encoder,
    }
    for fn in runs.values():  # warm-up (allocator, first-call costs)
        fn()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):
        for name, fn in runs.items():
            times[name].append(fn())
    ips = {k: args.steps * args.batch_size / min(v) for k, v in times.items()}
    # Per round: loops of one round ran seconds apart, under the same load.
    per_round = {
        f"{fw}/{ref}": [r / f for f, r in zip(times[fw], times[ref], strict=True)]
        for fw in ("train_step", "train_encoder")
        for ref in ("bare", "bare_foreach")
    }
    result = {
        "family": args.family,
        "device": str(dev),
        "threads": args.threads,
        "image_size": args.image_size,
        "batch_size": args.batch_size,
        "steps": args.steps,
        "validate_inputs": not args.no_validate_inputs,
        "framework_optimizer": "torch.optim.Adam" if args.bare_optimizer else "make_optimizer",
        "samples_per_s": ips,
        "seconds_per_round": times,
        "ratio_per_round": per_round,
        "ratio_median_round": {k: statistics.median(v) for k, v in per_round.items()},
        "ratio_train_step": ips["train_step"] / ips["bare"],
        "ratio_train_encoder": ips["train_encoder"] / ips["bare"],
    }
    what = f"conv VAE {args.image_size}px" if image else f"mlp VAE on {args.input_dim}-D vectors"
    print(
        f"{what}, batch {args.batch_size}, {args.threads} thread(s), {dev}, "
        f"validate_inputs={not args.no_validate_inputs}\n"
        f"  bare PyTorch loop : {ips['bare']:10.1f} samples/s\n"
        f"  bare, foreach Adam: {ips['bare_foreach']:10.1f} samples/s\n"
        f"  train_step        : {ips['train_step']:10.1f} samples/s  ratio {result['ratio_train_step']:.3f}\n"
        f"  train_encoder     : {ips['train_encoder']:10.1f} samples/s  ratio {result['ratio_train_encoder']:.3f}"
    )
    for k, v in result["ratio_median_round"].items():
        print(
            f"  median round {k:26s} {v:.3f}  (rounds {', '.join(f'{r:.3f}' for r in per_round[k])})"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
