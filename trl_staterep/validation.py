"""Argument checks shared by the whole package: one place for "must be an int >= 1" and kin.

Each check returns the value in its canonical Python type (``int``, ``float``, ``bool``) so a
caller can write ``self.n = check_int("n", n, minimum=1, owner="KukaGraspEnv")``. Messages
name the owner, the argument and the accepted form, and show the offending value.

Booleans are refused where a number is expected (``True`` is an ``int`` in Python) and
strings are refused where a boolean is expected (``shadows='no'`` is truthy).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where a check needs it: this module loads without it
    import torch

__all__ = [
    "as_config_error",
    "check_bool",
    "check_choice",
    "check_device",
    "check_finite",
    "check_int",
    "check_number",
]


def as_config_error(
    err: Exception,
    keys: Mapping[str, str],
    *,
    node: str | None = None,
    owner: str | None = None,
) -> ValueError:
    """``err`` (raised by an object a config builds) as a ``ValueError`` naming config keys.

    A recipe builds its stages' objects (an optimiser, an ``EncoderConfig``) from config
    nodes before anything runs, and their own checks decide; their messages name the object's
    fields, which a user cannot find in the YAML. ``keys`` maps those field names to config
    keys. A message that starts with a field (``"lr must ..."``, ``"optimizer lr must ..."``,
    ``"EncoderConfig.latent_dim must ..."``, ``"Roadmap: size must ..."``) gets the key in its
    place; any other message is
    led by the key of the one field it names, else by ``node`` (without one: the keys of the
    fields it names, else every key).

    Args:
        err: the builder's error.
        keys: ``{field the message may name: config key}``.
        node: the config node the fields live under, named when the message names no field.
        owner: leads the message (a recipe's name), unless it already does.

    Example:
        >>> err = ValueError("optimizer lr must be a finite number > 0, got -1.")
        >>> str(as_config_error(err, {"lr": "train.optimizer.lr"}, owner="lsr"))
        'lsr: train.optimizer.lr must be a finite number > 0, got -1.'
        >>> str(as_config_error(ValueError("Invalid beta"), {"lr": "t.lr"}, node="t"))
        't: Invalid beta'
    """
    msg = str(err)
    if owner and msg.startswith(f"{owner}: "):
        msg = msg[len(owner) + 2 :]
    for field, key in keys.items():
        lead = re.match(rf"(?:\w+(?:[ .]|: ))?{re.escape(field)}\b", msg)
        if lead:
            msg = key + msg[lead.end() :]
            break
    else:
        named = list(
            dict.fromkeys(k for f, k in keys.items() if re.search(rf"\b{re.escape(f)}\b", msg))
        )
        if node and len(named) != 1:  # none, or a list of the accepted fields: the node
            named = [node]
        where = ", ".join(named or dict.fromkeys(keys.values()))
        msg = msg if not where or msg.startswith(where) else f"{where}: {msg}"
    return ValueError(f"{owner}: {msg}" if owner else msg)


def _prefix(owner: str | None, name: str) -> str:
    return f"{owner}: {name}" if owner else name


def _bounds(minimum: Any, maximum: Any) -> str:
    if minimum is not None and maximum is not None:
        return f" in [{minimum}, {maximum}]"
    if minimum is not None:
        return f" >= {minimum}"
    if maximum is not None:
        return f" <= {maximum}"
    return ""


def check_int(
    name: str,
    value: Any,
    minimum: int | None = None,
    maximum: int | None = None,
    *,
    owner: str | None = None,
    allow_none: bool = False,
) -> int | None:
    """``value`` as an ``int`` (numpy integers accepted), or ``ValueError``.

    Example:
        >>> check_int("num_objects", 3, 1, 10, owner="KukaGraspEnv")
        3
        >>> check_int("num_objects", True, 1)
        Traceback (most recent call last):
        ...
        ValueError: num_objects must be an int >= 1, got True
    """
    if value is None and allow_none:
        return None
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if (
        not ok
        or (minimum is not None and value < minimum)
        or (maximum is not None and value > maximum)
    ):
        none = " or None" if allow_none else ""
        raise ValueError(
            f"{_prefix(owner, name)} must be an int{_bounds(minimum, maximum)}{none}, got {value!r}"
        )
    return int(value)


def check_number(
    name: str,
    value: Any,
    minimum: float | None = None,
    maximum: float | None = None,
    *,
    owner: str | None = None,
    allow_none: bool = False,
) -> float | None:
    """``value`` as a finite ``float`` within the bounds (inclusive), or ``ValueError``.

    Example:
        >>> check_number("beta", 0.1, 0.0)
        0.1
        >>> check_number("beta", -1, 0.0, owner="VAELoss")
        Traceback (most recent call last):
        ...
        ValueError: VAELoss: beta must be a finite number >= 0.0, got -1
    """
    if value is None and allow_none:
        return None
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if (
        not ok
        or not math.isfinite(value)
        or (minimum is not None and value < minimum)
        or (maximum is not None and value > maximum)
    ):
        none = " or None" if allow_none else ""
        raise ValueError(
            f"{_prefix(owner, name)} must be a finite number{_bounds(minimum, maximum)}{none}, "
            f"got {value!r}"
        )
    return float(value)


def check_bool(name: str, value: Any, *, owner: str | None = None) -> bool:
    """``value`` if it is a ``bool`` (numpy bools accepted), else ``ValueError``.

    Example:
        >>> check_bool("shadows", "no", owner="BoxStackingEnv")
        Traceback (most recent call last):
        ...
        ValueError: BoxStackingEnv: shadows must be a bool (True or False), got 'no'
    """
    # numpy's bool is named "bool_" before numpy 2 and "bool" from numpy 2 on
    if isinstance(value, bool) or (
        type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_")
    ):
        return bool(value)
    raise ValueError(f"{_prefix(owner, name)} must be a bool (True or False), got {value!r}")


def check_choice(name: str, value: Any, choices: Iterable[Any], *, owner: str | None = None):
    """``value`` if it is one of ``choices``, else ``ValueError`` listing them.

    Example:
        >>> check_choice("mode", "frozen", ("none", "frozen", "finetune"))
        'frozen'
    """
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"{_prefix(owner, name)} must be one of {choices}, got {value!r}")
    return value


def check_device(name: str, value: Any, *, owner: str | None = None) -> torch.device:
    """``value`` as a ``torch.device`` that this process can use; a ``ValueError`` if not.

    Torch only fails on the first tensor moved there, with ``AssertionError: Torch not
    compiled with CUDA enabled`` and no word of which setting asked for it.

    Example:
        >>> check_device("device", "cpu")
        device(type='cpu')
        >>> check_device("device", "gpu", owner="EncoderTransform")
        Traceback (most recent call last):
        ...
        ValueError: EncoderTransform: device must be a torch device such as 'cpu' or 'cuda:0', got 'gpu'
    """
    import torch

    where = _prefix(owner, name)
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"{where} must be a torch device such as 'cpu' or 'cuda:0', got {value!r}"
        ) from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(
                f"{where}={str(value)!r}, but this torch has no usable CUDA device "
                f"(torch {torch.__version__}, torch.cuda.is_available() is False): use 'cpu'"
            )
        if device.index is not None and device.index >= count:
            raise ValueError(
                f"{where}={str(value)!r}, but this machine has {count} CUDA device(s): "
                f"use an index below {count}"
            )
    return device


def check_finite(
    losses: Mapping[Any, Any],
    step: int | None = None,
    checkpoint: str | None = None,
    *,
    owner: str | None = None,
    where: str | None = None,
    prefixes: tuple[str, ...] = ("loss",),
) -> None:
    """Raise ``FloatingPointError`` if a loss term is NaN or infinite (the one finiteness check).

    Both training loops call it on their loss terms before ``backward``; one device sync for
    all terms. Only entries whose name starts with one of ``prefixes`` are checked:
    diagnostics (other names) may be NaN by design, e.g. when a batch lacks a pair type.

    Args:
        losses: a loss output (``TensorDict`` or mapping of tensors).
        step: the training step, for the message.
        checkpoint: the last good checkpoint, for the message.
        owner: the caller, prefixed to the message (e.g. ``"train_ppo"``).
        where: more about the step (e.g. ``"PPO batch 2, epoch 1"``), for the message.
        prefixes: the name prefixes of the entries to check.

    Example:
        >>> import torch
        >>> check_finite({"loss_kl": torch.tensor(1.0), "distance": torch.tensor(float("nan"))})
        >>> check_finite({"loss_kl": torch.tensor(float("nan"))}, step=3)
        Traceback (most recent call last):
        ...
        FloatingPointError: Non-finite loss at step 3: loss_kl=nan. ...
    """
    import torch

    names, values = [], []
    for key in losses.keys():
        name = key if isinstance(key, str) else ".".join(key)
        if name.startswith(prefixes):
            names.append(name)
            values.append(losses[key])
    if not values:
        return
    finite = torch.stack([torch.isfinite(v.detach()).all() for v in values])
    if bool(finite.all()):
        return
    bad = []
    for name, value, ok in zip(names, values, finite.tolist(), strict=True):
        if not ok:
            v = value.detach().float().cpu()
            bad.append(f"{name}={v.item() if v.numel() == 1 else v.tolist()}")
    at = f" at step {step}" if step is not None else ""
    if where:
        at += f" ({where})"
    last = (
        f" Last good checkpoint: {checkpoint}."
        if checkpoint
        else " No checkpoint was written after it."
    )
    raise FloatingPointError(
        f"{_prefix(owner, 'Non-finite')} loss{at}: {', '.join(bad)}. Training stopped before the "
        f"update, so no weights were changed.{last} Lower the learning rate or the loss weights, "
        "or check the inputs for NaN."
    )
