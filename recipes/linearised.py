"""Write-up 000's study on PointMassPush (and KukaGrasp from three cameras): linearised latents.

Stages (``stages=[...]`` picks a subset; each later stage trains or loads what it needs):

1. **data** -- scripted-expert trajectories (8-D states and ``data.image_size`` pixels), a
   training set and a held-out set reset from disjoint seeds, generated once under
   ``data.root`` and reused.
2. **sweep** -- held-out interpolation-reconstruction error of linearised state models over
   ``sweep.latent_dims`` x ``sweep.seeds`` (write-up: 5+ latents needed for intrinsic dim 4).
3. **models** -- the encoders the evaluations share, each trained by ``train_encoder`` in
   ``<run>/models/<name>``: the linearised VAE (``LinearisedVAELoss``, Algorithm 1) and a
   plain VAE of the same architecture, on states (MLP) and on pixels (conv), plus the slerp
   variants. A model is named ``<input>-<loss>-lat<d>-<method>-seed<s>``.
4. **progress** -- distance to the goal along held-out expert trajectories for the
   linearised and plain models, raw pixels and the true positions: Spearman correlation
   with the remaining steps and the share of falling steps, with the curves.
5. **interpolation** -- lerp against slerp (models trained with either, decoded with
   either) and the distribution of latent norms (the thin-shell argument).
6. **plans** -- decoded interpolations between held-out start and goal frames beside the
   expert's frames; position error against the expert path and the share of block moves
   without contact, for state and image models and a raw state-space lerp. With
   ``train.frame_decoder_steps > 0`` the image models' lerps are also decoded by a decoder
   fitted to the frozen encoder's codes of real frames (rows ``...+framedec``; issue 13 item 4).
   Two more item-4 levers act on the linearised image model itself:
   ``train.self_reconstruction_weight`` (every window frame also reconstructed from its own
   code) and ``train.warm_start=vae_pixels`` (its training starts from the plain image VAE's
   weights, which is then trained first); ``train.freeze_encoder_after`` (from that step on
   only its decoder trains: a decoder-only tail, e.g. after ``train.interpolation_weight``
   has faded the decoded-lerp term out).
7. **rl** -- PPO (``train_ppo``) on PointMassPush with the state + goal (and, with
   ``rl.policy_input=relative``, block - mass and goal - block) as policy input under the
   rewards of ``rl.rewards``: ``LatentDistanceReward`` potential-based, its negative-distance
   form, the sparse reward, the true dense distance, the latent term added to the sparse
   reward (``sparse+latent_*``) and our pushing shaping (``push``, a known-solvable
   reference); success and return curves, latent against true progress per episode (is the
   latent reward exploited?) and episode strips. The latent reward comes from the
   linearised state model (``rl.reward_model=state``: the 8-D state against the goal state)
   or the image model (``pixels``: the frame against the goal image).
8. **kuka** (Part 2, not in the default list; ``preset=kuka``) -- KukaGrasp scripted grasps
   rendered from the env's ``views`` (two fixed shoulder cameras and one on the gripper),
   a linearised VAE and a plain VAE shared by the views, and per view on held-out episodes
   (unseen object arrangements): progress correlation of each model and of pixel distance,
   the decoded lerp plan's error against the real frames, and plan strips.
9. **multitask** (Part 2, item 7; ``preset=multitask``) -- one linearised VAE trained on
   PointMassPush, KukaGrasp (all views) and box-stacking move sequences
   (``trl_staterep.data.box_sequences``) together, each batch holding windows of every task
   (``trl_staterep.training.MixedData``), against each task's single-task linearised
   model: per task and view, progress correlation, decoded-plan error and plan strips.
10. **report** -- ``summary.json``, ``report.md`` (of every stage the run folder holds:
   ``stages=[report]`` re-renders a finished run's); every figure a PNG in ``<run>/media`` and
   logged to wandb (offline by default) through ``RunLogger``.

Examples::

    python recipes/linearised.py                    # the default run
    python recipes/linearised.py preset=quick       # minutes, end to end (a smoke test)
    python recipes/linearised.py stages=[data,models,sweep] sweep.seeds=[0,1,2,3,4]
    python recipes/linearised.py preset=kuka        # Part 2: KukaGrasp from three cameras
    python recipes/linearised.py preset=multitask   # Part 2: one model across three tasks
    python recipes/linearised.py preset=rl          # item 5: PPO under 7 rewards, 150k frames

Resume: run the same command again. Finished stages are read from ``<run>/stages/*.json``,
finished sweep and RL cells from their own JSON, half-trained encoders continue from their
``train_encoder`` checkpoints and PPO runs from ``ppo_last.pt``.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
import uuid
import warnings
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from trl_staterep.configs import as_list, check_like_defaults, yaml_defaults
from trl_staterep.data import point_mass_trajectories
from trl_staterep.envs.point_mass import BLOCK_COLOR, GOAL_COLOR, MASS_COLOR
from trl_staterep.eval import progress_correlation
from trl_staterep.eval.linearised import (
    contact_free_moves,
    distance_curves,
    locate_objects,
    norm_statistics,
    plan_state_error,
    positions,
    push_count,
)
from trl_staterep.loggers import (
    RunLogger,
    check_logger,
    code_version,
    keep_hydra_files,
    restore_hydra_files,
)
from trl_staterep.modules import build_decoder, build_encoder, load_decoder, load_encoder
from trl_staterep.modules.checkpoint import read_checkpoint
from trl_staterep.objectives import LinearisedVAELoss
from trl_staterep.objectives.linearised import fit_frame_decoder, warm_start_weights
from trl_staterep.planning.interpolation import decode_path, interpolate
from trl_staterep.training import (
    FrameData,
    MixedData,
    WindowData,
    check_optimizer,
    encoder_config,
    make_loss,
    train_encoder,
)
from trl_staterep.transforms.image import to_float_chw
from trl_staterep.validation import as_config_error, check_int

CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "linearised"
STAGES = (
    "data",
    "sweep",
    "models",
    "progress",
    "interpolation",
    "plans",
    "rl",
    "kuka",
    "multitask",
    "report",
)
# Rewards of the RL stage (parse_reward): an env reward alone, the latent term alone (it
# replaces the env reward), or "<env reward>+<latent form>" (the term added to it).
BASE_REWARDS = ("sparse", "dense", "push")
LATENT_REWARDS = ("latent_potential", "latent_distance")
REWARDS = (
    "latent_potential",
    "latent_distance",
    "sparse",
    "dense",
    "sparse+latent_potential",
    "sparse+latent_distance",
    "push",
)
REWARD_LABELS = {
    "latent_potential": "latent, potential-based",
    "latent_distance": "latent, -distance",
    "sparse": "sparse",
    "dense": "true dense distance",
    "push": "push shaping (ours)",
}
POLICY_INPUTS = ("state_goal", "relative")
PUSH_TARGETS = ("block", "behind")
# Write-up 000's reconstruction loss through the interpolation by latent size (read off its
# figure, ../shared/reference/results.md); its units are not stated.
WRITEUP_SWEEP = {2: 0.066, 4: 0.040, 5: 0.033, 6: 0.033, 8: 0.033, 12: 0.0285, 16: 0.0285}
# The policy's input: the 8-D state and the goal.
POLICY_KEY = "policy_obs"


# ============================================================================ helpers
def _write_json(path: Path, payload: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    tmp.write_text(json.dumps(payload, indent=2, default=_json_default))
    os.replace(tmp, path)


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text()) if path.is_file() else None


def _nanmean(values: list[float]) -> float:
    v = np.asarray(values, dtype=float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


# ============================================================================ settings
# What a stored stage, model or cell was made with: the config keys its numbers depend on.
# A run folder holds one study: a rerun there with other values of these is refused (another
# run_name, or a fresh hydra.run.dir, for the new settings), the same values reuse what is
# stored (resume). Keys that change no number (where to log, threads, which stages, the
# dataset folders) are in none of them.
_NEUTRAL = ("data.root", "kuka.root", "kuka.workers", "multitask.box.root")
_STATE_TRAIN = tuple(
    f"train.{k}"
    for k in (
        "steps_state",
        "batch_size",
        "num_intermediate",
        "endpoint_window",
        "lr",
        "state_width",
        "vae_beta",
    )
)
_FRAME_DECODER = ("train.frame_decoder_steps", "train.frame_decoder_models")
_TEST_DATA = ("data.test_trajectories", "data.test_seed")  # not in a model's training data
_CORE = ("data", "train", "latent", "slerp_pixels", "seed")
STAGE_SETTINGS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # stage: (keys it depends on, keys under them it does not)
    "data": (("data",), ()),
    "sweep": (("data", *_STATE_TRAIN, "sweep"), ()),
    "models": (_CORE, _FRAME_DECODER),
    "progress": ((*_CORE, "progress_eval", "plans.move_tolerance"), _FRAME_DECODER),
    "interpolation": ((*_CORE, "sweep.eval_windows", "progress_eval.trajectories"), _FRAME_DECODER),
    "plans": ((*_CORE, "plans"), ()),
    "rl": ((*_CORE, "rl"), _FRAME_DECODER),
    "kuka": (("kuka", "seed", "plans.strip_frames"), ()),
    "multitask": (
        (*_CORE, "kuka", "multitask", "progress_eval", "plans"),
        _FRAME_DECODER,
    ),
}


class SettingsMismatch(ValueError):
    """A stored stage, model or cell of the run folder was made with other settings."""


def select_settings(
    cfg: DictConfig, keys: tuple[str, ...] | list[str], exclude: tuple[str, ...] = ()
) -> dict:
    """``{dotted key: resolved value}`` of ``keys`` (whole sections flattened to their leaves),
    without ``exclude`` and the keys that change no result (:data:`_NEUTRAL`)."""
    out: dict[str, Any] = {}

    def add(key: str, value: Any) -> None:
        if key in _NEUTRAL or key in exclude:
            return
        if isinstance(value, dict) and value:
            for k, v in value.items():
                add(f"{key}.{k}", v)
        else:
            out[key] = value

    for key in keys:
        node = OmegaConf.select(cfg, key)
        add(key, OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node)
    return out


def stage_settings(cfg: DictConfig, name: str) -> dict:
    """The settings stage ``name``'s stored result depends on (:data:`STAGE_SETTINGS`)."""
    keys, exclude = STAGE_SETTINGS[name]
    return select_settings(cfg, keys, exclude)


def settings_diff(stored: dict, requested: dict) -> list[str]:
    """``"key: stored X, requested Y"`` for every key whose value differs (or is only in one)."""
    missing = object()
    out = []
    for k in sorted(set(stored) | set(requested)):
        a, b = stored.get(k, missing), requested.get(k, missing)
        if a != b:
            show = lambda v: "(not recorded)" if v is missing else repr(v)  # noqa: E731
            out.append(f"{k}: stored {show(a)}, requested {show(b)}")
    return out


_RUN_FOLDER_HINT = (
    "A run folder holds one study: use another run_name (or a fresh hydra.run.dir) "
    "for these settings, or delete what was made with the old ones."
)


def check_stored_settings(
    what: str, path: Path, stored: dict | None, requested: dict, hint: str = _RUN_FOLDER_HINT
) -> None:
    """Refuse reusing ``what`` (stored at ``path``) made with other settings than ``requested``.

    ``stored`` is ``None`` for a file written before settings were recorded: reused as it is,
    with a warning (its settings cannot be checked). ``hint`` says what to do instead.
    """
    if stored is None:
        warnings.warn(
            f"linearised: {what} in {path} records no settings (written by an older version); "
            "reused without checking that it was made with this config",
            stacklevel=2,
        )
        return
    diff = settings_diff(stored, requested)
    if diff:
        raise SettingsMismatch(
            f"linearised: {what} in {path} was made with other settings ({'; '.join(diff)}). "
            + hint
        )


# The list settings, each read through ``as_list`` (a single value is a one-element list, as
# check_like_defaults lets it be): {key: as_list options}. Repeats are kept (the checks below
# refuse those they must), so only the single-value form changes what a setting means.
_LIST_SETTINGS: dict[str, dict] = {
    "stages": {"allowed": STAGES},
    "rl.rewards": {"kind": str},
    "rl.seeds": {},
    "rl.hidden_sizes": {"minimum": 1},
    "sweep.latent_dims": {"minimum": 1},
    "sweep.seeds": {},
    "train.frame_decoder_models": {"kind": str, "empty_ok": True},
    "train.key_colours": {"kind": str},  # or null
    "kuka.views": {"kind": str},
    "multitask.seeds": {},
    "multitask.tasks": {"kind": str},
    "multitask.batch_per_task": {"minimum": 1},
    "multitask.box.views": {"kind": str},
    "multitask.box.readout.blur_sigmas": {"kind": float},
}


# The int counts and seeds of the config: {key: the least value a stage can use}. Shown
# counts (curves, strips, strip episodes) may be 0 (none drawn); sizes the stages' own config
# objects check (widths, latents, steps, PPO's) are left to check_stage_objects.
_COUNT_SETTINGS: dict[str, int] = {
    "seed": 0,
    "data.train_trajectories": 1,
    "data.test_trajectories": 1,
    "data.train_seed": 0,
    "data.test_seed": 0,
    "data.max_steps": 1,
    "train.batch_size": 1,
    "train.pixel_batch_size": 1,
    "train.num_intermediate": 1,
    "train.endpoint_window": 1,
    "sweep.eval_windows": 1,
    "progress_eval.trajectories": 1,
    "progress_eval.curves": 0,
    "plans.trajectories": 1,
    "plans.strips": 0,
    "plans.strip_frames": 2,
    "rl.max_episode_steps": 1,
    "rl.eval_every": 1,
    "rl.eval_episodes": 1,
    "rl.final_episodes": 1,
    "rl.strip_episodes": 0,
    "rl.strip_frames": 1,
    "kuka.num_objects": 1,
    "kuka.train_episodes": 1,
    "kuka.test_episodes": 1,
    "kuka.train_seed": 0,
    "kuka.test_seed": 0,
    "kuka.workers": 1,
    "kuka.batch_size": 1,
    "kuka.num_intermediate": 1,
    "kuka.endpoint_window": 1,
    "kuka.curves": 0,
    "kuka.strips": 0,
    "multitask.num_intermediate": 1,
    "multitask.curves": 0,
    "multitask.strips": 0,
    "multitask.box.train_sequences": 1,
    "multitask.box.test_sequences": 1,
    "multitask.box.train_seed": 0,
    "multitask.box.test_seed": 0,
    "multitask.box.batch_size": 1,
    "multitask.box.num_intermediate": 1,
    "multitask.box.endpoint_window": 1,
    "multitask.box.readout.train_per_state": 1,
    "multitask.box.readout.test_per_state": 1,
    "multitask.box.readout.batch_size": 1,
    "multitask.box.readout.seed": 0,
}


def read_lists(cfg: DictConfig) -> None:
    """Set every list setting of ``cfg`` (``_LIST_SETTINGS``) to its ``as_list`` value in place,
    so ``rl.seeds=0`` is ``[0]`` and ``stages=data`` ``[data]`` wherever the stages read them."""
    for key, opts in _LIST_SETTINGS.items():
        value = OmegaConf.select(cfg, key)
        if value is None and key == "train.key_colours":
            continue
        items = as_list(value, key, owner="linearised", unique=False, **opts)
        OmegaConf.update(cfg, key, items, merge=False)


