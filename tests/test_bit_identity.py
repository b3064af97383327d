"""The bit-identity harness (benchmarks/bit_identity.py): hashing, and the recorded runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.helpers import load_script

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "results" / "bit_identity.json"


def _harness():
    return load_script("benchmarks/bit_identity.py", "bit_identity")


def test_weight_hashes_ignore_names_but_not_values_dtypes_or_shapes():
    h = _harness()
    a = {"w": torch.arange(6.0).reshape(2, 3), "b": torch.zeros(3)}
    renamed = {"layer.weight": a["w"].clone(), "layer.bias": a["b"].clone()}
    assert h.state_hashes(a) == h.state_hashes(renamed)
    nudged = {"w": a["w"].clone(), "b": a["b"] + 1e-12}
    assert h.state_hashes(a) != h.state_hashes(nudged)
    assert h.tensor_hash(a["w"]) != h.tensor_hash(a["w"].double())
    assert h.tensor_hash(a["w"]) != h.tensor_hash(a["w"].reshape(3, 2))


def test_loss_hashes_read_every_loss_csv(tmp_path):
    h = _harness()
    csv = tmp_path / "csv" / "run" / "scalars" / "train"
    csv.mkdir(parents=True)
    (csv / "loss_critic.csv").write_text("32,0.5\n64,0.25\n")
    (csv / "reward.csv").write_text("32,1.0\n")
    first = h.loss_hashes(tmp_path)
    assert list(first) == ["run/scalars/train/loss_critic.csv"]
    (csv / "loss_critic.csv").write_text("32,0.5\n64,0.2500000000000001\n")
    assert h.loss_hashes(tmp_path) != first


def test_compare_names_the_differing_metric_and_weight_group():
    h = _harness()
    want = {"losses": {"a": "1", "b": "2"}, "weights": {"actor": ["x"], "critic": ["y"]}}
    want |= {"loss_hash": h.digest(["1", "2"]), "weights_hash": h.digest([["x"], ["y"]])}
    got = {"losses": {"a": "1", "b": "3"}, "weights": {"actor": ["x"], "critic": ["z"]}}
    got |= {"loss_hash": h.digest(["1", "3"]), "weights_hash": h.digest([["x"], ["z"]])}
    assert h.compare(want, want) == []
    assert h.compare(want, got) == ["losses differ: b", "weights differ: critic"]


def test_the_record_holds_every_run():
    runs = json.loads(RECORD.read_text())["runs"]
    assert sorted(runs) == sorted(_harness().RUNS)


@pytest.mark.slow
def test_runs_are_bit_identical_to_the_record():
    """Every PPO mode and encoder loss gives the recorded losses and weights (a few minutes)."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bit_identity.py"), "--check", str(RECORD)],
        capture_output=True,
        text=True,
        timeout=1800,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
