import csv
import json
import sys

import matplotlib
import numpy as np
import pytest
import torch

from trl_staterep.loggers import RunLogger

matplotlib.use("Agg")


def test_run_logger_writes_csv_png_summary_and_offline_wandb(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    log = RunLogger(tmp_path, "unit", backends=("csv", "wandb"), config={"lr": 1e-3})
    log.log_scalars({"train/loss": torch.tensor(0.25), "train/kl": 1.0}, step=3)
    png = log.log_image("encoder/reconstructions", np.zeros((3, 8, 8), dtype=np.float32), step=3)
    summary = log.log_summary({"eval/success_rate": 0.5})
    wandb_dir = log.wandb_dir
    log.finish()
    assert png.exists() and png.suffix == ".png"
    assert json.loads(summary.read_text()) == {"eval/success_rate": 0.5}
    rows = list(csv.reader(open(next((tmp_path / "csv").rglob("train/loss.csv")))))
    assert float(rows[0][1]) == pytest.approx(0.25)
    assert "offline-run" in " ".join(p.name for p in (tmp_path / "wandb").iterdir())
    assert wandb_dir is not None


def test_run_logger_rejects_nan_and_unknown_backends(tmp_path):
    log = RunLogger(tmp_path, "nan", backends=("csv",))
    with pytest.raises(FloatingPointError, match="train/loss.*step 7"):
        log.log_scalars({"train/loss": float("nan")}, step=7)
    with pytest.raises(ValueError, match="unknown backend 'mlflowz'"):
        RunLogger(tmp_path, "x", backends=("mlflowz",))


def test_check_backends_names_the_key_and_the_missing_package(monkeypatch):
    from trl_staterep.loggers import check_backends

    assert check_backends([]) == [] and check_backends(("csv", "wandb")) == ["csv", "wandb"]
    with pytest.raises(ValueError, match=r"logger.backends must be a list .* got 'csv'"):
        check_backends("csv")  # linearised has no schema: a bare string is letters
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    with pytest.raises(ModuleNotFoundError, match="pip install tensorboard"):
        check_backends(["csv", "tensorboard"])


def _rows(tmp_path, name="train/loss.csv"):
    return [tuple(r) for r in csv.reader(open(next((tmp_path / "csv").rglob(name))))]


def test_resumed_logger_drops_the_rows_after_the_checkpoint(tmp_path):
    """Issue 12.8: a run killed after its checkpoint logs those steps again; each appears once."""
    log = RunLogger(tmp_path, "run", backends=("csv",))
    for step in (1, 2, 3, 4):
        log.log_scalars({"train/loss": step / 10, "train/kl": 1.0}, step=step)
    again = RunLogger(tmp_path, "run", backends=("csv",))  # the resumed process, same folder
    assert again.resume_at(2) == 4
    for step in (3, 4):
        again.log_scalars({"train/loss": step / 100, "train/kl": 2.0}, step=step)
    assert _rows(tmp_path) == [("1", "0.1"), ("2", "0.2"), ("3", "0.03"), ("4", "0.04")]
    assert [r[0] for r in _rows(tmp_path, "train/kl.csv")] == ["1", "2", "3", "4"]


def test_resumed_logger_continues_the_same_wandb_run_quietly(tmp_path, monkeypatch, capfd):
    """Issue 12.8 and 19: one wandb run id per run folder; wandb's chatter goes to a file."""
    monkeypatch.delenv("WANDB_MODE", raising=False)
    ids = []
    for _ in range(2):
        log = RunLogger(tmp_path, "run", backends=("csv", "wandb"))
        log.log_scalars({"train/loss": 0.5}, step=1)
        log.log_summary({"eval/success_rate": 0.5})
        ids.append(log.wandb_run.id)
        log.finish()
    assert ids[0] == ids[1] and (tmp_path / "wandb" / "run.id").read_text().strip() == ids[0]
    runs = [p.name for p in (tmp_path / "wandb").iterdir() if p.name.startswith("offline-run")]
    assert len(runs) == 2 and all(ids[0] in r for r in runs)  # `wandb sync` joins them by id
    out = capfd.readouterr()
    assert "wandb" not in out.out and "wandb:" not in out.err, (out.out, out.err)
    assert (tmp_path / "wandb" / "run.console.log").is_file()  # what wandb printed, if anything


def test_interval_means_are_float64_sums():
    """Issue 12.8: float32 running sums drop small terms once the sum is large."""
    from trl_staterep.training.encoder import _Meter

    meter = _Meter()
    meter.add(torch.tensor([2.0**24]), ["loss"])
    mark = meter.mark()
    for _ in range(3):  # 2**24 + 3 is not a float32
        meter.add(torch.tensor([1.0]), ["loss"])
    assert meter.means_since(mark) == {"loss": 1.0}
    assert meter.means_since(None) == {"loss": (2.0**24 + 3) / 4}


def test_summary_json_holds_no_bare_nan(tmp_path):
    """summary.json held bare NaN (a single episode's reward interval), which is not JSON:
    strict readers refused the whole file. Non-finite numbers are written as null."""
    import json

    from trl_staterep.loggers import write_summary

    path = write_summary(tmp_path, {"eval": {"reward_ci": [float("nan"), float("inf")], "n": 1}})

    def strict(name):
        raise ValueError(f"bare {name} in summary.json")

    loaded = json.loads(path.read_text(), parse_constant=strict)
    assert loaded == {"eval": {"reward_ci": [None, None], "n": 1}}


def test_clear_logs_removes_one_runs_scalars_and_wandb_id_and_keeps_the_rest(tmp_path):
    for name in ("a run", "other"):
        log = RunLogger(tmp_path, name, backends=("csv",))
        log.log_scalars({"x": 1.0}, step=0)
        log.finish()
    (tmp_path / "wandb").mkdir()
    (tmp_path / "wandb" / "a_run.id").write_text("abcd1234\n")  # RunLogger's id file
    (tmp_path / "wandb" / "other.id").write_text("efgh5678\n")
    RunLogger.clear_logs(tmp_path, "a run")
    assert not (tmp_path / "csv" / "a run").exists()
    assert not (tmp_path / "wandb" / "a_run.id").exists()
    assert (tmp_path / "csv" / "other").is_dir() and (tmp_path / "wandb" / "other.id").is_file()
    log = RunLogger(tmp_path, "a run", backends=("csv",))  # starts afresh: one row
    log.log_scalars({"x": 2.0}, step=0)
    log.finish()
    rows = list(csv.reader(open(next((tmp_path / "csv" / "a run").rglob("x.csv")))))
    assert [float(r[1]) for r in rows] == [2.0]
    RunLogger.clear_logs(tmp_path / "nothing here", "a run")  # nothing logged: no error


def test_logger_mode_is_checked_naming_the_key(monkeypatch):
    """An audit: logger.mode=ofline failed 18 frames deep inside wandb (a pydantic error naming
    no config key), after the data was generated."""
    from trl_staterep.loggers import check_logger, check_logger_mode

    monkeypatch.delenv("WANDB_MODE", raising=False)
    for mode in (None, "online", "offline", "disabled", "shared", "dryrun", "run"):
        assert check_logger_mode(mode) == mode
    with pytest.raises(ValueError, match=r"^logger\.mode: unknown wandb mode 'ofline'"):
        check_logger({"backends": ["csv", "wandb"], "mode": "ofline"})
    with pytest.raises(ValueError, match=r"logger\.backends: unknown backend 'cvs'"):
        check_logger({"backends": ["cvs"], "mode": None})
    monkeypatch.setenv("WANDB_MODE", "ofline")
    with pytest.raises(ValueError, match=r"logger\.mode is null.*WANDB_MODE='ofline'"):
        check_logger({"backends": ["wandb"], "mode": None})


def test_recipes_check_the_logger_mode_before_their_first_stage():
    """Every recipe that checked logger.backends up front checks logger.mode there too."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in [*(root / "recipes").glob("*.py"), root / "trl_staterep" / "configs.py"]:
        text = path.read_text()
        assert "check_backends(cfg.logger" not in text, path.name
    for name in ("train_encoder", "lsr_box_stacking", "linearised"):
        assert "check_logger(cfg.logger)" in (root / "recipes" / f"{name}.py").read_text(), name


def test_run_logger_leaves_no_half_made_run_when_a_backend_fails(tmp_path, monkeypatch):
    """An audit: RunLogger made csv/ before wandb failed, and the half-made csv/ then marked
    the folder as holding a run, refusing the corrected command."""
    monkeypatch.delenv("WANDB_MODE", raising=False)
    with pytest.raises(ValueError, match="RunLogger: mode: unknown wandb mode 'ofline'"):
        RunLogger(tmp_path / "a", "m", backends=("csv", "wandb"), mode="ofline")
    assert not (tmp_path / "a" / "csv").exists()

    def broken(self, *args, **kwargs):
        (self.run_dir / "wandb").mkdir(parents=True, exist_ok=True)
        raise RuntimeError("wandb failed")

    monkeypatch.setattr(RunLogger, "_wandb", broken)
    run = tmp_path / "b"
    (run / "media").mkdir(parents=True)
    (run / "media" / "kept.png").write_bytes(b"x")
    with pytest.raises(RuntimeError, match="wandb failed"):
        RunLogger(run, "m", backends=("csv", "wandb"))
    assert sorted(p.name for p in run.iterdir()) == ["media"]
    assert (run / "media" / "kept.png").exists()
    # A backend failing after wandb started: what this constructor made is removed too.
    import torchrl.record.loggers as torchrl_loggers

    def made(self, *args, **kwargs):
        (self.run_dir / "wandb").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "wandb" / "m.id").write_text("abc\n")
        return object()

    def csv_broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(RunLogger, "_wandb", made)
    monkeypatch.setattr(torchrl_loggers, "CSVLogger", csv_broken)
    with pytest.raises(OSError, match="disk full"):
        RunLogger(tmp_path / "c", "m", backends=("csv", "wandb"))
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == []
