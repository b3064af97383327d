"""One logger for the recipes: TorchRL's csv and wandb loggers side by side, plus pictures.

Scalars go to every backend (csv always, wandb unless disabled). Pictures are saved as
PNG files under the run folder -- a person can open them without wandb -- and logged to
wandb as images. wandb is offline unless the user configured otherwise (``WANDB_MODE``
or ``mode="online"``): our machines have no network.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch


def _to_float(value: Any) -> float:
    if isinstance(value, torch.Tensor):
        return float(value.detach().float().mean())
    return float(value)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


@contextlib.contextmanager
def _quiet(log_file: Path):
    """Send what is printed to stdout/stderr inside to ``log_file`` (wandb's chatter).

    wandb prints its banner and its history/summary tables through Python's streams (with
    ``console="off"`` it does not capture the process output): redirected here, they go to
    the run folder, and the progress bars, result table and paths stay on the terminal.
    """
    log_file.parent.mkdir(parents=True, exist_ok=True)
    with open(log_file, "a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        yield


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


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, inf) as ``None``, for strict JSON.

    ``json.dumps`` writes ``NaN``, which strict parsers (JavaScript, ``jq``) refuse; a constant
    probe target's R^2 or a one-seed interval is such a value.

    Example:
        >>> json_safe({"r2": float("nan"), "ci": [0.1, float("inf")], "n": 3})
        {'r2': None, 'ci': [0.1, None], 'n': 3}
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_summary(run_dir: str | Path, summary: Mapping[str, Any]) -> Path:
    """Write ``summary`` as ``<run_dir>/summary.json`` (the file sweeps and run queues read).

    Non-finite numbers (a NaN interval of a single episode) are written as ``null``: bare
    ``NaN`` is not JSON, and strict readers (``JSON.parse``, jq) refuse the whole file.

    Example:
        >>> import tempfile
        >>> p = write_summary(tempfile.mkdtemp(), {"ci": [float("nan"), 1.0]})
        >>> p.read_text().split()
        ['{', '"ci":', '[', 'null,', '1.0', ']', '}']
    """
    path = Path(run_dir) / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(json_safe(dict(summary)), indent=2, sort_keys=True, default=str)
    path.write_text(text)
    return path


# Hydra's files of a run (hydra.output_subdir), and where a started run keeps a copy of them.
HYDRA_FILES = (".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml")
HYDRA_KEPT = ".hydra/accepted"


def keep_hydra_files(run_dir: str | Path) -> None:
    """Copy the ``.hydra/*.yaml`` of a run that starts (or resumes) to ``.hydra/accepted/``,
    so that a later, refused call into the folder can put them back
    (:func:`refuse_run_over_run`)."""
    run_dir = Path(run_dir)
    for name in HYDRA_FILES:
        if (run_dir / name).is_file():
            (run_dir / HYDRA_KEPT).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(run_dir / name, run_dir / HYDRA_KEPT / Path(name).name)


def restore_hydra_files(run_dir: str | Path) -> bool:
    """Put back the ``.hydra/*.yaml`` that :func:`keep_hydra_files` kept for the folder's
    accepted run (a refused call had Hydra rewrite them); ``False`` where none were kept."""
    run_dir = Path(run_dir)
    kept = [n for n in HYDRA_FILES if (run_dir / HYDRA_KEPT / Path(n).name).is_file()]
    for name in kept:
        shutil.copyfile(run_dir / HYDRA_KEPT / Path(name).name, run_dir / name)
    return bool(kept)


def refuse_run_over_run(run_dir: str | Path, markers: tuple[str, ...], config_kept: str) -> None:
    """Refuse a fresh (``resume=false``) run into a folder that holds an earlier run.

    Recipes call it first, before any record of theirs is written: the loops refuse such a run
    too, but only at their stage, after run records, logs and (in ``ppo_vae``) the frames and
    the VAE had been redone over the earlier run's. Hydra writes ``.hydra/config.yaml``,
    ``hydra.yaml`` and ``overrides.yaml`` before a recipe starts; they are put back from the
    copy :func:`keep_hydra_files` made when the earlier run started (runs from before that
    copy existed keep the refused call's, and the message says so).

    Args:
        run_dir: the run folder.
        markers: file or folder names an earlier run leaves there (an empty folder counts
            as absent).
        config_kept: where, in the folder, the earlier run's own config is.

    Raises:
        FileExistsError: the folder holds one of ``markers``.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> refuse_run_over_run(d, ("summary.json",), "summary.json")
        >>> _ = (d / "summary.json").write_text("{}")
        >>> refuse_run_over_run(d, ("summary.json",), "summary.json")
        Traceback (most recent call last):
        ...
        FileExistsError: ... already holds a run (summary.json); pass resume=true to continue it, ...
    """
    run_dir = Path(run_dir)
    found = [
        m
        for m in markers
        if (run_dir / m).is_file() or ((run_dir / m).is_dir() and any((run_dir / m).iterdir()))
    ]
    if not found:
        return
    if restore_hydra_files(run_dir):
        hydra = "nothing of that run was changed (Hydra's .hydra/*.yaml were put back)"
    else:
        hydra = (
            "nothing of that run was changed, except .hydra/config.yaml, hydra.yaml and "
            "overrides.yaml, which Hydra rewrote with this refused call's config before the "
            "recipe started"
        )
    raise FileExistsError(
        f"{run_dir} already holds a run ({', '.join(found)}); pass resume=true to continue "
        "it, or give another run_name (or hydra.run.dir / hydra.sweep.dir). This call was "
        f"refused: {hydra}; the run's own config is in {config_kept}."
    )


BACKENDS = ("csv", "wandb", "tensorboard")
# The package each optional backend imports (csv needs nothing beyond torchrl).
_BACKEND_PACKAGES = {"wandb": "wandb", "tensorboard": "tensorboard"}


def check_backends(backends: Any, key: str = "logger.backends") -> list[str]:
    """The scalar backends of a run, checked before it starts: known names, packages installed.

    Recipes call it before their first stage, so a typo (``[cvs]``) or a backend whose package
    is missing fails at once, naming ``key``, rather than after the data collection.

    Args:
        backends: a list of ``"csv"``, ``"wandb"``, ``"tensorboard"`` (may be empty).
        key: the config key the list came from, named in the error.

    Returns:
        The backends as a list.

    Raises:
        ValueError: not a list, or an unknown name.
        ModuleNotFoundError: a backend whose package is not installed.

    Example:
        >>> check_backends(["csv"])
        ['csv']
        >>> check_backends(["cvs"])
        Traceback (most recent call last):
        ...
        ValueError: logger.backends: unknown backend 'cvs'; expected a list of csv, wandb, tensorboard, e.g. logger.backends=[csv,tensorboard] (logger=none: no scalar backend)
    """
    message = f"{key} must be a list of {', '.join(BACKENDS)}, e.g. {key}=[csv]; got {backends!r}"
    if isinstance(backends, (str, bytes)):  # `logger.backends=csv`: letters, not names
        raise ValueError(message)
    try:
        names = [str(b) for b in backends]
    except TypeError:
        raise ValueError(message) from None
    for name in names:
        if name not in BACKENDS:
            raise ValueError(
                f"{key}: unknown backend {name!r}; expected a list of {', '.join(BACKENDS)}, "
                f"e.g. {key}=[csv,tensorboard] (logger=none: no scalar backend)"
            )
        package = _BACKEND_PACKAGES.get(name)
        if package is not None and importlib.util.find_spec(package) is None:
            raise ModuleNotFoundError(
                f"{key}: the {name} backend needs the {package} package, which is not "
                f"installed (pip install {package}); or leave it out, e.g. logger=csv"
            )
    return names


# The modes wandb 0.32's Settings accept (wandb.sdk.wandb_settings.Settings.mode); None takes
# $WANDB_MODE, else offline.
WANDB_MODES = ("online", "offline", "disabled", "shared", "dryrun", "run")


def check_logger_mode(mode: Any, key: str = "logger.mode") -> str | None:
    """A wandb mode, checked before a run starts (``None``: ``$WANDB_MODE``, else offline).

    A typo (``logger.mode=ofline``) otherwise failed deep inside wandb, naming no config key,
    after the data was generated and with the run's ``csv/`` already made.

    Raises:
        ValueError: not one of :data:`WANDB_MODES` (nor None), or ``$WANDB_MODE`` is not one
            when ``mode`` is None.

    Example:
        >>> check_logger_mode("offline"), check_logger_mode(None) in (None, *WANDB_MODES)
        ('offline', True)
        >>> check_logger_mode("ofline")
        Traceback (most recent call last):
        ...
        ValueError: logger.mode: unknown wandb mode 'ofline'; expected null ($WANDB_MODE, else offline) or one of online, offline, disabled, shared, dryrun, run
    """
    expected = f"null ($WANDB_MODE, else offline) or one of {', '.join(WANDB_MODES)}"
    if mode is None:
        env = os.environ.get("WANDB_MODE")
        if env and env not in WANDB_MODES:
            raise ValueError(
                f"{key} is null, so wandb takes $WANDB_MODE, but WANDB_MODE={env!r} is not a "
                f"wandb mode; expected one of {', '.join(WANDB_MODES)}"
            )
        return None
    if not isinstance(mode, str) or mode not in WANDB_MODES:
        raise ValueError(f"{key}: unknown wandb mode {mode!r}; expected {expected}")
    return mode


def check_logger(logger: Any, key: str = "logger") -> list[str]:
    """The ``logger`` node of a recipe, checked before its first stage: ``backends``
    (:func:`check_backends`) and ``mode`` (:func:`check_logger_mode`). Returns the backends."""
    names = check_backends(logger["backends"], key=f"{key}.backends")
    check_logger_mode(logger.get("mode"), key=f"{key}.mode")
    return names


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

    @staticmethod
    def clear_logs(run_dir: str | os.PathLike, exp_name: str) -> None:
        """Remove what a ``RunLogger(run_dir, exp_name)`` logged: its csv and tensorboard
        scalars and its wandb run id (a later logger of that name opens a new wandb run).

        For a recipe whose rerun rebuilds a run's records whole; ``media/`` is the run's,
        shared by its loggers, and stays.
        """
        run_dir = Path(run_dir)
        for folder in ("csv", "tb"):
            if (run_dir / folder / exp_name).is_dir():
                shutil.rmtree(run_dir / folder / exp_name)
        (run_dir / "wandb" / f"{_safe(exp_name)}.id").unlink(missing_ok=True)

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

        backends = check_backends(backends, key="RunLogger: backends")
        if "wandb" in backends:
            check_logger_mode(mode, key="RunLogger: mode")
        self.run_dir = Path(run_dir)
        self.media_dir = self.run_dir / "media"
        # What this constructor creates, removed again when a backend fails: a half-made
        # csv/ folder otherwise marked the folder as holding a run, and the corrected command
        # was refused.
        made = [
            p
            for p in (
                self.media_dir,
                *(self.run_dir / d for d in ("csv", "tb", "wandb")),
                self.run_dir / "wandb" / f"{_safe(exp_name)}.id",
            )
            if not p.exists()
        ]
        self.loggers: dict[str, Any] = {}
        try:
            self.media_dir.mkdir(parents=True, exist_ok=True)
            # wandb first: the backend most likely to fail (its settings, its service).
            if "wandb" in backends:
                self.loggers["wandb"] = self._wandb(exp_name, project, mode, config, group)
            if "csv" in backends:
                self.loggers["csv"] = CSVLogger(exp_name, log_dir=str(self.run_dir / "csv"))
            if "tensorboard" in backends:
                from torchrl.record.loggers import TensorboardLogger

                self.loggers["tensorboard"] = TensorboardLogger(
                    exp_name, log_dir=str(self.run_dir / "tb")
                )
        except BaseException:
            for path in reversed(made):
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
            raise
        if config is not None:
            for name, logger in self.loggers.items():
                if name != "wandb":
                    logger.log_hparams(dict(config))

    def _wandb(self, exp_name: str, project: str, mode: str | None, config, group):
        """TorchRL's ``WandbLogger``, resuming this run folder's wandb run when there is one.

        The run id is kept in ``run_dir/wandb/<exp_name>.id``: a resumed run (same folder) logs
        to the same wandb run instead of opening a new one. wandb's console output (banner,
        history and summary tables) goes to its own log file in the run folder, not to the
        terminal: ``wandb/<exp_name>.console.log``.
        """
        import wandb
        from torchrl.record.loggers import WandbLogger

        mode = mode or os.environ.get("WANDB_MODE") or "offline"
        os.environ["WANDB_MODE"] = mode
        wandb_dir = self.run_dir / "wandb"
        wandb_dir.mkdir(parents=True, exist_ok=True)
        id_file = wandb_dir / f"{_safe(exp_name)}.id"
        run_id = id_file.read_text().strip() if id_file.is_file() else uuid.uuid4().hex[:8]
        id_file.write_text(run_id + "\n")
        self._wandb_console = wandb_dir / f"{_safe(exp_name)}.console.log"
        with _quiet(self._wandb_console):
            return WandbLogger(
                exp_name,
                offline=mode in ("offline", "dryrun"),
                save_dir=str(self.run_dir),
                id=run_id,
                resume="allow",
                project=project,
                group=group,
                config=dict(config) if config is not None else None,
                log_env_packages=False,
                settings=wandb.Settings(console="off", quiet=True),
            )

    def resume_at(self, step: int) -> int:
        """Forget what was logged after ``step`` before a resumed run logs it again.

        A run killed after its last checkpoint has already logged the steps it will redo;
        their csv rows are dropped (each file rewritten atomically), so every step appears
        once and holds the resumed run's value. Returns the number of rows dropped.

        Example:
            >>> import tempfile
            >>> d = tempfile.mkdtemp()
            >>> log = RunLogger(d, "demo", backends=("csv",))
            >>> for step in (1, 2, 3):
            ...     log.log_scalars({"train/loss": step / 10}, step=step)
            >>> RunLogger(d, "demo", backends=("csv",)).resume_at(1)
            2
        """
        return self._drop_rows(lambda key, s: s > step)

    def forget(self, prefix: str, from_step: int) -> int:
        """Drop the rows of metrics under ``prefix`` (e.g. ``"eval/"``) at ``from_step`` or later.

        For a stage that a resumed run repeats whole at the same step (the final evaluation,
        after a kill during it): its rows are logged again, so the killed attempt's go.
        Returns the number of rows dropped.

        Example:
            >>> import tempfile
            >>> d = tempfile.mkdtemp()
            >>> log = RunLogger(d, "demo", backends=("csv",))
            >>> log.log_scalars({"train/loss": 0.1, "eval/reward": 1.0}, step=5)
            >>> RunLogger(d, "demo", backends=("csv",)).forget("eval/", 5)
            1
        """
        return self._drop_rows(lambda key, s: key.startswith(prefix) and s >= from_step)

    def _drop_rows(self, drop) -> int:
        csv = self.loggers.get("csv")
        if csv is None:
            return 0
        exp = csv.experiment
        for fd in exp.files.values():  # appending handles: reopened on the next write
            fd.close()
        exp.files.clear()
        dropped = 0
        root = Path(exp.log_dir, "scalars")
        for path in root.rglob("*.csv"):
            key = path.relative_to(root).with_suffix("").as_posix()
            lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
            keep = [ln for ln in lines if not drop(key, int(ln.split(",", 1)[0]))]
            if len(keep) != len(lines):
                dropped += len(lines) - len(keep)
                tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
                tmp.write_text("".join(ln + "\n" for ln in keep))
                os.replace(tmp, path)
        for key, rows in exp.scalars.items():
            rows[:] = [r for r in rows if not drop(str(key), r[0])]
        return dropped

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
            with _quiet(self._wandb_console):
                run.finish()
