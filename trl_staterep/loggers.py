"""One logger for the recipes: TorchRL's csv and wandb loggers side by side, plus pictures.

Scalars go to every backend (csv always, wandb unless disabled). Pictures are saved as
PNG files under the run folder -- a person can open them without wandb -- and logged to
wandb as images. wandb is offline unless the user configured otherwise (``WANDB_MODE``
or ``mode="online"``): our machines have no network.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch


def _to_float(value: Any) -> float:
    if isinstance(value, torch.Tensor):
        return float(value.detach().float().mean())
    return float(value)


_PACKAGES = ("torch", "torchrl", "tensordict", "gymnasium", "pybullet", "numpy")


def code_version(path: str | Path | None = None, packages: tuple[str, ...] = ()) -> dict[str, Any]:
    """The git commit of the code at ``path`` (default: this package), whether it is dirty, and
    the versions of the packages the numbers depend on.

    Run summaries and benchmark files carry it so a result names the code that produced it.
    Outside a git checkout (an installed wheel) or without git, commit and dirty are None; a
    package that is not installed has version None.

    Args:
        path: a file or folder inside the checkout.
        packages: distributions to record beside torch, torchrl, tensordict, gymnasium,
            pybullet and numpy.

    Example:
        >>> info = code_version(packages=("pytest",))
        >>> sorted(info), "torchrl" in info["packages"], "pytest" in info["packages"]
        (['commit', 'dirty', 'packages', 'python'], True, True)
    """
    import platform
    from importlib.metadata import PackageNotFoundError, version

    from trl_staterep.modules.checkpoint import git_commit, git_dirty

    versions: dict[str, str | None] = {}
    for name in (*_PACKAGES, *packages):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    return {
        "commit": git_commit(path),
        "dirty": git_dirty(path),
        "python": platform.python_version(),
        "packages": versions,
    }


def write_summary(run_dir: str | Path, summary: Mapping[str, Any]) -> Path:
    """Write ``summary`` as ``<run_dir>/summary.json`` (the file sweeps and run queues read)."""
    path = Path(run_dir) / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dict(summary), indent=2, sort_keys=True, default=str))
    return path


class RunLogger:
    """Log scalars, images and a summary for one run to csv and wandb.

    Args:
        run_dir: the run's folder; csv logs go to ``run_dir/csv``, PNGs to
            ``run_dir/media``, wandb's files to ``run_dir/wandb``.
        exp_name: the run's name (wandb run name, csv sub-folder).
        backends: any of ``"csv"``, ``"wandb"``, ``"tensorboard"``.
        project: wandb project.
        mode: wandb mode; ``None`` takes ``WANDB_MODE`` from the environment, else offline.
        config: the resolved config, stored as the run's hyperparameters.
        group: wandb group (e.g. a sweep's name) so one dashboard compares runs.

    Example:
        >>> import tempfile
        >>> log = RunLogger(tempfile.mkdtemp(), "demo", backends=("csv",))
        >>> log.log_scalars({"train/loss": 0.5}, step=1)
        >>> log.finish()
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        exp_name: str,
        backends: tuple[str, ...] | list[str] = ("csv", "wandb"),
        project: str = "trl_staterep",
        mode: str | None = None,
        config: Mapping[str, Any] | None = None,
        group: str | None = None,
    ) -> None:
        from torchrl.record.loggers import CSVLogger

        unknown = set(backends) - {"csv", "wandb", "tensorboard"}
        if unknown:
            raise ValueError(
                f"RunLogger: unknown backends {sorted(unknown)}; expected csv, wandb, tensorboard"
            )
        self.run_dir = Path(run_dir)
        self.media_dir = self.run_dir / "media"
        self.media_dir.mkdir(parents=True, exist_ok=True)
        self.loggers: dict[str, Any] = {}
        if "csv" in backends:
            self.loggers["csv"] = CSVLogger(exp_name, log_dir=str(self.run_dir / "csv"))
        if "tensorboard" in backends:
            from torchrl.record.loggers import TensorboardLogger

            self.loggers["tensorboard"] = TensorboardLogger(
                exp_name, log_dir=str(self.run_dir / "tb")
            )
        if "wandb" in backends:
            from torchrl.record.loggers import WandbLogger

            mode = mode or os.environ.get("WANDB_MODE") or "offline"
            os.environ["WANDB_MODE"] = mode
            self.loggers["wandb"] = WandbLogger(
                exp_name,
                offline=mode in ("offline", "dryrun"),
                save_dir=str(self.run_dir),
                project=project,
                group=group,
                config=dict(config) if config is not None else None,
                log_env_packages=False,
            )
        if config is not None:
            for name, logger in self.loggers.items():
                if name != "wandb":
                    logger.log_hparams(dict(config))

    @property
    def wandb_run(self):
        """The wandb run object, or None without the wandb backend."""
        logger = self.loggers.get("wandb")
        return None if logger is None else logger.experiment

    @property
    def wandb_dir(self) -> str | None:
        run = self.wandb_run
        return None if run is None else str(Path(run.dir).parent)

    def log_scalars(self, metrics: Mapping[str, Any], step: int) -> None:
        """Log namespaced scalars (``train/...``, ``eval/...``) at ``step``.

        Raises:
            FloatingPointError: if a value is NaN or infinite (names the key and step).
        """
        clean = {}
        for key, value in metrics.items():
            v = _to_float(value)
            if not math.isfinite(v):
                raise FloatingPointError(f"metric {key!r} is {v} at step {step}")
            clean[key] = v
        for name, logger in self.loggers.items():
            if name == "wandb":
                logger.experiment.log(clean, step=step)
            else:
                for key, v in clean.items():
                    logger.log_scalar(key, v, step=step)

    def log_image(self, name: str, image: Any, step: int | None = None) -> Path:
        """Save ``image`` (a matplotlib figure, or an HWC/CHW array) as PNG and log it.

        Returns:
            The path of the PNG file.
        """
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        stem = name.replace("/", "_") + ("" if step is None else f"_{step:08d}")
        path = self.media_dir / f"{stem}.png"
        if hasattr(image, "savefig"):
            image.savefig(path, dpi=100, bbox_inches="tight")
            plt.close(image)
        else:
            arr = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else image
            arr = np.asarray(arr)
            if arr.ndim == 3 and arr.shape[0] in (1, 3) and arr.shape[-1] not in (1, 3):
                arr = arr.transpose(1, 2, 0)
            if arr.dtype != np.uint8:
                arr = (np.clip(arr, 0.0, 1.0) * 255).round().astype(np.uint8)
            plt.imsave(path, arr.squeeze())
        run = self.wandb_run
        if run is not None:
            import wandb

            run.log({name: wandb.Image(str(path))}, step=step)
        return path

    def log_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write ``summary.json`` in the run folder and set the wandb run summary."""
        path = write_summary(self.run_dir, summary)
        run = self.wandb_run
        if run is not None:
            for key, value in summary.items():
                run.summary[key] = value
        return path

    def finish(self) -> None:
        """Close the wandb run (flushes offline files)."""
        run = self.wandb_run
        if run is not None:
            run.finish()
