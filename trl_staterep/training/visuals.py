"""Pictures of an encoder during and after training (matplotlib, no display needed).

Each function returns a ``matplotlib.figure.Figure`` built without pyplot (so nothing is
shown and nothing leaks between calls); :meth:`trl_staterep.loggers.RunLogger.log_image`
saves it as PNG and logs it to wandb.

* :func:`reconstruction_figure` - inputs above their reconstructions (images), or true
  against reconstructed values (state vectors).
* :func:`interpolation_figure` - the decoded latent path between two observations
  (write-up 000's plan), above the true frames where they are known.
* :func:`latent_scatter_figure` - the codes projected on their two principal axes,
  coloured by a ground-truth label or value.
* :func:`loss_curve_figure` - per-epoch loss terms.
* :func:`epoch_figures` - the set a training loop logs after each epoch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn

from trl_staterep.modules.common import eval_mode
from trl_staterep.planning import decode_path

__all__ = [
    "epoch_figures",
    "interpolation_figure",
    "latent_scatter_figure",
    "loss_curve_figure",
    "reconstruct",
    "reconstruction_figure",
]


def _hwc(x: torch.Tensor) -> np.ndarray:
    img = x.detach().float().cpu().clamp(0, 1)
    img = img.permute(1, 2, 0).numpy()
    return img[..., 0] if img.shape[-1] == 1 else img


def _image_rows(rows: Sequence[tuple[str, torch.Tensor]], title: str = "") -> Figure:
    n = max(len(imgs) for _, imgs in rows)
    fig = Figure(figsize=(1.3 * n + 0.8, 1.4 * len(rows) + (0.3 if title else 0)))
    axes = fig.subplots(len(rows), n, squeeze=False)
    for r, (name, imgs) in enumerate(rows):
        for c in range(n):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if c < len(imgs):
                ax.imshow(
                    _hwc(imgs[c]), cmap="gray" if imgs.shape[1] == 1 else None, vmin=0, vmax=1
                )
        axes[r][0].set_ylabel(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def reconstruction_figure(
    inputs: torch.Tensor, reconstructions: torch.Tensor, title: str = ""
) -> Figure:
    """Inputs and their reconstructions.

    Args:
        inputs: ``[n, C, H, W]`` images in [0, 1], or ``[n, D]`` vectors.
        reconstructions: the same shape (data space: probabilities/means, not logits).
        title: figure title (the mean squared error is appended).

    Returns:
        For images, two rows (input, reconstruction); for vectors, a scatter of true against
        reconstructed entries (one colour per sample) with the identity line.

    Example:
        >>> x = torch.rand(4, 3, 16, 16)
        >>> fig = reconstruction_figure(x, x.clamp(0.1, 0.9))
        >>> len(fig.axes)
        8
    """
    if inputs.shape != reconstructions.shape:
        raise ValueError(
            f"inputs {list(inputs.shape)} and reconstructions {list(reconstructions.shape)} differ."
        )
    mse = float(((inputs.float() - reconstructions.float()) ** 2).mean())
    full = f"{title}  (MSE {mse:.4g})" if title else f"MSE {mse:.4g}"
    if inputs.ndim == 4:
        return _image_rows([("input", inputs), ("reconstruction", reconstructions)], full)
    if inputs.ndim != 2:
        raise ValueError(f"inputs must be [n, C, H, W] or [n, D], got {list(inputs.shape)}.")
    fig = Figure(figsize=(4.2, 4.0))
    ax = fig.subplots()
    x, y = inputs.detach().float().cpu().numpy(), reconstructions.detach().float().cpu().numpy()
    for i in range(len(x)):
        ax.scatter(x[i], y[i], s=14, alpha=0.8)
    lo, hi = float(min(x.min(), y.min())), float(max(x.max(), y.max()))
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    ax.set_xlabel("true entry")
    ax.set_ylabel("reconstructed entry")
    ax.set_title(full, fontsize=10)
    fig.tight_layout()
    return fig


def interpolation_figure(
    decoded: torch.Tensor, truth: torch.Tensor | None = None, title: str = ""
) -> Figure:
    """A decoded latent path, optionally above the true observations at the same progress.

    Args:
        decoded: ``[k, C, H, W]`` images or ``[k, D]`` vectors along the path (both ends
            included).
        truth: the same shape: true observations at matching progress (e.g. an expert
            trajectory's frames), or ``None``.
        title: figure title.

    Returns:
        Image rows, or (vectors) one line per entry against the path position, decoded
        solid and true dashed.

    Example:
        >>> fig = interpolation_figure(torch.rand(6, 3, 16, 16), torch.rand(6, 3, 16, 16))
        >>> len(fig.axes)
        12
    """
    if truth is not None and truth.shape != decoded.shape:
        raise ValueError(f"truth {list(truth.shape)} must match decoded {list(decoded.shape)}.")
    if decoded.ndim == 4:
        rows = [("decoded path", decoded)]
        if truth is not None:
            rows.append(("true frames", truth))
        return _image_rows(rows, title)
    if decoded.ndim != 2:
        raise ValueError(f"decoded must be [k, C, H, W] or [k, D], got {list(decoded.shape)}.")
    fig = Figure(figsize=(5.5, 3.6))
    ax = fig.subplots()
    t = np.linspace(0, 1, decoded.shape[0])
    d = decoded.detach().float().cpu().numpy()
    colors = [f"C{i % 10}" for i in range(d.shape[1])]
    for j in range(d.shape[1]):
        ax.plot(t, d[:, j], color=colors[j], lw=1.5, label=f"x[{j}]")
        if truth is not None:
            ax.plot(t, truth[:, j].detach().float().cpu().numpy(), color=colors[j], ls="--", lw=1)
    ax.set_xlabel("path position (0 = start, 1 = goal)")
    ax.set_ylabel("value (solid: decoded, dashed: true)")
    ax.legend(fontsize=7, ncol=4, loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def _pca2(z: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    z = z.detach().double().cpu()
    z = z - z.mean(0)
    if z.shape[1] == 1:
        return np.concatenate([z.numpy(), np.zeros_like(z.numpy())], 1), np.array([1.0, 0.0])
    _, s, v = torch.linalg.svd(z, full_matrices=False)
    total = float((s**2).sum())
    var = s**2 / total if total > 0 else torch.zeros_like(s)
    return (z @ v[:2].T).numpy(), var[:2].numpy()


def latent_scatter_figure(
    latents: torch.Tensor,
    labels: torch.Tensor | None = None,
    values: torch.Tensor | None = None,
    label_name: str = "",
    title: str = "",
) -> Figure:
    """Codes on their first two principal axes, coloured by ground truth.

    Args:
        latents: ``[N, d]`` codes.
        labels: ``[N]`` integer classes (e.g. box-stacking states), or ``None``.
        values: ``[N]`` continuous ground truth (used when ``labels`` is None).
        label_name: what the colour shows.
        title: figure title.

    Example:
        >>> fig = latent_scatter_figure(torch.randn(50, 4), labels=torch.arange(50) % 3)
        >>> fig.axes[0].get_xlabel().startswith("PC1")
        True
    """
    if latents.ndim != 2 or latents.shape[0] < 2:
        raise ValueError(f"latents must be [N >= 2, d], got {list(latents.shape)}.")
    xy, var = _pca2(latents)
    fig = Figure(figsize=(4.8, 4.2))
    ax = fig.subplots()
    if labels is not None:
        lab = labels.detach().cpu().numpy()
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=lab, cmap="tab20", s=10, alpha=0.85)
        n_classes = len(np.unique(lab))
        ax.text(0.01, 0.99, f"{n_classes} classes", transform=ax.transAxes, va="top", fontsize=8)
        if label_name:
            fig.colorbar(sc, ax=ax, label=label_name)
    elif values is not None:
        sc = ax.scatter(
            xy[:, 0], xy[:, 1], c=values.detach().float().cpu().numpy(), cmap="viridis", s=10
        )
        fig.colorbar(sc, ax=ax, label=label_name)
    else:
        ax.scatter(xy[:, 0], xy[:, 1], s=10)
    ax.set_xlabel(f"PC1 ({100 * var[0]:.0f}% var)")
    ax.set_ylabel(f"PC2 ({100 * var[1]:.0f}% var)")
    ax.set_title(title or f"latent codes (d={latents.shape[1]})", fontsize=10)
    fig.tight_layout()
    return fig


def loss_curve_figure(history: Sequence[Mapping[str, Any]], title: str = "") -> Figure:
    """Per-epoch mean of the total loss and of each ``loss_*`` term.

    Args:
        history: one mapping per epoch with ``epoch`` and ``loss`` / ``loss_*`` entries (the
            ``history`` of :func:`~trl_staterep.training.train_encoder`).
        title: figure title.

    Example:
        >>> fig = loss_curve_figure([{"epoch": 1, "loss": 2.0}, {"epoch": 2, "loss": 1.0}])
        >>> fig.axes[0].get_yscale()
        'log'
    """
    fig = Figure(figsize=(5.0, 3.4))
    ax = fig.subplots()
    epochs = [h["epoch"] for h in history]
    keys = ["loss"] + sorted({k for h in history for k in h if k.startswith("loss_")})
    for k in keys:
        ys = [h.get(k, np.nan) for h in history]
        if all(y is None or not np.isfinite(y) or y <= 0 for y in ys):
            continue
        ax.plot(epochs, ys, marker="o", ms=3, lw=2 if k == "loss" else 1, label=k)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean over the epoch")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


@torch.no_grad()
def reconstruct(encoder: nn.Module, decoder: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Decodes the mean code of ``x`` in data space (eval mode; the modes are restored).

    Example:
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
        >>> reconstruct(build_encoder(cfg), build_decoder(cfg), torch.rand(2, 3, 16, 16)).shape
        torch.Size([2, 3, 16, 16])
    """
    with eval_mode(encoder, decoder):
        z = encoder(x)
        fn = getattr(decoder, "reconstruct", decoder)
        return fn(z)


def _device(module: nn.Module) -> torch.device:
    p = next(module.parameters(), None)
    return p.device if p is not None else torch.device("cpu")


@torch.no_grad()
def epoch_figures(
    loss_module: nn.Module,
    preview: Mapping[str, Any],
    eval_set: Mapping[str, Any] | None = None,
    num_interpolation: int = 8,
) -> dict[str, Figure]:
    """The pictures a training loop logs after an epoch.

    With a decoder: ``encoder/reconstruction`` (the preview frames) and
    ``encoder/interpolation`` (the decoded path between the preview's start and goal, with
    the true frames when known; lerp, or the loss's own ``method``). Without one (a
    contrastive encoder): ``encoder/latent``, the codes of ``eval_set``.

    Args:
        loss_module: a loss with ``encoder`` (and ``decoder``) attributes.
        preview: :meth:`~trl_staterep.training.EncoderData.preview` output.
        eval_set: :meth:`~trl_staterep.training.EncoderData.eval_set` output (used without a
            decoder).
        num_interpolation: points on the path when there is no ground truth.

    Returns:
        ``{name: Figure}``.
    """
    encoder = loss_module.encoder
    decoder = getattr(loss_module, "decoder", None)
    dev = _device(encoder)
    figs: dict[str, Figure] = {}
    with eval_mode(encoder):
        if decoder is not None:
            frames = preview["frames"].to(dev)
            figs["encoder/reconstruction"] = reconstruction_figure(
                frames.cpu(), reconstruct(encoder, decoder, frames).cpu(), "reconstruction"
            )
            path = preview.get("path")
            if path is not None:
                truth = path.get("truth")
                num = len(truth) if truth is not None else num_interpolation
                z = encoder(torch.stack([path["start"], path["goal"]]).to(dev))
                method = getattr(loss_module, "method", "lerp")
                with eval_mode(decoder):
                    decoded = decode_path(decoder, z[0], z[1], num=num, method=method)
                figs["encoder/interpolation"] = interpolation_figure(
                    decoded.cpu(), None if truth is None else truth.cpu(), f"{method} start -> goal"
                )
        elif eval_set is not None:
            z = encoder(eval_set["frames"].to(dev)).cpu()
            states = eval_set.get("states")
            figs["encoder/latent"] = latent_scatter_figure(
                z,
                labels=eval_set.get("labels"),
                values=None if states is None else states[:, 0],
                label_name=eval_set.get("label_name") or ("state[0]" if states is not None else ""),
            )
    return figs
