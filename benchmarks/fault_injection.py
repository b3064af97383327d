"""Fault injection: SIGKILL the recipes at random points, resume them, compare with a clean run.

Issue 12 asks for a script that kills ``recipes/ppo_vae.py`` and ``recipes/train_encoder.py``
at random points N times and reports the resumes completed, the frames lost or duplicated, and
whether the result is bit-identical. For each run below (tiny fixed-seed CPU configs, like
``benchmarks/bit_identity.py``'s) it

1. runs the command once uninterrupted (the *reference*), noting when each stage starts and
   ends by watching the run's files (frame dataset complete, ``encoder.pt`` written, ...);
2. runs it again in a fresh folder, SIGKILLs its process group, and starts the same command
   with ``resume=true``, again and again; kill ``k`` targets stage ``k mod stages`` (the next
   stage not yet done, if that one is), at a delay after the stage starts drawn uniformly
   over the reference's duration of that stage from a ``random.Random`` seeded by ``--seed``
   and the run name, so kills land in every stage. A launch that finishes before its kill
   ends a *round*, and a fresh round continues until ``--kills N`` kills are delivered; the
   last resume runs to the end;
3. compares each round's finished run with the reference: the frame dataset row by row (each
   row hashed over all its fields; a multiset comparison counts reference rows *lost*, rows
   *duplicated* beyond the reference's count, and *foreign* rows the reference never had;
   for ``frames.policy=ppo`` also whether the rows each kill's PPO checkpoint counted are
   still in place), every metric csv's steps (none logged twice), and the logged losses and
   final weights with :mod:`bit_identity`'s hashes (every loss csv parsed and hashed; the
   weights as sorted per-tensor hashes). Exits 1 if any of these differ.

Runs: ``ppo_vae_frozen`` (frames.policy=random, then the VAE, then frozen-latent PPO),
``ppo_vae_ppo_frames`` (frames.policy=ppo stop_after=frames: the pixel PPO whose frames the
``FrameSink`` keeps), ``encoder_vae`` and ``encoder_vae_a`` (train_encoder on BoxStacking
pairs: data generation, then training).

Examples::

    python benchmarks/fault_injection.py --kills 5 --out results/fault_injection.json
    python benchmarks/fault_injection.py --kills 2 --only encoder_vae --workdir /tmp/fi
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import bit_identity  # noqa: E402  (the hashing of benchmarks/bit_identity.py, reused)

PPO_COMMON = [
    "env=point_mass",
    "env.image_size=36",
    "logger=csv",
    "progress=false",
    "device=cpu",
    "num_threads=1",
    "seed=0",
    "run_name=fault",
    "eval.episodes=1",
    "eval.image_strips=false",
    "frames.seed=0",
    "ppo.frames_per_batch=256",
    "ppo.minibatch_size=128",
    "ppo.epochs=2",
    "ppo.checkpoint_every=1",  # a checkpoint per batch: a kill in PPO resumes mid-run
]
PPO_RUNS = {
    "ppo_vae_frozen": [
        "encoder=frozen",
        "frames.policy=random",
        "frames.size=2048",
        "ppo.total_frames=1536",
        "vae.family=conv",
        "vae.width=8",
        "vae.latent_dim=4",
        "vae.epochs=4",
        "vae.batch_size=128",
        "vae.log_every=1",
    ],
    "ppo_vae_ppo_frames": [
        "encoder=frozen",
        "frames.policy=ppo",
        "frames.size=1536",
        "stop_after=frames",
    ],
}
ENCODER_COMMON = [
    "logger=csv",
    "device=cpu",
    "num_threads=1",
    "seed=0",
    "run_name=fault",
    "train.epochs=6",
    "train.batch_size=16",
    "train.log_every=1",
    "train.progress=false",
    "eval.samples=32",
    "model.encoder.latent_dim=4",
    "model.encoder.width=8",
    "data=box_stacking",
    "data.size=96",
    "data.image_size=32",
]
ENCODER_RUNS = {
    "encoder_vae": ["model=vae"],
    "encoder_vae_a": ["model=vae_a", "model.margin=2.0", "model.gamma=10.0"],
}
RUNS = [*PPO_RUNS, *ENCODER_RUNS]


# ------------------------------------------------------------------------------ commands
def command(name: str, work: Path, resume: bool = False) -> list[str]:
    """The recipe command line of run ``name`` in folder ``work`` (``resume=true`` appended)."""
    if name in PPO_RUNS:
        cmd = [
            sys.executable,
            str(ROOT / "recipes" / "ppo_vae.py"),
            *PPO_COMMON,
            *PPO_RUNS[name],
            f"frames.path={dataset_path(name, work)}",
        ]
    elif name in ENCODER_RUNS:
        cmd = [
            sys.executable,
            str(ROOT / "recipes" / "train_encoder.py"),
            *ENCODER_COMMON,
            *ENCODER_RUNS[name],
            f"data.path={dataset_path(name, work)}",
        ]
    else:
        raise ValueError(f"fault_injection: unknown run {name!r}; expected one of {RUNS}")
    return [*cmd, f"hydra.run.dir={work / 'run'}", *(["resume=true"] if resume else [])]


def dataset_path(name: str, work: Path) -> Path:
    """The frame / pair dataset folder run ``name`` writes under ``work``."""
    return work / "data" / ("frames" if name in PPO_RUNS else "box_stacking")


def stages(name: str) -> list[str]:
    """The stages of run ``name``, in order."""
    if name == "ppo_vae_frozen":
        return ["frames", "vae", "ppo"]
    if name == "ppo_vae_ppo_frames":
        return ["frames_ppo"]
    return ["data", "train"]


def _dataset_complete(path: Path) -> bool:
    from trl_staterep.data.store import dataset_status

    return dataset_status(path)[0] == "complete"


def stage_state(name: str, work: Path) -> tuple[str | None, set[str]]:
    """``(current stage or None before the first one starts, stages done)`` from the files.

    The stage a run is in is read off what it has written: a dataset folder (or the
    temporary folder it is built in) starts the data stage, a complete dataset ends it;
    ``encoder/encoder.pt`` ends the VAE stage. The last stage ends when the process does.
    """
    ds = dataset_path(name, work)
    started = ds.exists() or any(ds.parent.glob(f".{ds.name}.tmp-*"))
    names = stages(name)
    done: set[str] = set()
    if len(names) > 1 and _dataset_complete(ds):
        done.add(names[0])
        if name == "ppo_vae_frozen" and (work / "run" / "encoder" / "encoder.pt").is_file():
            done.add("vae")
    current = next((s for s in names if s not in done), None)
    return (current if started or done else None), done


# ------------------------------------------------------------------------------ running
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["WANDB_MODE"] = "disabled"
    return env


def launch(
    name: str,
    work: Path,
    resume: bool,
    log: Path,
    target: str | None = None,
    delay: float | None = None,
    startup: float = 0.0,
    poll: float = 0.05,
) -> dict[str, Any]:
    """Run the command once; with ``target``, SIGKILL its process group ``delay`` s into that stage.

    A resumed command finds its stage's files from the start, before it has imported
    anything; a stage seen at launch counts as started at ``startup`` (the reference's
    seconds before its first stage began).

    Returns ``{"exit", "killed", "stage" (where the kill landed), "seconds", "marks"}``;
    ``marks`` are the seconds since launch at which each stage was first seen current
    (``"end"``: the process exited).
    """
    cmd = command(name, work, resume)
    t0 = time.perf_counter()
    with open(log, "w") as out:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, cwd=work, env=_env(), start_new_session=True
        )  # its own group: kill it and children
        marks: dict[str, float] = {}
        kill_at = None
        while proc.poll() is None:
            now = time.perf_counter() - t0
            current, _ = stage_state(name, work)
            if current is not None and current not in marks:
                marks[current] = now
            if target is not None and kill_at is None and target in marks:
                # Seen at once: a resumed command's files, not yet its work (see above).
                begun = max(marks[target], startup) if marks[target] < 4 * poll else marks[target]
                kill_at = begun + float(delay or 0.0)
            if kill_at is not None and now >= kill_at:
                landed, _ = stage_state(name, work)
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                return {
                    "exit": proc.returncode,
                    "killed": True,
                    "target": target,
                    "delay": round(float(delay or 0.0), 2),
                    "stage": landed or "startup",
                    "seconds": round(now, 2),
                    "marks": marks,
                }
            time.sleep(poll)
    marks["end"] = time.perf_counter() - t0
    return {
        "exit": proc.returncode,
        "killed": False,
        "target": target,
        "stage": None,
        "seconds": round(marks["end"], 2),
        "marks": marks,
    }


def stage_durations(name: str, marks: Mapping[str, float]) -> dict[str, float]:
    """Seconds the reference spent in each stage (from one stage's first sight to the next's)."""
    names = [*stages(name), "end"]
    out = {}
    for a, b in zip(names, names[1:], strict=False):
        if a in marks and b in marks:
            out[a] = max(marks[b] - marks[a], 0.0)
    return out


def kill_plan(name: str, kills: int, durations: Mapping[str, float], seed: int):
    """``[(target stage, delay s)]``: stage ``k mod stages``, delay uniform over its duration."""
    rng = random.Random(f"{seed}-{name}")
    names = stages(name)
    return [
        (names[k % len(names)], rng.uniform(0.0, durations.get(names[k % len(names)], 1.0)))
        for k in range(kills)
    ]


def ppo_checkpoint_frames(name: str, work: Path) -> int | None:
    """Frames counted by the run's PPO checkpoint (frame-collection PPO or the main one)."""
    from trl_staterep.rl.ppo import load_ppo_checkpoint

    sub = "frames_ppo" if name == "ppo_vae_ppo_frames" else "checkpoints"
    path = work / "run" / sub / "ppo_last.pt"
    if name not in PPO_RUNS or not path.is_file():
        return None
    return int(load_ppo_checkpoint(path)["frames"])