def check_config(cfg: DictConfig) -> None:
    """Refuse unknown stages and rewards, values not of their defaults' kind (``seed=abc``) and
    sizes the stages cannot use, before anything runs; a list setting given one value is read
    as a list of it (``read_lists``)."""
    check_like_defaults(cfg, yaml_defaults(CONFIG_DIR), owner="linearised")
    read_lists(cfg)  # unknown stages and empty lists are refused there
    check_logger(cfg.logger)  # backends and mode
    for r in cfg.rl.rewards:
        try:
            parse_reward(r)
        except ValueError as err:
            raise ValueError(f"rl.rewards: {err}") from None
    if cfg.rl.get("policy_input", "state_goal") not in POLICY_INPUTS:
        raise ValueError(
            f"rl.policy_input must be one of {list(POLICY_INPUTS)}, got {cfg.rl.policy_input!r}"
        )
    if cfg.rl.get("push_target", "block") not in PUSH_TARGETS:
        raise ValueError(
            f"rl.push_target must be one of {list(PUSH_TARGETS)}, got {cfg.rl.push_target!r}"
        )
    pg = cfg.rl.get("potential_gamma", 1.0)
    if isinstance(pg, bool) or not isinstance(pg, (int, float)) or not 0.0 < pg <= 1.0:
        raise ValueError(f"rl.potential_gamma must be a number in (0, 1], got {pg!r}")
    n = cfg.rl.get("num_envs", 1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"rl.num_envs must be an int >= 1, got {n!r}")
    # Counts and seeds: a negative count would be a Python slice (``zs[:-2]``), a negative
    # seed is refused by gymnasium only inside a stage.
    for key, lowest in _COUNT_SETTINGS.items():
        check_int(key, OmegaConf.select(cfg, key), lowest)
    if cfg.rl.reward_model not in ("state", "pixels"):
        raise ValueError(
            f"rl.reward_model must be 'state' or 'pixels', got {cfg.rl.reward_model!r}"
        )
    if not list(cfg.rl.seeds):
        raise ValueError("rl.seeds must not be empty")
    tr = cfg.train
    colours = tr.get("key_colours")
    if colours is not None and (
        not OmegaConf.is_list(colours)
        or not colours
        or any(str(c) not in KEY_COLOURS for c in colours)
    ):
        raise ValueError(
            f"train.key_colours must be a non-empty list of {list(KEY_COLOURS)} (or null), got {colours!r}"
        )
    fd = tr.get("frame_decoder_steps")
    if isinstance(fd, bool) or not isinstance(fd, int) or fd < 0:
        raise ValueError(f"train.frame_decoder_steps must be an int >= 0 (0: off), got {fd!r}")
    w = tr.get("self_reconstruction_weight")
    if w is not None and (
        isinstance(w, bool) or not isinstance(w, (int, float)) or not w >= 0 or not math.isfinite(w)
    ):
        raise ValueError(
            f"train.self_reconstruction_weight must be a number >= 0 (or null: off), got {w!r}"
        )
    itd = tr.get("interpolation_trains_decoder")
    if itd is not None and not isinstance(itd, bool):
        raise ValueError(
            f"train.interpolation_trains_decoder must be true, false or null, got {itd!r}"
        )
    if itd is False and not (w or 0) > 0:
        raise ValueError(
            "train.interpolation_trains_decoder=false needs train.self_reconstruction_weight > 0"
        )
    fe = tr.get("freeze_encoder_after")
    if fe is not None and (isinstance(fe, bool) or not isinstance(fe, int) or fe < 0):
        raise ValueError(
            f"train.freeze_encoder_after must be an int >= 0 (an optimiser step) or null (off), "
            f"got {fe!r}"
        )
    ws = tr.get("warm_start")
    if ws is not None and not isinstance(ws, str):
        raise ValueError(
            f"train.warm_start must be null, 'vae_pixels' or the path of an encoder.pt, got {ws!r}"
        )
    roles = ("lin_pixels", "vae_pixels", "lin_pixels_slerp")
    bad_roles = [r for r in tr.get("frame_decoder_models") or [] if r not in roles]
    if bad_roles:
        raise ValueError(
            f"train.frame_decoder_models: unknown {bad_roles}; choose from {list(roles)}"
        )
    check_stage_objects(cfg)
    if "kuka" in cfg.stages:
        from trl_staterep.envs.kuka import VIEWS

        views = list(cfg.kuka.views)
        if not views or any(v not in VIEWS for v in views) or len(set(views)) != len(views):
            raise ValueError(f"kuka.views must be distinct names from {list(VIEWS)}, got {views}")
    if "multitask" in cfg.stages:
        check_multitask_config(cfg)


def _refuse_as(keys: dict[str, str], build) -> None:
    """Call ``build`` (a stage's own config object or check) and re-raise its ``ValueError``
    naming the config keys: those of ``keys`` (``{field the message may name: config key}``)
    whose fields the message names, else all of them."""
    try:
        build()
    except ValueError as err:
        raise as_config_error(err, keys) from None


def check_stage_objects(cfg: DictConfig) -> None:
    """Build the config objects the stages build (PPOConfig, the encoders' EncoderConfig, the
    optimiser) from ``cfg``, so a size or rate they refuse is refused before anything runs,
    with its config key; their own checks decide, none are repeated here."""
    from trl_staterep.rl.ppo import PPOConfig

    if "rl" in cfg.stages:
        ppo = OmegaConf.to_container(cfg.rl.ppo, resolve=True)
        run = {**ppo, "seed": 0, "success_threshold": None, "device": str(cfg.device)}
        _refuse_as({k: f"rl.ppo.{k}" for k in ppo}, lambda: PPOConfig.from_dict(run))
    # Encoders: (latent key, width key, norm key, image-size key; None: an 8-D state MLP)
    nets = [
        ("latent.state", "train.state_width", None, None),
        ("latent.pixels", "train.pixel_width", "train.pixel_norm", "data.image_size"),
    ]
    lrs, steps = ["train.lr"], ["train.steps_state", "train.steps_pixels", "sweep.eval_windows"]
    if "kuka" in cfg.stages:
        nets.append(("kuka.latent", "kuka.width", "kuka.pixel_norm", "kuka.image_size"))
        lrs.append("kuka.lr")
        steps.append("kuka.steps")
    if "multitask" in cfg.stages:
        nets += [
            ("multitask.latent", "multitask.width", "multitask.pixel_norm", "data.image_size"),
            (
                "multitask.latent",
                "multitask.box.width",
                "multitask.box.pixel_norm",
                "data.image_size",
            ),
        ]
        lrs += ["multitask.lr", "multitask.box.lr"]
        steps += ["multitask.steps", "multitask.box.steps"]
    for key in steps:
        _refuse_as({key: key}, lambda key=key: check_int(key, OmegaConf.select(cfg, key), 1))
    for key in lrs:
        check_optimizer({"name": "adam", "lr": float(OmegaConf.select(cfg, key))}, {"lr": key})
    latents = [(k, OmegaConf.select(cfg, k)) for k in ("latent.state",)] + [
        ("sweep.latent_dims", d) for d in cfg.sweep.latent_dims
    ]
    for latent_key, width_key, norm_key, image_key in nets:
        width = OmegaConf.select(cfg, width_key)
        norm = OmegaConf.select(cfg, norm_key) if norm_key else None
        fields = (
            {"image_size": OmegaConf.select(cfg, image_key), "channels": 3}
            if image_key
            else {"input_dim": 8}
        )
        keys = {"latent_dim": latent_key, "width": width_key, "decoder_width": width_key}
        if norm_key:
            keys["norm"] = norm_key
        if image_key:
            keys["image_size"] = image_key
        todo = latents if image_key is None else [(latent_key, OmegaConf.select(cfg, latent_key))]
        for lk, latent in todo:
            spec = {
                "family": "auto",
                "latent_dim": latent,
                "stochastic": False,
                "width": width,
                "decoder_width": width,
                **({"norm": str(norm)} if norm else {}),
            }
            _refuse_as(
                {**keys, "latent_dim": lk},
                lambda spec=spec, fields=fields: encoder_config(spec, fields),
            )


class Study:
    """The run's shared state: config, folders, datasets, logger and the models trained so far."""

    def __init__(self, cfg: DictConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.stage_dir = run_dir / "stages"
        self.stage_dir.mkdir(parents=True, exist_ok=True)
        self.resolved = OmegaConf.to_container(cfg, resolve=True)
        self.logger = RunLogger(
            run_dir,
            cfg.run_name,
            backends=list(cfg.logger.backends),
            project=cfg.logger.project,
            mode=cfg.logger.mode,
            config=self.resolved,
            group=cfg.logger.group or cfg.run_name,
        )
        self._models: dict[str, tuple] = {}
        self._data: dict[str, TensorDict] | None = None
        self._kuka: dict[str, dict] | None = None
        self._box: dict[str, dict] | None = None
        self.timings: dict[str, float] = {}

    # ------------------------------------------------------------------ data
    def dataset_path(self, split: str) -> Path:
        d = self.cfg.data
        n = d.train_trajectories if split == "train" else d.test_trajectories
        seed = d.train_seed if split == "train" else d.test_seed
        return Path(str(d.root)) / f"{split}_{d.image_size}px_{n}_seed{seed}_max{d.max_steps}"

    def data(self) -> dict[str, TensorDict]:
        if self._data is None:
            d = self.cfg.data
            out = {}
            for split in ("train", "test"):
                n = d.train_trajectories if split == "train" else d.test_trajectories
                seed = d.train_seed if split == "train" else d.test_seed
                out[split] = point_mass_trajectories(
                    self.dataset_path(split),
                    int(n),
                    image_size=int(d.image_size),
                    seed=int(seed),
                    max_steps=int(d.max_steps),
                    progress=bool(self.cfg.progress),
                )
            overlap = set(out["train"]["seed"].tolist()) & set(out["test"]["seed"].tolist())
            if overlap:
                raise ValueError(
                    f"data.test_seed={d.test_seed}: held-out episodes reuse training reset seeds "
                    f"{sorted(overlap)[:5]}; choose a test_seed beyond the training seeds"
                )
            self._data = out
        return self._data

    def trajectories(self, split: str, n: int | None = None) -> list[dict[str, torch.Tensor]]:
        """Valid frames of the first ``n`` trajectories: states [L, 8], uint8 pixels [L, H, W, 3]."""
        td = self.data()[split]
        lengths = td["length"].tolist()
        n = len(lengths) if n is None else min(n, len(lengths))
        return [
            {
                "states": td["observation"][i, : lengths[i]].float(),
                "pixels": torch.as_tensor(td["pixels"][i, : lengths[i]]),
            }
            for i in range(n)
        ]

    # ------------------------------------------------------------------ models
    def model(self, spec: ModelSpec) -> tuple[torch.nn.Module, torch.nn.Module, dict]:
        """The encoder and decoder of ``spec``: loaded when trained, else trained (resumably)."""
        if spec.name in self._models:
            return self._models[spec.name]
        folder = self.run_dir / "models" / spec.name
        info_path = folder / "model.json"
        info = _read_json(info_path)
        settings = model_settings(self.cfg, spec)
        if info is not None and (folder / "encoder.pt").is_file():
            check_stored_settings(f"model {spec.name}", info_path, info.get("settings"), settings)
            enc, dec = load_encoder(folder / "encoder.pt"), load_decoder(folder / "encoder.pt")
        else:
            enc, dec, info = self._train(spec, folder)
            info["settings"] = settings
            _write_json(info_path, info)
        enc.eval().requires_grad_(False)
        dec.eval().requires_grad_(False)
        self._models[spec.name] = (enc, dec, info)
        return self._models[spec.name]

    def _train(self, spec: ModelSpec, folder: Path):
        cfg, tr = self.cfg, self.cfg.train
        data = None
        if spec.task.startswith("multitask"):
            # Part 2, item 7: one linearised model on every task, each with its own windows.
            if spec.loss != "linearised" or spec.input != "pixels":
                raise ValueError(f"{spec.name}: the multitask models are linearised image models")
            data, tr = multitask_training_data(self, spec), self.cfg.multitask
            width, steps = int(tr.width), int(tr.steps)
        elif spec.task in ("kuka", "box"):
            # Part 2: one task's image models shared by its views (sized by ``kuka.*`` or
            # ``multitask.box.*``).
            train, tr = task_training_trajectories(self, spec.task), task_config(cfg, spec.task)
            batch, width, steps = int(tr.batch_size), int(tr.width), int(tr.steps)
        else:
            train = self.data()["train"]
            batch = int(tr.batch_size if spec.input == "state" else tr.pixel_batch_size)
            width = int(tr.state_width if spec.input == "state" else tr.pixel_width)
            steps = int(tr.steps_state if spec.input == "state" else tr.steps_pixels)
        key = spec.key
        torch.manual_seed(spec.seed)
        pixel_loss = pixel_loss_options(tr) if spec.input == "pixels" else {}
        if data is not None:
            model = {
                "loss": "linearised",
                "method": spec.method,
                "deterministic": True,
                **pixel_loss,
            }
        elif spec.loss == "linearised":
            data = WindowData(
                train,
                frame_key=key,
                batch_size=batch,
                num_intermediate=int(tr.num_intermediate),
                endpoint_window=int(tr.endpoint_window),
                seed=spec.seed,
            )
            model = {
                "loss": "linearised",
                "method": spec.method,
                "deterministic": True,
                **pixel_loss,
            }
            if spec.input == "pixels" and tr.get("include_endpoints"):
                model["include_endpoints"] = True  # also reconstruct the start and goal frames
            if spec.input == "pixels" and spec.task == "pointmass":
                model.update(item4_loss_options(tr))
        else:
            mask = train["mask"].bool()
            frames = TensorDict(
                {
                    "observation": train["observation"][mask].float(),
                    "pixels": torch.as_tensor(train["pixels"][mask]),
                },
                batch_size=[int(mask.sum())],
            )
            data = FrameData(
                frames,
                key=key,
                batch_size=batch * int(tr.num_intermediate),
                seed=spec.seed,
                state_key="observation",
            )
            model = {"loss": "vae", "beta": float(tr.vae_beta), **pixel_loss}
        enc_cfg = encoder_config(
            {
                "family": "auto",
                "latent_dim": spec.latent,
                "stochastic": spec.loss == "vae",
                "width": width,
                "decoder_width": width,
                # Batch norm in the conv nets: without it the image models stay at the mean
                # frame for thousands of steps and never draw the small mass and block.
                **(
                    {"norm": str(tr.pixel_norm)}
                    if spec.input == "pixels" and tr.get("pixel_norm")
                    else {}
                ),
            },
            data.input_fields(),
        )
        enc, dec = build_encoder(enc_cfg), build_decoder(enc_cfg)
        warm = None
        if spec.input == "pixels" and spec.loss == "linearised" and spec.task == "pointmass":
            warm = self._warm_start(spec, enc, dec)
        loss = make_loss(model, enc, dec, frame_key=key)
        # Models are also trained on first use inside evaluations that run under no_grad.
        with warnings.catch_warnings(), torch.enable_grad():
            warnings.filterwarnings("ignore", message="resume=True but")
            result = train_encoder(
                loss,
                data,
                run_dir=folder,
                steps=steps,
                optimizer={"name": "adam", "lr": float(tr.lr)},
                logger=None,
                log_every=50,
                keep_checkpoints=1,
                resume=True,
                visuals=False,
                device=cfg.device,
                # What a resume from a checkpoint compares: all the model depends on (the
                # model.json settings: batch size, windows, data...) but its step count,
                # which a resume may extend.
                config={
                    "spec": spec.__dict__,
                    "model": model,
                    "encoder": enc_cfg.to_dict(),
                    "settings": resume_settings(cfg, spec),
                },
                progress=bool(cfg.progress),
            )
        print(
            f"[models] {spec.name}: {result.steps} steps, loss {result.first_loss:.4g} -> "
            f"{result.final_loss:.4g} ({result.wall_time_s:.0f} s)"
        )
        info = {"spec": spec.__dict__, **result.summary()}
        if warm is not None:
            info["warm_start"] = warm
        return enc.cpu(), dec.cpu(), info

    def _warm_start(self, spec: ModelSpec, enc, dec) -> dict | None:
        """``train.warm_start`` (item 4): the linearised PointMass image model starts from a
        trained autoencoder's weights (a resumed run then continues from its own checkpoint)."""
        source = self.cfg.train.get("warm_start")
        if source is None:
            return None
        if str(source) == "vae_pixels":
            vae = ModelSpec("pixels", "vae", spec.latent, "lerp", spec.seed)  # core vae_pixels
            self.model(vae)  # this run's plain image VAE, trained first if it is not yet
            path = self.run_dir / "models" / vae.name / "encoder.pt"
        else:
            path = Path(str(source))
            if not path.is_file():
                raise ValueError(
                    f"train.warm_start={source!r}: expected null, 'vae_pixels' (this run's plain "
                    "image VAE) or the path of an encoder.pt checkpoint with a decoder"
                )
        copied = warm_start_weights(enc, dec, load_encoder(path), load_decoder(path))
        print(f"[models] {spec.name}: warm start from {path} ({copied})")
        return {"from": str(path), **copied}

    def frame_decoder(self, spec: ModelSpec) -> torch.nn.Module:
        """``spec``'s frame decoder (item 4): fitted to its frozen encoder's codes of the
        training frames (``fit_frame_decoder``), loaded when finished, resumed when killed."""
        key = f"{spec.name}+framedec"
        if key in self._models:
            return self._models[key]
        enc, _, _ = self.model(spec)
        folder = self.run_dir / "models" / spec.name / "frame_decoder"
        info_path, weights = folder / "frame_decoder.json", folder / "decoder.pt"
        config = read_checkpoint(self.run_dir / "models" / spec.name / "encoder.pt")["decoder"][
            "config"
        ]
        tr = self.cfg.train
        torch.manual_seed(spec.seed)
        dec = build_decoder(config)
        info = _read_json(info_path)
        settings = {
            **model_settings(self.cfg, spec),
            **select_settings(self.cfg, _FRAME_DECODER[:1]),
        }
        if info is not None and weights.is_file():
            check_stored_settings(f"frame decoder {key}", info_path, info.get("settings"), settings)
            dec.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        else:
            train = self.data()["train"]
            frames = torch.as_tensor(train["pixels"][train["mask"].bool()])
            opts = {
                k: v
                for k, v in pixel_loss_options(tr).items()
                if k in ("recon_weighting", "recon_weight")
            }
            opts.update({k: v for k, v in item4_loss_options(tr).items() if k.startswith("key_")})
            with torch.enable_grad():
                info = fit_frame_decoder(
                    enc,
                    dec,
                    frames,
                    steps=int(tr.frame_decoder_steps),
                    batch_size=int(tr.pixel_batch_size) * int(tr.num_intermediate),
                    lr=float(tr.lr),
                    seed=spec.seed,
                    checkpoint=folder / "checkpoint.pt",
                    **opts,
                )
            torch.save(dec.state_dict(), weights)
            info = {"spec": spec.__dict__, "options": opts, **info, "settings": settings}
            _write_json(info_path, info)
            print(
                f"[models] {key}: {info['steps']} steps, loss {info['loss']:.4g} "
                f"({info['wall_time_s']:.0f} s)"
            )
        dec.eval().requires_grad_(False)
        self._models[key] = dec
        return dec

    # ------------------------------------------------------------------ figures
    def figure(self, name: str, fig) -> str:
        return str(self.logger.log_image(f"linearised/{name}", fig))


@dataclass(frozen=True)
class ModelSpec:
    """One encoder of the study: ``input`` state|pixels, ``loss`` linearised|vae, latent, method, seed, task."""

    input: str
    loss: str
    latent: int
    method: str = "lerp"
    seed: int = 0
    # Whose training data: "pointmass", "kuka", "box" (Part 2) or "multitask-b<windows per task>"
    # (item 7: every task at once).
    task: str = "pointmass"

    @property
    def key(self) -> str:
        return "observation" if self.input == "state" else "pixels"

    @property
    def name(self) -> str:
        loss = "lin" if self.loss == "linearised" else "vae"
        prefix = "" if self.task == "pointmass" else f"{self.task}-"
        return f"{prefix}{self.input}-{loss}-lat{self.latent}-{self.method}-seed{self.seed}"


def model_settings(cfg: DictConfig, spec: ModelSpec) -> dict:
    """The settings ``spec``'s trained encoder depends on (``Study._train``): its task's data
    and training keys; a stored model is reused only when they match."""
    if spec.task.startswith("multitask"):
        keys: tuple[str, ...] = ("data", "train", "kuka", "multitask")
        exclude = ("multitask.box.readout", "multitask.seeds", "multitask.curves")
    elif spec.task == "kuka":
        keys, exclude = ("kuka",), ("kuka.curves", "kuka.strips", "kuka.test_episodes")
    elif spec.task == "box":
        keys, exclude = ("data.image_size", "multitask.box"), ("multitask.box.readout",)
    elif spec.input == "state":
        keys, exclude = ("data", *_STATE_TRAIN), _TEST_DATA
    else:
        keys = ("data", "train")
        exclude = (
            *_TEST_DATA,
            *_FRAME_DECODER,
            "train.steps_state",
            "train.batch_size",
            "train.state_width",
        )
    return {"spec": spec.name, **select_settings(cfg, keys, exclude)}


# The step counts of model_settings: a half-trained model may resume under a longer run.
_STEP_KEYS = (
    "train.steps_state",
    "train.steps_pixels",
    "kuka.steps",
    "multitask.steps",
    "multitask.box.steps",
)


def resume_settings(cfg: DictConfig, spec: ModelSpec) -> dict:
    """``model_settings`` less the step counts: what ``train_encoder`` compares when ``spec``'s
    encoder resumes from a checkpoint (a changed batch size, window or data key is refused)."""
    return {k: v for k, v in model_settings(cfg, spec).items() if k not in _STEP_KEYS}


def core_models(cfg: DictConfig) -> dict[str, ModelSpec]:
    """The models the progress, interpolation, plan and RL stages use."""
    s, p, seed = int(cfg.latent.state), int(cfg.latent.pixels), int(cfg.seed)
    out = {
        "lin_state": ModelSpec("state", "linearised", s, "lerp", seed),
        "vae_state": ModelSpec("state", "vae", s, "lerp", seed),
        "lin_state_slerp": ModelSpec("state", "linearised", s, "slerp", seed),
        "lin_pixels": ModelSpec("pixels", "linearised", p, "lerp", seed),
        "vae_pixels": ModelSpec("pixels", "vae", p, "lerp", seed),
    }
    if cfg.slerp_pixels:
        out["lin_pixels_slerp"] = ModelSpec("pixels", "linearised", p, "slerp", seed)
    return out


def as_input(x: torch.Tensor, spec_input: str) -> torch.Tensor:
    """Loss-ready observations: states as float, uint8 HWC images as float CHW in [0, 1]."""
    if spec_input == "state":
        return x.float()
    return to_float_chw(x, key="pixels")


@torch.no_grad()
def encode(encoder: torch.nn.Module, frames: torch.Tensor, spec_input: str, chunk: int = 512):
    return torch.cat(
        [encoder(as_input(frames[i : i + chunk], spec_input)) for i in range(0, len(frames), chunk)]
    )


@torch.no_grad()
def heldout_interpolation(
    study: Study, spec: ModelSpec, method: str, windows: int, split: str = "test"
) -> dict:
    """Interpolation-reconstruction error of ``spec`` on fixed windows (Algorithm 1).

    ``split="test"``: windows of the held-out trajectories; ``"train"``: of the training ones.
    """
    enc, dec, _ = study.model(spec)
    tr = study.cfg.train
    data = WindowData(
        study.data()[split],
        frame_key=spec.key,
        batch_size=int(windows),
        num_intermediate=int(tr.num_intermediate),
        endpoint_window=int(tr.endpoint_window),
        seed=12345,  # the same windows for every model
    )
    loss = LinearisedVAELoss(enc, dec, method=method, deterministic=True)
    out = loss(next(data.batches(0)))
    return {
        "mse": float(out["mse_intermediate"]),
        "nll": float(out["loss_reconstruction"]),
        "windows": int(windows),
    }


# ============================================================================ 1. data
def stage_data(study: Study) -> dict:
    out = {}
    for split, td in study.data().items():
        lengths = td["length"].float()
        out[split] = {
            "path": str(study.dataset_path(split)),
            "trajectories": int(td.shape[0]),
            "frames": int(lengths.sum()),
            "length_mean": float(lengths.mean()),
            "length_min": int(lengths.min()),
            "length_max": int(lengths.max()),
            "success_rate": float(td["success"].float().mean()),
            "seeds": [int(td["seed"].min()), int(td["seed"].max())],
        }
        print(
            f"[data] {split}: {out[split]['trajectories']} trajectories, "
            f"{out[split]['frames']} frames, length {out[split]['length_mean']:.1f}"
        )
    return out


# ============================================================================ 2. models
def stage_models(study: Study) -> dict:
    out = {}
    for role, spec in core_models(study.cfg).items():
        _, _, info = study.model(spec)
        out[role] = {
            "name": spec.name,
            "steps": info.get("steps"),
            "final_loss": info.get("final_loss"),
        }
    return out


# ============================================================================ 3. sweep
def stage_sweep(study: Study) -> dict:
    cfg = study.cfg
    cells_path = study.stage_dir / "sweep_cells.json"
    cells = _read_json(cells_path) or {}
    # A cell's number: its model's (checked when it is loaded) on these windows.
    cell_settings = stage_settings(cfg, "sweep")
    for k in ("sweep.latent_dims", "sweep.seeds"):
        cell_settings.pop(k)
    for d in cfg.sweep.latent_dims:
        for seed in cfg.sweep.seeds:
            spec = ModelSpec("state", "linearised", int(d), "lerp", int(seed))
            if spec.name in cells:
                check_stored_settings(
                    f"sweep cell {spec.name}",
                    cells_path,
                    cells[spec.name].get("settings"),
                    cell_settings,
                )
                continue
            res = heldout_interpolation(study, spec, "lerp", int(cfg.sweep.eval_windows))
            train = heldout_interpolation(study, spec, "lerp", int(cfg.sweep.eval_windows), "train")
            res.update(
                {
                    "latent": int(d),
                    "seed": int(seed),
                    "train_mse": train["mse"],
                    "settings": cell_settings,
                }
            )
            cells[spec.name] = res
            _write_json(cells_path, cells)
            print(f"[sweep] latent {d} seed {seed}: held-out mse {res['mse']:.4f}")
    # Only this config's grid: sweep_cells.json may hold cells of other latents or seeds.
    grid = {
        ModelSpec("state", "linearised", int(d), "lerp", int(seed)).name
        for d in cfg.sweep.latent_dims
        for seed in cfg.sweep.seeds
    }
    cells = {name: c for name, c in cells.items() if name in grid}
    table = []
    for d in cfg.sweep.latent_dims:
        vals = [c["mse"] for c in cells.values() if c["latent"] == int(d)]
        train_vals = [c["train_mse"] for c in cells.values() if c["latent"] == int(d)]
        table.append(
            {
                "latent": int(d),
                "train_mean": float(np.mean(train_vals)),
                "train_std": float(np.std(train_vals, ddof=1)) if len(train_vals) > 1 else 0.0,
                "mean": float(np.mean(vals)),
                "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0,
                "min": float(np.min(vals)),
                "max": float(np.max(vals)),
                "seeds": len(vals),
                "writeup": WRITEUP_SWEEP.get(int(d)),
            }
        )
    fig = sweep_figure(table, cells)
    return {"table": table, "cells": cells, "figure": study.figure("dimension_sweep", fig)}


def sweep_figure(table: list[dict], cells: dict):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    dims = [r["latent"] for r in table]
    ax[0].errorbar(
        dims,
        [r["mean"] for r in table],
        yerr=[r["std"] for r in table],
        fmt="o-",
        capsize=3,
        label="held-out trajectories (mean +- sd over seeds)",
    )
    ax[0].errorbar(
        dims,
        [r["train_mean"] for r in table],
        yerr=[r["train_std"] for r in table],
        fmt="s--",
        capsize=3,
        label="training trajectories",
    )
    for c in cells.values():
        ax[0].plot(c["latent"], c["mse"], ".", color="gray", alpha=0.6)
    ax[0].axvline(4, color="k", ls=":", lw=1, label="intrinsic dim 4")
    ax[0].set(
        xlabel="latent size",
        ylabel="interpolation MSE (8-D state)",
        yscale="log",
        title="ours: PointMassPush states",
    )
    ax[0].legend(fontsize=8)
    wd = sorted(WRITEUP_SWEEP)
    ax[1].plot(wd, [WRITEUP_SWEEP[d] for d in wd], "s-", color="tab:orange")
    ax[1].axhline(0.035, color="k", ls="--", lw=1, label='"works" threshold ~0.035')
    ax[1].axvline(4, color="k", ls=":", lw=1)
    ax[1].set(
        xlabel="latent size",
        ylabel="reconstruction loss (write-up units)",
        title="write-up 000 (read off its figure)",
    )
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


# ============================================================================ 4. progress
def stage_progress(study: Study) -> dict:
    cfg = study.cfg
    trajs = study.trajectories("test", int(cfg.progress_eval.trajectories))
    models = core_models(cfg)
    series: dict[str, list[torch.Tensor]] = {}
    for role in ("lin_pixels", "vae_pixels", "lin_state", "vae_state"):
        spec = models[role]
        enc, _, _ = study.model(spec)
        series[f"{role} ({spec.name})"] = [encode(enc, t[_frames(spec)], spec.input) for t in trajs]
    series["pixel distance"] = [as_input(t["pixels"], "pixels").flatten(1) for t in trajs]
    series["true positions"] = [torch.as_tensor(positions(t["states"])) for t in trajs]
    results, curves = {}, {}
    # One straight push, or a detour round the block and a second push: the expert's two kinds
    # of trajectory, whose progress the latents measure very differently (see results).
    single = np.array(
        [push_count(t["states"], float(cfg.plans.move_tolerance)) <= 1 for t in trajs]
    )
    for name, zs in series.items():
        pc = progress_correlation(zs)
        sp = pc["spearman"]
        results[name] = {
            "spearman_mean": pc["spearman_mean"],
            "spearman_min": float(np.nanmin(sp)),
            "spearman_median": float(np.nanmedian(sp)),
            "spearman_single_push": _nanmean(sp[single].tolist()),
            "spearman_several_pushes": _nanmean(sp[~single].tolist()),
            "single_push_trajectories": int(single.sum()),
            "falling_fraction_mean": pc["falling_fraction_mean"],
            "spearman": sp.tolist(),
            "falling_fraction": pc["falling_fraction"].tolist(),
        }
        curves[name] = distance_curves(zs[: int(cfg.progress_eval.curves)])
        print(
            f"[progress] {name}: spearman {pc['spearman_mean']:.3f}, falling "
            f"{pc['falling_fraction_mean']:.3f}"
        )
    fig = progress_figure(curves, results)
    return {
        "trajectories": len(trajs),
        "models": results,
        "figure": study.figure("progress_curves", fig),
    }


def _frames(spec: ModelSpec) -> str:
    return "states" if spec.input == "state" else "pixels"


def progress_figure(curves: dict[str, list[np.ndarray]], results: dict):
    import matplotlib.pyplot as plt

    n = len(curves)
    cols = 3
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (name, cs) in zip(axes.flat, curves.items(), strict=False):
        for c in cs:
            ax.plot(np.arange(len(c)), c / max(c[0], 1e-12), lw=1)
        r = results[name]
        ax.set_title(
            f"{name.split(' (')[0]}\nSpearman {r['spearman_mean']:.2f}, falling "
            f"{r['falling_fraction_mean']:.2f}",
            fontsize=9,
        )
        ax.set(xlabel="step", ylabel="distance to goal / distance at start")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Distance to the goal along held-out expert trajectories", fontsize=10)
    fig.tight_layout()
    return fig


# ============================================================================ 5. interpolation
def stage_interpolation(study: Study) -> dict:
    cfg = study.cfg
    models = core_models(cfg)
    windows = {
        "state": int(cfg.sweep.eval_windows),
        "pixels": min(128, int(cfg.sweep.eval_windows)),
    }
    table = []
    for spec in models.values():
        if spec.loss != "linearised":
            continue
        for method in ("lerp", "slerp"):
            res = heldout_interpolation(study, spec, method, windows[spec.input])
            table.append(
                {
                    "model": spec.name,
                    "input": spec.input,
                    "trained": spec.method,
                    "decoded": method,
                    **res,
                }
            )
            print(f"[interp] {spec.name} decoded with {method}: mse {res['mse']:.4f}")
    trajs = study.trajectories("test", int(cfg.progress_eval.trajectories))
    norms, samples = {}, {}
    for spec in models.values():
        enc, _, _ = study.model(spec)
        z = torch.cat([encode(enc, t[_frames(spec)], spec.input) for t in trajs])
        norms[spec.name] = norm_statistics(z)
        samples[spec.name] = z.norm(dim=1).numpy()
    fig = norms_figure(samples, norms)
    return {"table": table, "norms": norms, "figure": study.figure("latent_norms", fig)}


def norms_figure(samples: dict[str, np.ndarray], stats: dict):
    import matplotlib.pyplot as plt

    n = len(samples)
    cols = 3
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, (name, v) in zip(axes.flat, samples.items(), strict=False):
        c = v - v.mean()
        ax.hist(c, bins=40, density=True, alpha=0.7)
        sd = max(float(v.std()), 1e-12)
        x = np.linspace(c.min(), c.max(), 200)
        ax.plot(x, np.exp(-0.5 * (x / sd) ** 2) / (sd * math.sqrt(2 * math.pi)), "k-", lw=1)
        s = stats[name]
        ax.set_title(
            f"{name}\nrel. spread {s['relative_spread']:.2f} (N(0,I): "
            f"{s['gaussian_relative_spread']:.2f})",
            fontsize=8,
        )
        ax.set(xlabel="|z| - mean |z|")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Latent norms of held-out frames, centred (black: normal fit)", fontsize=10)
    fig.tight_layout()
    return fig


# ============================================================================ 6. plans
@torch.no_grad()
def stage_plans(study: Study) -> dict:
    cfg, pc = study.cfg, study.cfg.plans
    models = core_models(cfg)
    trajs = study.trajectories("test", int(pc.trajectories))
    kw = {"move_tolerance": float(pc.move_tolerance), "contact_margin": float(pc.contact_margin)}
    rows: dict[str, list[dict]] = {}

    def add(name: str, plan: np.ndarray, expert: torch.Tensor) -> None:
        err = plan_state_error(plan, expert)
        moves = contact_free_moves(plan, **kw)
        # Is the mass drawn where the plan starts and ends, i.e. in the decoder's
        # reconstructions of the real start and goal frames?
        ends = float(np.isfinite(np.asarray(plan, dtype=float)[[0, -1], :2]).all(1).mean())
        rows.setdefault(name, []).append(
            {**err, **moves, "mass_valid_ends": ends, "plan_steps": len(plan) - 1}
        )

    strips = []
    for i, t in enumerate(trajs):
        states, pixels = t["states"], t["pixels"]
        length = len(states)
        add("expert (true states)", positions(states), states)
        located = locate_objects(pixels)
        add("expert frames, objects located in the image", located, states)
        lerp_states = interpolate(states[0], states[-1], length).numpy()
        add("lerp in state space", lerp_states, states)
        for role in ("lin_state", "vae_state", "lin_state_slerp"):
            spec = models[role]
            enc, dec, _ = study.model(spec)
            z = encode(enc, states[[0, -1]], "state")
            plan = decode_path(dec, z[0], z[1], length, spec.method).numpy()
            add(f"{spec.name} (decoded states)", plan, states)
        decoded = {}
        for role in ("lin_pixels", "vae_pixels", "lin_pixels_slerp"):
            if role not in models:
                continue
            spec = models[role]
            enc, dec, _ = study.model(spec)
            z = encode(enc, pixels[[0, -1]], "pixels")
            imgs = decode_path(dec, z[0], z[1], length, spec.method)
            decoded[spec.name] = imgs
            add(f"{spec.name} (objects located in decoded images)", locate_objects(imgs), states)
            if int(cfg.train.frame_decoder_steps) > 0 and role in cfg.train.frame_decoder_models:
                # The same latent lerp, decoded by the decoder fitted to real frames' codes.
                imgs = decode_path(study.frame_decoder(spec), z[0], z[1], length, spec.method)
                decoded[f"{spec.name}+framedec"] = imgs
                add(
                    f"{spec.name}+framedec (objects located in decoded images)",
                    locate_objects(imgs),
                    states,
                )
        if i < int(pc.strips):
            strips.append((i, pixels, decoded))
    table = []
    for name, rs in rows.items():
        moves = sum(r["moves"] for r in rs)
        invalid = sum(r["invalid"] for r in rs)
        table.append(
            {
                "plan": name,
                "mass_error": _nanmean([r["mass"] for r in rs]),
                "block_error": _nanmean([r["block"] for r in rs]),
                "valid_points": _nanmean([r["valid"] for r in rs]),
                # Image plans: the share of decoded frames in which each object is found
                # (its error is measured on those), and of decoded start/goal frames with the mass.
                "mass_found": _nanmean([r["mass_valid"] for r in rs]),
                "block_found": _nanmean([r["block_valid"] for r in rs]),
                "mass_found_ends": _nanmean([r["mass_valid_ends"] for r in rs]),
                "plans_with_mass": int(sum(np.isfinite(r["mass"]) for r in rs)),
                "plans_with_block": int(sum(np.isfinite(r["block"]) for r in rs)),
                # Steps whose contact could be checked (both objects found at both ends).
                "contact_checked_fraction": sum(r["steps"] for r in rs)
                / max(sum(r["plan_steps"] for r in rs), 1),
                "block_moves": moves,
                "moves_without_contact": invalid,
                "without_contact_fraction": invalid / moves if moves else 0.0,
                "plans_with_invalid_move": float(np.mean([r["invalid"] > 0 for r in rs])),
            }
        )
        print(
            f"[plans] {name}: mass err {table[-1]['mass_error']:.3f}, block err "
            f"{table[-1]['block_error']:.3f}, moves without contact "
            f"{table[-1]['without_contact_fraction']:.3f}"
        )
    figs = [
        study.figure(f"plan_strip_{i}", plan_strip_figure(i, pixels, decoded, int(pc.strip_frames)))
        for i, pixels, decoded in strips
    ]
    return {"trajectories": len(trajs), "table": table, "figures": figs}


def plan_strip_figure(index: int, pixels: torch.Tensor, decoded: dict, frames: int):
    import matplotlib.pyplot as plt

    pick = np.linspace(0, len(pixels) - 1, frames).round().astype(int)
    rows = [("expert frames", pixels[pick].numpy())]
    for name, imgs in decoded.items():
        rows.append((name, imgs[pick].clamp(0, 1).permute(0, 2, 3, 1).numpy()))
    fig, axes = plt.subplots(
        len(rows), frames, figsize=(1.2 * frames, 1.35 * len(rows)), squeeze=False
    )
    for r, (name, imgs) in enumerate(rows):
        for c in range(frames):
            ax = axes[r, c]
            ax.imshow(imgs[c])
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(
                    name.replace("-seed", "\nseed"), fontsize=6, rotation=0, ha="right", va="center"
                )
            if r == 0:
                ax.set_title(f"t={pick[c]}", fontsize=7)
    fig.suptitle(
        f"held-out trajectory {index}: expert vs decoded interpolation start -> goal", fontsize=9
    )
    fig.tight_layout()
    return fig


# ============================================================================ 7. RL
def parse_reward(name: str) -> tuple[str | None, str | None]:
    """``(env reward or None, latent form or None)`` of a reward name (:data:`REWARDS` forms).

    ``"sparse"``, ``"dense"``, ``"push"``: an env reward alone; ``"latent_potential"``,
    ``"latent_distance"``: the latent term alone (it replaces the env reward);
    ``"<env reward>+<latent form>"``: the latent term added to the env reward.

    Example:
        >>> parse_reward("sparse+latent_potential")
        ('sparse', 'latent_potential')
        >>> parse_reward("latent_distance")
        (None, 'latent_distance')
    """
    if not isinstance(name, str):
        raise ValueError(f"reward must be a string, got {name!r}")
    parts = name.split("+")
    base = parts[0] if parts[0] in BASE_REWARDS else None
    latent = parts[-1] if parts[-1] in LATENT_REWARDS else None
    ok = (len(parts) == 1 and (base or latent)) or (len(parts) == 2 and base and latent)
    if not ok:
        raise ValueError(
            f"reward {name!r}: expected one of {list(BASE_REWARDS)} (env reward), "
            f"{list(LATENT_REWARDS)} (latent term alone) or '<env reward>+<latent form>' "
            f"(e.g. 'sparse+latent_potential')"
        )
    return base, latent


def reward_label(name: str) -> str:
    """Human-readable name of a reward for tables and figures."""
    base, latent = parse_reward(name)
    if base and latent:
        return f"{REWARD_LABELS[base]} + {REWARD_LABELS[latent]}"
    return REWARD_LABELS[name]


def goal_state_wrapper(env):
    """A gymnasium wrapper adding ``goal_state`` (8-D) and ``relative`` (4-D) observations.

    ``goal_state``: the state the goal image shows -- mass at the env's
    ``goal_mass_position`` (behind the goal, where ``goal_pixels`` draws it), block on the
    goal, both at rest: the goal of a state encoder's latent reward. ``relative``: block
    minus mass and goal minus block (xy each), for ``rl.policy_input=relative``.
    """
    import gymnasium as gym

    class GoalState(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            space = env.observation_space["observation"]
            rel = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
            self.observation_space = gym.spaces.Dict(
                {**env.observation_space.spaces, "goal_state": space, "relative": rel}
            )

        def observation(self, obs):
            gm = self.env.unwrapped.goal_mass_position
            g = obs["desired_goal"]
            s = obs["observation"]
            goal = np.array([gm[0], gm[1], 0.0, 0.0, g[0], g[1], 0.0, 0.0], dtype=np.float32)
            rel = np.array([s[4] - s[0], s[5] - s[1], g[0] - s[4], g[1] - s[5]], dtype=np.float32)
            return {**obs, "goal_state": goal, "relative": rel}

    return GoalState(env)


def push_shaping_wrapper(
    env, approach_weight: float = 1.0, success_bonus: float = 1.0, target: str = "block"
):
    """Our pushing shaping (not write-up 000's): a known-solvable reference reward.

    Wraps an env built with ``reward_type="dense"`` (reward ``d_t - d_{t+1}``, the change of
    the block-goal L1 distance) and adds ``approach_weight * (g_t - g_{t+1})``, the change of
    a mass-to-target gap, plus ``success_bonus`` on the step that reaches the goal. Both
    shaping terms are potential-based. ``target="block"``: the gap between the mass and the
    block (centre distance minus the mass radius and the block half-extent, floored at 0),
    the standard pushing shaping that rewards finding the block, which the env's dense
    reward does not (it is 0 until the block moves). ``target="behind"``: the distance of the
    mass to the push point behind the block on the goal-block line (touching the block on
    the side away from the goal), the pose the scripted expert pushes from.
    """
    import gymnasium as gym

    from trl_staterep.envs.point_mass import BLOCK_HALF_EXTENT, MASS_RADIUS

    if target not in PUSH_TARGETS:
        raise ValueError(f"rl.push_target must be one of {list(PUSH_TARGETS)}, got {target!r}")
    contact = MASS_RADIUS + BLOCK_HALF_EXTENT

    def gap(obs) -> float:
        s, g = obs["observation"], obs["desired_goal"]
        if target == "block":
            return max(float(np.hypot(s[4] - s[0], s[5] - s[1])) - contact, 0.0)
        u = np.array([g[0] - s[4], g[1] - s[5]], dtype=np.float64)
        u /= max(float(np.linalg.norm(u)), 1e-6)
        px, py = s[4] - contact * u[0], s[5] - contact * u[1]
        return float(np.hypot(px - s[0], py - s[1]))

    class PushShaping(gym.Wrapper):
        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self._gap = gap(obs)
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            g = gap(obs)
            reward = float(reward) + approach_weight * (self._gap - g)
            if info.get("is_success"):
                reward += success_bonus
            self._gap = g
            return obs, reward, terminated, truncated, info

    return PushShaping(env)


class RewardEnvFactory:
    """PointMassPush for PPO under one reward (:func:`parse_reward`), the state + goal as ``policy_obs``.

    The env carries ``goal_state`` and ``relative`` (:func:`goal_state_wrapper`) and, with
    ``pixels=True``, renders ``pixels`` and ``goal_pixels`` (the evaluation measures latent
    progress and draws strips for every reward; the training env of a state-model reward
    needs no frames). A latent form alone replaces the env's (sparse) reward by
    :class:`~trl_staterep.transforms.LatentDistanceReward`'s term; ``"<env>+<latent>"``
    adds it, times ``added_scale``, to the env reward (``replace_reward=False``). The latent
    term is computed by ``encoder`` on ``pixels`` against ``goal_pixels``
    (``reward_input="pixels"``) or on the 8-D ``observation`` against ``goal_state``
    (``reward_input="state"``). ``num_envs > 1`` steps that many copies in one
    :class:`~trl_staterep.envs.batched.SyncVectorGymEnv` (faster collection).

    Args:
        reward: a reward name (:func:`parse_reward`).
        encoder: the reward model (used by the latent forms).
        image_size: frame size.
        max_steps: episode length (the episode also ends at success).
        scale: factor on the latent term when it replaces the env reward.
        reward_input: ``"pixels"`` or ``"state"``.
        added_scale: factor on the latent term when it is added to an env reward.
        policy_input: ``"state_goal"`` (10-D: state, goal) or ``"relative"`` (14-D: also
            block - mass and goal - block).
        push_approach: ``approach_weight`` of the ``push`` reward.
        push_bonus: ``success_bonus`` of the ``push`` reward.
        push_target: ``target`` of the ``push`` reward (:func:`push_shaping_wrapper`).
        pixels: render ``pixels`` and ``goal_pixels``; needed by ``reward_input="pixels"``.
        num_envs: env copies stepped together.
        potential_gamma: ``gamma`` of the ``latent_potential`` shaping
            (:class:`~trl_staterep.transforms.LatentDistanceReward`): 1 is ``d_t - d_{t+1}``;
            PPO's discount makes it policy-invariant.
    """

    def __init__(
        self,
        reward: str,
        encoder: torch.nn.Module,
        image_size: int,
        max_steps: int,
        scale: float = 1.0,
        reward_input: str = "pixels",
        *,
        added_scale: float = 1.0,
        policy_input: str = "state_goal",
        push_approach: float = 1.0,
        push_bonus: float = 1.0,
        push_target: str = "block",
        pixels: bool = True,
        num_envs: int = 1,
        potential_gamma: float = 1.0,
    ) -> None:
        self.base, self.latent = parse_reward(reward)
        if reward_input not in ("pixels", "state"):
            raise ValueError(f"reward_input must be 'pixels' or 'state', got {reward_input!r}")
        if policy_input not in POLICY_INPUTS:
            raise ValueError(
                f"rl.policy_input must be one of {list(POLICY_INPUTS)}, got {policy_input!r}"
            )
        if reward_input == "pixels" and self.latent and not pixels:
            raise ValueError("RewardEnvFactory: reward_input='pixels' needs pixels=True")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"rl.num_envs must be an int >= 1, got {num_envs!r}")
        if push_target not in PUSH_TARGETS:
            raise ValueError(
                f"rl.push_target must be one of {list(PUSH_TARGETS)}, got {push_target!r}"
            )
        self.push_target = push_target
        self.reward, self.encoder, self.reward_input = reward, encoder, reward_input
        self.image_size, self.max_steps, self.scale = int(image_size), int(max_steps), float(scale)
        self.added_scale, self.policy_input = float(added_scale), policy_input
        self.push_approach, self.push_bonus = float(push_approach), float(push_bonus)
        self.pixels, self.num_envs = bool(pixels), int(num_envs)
        self.potential_gamma = float(potential_gamma)

    def with_pixels(self, pixels: bool = True, num_envs: int = 1) -> RewardEnvFactory:
        """The same env with or without frames (the evaluation env: one copy, frames)."""
        import copy

        other = copy.copy(self)
        other.pixels, other.num_envs = bool(pixels), int(num_envs)
        if self.reward_input == "pixels" and self.latent:
            other.pixels = True
        return other

    def gym_env(self):
        """One gymnasium copy (with ``goal_state``/``relative``, frames when ``pixels``)."""
        import gymnasium as gym

        from trl_staterep.envs import ENV_IDS

        kwargs = dict(render_mode="rgb_array", image_size=self.image_size, goal_pixels=True)
        env = gym.make(
            ENV_IDS["PointMassPush"],
            **(kwargs if self.pixels else {}),
            reward_type="sparse" if self.base in (None, "sparse") else "dense",
            terminate_on_success=True,
            max_episode_steps=self.max_steps,
        )
        if self.base == "push":
            env = push_shaping_wrapper(env, self.push_approach, self.push_bonus, self.push_target)
        env = goal_state_wrapper(env)
        if self.pixels:
            env = gym.wrappers.AddRenderObservation(env, render_only=False)
        return env

    def __call__(self):
        from torchrl.envs import CatTensors, Compose, GymWrapper, TransformedEnv

        import trl_staterep  # noqa: F401  (registers the gymnasium ids)
        from trl_staterep.envs.batched import SyncVectorGymEnv
        from trl_staterep.transforms import LatentDistanceReward

        if self.num_envs > 1:
            env = SyncVectorGymEnv([self.gym_env] * self.num_envs)
        else:
            env = GymWrapper(self.gym_env())
        keys = ["observation", "desired_goal"]
        if self.policy_input == "relative":
            keys.append("relative")
        ts = [CatTensors(in_keys=keys, out_key=POLICY_KEY, del_keys=False, sort=False)]
        if self.latent:
            state = self.reward_input == "state"
            ts.append(
                LatentDistanceReward(
                    self.encoder,
                    in_key="observation" if state else "pixels",
                    goal_key="goal_state" if state else "goal_pixels",
                    mode="potential" if self.latent == "latent_potential" else "distance",
                    scale=self.added_scale if self.base else self.scale,
                    gamma=self.potential_gamma,
                    replace_reward=self.base is None,
                    input_kind="vector" if state else None,
                )
            )
        return TransformedEnv(env, Compose(*ts))


@torch.no_grad()
def run_episodes(
    env,
    actor,
    encoder,
    episodes: int,
    seed: int,
    keep_frames: int = 0,
    reward_input: str = "pixels",
) -> dict:
    """Deterministic episodes: success, own return, true and latent progress, frames.

    Latent progress is measured by ``encoder`` on ``reward_input`` (``"pixels"`` against
    ``goal_pixels``, ``"state"`` against ``goal_state``), whatever reward trained the policy.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env.set_seed(int(seed))
    out = {
        k: []
        for k in ("success", "return", "length", "true_progress", "latent_progress", "exploited")
    }
    frames = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for ep in range(episodes):
            td = env.rollout(10_000, actor, break_when_any_done=True)
            goal = td["desired_goal"][0]
            d0 = float((td["achieved_goal"][0] - goal).abs().sum())
            d_end = (td["next", "achieved_goal"] - goal).abs().sum(-1)
            dT = float(d_end[-1])
            success = bool((d_end < 0.5).any())
            if reward_input == "state":
                z = encoder(
                    torch.cat(
                        [
                            td["observation"][:1],
                            td["next", "observation"][-1:],
                            td["goal_state"][:1],
                        ]
                    ).float()
                )
            else:
                imgs = torch.cat(
                    [td["pixels"][:1], td["next", "pixels"][-1:], td["goal_pixels"][:1]]
                )
                z = encoder(to_float_chw(imgs, key="pixels"))
            l0, lT = float((z[0] - z[2]).norm()), float((z[1] - z[2]).norm())
            true_p = (d0 - dT) / max(d0, 1e-9)
            lat_p = (l0 - lT) / max(l0, 1e-9)
            out["success"].append(success)
            out["return"].append(float(td["next", "reward"].sum()))
            out["length"].append(int(td.shape[0]))
            out["true_progress"].append(true_p)
            out["latent_progress"].append(lat_p)
            # The latent distance fell by a quarter or more while the block came no closer.
            out["exploited"].append(bool(lat_p >= 0.25 and true_p <= 0.0))
            if ep < keep_frames:
                frames.append(
                    (
                        torch.cat([td["pixels"], td["next", "pixels"][-1:]]),
                        td["goal_pixels"][0],
                        true_p,
                        lat_p,
                        success,
                    )
                )
    summary = {
        "episodes": episodes,
        "success_rate": float(np.mean(out["success"])),
        "return_mean": float(np.mean(out["return"])),
        "length_mean": float(np.mean(out["length"])),
        "true_progress_mean": float(np.mean(out["true_progress"])),
        "latent_progress_mean": float(np.mean(out["latent_progress"])),
        "exploited_fraction": float(np.mean(out["exploited"])),
    }
    return {"summary": summary, "episodes": out, "frames": frames}


def reward_env_factory(cfg: DictConfig, reward: str, encoder) -> RewardEnvFactory:
    """The training env factory of one reward under the ``rl`` config."""
    rc = cfg.rl
    reward_input = str(rc.reward_model)
    return RewardEnvFactory(
        reward,
        encoder,
        int(cfg.data.image_size),
        int(rc.max_episode_steps),
        float(rc.latent_scale),
        reward_input,
        added_scale=float(rc.get("added_latent_scale", 1.0)),
        policy_input=str(rc.get("policy_input", "state_goal")),
        push_approach=float(rc.get("push_approach_weight", 1.0)),
        push_bonus=float(rc.get("push_success_bonus", 1.0)),
        push_target=str(rc.get("push_target", "block")),
        pixels=reward_input == "pixels",
        num_envs=int(rc.get("num_envs", 1)),
        potential_gamma=float(rc.get("potential_gamma", 1.0)),
    )


def rl_cell(study: Study, reward: str, seed: int, encoder, model_name: str) -> dict:
    """One PPO run (resumable); its result JSON makes it skippable."""
    from trl_staterep.rl.models import make_ppo_models
    from trl_staterep.rl.ppo import PPOConfig, train_ppo

    cfg, rc = study.cfg, study.cfg.rl
    reward_input = str(rc.reward_model)
    cell_dir = study.run_dir / "rl" / model_name / f"{reward}-seed{seed}"
    done = _read_json(cell_dir / "result.json")
    # Its model (named by the folder) is checked when it is loaded; the rest is rl.*.
    settings = select_settings(cfg, ("rl", "data.image_size"), ("rl.seeds", "rl.rewards"))
    if done is not None:
        check_stored_settings(
            f"RL cell {reward}-seed{seed}", cell_dir / "result.json", done.get("settings"), settings
        )
        return done
    t0 = time.perf_counter()
    factory = reward_env_factory(cfg, reward, encoder)
    torch.manual_seed(seed)
    models = make_ppo_models(
        factory.with_pixels(False)(),
        "frozen",
        latent_key=POLICY_KEY,
        hidden_sizes=list(rc.hidden_sizes),
    )
    ppo = {
        **OmegaConf.to_container(rc.ppo, resolve=True),
        "seed": int(seed),
        "success_threshold": None,
        "device": str(cfg.device),
    }
    curve_path = cell_dir / "curve.jsonl"
    curve = {}
    if curve_path.is_file():
        for line in curve_path.read_text().splitlines():
            if line.strip():
                p = json.loads(line)
                curve[p["frames"]] = p
    # The curves' evaluation env needs no frames (a state reward model); the final one draws strips.
    eval_env = factory.with_pixels(reward_input == "pixels")()

    def evaluate(frames: int) -> dict:
        res = run_episodes(
            eval_env,
            models.actor,
            encoder,
            int(rc.eval_episodes),
            10_000 + seed,
            reward_input=reward_input,
        )
        point = {"frames": int(frames), **res["summary"]}
        curve[int(frames)] = point
        with curve_path.open("a") as f:
            f.write(json.dumps(point) + "\n")
        return {f"eval/{k}": v for k, v in res["summary"].items()}

    cell_dir.mkdir(parents=True, exist_ok=True)
    # PPO scalars go to the cell's csv: one process holds one wandb run (the study's), which
    # gets the curves and strips as figures.
    logger = RunLogger(
        cell_dir,
        f"{cfg.run_name}-{reward}-seed{seed}",
        backends=[b for b in cfg.logger.backends if b != "wandb"],
        config={"reward": reward, "seed": seed, "ppo": ppo},
    )
    result = train_ppo(
        factory,
        models.actor,
        models.critic,
        PPOConfig.from_dict(ppo),
        logger,
        checkpoint_dir=cell_dir / "ppo",
        resume=True,
        evaluate=evaluate,
        eval_every=int(rc.eval_every),
        progress=bool(cfg.progress),
    )
    logger.finish()
    keep = int(rc.strip_episodes) if seed == int(rc.seeds[0]) else 0
    eval_env.close()
    eval_env = factory.with_pixels(True)()
    final = run_episodes(
        eval_env, models.actor, encoder, int(rc.final_episodes), 20_000 + seed, keep, reward_input
    )
    eval_env.close()
    strips = [
        study.figure(
            f"rl_episode_{reward}_seed{seed}_{k}",
            episode_strip_figure(reward, k, *f, int(rc.strip_frames)),
        )
        for k, f in enumerate(final["frames"])
    ]
    out = {
        "reward": reward,
        "seed": int(seed),
        "frames": result.frames,
        "final": final["summary"],
        "final_episodes": final["episodes"],
        "curve": [curve[k] for k in sorted(curve)],
        "strips": strips,
        "frames_per_second": result.frames_per_second,
        "time_s": time.perf_counter() - t0,
        "settings": settings,
    }
    _write_json(cell_dir / "result.json", out)
    print(
        f"[rl] {reward} seed {seed}: success {out['final']['success_rate']:.2f}, true progress "
        f"{out['final']['true_progress_mean']:.2f}, latent progress "
        f"{out['final']['latent_progress_mean']:.2f}, exploited {out['final']['exploited_fraction']:.2f}"
    )
    return out


def episode_strip_figure(reward, k, frames, goal, true_p, lat_p, success, n_frames):
    import matplotlib.pyplot as plt

    pick = np.linspace(0, len(frames) - 1, min(n_frames, len(frames))).round().astype(int)
    imgs = [frames[i].numpy() for i in pick] + [goal.numpy()]
    fig, axes = plt.subplots(1, len(imgs), figsize=(1.2 * len(imgs), 1.6), squeeze=False)
    for c, (ax, img) in enumerate(zip(axes[0], imgs, strict=True)):
        ax.imshow(img)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title("goal" if c == len(imgs) - 1 else f"t={pick[c]}", fontsize=7)
    fig.suptitle(
        f"PPO, {reward_label(reward)}, episode {k}: success {success}, true progress "
        f"{true_p:.2f}, latent progress {lat_p:.2f}",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def stage_rl(study: Study) -> dict:
    cfg = study.cfg
    spec = core_models(cfg)["lin_state" if cfg.rl.reward_model == "state" else "lin_pixels"]
    enc, _, _ = study.model(spec)
    cells = {}
    # Seed-major: a run stopped part-way has every reward at the first seeds.
    for seed in cfg.rl.seeds:
        for reward in cfg.rl.rewards:
            cells[f"{reward}-seed{seed}"] = rl_cell(study, reward, int(seed), enc, spec.name)
    table = []
    for reward in cfg.rl.rewards:
        rs = [c for c in cells.values() if c["reward"] == reward]
        row = {"reward": reward, "seeds": len(rs)}
        for k in (
            "success_rate",
            "return_mean",
            "true_progress_mean",
            "latent_progress_mean",
            "exploited_fraction",
        ):
            v = [c["final"][k] for c in rs]
            row[k] = float(np.mean(v))
            row[k + "_sd"] = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
        table.append(row)
    figs = {
        "curves": study.figure("rl_curves", rl_curves_figure(cells, list(cfg.rl.rewards))),
        "progress_scatter": study.figure("rl_latent_vs_true", rl_scatter_figure(cells)),
    }
    return {
        "table": table,
        "cells": {
            k: {kk: v for kk, v in c.items() if kk != "final_episodes"} for k, c in cells.items()
        },
        "figures": figs,
        "strips": [s for c in cells.values() for s in c["strips"]],
        "reward_model": spec.name,
    }


def rl_curves_figure(cells: dict, rewards: list[str]):
    import matplotlib.pyplot as plt

    metrics = [
        ("success_rate", "success rate"),
        ("true_progress_mean", "true progress"),
        ("latent_progress_mean", "latent progress"),
        ("return_mean", "own return"),
    ]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.0 * len(metrics), 3.2))
    for reward in rewards:
        rs = [c for c in cells.values() if c["reward"] == reward and c["curve"]]
        if not rs:
            continue
        frames = sorted({p["frames"] for c in rs for p in c["curve"]})
        for ax, (key, label) in zip(axes, metrics, strict=True):
            vals = np.array(
                [
                    [next((p[key] for p in c["curve"] if p["frames"] == f), np.nan) for f in frames]
                    for c in rs
                ]
            )
            m = np.nanmean(vals, 0)
            ax.plot(frames, m, label=reward_label(reward))
            if len(rs) > 1:
                ax.fill_between(frames, np.nanmin(vals, 0), np.nanmax(vals, 0), alpha=0.15)
            ax.set(xlabel="env steps", title=label)
    axes[0].legend(fontsize=7)
    fig.suptitle(
        "PPO on PointMassPush: evaluation during training (mean, range over seeds)", fontsize=10
    )
    fig.tight_layout()
    return fig


def rl_scatter_figure(cells: dict):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for reward in dict.fromkeys(c["reward"] for c in cells.values()):
        rs = [c for c in cells.values() if c["reward"] == reward]
        if not rs:
            continue
        x = [v for c in rs for v in c["final_episodes"]["true_progress"]]
        y = [v for c in rs for v in c["final_episodes"]["latent_progress"]]
        ax.scatter(x, y, s=10, alpha=0.6, label=reward_label(reward))
    ax.axvline(0, color="k", lw=0.7)
    ax.axhline(0.25, color="k", lw=0.7, ls=":")
    ax.set(
        xlabel="true progress (block-goal distance reduction)",
        ylabel="latent progress (latent distance reduction)",
        title="final policies, one point per episode\nupper left = latent reward exploited",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


KEY_COLOURS = {"mass": MASS_COLOR, "block": BLOCK_COLOR, "goal": GOAL_COLOR}


def item4_loss_options(tr: DictConfig) -> dict:
    """The linearised PointMass image model's item-4 options ``train.endpoint_weight``,
    ``train.key_*``, ``train.interpolation_weight`` and ``train.self_reconstruction_weight`` as
    ``LinearisedVAELoss`` arguments (key colours by object name)."""
    out = {}
    if tr.get("endpoint_weight") is not None:
        out["endpoint_weight"] = float(tr.endpoint_weight)
    if tr.get("key_colours") is not None:
        out["key_colours"] = [KEY_COLOURS[str(c)] for c in tr.key_colours]
    if tr.get("key_weight") is not None:
        out["key_weight"] = float(tr.key_weight)
    if tr.get("key_tolerance") is not None:
        out["key_tolerance"] = float(tr.key_tolerance)
    if tr.get("self_reconstruction_weight") is not None:
        out["self_reconstruction_weight"] = float(tr.self_reconstruction_weight)
    if tr.get("latent_interpolation_weight") is not None:
        out["latent_interpolation_weight"] = float(tr.latent_interpolation_weight)
    if tr.get("interpolation_trains_decoder") is not None:
        out["interpolation_trains_decoder"] = bool(tr.interpolation_trains_decoder)
    if tr.get("freeze_encoder_after") is not None:
        out["freeze_encoder_after"] = int(tr.freeze_encoder_after)
    w = tr.get("interpolation_weight")
    if w is not None:
        out["interpolation_weight"] = (
            OmegaConf.to_container(w) if OmegaConf.is_config(w) else float(w)
        )
    return out


# ============================================================================ Part 2: KukaGrasp
def pixel_loss_options(tr: DictConfig) -> dict:
    """The image-loss options a ``train`` or ``kuka`` config sets (none: the loss defaults)."""
    out = {}
    for key, option in (
        ("pixel_likelihood", "likelihood"),
        ("content_weight", "content_weight"),
        ("content", "content"),
        ("recon_weighting", "recon_weighting"),
        ("recon_weight", "recon_weight"),
    ):
        value = tr.get(key)
        if value is not None:
            out[option] = value
    return out


_DATASET_HINT = (
    "Its file name says these settings, so it was renamed or copied there: delete it to have it "
    "generated again."
)


def kuka_dataset_path(cfg: DictConfig, split: str) -> Path:
    k = cfg.kuka
    n = k.train_episodes if split == "train" else k.test_episodes
    seed = k.train_seed if split == "train" else k.test_seed
    views = "-".join(k.views)
    return (
        Path(str(k.root)) / f"{split}_{k.image_size}px_{n}_seed{seed}_obj{k.num_objects}_{views}.pt"
    )


def kuka_episodes(cfg: DictConfig, split: str) -> dict:
    """Successful scripted grasps of KukaGrasp from ``kuka.views``, generated once and reused.

    Reset seeds run from the split's seed upwards and failed grasps are skipped, so a split
    holds the first ``n`` successful episodes; train and held-out seeds never meet (checked).
    Returns ``{"frames": {view: [uint8 [T_i, H, W, 3]]}, "ee_position": [[T_i, 3]],
    "object_positions": [...], "seeds": [...], "tried": int}``.
    """
    k = cfg.kuka
    path = kuka_dataset_path(cfg, split)
    n = int(k.train_episodes if split == "train" else k.test_episodes)
    seed = int(k.train_seed if split == "train" else k.test_seed)
    env_kwargs = {
        "image_size": int(k.image_size),
        "num_objects": int(k.num_objects),
        "views": list(k.views),
    }
    # The file name spells these out; the payload records them too, so a file renamed or
    # copied under another name is refused rather than trained on.
    settings = {**env_kwargs, "episodes": n, "seed": seed}
    if path.is_file():
        out = torch.load(path, weights_only=False)
        check_stored_settings(
            f"kuka {split} dataset", path, out.get("settings"), settings, _DATASET_HINT
        )
        return out
    workers = max(1, int(k.workers))
    out: dict[str, Any] = {
        "frames": {v: [] for v in k.views},
        "ee_position": [],
        "object_positions": [],
        "seeds": [],
        "tried": 0,
        "settings": settings,
    }
    t0 = time.perf_counter()
    # Seeds are tried in rounds of ``workers``, each in its own process (pybullet is
    # single-threaded), and kept in seed order: the split is the same for any worker count.
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_kuka_worker_init, initargs=(env_kwargs,)) as pool:
        while len(out["seeds"]) < n:
            if out["tried"] > 4 * n + 20:
                raise RuntimeError(
                    f"kuka: only {len(out['seeds'])} of {out['tried']} scripted "
                    f"grasps succeeded; lower kuka.num_objects"
                )
            seeds = range(seed + out["tried"], seed + out["tried"] + workers)
            for ep in pool.map(_kuka_worker_episode, seeds):
                if len(out["seeds"]) == n:
                    break
                out["tried"] += 1
                if not ep["success"]:
                    continue
                for v in k.views:
                    out["frames"][v].append(torch.from_numpy(ep["frames"][v]))
                out["ee_position"].append(torch.from_numpy(ep["ee_position"]))
                out["object_positions"].append(torch.from_numpy(ep["object_positions"]))
                out["seeds"].append(ep["seed"])
    out["time_s"] = time.perf_counter() - t0
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    torch.save(out, tmp)
    os.replace(tmp, path)
    print(f"[kuka] {split}: {n} successful grasps of {out['tried']} ({out['time_s']:.0f} s)")
    return out


_KUKA_ENV = None  # one env per data worker process


def _kuka_worker_init(env_kwargs: dict) -> None:
    global _KUKA_ENV
    from trl_staterep.envs.kuka import KukaGraspEnv

    _KUKA_ENV = KukaGraspEnv(**env_kwargs)


def _kuka_worker_episode(seed: int) -> dict:
    from trl_staterep.envs.kuka_scripted import record_scripted_episode

    return record_scripted_episode(_KUKA_ENV, seed)


def kuka_data(study: Study) -> dict[str, dict]:
    if study._kuka is None:
        data = {split: kuka_episodes(study.cfg, split) for split in ("train", "test")}
        overlap = set(data["train"]["seeds"]) & set(
            range(
                int(study.cfg.kuka.test_seed), int(study.cfg.kuka.test_seed) + data["test"]["tried"]
            )
        )
        if overlap:
            raise ValueError(
                f"kuka.test_seed={study.cfg.kuka.test_seed}: held-out episodes reuse "
                f"training reset seeds {sorted(overlap)[:5]}"
            )
        study._kuka = data
    return study._kuka


def padded_trajectories(frames: list[torch.Tensor], states: list[torch.Tensor]) -> TensorDict:
    """Trajectories of different lengths as one padded TensorDict (``mask`` marks the frames)."""
    n, t_max = len(frames), max(len(f) for f in frames)
    pixels = torch.zeros(n, t_max, *frames[0].shape[1:], dtype=frames[0].dtype)
    obs = torch.zeros(n, t_max, states[0].shape[-1])
    mask = torch.zeros(n, t_max, dtype=torch.bool)
    for i, (f, s) in enumerate(zip(frames, states, strict=True)):
        pixels[i, : len(f)], obs[i, : len(s)], mask[i, : len(f)] = f, s, True
    return TensorDict(
        {"pixels": pixels, "observation": obs, "mask": mask, "length": mask.sum(-1)}, batch_size=[n]
    )


def kuka_training_trajectories(study: Study) -> TensorDict:
    """The training episodes of every view, one trajectory per (episode, view): one shared model."""
    train = kuka_data(study)["train"]
    frames = [f for v in study.cfg.kuka.views for f in train["frames"][v]]
    states = [s for _ in study.cfg.kuka.views for s in train["ee_position"]]
    return padded_trajectories(frames, states)


def kuka_models(cfg: DictConfig) -> dict[str, ModelSpec]:
    lat, seed = int(cfg.kuka.latent), int(cfg.seed)
    return {
        "lin": ModelSpec("pixels", "linearised", lat, "lerp", seed, "kuka"),
        "vae": ModelSpec("pixels", "vae", lat, "lerp", seed, "kuka"),
    }


@torch.no_grad()
def stage_kuka(study: Study) -> dict:
    """Part 2, item 6: KukaGrasp from three cameras, one linearised model for every view.

    Scripted grasps rendered from ``kuka.views``; the linearised VAE and a plain VAE of the
    same conv net trained on the frames of all views (a view is a trajectory of its own);
    on held-out episodes (unseen object arrangements) per view: the progress correlation
    of each model and of pixel distance, the interpolation error of the decoded lerp plan
    against the real frames at the same progress, and strips of the decoded plans.
    """
    cfg, k = study.cfg, study.cfg.kuka
    data = kuka_data(study)
    test = data["test"]
    models = {role: (spec, *study.model(spec)[:2]) for role, spec in kuka_models(cfg).items()}
    table, curves, strips = [], {}, []
    for view in k.views:
        trajs = [as_input(f, "pixels") for f in test["frames"][view]]
        series = {role: [enc(t) for t in trajs] for role, (_, enc, _) in models.items()}
        series["pixel distance"] = [t.flatten(1) for t in trajs]
        row: dict[str, Any] = {"view": view, "episodes": len(trajs)}
        for name, zs in series.items():
            pc = progress_correlation(zs)
            row[f"{name}_spearman"] = pc["spearman_mean"]
            row[f"{name}_falling"] = pc["falling_fraction_mean"]
            curves[f"{view}: {name}"] = (distance_curves(zs[: int(k.curves)]), pc)
        for role, (_, enc, dec) in models.items():
            errs = []
            for t in trajs:
                z = enc(t[[0, -1]])
                plan = study_decode(dec, z, len(t))
                errs.append(float(((plan - t) ** 2)[1:-1].mean()) if len(t) > 2 else float("nan"))
            row[f"{role}_plan_mse"] = _nanmean(errs)
        table.append(row)
        print(f"[kuka] {view}: " + ", ".join(f"{n} {row[f'{n}_spearman']:.3f}" for n in series))
    for i in range(min(int(k.strips), len(test["seeds"]))):
        rows = []
        for view in k.views:
            t = as_input(test["frames"][view][i], "pixels")
            rows.append((f"{view}\nreal", t))
            for spec, enc, dec in models.values():
                plan = study_decode(dec, enc(t[[0, -1]]), len(t))
                rows.append((f"{view}\n{spec.loss} plan", plan))
        strips.append(
            study.figure(f"kuka_plan_strip_{i}", kuka_strip_figure(i, test["seeds"][i], rows))
        )
    fig = kuka_progress_figure(curves, list(k.views))
    return {
        "table": table,
        "views": list(k.views),
        "data": {
            s: {
                "episodes": len(d["seeds"]),
                "tried": d["tried"],
                "frames": int(sum(len(f) for f in d["ee_position"])),
                "length_mean": float(np.mean([len(f) for f in d["ee_position"]])),
                "seeds": [min(d["seeds"]), max(d["seeds"])],
            }
            for s, d in data.items()
        },
        "models": {r: m[0].name for r, m in models.items()},
        "figure": study.figure("kuka_progress_curves", fig),
        "strips": strips,
    }


def study_decode(dec: torch.nn.Module, z: torch.Tensor, length: int) -> torch.Tensor:
    """The decoded lerp plan ``[length, C, H, W]`` (in [0, 1]) between codes ``z[0]`` and ``z[1]``."""
    return decode_path(dec, z[0], z[1], length, "lerp").clamp(0, 1)


def kuka_strip_figure(index: int, seed: int, rows: list[tuple[str, torch.Tensor]]):
    import matplotlib.pyplot as plt

    frames = max(len(t) for _, t in rows)
    fig, axes = plt.subplots(
        len(rows), frames, figsize=(1.0 * frames + 0.8, 1.0 * len(rows)), squeeze=False
    )
    for r, (name, imgs) in enumerate(rows):
        for c in range(frames):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c < len(imgs):
                ax.imshow(imgs[c].permute(1, 2, 0).numpy())
            else:
                ax.axis("off")
            if c == 0:
                ax.set_ylabel(name, fontsize=6, rotation=0, ha="right", va="center")
    fig.suptitle(
        f"KukaGrasp held-out episode {index} (reset seed {seed}): real frames and the "
        "decoded lerp between its first and last frame",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def kuka_progress_figure(curves: dict, views: list[str]):
    import matplotlib.pyplot as plt

    names = sorted(
        {key.split(": ", 1)[1] for key in curves}, key=["lin", "vae", "pixel distance"].index
    )
    fig, axes = plt.subplots(
        len(views), len(names), figsize=(3.6 * len(names), 2.7 * len(views)), squeeze=False
    )
    for r, view in enumerate(views):
        for c, name in enumerate(names):
            cs, pc = curves[f"{view}: {name}"]
            ax = axes[r, c]
            for d in cs:
                ax.plot(np.arange(len(d)), d / max(d[0], 1e-12), lw=1)
            label = {"lin": "linearised VAE", "vae": "plain VAE"}.get(name, name)
            ax.set_title(
                f"{view}: {label}\nSpearman {pc['spearman_mean']:.2f}, falling "
                f"{pc['falling_fraction_mean']:.2f}",
                fontsize=8,
            )
            ax.set(xlabel="step", ylabel="distance / at start")
    fig.suptitle("KukaGrasp: distance to the goal frame along held-out scripted grasps", fontsize=9)
    fig.tight_layout()
    return fig


# ============================================================================ Part 2: one model
def task_config(cfg: DictConfig, task: str) -> DictConfig:
    """The training block of a Part 2 task: ``kuka`` -> ``kuka.*``, ``box`` -> ``multitask.box.*``."""
    if task == "kuka":
        return cfg.kuka
    if task == "box":
        return cfg.multitask.box
    raise ValueError(
        f"task must be 'kuka' or 'box' (PointMassPush trains from train.*), got {task!r}"
    )


def task_training_trajectories(study: Study, task: str) -> TensorDict:
    return kuka_training_trajectories(study) if task == "kuka" else box_training_trajectories(study)


def box_dataset_path(cfg: DictConfig, split: str) -> Path:
    b = cfg.multitask.box
    n = b.train_sequences if split == "train" else b.test_sequences
    seed = b.train_seed if split == "train" else b.test_seed
    return (
        Path(str(b.root)) / f"{split}_{cfg.data.image_size}px_{n}_seed{seed}_moves"
        f"{b.min_moves}_{b.nuisance}_{'-'.join(b.views)}.pt"
    )


def box_data(study: Study) -> dict[str, dict]:
    """Training and held-out box-stacking move sequences (``box_stacking_sequences``), cached.

    The two splits draw start/goal pairs, paths and nuisance from different seeds: held-out
    sequences share start/goal pairs with training ones (there are only 84) but never an image.
    """
    if study._box is None:
        from trl_staterep.data.box_sequences import box_stacking_sequences

        b, out = study.cfg.multitask.box, {}
        if int(b.train_seed) == int(b.test_seed):
            raise ValueError(
                f"multitask.box.test_seed={b.test_seed} equals train_seed; held-out "
                "sequences need their own seed"
            )
        for split in ("train", "test"):
            path = box_dataset_path(study.cfg, split)
            kwargs = {
                "image_size": int(study.cfg.data.image_size),
                "views": list(b.views),
                "seed": int(b.train_seed if split == "train" else b.test_seed),
                "min_moves": int(b.min_moves),
                "nuisance": str(b.nuisance),
            }
            n = int(b.train_sequences if split == "train" else b.test_sequences)
            settings = {**kwargs, "sequences": n}
            if path.is_file():
                out[split] = torch.load(path, weights_only=False)
                if "goal_frames" in out[split]:  # else written before goal images existed
                    check_stored_settings(
                        f"box {split} dataset",
                        path,
                        out[split].get("settings"),
                        settings,
                        _DATASET_HINT,
                    )
                    continue
            t0 = time.perf_counter()
            out[split] = box_stacking_sequences(n, **kwargs)
            out[split]["time_s"] = time.perf_counter() - t0
            out[split]["settings"] = settings
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
            torch.save(out[split], tmp)
            os.replace(tmp, path)
            print(
                f"[multitask] box {split}: {len(out[split]['states'])} sequences "
                f"({out[split]['time_s']:.0f} s)"
            )
        study._box = out
    return study._box


def box_training_trajectories(study: Study) -> TensorDict:
    """Every training sequence from every view, one trajectory each (states: column heights)."""
    train, views = box_data(study)["train"], study.cfg.multitask.box.views
    frames = [f for v in views for f in train["frames"][v]]
    states = [s.float() for _ in views for s in train["states"]]
    return padded_trajectories(frames, states)


MULTITASK_TASKS = ("pointmass", "kuka", "box")


def multitask_batches(cfg: DictConfig) -> list[int]:
    return [int(b) for b in cfg.multitask.batch_per_task]


def single_task_model(cfg: DictConfig, task: str, seed: int) -> ModelSpec:
    """The single-task linearised image model of ``task`` (PointMassPush: the core ``lin_pixels``)."""
    if task == "pointmass":
        return ModelSpec("pixels", "linearised", int(cfg.latent.pixels), "lerp", seed)
    latent = cfg.kuka.latent if task == "kuka" else cfg.multitask.latent
    return ModelSpec("pixels", "linearised", int(latent), "lerp", seed, task)


def multitask_models(cfg: DictConfig, seed: int | None = None) -> dict[str, ModelSpec]:
    """The shared models: one per ``multitask.batch_per_task`` entry (windows per task and step).

    Trained on ``multitask.tasks`` (all three by default; a subset is named in the model's
    name, e.g. ``multitask-b16-pointmass+kuka-...``, and is still measured on every task).
    """
    seed = int(cfg.seed if seed is None else seed)
    tasks = list(cfg.multitask.tasks)
    suffix = "" if tasks == list(MULTITASK_TASKS) else "-" + "+".join(tasks)
    return {
        f"shared-b{b}": ModelSpec(
            "pixels",
            "linearised",
            int(cfg.multitask.latent),
            "lerp",
            seed,
            f"multitask-b{b}{suffix}",
        )
        for b in multitask_batches(cfg)
    }


def multitask_training_data(study: Study, spec: ModelSpec):
    """One batch = ``b`` Algorithm 1 windows of every task.

    Each task keeps its single-task model's ``endpoint_window`` (``train.*``, ``kuka.*``,
    ``multitask.box.*``); all share ``multitask.num_intermediate`` (the windows are stacked).
    """

    cfg, b = study.cfg, int(spec.task.split("-")[1][1:])
    sources = {
        "pointmass": lambda: (study.data()["train"], cfg.train),
        "kuka": lambda: (kuka_training_trajectories(study), cfg.kuka),
        "box": lambda: (box_training_trajectories(study), cfg.multitask.box),
    }
    sources = {task: sources[task]() for task in cfg.multitask.tasks}
    return MixedData(
        {
            task: WindowData(
                train,
                frame_key="pixels",
                batch_size=b,
                num_intermediate=int(cfg.multitask.num_intermediate),
                endpoint_window=int(tr.endpoint_window),
                seed=spec.seed * 1000 + k,
            )  # each task its own stream of windows
            for k, (task, (train, tr)) in enumerate(sources.items())
        }
    )


def multitask_test_sets(study: Study) -> dict[str, dict[str, list[torch.Tensor]]]:
    """Held-out uint8 frames ``[T, H, W, 3]`` per task and view (PointMassPush: one view).

    The goal of a trajectory is its last frame, as in sections 2 and 6; box stacking is also
    measured against a separate goal image (:func:`multitask_goal_images`).
    """
    cfg = study.cfg
    pm = [t["pixels"] for t in study.trajectories("test", int(cfg.progress_eval.trajectories))]
    kuka, box = kuka_data(study)["test"], box_data(study)["test"]
    return {
        "pointmass": {"top": pm},
        "kuka": {v: list(kuka["frames"][v]) for v in cfg.kuka.views},
        "box": {v: list(box["frames"][v]) for v in cfg.multitask.box.views},
    }


def multitask_goal_images(study: Study) -> dict[str, list[torch.Tensor]]:
    """Box stacking's held-out goal images per view: the goal state with fresh nuisance.

    A 3-4 frame sequence measured against its own last frame has a distance of exactly 0 at
    the end, which alone makes most of its Spearman correlation; a separate image of the goal
    (another light, other colours, other box offsets) leaves no such free step.
    """
    test = box_data(study)["test"]
    return {v: list(test["goal_frames"][v]) for v in study.cfg.multitask.box.views}


BOX_PLAN_KEYS = (
    "recon_accuracy",
    "plan_start",
    "plan_goal",
    "plan_legal_steps",
    "plan_stay_steps",
    "plan_move_legal",
    "plan_move_legal_chance",
    "plan_all_legal",
    "plan_valid",
    "plan_ends",
    "plan_valid_given_ends",
    "plan_expert_match",
    "gplan_goal",
    "gplan_legal_steps",
    "gplan_move_legal",
    "gplan_all_legal",
    "gplan_valid",
)


def box_readout(study: Study):
    """The box-stacking state read-out of this image size and views, trained once and cached.

    A CNN from an image to one of BoxStacking-v0's 12 states
    (``trl_staterep.eval.box_readout``), trained on rendered frames with their true states
    (``multitask.box.readout.*``) and measured on held-out rendered frames of another seed.
    """
    from trl_staterep.eval.box_readout import (
        load_box_readout,
        save_box_readout,
        train_box_readout,
    )

    cfg, r = study.cfg, study.cfg.multitask.box.readout
    px, views = int(cfg.data.image_size), list(cfg.multitask.box.views)
    path = (
        study.run_dir
        / "models"
        / f"box-readout-{px}px-{'-'.join(views)}-seed{int(r.seed)}"
        / "readout.pt"
    )
    settings = select_settings(
        cfg, ("data.image_size", "multitask.box.views", "multitask.box.readout")
    )
    if path.is_file():
        model, info = load_box_readout(path)
        check_stored_settings("box read-out", path, info.get("settings"), settings)
        return model, info
    model, info = train_box_readout(
        image_size=px,
        views=views,
        train_per_state=int(r.train_per_state),
        test_per_state=int(r.test_per_state),
        steps=int(r.steps),
        batch_size=int(r.batch_size),
        lr=float(r.lr),
        width=int(r.width),
        blur_sigmas=[float(x) for x in r.blur_sigmas],
        seed=int(r.seed),
    )
    info["settings"] = settings
    save_box_readout(path, model, info)
    _write_json(path.with_name("readout.json"), info)
    print(
        f"[multitask] box read-out: held-out accuracy {info['test_accuracy']:.4f} (blurred "
        f"{info['test_accuracy_blur1']:.4f}; {info['wall_time_s']:.0f} s)"
    )
    return model, info


def box_plan_cell(
    readout,
    plans: list[torch.Tensor],
    goal_plans: list[torch.Tensor] | None,
    recons: list[torch.Tensor] | None,
    test: dict,
) -> dict:
    """Decoded box plans of one model and view, scored by the read-out state of every frame.

    ``plans``: decoded lerp between each held-out sequence's first and last frame (as many
    frames as the sequence); ``goal_plans``: the same towards the separate goal image;
    ``recons``: the model's reconstructions of the sequence's real frames (the read-out's
    accuracy on them says how far the plan scores can be trusted). Flat keys
    :data:`BOX_PLAN_KEYS` (fractions) plus the read-out states of every plan.
    """
    from trl_staterep.eval.box_readout import box_plan_scores

    def read(xs: list[torch.Tensor]) -> list[torch.Tensor]:
        states = readout.predict(torch.cat(xs))
        return list(torch.split(states, [len(x) for x in xs]))

    expert = list(test["states"])
    out: dict[str, Any] = {}
    seqs = read(plans)
    s = box_plan_scores(seqs, test["start"], test["goal"], expert=expert)
    out.update(
        plan_start=s["start_recognised"],
        plan_goal=s["goal_recognised"],
        plan_legal_steps=s["legal_step_share"],
        plan_stay_steps=s["stay_step_share"],
        plan_move_legal=s["move_legal_share"],
        plan_move_legal_chance=s["move_legal_share_marginal"],
        plan_all_legal=s["all_legal_plans"],
        plan_valid=s["valid_plans"],
        plan_ends=s["ends_recognised"],
        plan_valid_given_ends=s["valid_given_ends"],
        plan_expert_match=s["expert_state_match"],
        plan_states=[x.tolist() for x in seqs],
    )
    if goal_plans is not None:
        g = box_plan_scores(read(goal_plans), test["start"], test["goal"], expert=expert)
        out.update(
            gplan_goal=g["goal_recognised"],
            gplan_legal_steps=g["legal_step_share"],
            gplan_move_legal=g["move_legal_share"],
            gplan_all_legal=g["all_legal_plans"],
            gplan_valid=g["valid_plans"],
        )
    if recons is not None:
        rs = torch.cat(read(recons))
        out["recon_accuracy"] = float((rs == torch.cat(expert)).all(-1).float().mean())
    return out


def box_plan_baselines(
    readout, test: dict, goal_images: dict[str, list[torch.Tensor]], views: list[str]
) -> dict[str, dict[str, dict]]:
    """Plans that need no model, per view: the real frames themselves (the read-out's own
    accuracy on the held-out sequences) and the pixel cross-fade between the end images."""
    out: dict[str, dict[str, dict]] = {"real frames": {}, "pixel cross-fade": {}}
    for view in views:
        xs = [as_input(f, "pixels") for f in test["frames"][view]]
        gs = [as_input(g, "pixels") for g in goal_images[view]]

        def fade(a: torch.Tensor, b: torch.Tensor, n: int) -> torch.Tensor:
            w = torch.linspace(0, 1, n).view(-1, 1, 1, 1)
            return (1 - w) * a + w * b

        out["real frames"][view] = box_plan_cell(readout, xs, None, xs, test)
        out["pixel cross-fade"][view] = box_plan_cell(
            readout,
            [fade(x[0], x[-1], len(x)) for x in xs],
            [fade(x[0], g, len(x)) for x, g in zip(xs, gs, strict=True)],
            None,
            test,
        )
    return out


def check_multitask_config(cfg: DictConfig) -> None:
    m = cfg.multitask
    if int(cfg.kuka.image_size) != int(cfg.data.image_size):
        raise ValueError(
            f"multitask: kuka.image_size={cfg.kuka.image_size} must equal "
            f"data.image_size={cfg.data.image_size} (one image size for every task; "
            "preset=multitask sets kuka.image_size to ${data.image_size})"
        )
    tasks = list(m.tasks)
    if not tasks or any(t not in MULTITASK_TASKS for t in tasks) or len(set(tasks)) != len(tasks):
        raise ValueError(
            f"multitask.tasks must be distinct names from {list(MULTITASK_TASKS)}, got {tasks}"
        )
    batches = list(m.batch_per_task)
    if not batches or any(not isinstance(b, int) or b < 1 for b in batches):
        raise ValueError(
            f"multitask.batch_per_task must be a non-empty list of ints >= 1, got {batches}"
        )
    if not list(m.seeds):
        raise ValueError("multitask.seeds must not be empty")
    from trl_staterep.envs.box_render import VIEWS as BOX_VIEWS

    views = list(m.box.views)
    if not views or any(v not in BOX_VIEWS for v in views) or len(set(views)) != len(views):
        raise ValueError(
            f"multitask.box.views must be distinct names from {list(BOX_VIEWS)}, got {views}"
        )
    if int(m.box.min_moves) < 2:
        raise ValueError(
            f"multitask.box.min_moves must be >= 2 (a frame between start and goal "
            f"for the windows), got {m.box.min_moves}"
        )


@torch.no_grad()
def stage_multitask(study: Study) -> dict:
    """Part 2, item 7: one linearised model on PointMassPush, KukaGrasp and box stacking.

    Per seed of ``multitask.seeds``: the shared models (one per ``multitask.batch_per_task``:
    that many windows of every task per step) and each task's single-task linearised model;
    per task and view on held-out trajectories: the progress correlation (Spearman with the
    remaining steps, share of falling steps) of each model and of pixel distance, and the
    per-pixel MSE of the decoded lerp plan between the first and last frame against the real
    frames at the same step; plan strips and progress curves of the first seed's models.
    """
    cfg, m = study.cfg, study.cfg.multitask
    check_multitask_config(cfg)
    tests = multitask_test_sets(study)
    goal_images = multitask_goal_images(study)
    # Box plans are scored by the state each decoded frame shows (a read-out CNN).
    readout, readout_info = box_readout(study)
    box_test = box_data(study)["test"]
    seeds = [int(s) for s in m.seeds]
    roles = ["single-task", *multitask_models(cfg, seeds[0])]
    cells: dict[str, dict] = {}  # "<task>/<view>/<role>/seed<s>" -> metrics
    curves, strips_models = {}, {}
    for seed in seeds:
        specs = {
            task: {"single-task": single_task_model(cfg, task, seed), **multitask_models(cfg, seed)}
            for task in MULTITASK_TASKS
        }
        for task, views in tests.items():
            for view, trajs in views.items():
                xs = [as_input(t, "pixels") for t in trajs]
                for role, spec in specs[task].items():
                    enc, dec, _ = study.model(spec)
                    zs = [encode(enc, x, "pixels") for x in xs]
                    pc = progress_correlation(zs)
                    errs = [
                        float(((study_decode(dec, z[[0, -1]], len(x)) - x) ** 2)[1:-1].mean())
                        for z, x in zip(zs, xs, strict=True)
                    ]
                    cell = cells[f"{task}/{view}/{role}/seed{seed}"] = {
                        "spearman": pc["spearman"].tolist(),
                        "spearman_mean": pc["spearman_mean"],
                        "falling": pc["falling_fraction"].tolist(),
                        "falling_mean": pc["falling_fraction_mean"],
                        "plan_mse": _nanmean(errs),
                        "model": spec.name,
                    }
                    if task == "box":
                        goals = encode(enc, torch.stack(goal_images[view]), "pixels")
                        pg = progress_correlation(zs, goal=goals)
                        cell["spearman_goal_image"] = pg["spearman"].tolist()
                        cell["falling_goal_image"] = pg["falling_fraction"].tolist()
                        rec = getattr(dec, "reconstruct", dec)
                        cell.update(
                            box_plan_cell(
                                readout,
                                [
                                    study_decode(dec, z[[0, -1]], len(x))
                                    for z, x in zip(zs, xs, strict=True)
                                ],
                                [
                                    study_decode(dec, torch.stack([z[0], g]), len(x))
                                    for z, g, x in zip(zs, goals, xs, strict=True)
                                ],
                                [rec(z).clamp(0, 1) for z in zs],
                                box_test,
                            )
                        )
                    if seed == seeds[0]:
                        curves[f"{task}/{view}/{role}"] = (distance_curves(zs[: int(m.curves)]), pc)
                        strips_models[(task, role)] = (enc, dec)
    box_views = list(m.box.views)
    baselines = box_plan_baselines(readout, box_test, goal_images, box_views)
    table = []
    for task, views in tests.items():
        for view in [*views, "all views"] if len(views) > 1 else list(views):
            row: dict[str, Any] = {"task": task, "view": view}
            pooled = list(views) if view == "all views" else [view]
            row["trajectories"] = sum(len(views[v]) for v in pooled)
            xs = [as_input(t, "pixels").flatten(1) for v in pooled for t in views[v]]
            pc = progress_correlation(xs)
            row["pixel distance"] = {
                "spearman": pc["spearman_mean"],
                "falling": pc["falling_fraction_mean"],
            }
            goal_keys = ["spearman_goal_image", "falling_goal_image"] if task == "box" else []
            if goal_keys:
                goals = torch.stack(
                    [as_input(g, "pixels").flatten() for v in pooled for g in goal_images[v]]
                )
                pg = progress_correlation(xs, goal=goals)
                row["pixel distance"].update(
                    {
                        "spearman_goal_image": pg["spearman_mean"],
                        "falling_goal_image": pg["falling_fraction_mean"],
                    }
                )
            box_keys = list(BOX_PLAN_KEYS) if task == "box" else []
            for name, per_view in baselines.items() if task == "box" else []:
                row[name] = {
                    k: _nanmean([per_view[v][k] for v in pooled])
                    for k in box_keys
                    if k in per_view[pooled[0]]
                }
            for role in roles:
                per_seed = {
                    k: [] for k in ("spearman", "falling", "plan_mse", *goal_keys, *box_keys)
                }
                for seed in seeds:
                    cs = [cells[f"{task}/{v}/{role}/seed{seed}"] for v in pooled]
                    for k in ("spearman", "falling", *goal_keys):
                        per_seed[k].append(_nanmean([x for c in cs for x in c[k]]))
                    for k in box_keys:  # every view holds the same sequences: a plain mean
                        per_seed[k].append(_nanmean([c[k] for c in cs if k in c]))
                    n = [len(c["spearman"]) for c in cs]
                    per_seed["plan_mse"].append(
                        float(np.average([c["plan_mse"] for c in cs], weights=n))
                    )
                row[role] = {k: float(np.mean(v)) for k, v in per_seed.items()}
                row[role].update(
                    {
                        f"{k}_sd": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
                        for k, v in per_seed.items()
                    }
                )
                row[role]["per_seed"] = per_seed
            table.append(row)
            print(
                f"[multitask] {task} / {view}: "
                + ", ".join(f"{r} {row[r]['spearman']:.3f}" for r in [*roles, "pixel distance"])
            )
    strips = []
    for task, views in tests.items():
        for i in range(min(int(m.strips), min(len(v) for v in views.values()))):
            rows, labels = [], []
            for view, trajs in views.items():
                x = as_input(trajs[i], "pixels")
                rows.append((f"{view}\nreal", x))
                if task == "box":  # the true states, then each plan's read-out states
                    labels.append(["".join(map(str, st)) for st in box_test["states"][i].tolist()])
                for role in roles:
                    enc, dec = strips_models[(task, role)]
                    plan = study_decode(dec, encode(enc, x[[0, -1]], "pixels"), len(x))
                    rows.append((f"{view}\n{role}", plan))
                    if task == "box":
                        labels.append(
                            ["".join(map(str, st)) for st in readout.predict(plan).tolist()]
                        )
            strips.append(
                study.figure(
                    f"multitask_plan_strip_{task}_{i}",
                    multitask_strip_figure(
                        task,
                        i,
                        rows,
                        int(cfg.plans.strip_frames),
                        labels if task == "box" else None,
                    ),
                )
            )
    fig = multitask_progress_figure(curves, table, tests, roles)
    data = {
        "box": {
            s: {
                "sequences": len(d["states"]),
                "frames_per_view": int(sum(len(x) for x in d["states"])),
                "length_mean": float(np.mean([len(x) for x in d["states"]])),
            }
            for s, d in box_data(study).items()
        }
    }
    readout_info = {k: v for k, v in readout_info.items() if k not in ("loss_curve", "settings")}
    return {
        "table": table,
        "roles": roles,
        "seeds": seeds,
        "cells": cells,
        "data": data,
        "box_readout": readout_info,
        "box_plan_baselines": baselines,
        "models": {r: s.name for r, s in multitask_models(cfg, seeds[0]).items()}
        | {f"single-task {t}": single_task_model(cfg, t, seeds[0]).name for t in MULTITASK_TASKS},
        "figure": study.figure("multitask_progress_curves", fig),
        "strips": strips,
    }


TASK_LABELS = {"pointmass": "PointMassPush", "kuka": "KukaGrasp", "box": "box stacking"}


def multitask_strip_figure(
    task: str,
    index: int,
    rows: list[tuple[str, torch.Tensor]],
    max_frames: int,
    labels: list[list[str]] | None = None,
):
    """Rows of frames; ``labels`` (one list per row): a caption under every frame (box
    stacking: the true states under the real frames, the read-out states under the plans)."""
    import matplotlib.pyplot as plt

    length = max(len(t) for _, t in rows)
    pick = np.unique(np.linspace(0, length - 1, min(length, max_frames)).round().astype(int))
    fig, axes = plt.subplots(
        len(rows), len(pick), figsize=(1.0 * len(pick) + 1.2, 1.0 * len(rows)), squeeze=False
    )
    for r, (name, imgs) in enumerate(rows):
        for c, t in enumerate(pick):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            ax.imshow(imgs[t].permute(1, 2, 0).clamp(0, 1).numpy())
            if labels is not None:
                ax.set_xlabel(labels[r][t], fontsize=6, labelpad=1)
            if r == 0:
                ax.set_title(f"t={t}", fontsize=6)
            if c == 0:
                ax.set_ylabel(name, fontsize=6, rotation=0, ha="right", va="center")
    fig.suptitle(
        f"{TASK_LABELS[task]} held-out trajectory {index}: real frames and the decoded "
        "lerp between its first and last frame, per model"
        + (
            "\n(under each frame: true state / read-out state, column heights)"
            if labels is not None
            else ""
        ),
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def multitask_progress_figure(curves: dict, table: list[dict], tests: dict, roles: list[str]):
    import matplotlib.pyplot as plt

    panels = [(task, view) for task, views in tests.items() for view in views]
    fig, axes = plt.subplots(
        len(panels), len(roles), squeeze=False, figsize=(3.4 * len(roles), 2.3 * len(panels))
    )
    for r, (task, view) in enumerate(panels):
        for c, role in enumerate(roles):
            cs, pc = curves[f"{task}/{view}/{role}"]
            ax = axes[r, c]
            for d in cs:
                ax.plot(np.arange(len(d)), d / max(d[0], 1e-12), lw=1)
            ax.set_title(
                f"{TASK_LABELS[task]} {view}: {role}\nSpearman "
                f"{pc['spearman_mean']:.2f}, falling {pc['falling_fraction_mean']:.2f}",
                fontsize=7,
            )
            ax.set(xlabel="step", ylabel="distance / at start")
    fig.suptitle(
        "One model across tasks: latent distance to the goal frame along held-out "
        "trajectories (first seed)",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


# ============================================================================ 8. report
def _fmt(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.{nd}f}"
    return str(x)


def report_markdown(cfg: DictConfig, results: dict, meta: dict) -> str:
    lines = [
        f"# {cfg.run_name}: write-up 000 on PointMassPush",
        "",
        f"Commit {meta['code'].get('commit')} (dirty: {meta['code'].get('dirty')}); "
        f"started {meta['started']}; stage time {sum(meta['stage_times'].values()):.0f} s "
        f"(stages: {', '.join(f'{k} {v:.0f} s' for k, v in meta['stage_times'].items())}).",
        "",
    ]
    if "data" in results:
        lines += [
            "## Data",
            "",
            "| split | trajectories | frames | mean length | reset seeds |",
            "|---|---|---|---|---|",
        ]
        for split, r in results["data"].items():
            lines.append(
                f"| {split} | {r['trajectories']} | {r['frames']} | "
                f"{r['length_mean']:.1f} | {r['seeds'][0]}-{r['seeds'][1]} |"
            )
        lines.append("")
    if "sweep" in results:
        lines += [
            "## 1. Dimension sweep (linearised VAE on the 8-D state, held-out windows)",
            "",
            "| latent | held-out MSE | sd | min | max | training MSE | sd | seeds | "
            "write-up loss |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in results["sweep"]["table"]:
            lines.append(
                f"| {r['latent']} | {_fmt(r['mean'], 4)} | {_fmt(r['std'], 4)} | "
                f"{_fmt(r['min'], 4)} | {_fmt(r['max'], 4)} | "
                f"{_fmt(r['train_mean'], 4)} | {_fmt(r['train_std'], 4)} | "
                f"{r['seeds']} | {_fmt(r['writeup'], 3)} |"
            )
        lines += ["", f"Figure: `{results['sweep']['figure']}`", ""]
    if "progress" in results:
        lines += [
            "## 2. Progress along held-out expert trajectories",
            "",
            "| distance | Spearman (mean) | median | min | one push | several pushes | "
            "falling steps |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, r in results["progress"]["models"].items():
            lines.append(
                f"| {name} | {_fmt(r['spearman_mean'])} | "
                f"{_fmt(r.get('spearman_median'))} | {_fmt(r['spearman_min'])} | "
                f"{_fmt(r.get('spearman_single_push'))} | "
                f"{_fmt(r.get('spearman_several_pushes'))} | "
                f"{_fmt(r['falling_fraction_mean'])} |"
            )
        lines += ["", f"Figure: `{results['progress']['figure']}`", ""]
    if "interpolation" in results:
        lines += [
            "## 3. lerp vs slerp (held-out interpolation MSE) and latent norms",
            "",
            "| model | trained with | decoded with | MSE |",
            "|---|---|---|---|",
        ]
        for r in results["interpolation"]["table"]:
            lines.append(
                f"| {r['model']} | {r['trained']} | {r['decoded']} | {_fmt(r['mse'], 4)} |"
            )
        lines += [
            "",
            "| model | mean norm | relative spread | N(0,I) relative spread | skew | "
            "excess kurtosis |",
            "|---|---|---|---|---|---|",
        ]
        for name, s in results["interpolation"]["norms"].items():
            lines.append(
                f"| {name} | {_fmt(s['mean'])} | {_fmt(s['relative_spread'])} | "
                f"{_fmt(s['gaussian_relative_spread'])} | {_fmt(s['skew'], 2)} | "
                f"{_fmt(s['excess_kurtosis'], 2)} |"
            )
        lines += ["", f"Figure: `{results['interpolation']['figure']}`", ""]
    if "plans" in results:
        lines += [
            "## 4. Plan quality (held-out start -> goal)",
            "",
            "| plan | mass error | block error | mass found | block found | block moves | "
            "without contact | plans with an invalid move | contact checked |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in results["plans"]["table"]:
            lines.append(
                f"| {r['plan']} | {_fmt(r['mass_error'])} | {_fmt(r['block_error'])} | "
                f"{_fmt(r.get('mass_found'))} | {_fmt(r.get('block_found'))} | "
                f"{r['block_moves']} | {_fmt(r['without_contact_fraction'])} | "
                f"{_fmt(r['plans_with_invalid_move'])} | "
                f"{_fmt(r.get('contact_checked_fraction'))} |"
            )
        lines += [
            "",
            "Errors of an object are measured on the plan points where it was found "
            "(image plans: located by colour in the decoded frames); block moves and "
            "contact need both objects at both ends of a step (`contact checked`: the "
            "share of steps where they were).",
            "",
        ]
        lines += ["", "Strips: " + ", ".join(f"`{f}`" for f in results["plans"]["figures"]), ""]
    if "rl" in results:
        # The settings the stored result was made with, not this call's config (a stage
        # result written before settings were recorded: the config's, and it says so).
        made = (meta.get("stage_settings") or {}).get("rl")
        if made is None:
            made = select_settings(cfg, ("rl",))
            note = " (from this call's config: the stored result records no settings)"
        else:
            note = ""

        def rc(key: str, default: Any = None) -> Any:
            return made.get(f"rl.{key}", default)

        lines += [
            "## 5. PPO under each reward (final deterministic policy)",
            "",
            f"Latent reward model: `{results['rl']['reward_model']}`. PPO{note}: "
            f"{rc('ppo.total_frames')} frames per run, {rc('num_envs', 1)} env copies, "
            f"policy input `{rc('policy_input', 'state_goal')}`, episodes of "
            f"{rc('max_episode_steps')} steps; push target `{rc('push_target', 'block')}`.",
            "",
            "| reward | seeds | success | true progress | latent progress | exploited "
            "episodes | own return |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in results["rl"]["table"]:
            lines.append(
                f"| {reward_label(r['reward'])} | {r['seeds']} | {_fmt(r['success_rate'], 2)} +- "
                f"{_fmt(r['success_rate_sd'], 2)} | {_fmt(r['true_progress_mean'], 2)} | "
                f"{_fmt(r['latent_progress_mean'], 2)} | {_fmt(r['exploited_fraction'], 2)} | "
                f"{_fmt(r['return_mean'], 2)} |"
            )
        lines += [
            "",
            "Figures: " + ", ".join(f"`{f}`" for f in results["rl"]["figures"].values()),
            "Strips: " + ", ".join(f"`{f}`" for f in results["rl"]["strips"]),
            "",
        ]
    if "kuka" in results:
        r = results["kuka"]
        lines += [
            "## 6. KukaGrasp from three cameras (held-out scripted grasps)",
            "",
            f"Models (shared by the views): {', '.join(r['models'].values())}. Data: "
            + "; ".join(
                f"{s} {d['episodes']} episodes ({d['tried']} tried), {d['length_mean']:.1f} frames"
                for s, d in r["data"].items()
            ),
            "",
            "| view | linearised Spearman | falling | plain VAE Spearman | falling | "
            "pixel distance Spearman | falling | linearised plan MSE | plain VAE plan MSE |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in r["table"]:
            lines.append(
                f"| {row['view']} | {_fmt(row['lin_spearman'])} | {_fmt(row['lin_falling'])} | "
                f"{_fmt(row['vae_spearman'])} | {_fmt(row['vae_falling'])} | "
                f"{_fmt(row['pixel distance_spearman'])} | {_fmt(row['pixel distance_falling'])} | "
                f"{_fmt(row['lin_plan_mse'], 4)} | {_fmt(row['vae_plan_mse'], 4)} |"
            )
        lines += [
            "",
            f"Figure: `{r['figure']}`; strips: " + ", ".join(f"`{f}`" for f in r["strips"]),
            "",
        ]
    if "multitask" in results:
        lines += multitask_report_lines(results["multitask"])
    return "\n".join(lines) + "\n"


def multitask_report_lines(r: dict) -> list[str]:
    """Section 7's tables: Spearman, falling share and plan MSE per task and view, per model."""
    roles = r["roles"]
    lines = [
        "## 7. One model across tasks (held-out trajectories)",
        "",
        f"Seeds {r['seeds']} (mean +- sd over seeds); models: "
        + ", ".join(f"{k}: `{v}`" for k, v in r["models"].items())
        + ". Box sequences: "
        + "; ".join(
            f"{s} {d['sequences']} ({d['length_mean']:.2f} frames)"
            for s, d in r["data"]["box"].items()
        ),
        "",
    ]
    for metric, label, nd in (
        ("spearman", "Spearman with the remaining steps", 3),
        ("falling", "share of falling steps", 3),
        ("spearman_goal_image", "box stacking against a separate goal image: Spearman", 3),
        (
            "falling_goal_image",
            "box stacking against a separate goal image: share of falling steps",
            3,
        ),
        ("plan_mse", "decoded lerp plan, per-pixel MSE", 4),
    ):
        extra = metric != "plan_mse"
        lines += [
            f"**{label}**",
            "",
            "| task | view | trajectories | "
            + " | ".join(roles)
            + (" | pixel distance |" if extra else " |"),
            "|---|---|---|" + "---|" * (len(roles) + extra),
        ]
        for row in r["table"]:
            if metric not in row[roles[0]]:
                continue
            cells = [
                f"{_fmt(row[role][metric], nd)} +- {_fmt(row[role][metric + '_sd'], nd)}"
                for role in roles
            ]
            if extra:
                cells.append(_fmt(row["pixel distance"][metric]))
            lines.append(
                f"| {TASK_LABELS[row['task']]} | {row['view']} | {row['trajectories']} | "
                + " | ".join(cells)
                + " |"
            )
        lines.append("")
    lines += box_plan_report_lines(r)
    lines += [f"Figure: `{r['figure']}`; strips: " + ", ".join(f"`{f}`" for f in r["strips"]), ""]
    return lines


