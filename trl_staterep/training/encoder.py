"""The encoder training loop: any representation ``LossModule``, checkpointed and resumable.

:func:`train_encoder` is the one loop behind ``recipes/train_encoder.py`` and the encoder
stage of the other recipes. Per step: the loss's ``loss_*`` terms are summed, checked for
NaN/inf (:func:`~trl_staterep.validation.check_finite`, before any update), back-propagated
and applied; the loss's schedule step advances. Every ``log_every`` steps the interval means
of the loss terms and diagnostics go to the logger under ``encoder/...``. After each epoch:
pictures (reconstructions, interpolation, or latent codes) and a checkpoint
``run_dir/checkpoints/epoch_XXXX.pt`` holding encoder, decoder, optimiser state, loss state
(schedule step), the torch/numpy/Python RNG states (:func:`~trl_staterep.modules.checkpoint.rng_state`), epoch/step counters and the resolved config, written atomically
(``save_encoder``), with the same config as YAML beside it. ``resume=True`` continues from
the newest checkpoint exactly where the uninterrupted run would have been; a resume whose
resolved config differs from the checkpoint's in a key that changes the numbers (anything
but :data:`RESUME_NEUTRAL_KEYS`: run length, logging, device) is refused, naming each key
(:func:`check_resume_config`, which the recipes' own resume checks use too).

:func:`make_loss` and :func:`encoder_config` turn the recipe's ``model`` config into a
loss module (the loss family's builder, from :mod:`trl_staterep.objectives.registry`: this
module names no loss); :func:`make_optimizer` builds an optimiser from a small mapping.
"""

from __future__ import annotations

import math
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from tqdm.auto import tqdm

from trl_staterep.modules import (
    EncoderConfig,
    StateDecoder,
    StateEncoder,
    load_encoder,
    read_checkpoint,
    save_encoder,
)
from trl_staterep.modules.checkpoint import remove_orphaned_tmp, rng_state, set_rng_state
from trl_staterep.objectives import check_fits_training, estimate_margin, fit_to_training
from trl_staterep.objectives.registry import LossRequest, loss_family
from trl_staterep.training.flat import FLAT_MAX_NUMEL, FlatOptimizer
from trl_staterep.validation import check_device, check_finite

__all__ = [
    "CHECKPOINT_FORMAT",
    "FLAT_MAX_NUMEL",
    "RESUME_NEUTRAL_KEYS",
    "TrainResult",
    "check_optimizer",
    "check_resume_config",
    "check_resume_run",
    "encoder_config",
    "find_checkpoints",
    "fit_objective_to_training",
    "make_loss",
    "make_optimizer",
    "optimizer_name",
    "resume_config_differences",
    "train_encoder",
    "train_step",
    "training_units",
]

CHECKPOINT_FORMAT = "trl_staterep.train_encoder"
_CKPT_GLOB = "epoch_*.pt"
_OPTIMIZERS = {
    "adam": torch.optim.Adam,
    "adamw": torch.optim.AdamW,
    "sgd": torch.optim.SGD,
    "rmsprop": torch.optim.RMSprop,
}
SCHEDULE_UNITS = ("step", "epoch")
# Keys of a model config that describe the run, not the loss's keyword arguments.
_NOT_LOSS_OPTIONS = (
    "loss",
    "name",
    "encoder",
    "margin_reference",
    "schedule_unit",
    "warmup_fraction",
)


# ============================================================================ building


def make_optimizer(
    spec: torch.optim.Optimizer | Mapping[str, Any] | None, params: Iterable[nn.Parameter]
) -> torch.optim.Optimizer:
    """An optimiser from ``{"name": "adam" | "adamw" | "sgd" | "rmsprop", "lr": ..., **kwargs}``.

    Adam and AdamW on CPU run flat (:class:`~trl_staterep.training.flat.FlatOptimizer`: one
    concatenated copy of the parameters, the same numbers bit for bit in fewer kernel
    launches) when the model has at most :data:`FLAT_MAX_NUMEL` parameter values (small
    models, where the launches are the cost), or always with ``flat: true``; never with
    ``flat: false`` or ``fused``, ``capturable``, ``differentiable``. Their multi-tensor
    kernels (``foreach``) are on unless asked off.

    Args:
        spec: a mapping as above (``None``: Adam, lr 1e-3, write-up 001's setting), or an
            optimiser, returned as it is.
        params: the parameters to optimise.

    Example:
        >>> opt = make_optimizer({"name": "adam", "lr": 3e-4}, nn.Linear(2, 2).parameters())
        >>> type(opt).__name__, opt.optimizer_class.__name__, opt.param_groups[0]["lr"]
        ('FlatOptimizer', 'Adam', 0.0003)
        >>> type(make_optimizer({"name": "adam", "flat": False}, nn.Linear(2, 2).parameters())).__name__
        'Adam'
    """
    if isinstance(spec, torch.optim.Optimizer):
        return spec
    kwargs = dict(spec or {"name": "adam", "lr": 1e-3})
    name = str(kwargs.pop("name", "adam")).lower()
    if name not in _OPTIMIZERS:
        raise ValueError(f"optimizer name must be one of {sorted(_OPTIMIZERS)}, got {name!r}.")
    lr = kwargs.pop("lr", 1e-3)
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr < math.inf:
        raise ValueError(f"optimizer lr must be a finite number > 0, got {lr!r}.")
    flat = kwargs.pop("flat", None)
    if flat is not None and not isinstance(flat, bool):
        raise ValueError(f"optimizer flat must be true, false or null (by size), got {flat!r}.")
    if "betas" in kwargs:
        kwargs["betas"] = tuple(kwargs["betas"])
    params = [p for p in params if p.requires_grad]
    if not params:
        raise ValueError("make_optimizer: no trainable parameters.")
    if name in ("adam", "adamw"):
        # torch runs Adam's per-tensor loop on CPU unless asked; the multi-tensor kernels give
        # the same values bit for bit (benchmarks/bit_identity.py), in fewer Python-level ops
        # (1.1x a whole step of the 8-D MLP VAE, benchmarks/bench_train_step.py). ``fused``
        # excludes them (and gives other last bits: it is an explicit choice).
        if not kwargs.get("fused"):
            kwargs.setdefault("foreach", True)
        if flat is None:
            flat = sum(p.numel() for p in params) <= FLAT_MAX_NUMEL
        if (
            flat
            and not any(kwargs.get(k) for k in ("fused", "capturable", "differentiable"))
            and all(p.device.type == "cpu" and not p.is_sparse for p in params)
            and len({p.dtype for p in params}) == 1
        ):
            return FlatOptimizer(params, _OPTIMIZERS[name], lr=float(lr), **kwargs)
    return _OPTIMIZERS[name](params, lr=float(lr), **kwargs)