# ------------------------------------------------------------------------------ comparing
def load_rows(path: Path) -> dict[str, np.ndarray]:
    """Every field of the dataset at ``path`` as ``[rows, ...]`` numpy arrays (valid rows only)."""
    from trl_staterep.data.datasets import MemmapDataset

    td = MemmapDataset.open(path).data
    return {k: td.get(k).contiguous().numpy() for k in sorted(td.keys(True, True), key=str)}


def row_hashes(arrays: Mapping[str, np.ndarray]) -> list[str]:
    """One sha256 per row over every field's dtype, shape and bytes (fields in sorted order).

    Example:
        >>> a = {"x": np.array([[1, 2], [3, 4], [1, 2]], np.uint8)}
        >>> h = row_hashes(a)
        >>> h[0] == h[2], h[0] == h[1]
        (True, False)
    """
    lengths = {len(v) for v in arrays.values()}
    if len(lengths) != 1:
        raise ValueError(f"row_hashes: fields have different row counts {sorted(lengths)}")
    n = lengths.pop()
    keys = sorted(arrays, key=str)
    out = []
    for i in range(n):
        h = hashlib.sha256()
        for k in keys:
            row = np.ascontiguousarray(arrays[k][i])
            h.update(f"{k}|{row.dtype}|{row.shape}|".encode())
            h.update(row.tobytes())
        out.append(h.hexdigest()[:16])
    return out