BOX_PLAN_LABELS = {
    "recon_accuracy": "read-out = true state on its reconstructions",
    "plan_start": "start recognised",
    "plan_goal": "goal recognised",
    "plan_legal_steps": "legal steps (stay or one move)",
    "plan_stay_steps": "steps that stay",
    "plan_move_legal": "steps that change the state: one legal move",
    "plan_move_legal_chance": "the same between random frames of these plans (chance level)",
    "plan_all_legal": "plans all legal",
    "plan_valid": "valid plans (start, goal, all legal)",
    "plan_ends": "plans with start and goal recognised",
    "plan_valid_given_ends": "valid plans among those with start and goal recognised",
    "plan_expert_match": "frames = expert's state",
    "gplan_goal": "to goal image: goal recognised",
    "gplan_legal_steps": "to goal image: legal steps",
    "gplan_move_legal": "to goal image: state changes that are one legal move",
    "gplan_all_legal": "to goal image: plans all legal",
    "gplan_valid": "to goal image: valid plans",
}


def box_plan_report_lines(r: dict) -> list[str]:
    """Box-stacking plans scored by the state read-out: one row per metric, one column per model."""
    if "box_readout" not in r:  # a stage result written before the read-out existed
        return []
    info, roles = r["box_readout"], r["roles"]
    rows = [row for row in r["table"] if row["task"] == "box"]
    pooled = rows[-1]
    base = [b for b in ("pixel cross-fade", "real frames") if b in pooled]
    per_view = ", ".join(f"{v} {a:.4f}" for v, a in info["test_accuracy_per_view"].items())
    lines = [
        "**Box-stacking plans scored by the state read-out** (all views pooled; mean +- sd "
        "over seeds)",
        "",
        f"Read-out: a CNN trained on {info['train_frames']} rendered frames with their true "
        f"states, held-out accuracy {info['test_accuracy']:.4f} on {info['test_frames']} "
        f"rendered frames of seed {info['test_seed']} ({per_view}; blurred with sigma 1: "
        f"{info['test_accuracy_blur1']:.4f}).",
        "",
        "| metric | " + " | ".join([*roles, *base]) + " |",
        "|---|" + "---|" * (len(roles) + len(base)),
    ]
    for k, label in BOX_PLAN_LABELS.items():
        if k not in pooled[roles[0]]:
            continue
        cells = [f"{_fmt(pooled[role][k])} +- {_fmt(pooled[role][k + '_sd'])}" for role in roles]
        cells += [_fmt(pooled[b].get(k)) for b in base]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Valid plans per view:",
        "",
        "| view | " + " | ".join([*roles, *base]) + " |",
        "|---|" + "---|" * (len(roles) + len(base)),
    ]
    for row in rows:
        cells = [
            f"{_fmt(row[role]['plan_valid'])} +- {_fmt(row[role]['plan_valid_sd'])}"
            for role in roles
        ] + [_fmt(row[b].get("plan_valid")) for b in base]
        lines.append(f"| {row['view']} | " + " | ".join(cells) + " |")
    return lines + [""]