def check_optimizer(
    spec: Mapping[str, Any] | None,
    key: str | Mapping[str, str] = "optimizer",
    *,
    owner: str | None = None,
) -> None:
    """Refuse an optimiser spec that :func:`make_optimizer` would refuse, naming config keys.

    It builds the optimiser, as training will, on one dummy parameter, so a recipe refuses
    ``lr=-1``, an unknown ``name`` or a keyword the optimiser does not take before any data is
    made; :func:`make_optimizer`'s own checks decide, none are repeated here.

    Args:
        spec: the optimiser spec, as :func:`make_optimizer` takes it.
        key: the config node holding the spec (its fields are ``<key>.<field>``), or a
            ``{field: config key}`` mapping where the fields live elsewhere.
        owner: leads the message (a recipe's name).

    Example:
        >>> check_optimizer({"name": "adam", "lr": -1.0}, "train.optimizer", owner="lsr")
        Traceback (most recent call last):
        ...
        ValueError: lsr: train.optimizer.lr must be a finite number > 0, got -1.0.
    """
    from trl_staterep.validation import as_config_error

    spec = dict(spec or {})
    if isinstance(key, str):
        keys, node = {f: f"{key}.{f}" for f in ("name", "lr", *spec)}, key
    else:
        keys, node = dict(key), None
    try:
        make_optimizer(spec, [nn.Parameter(torch.zeros(1))])
    except (TypeError, ValueError) as err:
        raise as_config_error(err, keys, node=node, owner=owner) from None


def optimizer_name(optimizer: torch.optim.Optimizer) -> str:
    """The optimiser's class name as checkpoints record it (a flat one's wrapped class).

    Example:
        >>> optimizer_name(make_optimizer({"name": "adamw"}, nn.Linear(2, 2).parameters()))
        'AdamW'
    """
    return getattr(optimizer, "optimizer_class", type(optimizer)).__name__


def encoder_config(spec: Mapping[str, Any], input_fields: Mapping[str, int]) -> EncoderConfig:
    """An :class:`EncoderConfig` from a model's ``encoder`` mapping plus the data's input fields.

    ``family: auto`` (or missing) picks ``conv`` for images and ``mlp`` for vectors; the
    input description (``image_size`` + ``channels``, or ``input_dim``) comes from the data,
    so one model config serves every dataset.

    Example:
        >>> encoder_config({"family": "auto", "latent_dim": 8}, {"input_dim": 8}).family
        'mlp'
        >>> encoder_config({"latent_dim": 8}, {"image_size": 32, "channels": 3}).family
        'conv'
    """
    cfg = {k: v for k, v in dict(spec).items() if v is not None or k == "stochastic"}
    for k in ("image_size", "channels", "input_dim"):
        if k in cfg and k in input_fields and cfg[k] != input_fields[k]:
            raise ValueError(
                f"model.encoder.{k}={cfg[k]!r} contradicts the data ({k}={input_fields[k]!r}); "
                "leave it out: it is read from the data."
            )
        if k in cfg and k not in input_fields:
            # image_size for vector data (or input_dim for images) was dropped without a word
            kind = "images" if "image_size" in input_fields else "vectors"
            raise ValueError(
                f"model.encoder.{k}={cfg[k]!r} contradicts the data: it holds {kind} "
                f"({input_fields}); leave it out: it is read from the data."
            )
        cfg.pop(k, None)
    if cfg.get("family", "auto") == "auto":
        cfg["family"] = "conv" if "image_size" in input_fields else "mlp"
    cfg.update(input_fields)
    return EncoderConfig.from_dict(cfg)


def make_loss(
    model: Mapping[str, Any],
    encoder: StateEncoder,
    decoder: StateDecoder | None = None,
    *,
    frame_key: str = "pixels",
    margin_pairs: Iterable[TensorDictBase] | None = None,
) -> nn.Module:
    """The representation loss a ``model`` config names, around ``encoder`` (and ``decoder``).

    Args:
        model: ``loss`` (a registered loss family,
            :func:`~trl_staterep.objectives.registry.loss_family_names`: ``"vae"``,
            ``"linearised"``, ``"vae_a"``, ``"contrastive"``, or one a module registered) and
            the loss's keyword arguments, its family's ``options`` (``beta``,
            ``deterministic``, ``likelihood``, ``variance``, ``content_weight``, ``content``;
            ``method``, ``include_endpoints``; ``margin``, ``gamma``, ``distance``, ``on``;
            ``form``, ``normalize``).
            ``model.margin`` for ``vae_a`` is a number, or ``"auto"``: write-up 002's d_m,
            the mean action-pair L1 distance under the reference encoder stored at
            ``model.margin_reference`` (a checkpoint file or a train_encoder run folder).
            Other keys (``name``, ``encoder``, ``margin_reference``, ``schedule_unit``) are
            ignored here.
        encoder: the encoder.
        decoder: the decoder (every loss family with ``needs_decoder``: all but
            ``contrastive``).
        frame_key: the observation key of frame batches (``vae``).
        margin_pairs: loss-ready pair batches to estimate ``margin="auto"`` on.

    Returns:
        The loss module.

    Example:
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> enc_cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
        >>> loss = make_loss({"loss": "vae", "beta": 0.5}, build_encoder(enc_cfg),
        ...                  build_decoder(enc_cfg), frame_key="state")
        >>> type(loss).__name__, loss.tensor_keys.pixels
        ('VAELoss', 'state')
    """
    kind = model.get("loss")
    family = loss_family(kind)
    kw = {k: _plain(v) for k, v in model.items() if k not in _NOT_LOSS_OPTIONS}
    # A None option is "the loss's default": schema fields of another family stay unset.
    unknown = sorted(k for k, v in kw.items() if v is not None and k not in family.options)
    if unknown:
        raise ValueError(
            f"model options {unknown} do not apply to loss {kind!r}; accepted: {sorted(family.options)}."
        )
    if family.needs_decoder and decoder is None:
        raise ValueError(f"loss {kind!r} needs a decoder.")
    # None means "the loss's default" for every option (vae_a's margin: estimate it).
    request = LossRequest(
        encoder,
        decoder,
        {k: v for k, v in kw.items() if v is not None},
        model=model,
        frame_key=frame_key,
        margin_pairs=margin_pairs,
        auto_margin=lambda distance: _auto_margin(model, encoder, margin_pairs, distance),
    )
    return family.build(request)


def training_units(
    epochs: int | None, steps: int | None, steps_per_epoch: int | None, unit: str = "step"
) -> int | None:
    """How many schedule units (``"epoch"`` or ``"step"``) a training of ``epochs`` epochs
    and/or ``steps`` optimiser steps runs; ``None`` where that is not known up front.

    Example:
        >>> training_units(20, None, 50, "epoch"), training_units(20, 700, 50, "step")
        (20, 700)
    """
    if unit == "epoch":
        if steps is None or not steps_per_epoch:
            return epochs
        by_steps = math.ceil(steps / steps_per_epoch)
        return by_steps if epochs is None else min(epochs, by_steps)
    total = epochs * steps_per_epoch if (epochs is not None and steps_per_epoch) else None
    if steps is not None:
        total = steps if total is None else min(total, steps)
    return total


