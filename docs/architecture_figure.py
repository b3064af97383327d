"""Draw docs/architecture.png: how data flows from an env to the PPO update and the encoder.

Run: ``python docs/architecture_figure.py`` (matplotlib only). The boxes name the files a
newcomer opens; keep them in step with docs/architecture.md.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

BOXES = {
    # key: (x, y, title, file, colour)
    "env": (0.2, 7.0, "gymnasium env\nKukaGrasp / PointMassPush / BoxStacking", "envs/", "#dbe9f6"),
    "torchrl_env": (
        0.2,
        5.2,
        "GymEnv / SerialEnv / ParallelEnv\nmake_env, PPOEnvFactory",
        "envs/factory.py, rl/envs.py",
        "#dbe9f6",
    ),
    "transforms": (
        0.2,
        3.4,
        "TransformedEnv\nEncoderTransform (frozen: writes latent)\nLatentDistanceReward",
        "transforms/",
        "#fde2c8",
    ),
    "collector": (
        0.2,
        1.6,
        "TorchRL Collector\n(one process / processes / Ray)",
        "rl/collection.py",
        "#dbe9f6",
    ),
    "advantage": (
        5.2,
        1.6,
        "StepValues + GAE\n(advantages, every epoch)",
        "rl/advantage.py",
        "#e4f2dc",
    ),
    "buffer": (
        5.2,
        3.4,
        "TensorDictReplayBuffer\n(one PPO batch, minibatches)",
        "rl/loop.py",
        "#e4f2dc",
    ),
    "update": (
        5.2,
        5.2,
        "PPOUpdate: trunk -> heads (critic detach)\n-> ClipPPOLoss + aux loss -> backward\n-> clip per group -> Adam step",
        "rl/update.py",
        "#e4f2dc",
    ),
    "encoder": (
        5.2,
        7.0,
        "encoder as a TensorDict module (EncoderModule)\nwrites latent, latent_scale",
        "modules/encoder.py",
        "#fde2c8",
    ),
    "data": (
        10.2,
        1.6,
        "memmap datasets on disk, open_or_build\nframes, trajectories, pairs",
        "data/",
        "#f3e0f7",
    ),
    "views": (10.2, 3.4, "batch views\nframes, pairs, windows", "training/datasets.py", "#f3e0f7"),
    "losses": (
        10.2,
        5.2,
        "LossModules: VAELoss, LinearisedVAELoss,\nActionContrastiveLoss, ContrastiveLoss",
        "objectives/",
        "#fde2c8",
    ),
    "train_encoder": (
        10.2,
        7.0,
        "train_encoder + checkpoints\n(encoder.pt, resume)",
        "training/encoder.py, modules/checkpoint.py",
        "#f3e0f7",
    ),
    "planning": (15.2, 5.2, "planning: interpolation,\nLatentSpaceRoadmap", "planning/", "#eeeeee"),
    "eval": (15.2, 3.4, "metrics: progress, probes,\nroadmap scores", "eval/", "#eeeeee"),
}
W, H = 3.9, 1.0

ARROWS = [
    # (from, to, label, curvature)
    ("env", "torchrl_env", "obs, pixels", 0.0),
    ("torchrl_env", "transforms", "", 0.0),
    ("transforms", "collector", "latent", 0.0),
    ("collector", "advantage", "batch", 0.0),
    ("advantage", "buffer", "", 0.0),
    ("buffer", "update", "minibatch", 0.0),
    ("encoder", "update", "fine-tune: shared trunk", 0.0),
    ("encoder", "transforms", "frozen copy", 0.0),
    ("update", "collector", "weights", 0.0),
    ("collector", "data", "frames (on_batch)", 0.2),
    ("data", "views", "", 0.0),
    ("views", "losses", "", 0.0),
    ("losses", "train_encoder", "", 0.0),
    ("train_encoder", "encoder", "from_checkpoint", 0.0),
    ("losses", "update", "aux loss", 0.0),
    ("train_encoder", "planning", "encodings", -0.15),
    ("planning", "eval", "", 0.0),
]


def centre(key: str) -> tuple[float, float]:
    x, y, *_ = BOXES[key]
    return x + W / 2, y + H / 2


def edge(key: str, towards: tuple[float, float]) -> tuple[float, float]:
    """Where the line from the box's centre towards a point leaves the box."""
    cx, cy = centre(key)
    dx, dy = towards[0] - cx, towards[1] - cy
    scale = min(
        (W / 2 + 0.08) / abs(dx) if dx else float("inf"),
        (H / 2 + 0.08) / abs(dy) if dy else float("inf"),
    )
    return cx + dx * scale, cy + dy * scale


def draw(path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(19, 8.2))
    ax.set_xlim(0, 19.3)
    ax.set_ylim(0.1, 8.6)
    ax.axis("off")
    for _key, (x, y, title, where, colour) in BOXES.items():
        ax.add_patch(
            FancyBboxPatch((x, y), W, H, boxstyle="round,pad=0.05", fc=colour, ec="#444444", lw=1.0)
        )
        ax.text(x + W / 2, y + H * 0.60, title, ha="center", va="center", fontsize=8.6)
        ax.text(
            x + W / 2,
            y + 0.12,
            where,
            ha="center",
            va="bottom",
            fontsize=7.6,
            family="monospace",
            color="#1f4e79",
        )
    for a, b, label, rad in ARROWS:
        x0, y0 = edge(a, centre(b))
        x1, y1 = edge(b, centre(a))
        arrow = FancyArrowPatch(
            (x0, y0),
            (x1, y1),
            arrowstyle="-|>",
            mutation_scale=12,
            lw=1.0,
            color="#333333",
            shrinkA=0,
            shrinkB=0,
            connectionstyle=f"arc3,rad={rad}",
        )
        ax.add_patch(arrow)
        if label:
            # the quadratic curve's midpoint (matplotlib's arc3 control point, halfway)
            mx = (x0 + x1) / 2 + 0.5 * rad * (y1 - y0)
            my = (y0 + y1) / 2 - 0.5 * rad * (x1 - x0)
            ax.text(
                mx,
                my,
                label,
                fontsize=7.4,
                color="#7a3b00",
                ha="center",
                va="center",
                bbox={"fc": "white", "ec": "none", "alpha": 0.85, "pad": 1},
            )
    ax.text(0.2, 8.35, "PPO loop (write-up 001; PPO in 000)", fontsize=11, weight="bold")
    ax.text(10.2, 8.35, "representation training (000, 001, 002)", fontsize=11, weight="bold")
    ax.text(15.2, 8.35, "plans and scores (000, 002)", fontsize=11, weight="bold")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(draw(Path(__file__).with_name("architecture.png")))
