"""One-file encoder checkpoints: weights + config + input spec + step + git commit.

The file is a ``torch.save`` dict loadable with ``weights_only=True`` (no pickled code):

``{"format": "trl_staterep.encoder", "version": 1, "config": {...}, "input_spec": {...},
"state_dict": {...}, "step": int, "commit": str | None, "torch_version": str,
"decoder": {"config": ..., "state_dict": ...} | None, "extra": {...} | None}``

Writes go to a temporary file in the same directory, are fsynced, then renamed over the
target (``os.replace`` is atomic on POSIX), so a kill mid-write never leaves half a
checkpoint; weights with NaN/inf are refused before anything is written, so a diverged run
cannot overwrite the last good checkpoint.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from trl_staterep.modules.builder import build_decoder, build_encoder
from trl_staterep.modules.config import EncoderConfig
from trl_staterep.modules.encoder import StateDecoder, StateEncoder

FORMAT = "trl_staterep.encoder"
VERSION = 1
_REQUIRED = ("config", "input_spec", "state_dict", "step")


def _git(path: str | os.PathLike | None, *args: str) -> str | None:
    cwd = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=5, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def git_commit(path: str | os.PathLike | None = None) -> str | None:
    """The ``HEAD`` commit of the repository holding ``path`` (default: this package), or None."""
    return _git(path, "rev-parse", "HEAD") or None


def git_dirty(path: str | os.PathLike | None = None) -> bool | None:
    """Whether tracked files differ from ``HEAD`` there (None outside a git checkout)."""
    status = _git(path, "status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


def _nonfinite(module: nn.Module) -> list[str]:
    return [
        name
        for name, t in module.state_dict().items()
        if isinstance(t, torch.Tensor)
        and t.is_floating_point()
        and not bool(torch.isfinite(t).all())
    ]


def _check_plain(obj: Any, where: str) -> None:
    # weights_only loading accepts only plain containers, numbers, strings and tensors.
    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor)):
        return
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise TypeError(
                    f"checkpoint {where}: keys must be str or int, got {type(k).__name__}."
                )
            _check_plain(v, f"{where}[{k!r}]")
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(
        f"checkpoint {where} holds a {type(obj).__name__}; only dicts, lists, numbers, strings and "
        "tensors can be stored (convert configs with OmegaConf.to_container)."
    )


def save_encoder(
    path: str | os.PathLike,
    encoder: StateEncoder,
    step: int = 0,
    extra: Mapping[str, Any] | None = None,
    decoder: StateDecoder | None = None,
) -> Path:
    """Writes ``encoder`` (and optionally its decoder) to one checkpoint file, atomically.

    Args:
        path: file to write (parent directories are created).
        encoder: a :class:`StateEncoder` (it carries its config and input spec).
        step: training step (or epoch) to record.
        extra: plain data to store beside (optimiser state dicts, resolved run config ...).
        decoder: a :class:`StateDecoder` to store in the same file (see :func:`load_decoder`).

    Returns:
        The path written.

    Raises:
        TypeError: ``encoder``/``decoder`` are not built by this package, or ``extra`` holds
            objects that cannot be loaded safely.
        ValueError: a weight is NaN or infinite (the file on disk is left untouched).

    Example:
        >>> import tempfile
        >>> from trl_staterep.modules import build_encoder, load_encoder
        >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
        >>> p = save_encoder(tempfile.mkdtemp() + "/enc.pt", enc, step=10)
        >>> load_encoder(p).latent_dim
        2
    """
    if not isinstance(encoder, StateEncoder):
        raise TypeError(
            f"save_encoder needs a StateEncoder (from build_encoder), got {type(encoder).__name__}."
        )
    if decoder is not None and not isinstance(decoder, StateDecoder):
        raise TypeError(
            f"save_encoder decoder must be a StateDecoder (from build_decoder), got {type(decoder).__name__}."
        )
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"step must be an int >= 0, got {step!r}.")
    path = Path(path)
    bad = _nonfinite(encoder) + [
        f"decoder.{n}" for n in (_nonfinite(decoder) if decoder is not None else [])
    ]
    if bad:
        shown = ", ".join(bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        raise ValueError(
            f"Refusing to save a checkpoint with non-finite weights ({shown}); "
            f"{path} was not written or changed."
        )
    if extra is not None:
        _check_plain(dict(extra), "extra")
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "config": dict(encoder.config),
        "input_spec": dict(encoder.input_spec),
        "state_dict": {k: v.detach().cpu() for k, v in encoder.state_dict().items()},
        "step": int(step),
        "commit": git_commit(),
        "torch_version": str(torch.__version__),
        "decoder": None
        if decoder is None
        else {
            "config": dict(decoder.config),
            "output_type": decoder.output_type,
            "state_dict": {k: v.detach().cpu() for k, v in decoder.state_dict().items()},
        },
        "extra": None if extra is None else dict(extra),
    }
    atomic_torch_save(payload, path)
    return path


def atomic_torch_save(payload: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file in the same folder, fsync, then rename.

    A kill mid-write leaves the previous file at ``path`` intact (``os.replace`` is atomic on
    POSIX); the temporary file is removed on any error.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Loads and validates a checkpoint's raw payload (see the module docstring for its fields).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is corrupt, not a trl_staterep encoder checkpoint, or lacks fields.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No encoder checkpoint at {path}.")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as err:
        raise ValueError(
            f"{path} is not a readable trl_staterep encoder checkpoint: {err}"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(
            f"{path} is not a trl_staterep encoder checkpoint (format {found!r}, expected {FORMAT!r})."
        )
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"{path}: encoder checkpoint lacks field(s) {missing}.")
    if payload.get("version", 0) > VERSION:
        raise ValueError(
            f"{path}: checkpoint version {payload['version']} is newer than this code ({VERSION})."
        )
    return payload


def _config_mismatch(
    expected: EncoderConfig | Mapping[str, Any], found: Mapping[str, Any]
) -> dict[str, tuple]:
    found_cfg = EncoderConfig.from_dict(found)
    if isinstance(expected, EncoderConfig):
        return {k: (a, b) for k, (b, a) in found_cfg.diff(expected).items()}
    # A partial mapping: compare only the fields it names, as given.
    EncoderConfig.from_dict({**found_cfg.to_dict(), **dict(expected)})  # validates names/values
    have = found_cfg.to_dict()
    return {k: (v, have[k]) for k, v in dict(expected).items() if have[k] != v}


def _load_state(
    module: nn.Module, state: Mapping[str, torch.Tensor], path: Path, what: str
) -> None:
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: model {tuple(own[k].shape)} vs file {tuple(state[k].shape)}"
        for k in own
        if k in state and own[k].shape != state[k].shape
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}")
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:5]))
        raise ValueError(f"{path}: {what} weights do not match its config: {', '.join(parts)}.")
    module.load_state_dict(state, strict=True)


def load_encoder(
    path: str | os.PathLike,
    expected_config: EncoderConfig | Mapping[str, Any] | None = None,
    map_location: str | torch.device = "cpu",
) -> StateEncoder:
    """Rebuilds an encoder from a checkpoint written by :func:`save_encoder`.

    Args:
        path: the checkpoint file.
        expected_config: the architecture the caller needs. An :class:`EncoderConfig` is
            compared field by field; a mapping only on the fields it names (e.g.
            ``{"image_size": 64, "latent_dim": 32}``).
        map_location: device for the weights.

    Returns:
        The encoder in eval mode, with ``encoder.checkpoint_info = {"path", "step",
        "commit", "extra"}``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: corrupt/other file, weights that do not fit the stored config, or a
            stored config that differs from ``expected_config`` (the message names each
            differing field with both values).

    Example:
        >>> import tempfile
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
        >>> p = save_encoder(tempfile.mkdtemp() + "/enc.pt", enc)
        >>> load_encoder(p, expected_config={"latent_dim": 3})
        Traceback (most recent call last):
        ...
        ValueError: ...latent_dim: expected 3, checkpoint has 2...
    """
    path = Path(path)
    payload = read_checkpoint(path, map_location)
    try:
        cfg = EncoderConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: stored encoder config is invalid: {err}") from err
    if expected_config is not None:
        diff = _config_mismatch(expected_config, payload["config"])
        if diff:
            fields = "; ".join(
                f"{k}: expected {a!r}, checkpoint has {b!r}" for k, (a, b) in diff.items()
            )
            raise ValueError(
                f"{path}: checkpoint architecture does not match the requested one ({fields})."
            )
    if dict(payload["input_spec"]) != cfg.input_spec():
        raise ValueError(
            f"{path}: stored input_spec {payload['input_spec']} does not match its config's {cfg.input_spec()}."
        )
    encoder = build_encoder(cfg)
    _load_state(encoder, payload["state_dict"], path, "encoder")
    encoder.to(map_location)
    encoder.checkpoint_info = {
        "path": str(path),
        "step": int(payload["step"]),
        "commit": payload.get("commit"),
        "extra": payload.get("extra"),
    }
    return encoder.eval()


def load_decoder(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> StateDecoder:
    """Rebuilds the decoder stored beside an encoder by ``save_encoder(..., decoder=...)``.

    Raises:
        ValueError: the checkpoint holds no decoder, or its weights do not fit.

    Example:
        >>> import tempfile
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 3}
        >>> p = save_encoder(tempfile.mkdtemp() + "/enc.pt", build_encoder(cfg), decoder=build_decoder(cfg))
        >>> load_decoder(p).output_type
        'mean'
    """
    path = Path(path)
    payload = read_checkpoint(path, map_location)
    dec = payload.get("decoder")
    if not dec:
        raise ValueError(f"{path} holds no decoder (save it with save_encoder(..., decoder=...)).")
    try:
        decoder = build_decoder(dec["config"])
    except (TypeError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: stored decoder config is invalid: {err}") from err
    _load_state(decoder, dec["state_dict"], path, "decoder")
    return decoder.to(map_location).eval()