def fit_objective_to_training(
    model: Mapping[str, Any], units: int | None, warmup_fraction: float | None = None
) -> dict[str, Any]:
    """``model`` with each linear schedule whose ``steps`` (or ``delay``) is ``None`` laid
    over a training of ``units`` schedule units
    (:func:`~trl_staterep.objectives.schedules.fit_to_training`): write-up 002's gamma, 0 for
    a tenth of the training and then 40 -> 100, at any training length.

    ``warmup_fraction`` (default: the model's own ``warmup_fraction`` key, else 0) sizes a
    ``None`` delay.

    Example:
        >>> vae_a = {"loss": "vae_a", "warmup_fraction": 0.1, "gamma": {"kind": "linear",
        ...          "start": 40.0, "end": 100.0, "steps": None, "delay": None, "before": 0.0}}
        >>> g = fit_objective_to_training(vae_a, 20)["gamma"]
        >>> g["delay"], g["steps"]
        (2, 17)
    """
    out = dict(model)
    frac = model.get("warmup_fraction", 0.0) if warmup_fraction is None else warmup_fraction
    for key, value in model.items():
        if not (isinstance(value, Mapping) and value.get("kind") == "linear"):
            continue
        if value.get("steps") is not None and value.get("delay", 0) is not None:
            continue
        if not units:
            raise ValueError(
                f"model.{key}: a linear schedule with steps or delay null is laid over the "
                "training, whose length is not known here; give train.epochs (or train.steps), "
                "or the schedule's steps and delay"
            )
        out[key] = fit_to_training(dict(value), units, float(frac or 0.0))
    return out


def _hyper(value: Any) -> Any:
    # betas come back from a checkpoint as a list or a tuple
    return tuple(value) if isinstance(value, (list, tuple)) else value


def _plain(value: Any) -> Any:
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            return OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf ships with hydra-core
        pass
    return value


def _auto_margin(
    model: Mapping[str, Any],
    encoder: StateEncoder,
    pairs: Iterable[TensorDictBase] | None,
    distance: str,
) -> float:
    ref = model.get("margin_reference")
    if not ref:
        raise ValueError(
            "model.margin=auto estimates d_m (write-up 002) on a reference beta-VAE: set "
            "model.margin_reference=<encoder checkpoint or train_encoder run folder> (e.g. the "
            "run of `model=vae data=box_stacking`), or give model.margin=<number>."
        )
    path = Path(str(ref))
    if path.is_dir():
        path = path / "encoder.pt" if (path / "encoder.pt").exists() else _newest(path)
    if not path.is_file():
        raise FileNotFoundError(f"model.margin_reference: no encoder checkpoint at {str(path)!r}.")
    reference = load_encoder(path)
    if reference.input_spec != encoder.input_spec:
        raise ValueError(
            f"model.margin_reference {str(path)!r} expects input {reference.input_spec['shape']}, "
            f"but this run's data is {encoder.input_spec['shape']}."
        )
    if pairs is None:
        raise ValueError("model.margin=auto needs the training pairs (margin_pairs).")
    return float(estimate_margin(reference, pairs, distance=distance))


def _newest(run_dir: Path) -> Path:
    found = find_checkpoints(run_dir / "checkpoints")
    if not found:
        raise FileNotFoundError(f"{str(run_dir)!r} holds neither encoder.pt nor checkpoints/.")
    return found[-1]


# ============================================================================ resume

# Keys of a run config (train_encoder's; a key names itself and everything under it) that may
# change when a run is resumed: how long it trains (a resume may extend train.epochs /
# train.steps), how it reports (progress, logs, checkpoints kept, the final evaluation) and
# where it runs. Every other key (model.*, data.*, train.batch_size, train.grad_clip,
# train.optimizer, train.schedule_unit, seed...) changes the numbers a step computes, so a
# resume under another value would continue one run's model under another run's settings.
RESUME_NEUTRAL_KEYS = (
    "resume",
    "run_name",
    "device",
    "num_threads",
    "progress",
    "logger",
    "eval",
    "train.epochs",
    "train.steps",
    "train.progress",
    "train.log_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
)

_ABSENT = "<absent>"


def _leaf(value: Any) -> Any:
    # a list read back from YAML / JSON equals the tuple it was saved from
    if isinstance(value, (list, tuple)):
        return tuple(_leaf(v) for v in value)
    if isinstance(value, Mapping):
        return {k: _leaf(v) for k, v in value.items()}
    return value


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping) and (value or not prefix):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: _leaf(value)}


def _is_path_key(key: str) -> bool:
    last = key.rsplit(".", 1)[-1]
    return last in ("path", "root", "dir") or last.endswith(("_path", "_root", "_dir"))


def _same_place(stored: Any, requested: Any) -> bool | None:
    """Whether two spellings of a path key name one place: True, False, or None where it
    cannot be told (a relative stored path that does not exist from here: it was relative to
    the first call's working directory, which the record does not keep)."""
    if not (isinstance(stored, str) and isinstance(requested, str)):
        return False
    a, b = Path(stored).expanduser(), Path(requested).expanduser()
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    if a.resolve() == b.resolve():
        return True
    return None if (not a.is_absolute() and not a.exists() and b.exists()) else False


def _is_neutral(key: str, neutral: Iterable[str]) -> bool:
    return any(key == n or key.startswith(f"{n}.") for n in neutral)


def resume_config_differences(
    stored: Mapping[str, Any], requested: Mapping[str, Any], neutral: Iterable[str] = ()
) -> list[tuple[str, Any, Any]]:
    """The dotted keys whose values differ between a run's stored config and a resume's.

    Both configs are plain nested mappings (resolved); a key only one of them holds counts as
    a difference (its value on the other side is ``"<absent>"``). Keys in ``neutral``, and
    everything under them, are not compared.

    Returns:
        ``(key, stored value, requested value)`` for each differing key, sorted by key.

    Example:
        >>> resume_config_differences(
        ...     {"model": {"beta": 1.0}, "train": {"epochs": 2}},
        ...     {"model": {"beta": 0.25}, "train": {"epochs": 4}},
        ...     neutral=["train.epochs"],
        ... )
        [('model.beta', 1.0, 0.25)]
    """
    neutral = tuple(neutral)
    a, b = _flatten(_plain(dict(stored))), _flatten(_plain(dict(requested)))
    out = []
    for key in sorted(set(a) | set(b)):
        if _is_neutral(key, neutral):
            continue
        have, want = a.get(key, _ABSENT), b.get(key, _ABSENT)
        if have != want:
            out.append((key, have, want))
    return out


