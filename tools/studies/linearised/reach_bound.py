"""Issue 13 item 4: a whole-plan check that needs only the block, and why it is too weak.

The recipe's contact score needs the mass in every decoded plan frame; the linearised image
models draw it mid-plan only as a smear. This check needs the block alone: a plan (one point
per env step, as the recipe's plans are) that moves the block before ANY mass leaving its true
start position could have touched the block's start is physically invalid, wherever the
decoder draws the mass. The mass's top speed per env step is measured on the env itself
(``--probe-episodes`` episodes of full-scale actions: fixed directions that reverse every 15
steps, and random corners); ``--max-step`` overrides it. A step ``k -> k+1`` that moves the
block (by more than 0.02, the recipe's tolerance) with ``k + 1 <= (|mass_0 - block_0| -
CONTACT_DISTANCE) / max_step`` is counted. It is a lower bound on the contact-free moves.

    PYTHONPATH=$PWD python tools/studies/linearised/reach_bound.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from heldout import split64, trajectories

from trl_staterep.envs.point_mass import PointMassPushEnv
from trl_staterep.eval.linearised import CONTACT_DISTANCE, locate_objects
from trl_staterep.modules import load_decoder, load_encoder
from trl_staterep.planning.interpolation import decode_path
from trl_staterep.transforms.image import to_float_chw


def top_speed(episodes: int) -> float:
    """The largest per-step mass displacement seen under full-scale actions."""
    env, rng, best = PointMassPushEnv(), np.random.default_rng(0), 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        m = obs["observation"][:2].copy()
        fixed = np.array([np.cos(ep), np.sin(ep)]) if ep % 2 == 0 else None
        for t in range(60):
            if fixed is not None and t % 15 == 14:
                fixed = -fixed
            act = fixed if fixed is not None else np.sign(rng.normal(size=2))
            obs, *_ = env.step(act.astype(np.float32))
            best = max(best, float(np.linalg.norm(obs["observation"][:2] - m)))
            m = obs["observation"][:2].copy()
    return best


def early_moves(block: np.ndarray, start: torch.Tensor, max_step: float) -> tuple[int, int]:
    """``(block moves, of them before the mass can reach the block)`` of one plan."""
    gap = max(float(np.linalg.norm(start[:2] - start[4:6])) - CONTACT_DISTANCE, 0.0)
    ok = ~np.isnan(block).any(1)
    moved = np.linalg.norm(np.diff(np.nan_to_num(block), axis=0), axis=1) > 0.02
    moved &= ok[:-1] & ok[1:]
    reachable_from = gap / max_step
    return int(moved.sum()), int((moved & (np.arange(1, len(block)) <= reachable_from)).sum())


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", help="recipe run folders (with models/)")
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    ap.add_argument("--probe-episodes", type=int, default=40)
    ap.add_argument("--max-step", type=float, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    max_step = args.max_step or top_speed(args.probe_episodes)
    print(f"mass top speed: {max_step:.3f} per env step")
    trajs = trajectories(split64(args.data, "test"))

    def report(label: str, blocks: list[np.ndarray]) -> None:
        counts = [early_moves(b, s[0], max_step) for b, (s, _) in zip(blocks, trajs, strict=True)]
        moves, early = sum(c[0] for c in counts), sum(c[1] for c in counts)
        bound = [
            max(float(np.linalg.norm(s[0, :2] - s[0, 4:6])) - CONTACT_DISTANCE, 0) / max_step
            for s, _ in trajs
        ]
        print(
            f"{label}: {moves} block moves, {early} before the mass can reach the block "
            f"({early / max(moves, 1):.3f}), in {sum(c[1] > 0 for c in counts)}/{len(trajs)} "
            f"plans; reachable from step {np.median(bound):.1f} (median)"
        )

    report("expert states", [s[:, 4:6].numpy() for s, _ in trajs])
    report("expert frames, located", [locate_objects(px)[:, 2:] for _, px in trajs])
    for run in args.runs:
        for folder in sorted((Path(run) / "models").glob("pixels-*-lat*-lerp-seed*")):
            enc = load_encoder(folder / "encoder.pt").eval()
            dec = load_decoder(folder / "encoder.pt").eval()
            blocks = []
            for _, px in trajs:
                z = enc(to_float_chw(px[[0, -1]], key="pixels"))
                blocks.append(locate_objects(decode_path(dec, z[0], z[1], len(px), "lerp"))[:, 2:])
            report(f"{Path(run).name}/{folder.name}", blocks)


if __name__ == "__main__":
    main()
