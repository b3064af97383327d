"""Read a BoxStacking-v0 state out of an image, and score decoded box-stacking plans by state.

A decoded plan (frames decoded along a latent path between a start and a goal image) is a
sequence of images; to say whether it is a *legal* plan one needs the box configuration each
frame shows. :class:`BoxStateReadout` is a small CNN classifier from an image to one of the 12
states (:data:`~trl_staterep.envs.box_stacking.STATES`), trained by :func:`train_box_readout`
on frames rendered by :class:`~trl_staterep.envs.box_render.BoxStackingRenderer` with their true
states and fresh nuisance per image (wall, table and light colours, box offsets), from one or
more views; its accuracy is measured on held-out rendered frames drawn from another seed.
Decoded images are blurrier than rendered ones, so training blurs a share of the frames
(``blur_sigmas``) and the held-out accuracy is reported on sharp and on blurred frames.

:func:`box_plan_scores` scores read-out state sequences against the plans' true start and goal:
start and goal recognised, the share of consecutive decoded states that are equal or one legal
move apart, and the share of plans whose whole sequence is legal (every step "stay" or one
legal move) and goes from the start to the goal.

Example:
    >>> import torch
    >>> plan = torch.tensor([[3, 1, 0], [2, 1, 1], [1, 1, 2]])
    >>> s = box_plan_scores([plan], starts=[(3, 1, 0)], goals=[(1, 1, 2)])
    >>> s["start_recognised"], s["goal_recognised"], s["legal_step_share"], s["valid_plans"]
    (1.0, 1.0, 1.0, 1.0)
    >>> bad = torch.tensor([[3, 1, 0], [1, 1, 2]])  # two moves in one step
    >>> box_plan_scores([bad], starts=[(3, 1, 0)], goals=[(1, 1, 2)])["legal_step_share"]
    0.0
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from math import nan
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trl_staterep.envs.box_stacking import STATES, state_index, validate_state
from trl_staterep.modules.common import eval_mode
from trl_staterep.validation import check_int, check_number

__all__ = [
    "BoxStateReadout",
    "box_plan_scores",
    "load_box_readout",
    "marginal_move_legal_share",
    "readout_frames",
    "gaussian_blur",
    "save_box_readout",
    "step_kinds",
    "train_box_readout",
]

NUM_STATES = len(STATES)
_STATES_T = torch.tensor(STATES, dtype=torch.int64)


def _as_images(images: torch.Tensor, owner: str) -> torch.Tensor:
    """uint8 ``[N, H, W, 3]`` or float ``[N, 3, H, W]`` in [0, 1] -> float ``[N, 3, H, W]``."""
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"{owner}: images must be a torch.Tensor, got {type(images).__name__}")
    if images.dtype == torch.uint8:
        if images.dim() != 4 or images.shape[-1] != 3:
            raise ValueError(
                f"{owner}: uint8 images must be [N, H, W, 3], got {tuple(images.shape)}"
            )
        return images.permute(0, 3, 1, 2).float() / 255.0
    if not images.is_floating_point() or images.dim() != 4 or images.shape[1] != 3:
        raise ValueError(
            f"{owner}: images must be uint8 [N, H, W, 3] or float [N, 3, H, W] in "
            f"[0, 1], got {images.dtype} {tuple(images.shape)}"
        )
    return images.float()


class BoxStateReadout(nn.Module):
    """CNN from a box-stacking image to logits over the 12 states.

    Three stride-2 conv layers (``width``, ``2 * width``, ``2 * width`` channels, batch norm,
    ReLU), an adaptive average pool to 4x4 (so any image size >= 16 works) and two linear
    layers. :meth:`predict` returns column heights ``[N, 3]``.
    """

    def __init__(self, image_size: int = 32, width: int = 32) -> None:
        super().__init__()
        self.image_size = check_int("image_size", image_size, 16, owner="BoxStateReadout")
        self.width = check_int("width", width, 1, owner="BoxStateReadout")
        w = self.width
        layers: list[nn.Module] = []
        for c_in, c_out in ((3, w), (w, 2 * w), (2 * w, 2 * w)):
            layers += [
                nn.Conv2d(c_in, c_out, 3, stride=2, padding=1),
                nn.BatchNorm2d(c_out),
                nn.ReLU(),
            ]
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(2 * w * 16, 128), nn.ReLU(), nn.Linear(128, NUM_STATES))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = _as_images(images, "BoxStateReadout")
        if x.shape[-2:] != (self.image_size, self.image_size):
            raise ValueError(
                f"BoxStateReadout: images must be {self.image_size}x{self.image_size}"
                f" px, got {tuple(x.shape[-2:])}"
            )
        return self.head(self.features(x))

    @torch.no_grad()
    def predict_proba(self, images: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
        """Class probabilities ``[N, 12]`` (in eval mode; the module's mode is restored)."""
        with eval_mode(self):
            out = [F.softmax(self(images[i : i + chunk]), -1) for i in range(0, len(images), chunk)]
        return torch.cat(out) if out else torch.zeros(0, NUM_STATES)

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """The read-out states ``[N, 3]`` (int64 column heights)."""
        return _STATES_T[self.predict_proba(images).argmax(-1)]


def readout_frames(
    per_state: int,
    *,
    image_size: int = 32,
    views: Sequence[str] = ("front", "left", "right"),
    seed: int = 0,
) -> dict[str, torch.Tensor]:
    """``per_state`` rendered frames of each state from each view, fresh nuisance per image.

    Returns ``{"images": uint8 [N, H, W, 3], "labels": int64 [N] (index in STATES),
    "views": int64 [N] (index in views)}`` with ``N = 12 * len(views) * per_state``; the
    nuisance comes from ``numpy.random.default_rng(seed)``, so a seed gives the same frames.
    """
    from trl_staterep.envs.box_render import VIEWS, BoxStackingRenderer, view_index

    per_state = check_int("per_state", per_state, 1, owner="readout_frames")
    views = [VIEWS[view_index(v)] for v in ([views] if isinstance(views, str) else views)]
    if not views:
        raise ValueError("readout_frames: views must name at least one of " + str(list(VIEWS)))
    labels = torch.arange(NUM_STATES).repeat_interleave(per_state).repeat(len(views))
    view_ids = torch.arange(len(views)).repeat_interleave(NUM_STATES * per_state)
    renderer = BoxStackingRenderer(image_size)
    try:
        images = renderer.render_batch(
            [STATES[i] for i in labels.tolist()],
            [views[v] for v in view_ids.tolist()],
            np.random.default_rng(check_int("seed", seed, 0, owner="readout_frames")),
        )
    finally:
        renderer.close()
    return {"images": torch.from_numpy(images), "labels": labels, "views": view_ids}


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Blur float images ``[N, C, H, W]`` with a Gaussian of ``sigma`` pixels (0: unchanged)."""
    if sigma <= 0:
        return x
    radius = max(1, math.ceil(2 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype)
    k = torch.exp(-(t**2) / (2 * sigma**2))
    k = k / k.sum()
    c = x.shape[1]
    x = F.pad(x, (radius, radius, radius, radius), mode="replicate")
    x = F.conv2d(x, k.view(1, 1, 1, -1).repeat(c, 1, 1, 1), groups=c)
    return F.conv2d(x, k.view(1, 1, -1, 1).repeat(c, 1, 1, 1), groups=c)


def _accuracy(
    model: BoxStateReadout, images: torch.Tensor, labels: torch.Tensor, sigma: float = 0.0
) -> float:
    x = gaussian_blur(_as_images(images, "train_box_readout"), sigma)
    pred = model.predict_proba(x).argmax(-1)
    return float((pred == labels).float().mean())


def train_box_readout(
    *,
    image_size: int = 32,
    views: Sequence[str] = ("front", "left", "right"),
    train_per_state: int = 300,
    test_per_state: int = 50,
    steps: int = 1500,
    batch_size: int = 64,
    lr: float = 1e-3,
    width: int = 32,
    blur_sigmas: Sequence[float] = (0.0, 0.0, 0.5, 1.0, 1.5),
    seed: int = 0,
    test_seed: int | None = None,
) -> tuple[BoxStateReadout, dict[str, Any]]:
    """Train a :class:`BoxStateReadout` on rendered frames and measure it on held-out ones.

    Training frames: :func:`readout_frames` with ``seed``; held-out frames: with ``test_seed``
    (default ``seed + 1_000_000``), so no image is shared. Each training batch is blurred with a
    sigma drawn from ``blur_sigmas`` (decoded images are blurry). Returns the model (eval mode)
    and ``info``: held-out accuracy overall, per view and per state, on sharp frames and blurred
    with sigma 1, the confusion matrix (rows: true state), sizes and wall time.
    """
    owner = "train_box_readout"
    steps = check_int("steps", steps, 1, owner=owner)
    batch_size = check_int("batch_size", batch_size, 1, owner=owner)
    lr = check_number("lr", lr, 0.0, owner=owner)
    seed = check_int("seed", seed, 0, owner=owner)
    test_seed = (
        seed + 1_000_000 if test_seed is None else check_int("test_seed", test_seed, 0, owner=owner)
    )
    if test_seed == seed:
        raise ValueError(
            f"{owner}: test_seed must differ from seed ({seed}): held-out frames "
            "need their own nuisance"
        )
    sigmas = [float(s) for s in blur_sigmas]
    if not sigmas or any(not math.isfinite(s) or s < 0 for s in sigmas):
        raise ValueError(
            f"{owner}: blur_sigmas must be a non-empty list of numbers >= 0, got "
            f"{list(blur_sigmas)}"
        )
    t0 = time.perf_counter()
    train = readout_frames(train_per_state, image_size=image_size, views=views, seed=seed)
    test = readout_frames(test_per_state, image_size=image_size, views=views, seed=test_seed)
    render_s = time.perf_counter() - t0
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = BoxStateReadout(image_size, width)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    x_all = _as_images(train["images"], owner)
    y_all = train["labels"]
    model.train()
    losses = []
    with torch.enable_grad():
        for step in range(steps):
            idx = torch.randint(len(y_all), (batch_size,), generator=gen)
            sigma = sigmas[int(torch.randint(len(sigmas), (1,), generator=gen))]
            loss = F.cross_entropy(model(gaussian_blur(x_all[idx], sigma)), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step % 100 == 0 or step == steps - 1:
                losses.append(float(loss.detach()))
    model.eval()
    pred = model.predict_proba(_as_images(test["images"], owner)).argmax(-1)
    correct = (pred == test["labels"]).float()
    views_list = [str(v) for v in ([views] if isinstance(views, str) else views)]
    confusion = torch.zeros(NUM_STATES, NUM_STATES, dtype=torch.int64)
    confusion.index_put_((test["labels"], pred), torch.ones_like(pred), accumulate=True)
    info = {
        "image_size": int(image_size),
        "views": views_list,
        "width": int(width),
        "train_frames": len(y_all),
        "test_frames": len(test["labels"]),
        "train_seed": seed,
        "test_seed": test_seed,
        "steps": steps,
        "batch_size": batch_size,
        "lr": lr,
        "blur_sigmas": sigmas,
        "test_accuracy": float(correct.mean()),
        "test_accuracy_blur1": _accuracy(model, test["images"], test["labels"], 1.0),
        "test_accuracy_per_view": {
            v: float(correct[test["views"] == i].mean()) for i, v in enumerate(views_list)
        },
        "test_accuracy_per_state": {
            str(STATES[s]): float(correct[test["labels"] == s].mean()) for s in range(NUM_STATES)
        },
        "confusion": confusion.tolist(),
        "loss_curve": losses,
        "render_s": render_s,
        "wall_time_s": time.perf_counter() - t0,
    }
    return model, info


def save_box_readout(path: str | Path, model: BoxStateReadout, info: dict[str, Any]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(
        {
            "state_dict": model.state_dict(),
            "image_size": model.image_size,
            "width": model.width,
            "info": info,
        },
        tmp,
    )
    tmp.replace(path)


def load_box_readout(path: str | Path) -> tuple[BoxStateReadout, dict[str, Any]]:
    blob = torch.load(Path(path), weights_only=False)
    model = BoxStateReadout(blob["image_size"], blob["width"])
    model.load_state_dict(blob["state_dict"])
    return model.eval(), blob["info"]


def step_kinds(states: torch.Tensor | Sequence[Sequence[int]]) -> list[str]:
    """Each consecutive pair of a state sequence: ``"stay"``, ``"move"`` (one legal move) or
    ``"illegal"`` (two or more moves apart).

    Example:
        >>> step_kinds([(3, 1, 0), (3, 1, 0), (2, 1, 1), (0, 1, 3)])
        ['stay', 'move', 'illegal']
    """
    from trl_staterep.data.box_sequences import move_distance

    seq = [
        validate_state(s, f"states[{i}]")
        for i, s in enumerate(states.tolist() if isinstance(states, torch.Tensor) else states)
    ]
    out = []
    for a, b in zip(seq[:-1], seq[1:], strict=True):
        d = move_distance(a, b)
        out.append("stay" if d == 0 else "move" if d == 1 else "illegal")
    return out


def marginal_move_legal_share(states: Sequence[Sequence[int]] | torch.Tensor) -> float:
    """Chance level of ``move_legal_share`` given how often each state occurs in ``states``.

    Over all ordered pairs of entries of ``states`` that show *different* states, the share
    one legal move apart: what steps between frames drawn at random from the same pool of
    read-out states would score (NaN if every entry is the same state). Plans whose frames
    all look alike (e.g. blurred flat configurations, which are neighbours of each other)
    score high on legality without moving through the state graph; this says how high.

    Example:
        >>> marginal_move_legal_share([(3, 1, 0), (2, 1, 1)])
        1.0
        >>> marginal_move_legal_share([(3, 1, 0), (1, 1, 2), (1, 1, 2)])
        0.0
    """
    from trl_staterep.data.box_sequences import move_distance

    seq = states.tolist() if isinstance(states, torch.Tensor) else states
    counts = np.bincount([state_index(s) for s in seq], minlength=NUM_STATES).astype(float)
    adjacent = np.array([[move_distance(a, b) == 1 for b in STATES] for a in STATES], float)
    different = 1.0 - np.eye(NUM_STATES)
    pairs = counts @ different @ counts
    return float(counts @ adjacent @ counts / pairs) if pairs > 0 else nan


def box_plan_scores(
    plans: Sequence[torch.Tensor | Sequence[Sequence[int]]],
    starts: Sequence[Sequence[int]] | torch.Tensor,
    goals: Sequence[Sequence[int]] | torch.Tensor,
    expert: Sequence[torch.Tensor | Sequence[Sequence[int]]] | None = None,
) -> dict[str, Any]:
    """Score read-out state sequences (one per plan, ``[T_i, 3]``) against their start and goal.

    Returns means over plans (or over all steps where named): ``start_recognised`` (the first
    state is the start), ``goal_recognised`` (the last is the goal), ``legal_step_share`` (steps,
    pooled over plans, that stay or make one legal move), ``stay_step_share``,
    ``all_legal_plans`` (every step legal), ``valid_plans`` (all legal, from the start to the
    goal), ``move_legal_share`` (of the steps that change the state, the share that are one
    legal move; NaN if none does), ``move_legal_share_marginal`` (its chance level given the
    plans' pooled states, :func:`marginal_move_legal_share`), ``ends_recognised`` (start and goal
    both),
    ``valid_given_ends`` (valid plans among those whose start and goal are recognised; NaN if
    none is), with ``expert`` (the true state sequences, same lengths) ``expert_state_match``
    (the share of frames whose state equals the expert's at that step), and per-plan lists.
    """
    owner = "box_plan_scores"
    starts = [
        validate_state(s, f"starts[{i}]")
        for i, s in enumerate(starts.tolist() if isinstance(starts, torch.Tensor) else starts)
    ]
    goals = [
        validate_state(g, f"goals[{i}]")
        for i, g in enumerate(goals.tolist() if isinstance(goals, torch.Tensor) else goals)
    ]
    if not (len(plans) == len(starts) == len(goals)) or not plans:
        raise ValueError(
            f"{owner}: plans, starts and goals must be non-empty and of one length, "
            f"got {len(plans)}, {len(starts)}, {len(goals)}"
        )
    if expert is not None and len(expert) != len(plans):
        raise ValueError(
            f"{owner}: expert must hold one state sequence per plan ({len(plans)}), "
            f"got {len(expert)}"
        )
    per_plan = {"start": [], "goal": [], "all_legal": [], "valid": [], "kinds": [], "match": []}
    for i, plan in enumerate(plans):
        seq = [
            tuple(int(h) for h in s)
            for s in (plan.tolist() if isinstance(plan, torch.Tensor) else plan)
        ]
        if len(seq) < 2:
            raise ValueError(f"{owner}: plans[{i}] must hold at least 2 states, got {len(seq)}")
        kinds = step_kinds(seq)
        per_plan["kinds"].append(kinds)
        per_plan["start"].append(seq[0] == starts[i])
        per_plan["goal"].append(seq[-1] == goals[i])
        per_plan["all_legal"].append("illegal" not in kinds)
        per_plan["valid"].append(
            per_plan["all_legal"][-1] and per_plan["start"][-1] and per_plan["goal"][-1]
        )
        if expert is not None:
            ex = [
                tuple(int(h) for h in s)
                for s in (expert[i].tolist() if isinstance(expert[i], torch.Tensor) else expert[i])
            ]
            if len(ex) != len(seq):
                raise ValueError(
                    f"{owner}: expert[{i}] has {len(ex)} states, plans[{i}] "
                    f"{len(seq)}; they must be of one length"
                )
            per_plan["match"].append(float(np.mean([a == b for a, b in zip(seq, ex, strict=True)])))
    steps = [k for ks in per_plan["kinds"] for k in ks]
    changes = [k for k in steps if k != "stay"]
    ends = [a and b for a, b in zip(per_plan["start"], per_plan["goal"], strict=True)]
    out: dict[str, Any] = {
        "plans": len(plans),
        "steps": len(steps),
        "start_recognised": float(np.mean(per_plan["start"])),
        "goal_recognised": float(np.mean(per_plan["goal"])),
        "legal_step_share": float(np.mean([k != "illegal" for k in steps])),
        "stay_step_share": float(np.mean([k == "stay" for k in steps])),
        "all_legal_plans": float(np.mean(per_plan["all_legal"])),
        "valid_plans": float(np.mean(per_plan["valid"])),
        "ends_recognised": float(np.mean(ends)),
        "move_legal_share_marginal": marginal_move_legal_share(
            [s for p in plans for s in (p.tolist() if isinstance(p, torch.Tensor) else p)]
        ),
        # A plan that stays in one state is "all legal"; these two leave the stays out.
        "move_legal_share": float(np.mean([k == "move" for k in changes])) if changes else nan,
        "valid_given_ends": (
            float(np.mean([v for v, e in zip(per_plan["valid"], ends, strict=True) if e]))
            if any(ends)
            else nan
        ),
        "per_plan": {k: v for k, v in per_plan.items() if v or k != "match"},
    }
    if expert is not None:
        out["expert_state_match"] = float(np.mean(per_plan["match"]))
    return out