def compare_rows(reference: Sequence[str], got: Sequence[str]) -> dict[str, Any]:
    """Lost, duplicated and foreign rows of ``got`` against ``reference`` (row hashes).

    A multiset comparison: a row the reference holds ``r`` times and ``got`` holds ``g``
    times is lost ``max(r - g, 0)`` times and duplicated ``max(g - max(r, 1), 0)`` times;
    rows the reference never holds are foreign (every copy; the copies beyond the first also
    count as duplicated). ``same`` is true when both hold the same rows in the same order.

    Example:
        >>> compare_rows(["a", "b", "c"], ["a", "b", "b", "d"])
        {'rows_reference': 3, 'rows': 4, 'lost': 1, 'duplicated': 1, 'foreign': 1, 'same': False, 'first_difference': 2}
    """
    ref, cnt = Counter(reference), Counter(got)
    lost = sum(max(r - cnt[k], 0) for k, r in ref.items())
    # A row the reference lacks but that repeats is a replay too (e.g. a batch written twice
    # by a resumed collector that starts new episodes): each copy beyond the first.
    duplicated = sum(max(g - max(ref[k], 1), 0) for k, g in cnt.items())
    foreign = sum(g for k, g in cnt.items() if not ref[k])
    first = next(
        (i for i, (a, b) in enumerate(zip(reference, got, strict=False)) if a != b),
        None if len(reference) == len(got) else min(len(reference), len(got)),
    )
    return {
        "rows_reference": len(reference),
        "rows": len(got),
        "lost": lost,
        "duplicated": duplicated,
        "foreign": foreign,
        "same": first is None,
        "first_difference": first,
    }


def csv_steps(run_dir: Path) -> dict[str, list[int]]:
    """``{csv path under csv/: its logged steps in file order}`` for every metric csv."""
    out = {}
    for path in sorted((run_dir / "csv").rglob("*.csv")):
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
        out[str(path.relative_to(run_dir / "csv"))] = [int(ln.split(",")[0]) for ln in lines]
    return out


def compare_steps(reference: Mapping[str, list[int]], got: Mapping[str, list[int]]) -> dict:
    """Steps logged twice, and reference steps (or whole files) missing, over every csv.

    Example:
        >>> compare_steps({"a.csv": [1, 2, 3]}, {"a.csv": [1, 2, 2, 3], "b.csv": [1]})
        {'repeated': 1, 'missing': 0, 'extra': 1, 'files_missing': 0}
    """
    repeated = sum(len(v) - len(set(v)) for v in got.values())
    missing = sum(len(set(v) - set(got.get(k, []))) for k, v in reference.items())
    extra = sum(len(set(v) - set(reference.get(k, []))) for k, v in got.items())
    return {
        "repeated": repeated,
        "missing": missing,
        "extra": extra,
        "files_missing": sum(k not in got for k in reference),
    }


def result_hashes(work: Path) -> dict[str, Any]:
    """:mod:`bit_identity`'s loss and weight hashes of the run in ``work`` (plus frames PPO)."""
    from trl_staterep.rl.ppo import load_ppo_checkpoint

    run_dir = work / "run"
    losses = bit_identity.loss_hashes(run_dir)
    weights = bit_identity.weight_groups(run_dir)
    frames_ppo = run_dir / "frames_ppo" / "ppo_last.pt"  # the frame-collection PPO's weights
    if frames_ppo.is_file():
        state = load_ppo_checkpoint(frames_ppo)
        for key in ("actor", "critic"):
            if state.get(key) is not None:
                weights[f"frames_ppo:{key}"] = bit_identity.state_hashes(state[key])
    return {
        "losses": losses,
        "loss_hash": bit_identity.digest(sorted(losses.values())),
        "weights": weights,
        "weights_hash": bit_identity.digest(sorted(weights.values())),
    }


# ------------------------------------------------------------------------------ one run
def _fail(name: str, what: str, log: Path) -> RuntimeError:
    tail = log.read_text()[-4000:] if log.is_file() else ""
    return RuntimeError(f"fault_injection: {name}: {what} (log {log}):\n{tail}")


def _target(name: str, work: Path, target: str) -> str:
    """``target``, or the next stage after it not yet done in ``work`` (wrapping round)."""
    _, finished = stage_state(name, work)
    names = stages(name)
    start = names.index(target)
    return next(
        (
            names[(start + i) % len(names)]
            for i in range(len(names))
            if names[(start + i) % len(names)] not in finished
        ),
        target,
    )


