"""The fault-injection harness (benchmarks/fault_injection.py): row comparison, plan, a real run."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _harness():
    spec = importlib.util.spec_from_file_location(
        "fault_injection", ROOT / "benchmarks" / "fault_injection.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frames(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "pixels": rng.integers(0, 256, (n, 4, 4, 3), dtype=np.uint8),
        "step": np.arange(n, dtype=np.int64),
    }


def test_identical_datasets_lose_and_duplicate_nothing():
    h = _harness()
    ref = h.row_hashes(_frames(10))
    assert h.compare_rows(ref, list(ref)) == {
        "rows_reference": 10,
        "rows": 10,
        "lost": 0,
        "duplicated": 0,
        "foreign": 0,
        "same": True,
        "first_difference": None,
    }


def test_a_replayed_batch_counts_as_duplicated_and_the_missing_one_as_lost():
    """Issue 12.5's failure: rows 4-5 kept twice, so rows 8-9 never fit in the dataset."""
    h = _harness()
    ref = _frames(10)
    bad = {k: np.concatenate([v[:6], v[4:8]]) for k, v in ref.items()}
    out = h.compare_rows(h.row_hashes(ref), h.row_hashes(bad))
    assert (out["lost"], out["duplicated"], out["foreign"]) == (2, 2, 0)
    assert (out["rows"], out["same"], out["first_difference"]) == (10, False, 6)


def test_a_changed_field_makes_the_row_foreign_and_the_original_lost():
    h = _harness()
    ref = _frames(6)
    bad = {k: v.copy() for k, v in ref.items()}
    bad["pixels"][3, 0, 0, 0] ^= 1  # one bit of one pixel
    out = h.compare_rows(h.row_hashes(ref), h.row_hashes(bad))
    assert (out["lost"], out["duplicated"], out["foreign"], out["first_difference"]) == (1, 0, 1, 3)
    bad = {k: v.copy() for k, v in ref.items()}
    bad["step"][5] = 99  # any field counts, not only the pixels
    assert h.compare_rows(h.row_hashes(ref), h.row_hashes(bad))["foreign"] == 1


def test_reordered_rows_are_not_lost_but_not_the_same_either():
    h = _harness()
    ref = h.row_hashes(_frames(5))
    out = h.compare_rows(ref, ref[::-1])
    assert (out["lost"], out["duplicated"], out["foreign"], out["same"]) == (0, 0, 0, False)


def test_rows_repeated_in_the_reference_only_count_beyond_its_count():
    h = _harness()
    assert h.compare_rows(["a", "a", "b"], ["a", "b", "a"])["duplicated"] == 0
    out = h.compare_rows(["a", "a", "b"], ["a", "a", "a"])
    assert (out["lost"], out["duplicated"]) == (1, 1)
    assert h.compare_rows(["a", "b"], ["a"])["first_difference"] == 1


def test_a_foreign_row_written_twice_is_also_duplicated():
    """A resumed PPO collector runs other episodes; writing one of its batches twice is a replay."""
    h = _harness()
    out = h.compare_rows(["a", "b", "c"], ["a", "x", "x"])
    assert (out["lost"], out["duplicated"], out["foreign"]) == (2, 1, 2)


def test_row_hashes_refuse_fields_of_different_lengths():
    h = _harness()
    with pytest.raises(ValueError, match="different row counts"):
        h.row_hashes({"a": np.zeros((3, 2)), "b": np.zeros(4)})


def test_csv_steps_count_repeats_and_gaps_against_the_reference(tmp_path):
    h = _harness()
    ref, got = tmp_path / "ref", tmp_path / "got"
    for run, rows in ((ref, "256,0.5\n512,0.25\n768,0.1\n"), (got, "256,0.5\n512,0.3\n512,0.2\n")):
        (run / "csv" / "x" / "scalars" / "train").mkdir(parents=True)
        (run / "csv" / "x" / "scalars" / "train" / "loss_critic.csv").write_text(rows)
    (ref / "csv" / "x" / "scalars" / "train" / "reward.csv").write_text("256,1.0\n")
    steps = h.csv_steps(got)
    assert steps == {"x/scalars/train/loss_critic.csv": [256, 512, 512]}
    assert h.compare_steps(h.csv_steps(ref), steps) == {
        "repeated": 1,
        "missing": 2,
        "extra": 0,
        "files_missing": 1,
    }


