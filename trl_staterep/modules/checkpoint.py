"""Checkpoints: one-file encoder checkpoints, and the training state both loops resume from.

Training state (:func:`save_training_checkpoint` / :func:`load_training_checkpoint` /
:func:`restore_training_state`, used by ``train_ppo``; ``train_encoder`` stores the same
:func:`rng_state` and optimiser state inside its encoder checkpoints): modules, optimisers,
counters, and the torch, CUDA, numpy and Python RNG states, written atomically.

Encoder checkpoints: weights + config + input spec + step + git commit.

The file is a ``torch.save`` dict loadable with ``weights_only=True`` (no pickled code):

``{"format": "trl_staterep.encoder", "version": 1, "config": {...}, "input_spec": {...},
"state_dict": {...}, "dtype": str | None, "step": int, "commit": str | None,
"torch_version": str, "decoder": {"config": ..., "state_dict": ..., "dtype": ...} | None,
"extra": {...} | None}``

``dtype`` is the floating dtype of the weights (``"float64"`` for an ``encoder.double()``),
restored on load; checkpoints written before it was stored load as float32, the dtype
``build_encoder`` gives.

Writes go to a temporary file in the same directory, are fsynced, then renamed over the
target (``os.replace`` is atomic on POSIX), so a kill mid-write never leaves half a
checkpoint; weights with NaN/inf are refused before anything is written, so a diverged run
cannot overwrite the last good checkpoint.
"""

from __future__ import annotations

import os
import pickle
import random
import subprocess
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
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


def _weights_dtype_name(module: nn.Module, what: str) -> str | None:
    """The one floating dtype of a module's weights, as ``"float64"`` (None: it has none).

    Loading rebuilds the module from its config (float32) and casts it to this dtype, so a
    module mixing floating dtypes cannot be restored as it was: refused at save, before the
    file is written, rather than loaded back in one dtype without a word.
    """
    dtypes = {
        name: t.dtype
        for name, t in module.state_dict().items()
        if isinstance(t, torch.Tensor) and t.is_floating_point()
    }
    found = sorted({str(d).removeprefix("torch.") for d in dtypes.values()})
    if len(found) > 1:
        shown = ", ".join(
            f"{name}: {str(d).removeprefix('torch.')}" for name, d in list(dtypes.items())[:5]
        )
        raise ValueError(
            f"save_encoder: the {what}'s floating weights mix dtypes {found} ({shown} ...); "
            f"a checkpoint restores one dtype: cast the {what} to one first (.float() or "
            f".double())."
        )
    return found[0] if found else None


def _stored_dtype(stored: Any, path: Path, what: str) -> torch.dtype | None:
    """The floating dtype a checkpoint recorded for its ``what`` weights (None: not recorded)."""
    if stored is None:
        return None
    dtype = getattr(torch, stored, None) if isinstance(stored, str) else None
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(
            f"{path}: the stored {what} dtype {stored!r} is not a floating torch dtype name "
            f"(e.g. 'float32')."
        )
    return dtype


