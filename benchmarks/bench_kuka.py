"""KukaGrasp: speed and task statistics of ours against pybullet's original env.

Three sub-commands, all with write-up 001's configuration (no height hack, 4-D continuous
action, ``max_steps=20``, 48x48 RGB, 5 objects, training split):

``speed``
    Random actions, whole episodes (resets included), the original (through
    ``benchmarks/_original_kuka.py``) and ours in ONE process, in alternating blocks of
    episodes so that machine load hits both alike. Prints steps/s of each and the ratio.

``success``
    Success rate (mean episode reward) of a policy (``random`` or ``scripted``) on one env,
    episode ``i`` seeded with ``seed0 + i`` (ours: ``reset(seed=...)``; the original:
    ``random.seed`` / ``np.random.seed``); random actions come from
    ``np.random.default_rng(seed0 + i + 10**6)``, so both envs see the same action stream.
    Results are written to a JSON file after every episode; ``--resume`` continues one.

``settle``
    Settled object poses (mean, spread, share inside the gripper's workspace, KS tests) of
    ours against our env with ``physics_shortcuts=False`` (the original's physics path:
    multibody objects, 500 settling steps each, one world), same seeds.

``montage``
    Saves a PNG of observations (48x48 and 128x128, train and test split).

``report``
    Reads ``success`` JSON files and a ``speed`` JSON and writes the results table
    (markdown + JSON) with 95 % Wilson intervals.

Examples::

    python benchmarks/bench_kuka.py speed --episodes 6 --rounds 3 --out /tmp/kuka_speed.json
    taskset -c 1 python benchmarks/bench_kuka.py success --env original --policy random \\
        --episodes 500 --out /tmp/kuka_orig_random.json
    python benchmarks/bench_kuka.py report --speed /tmp/kuka_speed.json \\
        --success /tmp/kuka_*_random.json /tmp/kuka_*_scripted.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._original_kuka import OriginalKukaEnv  # noqa: E402
from trl_staterep.envs.kuka import KukaGraspEnv  # noqa: E402
from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy  # noqa: E402

# write-up 001's configuration, in each env's own keyword names
ORIGINAL_CONFIG = dict(
    renders=False,
    isDiscrete=False,
    removeHeightHack=True,
    maxSteps=20,
    width=48,
    height=48,
    numObjects=5,
    isTest=False,
)
OURS_CONFIG = dict(
    remove_height_hack=True, max_steps=20, width=48, height=48, num_objects=5, is_test=False
)


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    ph = k / n
    den = 1 + z * z / n
    centre = (ph + z * z / (2 * n)) / den
    half = z * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def make_env(which: str):
    if which == "original":
        return OriginalKukaEnv(**ORIGINAL_CONFIG)
    if which == "ours":
        return KukaGraspEnv(**OURS_CONFIG)
    raise ValueError(f"--env must be 'original' or 'ours', got {which!r}")


def run_episode(env, seed: int, policy: str, scripted: ScriptedGraspPolicy | None) -> dict:
    """One whole episode; returns steps, reward, success, attempted grasp."""
    rng = np.random.default_rng(seed + 10**6)
    obs, info = env.reset(seed=seed)
    if scripted is not None:
        scripted.reset()
    steps, total, done = 0, 0.0, False
    while not done:
        if policy == "random":
            action = rng.uniform(-1.0, 1.0, size=4).astype(np.float32)
        else:
            action = scripted(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        done = terminated or truncated
    return {
        "steps": steps,
        "reward": total,
        "success": bool(info["grasp_success"]),
        "attempted": bool(info["attempted_grasp"]),
    }


# ------------------------------------------------------------------------------ speed
def cmd_speed(args: argparse.Namespace) -> dict:
    # The original drives pybullet's client 0, so it is built first and ours beside it.
    envs = {"original": make_env("original"), "ours": make_env("ours")}
    totals = {k: {"steps": 0, "episodes": 0, "seconds": 0.0} for k in envs}
    seed = args.seed0
    bar = tqdm(total=2 * args.rounds * args.episodes, desc="kuka speed")
    for _ in range(args.rounds):
        for name, env in envs.items():
            t0 = time.perf_counter()
            for i in range(args.episodes):
                r = run_episode(env, seed + i, "random", None)
                totals[name]["steps"] += r["steps"]
                totals[name]["episodes"] += 1
                bar.update(1)
            totals[name]["seconds"] += time.perf_counter() - t0
        seed += args.episodes
    bar.close()
    # Ours without any image (obs_mode="state", no render_mode), for scale.
    state_env = KukaGraspEnv(obs_mode="state", **OURS_CONFIG)
    t0, n = time.perf_counter(), 0
    for i in range(args.rounds * args.episodes):
        n += run_episode(state_env, args.seed0 + i, "random", None)["steps"]
    state_sps = n / (time.perf_counter() - t0)
    for env in (*envs.values(), state_env):
        env.close()
    sps = {k: v["steps"] / v["seconds"] for k, v in totals.items()}
    result = {
        "benchmark": "kuka_speed_random_policy",
        "config": OURS_CONFIG,
        "rounds": args.rounds,
        "episodes_per_round": args.episodes,
        "seed0": args.seed0,
        "totals": totals,
        "steps_per_s": {**sps, "ours_state_only": state_sps},
        "ratio_ours_over_original": sps["ours"] / sps["original"],
        "git_commit": git_commit(),
        "machine": f"{platform.node()} ({os.cpu_count()} cpus)",
        "command": "python " + " ".join(sys.argv),
    }
    print(f"original: {sps['original']:.1f} steps/s  ({totals['original']['episodes']} episodes)")
    print(f"ours:     {sps['ours']:.1f} steps/s  ({totals['ours']['episodes']} episodes)")
    print(f"ratio ours / original: {result['ratio_ours_over_original']:.2f}x")
    print(f"ours, state observations without rendering: {state_sps:.1f} steps/s")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    return result


# ------------------------------------------------------------------------------ success
def cmd_success(args: argparse.Namespace) -> dict:
    out = Path(args.out)
    state: dict[str, Any] = {
        "benchmark": "kuka_success_rate",
        "env": args.env,
        "policy": args.policy,
        "config": ORIGINAL_CONFIG if args.env == "original" else OURS_CONFIG,
        "seed0": args.seed0,
        "target_episodes": args.episodes,
        "episodes": 0,
        "successes": 0,
        "attempts": 0,
        "steps": 0,
        "wall_s": 0.0,
        "git_commit": git_commit(),
        "command": "python " + " ".join(sys.argv),
        "done": False,
    }
    if args.resume and out.exists():
        state.update(json.loads(out.read_text()))
        state["target_episodes"] = args.episodes
    env = make_env(args.env)
    scripted = ScriptedGraspPolicy() if args.policy == "scripted" else None
    bar = tqdm(total=args.episodes, initial=state["episodes"], desc=f"{args.env}/{args.policy}")
    while state["episodes"] < args.episodes:
        t0 = time.perf_counter()
        r = run_episode(env, args.seed0 + state["episodes"], args.policy, scripted)
        state["wall_s"] += time.perf_counter() - t0
        state["episodes"] += 1
        state["successes"] += int(r["reward"] > 0)
        state["attempts"] += int(r["attempted"])
        state["steps"] += r["steps"]
        state["done"] = state["episodes"] >= args.episodes
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps(state, indent=2))
        tmp.replace(out)  # atomic, so a reader never sees half a file
        bar.update(1)
        bar.set_postfix(rate=f"{state['successes'] / state['episodes']:.3f}")
    bar.close()
    env.close()
    lo, hi = wilson(state["successes"], state["episodes"])
    print(
        f"{args.env}/{args.policy}: {state['successes']}/{state['episodes']} = "
        f"{state['successes'] / state['episodes']:.3f} (95% CI {lo:.3f}-{hi:.3f})"
    )
    return state


# ------------------------------------------------------------------------------ report
def cmd_report(args: argparse.Namespace) -> None:
    rows = {}
    for path in args.success:
        d = json.loads(Path(path).read_text())
        n, k = d["episodes"], d["successes"]
        lo, hi = wilson(k, n)
        rows[(d["env"], d["policy"])] = {
            "episodes": n,
            "successes": k,
            "rate": k / n if n else float("nan"),
            "wilson95": [lo, hi],
            "attempt_rate": d["attempts"] / n if n else float("nan"),
            "steps_per_episode": d["steps"] / n if n else float("nan"),
            "wall_s": d["wall_s"],
            "seed0": d["seed0"],
            "complete": d["episodes"] >= d["target_episodes"],
            "command": d["command"],
            "git_commit": d["git_commit"],
        }
    speed = json.loads(Path(args.speed).read_text()) if args.speed else None
    settle = json.loads(Path(args.settle).read_text()) if args.settle else None
    comparison = {}
    for policy in ("random", "scripted"):
        a, b = rows.get(("ours", policy)), rows.get(("original", policy))
        if a and b:
            comparison[policy] = {
                "difference_pp": 100 * (a["rate"] - b["rate"]),
                "within_3pp": abs(a["rate"] - b["rate"]) <= 0.03,
            }
    result = {
        "speed": speed,
        "settle": settle,
        "success": {f"{e}/{p}": v for (e, p), v in rows.items()},
        "comparison": comparison,
        "git_commit": git_commit(),
    }
    Path(args.json_out).write_text(json.dumps(result, indent=2))
    lines = [
        "# KukaGrasp-v0 vs pybullet's KukaDiverseObjectEnv",
        "",
        "Write-up 001 configuration: no height hack (4-D action), max_steps 20, 48x48 RGB, "
        "5 objects, training split. Produced by `benchmarks/bench_kuka.py` at git commit "
        f"`{result['git_commit']}`.",
        "",
    ]
    if speed:
        s = speed["steps_per_s"]
        lines += [
            "## Speed (random actions, whole episodes incl. resets, one process)",
            "",
            "| env | steps/s | episodes |",
            "|---|---|---|",
            f"| original (pybullet_envs, via shim) | {s['original']:.1f} | "
            f"{speed['totals']['original']['episodes']} |",
            f"| ours | {s['ours']:.1f} | {speed['totals']['ours']['episodes']} |",
            f'| ours, `obs_mode="state"`, no rendering | {s["ours_state_only"]:.1f} | '
            f"{speed['rounds'] * speed['episodes_per_round']} |",
            "",
            f"**Ratio ours / original: {speed['ratio_ours_over_original']:.2f}x** "
            f"(alternating blocks of {speed['episodes_per_round']} episodes, "
            f"{speed['rounds']} rounds; commit `{speed['git_commit']}`; "
            f"`{speed['command']}`).",
            "",
        ]
    lines += [
        "## Success rate (mean episode reward)",
        "",
        "| env | policy | episodes | successes | rate | 95% Wilson CI | grasp attempted | "
        "steps/episode | wall s | complete |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (e, p), v in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        lines.append(
            f"| {e} | {p} | {v['episodes']} | {v['successes']} | {v['rate']:.3f} | "
            f"{v['wilson95'][0]:.3f}-{v['wilson95'][1]:.3f} | {v['attempt_rate']:.3f} | "
            f"{v['steps_per_episode']:.1f} | {v['wall_s']:.0f} | {'yes' if v['complete'] else 'PARTIAL'} |"
        )
    lines.append("")
    for policy, c in comparison.items():
        lines.append(
            f"- {policy}: ours - original = {c['difference_pp']:+.1f} percentage points "
            f"({'within' if c['within_3pp'] else 'NOT within'} 3 pp)"
        )
    lines += ["", "Commands:", ""] + [
        f"- `{v['command']}` (seed0 {v['seed0']})" for v in rows.values()
    ]
    if settle:
        so, sp = settle["stats"]["ours"], settle["stats"]["original_path"]
        lines += [
            "",
            "## Settled object poses (ours vs the original's physics path, same seeds)",
            "",
            f"{settle['resets']} resets, {settle['objects']} objects, seeds from "
            f"{settle['seed0']}; `{settle['command']}`.",
            "",
            "| | mean x, y, z (in tray) | std x, y, z (in tray) | in gripper workspace | "
            "out of tray |",
            "|---|---|---|---|---|",
        ]
        for name, v in (("ours", so), ("original path", sp)):
            lines.append(
                f"| {name} | {', '.join(f'{t:.4f}' for t in v['mean'])} | "
                f"{', '.join(f'{t:.4f}' for t in v['std'])} | "
                f"{v['in_workspace']:.3f} | {v['out_of_tray']:.3f} |"
            )
        ks = ", ".join(f"{t:.2f}" for t in settle["ks_pvalue_xyz"])
        lines += [
            "",
            f"KS p-values x, y, z: {ks}; paired xy distance median "
            f"{settle['paired_xy_distance_median'] * 1000:.1f} mm (90 %: "
            f"{settle['paired_xy_distance_p90'] * 1000:.0f} mm; the dynamics are chaotic, "
            "so paired runs drift apart while the distributions agree).",
        ]
    if args.note:
        lines += ["", *args.note]
    Path(args.md_out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# ------------------------------------------------------------------------------ settle
def cmd_settle(args: argparse.Namespace) -> dict:
    """Settled object poses: ours against the original's physics path, same seeds."""
    from scipy.stats import ks_2samp

    envs = {
        "ours": KukaGraspEnv(**OURS_CONFIG),
        "original_path": KukaGraspEnv(physics_shortcuts=False, **OURS_CONFIG),
    }
    poses: dict[str, list[np.ndarray]] = {k: [] for k in envs}
    for i in tqdm(range(args.resets), desc="settled poses"):
        for name, env in envs.items():
            env.reset(seed=args.seed0 + i)
            poses[name].append(env.object_positions())
    for env in envs.values():
        env.close()
    stats: dict[str, Any] = {}
    for name, chunks in poses.items():
        x = np.concatenate(chunks)
        in_ws = (x[:, 0] >= 0.50) & (x[:, 0] <= 0.65) & (x[:, 1] >= -0.17) & (x[:, 1] <= 0.22)
        tray = x[x[:, 2] >= -0.3]  # the few that fell off the tray would swamp the spread
        stats[name] = {
            "mean": tray.mean(0).tolist(),
            "std": tray.std(0).tolist(),
            "in_workspace": float(in_ws.mean()),
            "out_of_tray": float((x[:, 2] < -0.3).mean()),
        }
    a, b = np.concatenate(poses["ours"]), np.concatenate(poses["original_path"])
    d = np.linalg.norm(a[:, :2] - b[:, :2], axis=1)
    result = {
        "benchmark": "kuka_settled_poses",
        "resets": args.resets,
        "objects": len(a),
        "seed0": args.seed0,
        "stats": stats,
        "ks_pvalue_xyz": [float(ks_2samp(a[:, k], b[:, k]).pvalue) for k in range(3)],
        "paired_xy_distance_median": float(np.median(d)),
        "paired_xy_distance_p90": float(np.quantile(d, 0.9)),
        "git_commit": git_commit(),
        "command": "python " + " ".join(sys.argv),
    }
    print(json.dumps(result, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    return result


# ------------------------------------------------------------------------------ montage
def cmd_montage(args: argparse.Namespace) -> None:
    """A PNG of observations: 48x48 and 128x128, train and test split, reset and mid-grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = []
    for size, is_test, seeds in (
        (48, False, (0, 1, 2)),
        (48, True, (3, 4, 5)),
        (128, False, (6,)),
        (128, True, (7,)),
    ):
        env = KukaGraspEnv(image_size=size, is_test=is_test)
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            policy = ScriptedGraspPolicy()
            if seed % 3 == 2 or size == 128:  # a frame from further into the episode
                for _ in range(4):
                    obs, _, terminated, truncated, info = env.step(policy(obs, info))
                    if terminated or truncated:
                        break
                when = f"step {info['step']}"
            else:
                when = "reset"
            panels.append((obs, f"{size}x{size} {'test' if is_test else 'train'}, {when}"))
        env.close()
    fig, axes = plt.subplots(2, 4, figsize=(12, 6.4))
    for ax, (img, title) in zip(axes.ravel(), panels, strict=True):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle("KukaGrasp-v0 observations (seeds 0-7; 5 objects)")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("speed", help="steps/s of the original and ours, random actions")
    sp.add_argument("--episodes", type=int, default=5, help="episodes per block")
    sp.add_argument("--rounds", type=int, default=3, help="alternating blocks per env")
    sp.add_argument("--seed0", type=int, default=0)
    sp.add_argument("--out", default=None, help="JSON file for the figures")
    ss = sub.add_parser("success", help="success rate of a policy on one env")
    ss.add_argument("--env", choices=["original", "ours"], required=True)
    ss.add_argument("--policy", choices=["random", "scripted"], required=True)
    ss.add_argument("--episodes", type=int, default=500)
    ss.add_argument("--seed0", type=int, default=0)
    ss.add_argument("--out", required=True, help="JSON file, rewritten after every episode")
    ss.add_argument("--resume", action="store_true", help="continue the run in --out")
    sr = sub.add_parser("report", help="write the results table")
    sr.add_argument("--speed", default=None)
    sr.add_argument("--settle", default=None)
    sr.add_argument("--success", nargs="+", required=True)
    sr.add_argument("--md-out", default=str(ROOT / "results/kuka_env_benchmark.md"))
    sr.add_argument("--json-out", default=str(ROOT / "results/kuka_env_benchmark.json"))
    sr.add_argument("--note", nargs="*", default=[], help="paragraphs appended to the table")
    st = sub.add_parser("settle", help="settled object poses, ours vs the original's path")
    st.add_argument("--resets", type=int, default=100)
    st.add_argument("--seed0", type=int, default=5000)
    st.add_argument("--out", default=None)
    sm = sub.add_parser("montage", help="PNG montage of observations")
    sm.add_argument("--out", default=str(ROOT / "docs/kuka_montage.png"))
    args = ap.parse_args(argv)
    for name in ("episodes", "rounds"):
        if getattr(args, name, 1) is not None and getattr(args, name, 1) < 1:
            ap.error(f"--{name} must be >= 1")
    commands = {
        "speed": cmd_speed,
        "success": cmd_success,
        "report": cmd_report,
        "settle": cmd_settle,
        "montage": cmd_montage,
    }
    commands[args.cmd](args)


if __name__ == "__main__":
    main()