def test_kill_plan_is_seeded_cycles_the_stages_and_stays_inside_them():
    h = _harness()
    durations = {"frames": 1.0, "vae": 10.0, "ppo": 20.0}
    plan = h.kill_plan("ppo_vae_frozen", 5, durations, seed=0)
    assert [s for s, _ in plan] == ["frames", "vae", "ppo", "frames", "vae"]
    assert all(0.0 <= d <= durations[s] for s, d in plan)
    assert plan == h.kill_plan("ppo_vae_frozen", 5, durations, seed=0)
    assert plan != h.kill_plan("ppo_vae_frozen", 5, durations, seed=1)


def test_stage_durations_run_from_one_stage_to_the_next():
    h = _harness()
    marks = {"frames": 5.0, "vae": 6.5, "ppo": 20.0, "end": 30.0}
    assert h.stage_durations("ppo_vae_frozen", marks) == {"frames": 1.5, "vae": 13.5, "ppo": 10.0}


def test_stage_state_reads_the_stage_off_the_files(tmp_path):
    h = _harness()
    import torch
    from tensordict import TensorDict

    from trl_staterep.data.datasets import MemmapDataset

    assert h.stage_state("ppo_vae_frozen", tmp_path) == (None, set())
    ds = MemmapDataset(
        h.dataset_path("ppo_vae_frozen", tmp_path), max_size=4, metadata={"complete": False}
    )
    assert h.stage_state("ppo_vae_frozen", tmp_path) == ("frames", set())
    ds.metadata["complete"] = True
    ds.extend(TensorDict({"pixels": torch.zeros(4, 2, 2, 3, dtype=torch.uint8)}, [4]))
    assert h.stage_state("ppo_vae_frozen", tmp_path) == ("vae", {"frames"})
    (tmp_path / "run" / "encoder").mkdir(parents=True)
    (tmp_path / "run" / "encoder" / "encoder.pt").write_bytes(b"")
    assert h.stage_state("ppo_vae_frozen", tmp_path) == ("ppo", {"frames", "vae"})


def test_commands_resume_the_same_run_folder(tmp_path):
    h = _harness()
    for name in h.RUNS:
        first, again = h.command(name, tmp_path), h.command(name, tmp_path, resume=True)
        assert again == [*first, "resume=true"]
        assert f"hydra.run.dir={tmp_path / 'run'}" in first
    with pytest.raises(ValueError, match="unknown run 'nope'"):
        h.command("nope", tmp_path)


@pytest.mark.slow
def test_killed_and_resumed_train_encoder_matches_its_reference(tmp_path):
    """Two kills (data generation, training) and resumes give the reference's rows and hashes."""
    out_json = tmp_path / "fi.json"
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "fault_injection.py"),
            "--kills",
            "2",
            "--only",
            "encoder_vae",
            "--workdir",
            str(tmp_path / "work"),
            "--out",
            str(out_json),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    run = json.loads(out_json.read_text())["runs"]["encoder_vae"]
    # A kill whose delay outlasts the stage's (faster) resumed rerun never fires: >= 1.
    assert run["kills"] >= 1 and run["resumes_completed"] == run["resumes"] == run["kills"]
    assert (run["frames"]["lost"], run["frames"]["duplicated"], run["frames"]["foreign"]) == (
        0,
        0,
        0,
    )
    assert run["frames"]["same"] and run["bit_identical"]


# ------------------------------------------------------------------ resume bugs the harness found
ENC16 = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8}
PPO_TINY = {
    "total_frames": 96,
    "frames_per_batch": 32,
    "minibatch_size": 16,
    "epochs": 1,
    "checkpoint_every": 5,
}


def _csv_steps(run: Path, name: str) -> list[int]:
    path = next((run / "csv").rglob(name))
    return [int(line.split(",")[0]) for line in path.read_text().splitlines() if line.strip()]


def test_train_encoder_resumed_before_its_first_checkpoint_logs_each_step_once(tmp_path):
    """A kill inside the first epoch left its rows; the resume started afresh and logged them again."""
    from trl_staterep.data import collect_frames
    from trl_staterep.loggers import RunLogger
    from trl_staterep.modules import build_decoder, build_encoder
    from trl_staterep.objectives import VAELoss
    from trl_staterep.training import FrameData, find_checkpoints, train_encoder

    frames = collect_frames(
        tmp_path / "f", "PointMassPush", 32, image_size=16, episode_steps=8, progress=False
    )
    batches = list(FrameData(frames, batch_size=8).batches(0))  # 4 steps per epoch

    def killed(epoch):
        yield from batches[:3]
        raise KeyboardInterrupt  # steps 1-3 logged, no checkpoint yet

    def loss():
        torch.manual_seed(0)
        return VAELoss(build_encoder(ENC16), build_decoder(ENC16))

    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train_encoder(
            loss(),
            killed,
            run_dir=run,
            epochs=1,
            log_every=1,
            visuals=False,
            progress=False,
            logger=RunLogger(run, "enc", backends=("csv",)),
        )
    assert find_checkpoints(run / "checkpoints") == []
    assert _csv_steps(run, "loss.csv") == [1, 2, 3]
    with pytest.warns(UserWarning, match="starting from scratch"):
        train_encoder(
            loss(),
            lambda epoch: batches,
            run_dir=run,
            epochs=1,
            log_every=1,
            visuals=False,
            progress=False,
            resume=True,
            logger=RunLogger(run, "enc", backends=("csv",)),
        )
    assert _csv_steps(run, "loss.csv") == [1, 2, 3, 4]


def _ppo_killed_then_resumed(tmp_path, wrap):
    from trl_staterep.loggers import RunLogger
    from trl_staterep.rl.envs import PPOEnvFactory
    from trl_staterep.rl.loop import train_ppo
    from trl_staterep.rl.models import make_ppo_models

    env_fn = PPOEnvFactory(
        "PointMassPush", image_size=32, env_kwargs={"reward_type": "dense", "max_episode_steps": 16}
    )
    models = make_ppo_models(env_fn(), "mlp")
    calls = []

    def kill_at_batch_3(batch):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # batches 1-2 logged, no checkpoint (every 5 batches)

    run, ckpt = tmp_path / "run", tmp_path / "ckpt"
    with pytest.raises(KeyboardInterrupt):
        train_ppo(
            env_fn,
            models.actor,
            models.critic,
            PPO_TINY,
            wrap(RunLogger(run, "ppo", backends=("csv",))),
            checkpoint_dir=ckpt,
            on_batch=kill_at_batch_3,
            progress=False,
        )
    assert not (ckpt / "ppo_last.pt").exists()
    train_ppo(
        env_fn,
        models.actor,
        models.critic,
        PPO_TINY,
        wrap(RunLogger(run, "ppo", backends=("csv",))),
        checkpoint_dir=ckpt,
        resume=True,
        progress=False,
    )
    return run


def test_train_ppo_resumed_before_its_first_checkpoint_logs_each_step_once(tmp_path):
    run = _ppo_killed_then_resumed(tmp_path, lambda log: log)
    assert _csv_steps(run, "loss_critic.csv") == [32, 64, 96]


def test_frames_ppo_logger_drops_the_killed_attempts_rows_on_resume(tmp_path):
    """ppo_vae's frames.policy=ppo logs through PrefixedLogger, which had no resume_at."""
    from trl_staterep.report import PrefixedLogger

    run = _ppo_killed_then_resumed(tmp_path, lambda log: PrefixedLogger(log, "frames_ppo"))
    assert _csv_steps(run, "loss_critic.csv") == [32, 64, 96]