def check_resume_config(
    stored: Mapping[str, Any] | None,
    requested: Mapping[str, Any] | None,
    *,
    neutral: Iterable[str] = RESUME_NEUTRAL_KEYS,
    source: str,
    hint: str = "",
) -> None:
    """Refuse to resume a run whose stored config differs from the requested one.

    The one place where a resume compares configs (``train_encoder``'s checkpoints, the
    recipes' run records): a value that changes the numbers (a loss weight, the data, the
    batch size...) would otherwise be taken midway and the run's records would show only the
    new one.

    Args:
        stored: the config the run was trained with (``None``: an older record that kept none;
            the resume goes on, with a warning).
        requested: the resumed call's resolved config (``None``: nothing to compare).
        neutral: keys that may change on a resume (see :data:`RESUME_NEUTRAL_KEYS`).
        source: what holds ``stored``, named in the messages.
        hint: appended to the error message.

    Raises:
        ValueError: ``... does not match the requested run (key: stored X, requested Y; ...)``.
    """
    if requested is None:
        return
    if stored is None:
        warnings.warn(
            f"resume: {source} records no run config (an older run), so the requested config "
            "could not be compared with the one it was trained with.",
            stacklevel=2,
        )
        return
    diffs = resume_config_differences(stored, requested, neutral)
    # A path spelled another way (relative / absolute, from another working directory) that
    # names the same folder is the same setting; one that cannot be told apart is warned.
    unknown = []
    for key, have, want in list(diffs):
        if _is_path_key(key) and _ABSENT not in (have, want):
            same = _same_place(have, want)
            if same is not False:
                diffs.remove((key, have, want))
            if same is None:
                unknown.append(f"{key} (stored {have!r}, requested {want!r})")
    if unknown:
        warnings.warn(
            f"resume: {source} records {', '.join(unknown)} relative to the first call's "
            "working directory; taken to be the same place.",
            stacklevel=2,
        )
    # A key on one side only is most often a config key that another version of the package
    # added or removed (the run cannot say what value it trained with): warned, not refused,
    # so an upgrade does not strand a half-trained run. A value on both sides must match.
    drift = [key for key, have, want in diffs if _ABSENT in (have, want)]
    if drift:
        warnings.warn(
            f"resume: {source} and the requested run do not hold the same config keys "
            f"({', '.join(drift)}: written by another version?); resumed without comparing them.",
            stacklevel=2,
        )
    problems = [
        f"{key}: stored {have!r}, requested {want!r}"
        for key, have, want in diffs
        if _ABSENT not in (have, want)
    ]
    if problems:
        raise ValueError(
            f"resume: {source} does not match the requested run ({'; '.join(problems)}). "
            "These settings change what the run computes, so the resumed part would train "
            f"under other ones than the part before it. {hint}".rstrip()
        )


def _own_config_hint(checkpoint: Path) -> str:
    # the .yaml beside a checkpoint is a copy for people; a copied or pruned folder may hold
    # the .pt alone, whose extra["config"] is what was compared
    yaml = checkpoint.with_suffix(".yaml")
    where = (
        f"saved in {yaml}" if yaml.is_file() else f"stored in {checkpoint} under extra['config']"
    )
    return f"Resume with the run's own config ({where}) or use another run folder."


def check_resume_run(
    run_dir: str | os.PathLike,
    config: Mapping[str, Any] | None,
    neutral: Iterable[str] = RESUME_NEUTRAL_KEYS,
) -> Path | None:
    """:func:`check_resume_config` of the newest checkpoint in ``run_dir/checkpoints``
    against ``config``, for a recipe to call before it writes anything into the run folder
    (``train_encoder`` checks the same when it restores the checkpoint). Returns the
    checkpoint compared, or None when the folder holds none."""
    found = find_checkpoints(Path(run_dir) / "checkpoints")
    if not found:
        return None
    extra = read_checkpoint(found[-1]).get("extra") or {}
    check_resume_config(
        extra.get("config"),
        config,
        neutral=neutral,
        source=f"the checkpoint {found[-1]}",
        hint=_own_config_hint(found[-1]),
    )
    return found[-1]


# ============================================================================ the loop


@dataclass
class TrainResult:
    """What :func:`train_encoder` returns.

    Attributes:
        run_dir: the run folder.
        checkpoint: the newest training checkpoint (with optimiser state), or None.
        encoder_path: ``run_dir/encoder.pt``: the final encoder (+ decoder), no optimiser state.
        epochs: epochs completed.
        steps: optimiser steps completed.
        history: one dict per epoch: ``epoch``, ``step``, ``loss`` and every ``loss_*`` term
            and diagnostic (epoch means), ``time_s``.
        first_loss: total loss of the run's first step (kept across resumes).
        final_loss: mean total loss of the last epoch.
        wall_time_s: time spent in this call.
        resumed_from: the checkpoint this call resumed from, or None.
    """

    run_dir: Path
    checkpoint: Path | None
    encoder_path: Path | None
    epochs: int
    steps: int
    history: list[dict[str, float]] = field(default_factory=list)
    first_loss: float | None = None
    final_loss: float | None = None
    wall_time_s: float = 0.0
    resumed_from: Path | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable figures for a run summary."""
        last = self.history[-1] if self.history else {}
        return {
            "epochs": self.epochs,
            "steps": self.steps,
            "first_loss": self.first_loss,
            "final_loss": self.final_loss,
            "final": {k: v for k, v in last.items() if k not in ("epoch", "step")},
            "wall_time_s": self.wall_time_s,
            "checkpoint": str(self.checkpoint) if self.checkpoint else None,
            "encoder_path": str(self.encoder_path) if self.encoder_path else None,
            "resumed_from": str(self.resumed_from) if self.resumed_from else None,
        }


class _Meter:
    """Cumulative sums of the loss outputs (finite values only), read between marks.

    A step only appends its values (a vector, or a tuple of 0-d tensors of one dtype); they
    are folded into the running sums when a mean is read, so there is no device sync and
    almost no work per step: the tuples of all steps since the last fold are stacked in one
    kernel then, not one per step. Interval and epoch means are differences between the sums
    and a mark taken when the interval or epoch began.
    """

    def __init__(self) -> None:
        self.keys: list[str] | None = None
        self.sum: torch.Tensor | None = None
        self.count: torch.Tensor | None = None
        self._pending: list[torch.Tensor | tuple[torch.Tensor, ...]] = []

    def add(self, values: torch.Tensor | tuple[torch.Tensor, ...], keys: list[str]) -> None:
        if self.keys is None:
            self.keys = keys
        self._pending.append(values)

    def _fold(self) -> None:
        if not self._pending:
            return
        rows, self._pending = self._pending, []
        with torch.no_grad():  # the values as they are; no graph for the meter's copy
            if all(isinstance(r, tuple) for r in rows):
                flat = torch.stack([t for r in rows for t in r]).view(len(rows), -1)
            else:
                flat = torch.stack([torch.stack(r) if isinstance(r, tuple) else r for r in rows])
        # float64 sums: float32 running sums drop small terms once the sum is large.
        v = flat.double()
        finite = torch.isfinite(v)
        s, c = v.masked_fill(~finite, 0.0).sum(0), finite.sum(0).to(v.dtype)
        if self.sum is None:
            self.sum, self.count = s, c
        else:
            self.sum, self.count = self.sum + s, self.count + c

    def mark(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        self._fold()
        return None if self.sum is None else (self.sum, self.count)

    def state(
        self, marks: Mapping[str, tuple[torch.Tensor, torch.Tensor] | None]
    ) -> dict[str, Any]:
        """The sums and the given marks as plain lists, for a checkpoint."""
        self._fold()
        if self.sum is None:
            return {}

        def plain(m):
            return None if m is None else [m[0].cpu().tolist(), m[1].cpu().tolist()]

        return {
            "keys": list(self.keys),
            "sums": plain((self.sum, self.count)),
            "marks": {name: plain(m) for name, m in marks.items()},
        }

    def load_state(self, state: Mapping[str, Any] | None) -> dict[str, Any]:
        """Restores :meth:`state`'s sums; returns its marks as the pairs :meth:`mark` gives."""
        if not state or not state.get("sums"):
            return {}

        def pair(m):
            if m is None:
                return None
            return (
                torch.tensor(m[0], dtype=torch.float64),
                torch.tensor(m[1], dtype=torch.float64),
            )

        self.keys = list(state["keys"])
        self.sum, self.count = pair(state["sums"])
        self._pending = []
        return {name: pair(m) for name, m in (state.get("marks") or {}).items()}

    def means_since(self, mark: tuple[torch.Tensor, torch.Tensor] | None) -> dict[str, float]:
        self._fold()
        if self.sum is None:
            return {}
        s, c = self.sum, self.count
        if mark is not None:
            s, c = s - mark[0], c - mark[1]
        s, c = s.cpu().tolist(), c.cpu().tolist()
        return {k: s[i] / c[i] for i, k in enumerate(self.keys) if c[i] > 0}