def weights_checksum(state: Mapping[str, Any]) -> str:
    """sha256 over a state dict's tensors (names, dtypes, shapes, bytes), in name order.

    Stored by :func:`save_encoder` and verified on load, so flipped bytes in a weight file are
    an error naming the file instead of NaN latents much later.

    Example:
        >>> weights_checksum({"w": torch.zeros(2)}) == weights_checksum({"w": torch.zeros(2)})
        True
    """
    import hashlib

    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name]
        if not isinstance(t, torch.Tensor):
            continue
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _verify_weights(state: Mapping[str, Any], expected: str | None, path: Path, what: str) -> None:
    """The stored checksum (checkpoints from before it have none) and finiteness on load."""
    if expected is not None and weights_checksum(state) != expected:
        raise ValueError(
            f"{path}: the {what} weights do not match the checksum stored when the file was "
            "written: the file is corrupted (a partial copy, a disk or transfer error); use "
            "another copy or the previous checkpoint."
        )
    bad = [
        k
        for k, t in state.items()
        if isinstance(t, torch.Tensor)
        and t.is_floating_point()
        and not bool(torch.isfinite(t).all())
    ]
    if bad:
        raise ValueError(
            f"{path}: the {what} weights hold NaN or infinite values ({', '.join(bad[:5])}); "
            "the file is corrupted or was written by a diverged run."
        )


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
    dtype = _weights_dtype_name(encoder, "encoder")
    dec_dtype = None if decoder is None else _weights_dtype_name(decoder, "decoder")
    state = {k: v.detach().cpu() for k, v in encoder.state_dict().items()}
    dec_state = (
        None if decoder is None else {k: v.detach().cpu() for k, v in decoder.state_dict().items()}
    )
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "config": dict(encoder.config),
        "input_spec": dict(encoder.input_spec),
        "state_dict": state,
        "checksum": weights_checksum(state),
        "dtype": dtype,
        "step": int(step),
        "commit": git_commit(),
        "torch_version": str(torch.__version__),
        "decoder": None
        if decoder is None
        else {
            "config": dict(decoder.config),
            "output_type": decoder.output_type,
            "state_dict": dec_state,
            "checksum": weights_checksum(dec_state),
            "dtype": dec_dtype,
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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_orphaned_tmp(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that killed atomic writes left in ``folder``.

    :func:`atomic_torch_save` writes ``.<name>.tmp-<pid>-<hex>`` and renames it; a kill
    between the two leaves it behind. Files of processes still alive (another run writing
    now) are kept. The training loops call this when they start.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp()); _ = (d / ".ppo_last.pt.tmp-999999999-abcd").write_text("x")
        >>> [p.name for p in remove_orphaned_tmp(d)]
        ['.ppo_last.pt.tmp-999999999-abcd']
    """
    import re

    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for path in folder.glob(".*.tmp-*"):
        m = re.search(r"\.tmp-(\d+)-[0-9a-f]+$", path.name)
        if m is None or not path.is_file():
            continue
        pid = int(m.group(1))
        if pid != os.getpid() and _alive(pid):
            continue
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def read_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Loads and validates a checkpoint's raw payload (see the module docstring for its fields).

    ``path`` may be a run folder holding ``encoder.pt`` (``recipes/train_encoder.py``) or
    ``encoder/encoder.pt`` (``recipes/ppo_vae.py``).

    Raises:
        FileNotFoundError: no such file (or a folder without either).
        ValueError: the file is unreadable or corrupt (weights that fail the checksum stored
            at save, or hold NaN/inf), not a trl_staterep encoder checkpoint, or lacks fields;
            the message names the file.
    """
    path = Path(path)
    if path.is_dir():
        # A run folder (recipes/train_encoder.py writes <run>/encoder.pt, ppo_vae.py
        # <run>/encoder/encoder.pt): its final checkpoint.
        inside = [p for p in (path / "encoder.pt", path / "encoder" / "encoder.pt") if p.is_file()]
        if not inside:
            raise FileNotFoundError(
                f"No encoder checkpoint at {path}: a folder without encoder.pt or "
                "encoder/encoder.pt; pass the checkpoint file."
            )
        path = inside[0]
    if not path.is_file():
        raise FileNotFoundError(f"No encoder checkpoint at {path}.")
    payload = _torch_load(path, map_location, "encoder checkpoint")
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
    if not isinstance(payload["state_dict"], Mapping):
        raise ValueError(f"{path}: encoder checkpoint's state_dict is not a mapping.")
    _verify_weights(payload["state_dict"], payload.get("checksum"), path, "encoder")
    dec = payload.get("decoder")
    if isinstance(dec, Mapping) and isinstance(dec.get("state_dict"), Mapping):
        _verify_weights(dec["state_dict"], dec.get("checksum"), path, "decoder")
    return payload


def _config_mismatch(
    expected: EncoderConfig | Mapping[str, Any], found: Mapping[str, Any]
) -> dict[str, tuple]:
    found_cfg = EncoderConfig.from_dict(found)
    if isinstance(expected, EncoderConfig):
        return {k: (a, b) for k, (b, a) in found_cfg.diff(expected).items()}
    # A partial mapping: compare only the fields it names, each resolved as build_encoder
    # would resolve it (None = the family's default, as a Hydra ``null`` gives).
    given = dict(expected)
    want = EncoderConfig.from_dict({**found_cfg.to_dict(), **given}).to_dict()  # validates
    have = found_cfg.to_dict()
    # a None names the family default: report the value it resolves to, not None
    return {
        k: (given[k] if given[k] is not None else want[k], have[k])
        for k in given
        if have[k] != want[k]
    }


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
        The encoder in eval mode, in the floating dtype it was saved in (float32 for
        checkpoints that predate the stored dtype), with ``encoder.checkpoint_info =
        {"path", "step", "commit", "extra", "checksum"}``.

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
    dtype = _stored_dtype(payload.get("dtype"), path, "encoder")
    encoder = build_encoder(cfg)
    if dtype is not None:
        # build_encoder gives float32 weights, and load_state_dict copies into them: cast
        # first, or a float64 encoder would come back float32 without a word.
        encoder.to(dtype)
    _load_state(encoder, payload["state_dict"], path, "encoder")
    encoder.to(map_location)
    encoder.checkpoint_info = {
        "path": str(path),
        "step": int(payload["step"]),
        "commit": payload.get("commit"),
        "extra": payload.get("extra"),
        "checksum": payload.get("checksum"),  # None in files from before it was stored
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
    dtype = _stored_dtype(dec.get("dtype"), path, "decoder")
    if dtype is not None:
        decoder.to(dtype)  # as for the encoder: restore the saved precision
    _load_state(decoder, dec["state_dict"], path, "decoder")
    return decoder.to(map_location).eval()


# ============================================================================ training state
TRAINING_VERSION = 2


def rng_state() -> dict[str, Any]:
    """The torch (and CUDA), numpy and Python RNG states, in a form ``weights_only`` loads.

    Example:
        >>> import random
        >>> state = rng_state(); a = random.random(); set_rng_state(state)
        >>> random.random() == a
        True
    """
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": int(version), "internal": list(internal), "gauss_next": gauss_next},
    }
    if torch.cuda.is_available():
        state["cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def set_rng_state(state: Any) -> None:
    """Restore what :func:`rng_state` returned; older checkpoints' forms are accepted too (a
    bare torch state tensor, or ``{"torch", "cuda"}``), restoring what they hold."""
    if isinstance(state, torch.Tensor):
        torch.set_rng_state(state)
        return
    if not isinstance(state, Mapping):
        raise ValueError(
            f"set_rng_state: expected a mapping of RNG states, got {type(state).__name__}"
        )
    if "torch" in state:
        torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(list(state["cuda"]))
    if "numpy" in state:
        n = state["numpy"]
        keys = n["keys"].numpy().astype(np.uint32)
        np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached_gaussian"]))
    if "python" in state:
        p = state["python"]
        random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))


