"""The recipes' Hydra structured configs: one dataclass per config node, one source of defaults.

Every node of ``recipes/configs/ppo_vae`` (and the top level and ``model`` group of
``recipes/configs/train_encoder``) has its schema here, registered in Hydra's
``ConfigStore`` by :func:`register_configs` (the recipes call it before ``hydra.main``). The
yaml files then hold only what differs from these defaults, and Hydra checks every value's
type when it composes the config (``ppo.total_frames=abc`` fails there, naming the key).
Range checks that types cannot express (``ppo.total_frames=0``) are done by
:func:`check_ppo_vae_config` before any stage runs.

- The ``ppo`` node *is* a :class:`~trl_staterep.rl.ppo.PPOConfig` (:class:`PPONode`), with the
  two actor-critic head keys added; the PPO settings that live in other nodes
  (``encoder.critic_detach``, ``collector.backend``, ``seed``...) are interpolations written
  once, in :data:`PPO_KEYS_ELSEWHERE`.
- The ``encoder`` group has one dataclass per mode (:class:`NoEncoder`,
  :class:`FrozenEncoder`, :class:`FinetuneEncoder`), so a mode's yaml holds only its keys.
- ``train_encoder``'s ``model`` group has one dataclass per loss family (:class:`VAEModel`,
  :class:`LinearisedModel`, :class:`VAEAModel`, :class:`ContrastiveModel`), each holding the
  defaults its yamls used to repeat (the encoder node, likelihood, variance, content terms).
  Each loss family names its schema where it registers itself
  (:func:`~trl_staterep.objectives.registry.register_loss_family`); ``register_configs``
  stores ``schema_<loss>`` for every registered family that has one.
- The encoder modes and the policy architectures share one vocabulary: ``encoder=none`` with
  ``encoder.pixel_policy`` ``cnn`` or ``mlp``, ``encoder=frozen``, ``encoder=finetune``; the
  policy word (``cnn``, ``mlp``, ``frozen``, ``finetune``) is the
  :func:`~trl_staterep.rl.models.make_ppo_models` architecture (:func:`policy_architecture`),
  the same in the yaml, the CLI, ``summary.json`` and the PPO checkpoint.

Example:
    >>> from omegaconf import OmegaConf
    >>> node = OmegaConf.structured(FinetuneEncoder)
    >>> sorted(node)  # the finetune mode's keys, and only them
    ['aux_weight', 'checkpoint', 'critic_detach', 'freeze_batchnorm', 'keep_pixels', 'lr', 'mode']
    >>> policy_architecture(OmegaConf.structured(NoEncoder(pixel_policy="mlp")))
    'mlp'
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf

from trl_staterep.loggers import check_logger
from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.models import ARCHITECTURES, canonical_architecture
from trl_staterep.rl.ppo import PPOConfig
from trl_staterep.validation import check_bool, check_choice, check_int, check_number

__all__ = [
    "ENCODER_MODES",
    "FRAME_POLICIES",
    "PIXEL_POLICIES",
    "PPO_KEYS_ELSEWHERE",
    "STOP_STAGES",
    "CollectorConfig",
    "EnvConfig",
    "EvalConfig",
    "FinetuneEncoder",
    "FramesConfig",
    "FrozenEncoder",
    "LoggerConfig",
    "NoEncoder",
    "PPONode",
    "PPOVAEConfig",
    "VAEConfig",
    "as_list",
    "ContrastiveModel",
    "LinearisedModel",
    "TrainConfig",
    "TrainEncoderConfig",
    "TrainEncoderEval",
    "VAEAModel",
    "VAEModel",
    "check_like_defaults",
    "check_ppo_vae_config",
    "make_env_factory",
    "policy_architecture",
    "ppo_config",
    "register_configs",
    "yaml_defaults",
]

# One vocabulary (rl/models.py:ARCHITECTURES): encoder=none runs a pixel policy, cnn or mlp;
# the other modes run the architecture of their name.
ENCODER_MODES = ("none", "frozen", "finetune")
PIXEL_POLICIES = tuple(a for a in ARCHITECTURES if a not in ENCODER_MODES)
if set(ENCODER_MODES) - {"none"} | set(PIXEL_POLICIES) != set(ARCHITECTURES):
    raise ImportError("configs.ENCODER_MODES and rl.models.ARCHITECTURES no longer match")
FRAME_POLICIES = ("random", "scripted", "expert", "ppo")
STOP_STAGES = ("frames", "encoder")

# PPOConfig fields whose value the recipe takes from another node: field -> that node's key.
# A mode without the key (e.g. no aux_weight in encoder=frozen) gives the second value.
PPO_KEYS_ELSEWHERE: dict[str, tuple[str, Any]] = {
    "critic_detach": ("encoder.critic_detach", False),
    "aux_loss_weight": ("encoder.aux_weight", 0.0),
    "encoder_lr": ("encoder.lr", None),
    "backend": ("collector.backend", None),
    "num_collectors": ("collector.num_collectors", None),
    "sync": ("collector.sync", None),
    "device": ("device", None),
    "seed": ("seed", None),
    "success_threshold": ("env.success_threshold", None),
}


_missing = sorted(set(PPO_KEYS_ELSEWHERE) - {f.name for f in dataclasses.fields(PPOConfig)})
if _missing:  # a renamed PPOConfig field would otherwise be dropped without a word
    raise ImportError(f"PPO_KEYS_ELSEWHERE names {_missing}, which PPOConfig no longer has")


def _elsewhere(name: str) -> Any:
    key, fallback = PPO_KEYS_ELSEWHERE[name]
    if key.startswith("encoder."):
        default = "null" if fallback is None else str(fallback).lower()
        return field(default=f"${{oc.select:{key},{default}}}")
    return field(default=f"${{{key}}}")


# ------------------------------------------------------------------------------------ ppo
@dataclass
class PPONode(PPOConfig):
    """The ``ppo`` node: :class:`PPOConfig`'s fields and defaults, plus the MLP heads.

    The fields in :data:`PPO_KEYS_ELSEWHERE` default to interpolations of the node that owns
    them (``encoder.critic_detach``, ``collector.*``, ``seed``, ``device``,
    ``env.success_threshold``), so the CLI keeps setting them there.

    Args:
        hidden_sizes: hidden layer widths of the actor and critic MLP heads (SB3 MlpPolicy).
        activation: their activation (``tanh``, ``relu``...).
    """

    critic_detach: bool = _elsewhere("critic_detach")
    aux_loss_weight: float = _elsewhere("aux_loss_weight")
    encoder_lr: float | None = _elsewhere("encoder_lr")
    backend: str = _elsewhere("backend")
    num_collectors: int = _elsewhere("num_collectors")
    sync: bool = _elsewhere("sync")
    device: str = _elsewhere("device")
    seed: int = _elsewhere("seed")
    success_threshold: float | None = _elsewhere("success_threshold")
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    activation: str = "tanh"


_HEAD_KEYS = ("hidden_sizes", "activation")
_PPO_FIELDS = tuple(f.name for f in dataclasses.fields(PPOConfig))


def _ppo_key(name: str) -> str:
    return PPO_KEYS_ELSEWHERE[name][0] if name in PPO_KEYS_ELSEWHERE else f"ppo.{name}"


def ppo_config(cfg: DictConfig, **overrides: Any) -> PPOConfig:
    """The :class:`PPOConfig` of a composed recipe config's ``ppo`` node (plus ``overrides``).

    A range error names the key to set, e.g. ``ppo.total_frames`` or ``encoder.critic_detach``.

    Example:
        >>> cfg = OmegaConf.create({"seed": 3, "device": "cpu", "encoder": {"mode": "frozen"},
        ...     "collector": {"backend": "direct", "num_collectors": 1, "sync": True},
        ...     "env": {"success_threshold": None}, "ppo": PPONode})
        >>> ppo_config(cfg, total_frames=64).seed, ppo_config(cfg).critic_detach
        (3, False)
    """
    node = OmegaConf.to_container(cfg.ppo, resolve=True)
    values = {k: node[k] for k in _PPO_FIELDS}
    values.update(overrides)
    try:
        return PPOConfig(**values)
    except ValueError as err:
        # PPOConfig names its own field; the user sets it under another key.
        msg = re.sub(r"PPOConfig(?:\.|: )(\w+)", lambda m: _ppo_key(m.group(1)), str(err))
        raise ValueError(msg.replace("PPOConfig: ", "ppo: ")) from err


# -------------------------------------------------------------------------------- encoder
@dataclass
class NoEncoder:
    """``encoder=none``: the pixel baseline, no encoder stage.

    Args:
        pixel_policy: ``cnn`` (SB3 CnnPolicy: NatureCNN shared by actor and critic, pixels in
            [0, 1]) or ``mlp`` (write-up 001's literal baseline: SB3 MlpPolicy on the
            flattened image).
        scale_pixels: feed pixels in [0, 1]; ``false`` feeds raw 0-255 values (the write-up).
        critic_detach: ``cnn``: stop the critic loss at the shared CNN.
    """

    mode: str = "none"
    pixel_policy: str = "cnn"
    scale_pixels: bool = True
    critic_detach: bool = False


@dataclass
class FrozenEncoder:
    """``encoder=frozen``: PPO on a fixed encoder's latent mean (an ``EncoderTransform``).

    Args:
        checkpoint: an existing ``encoder.pt`` (skips the frames and VAE stages).
        keep_pixels: keep the images beside the latents (image strips).
    """

    mode: str = "frozen"
    checkpoint: str | None = None
    keep_pixels: bool = True


@dataclass
class FinetuneEncoder:
    """``encoder=finetune``: the encoder is the actor-critic's shared trunk, trained by PPO + VAE.

    Args:
        checkpoint: an existing ``encoder.pt`` with its decoder (skips the frames and VAE
            stages).
        critic_detach: only the policy and VAE losses train the encoder.
        aux_weight: weight of the VAE loss (a per-image sum of about 10^3 nats, while the PPO
            terms are O(1): 1e-3 puts them on one scale); 0 trains the encoder by PPO alone.
        lr: encoder (and decoder) learning rate; ``None``: ``ppo.lr``.
        freeze_batchnorm: keep the batch-norm statistics from pre-training.
        keep_pixels: keep the images beside the latents.
    """

    mode: str = "finetune"
    checkpoint: str | None = None
    critic_detach: bool = False
    aux_weight: float = 1.0e-3
    lr: float | None = None
    freeze_batchnorm: bool = True
    keep_pixels: bool = True


_ENCODER_SCHEMAS = {"none": NoEncoder, "frozen": FrozenEncoder, "finetune": FinetuneEncoder}


def policy_architecture(encoder: DictConfig) -> str:
    """The :func:`~trl_staterep.rl.models.make_ppo_models` architecture of an ``encoder`` node:
    its ``pixel_policy`` for ``mode=none``, else its mode.

    Example:
        >>> policy_architecture(OmegaConf.structured(FrozenEncoder))
        'frozen'
    """
    if encoder.mode == "none":
        return check_choice("encoder.pixel_policy", encoder.pixel_policy, PIXEL_POLICIES)
    return canonical_architecture(check_choice("encoder.mode", encoder.mode, ENCODER_MODES))


def make_env_factory(cfg: DictConfig, encoder: Any = None) -> PPOEnvFactory:
    """The :class:`~trl_staterep.rl.envs.PPOEnvFactory` of a config's ``env`` and ``collector``
    nodes, with a frozen ``encoder`` as an ``EncoderTransform`` when given.

    Example:
        >>> cfg = OmegaConf.structured(PPOVAEConfig(encoder=NoEncoder()))
        >>> cfg.env.name, cfg.env.image_size = "PointMassPush", 16
        >>> make_env_factory(cfg).num_workers
        1
    """
    return PPOEnvFactory(
        cfg.env.name,
        image_size=cfg.env.image_size,
        encoder=encoder,
        keep_pixels=cfg.encoder.get("keep_pixels", True),
        encoder_device=cfg.collector.encoder_device,
        num_workers=cfg.collector.num_envs,
        parallel=cfg.collector.parallel_envs,
        env_kwargs=OmegaConf.to_container(cfg.env.kwargs, resolve=True),
    )


# ---------------------------------------------------------------------------- other nodes
@dataclass
class EnvConfig:
    """``env``: the environment (``env/kuka.yaml``, ``env/point_mass.yaml``).

    Args:
        name: ``KukaGrasp`` or ``PointMassPush``.
        image_size: square camera images, in pixels.
        kwargs: the env's constructor arguments.
        test_kwargs: arguments of the test split (``None``: no test split).
        success_threshold: an episode succeeds when its summed reward exceeds this.
    """

    name: str = MISSING
    image_size: int = MISSING
    kwargs: dict[str, Any] = field(default_factory=dict)
    test_kwargs: dict[str, Any] | None = None
    success_threshold: float | None = None


@dataclass
class CollectorConfig:
    """``collector``: where and how the frames are collected.

    Args:
        backend: ``direct`` (this process), ``process`` (``num_collectors`` processes) or
            ``ray`` (TorchRL's ``RayCollector``).
        num_collectors: collector processes.
        sync: with several collectors, wait for all of them each batch.
        num_envs: env copies per collector (``SerialEnv``/``ParallelEnv`` when > 1).
        parallel_envs: ``ParallelEnv`` instead of ``SerialEnv``.
        encoder_device: where the frozen ``EncoderTransform`` runs (``None``: cpu).
    """

    backend: str = "direct"
    num_collectors: int = 1
    sync: bool = True
    num_envs: int = 1
    parallel_envs: bool = False
    encoder_device: str | None = None


@dataclass
class LoggerConfig:
    """``logger``: scalar backends (PNGs always go to ``<run>/media``).

    Args:
        backends: ``csv`` and/or ``wandb``.
        project: the wandb project.
        mode: wandb mode (``None``: ``$WANDB_MODE``, else offline).
        group: the wandb group, e.g. a sweep's name (``None``: the run name).
    """

    backends: list[str] = field(default_factory=lambda: ["csv", "wandb"])
    project: str = "trl_staterep"
    mode: str | None = None
    group: str | None = None


@dataclass
class FramesConfig:
    """``frames``, stage 1: the frame dataset the VAE trains on (reused when complete).

    Args:
        policy: ``random``, ``scripted`` (KukaGrasp's grasp script), ``expert``
            (PointMassPush) or ``ppo`` (the frames a pixel-baseline PPO run sees, as the
            write-up did).
        size: frames (write-up 001: about 111k frames of its pixel-baseline PPO run).
        seed: seed of the collection.
        path: where the dataset lives.
    """

    policy: str = "random"
    size: int = 100_000
    seed: int = 0
    path: str = (
        "datasets/ppo_vae_frames/${env.name}_${frames.policy}_${env.image_size}px_"
        "${frames.size}_seed${frames.seed}"
    )


@dataclass
class VAEConfig:
    """``vae``, stage 2: the VAE / beta-VAE (write-up 001: ResNet-18 trunk without avgpool/fc,
    two linear heads; decoder Linear(d, 512)-ReLU-Linear(512, 6912); BCE + beta KL; Adam 1e-3,
    batch 64, 10 epochs).

    ``beta`` is untyped so that ``vae.beta=1`` stays ``1`` in run names (``...-beta1-...``,
    as before structured configs); :func:`check_ppo_vae_config` checks it is a number >= 0.

    Args:
        family: ``conv`` or ``resnet18`` (:func:`trl_staterep.modules.build_encoder` families).
        latent_dim: latent size.
        beta: KL weight.
        width: trunk width (``None``: the family's default).
        depth: trunk depth (``None``: the family's default).
        norm: normalisation (``None``: the family's default, batch for resnet18).
        decoder_family: the decoder family.
        decoder_width: its width.
        decoder_depth: its depth.
        epochs: training epochs.
        batch_size: frames per step.
        lr: Adam learning rate.
        log_every: steps between scalar logs.
    """

    family: str = "resnet18"
    latent_dim: int = 10
    beta: Any = 0.1
    width: int | None = None
    depth: int | None = None
    norm: str | None = None
    decoder_family: str = "mlp"
    decoder_width: int = 512
    decoder_depth: int = 1
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1.0e-3
    log_every: int = 50


@dataclass
class EvalConfig:
    """``eval``, stage 4: deterministic evaluation on the training objects and the test split.

    Args:
        episodes: episodes per split.
        seed: first episode seed (evaluation never reuses training seeds).
        test_split: also evaluate with ``env.test_kwargs``.
        image_strips: the first episode of each split as a PNG strip.
        during_training_every: batches between evaluations while training (0: only at the end).
        during_training_episodes: episodes of each of those.
        reconstruction_frames: finetune: frames of a policy rollout pictured after PPO.
    """

    episodes: int = 100
    seed: int = 1_000_000
    test_split: bool = True
    image_strips: bool = True
    during_training_every: int = 0
    during_training_episodes: int = 10
    reconstruction_frames: int = 8


@dataclass
class PPOVAEConfig:
    """The whole ``recipes/ppo_vae.py`` config (``recipes/configs/ppo_vae/config.yaml``).

    Args:
        seed: seed of torch, the VAE's batches and PPO.
        resume: continue the run ``run_name`` (it must exist).
        device: ``auto`` (a GPU when present), ``cpu``, ``cuda``...
        num_threads: torch intra-op threads (``None``: torch's default).
        progress: progress bars.
        run_name: the run's folder name under ``runs/ppo_vae``.
        stop_after: end the run after ``frames`` or ``encoder`` (``None``: run every stage).
    """

    seed: int = 0
    resume: bool = False
    device: str = "auto"
    num_threads: int | None = None
    progress: bool = True
    # No beta for a frozen run on encoder.checkpoint: vae.beta trains nothing there (the label
    # lied); a fine-tuned one keeps it, its auxiliary VAE loss runs at vae.beta.
    run_name: str = (
        "${encoder.mode}-${env.name}-lat${vae.latent_dim}"
        "${ppo_vae_beta_tag:${oc.select:encoder.checkpoint,null},${vae.beta},${encoder.mode}}"
        "-seed${seed}"
    )
    stop_after: str | None = None
    env: EnvConfig = field(default_factory=EnvConfig)
    encoder: Any = MISSING
    ppo: PPONode = MISSING  # PPONode() would validate its interpolations
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    vae: VAEConfig = field(default_factory=VAEConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# -------------------------------------------------------------------------- train_encoder
def _encoder_node(latent_dim: int, stochastic: bool, family: str = "auto") -> Any:
    # An open mapping, not a dataclass: `+model.encoder.norm=batch` (any EncoderConfig field)
    # keeps working; trl_staterep.modules.EncoderConfig checks the values.
    return field(
        default_factory=lambda: {
            "family": family,
            "latent_dim": latent_dim,
            "stochastic": stochastic,
            "width": None,
            "depth": None,
        }
    )


@dataclass
class VAEModel:
    """``model=vae`` (and ``ae``): reconstruction + beta * KL on a Gaussian code (``VAELoss``).

    Args:
        name: the model's name (run names, summaries).
        loss: the loss family of :func:`trl_staterep.training.make_loss`.
        encoder: the encoder (``family: auto``: conv for images, mlp for state vectors; width
            and depth ``None``: the family's default); any ``EncoderConfig`` field.
        beta: a number, or a schedule such as write-up 002's warm-up
            ``{kind: linear, start: 0.0, end: 1.5, steps: 2000}``.
        deterministic: encode the mean (an autoencoder) instead of sampling.
        likelihood: ``None``: from the decoder (bernoulli for images, gaussian for vectors).
        variance: the gaussian likelihood's fixed variance (states).
        content_weight: > 0 adds an SSIM / feature content term (images).
        content: that term.
        free_bits, recon_weighting, recon_weight, recon_mask_key, recon_mask_weight,
            recon_mask_dilate: ``VAELoss``'s free bits and extra reconstruction terms
            (``loss: vae`` only; ``None``: the loss's default, off). A mask key must be a
            key of the frame batches.
    """

    name: str = "vae"
    loss: str = "vae"
    encoder: dict[str, Any] = _encoder_node(32, True)
    beta: Any = 1.0
    deterministic: bool = False
    likelihood: str | None = None
    variance: float = 0.05
    content_weight: float = 0.0
    content: str = "ssim"
    # VAELoss-only options; None keeps them out of the other families' losses.
    free_bits: float | None = None
    recon_weighting: str | None = None
    recon_weight: float | None = None
    recon_mask_key: str | None = None
    recon_mask_weight: float | None = None
    recon_mask_dilate: int | None = None


@dataclass
class LinearisedModel(VAEModel):
    """``model=linearised`` (write-up 000, Algorithm 1): encode start and goal, interpolate,
    decode every intermediate frame.

    Args:
        method: ``lerp`` or ``slerp``.
        include_endpoints: also reconstruct the start and goal frames (Algorithm 1 does not).
    """

    name: str = "linearised"
    loss: str = "linearised"
    encoder: dict[str, Any] = _encoder_node(8, False)
    beta: Any = 0.0
    deterministic: bool = True
    method: str = "lerp"
    include_endpoints: bool = False


@dataclass
class VAEAModel(VAEModel):
    """``model=vae_a`` (write-up 002, eq. 3-4): beta-VAE on both images of a pair + gamma times
    the action loss.

    Args:
        margin: d_m, a number or ``auto`` (the mean action-pair L1 distance under a reference
            beta-VAE, read from ``margin_reference``).
        margin_reference: an ``encoder.pt`` or a train_encoder run folder.
        gamma: a number or a schedule. Default: write-up 002's, 0 for the first tenth of the
            training (its 50 of 500 epochs, ``warmup_fraction``), then 40 -> 100 over the rest,
            ending at 100 in the last epoch: ``steps`` and ``delay`` null are laid over the
            run's ``train.epochs`` (:func:`~trl_staterep.training.fit_objective_to_training`).
        warmup_fraction: the share of the training a null ``delay`` waits.
        schedule_unit: ``epoch`` or ``step``: how beta and gamma advance.
        distance: ``l1`` (write-up: on the means) or ``l1_squared``.
        on: ``mean`` or ``sample``.
    """

    name: str = "vae_a"
    loss: str = "vae_a"
    encoder: dict[str, Any] = _encoder_node(12, True)
    margin: Any = "auto"
    margin_reference: str | None = None
    gamma: Any = field(
        default_factory=lambda: {
            "kind": "linear",
            "start": 40.0,
            "end": 100.0,
            "steps": None,
            "delay": None,
            "before": 0.0,
        }
    )
    warmup_fraction: float = 0.1
    schedule_unit: str = "epoch"
    distance: str = "l1"
    on: str = "mean"


@dataclass
class ContrastiveModel:
    """``model=siamese`` (write-up 002, eq. 5): a contrastive encoder, no decoder.

    Args:
        name: the model's name.
        loss: ``contrastive``.
        encoder: the encoder (``siamese``: MaxPool -> 2 conv 4x4 -> MaxPool -> FC(12, relu)).
        form: ``writeup`` (eq. 5, margin 0.5) or ``hadsell`` (normalised, margin 1).
        margin: ``None``: the form's default.
        normalize: ``None``: the form's default.
        batch_negatives: weight of the rolled-batch dissimilar term (0: the write-up).
    """

    name: str = "siamese"
    loss: str = "contrastive"
    encoder: dict[str, Any] = _encoder_node(12, False, family="siamese")
    form: str = "writeup"
    margin: float | None = None
    normalize: bool | None = None
    batch_negatives: float = 0.0


def _model_schemas() -> dict[str, type]:
    # One schema per registered loss family that has one (trl_staterep.objectives.registry):
    # the model group lists no loss names here.
    from trl_staterep.objectives.registry import loss_family, loss_family_names

    schemas = {name: loss_family(name).schema_class() for name in loss_family_names()}
    return {name: schema for name, schema in schemas.items() if schema is not None}


@dataclass
class TrainConfig:
    """``train``: the encoder training loop (:func:`trl_staterep.training.train_encoder`).

    Args:
        epochs: passes over the data.
        steps: stop at this many optimiser steps instead (or as well).
        batch_size: samples per step.
        optimizer: ``name`` and the optimiser's arguments (``lr``...); Adam and AdamW on
            CPU also take ``flat`` (unset: by size, a flat update for all parameters,
            :class:`~trl_staterep.training.flat.FlatOptimizer`, up to 262,144 values, where
            it is faster with the same numbers; true: always; false: never).
        grad_clip: gradient-norm clip (``None``: none).
        schedule_unit: beta/gamma schedules advance per ``step`` or ``epoch`` (the model's).
        log_every: steps between scalar logs (interval means).
        checkpoint_every: epochs between checkpoints.
        keep_checkpoints: newest epoch checkpoints kept (``None``: all).
        progress: progress bars.
    """

    epochs: int = 20
    steps: int | None = None
    batch_size: int = 64
    optimizer: dict[str, Any] = field(default_factory=lambda: {"name": "adam", "lr": 1.0e-3})
    grad_clip: float | None = None
    schedule_unit: str = "${oc.select:model.schedule_unit,step}"
    log_every: int = 10
    checkpoint_every: int = 1
    keep_checkpoints: int | None = 2
    progress: bool = True


@dataclass
class TrainEncoderEval:
    """``eval``: observations for the final latent plot and metrics."""

    samples: int = 512


@dataclass
class TrainEncoderConfig:
    """The whole ``recipes/train_encoder.py`` config (``recipes/configs/train_encoder``).

    ``data`` stays an open node: each dataset yaml holds its own keys, checked by
    :func:`trl_staterep.training.make_training_data`.

    Args:
        seed: seed of torch and of the batches.
        run_name: the run's folder name under ``runs/train_encoder``.
        resume: continue the run from its newest checkpoint.
        device: ``cpu``, ``cuda``...
        num_threads: torch intra-op threads (``None``: torch's default).
    """

    seed: int = 0
    run_name: str = "${model.name}-${data.name}-seed${seed}"
    resume: bool = False
    device: str = "cpu"
    num_threads: int | None = None
    model: Any = MISSING
    data: Any = MISSING
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: TrainEncoderEval = field(default_factory=TrainEncoderEval)


def beta_tag(checkpoint: str | None, beta: Any, mode: str | None = None) -> str:
    """``run_name``'s beta part (resolver ``ppo_vae_beta_tag``): ``-beta<vae.beta>``, or
    nothing for a frozen run on ``encoder.checkpoint``, where ``vae.beta`` trains nothing.
    A fine-tuned checkpoint keeps the tag: its auxiliary VAE loss runs at ``vae.beta``.

    Example:
        >>> beta_tag(None, 0.1), beta_tag("runs/x/encoder.pt", 0.1, "frozen")
        ('-beta0.1', '')
        >>> beta_tag("runs/x/encoder.pt", 10, "finetune")
        '-beta10'
    """
    return "" if checkpoint and mode != "finetune" else f"-beta{beta}"


def register_configs(recipe: str | None = None) -> None:
    """Put the schemas of ``recipe`` (``ppo_vae``, ``train_encoder``; ``None``: both) in
    Hydra's ``ConfigStore`` (idempotent; the recipes call it, so ``--help`` lists only theirs).

    ``ppo_vae/config.yaml`` extends ``ppo_vae_schema``; each ``encoder/<mode>.yaml`` extends
    ``schema_<mode>`` of the ``encoder`` group; ``train_encoder/config.yaml`` extends
    ``train_encoder_schema`` and each ``model/<name>.yaml`` a ``schema_<loss>`` of ``model``.

    Example:
        >>> from hydra.core.config_store import ConfigStore
        >>> register_configs()
        >>> "ppo_vae_schema.yaml" in ConfigStore.instance().list("")
        True
    """
    from hydra.core.config_store import ConfigStore

    check_choice("recipe", recipe, ("ppo_vae", "train_encoder", None), owner="register_configs")
    cs = ConfigStore.instance()
    if recipe in ("ppo_vae", None):
        if not OmegaConf.has_resolver("ppo_vae_beta_tag"):
            OmegaConf.register_new_resolver("ppo_vae_beta_tag", beta_tag)
        cs.store(name="ppo_vae_schema", node=PPOVAEConfig)
        for mode, schema in _ENCODER_SCHEMAS.items():
            cs.store(group="encoder", name=f"schema_{mode}", node=schema)
    if recipe in ("train_encoder", None):
        cs.store(name="train_encoder_schema", node=TrainEncoderConfig)
        for name, schema in _model_schemas().items():
            cs.store(group="model", name=f"schema_{name}", node=schema)


# ----------------------------------------------------------------------------- validation
def check_ppo_vae_config(cfg: DictConfig) -> PPOConfig:
    """Check every value of a composed ``ppo_vae`` config before any stage runs.

    Types were checked by Hydra; this checks choices, ranges and combinations, each message
    naming the key. Returns the PPO stage's :class:`PPOConfig`.

    Example:
        >>> cfg = OmegaConf.structured(PPOVAEConfig(encoder=FrozenEncoder()))
        >>> cfg.env.name, cfg.env.image_size = "PointMassPush", 0
        >>> check_ppo_vae_config(cfg)
        Traceback (most recent call last):
        ...
        ValueError: env.image_size must be an int >= 1, got 0
    """
    enc = cfg.encoder
    mode = check_choice("encoder.mode", enc.mode, ENCODER_MODES)
    schema = OmegaConf.get_type(enc)
    if schema is not _ENCODER_SCHEMAS[mode]:
        raise ValueError(
            f"encoder.mode={mode} is set on the {getattr(schema, '__name__', schema)} node: pick "
            f"a mode with encoder={mode} (each mode's keys are in its encoder/<mode>.yaml)"
        )
    if mode == "none":
        check_choice("encoder.pixel_policy", enc.pixel_policy, PIXEL_POLICIES)
    if mode == "finetune":
        check_number("encoder.aux_weight", enc.aux_weight, 0.0)
        check_number("encoder.lr", enc.lr, 0.0, allow_none=True)
    check_int("seed", cfg.seed, 0)  # gymnasium refuses negative seeds, inside the env
    check_int("num_threads", cfg.num_threads, 0, allow_none=True)  # 0, None: torch's default
    if cfg.env.name not in PPO_VAE_ENVS:
        # e.g. BoxStacking, registered but not an env this recipe steps: it failed in gym.
        raise ValueError(
            f"env.name must be one of {list(PPO_VAE_ENVS)} (env=point_mass or env=kuka), got "
            f"{cfg.env.name!r}"
        )
    check_int("env.image_size", cfg.env.image_size, 1)
    check_number("env.success_threshold", cfg.env.success_threshold, allow_none=True)
    c = cfg.collector
    check_int("collector.num_envs", c.num_envs, 1)
    check_int("collector.num_collectors", c.num_collectors, 1)
    e = cfg.eval
    check_int("eval.episodes", e.episodes, 1)
    check_int("eval.seed", e.seed, 0)
    check_int("eval.during_training_every", e.during_training_every, 0)
    if e.during_training_every:
        check_int("eval.during_training_episodes", e.during_training_episodes, 1)
    if mode == "finetune":
        check_int("eval.reconstruction_frames", e.reconstruction_frames, 1)
    ckpt = enc.get("checkpoint")
    stop = cfg.stop_after
    if stop is not None:
        check_choice("stop_after", stop, STOP_STAGES)
        if mode == "none" or ckpt:
            raise ValueError(
                f"stop_after={stop} ends the run after a stage this run skips: it needs "
                "encoder=frozen|finetune and no encoder.checkpoint"
            )
    if mode != "none":
        check_int("vae.latent_dim", cfg.vae.latent_dim, 1)
        check_number("vae.beta", cfg.vae.beta, 0.0)
    if mode != "none" and not ckpt:
        fr, v = cfg.frames, cfg.vae
        check_choice("frames.policy", fr.policy, FRAME_POLICIES)
        if fr.policy == "expert" and cfg.env.name != "PointMassPush":
            raise ValueError(
                "frames.policy=expert exists for PointMassPush; KukaGrasp has 'scripted'"
            )
        check_int("frames.size", fr.size, 1)
        check_int("frames.seed", fr.seed, 0)
        for key in ("epochs", "batch_size", "log_every", "decoder_width", "decoder_depth"):
            check_int(f"vae.{key}", v[key], 1)
        # What the encoder's optimiser refuses (lr=0 too), before stage 1 collects frames.
        from trl_staterep.training.encoder import check_optimizer

        check_optimizer({"name": "adam", "lr": v.lr}, {"lr": "vae.lr"})
        _check_vae_encoder(cfg)
        if fr.policy == "ppo":  # stage 1's own PPO run, on fr.size frames
            ppo_config(cfg, total_frames=fr.size, critic_detach=False, aux_loss_weight=0.0)
    _check_cnn_image_size(cfg, mode)  # after stop_after, whose message says more
    for key in ("progress", "resume"):
        check_bool(key, cfg[key])
    check_logger(cfg.logger)  # backends and mode
    from trl_staterep.rl.config import resolve_device  # rl imports this module

    resolve_device(cfg.device)  # device=cuda without a GPU failed after the frames
    return ppo_config(cfg)


# The envs ppo_vae steps (recipes/configs/ppo_vae/env/*.yaml).
PPO_VAE_ENVS = ("PointMassPush", "KukaGrasp")
# The channels of their frames (both render RGB at env.image_size): what the VAE stage and
# an encoder.checkpoint must encode.
PPO_VAE_FRAME_CHANNELS = 3


def _check_cnn_image_size(cfg: DictConfig, mode: str) -> None:
    """The pixel CNN's smallest image, named in the user's keys (NatureCNN's own message
    suggests a constructor argument the recipe does not have)."""
    from trl_staterep.rl.models import cnn_min_image_size  # rl imports this module

    need, size = cnn_min_image_size(), int(cfg.env.image_size)
    if size >= need:
        return
    if mode == "none" and cfg.encoder.pixel_policy == "cnn":
        raise ValueError(
            f"encoder=none with encoder.pixel_policy=cnn needs env.image_size >= {need} (its "
            f"CNN's 8/4/3 kernels), got {size}: set env.image_size>={need}, or "
            "encoder.pixel_policy=mlp"
        )
    if mode != "none" and not cfg.encoder.get("checkpoint") and cfg.frames.policy == "ppo":
        raise ValueError(
            f"frames.policy=ppo collects the frames with a pixel CNN, which needs "
            f"env.image_size >= {need}, got {size}: set env.image_size>={need}, or "
            "frames.policy=random"
        )


# The vae node's keys stage 2 hands to the encoder's own EncoderConfig.
VAE_ENCODER_KEYS = (
    "family",
    "latent_dim",
    "width",
    "depth",
    "norm",
    "decoder_family",
    "decoder_width",
    "decoder_depth",
)


def _check_vae_encoder(cfg: DictConfig) -> None:
    """Stage 2's encoder settings, by the encoder's own validation (``encoder_config``), before
    the frames are collected; its ``EncoderConfig.<field>`` is named as the user's ``vae.<key>``.
    """
    from trl_staterep.training.encoder import encoder_config  # training imports this module

    spec = {k: cfg.vae[k] for k in VAE_ENCODER_KEYS}
    try:
        encoder_config(
            {**spec, "stochastic": True},
            {"image_size": int(cfg.env.image_size), "channels": PPO_VAE_FRAME_CHANNELS},
        )
    except (TypeError, ValueError) as err:
        # from None: the chained EncoderConfig.<field> message named a key the user has not.
        raise ValueError(str(err).replace("EncoderConfig.", "vae.")) from None


# ----------------------------------------------------------------------------- yaml-typed recipes
def _package_header(path: Path) -> str | None:
    for line in path.read_text().splitlines()[:5]:
        m = re.match(r"#\s*@package\s+(\S+)", line)
        if m:
            return m.group(1)
    return None


def yaml_defaults(config_dir: str | Path, config_name: str = "config") -> DictConfig:
    """A recipe's defaults read from its YAML: ``<config_name>.yaml`` with each group option its
    defaults list selects (``preset: null`` entries skipped), merged where Hydra would put them.

    It is the typed reference of the recipes without a structured schema (``linearised``,
    ``lsr_box_stacking``): :func:`check_like_defaults` compares a composed config with it.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> (d / "logger").mkdir()
        >>> _ = (d / "config.yaml").write_text("defaults: [_self_, {logger: csv}]\\nseed: 0\\n")
        >>> _ = (d / "logger" / "csv.yaml").write_text("backends: [csv]\\n")
        >>> OmegaConf.to_container(yaml_defaults(d))
        {'seed': 0, 'logger': {'backends': ['csv']}}
    """
    root = Path(config_dir)
    primary = OmegaConf.load(root / f"{config_name}.yaml")
    entries = list(primary.pop("defaults", None) or ["_self_"])
    out = OmegaConf.create({})
    for entry in entries:
        if entry == "_self_":
            out = OmegaConf.merge(out, primary)
            continue
        if not OmegaConf.is_dict(entry) or len(entry) != 1:
            continue  # a bare config name: not a group option (none of ours)
        ((key, option),) = entry.items()
        if option is None or OmegaConf.is_list(option):
            continue
        group, _, package = str(key).split(" ")[-1].partition("@")  # "optional x", "x@a.b"
        path = root / group / f"{option}.yaml"
        if not path.is_file():
            continue
        node = OmegaConf.load(path)
        node.pop("defaults", None)
        header = _package_header(path)
        if header == "_global_":
            out = OmegaConf.merge(out, node)
        else:
            target = package or (header if header and header != "_group_" else group)
            OmegaConf.update(out, target, node, merge=True)
    return out


def _kind_of(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if OmegaConf.is_list(value) or isinstance(value, (list, tuple)):
        return "list"
    return "mapping"


# The kinds a key whose default is of the first kind may take. A number may become a mapping
# (a schedule in place of a constant weight) and the reverse; null is always allowed (the
# recipes' own checks say where it is not); a string default takes any scalar.
_ALLOWED_KINDS = {
    "bool": {"bool"},
    "number": {"number", "mapping"},
    "mapping": {"mapping", "number"},
    "string": {"string", "number", "bool"},
    "list": {"list", "number", "string"},  # a single value for a list of them (models=vae)
}


def check_like_defaults(
    cfg: DictConfig, defaults: DictConfig, *, owner: str, skip: tuple[str, ...] = ()
) -> None:
    """Refuse a composed config whose values are not of their defaults' kind, naming the key.

    For the recipes without a structured schema: ``seed=abc`` or ``resume=yes`` would
    otherwise fail (or be read as ``True``) only after the data and training stages. Keys the
    defaults do not have, interpolated defaults and null defaults are not checked; ``skip``
    names subtrees to leave to other checks (dotted keys).

    Example:
        >>> defaults = OmegaConf.create({"seed": 0, "resume": False, "sweep": {"seeds": [0, 1]}})
        >>> check_like_defaults(OmegaConf.create({"seed": 3, "resume": True}), defaults, owner="x")
        >>> check_like_defaults(OmegaConf.create({"seed": "abc"}), defaults, owner="x")
        Traceback (most recent call last):
        ...
        ValueError: x: seed must be a number like its default 0, got 'abc' (a string)
        >>> check_like_defaults(OmegaConf.create({"sweep": {"seeds": [0, "a"]}}), defaults, owner="x")
        Traceback (most recent call last):
        ...
        ValueError: x: sweep.seeds[1] must be a number like its default's items, got 'a' (a string)
    """

    def walk(node: Any, ref: DictConfig, prefix: str) -> None:
        for key in ref:
            path = f"{prefix}{key}"
            if path in skip or key not in node or OmegaConf.is_interpolation(ref, key):
                continue
            default, value = ref[key], node[key]
            want, got = _kind_of(default), _kind_of(value)
            if want == "null" or got == "null":
                continue
            if got not in _ALLOWED_KINDS[want]:
                article = "an" if got[0] in "aeiou" else "a"
                raise ValueError(
                    f"{owner}: {path} must be a {want} like its "
                    f"default {_show(default)}, got {_show(value)} ({article} {got})"
                )
            if want == "mapping" and got == "mapping":
                walk(value, default, f"{path}.")
            elif want == "list" and got == "list":
                kinds = {_kind_of(d) for d in OmegaConf.to_container(default, resolve=False)}
                if len(kinds) == 1 and kinds <= {"number", "bool"}:
                    (item_kind,) = kinds
                    for i, item in enumerate(value):
                        k = _kind_of(item)
                        if k != item_kind:
                            article = "an" if k[0] in "aeiou" else "a"
                            raise ValueError(
                                f"{owner}: {path}[{i}] must be a {item_kind} like its default's "
                                f"items, got {_show(item)} ({article} {k})"
                            )

    walk(cfg, defaults, "")


def as_list(
    value: Any,
    name: str,
    allowed: Any = None,
    *,
    owner: str | None = None,
    kind: type = int,
    minimum: float = 0,
    unique: bool = True,
    empty_ok: bool = False,
) -> list:
    """A config entry that may be one value or a list of them, as a list (order kept).

    The counterpart of :func:`check_like_defaults`, which lets a single value stand for a list
    (``models=vae``): read such an entry through this, so ``seeds=0`` is ``[0]`` and
    ``stages=data`` is ``["data"]``, not the letters of ``"data"``. Items are from ``allowed``
    where it is given, else of ``kind``: ``int`` (ints >= ``minimum``), ``float`` (numbers
    >= ``minimum``) or ``str``. ``unique`` drops repeats; ``empty_ok`` lets ``[]`` stand.

    Example:
        >>> as_list("D_f", "datasets", ("D_f", "D_s")), as_list([0, 2, 0], "seeds")
        (['D_f'], [0, 2])
        >>> as_list(0, "rl.seeds", owner="x", unique=False)
        [0]
        >>> as_list(-1, "rl.seeds", owner="x")
        Traceback (most recent call last):
        ...
        ValueError: x: rl.seeds must hold ints >= 0, got -1
    """
    lead = f"{owner}: {name}" if owner else name
    if isinstance(value, (str, int, float)) and not isinstance(value, bool):
        items = [value]
    elif OmegaConf.is_list(value) or isinstance(value, (list, tuple)):
        items = list(value)
    else:
        raise ValueError(f"{lead} must be a value or a list of values, got {_show(value)}")
    if not items and not empty_ok:
        raise ValueError(f"{lead} must not be empty")
    out: list = []
    for item in items:
        if allowed is not None:
            check_choice(name, item, tuple(allowed), owner=owner)
        elif kind is str:
            if not isinstance(item, str):
                raise ValueError(f"{lead} must hold strings, got {item!r}")
        elif kind is float:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not item >= minimum:
                raise ValueError(f"{lead} must hold numbers >= {minimum}, got {item!r}")
            item = float(item)
        elif isinstance(item, bool) or not isinstance(item, int) or item < minimum:
            raise ValueError(f"{lead} must hold ints >= {minimum}, got {item!r}")
        if not unique or item not in out:
            out.append(item)
    return out


def _show(value: Any) -> str:
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value)
    return repr(value)