def find_checkpoints(ckpt_dir: str | os.PathLike) -> list[Path]:
    """The training checkpoints ``epoch_XXXX.pt`` in ``ckpt_dir``, oldest first.

    Example:
        >>> import tempfile
        >>> find_checkpoints(tempfile.mkdtemp())
        []
    """
    ckpt_dir = Path(ckpt_dir)
    if not ckpt_dir.is_dir():
        return []
    # By epoch number: as text, epoch_10001 sorted before epoch_9999 and was the one removed.
    return sorted(
        (p for p in ckpt_dir.glob(_CKPT_GLOB) if p.is_file()),
        key=lambda p: (int(p.stem.split("_")[1]) if p.stem.split("_")[1].isdigit() else -1, p.name),
    )


def train_step(
    loss_module: nn.Module,
    batch: TensorDictBase,
    optimizer: torch.optim.Optimizer,
    *,
    step: int,
    grad_clip: float | None = None,
    last_checkpoint: str | None = None,
) -> tuple[TensorDictBase, torch.Tensor]:
    """One optimiser step on ``batch``: loss terms, NaN check, backward, update.

    Args:
        loss_module: a representation loss (``loss_*`` outputs).
        batch: the loss's input.
        optimizer: the optimiser.
        step: the number this step gets (1-based), for the NaN message.
        grad_clip: clip the gradient norm to this value (``None``: no clipping).
        last_checkpoint: named in the NaN message.

    Returns:
        ``(loss outputs, total loss)``.

    Raises:
        FloatingPointError: a ``loss_*`` term is NaN or inf; nothing was updated.

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> from trl_staterep.objectives import VAELoss
        >>> cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
        >>> loss = VAELoss(build_encoder(cfg), build_decoder(cfg)); loss.set_keys(pixels="x")
        >>> opt = torch.optim.Adam(loss.parameters(), 1e-3)
        >>> out, total = train_step(loss, TensorDict({"x": torch.randn(8, 4)}, [8]), opt, step=1)
        >>> total.ndim
        0
    """
    out = loss_module(batch)
    terms = [out.get(k) for k in out.keys() if isinstance(k, str) and k.startswith("loss_")]
    if not terms:
        raise ValueError(
            f"{type(loss_module).__name__} returned no 'loss_*' entry (keys: {list(out.keys())}); "
            "train_step optimises their sum."
        )
    # Left to right from the first term: the values of the builtin sum (0 + a == a), one add less.
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    # The sum is finite iff every term is: one check per step; the per-term message on failure.
    # ``item()`` + ``math.isfinite``: the same test as ``torch.isfinite`` without a kernel launch.
    if not math.isfinite(total.item()):
        check_finite(out, step=step, checkpoint=last_checkpoint)
        raise FloatingPointError(f"Non-finite total loss at step {step}: {float(total)}.")
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(
            [p for g in optimizer.param_groups for p in g["params"]], grad_clip
        )
    optimizer.step()
    return out, total


def _epoch_batches(data: Any) -> tuple[Callable[[int], Iterable[TensorDictBase]], int | None]:
    if hasattr(data, "batches") and callable(data.batches):
        return data.batches, getattr(data, "steps_per_epoch", None)
    if callable(data) and not hasattr(data, "__iter__"):
        return data, getattr(data, "steps_per_epoch", None)
    if isinstance(data, Iterable):
        n = len(data) if isinstance(data, (list, tuple)) else getattr(data, "steps_per_epoch", None)
        return (lambda epoch: data), n
    raise TypeError(
        "data must be an EncoderData (trl_staterep.training.datasets), a callable "
        f"epoch -> iterable of TensorDicts, or an iterable of TensorDicts; got {type(data).__name__}."
    )


def _write_yaml_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    from omegaconf import OmegaConf

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    tmp.write_text(OmegaConf.to_yaml(OmegaConf.create(dict(payload))))
    os.replace(tmp, path)


def _loss_state(loss_module: nn.Module) -> dict[str, Any]:
    # The weights are stored once, as the checkpoint's encoder / decoder.
    return {
        k: v
        for k, v in loss_module.state_dict().items()
        if not k.startswith(("encoder.", "decoder."))
    }


def _config_diff(found: Mapping[str, Any], wanted: Mapping[str, Any]) -> dict[str, tuple]:
    a, b = EncoderConfig.from_dict(found), EncoderConfig.from_dict(wanted)
    return a.diff(b)


