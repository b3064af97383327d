"""Bit-identity harness: fixed-seed CPU runs of every PPO mode and encoder loss, hashed.

Issue 11 asks that refactors leave every result bit-identical on CPU. This script runs,
through the recipes' own command lines (``recipes/ppo_vae.py``, ``recipes/train_encoder.py``),
a fixed-seed 4,096-frame PPO run of each mode (pixel CNN, raw-pixel MLP, frozen encoder,
fine-tuned encoder with and without critic detach) and a fixed-seed ``train_encoder`` run of
each loss family (ae, vae, linearised, vae_a, siamese), at sizes that take a few minutes on
two cores, and hashes

- every logged loss value (each ``*loss*.csv`` the csv logger wrote: its ``step,value`` rows
  parsed and hashed as int64/float64), and
- the final weights of the actor, critic, auxiliary loss (encoder + decoder), and of each
  encoder / decoder file, as a *sorted list of per-tensor hashes* (dtype, shape and bytes),
  so renaming a parameter does not count as a change but any value, dtype or shape does.

``--record FILE`` writes the hashes; ``--check FILE`` reruns and compares, exits 1 and names
each run (and metric / weight group) that differs. One torch thread per run: the summation
order of multi-threaded kernels is not fixed.

The hashes hold for one CPU kind: oneDNN picks other convolution kernels on another
instruction set (``torch.backends.cpu.get_cpu_capability()``: AVX2, AVX512, ...), so the conv
runs' last bits move with the machine (session 9: the recording commit itself gave other
``ppo_cnn`` hashes on an AVX512 machine; the MLP and frozen runs stayed identical). A record
therefore keeps, beside ``runs``, a ``runs_by_cpu`` table: ``--record FILE --cpu-variant``
records the named runs for this CPU's capability only (run it at the record's commit, so the
variant is what *that* code gives here), and ``--check`` compares each run with this CPU's
variant where one exists, else with ``runs``.

Examples::

    python benchmarks/bit_identity.py --record results/bit_identity.json
    python benchmarks/bit_identity.py --check results/bit_identity.json
    python benchmarks/bit_identity.py --check results/bit_identity.json --only ppo_finetune
    python benchmarks/bit_identity.py --record results/bit_identity.json --cpu-variant --only ppo_cnn
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

# Shared by every PPO run: PointMassPush at 36 px (NatureCNN's smallest input), 4 batches of
# 1,024 frames, a small conv VAE on 256 random-policy frames for the encoder modes.
PPO_COMMON = [
    "env=point_mass",
    "env.image_size=36",
    "logger=csv",
    "progress=false",
    "device=cpu",
    "num_threads=1",
    "seed=0",
    "run_name=bitid",
    "ppo.total_frames=4096",
    "ppo.frames_per_batch=1024",
    "ppo.minibatch_size=512",
    "ppo.epochs=2",
    "eval.episodes=1",
    "eval.image_strips=false",
    "frames.size=256",
    "frames.seed=0",
    "vae.family=conv",
    "vae.width=8",
    "vae.latent_dim=4",
    "vae.epochs=1",
    "vae.batch_size=64",
    "vae.log_every=1",
]
PPO_RUNS = {
    "ppo_cnn": ["encoder=none"],
    "ppo_mlp": ["encoder=none", "encoder.pixel_policy=mlp", "encoder.scale_pixels=false"],
    "ppo_frozen": ["encoder=frozen"],
    "ppo_finetune": ["encoder=finetune"],
    "ppo_finetune_detach": ["encoder=finetune", "encoder.critic_detach=true"],
}
ENCODER_COMMON = [
    "logger=csv",
    "device=cpu",
    "num_threads=1",
    "seed=0",
    "run_name=bitid",
    "train.epochs=2",
    "train.batch_size=16",
    "train.log_every=1",
    "train.progress=false",
    "eval.samples=32",
    "model.encoder.latent_dim=4",
    "model.encoder.width=8",
]
ENCODER_RUNS = {
    "encoder_ae": [
        "model=ae",
        "data=point_mass_frames",
        "data.size=64",
        "data.image_size=16",
        "data.episode_steps=16",
    ],
    "encoder_vae": ["model=vae", "data=box_stacking", "data.size=32", "data.image_size=32"],
    "encoder_linearised": [
        "model=linearised",
        "data=point_mass_trajectories",
        "data.size=4",
        "data.image_size=16",
        "data.steps_per_epoch=3",
    ],
    "encoder_vae_a": [
        "model=vae_a",
        "data=box_stacking",
        "data.size=32",
        "data.image_size=32",
        "model.margin=2.0",
        "model.gamma=10.0",
    ],
    "encoder_siamese": ["model=siamese", "data=box_stacking", "data.size=32", "data.image_size=32"],
}
RUNS = [*PPO_RUNS, *ENCODER_RUNS]


def command(name: str, work: Path) -> list[str]:
    """The recipe command line of run ``name``, writing under ``work``."""
    run_dir = work / name
    if name in PPO_RUNS:
        return [
            sys.executable,
            str(ROOT / "recipes" / "ppo_vae.py"),
            *PPO_COMMON,
            *PPO_RUNS[name],
            f"frames.path={work / 'data' / name / 'frames'}",
            f"hydra.run.dir={run_dir}",
        ]
    data = next(o.split("=", 1)[1] for o in ENCODER_RUNS[name] if o.startswith("data="))
    return [
        sys.executable,
        str(ROOT / "recipes" / "train_encoder.py"),
        *ENCODER_COMMON,
        *ENCODER_RUNS[name],
        f"data.path={work / 'data' / name / data}",
        f"hydra.run.dir={run_dir}",
    ]


# ------------------------------------------------------------------------------ hashing
def tensor_hash(t) -> str:
    """sha256 of a tensor's dtype, shape and bytes (contiguous, on CPU)."""
    import torch

    t = t.detach().cpu().contiguous()
    h = hashlib.sha256(f"{t.dtype}|{tuple(t.shape)}|".encode())
    if t.numel():
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def state_hashes(state: Any) -> list[str]:
    """Sorted per-tensor hashes of a state dict (non-tensor entries, e.g. extra state, skipped)."""
    import torch

    if not isinstance(state, dict):
        return []
    return sorted(tensor_hash(v) for v in state.values() if isinstance(v, torch.Tensor))