def module_state(module: nn.Module) -> dict[str, Any]:
    """``module.state_dict()`` on the CPU; extra state (e.g. a schedule's step) kept as is."""
    return {
        k: v.detach().cpu() if isinstance(v, torch.Tensor) else v
        for k, v in module.state_dict().items()
    }


def save_training_checkpoint(
    path: str | os.PathLike,
    fmt: str,
    *,
    modules: Mapping[str, nn.Module | None],
    optimizers: Mapping[str, torch.optim.Optimizer],
    counters: Mapping[str, int],
    config: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a training checkpoint atomically (see :func:`load_training_checkpoint`).

    Args:
        path: the file.
        fmt: the loop's format name (e.g. ``"trl_staterep.ppo"``), checked on load.
        modules: named modules (None entries are stored as None).
        optimizers: named optimisers.
        counters: named integer counters (frames, steps, ...).
        config: the run's plain-data config.
        extra: plain data stored beside.

    Example:
        >>> import tempfile
        >>> net = nn.Linear(2, 1); opt = torch.optim.Adam(net.parameters())
        >>> p = save_training_checkpoint(tempfile.mkdtemp() + "/c.pt", "demo", modules={"net": net},
        ...                              optimizers={"adam": opt}, counters={"steps": 3})
        >>> net2 = nn.Linear(2, 1); opt2 = torch.optim.Adam(net2.parameters())
        >>> restore_training_state(load_training_checkpoint(p, "demo"), {"net": net2}, {"adam": opt2}, p)
        {'steps': 3}
        >>> torch.equal(net.weight, net2.weight)
        True
    """
    payload = {
        "format": fmt,
        "version": TRAINING_VERSION,
        "modules": {k: (module_state(m) if m is not None else None) for k, m in modules.items()},
        "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
        "counters": {k: int(v) for k, v in counters.items()},
        "rng": rng_state(),
        "config": None if config is None else dict(config),
        "extra": None if extra is None else dict(extra),
    }
    return atomic_torch_save(payload, path)


def _torch_load(path: Path, map_location, what: str) -> Any:
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except (
        pickle.UnpicklingError,
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        AttributeError,
        TypeError,
    ) as err:
        # torch's message suggests weights_only=False, i.e. running pickled code from the file.
        # so it is not quoted: no file of ours needs it.
        first = str(err).strip().splitlines()[0][:200] if str(err).strip() else ""
        detail = type(err).__name__ + ("" if not first or "weights_only" in first else f": {first}")
        raise ValueError(
            f"{path} is not a readable trl_staterep {what} (truncated, corrupted or another "
            f"kind of file; {detail})"
        ) from None


def load_training_checkpoint(
    path: str | os.PathLike, fmt: str, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_training_checkpoint` with format ``fmt``.

    Returns:
        The payload: ``modules``, ``optimizers``, ``counters``, ``rng``, ``config``, ``extra``.

    Raises:
        FileNotFoundError: no file.
        ValueError: an unreadable file, another format, or a newer version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No {fmt} checkpoint at {str(path)!r}")
    payload = _torch_load(path, map_location, f"{fmt} checkpoint")
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{str(path)!r} is not a {fmt} checkpoint (format {found!r})")
    if int(payload.get("version", 0)) > TRAINING_VERSION:
        raise ValueError(
            f"{path}: checkpoint version {payload['version']} is newer than this code "
            f"({TRAINING_VERSION})"
        )
    return payload


def restore_training_state(
    payload: Mapping[str, Any],
    modules: Mapping[str, nn.Module | None],
    optimizers: Mapping[str, torch.optim.Optimizer],
    path: str | os.PathLike,
    owner: str = "resume",
) -> dict[str, int]:
    """Load a training checkpoint's modules, optimisers and RNG states; returns its counters.

    A module that is None here, or stored as None, is skipped.

    Raises:
        ValueError: weights or optimiser state that do not fit (the message names the module
            and the file).
    """
    for name, module in modules.items():
        state = payload["modules"].get(name)
        if module is None or state is None:
            continue
        try:
            module.load_state_dict(state, strict=True)
        except RuntimeError as err:
            raise ValueError(
                f"{owner}: the checkpoint {str(path)!r} does not fit this run's {name} (were the "
                f"models built with another architecture, encoder or latent size?): {err}"
            ) from err
    for name, optimizer in optimizers.items():
        try:
            optimizer.load_state_dict(payload["optimizers"][name])
        except (ValueError, KeyError) as err:
            raise ValueError(
                f"{owner}: the optimiser state {name!r} in {str(path)!r} does not fit this "
                f"run's parameter groups: {err}"
            ) from err
    set_rng_state(payload["rng"])
    return {k: int(v) for k, v in payload["counters"].items()}