# ============================================================================ main
STAGE_FUNCS = {
    "data": stage_data,
    "models": stage_models,
    "sweep": stage_sweep,
    "progress": stage_progress,
    "interpolation": stage_interpolation,
    "plans": stage_plans,
    "rl": stage_rl,
    "kuka": stage_kuka,
    "multitask": stage_multitask,
}


def run(cfg: DictConfig, run_dir: str | Path) -> dict:
    """The study on a composed config, writing into ``run_dir``; returns the summary."""
    t0 = time.perf_counter()
    check_config(cfg)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    code = code_version()
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    run_dir = Path(run_dir)
    report_only = [s for s in cfg.stages if s != "report"] == []
    if report_only and not any((run_dir / "stages" / f"{n}.json").is_file() for n in STAGES):
        raise ValueError(
            f"linearised: stages=[report] re-renders a run's report, but {run_dir / 'stages'} "
            "holds no stage results; run the stages first, or set hydra.run.dir to a run "
            "folder that has them."
        )
    # A stage stored with other settings is refused before any stage runs (and before the
    # logger opens): what the run folder holds would no longer be what the config says.
    # Every stored stage is checked, not only those of cfg.stages: the config is kept as the
    # folder's accepted one, and the report is of every stage the folder holds (else
    # `stages=[report] train.steps_state=999`, or `stages=[data]` with it, would be kept as
    # the accepted config of a run whose models trained 60 steps).
    try:
        for name in STAGES:
            path = run_dir / "stages" / f"{name}.json"
            stored = _read_json(path) if name != "report" else None
            if stored is not None:
                check_stored_settings(
                    f"stage {name}", path, stored.get("settings"), stage_settings(cfg, name)
                )
    except SettingsMismatch as err:
        # Hydra rewrote .hydra/*.yaml with the refused config before this call started.
        if restore_hydra_files(run_dir):
            err.add_note("Nothing of the run was changed: its .hydra/*.yaml were put back.")
        else:
            err.add_note(
                "Nothing of the run was changed except .hydra/*.yaml, which Hydra rewrote with "
                "this refused config; the stored settings are in stages/*.json."
            )
        raise
    keep_hydra_files(run_dir)
    study = Study(cfg, run_dir)
    results, times, settings = {}, {}, {}
    for name in STAGES:
        if name == "report":
            continue
        path = study.stage_dir / f"{name}.json"
        if name not in cfg.stages:
            # The report is of the whole run folder: the stages an earlier call finished
            # are in it too, so `stages=[report]` re-renders a finished run's report.
            stored = _read_json(path) if "report" in cfg.stages else None
            if stored is not None:
                print(f"[{name}] from an earlier call: {path}")
                results[name], times[name] = stored["result"], stored["time_s"]
                settings[name] = stored.get("settings")
            continue
        stored = _read_json(path)
        if stored is not None:  # its settings were checked above
            print(f"[{name}] done before: {path}")
            results[name], times[name] = stored["result"], stored["time_s"]
            settings[name] = stored.get("settings")
            continue
        ts = time.perf_counter()
        res = STAGE_FUNCS[name](study)
        times[name] = time.perf_counter() - ts
        settings[name] = stage_settings(cfg, name)
        _write_json(path, {"result": res, "time_s": times[name], "settings": settings[name]})
        results[name] = res
    meta = {
        "code": code,
        "started": started,
        "stage_times": times,
        "stage_settings": settings,
        "time_s": time.perf_counter() - t0,
    }
    summary = {
        "run_name": cfg.run_name,
        "run_dir": str(run_dir),
        **meta,
        "results": results,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if "report" in cfg.stages:
        study.logger.log_summary(summary)
        (run_dir / "report.md").write_text(report_markdown(cfg, results, meta))
        print(f"[report] {run_dir / 'report.md'}")
    study.logger.finish()
    return summary


@hydra.main(config_path="configs/linearised", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