def compare_round(name: str, ref_dir: Path, fault_dir: Path, kept: Sequence[Sequence[str]]):
    """The finished faulted run in ``fault_dir`` against the reference in ``ref_dir``."""
    final_rows = row_hashes(load_rows(dataset_path(name, fault_dir)))
    rows = compare_rows(row_hashes(load_rows(dataset_path(name, ref_dir))), final_rows)
    # Rows a checkpoint counted at a kill that the finished dataset no longer holds there.
    rows["checkpointed_rows_changed"] = sum(
        sum(a != b for a, b in zip(prefix, final_rows, strict=False))
        + max(len(prefix) - len(final_rows), 0)
        for prefix in kept
    )
    rows["checkpointed_rows_checked"] = sum(len(p) for p in kept)
    got = result_hashes(fault_dir)
    return {
        "frames": rows,
        "csv_steps": compare_steps(csv_steps(ref_dir / "run"), csv_steps(fault_dir / "run")),
        "differences": bit_identity.compare(result_hashes(ref_dir), got),
        "hashes": got,
    }


def fault_run(name: str, kills: int, seed: int, work: Path) -> dict[str, Any]:
    """Reference run, then rounds of kills and resumes until ``kills`` kills, each compared.

    A round starts the command afresh in a new folder and kills and resumes it until a
    launch finishes before its kill; the next round starts again, until ``kills`` kills are
    delivered (or ``3 * kills`` attempts made), and the last one runs to the end.
    """
    ref_dir = work / name / "reference"
    ref_dir.mkdir(parents=True, exist_ok=False)
    ref = launch(name, ref_dir, False, ref_dir / "log.txt")
    if ref["exit"] != 0:
        raise _fail(name, f"the reference run failed (exit {ref['exit']})", ref_dir / "log.txt")
    durations = stage_durations(name, ref["marks"])
    startup = ref["marks"].get(stages(name)[0], 0.0)
    plan = kill_plan(name, 3 * kills, durations, seed)

    t0 = time.perf_counter()
    rounds: list[dict[str, Any]] = []
    delivered = attempt = 0
    while not rounds or (delivered < kills and attempt < len(plan)):
        fault_dir = work / name / f"faulted_{len(rounds)}"
        fault_dir.mkdir(parents=True, exist_ok=False)
        launches: list[dict[str, Any]] = []
        kept: list[list[str]] = []
        finished = False
        while delivered < kills and attempt < len(plan):
            target, delay = plan[attempt]
            if _target(name, fault_dir, target) != target:
                target = _target(name, fault_dir, target)
                delay = random.Random(f"{seed}-{name}-{attempt}").uniform(
                    0.0, durations.get(target, 1.0)
                )
            log = fault_dir / f"log_{len(launches)}.txt"
            res = launch(
                name, fault_dir, bool(launches), log, target=target, delay=delay, startup=startup
            )
            attempt += 1
            launches.append({k: v for k, v in res.items() if k != "marks"})
            if not res["killed"]:
                if res["exit"] != 0:
                    raise _fail(
                        name, f"launch {len(launches) - 1} exited {res['exit']} without a kill", log
                    )
                finished = True  # it finished before its kill: the round is complete
                break
            delivered += 1
            # Where the next launch resumes PPO from (frames its checkpoint counts), and the
            # frame-sink rows that checkpoint counts, which every later launch must keep.
            launches[-1]["ppo_checkpoint_frames"] = ckpt = ppo_checkpoint_frames(name, fault_dir)
            if name == "ppo_vae_ppo_frames" and ckpt:
                kept.append(row_hashes(load_rows(dataset_path(name, fault_dir)))[:ckpt])
        if not finished:
            log = fault_dir / f"log_{len(launches)}.txt"
            res = launch(name, fault_dir, bool(launches), log)
            launches.append({k: v for k, v in res.items() if k != "marks"})
            if res["exit"] != 0:
                raise _fail(name, f"the final resume exited {res['exit']}", log)
        rounds.append({"launches": launches, **compare_round(name, ref_dir, fault_dir, kept)})
    wall = time.perf_counter() - t0

    launches = [x for r in rounds for x in r["launches"]]
    resumes = [x for r in rounds for x in r["launches"][1:]]

    def total(group: str, key: str) -> int:
        return sum(r[group][key] for r in rounds)

    frames = {
        k: total("frames", k)
        for k in (
            "lost",
            "duplicated",
            "foreign",
            "checkpointed_rows_changed",
            "checkpointed_rows_checked",
        )
    }
    frames["rows_reference"] = rounds[0]["frames"]["rows_reference"]
    frames["same"] = all(r["frames"]["same"] for r in rounds)
    return {
        "command": " ".join(command(name, Path("<work>"))),
        "rounds": len(rounds),
        "kills": delivered,
        "kill_stages": [x["stage"] for x in launches if x["killed"]],
        "resumes": len(resumes),
        "resumes_completed": sum(x["killed"] or x["exit"] == 0 for x in resumes),
        "frames": frames,
        "csv_steps": {k: total("csv_steps", k) for k in rounds[0]["csv_steps"]},
        "bit_identical": not any(r["differences"] for r in rounds),
        "differences": sorted({d for r in rounds for d in r["differences"]}),
        "reference": {
            "seconds": ref["seconds"],
            "stage_seconds": {k: round(v, 2) for k, v in durations.items()},
            **result_hashes(ref_dir),
        },
        "round_results": rounds,
        "seconds": round(wall, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=5, help="kills per run (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill delays")
    parser.add_argument("--only", nargs="+", choices=RUNS, help="run only these (default: all)")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--workdir", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args(argv)
    if args.kills < 0:
        parser.error(f"--kills must be an int >= 0, got {args.kills}")

    from trl_staterep.loggers import code_version

    names = args.only or RUNS
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="fault_injection_") as tmp:
        work = args.workdir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        print(
            f"{'run':20s} {'rounds':>6s} {'kills':>5s} {'resumes ok':>10s} {'lost':>5s} {'dup':>5s} "
            f"{'foreign':>7s} {'ckpt rows chg':>13s} {'csv rep':>7s} {'bit-identical':>13s} "
            f"{'wall s':>7s}  kill stages",
            flush=True,
        )
        for name in names:
            res = fault_run(name, args.kills, args.seed, work)
            results[name] = res
            f = res["frames"]
            print(
                f"{name:20s} {res['rounds']:6d} {res['kills']:5d} {res['resumes_completed']:4d} of {res['resumes']:<3d}"
                f" {f['lost']:5d} {f['duplicated']:5d} {f['foreign']:7d} "
                f"{f['checkpointed_rows_changed']:6d} of {f['checkpointed_rows_checked']:<5d}"
                f"{res['csv_steps']['repeated']:7d} "
                f"{'yes' if res['bit_identical'] else 'NO':>13s} {res['seconds']:7.0f}  "
                f"{', '.join(res['kill_stages'])}"
                + ("" if res["bit_identical"] else f"\n    {'; '.join(res['differences'])}"),
                flush=True,
            )
    if args.out is not None:
        payload = {
            "meta": {
                "code": code_version(ROOT),
                "kills": args.kills,
                "seed": args.seed,
                "argv": sys.argv[1:] if argv is None else list(argv),
            },
            "runs": results,
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n")
        print(f"fault_injection: wrote {args.out}")
    bad = [
        n
        for n, r in results.items()
        if r["frames"]["lost"]
        or r["frames"]["duplicated"]
        or r["frames"]["foreign"]
        or r["frames"]["checkpointed_rows_changed"]
        or r["csv_steps"]["repeated"]
        or not r["bit_identical"]
    ]
    if bad:
        print(
            f"fault_injection: {len(bad)} of {len(results)} runs differ from their reference: "
            f"{', '.join(bad)}"
        )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