def _restore(
    path: Path,
    loss_module: nn.Module,
    encoder: StateEncoder,
    decoder: StateDecoder | None,
    optimizer: torch.optim.Optimizer,
    schedule_unit: str,
    run_config: Mapping[str, Any] | None = None,
    neutral: Iterable[str] = RESUME_NEUTRAL_KEYS,
) -> dict[str, Any]:
    payload = read_checkpoint(path)
    extra = payload.get("extra") or {}
    if extra.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"resume: {path} is an encoder checkpoint but not a train_encoder one (no optimiser "
            "state); start a new run (its encoder can initialise it) instead of resuming."
        )
    hint = _own_config_hint(path)
    # The run config first: a loss weight, the data or the batch size changed on a resume were
    # taken midway, and the run's records then showed only the new values.
    check_resume_config(
        extra.get("config"), run_config, neutral=neutral, source=f"the checkpoint {path}", hint=hint
    )
    problems = []
    for k, (have, want) in _config_diff(payload["config"], encoder.config).items():
        problems.append(f"encoder.{k}: checkpoint {have!r}, requested {want!r}")
    stored_dec = payload.get("decoder")
    if (stored_dec is None) != (decoder is None):
        problems.append(
            f"decoder: checkpoint {'has none' if stored_dec is None else 'has one'}, "
            f"requested {'none' if decoder is None else 'one'}"
        )
    elif decoder is not None:
        for k, (have, want) in _config_diff(stored_dec["config"], decoder.config).items():
            problems.append(f"decoder.{k}: checkpoint {have!r}, requested {want!r}")
    if extra.get("loss_class") != type(loss_module).__name__:
        problems.append(
            f"loss: checkpoint {extra.get('loss_class')!r}, requested {type(loss_module).__name__!r}"
        )
    if extra.get("optimizer_class") != optimizer_name(optimizer):
        problems.append(
            f"optimizer: checkpoint {extra.get('optimizer_class')!r}, "
            f"requested {optimizer_name(optimizer)!r}"
        )
    if extra.get("schedule_unit", schedule_unit) != schedule_unit:
        problems.append(
            f"schedule_unit: checkpoint {extra.get('schedule_unit')!r}, requested {schedule_unit!r}"
        )
    # load_state_dict replaces the optimiser's lr, betas, weight decay... with the checkpoint's:
    # settings given for the resumed run would be dropped without a word.
    stored_groups = (extra.get("optimizer") or {}).get("param_groups") or []
    for i, (old, new) in enumerate(zip(stored_groups, optimizer.param_groups, strict=False)):
        for key in ("lr", "betas", "eps", "weight_decay", "momentum", "alpha"):
            if key in old and key in new and _hyper(old[key]) != _hyper(new[key]):
                problems.append(
                    f"optimizer param group {i} {key}: checkpoint {old[key]!r}, requested "
                    f"{new[key]!r}"
                )
    if problems:
        raise ValueError(
            f"resume: the checkpoint {path} does not match the requested model "
            f"({'; '.join(problems)}). {hint}"
        )
    try:
        encoder.load_state_dict(payload["state_dict"])
        if decoder is not None:
            decoder.load_state_dict(stored_dec["state_dict"])
        loss_module.load_state_dict(extra.get("loss_state", {}), strict=False)
        optimizer.load_state_dict(extra["optimizer"])
    except (RuntimeError, ValueError, KeyError) as err:
        raise ValueError(
            f"resume: the state in {path} does not fit the requested model: {err}. {hint}"
        ) from err
    if hasattr(loss_module, "global_step") and "global_step" in extra:
        loss_module.global_step = int(extra["global_step"])
    set_rng_state(extra.get("rng", {}))
    return extra