def weight_groups(run_dir: Path) -> dict[str, list[str]]:
    """The final weights a run wrote, by group, each a sorted list of per-tensor hashes."""
    from trl_staterep.modules.checkpoint import read_checkpoint
    from trl_staterep.rl.ppo import load_ppo_checkpoint

    groups: dict[str, list[str]] = {}
    ppo = run_dir / "checkpoints" / "ppo_last.pt"
    if ppo.is_file():
        state = load_ppo_checkpoint(ppo)
        for key in ("actor", "critic", "aux"):
            if state.get(key) is not None:
                groups[key] = state_hashes(state[key])
    for name in ("encoder.pt", "encoder/encoder.pt", "encoder/encoder_finetuned.pt"):
        path = run_dir / name
        if path.is_file():
            payload = read_checkpoint(path)
            stem = name.removesuffix(".pt").replace("/", "_")
            groups[f"{stem}:encoder"] = state_hashes(payload["state_dict"])
            if payload.get("decoder"):
                groups[f"{stem}:decoder"] = state_hashes(payload["decoder"]["state_dict"])
    return groups


def loss_hashes(run_dir: Path) -> dict[str, str]:
    """``{csv path under csv/: hash}`` for every loss metric (rows parsed, hashed exactly)."""
    out = {}
    for path in sorted((run_dir / "csv").rglob("*.csv")):
        if "loss" not in path.name:
            continue
        h = hashlib.sha256()
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            step, value = line.split(",")
            h.update(struct.pack("<qd", int(step), float(value)))
        out[str(path.relative_to(run_dir / "csv"))] = h.hexdigest()[:16]
    return out


def digest(items) -> str:
    return hashlib.sha256(json.dumps(items, sort_keys=True).encode()).hexdigest()[:16]


def run_one(name: str, work: Path) -> dict[str, Any]:
    cmd = command(name, work)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["WANDB_MODE"] = "disabled"
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=work, env=env)
    if out.returncode != 0:
        raise RuntimeError(
            f"bit_identity: run {name} failed (exit {out.returncode}):\n{' '.join(cmd)}\n"
            f"{out.stderr[-4000:]}"
        )
    run_dir = work / name
    losses = loss_hashes(run_dir)
    weights = weight_groups(run_dir)
    if not losses or not weights:
        raise RuntimeError(f"bit_identity: run {name} wrote no loss csv or no weights in {run_dir}")
    return {
        "overrides": cmd[2:-2],  # without the two paths under the work dir
        "losses": losses,
        "loss_hash": digest(sorted(losses.values())),
        "weights": weights,
        "weights_hash": digest(sorted(weights.values())),
        "seconds": round(time.perf_counter() - t0, 1),
    }


def cpu_capability() -> str:
    """The instruction set torch's CPU kernels use here (``AVX512``, ``AVX2``, ``DEFAULT``...)."""
    import torch

    return str(torch.backends.cpu.get_cpu_capability())


def expected_run(record: dict, name: str, cpu: str) -> tuple[dict, str]:
    """The recorded run to compare ``name`` with on a CPU of capability ``cpu``, and which.

    Example:
        >>> rec = {"runs": {"a": 1, "b": 2}, "runs_by_cpu": {"AVX512": {"a": 3}}}
        >>> expected_run(rec, "a", "AVX512"), expected_run(rec, "b", "AVX512")
        ((3, 'runs_by_cpu.AVX512'), (2, 'runs'))
        >>> expected_run(rec, "a", "AVX2")
        (1, 'runs')
    """
    variant = record.get("runs_by_cpu", {}).get(cpu, {})
    if name in variant:
        return variant[name], f"runs_by_cpu.{cpu}"
    return record["runs"][name], "runs"


def compare(want: dict, got: dict) -> list[str]:
    """Human-readable differences between a recorded run and a rerun (empty: identical)."""
    diffs = []
    if want["loss_hash"] != got["loss_hash"]:
        keys = sorted(set(want["losses"]) | set(got["losses"]))
        bad = [k for k in keys if want["losses"].get(k) != got["losses"].get(k)]
        diffs.append(f"losses differ: {', '.join(bad) or 'same values under other names'}")
    if want["weights_hash"] != got["weights_hash"]:
        keys = sorted(set(want["weights"]) | set(got["weights"]))
        bad = [k for k in keys if want["weights"].get(k) != got["weights"].get(k)]
        diffs.append(f"weights differ: {', '.join(bad) or 'same tensors in other groups'}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", type=Path, help="write the hashes to this JSON file")
    mode.add_argument("--check", type=Path, help="rerun and compare with this JSON file")
    parser.add_argument("--only", nargs="+", choices=RUNS, help="run only these (default: all)")
    parser.add_argument("--workdir", type=Path, help="keep the runs here (default: a temp dir)")
    parser.add_argument(
        "--cpu-variant",
        action="store_true",
        help="with --record: store the runs under runs_by_cpu[this CPU's capability] of an "
        "existing record instead of replacing its runs (module docstring)",
    )
    args = parser.parse_args(argv)
    if args.cpu_variant and (args.record is None or not args.record.is_file()):
        parser.error("--cpu-variant goes with --record of an existing record file")
    cpu = cpu_capability()

    names = args.only or RUNS
    recorded = None
    if args.check is not None:
        if not args.check.is_file():
            parser.error(f"--check: no file {str(args.check)!r}; make one with --record")
        recorded = json.loads(args.check.read_text())
        missing = [n for n in names if n not in recorded["runs"]]
        if missing:
            parser.error(f"--check: {args.check} holds no record of {missing}")
    with tempfile.TemporaryDirectory(prefix="bit_identity_") as tmp:
        work = args.workdir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        results, failed = {}, []
        for name in names:
            res = run_one(name, work)
            results[name] = res
            if recorded is None:
                print(
                    f"{name:22s} losses {res['loss_hash']}  weights {res['weights_hash']}  "
                    f"({res['seconds']:.0f} s)",
                    flush=True,
                )
                continue
            want, which = expected_run(recorded, name, cpu)
            diffs = compare(want, res)
            status = "identical" if not diffs else "DIFFERS: " + "; ".join(diffs)
            status += f" [{which}]"
            print(f"{name:22s} {status}  ({res['seconds']:.0f} s)", flush=True)
            if diffs:
                failed.append(name)
    if recorded is not None:
        if failed:
            print(f"bit_identity: {len(failed)} of {len(names)} runs differ: {', '.join(failed)}")
            if cpu not in recorded.get("runs_by_cpu", {}):
                print(
                    f"bit_identity: the record has no variant for this CPU ({cpu}); if the "
                    "record's own commit differs here too, the difference is the machine's "
                    "kernels: record them at that commit with --record FILE --cpu-variant"
                )
            return 1
        print(f"bit_identity: all {len(names)} runs bit-identical to {args.check}")
        return 0
    from trl_staterep.loggers import code_version

    if args.cpu_variant:
        payload = json.loads(args.record.read_text())
        variants = payload.setdefault("runs_by_cpu", {})
        variants[cpu] = {**variants.get(cpu, {}), **results}
        meta = payload["meta"].setdefault("cpu_variants", {}).setdefault(cpu, {})
        meta.setdefault("code_by_run", {}).update({n: code_version(ROOT) for n in results})
        args.record.write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n")
        print(f"bit_identity: recorded {len(results)} runs for CPU {cpu} in {args.record}")
        return 0
    if args.only and args.record.is_file():  # refresh some runs, keep the others
        old = json.loads(args.record.read_text())
        results = {**old["runs"], **results}
    payload = {"meta": {"code": code_version(ROOT), "cpu": cpu}, "runs": results}
    if args.only and args.record.is_file() and "runs_by_cpu" in old:
        payload["runs_by_cpu"] = old["runs_by_cpu"]
    args.record.parent.mkdir(parents=True, exist_ok=True)
    args.record.write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n")
    print(f"bit_identity: recorded {len(results)} runs in {args.record}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
