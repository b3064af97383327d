import csv
import json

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
    with pytest.raises(ValueError, match="unknown backends"):
        RunLogger(tmp_path, "x", backends=("mlflowz",))