def train_encoder(
    loss_module: nn.Module,
    data: Any,
    *,
    run_dir: str | os.PathLike,
    epochs: int | None = None,
    steps: int | None = None,
    optimizer: torch.optim.Optimizer | Mapping[str, Any] | None = None,
    logger: Any = None,
    log_every: int = 10,
    checkpoint_every: int = 1,
    keep_checkpoints: int | None = 2,
    resume: bool = False,
    schedule_unit: str = "step",
    grad_clip: float | None = None,
    device: str | torch.device | None = None,
    visuals: bool | Callable[[nn.Module, int], Mapping[str, Any]] = True,
    config: Mapping[str, Any] | None = None,
    on_epoch_end: Callable[[dict[str, Any]], bool | None] | None = None,
    progress: bool = True,
    resume_neutral_keys: Iterable[str] = RESUME_NEUTRAL_KEYS,
) -> TrainResult:
    """Trains the encoder (and decoder) of a representation loss, with checkpoints and resume.

    Args:
        loss_module: a representation loss with an ``encoder`` attribute (a
            :class:`~trl_staterep.modules.StateEncoder`) and optionally a ``decoder``
            (:class:`~trl_staterep.modules.StateDecoder`): ``VAELoss``,
            ``LinearisedVAELoss``, ``ActionContrastiveLoss``, ``ContrastiveLoss``.
        data: an :class:`~trl_staterep.training.EncoderData` (``batches(epoch)``,
            ``preview()``, ``eval_set()``), a callable ``epoch -> iterable of TensorDicts``,
            or an iterable of TensorDicts re-iterated each epoch (a list, a TorchRL replay
            buffer with ``SamplerWithoutReplacement``...). Batches must be loss-ready.
        run_dir: the run folder: ``checkpoints/``, ``media/`` (when no logger) and
            ``encoder.pt`` go there.
        epochs: number of epochs to reach (counting those of a resumed run).
        steps: number of optimiser steps to reach; with ``epochs`` too, whichever comes first.
        optimizer: an optimiser over the loss's parameters, or a mapping for
            :func:`make_optimizer` (default Adam, lr 1e-3).
        logger: a :class:`~trl_staterep.loggers.RunLogger` (scalars and images), or None.
        log_every: steps between scalar logs (interval means).
        checkpoint_every: epochs between checkpoints (the last epoch is always saved).
        keep_checkpoints: how many epoch checkpoints to keep (``None``: all).
        resume: continue from the newest checkpoint in ``run_dir/checkpoints`` (a fresh
            start, with a warning, when there is none). Without it, a run folder that already
            holds checkpoints is refused, so nothing is overwritten by accident.
        schedule_unit: advance the loss's schedules (beta, gamma) per ``"step"`` or per
            ``"epoch"``.
        grad_clip: gradient-norm clipping (``None``: off).
        device: where to train (default: where the loss's parameters are).
        visuals: ``True``: the pictures of :func:`~trl_staterep.training.visuals.epoch_figures`
            from ``data.preview()`` after each epoch; ``False``: none; or a callable
            ``(loss_module, epoch) -> {name: figure}``.
        config: the resolved run config, stored in every checkpoint and in the YAML beside it.
        on_epoch_end: called after each epoch's checkpoint with ``{"epoch", "step", "loss",
            "checkpoint", "loss_module"}``; returning True stops training there.
        progress: show a tqdm progress bar.
        resume_neutral_keys: the keys of ``config`` that may differ from the checkpoint's on a
            resume (:data:`RESUME_NEUTRAL_KEYS`: train_encoder's run length, logging, device);
            any other difference is refused (:func:`check_resume_config`). A checkpoint that
            stored no config resumes with a warning.

    Returns:
        A :class:`TrainResult`.

    Raises:
        FloatingPointError: a loss term became NaN/inf (the message names the step and the last
            good checkpoint, which is left untouched), or the weights did.
        FileExistsError: ``run_dir`` holds checkpoints and ``resume`` is False.
        ValueError: bad arguments, or (resume) a checkpoint that does not match the model.

    Example:
        >>> import tempfile
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> from trl_staterep.objectives import VAELoss
        >>> cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
        >>> loss = VAELoss(build_encoder(cfg), build_decoder(cfg)); loss.set_keys(pixels="x")
        >>> batches = [TensorDict({"x": torch.randn(16, 4)}, [16]) for _ in range(4)]
        >>> res = train_encoder(loss, batches, run_dir=tempfile.mkdtemp(), epochs=2,
        ...                     visuals=False, progress=False)
        >>> res.steps, res.checkpoint.name
        (8, 'epoch_0002.pt')
    """
    start_time = time.perf_counter()
    encoder = getattr(loss_module, "encoder", None)
    decoder = getattr(loss_module, "decoder", None)
    if not isinstance(encoder, StateEncoder):
        raise TypeError(
            "train_encoder needs loss_module.encoder to be a StateEncoder (build_encoder), got "
            f"{type(encoder).__name__}: only those can be checkpointed with their config."
        )
    if decoder is not None and not isinstance(decoder, StateDecoder):
        raise TypeError(
            f"loss_module.decoder must be a StateDecoder (build_decoder), got {type(decoder).__name__}."
        )
    for name, value in (("epochs", epochs), ("steps", steps)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise ValueError(f"{name} must be an int >= 1 or None, got {value!r}.")
    if epochs is None and steps is None:
        raise ValueError("train_encoder needs epochs or steps (or both).")
    for name, value in (("log_every", log_every), ("checkpoint_every", checkpoint_every)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}.")
    if keep_checkpoints is not None and (
        isinstance(keep_checkpoints, bool)
        or not isinstance(keep_checkpoints, int)
        or keep_checkpoints < 1
    ):
        raise ValueError(f"keep_checkpoints must be an int >= 1 or None, got {keep_checkpoints!r}.")
    if schedule_unit not in SCHEDULE_UNITS:
        raise ValueError(
            f"schedule_unit must be one of {list(SCHEDULE_UNITS)}, got {schedule_unit!r}."
        )
    if grad_clip is not None and not grad_clip > 0:
        raise ValueError(f"grad_clip must be > 0 or None, got {grad_clip!r}.")

    if device is not None:
        device = check_device("device", device, owner="train_encoder")
        loss_module.to(device)
    opt = make_optimizer(optimizer, loss_module.parameters())
    batches_for, steps_per_epoch = _epoch_batches(data)
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    existing = find_checkpoints(ckpt_dir)
    if existing and not resume:
        raise FileExistsError(
            f"{run_dir} already holds checkpoints (newest {existing[-1].name}); pass resume=True "
            "to continue that run, or choose another run folder."
        )
    run_config = None if config is None else _plain(config)

    epoch, step = 0, 0
    history: list[dict[str, float]] = []
    first_loss: float | None = None
    last_ckpt: Path | None = None
    saved_step = -1  # the step of the newest checkpoint
    skip = 0  # batches of the current epoch trained before a resume
    partial_batches = 0  # batches of the last epoch, where `steps` cut it short
    resumed_from: Path | None = None
    meter_state = None  # a checkpoint's loss sums since its last log
    remove_orphaned_tmp(ckpt_dir)  # left by a run killed mid-write
    remove_orphaned_tmp(run_dir)
    if resume and existing:
        extra = _restore(
            existing[-1],
            loss_module,
            encoder,
            decoder,
            opt,
            schedule_unit,
            run_config,
            resume_neutral_keys,
        )
        epoch, step = int(extra["epoch"]), int(extra["step"])
        if hasattr(logger, "resume_at"):
            logger.resume_at(step)  # rows logged after the checkpoint are logged again
        history = list(extra.get("history") or [])
        skip = int(extra.get("partial_epoch_batches") or 0)
        if skip and steps is not None and step >= steps:
            skip = 0  # no step left to train: the checkpoint's state is the result
        if skip:
            # The checkpoint ended inside an epoch (a `steps` limit), counted as done: go
            # back into it and train its remaining batches, as the uninterrupted run does.
            epoch -= 1
            history = history[:-1]
            if schedule_unit == "epoch" and hasattr(loss_module, "global_step"):
                loss_module.global_step = max(int(loss_module.global_step) - 1, 0)
        first_loss = extra.get("first_loss")
        meter_state = extra.get("meter")
        last_ckpt = resumed_from = existing[-1]
        saved_step = step
    elif resume:
        warnings.warn(
            f"resume=True but {ckpt_dir} holds no checkpoint: starting from scratch.", stacklevel=2
        )
        if hasattr(logger, "resume_at"):
            logger.resume_at(0)  # a run killed before its first checkpoint logged rows already

    total_steps = training_units(epochs, steps, steps_per_epoch, "step")

    # A schedule that never leaves its warm-up in this training is refused (named) here,
    # before any step: the loss would silently lack its term.
    units = training_units(epochs, steps, steps_per_epoch, schedule_unit)
    if units:
        for attr, schedule in vars(loss_module).items():
            if attr.endswith("_schedule"):
                check_fits_training(
                    schedule,
                    attr[: -len("_schedule")],
                    units,
                    schedule_unit,
                    steps=steps,
                    steps_per_epoch=steps_per_epoch,
                )

    def done() -> bool:
        return (epochs is not None and epoch >= epochs) or (steps is not None and step >= steps)

    preview = eval_set = None
    if visuals is True and hasattr(data, "preview"):
        preview = data.preview()
        if decoder is None and hasattr(data, "eval_set"):
            eval_set = data.eval_set(256)

    meter = _Meter()
    marks = meter.load_state(meter_state)
    log_mark, epoch_mark = marks.get("log"), None
    resumed_epoch_mark = marks.get("epoch") if skip else None
    stack_outputs = True  # loss outputs are 0-d: one stack per step
    keys: list[str] | None = None

    def save():
        # Everything a resume needs, read from the loop's current state.
        return _save_checkpoint(
            ckpt_dir,
            loss_module,
            encoder,
            decoder,
            opt,
            epoch,
            step,
            history,
            first_loss,
            run_config,
            schedule_unit,
            keep_checkpoints,
            last_ckpt,
            partial_batches,
            meter.state({"log": log_mark, "epoch": epoch_mark}),
        )

    bar = tqdm(
        total=total_steps,
        initial=min(step, total_steps) if total_steps else step,
        desc=f"train {type(loss_module).__name__}",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        while not done():
            loss_module.train()
            epoch_start = time.perf_counter()
            epoch_steps = 0
            # A resume inside a cut epoch keeps that epoch's earlier batches in its mean.
            epoch_mark = meter.mark() if resumed_epoch_mark is None else resumed_epoch_mark
            resumed_epoch_mark = None
            cut = False
            for index, batch in enumerate(batches_for(epoch)):
                if index < skip:
                    continue  # trained before the resume (a partial epoch's first batches)
                if steps is not None and step >= steps:
                    cut = True
                    break
                if device is not None:
                    batch = batch.to(device)
                try:
                    out, total = train_step(
                        loss_module,
                        batch,
                        opt,
                        step=step + 1,
                        grad_clip=grad_clip,
                        last_checkpoint=None if last_ckpt is None else str(last_ckpt),
                    )
                except (ValueError, TypeError, KeyError) as err:
                    # A loss names the bad key, not where in the data it came from: a note
                    # (kept beside the message in the traceback) says which batch it was.
                    err.add_note(
                        f"train_encoder: raised by batch {index + 1} of epoch {epoch + 1} "
                        f"(step {step + 1}); nothing of this step was applied."
                    )
                    raise
                step += 1
                epoch_steps += 1
                if schedule_unit == "step" and hasattr(loss_module, "step"):
                    loss_module.step()
                if keys is None:
                    keys = ["loss", *(k for k in out.keys() if isinstance(k, str))]
                    if meter.keys is not None and meter.keys != keys:
                        # the checkpoint's sums are of other outputs: this run's means alone
                        meter, log_mark, epoch_mark = _Meter(), None, None
                    stack_outputs = all(
                        out.get(k).ndim == 0 and out.get(k).dtype == total.dtype for k in keys[1:]
                    )
                if stack_outputs:  # stacked with the other steps' when a mean is read
                    meter.add((total, *(out.get(k) for k in keys[1:])), keys)
                else:
                    # No autograd node for the meter's copy (the values are the same detached).
                    with torch.no_grad():
                        values = torch.stack(
                            [total.float()] + [out.get(k).float().mean() for k in keys[1:]]
                        )
                    meter.add(values, keys)
                if first_loss is None:
                    first_loss = float(total.detach())
                if step % log_every == 0:
                    means = meter.means_since(log_mark)
                    log_mark = meter.mark()
                    if logger is not None:
                        metrics = {f"encoder/{k}": v for k, v in means.items()}
                        metrics["encoder/lr"] = opt.param_groups[0]["lr"]
                        metrics["encoder/epoch"] = epoch + 1
                        logger.log_scalars(metrics, step=step)
                    bar.set_postfix(loss=f"{means.get('loss', float('nan')):.4g}", epoch=epoch + 1)
                bar.update(1)
            done_before, skip = skip, 0
            if epoch_steps == 0:
                if steps is not None and step >= steps:
                    break
                raise ValueError(f"data yielded no batch in epoch {epoch + 1}.")
            partial_batches = done_before + epoch_steps if cut else 0
            epoch += 1
            if schedule_unit == "epoch" and hasattr(loss_module, "step"):
                loss_module.step()
            elapsed = time.perf_counter() - epoch_start
            row = {"epoch": epoch, "step": step, **meter.means_since(epoch_mark), "time_s": elapsed}
            history.append(row)
            if logger is not None:
                logger.log_scalars(
                    {"time/epoch_s": elapsed, "time/steps_per_s": epoch_steps / max(elapsed, 1e-9)},
                    step=step,
                )
            _log_figures(loss_module, epoch, step, visuals, preview, eval_set, logger, run_dir)
            if epoch % checkpoint_every == 0 or done():
                last_ckpt = save()
                saved_step = step
            if on_epoch_end is not None:
                stop = on_epoch_end(
                    {
                        "epoch": epoch,
                        "step": step,
                        "loss": row.get("loss"),
                        "checkpoint": last_ckpt,
                        "loss_module": loss_module,
                    }
                )
                if stop:
                    break
    finally:
        bar.close()

    if saved_step != step:
        # Stopped between checkpoints (checkpoint_every > 1 and a callback or `steps` ended it).
        last_ckpt = save()
    encoder_path = run_dir / "encoder.pt"
    final_extra = {
        "epoch": epoch,
        "history": history,
        "config": run_config,
        "loss_class": type(loss_module).__name__,
    }
    save_encoder(encoder_path, encoder, step, extra=final_extra, decoder=decoder)
    _write_yaml_atomic(
        encoder_path.with_suffix(".yaml"),
        _yaml_payload(encoder, decoder, run_config, epoch, step, loss_module),
    )
    encoder.eval()
    return TrainResult(
        run_dir=run_dir,
        checkpoint=last_ckpt,
        encoder_path=encoder_path,
        epochs=epoch,
        steps=step,
        history=history,
        first_loss=first_loss,
        final_loss=history[-1].get("loss") if history else None,
        wall_time_s=time.perf_counter() - start_time,
        resumed_from=resumed_from,
    )


def _yaml_payload(
    encoder: StateEncoder,
    decoder: StateDecoder | None,
    run_config: Any,
    epoch: int,
    step: int,
    loss_module: nn.Module,
) -> dict[str, Any]:
    return {
        "checkpoint": {"epoch": epoch, "step": step, "loss": type(loss_module).__name__},
        "encoder": dict(encoder.config),
        "decoder": None if decoder is None else dict(decoder.config),
        "config": run_config,
    }


def _save_checkpoint(
    ckpt_dir: Path,
    loss_module: nn.Module,
    encoder: StateEncoder,
    decoder: StateDecoder | None,
    opt: torch.optim.Optimizer,
    epoch: int,
    step: int,
    history: list[dict[str, float]],
    first_loss: float | None,
    run_config: Any,
    schedule_unit: str,
    keep: int | None,
    last_good: Path | None,
    partial_batches: int = 0,
    meter: Mapping[str, Any] | None = None,
) -> Path:
    path = ckpt_dir / f"epoch_{epoch:04d}.pt"
    extra = {
        # the loss sums of the steps since the last log (and the cut epoch's): a resume
        # logs the same interval means as the uninterrupted run
        "meter": dict(meter or {}),
        # > 0: epoch `epoch` was cut by `steps` after this many batches; a resume finishes it
        "partial_epoch_batches": int(partial_batches),
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "step": step,
        "global_step": int(getattr(loss_module, "global_step", 0)),
        "schedule_unit": schedule_unit,
        "loss_class": type(loss_module).__name__,
        "loss_state": _loss_state(loss_module),
        "optimizer_class": optimizer_name(opt),
        "optimizer": opt.state_dict(),
        "rng": rng_state(),
        "history": history,
        "first_loss": first_loss,
        "config": run_config,
    }
    try:
        save_encoder(path, encoder, step, extra=extra, decoder=decoder)
    except ValueError as err:
        if "non-finite" not in str(err):
            raise
        raise FloatingPointError(
            f"The weights became non-finite by step {step} (epoch {epoch}); nothing was saved. "
            f"Last good checkpoint: {last_good if last_good else 'none'}. ({err})"
        ) from err
    _write_yaml_atomic(
        path.with_suffix(".yaml"),
        _yaml_payload(encoder, decoder, run_config, epoch, step, loss_module),
    )
    if keep is not None:
        for old in find_checkpoints(ckpt_dir)[:-keep]:
            old.unlink(missing_ok=True)
            old.with_suffix(".yaml").unlink(missing_ok=True)
    return path


def _log_figures(
    loss_module: nn.Module,
    epoch: int,
    step: int,
    visuals: Any,
    preview: Mapping[str, Any] | None,
    eval_set: Mapping[str, Any] | None,
    logger: Any,
    run_dir: Path,
) -> None:
    if visuals is False or visuals is None:
        return
    if callable(visuals):
        figs = visuals(loss_module, epoch)
    elif preview is not None:
        from trl_staterep.training.visuals import epoch_figures

        figs = epoch_figures(loss_module, preview, eval_set)
    else:
        return
    for name, fig in dict(figs).items():
        if logger is not None:
            logger.log_image(name, fig, step=step)
        else:
            media = run_dir / "media"
            media.mkdir(parents=True, exist_ok=True)
            fig.savefig(
                media / f"{name.replace('/', '_')}_{step:08d}.png", dpi=100, bbox_inches="tight"
            )
