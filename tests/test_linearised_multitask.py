"""Issue 13 item 7: box-stacking move sequences, the mixed training stream and the multitask stage."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import types

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tests.test_linearised_recipe import RECIPE, _compose, _recipe
from trl_staterep.data.box_sequences import (
    box_stacking_sequences,
    move_distance,
    shortest_move_path,
    start_goal_pairs,
)
from trl_staterep.envs.box_stacking import STATES, apply_move, is_one_move_apart, move_between
from trl_staterep.training import WindowData
from trl_staterep.training.mixed import MixedData


# ----------------------------------------------------------------------------- move sequences
def test_shortest_paths_are_legal_and_shortest_for_every_pair():
    rng = np.random.default_rng(0)
    for start, goal in itertools.permutations(STATES, 2):
        d = move_distance(start, goal)
        for path in (shortest_move_path(start, goal), shortest_move_path(start, goal, rng)):
            assert path[0] == start and path[-1] == goal and len(path) == d + 1
            assert all(is_one_move_apart(a, b) for a, b in itertools.pairwise(path))
    assert max(move_distance(s, g) for s, g in itertools.product(STATES, STATES)) == 3
    assert move_distance((3, 1, 0), (3, 1, 0)) == 0


def test_random_ties_reach_every_shortest_path():
    # (3, 1, 0) -> (2, 0, 2) may go through (2, 1, 1) or (3, 0, 1).
    rng = np.random.default_rng(0)
    seconds = {shortest_move_path((3, 1, 0), (2, 0, 2), rng)[1] for _ in range(50)}
    assert seconds == {(2, 1, 1), (3, 0, 1)}


def test_start_goal_pairs_counts_and_bad_range():
    assert len(start_goal_pairs(1)) == 132
    assert len(start_goal_pairs(2)) == 84
    assert len(start_goal_pairs(3)) == 30
    assert len(start_goal_pairs(2, 2)) == 54
    with pytest.raises(ValueError, match="min_moves"):
        start_goal_pairs(4)
    with pytest.raises(ValueError, match="min_moves"):
        start_goal_pairs(0)


def test_box_sequences_are_legal_move_by_move_and_end_at_the_goal():
    seqs = box_stacking_sequences(6, image_size=16, views=("front", "right"), seed=3)
    assert set(seqs["frames"]) == {"front", "right"} and seqs["views"] == ["front", "right"]
    assert seqs["start"].shape == (6, 3) and seqs["goal"].shape == (6, 3)
    for i, states in enumerate(seqs["states"]):
        assert states.dtype == torch.int64 and states.shape[1] == 3
        path = [tuple(s) for s in states.tolist()]
        assert path[0] == tuple(seqs["start"][i].tolist())
        assert path[-1] == tuple(seqs["goal"][i].tolist())
        assert 3 <= len(path) <= 4  # min_moves=2; the graph's diameter is 3
        assert len(path) == move_distance(path[0], path[-1]) + 1  # a shortest sequence
        for (a, b), move in zip(itertools.pairwise(path), seqs["moves"][i].tolist(), strict=True):
            assert is_one_move_apart(a, b) and apply_move(a, *move) == b
            assert tuple(move) == move_between(a, b)
        assert seqs["moves"][i].shape == (len(path) - 1, 2)
        assert seqs["remaining"][i].tolist() == list(range(len(path) - 1, -1, -1))
        for view in ("front", "right"):
            frames = seqs["frames"][view][i]
            assert frames.dtype == torch.uint8 and frames.shape == (len(path), 16, 16, 3)
            goal = seqs["goal_frames"][view][i]
            assert goal.dtype == torch.uint8 and goal.shape == (16, 16, 3)
            assert not torch.equal(goal, frames[-1])  # the goal state, other nuisance


def test_box_sequences_are_seeded_and_views_differ():
    a = box_stacking_sequences(3, image_size=16, views=("front", "left"), seed=1)
    b = box_stacking_sequences(3, image_size=16, views=("front", "left"), seed=1)
    c = box_stacking_sequences(3, image_size=16, views=("front", "left"), seed=2)
    assert all(
        torch.equal(x, y) for x, y in zip(a["frames"]["left"], b["frames"]["left"], strict=True)
    )
    assert not all(
        torch.equal(x, y) for x, y in zip(a["frames"]["left"], c["frames"]["left"], strict=True)
    )
    assert not torch.equal(a["frames"]["front"][0], a["frames"]["left"][0])
    longest = box_stacking_sequences(4, image_size=16, views="front", seed=0, min_moves=3)
    assert all(len(s) == 4 for s in longest["states"])


def test_sequence_nuisance_keeps_the_scene_and_frame_nuisance_redraws_it():
    # One scene per sequence: the corner pixels (wall / table) stay the same through it.
    seq = box_stacking_sequences(2, image_size=16, views="front", seed=0, nuisance="sequence")
    for f in seq["frames"]["front"]:
        assert (f[:, 0, 0] == f[0, 0, 0]).all()
    frame = box_stacking_sequences(2, image_size=16, views="front", seed=0, nuisance="frame")
    assert any(not (f[:, 0, 0] == f[0, 0, 0]).all() for f in frame["frames"]["front"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0}, "n must be"),
        ({"views": ("top",)}, "view"),
        ({"views": ("front", "front")}, "distinct"),
        ({"nuisance": "fixed"}, "nuisance"),
        ({"image_size": 4}, "image_size"),
        ({"min_moves": 5}, "min_moves"),
    ],
)
def test_box_sequences_refuse_bad_arguments(kwargs, match):
    args = {"n": 1, "image_size": 16, **kwargs}
    n = args.pop("n")
    with pytest.raises(ValueError, match=match):
        box_stacking_sequences(n, **args)


# ----------------------------------------------------------------------------- MixedData
def _trajectories(n: int, length: int, value: float) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.full((n, length, 2), value),
            "mask": torch.ones(n, length, dtype=torch.bool),
        },
        [n],
    )


def test_mixed_data_concatenates_one_batch_of_each_part_in_order():
    parts = {
        "long": WindowData(_trajectories(3, 20, 1.0), batch_size=3, num_intermediate=2, seed=0),
        "short": WindowData(
            _trajectories(5, 4, 2.0),
            batch_size=2,
            num_intermediate=2,
            endpoint_window=1,
            seed=1,
            steps_per_epoch=2,
        ),
    }
    data = MixedData(parts)
    assert data.kind == "windows" and data.steps_per_epoch == 2
    assert data.input_fields() == {"input_dim": 2}
    batches = list(data.batches(0))
    assert len(batches) == 2
    for b in batches:
        assert b.batch_size == torch.Size([5])
        assert (b["start"][:3] == 1.0).all() and (b["start"][3:] == 2.0).all()
        assert b["intermediate"].shape == (5, 2, 2) and b["progress"].shape == (5, 2)
    again = list(MixedData(parts).batches(0))
    assert all(
        torch.equal(x["progress"], y["progress"]) for x, y in zip(batches, again, strict=True)
    )
    assert set(data.info["parts"]) == {"long", "short"}


def test_mixed_data_refuses_parts_that_do_not_stack():
    a = WindowData(_trajectories(3, 10, 0.0), batch_size=2, num_intermediate=2)
    with pytest.raises(ValueError, match="num_intermediate"):
        MixedData(
            {"a": a, "b": WindowData(_trajectories(3, 10, 0.0), batch_size=2, num_intermediate=3)}
        )
    other = TensorDict(
        {"observation": torch.zeros(3, 10, 5), "mask": torch.ones(3, 10, dtype=torch.bool)}, [3]
    )
    with pytest.raises(ValueError, match="observation"):
        MixedData({"a": a, "b": WindowData(other, batch_size=2, num_intermediate=2)})
    with pytest.raises(ValueError, match="non-empty"):
        MixedData({})
    with pytest.raises(ValueError, match="EncoderData"):
        MixedData({"a": a, "b": [1, 2]})


# ----------------------------------------------------------------------------- the recipe
def test_multitask_preset_config_and_checks():
    rec = _recipe()
    cfg = _compose(["preset=multitask"])
    assert list(cfg.stages) == ["multitask", "report"]
    assert cfg.run_name == "multitask-32px-seed0"
    assert cfg.kuka.image_size == cfg.data.image_size == 32
    assert _compose(["preset=multitask", "data.image_size=64"]).kuka.image_size == 64
    rec.check_config(cfg)
    shared = rec.multitask_models(cfg)
    assert [s.name for s in shared.values()] == [
        "multitask-b16-pixels-lin-lat64-lerp-seed0",
        "multitask-b5-pixels-lin-lat64-lerp-seed0",
    ]
    assert rec.single_task_model(cfg, "pointmass", 1).name == "pixels-lin-lat64-lerp-seed1"
    assert rec.single_task_model(cfg, "kuka", 0).name == rec.kuka_models(cfg)["lin"].name
    assert rec.single_task_model(cfg, "box", 2).name == "box-pixels-lin-lat64-lerp-seed2"
    pair = rec.multitask_models(_compose(["preset=multitask", "multitask.tasks=[pointmass,kuka]"]))
    assert pair["shared-b5"].name == "multitask-b5-pointmass+kuka-pixels-lin-lat64-lerp-seed0"
    for override, match in (
        ("multitask.tasks=[pointmass,cartpole]", "multitask.tasks"),
        ("kuka.image_size=16", "kuka.image_size"),
        ("multitask.batch_per_task=[]", "batch_per_task"),
        ("multitask.box.views=[front,top]", "multitask.box.views"),
        ("multitask.box.min_moves=1", "min_moves"),
        ("multitask.seeds=[]", "multitask.seeds"),
    ):
        with pytest.raises(ValueError, match=match):
            rec.check_config(_compose(["preset=multitask", override]))


def _tiny_multitask_cmd(tmp_path):
    return [
        sys.executable,
        str(RECIPE),
        "preset=multitask",
        f"hydra.run.dir={tmp_path / 'run'}",
        f"data.root={tmp_path / 'pm'}",
        f"kuka.root={tmp_path / 'kuka'}",
        f"multitask.box.root={tmp_path / 'box'}",
        "data.image_size=16",
        "data.train_trajectories=6",
        "data.test_trajectories=3",
        "progress_eval.trajectories=3",
        "kuka.train_episodes=3",
        "kuka.test_episodes=2",
        "kuka.num_objects=1",
        "kuka.steps=3",
        "kuka.workers=1",
        "train.steps_pixels=3",
        "train.pixel_batch_size=2",
        "train.pixel_width=8",
        "latent.pixels=8",
        "kuka.latent=8",
        "multitask.latent=8",
        "kuka.width=8",
        "multitask.width=8",
        "multitask.box.width=8",
        "multitask.steps=3",
        "multitask.batch_per_task=[2,1]",
        "multitask.box.steps=3",
        "multitask.box.batch_size=2",
        "multitask.box.train_sequences=4",
        "multitask.box.test_sequences=3",
        "multitask.strips=1",
        "multitask.box.readout.train_per_state=2",
        "multitask.box.readout.test_per_state=1",
        "multitask.box.readout.steps=3",
        "multitask.box.readout.batch_size=8",
        "multitask.box.readout.width=4",
        "logger.backends=[csv]",
    ]


@pytest.mark.slow
def test_multitask_stage_end_to_end_and_resume(tmp_path):
    """preset=multitask at toy sizes: every model trained, a table row per task and view."""
    cmd = _tiny_multitask_cmd(tmp_path)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    run_dir = tmp_path / "run"
    res = json.loads((run_dir / "summary.json").read_text())["results"]["multitask"]
    assert res["roles"] == ["single-task", "shared-b2", "shared-b1"]
    rows = [(r["task"], r["view"]) for r in res["table"]]
    assert rows == [
        ("pointmass", "top"),
        ("kuka", "left_shoulder"),
        ("kuka", "right_shoulder"),
        ("kuka", "gripper"),
        ("kuka", "all views"),
        ("box", "front"),
        ("box", "left"),
        ("box", "right"),
        ("box", "all views"),
    ]
    for r in res["table"]:
        for role in res["roles"]:
            assert -1.0 <= r[role]["spearman"] <= 1.0 and 0.0 <= r[role]["falling"] <= 1.0
            assert r[role]["plan_mse"] > 0
            if r["task"] == "box":
                assert -1.0 <= r[role]["spearman_goal_image"] <= 1.0
                # the decoded plans scored by the state read-out: fractions
                for k in (
                    "recon_accuracy",
                    "plan_start",
                    "plan_goal",
                    "plan_legal_steps",
                    "plan_valid",
                    "plan_expert_match",
                    "gplan_valid",
                ):
                    assert 0.0 <= r[role][k] <= 1.0, (k, r[role][k])
                assert r[role]["plan_valid"] <= r[role]["plan_all_legal"]
            else:
                assert "spearman_goal_image" not in r[role]
                assert "plan_valid" not in r[role]
    box_all = res["table"][-1]
    assert set(box_all["real frames"]) >= {"recon_accuracy", "plan_valid"}
    assert "gplan_valid" in box_all["pixel cross-fade"]
    assert (
        res["box_readout"]["test_frames"] == 12 * 3
        and 0 <= res["box_readout"]["test_accuracy"] <= 1
    )
    assert any((run_dir / "models").glob("box-readout-16px-*/readout.pt"))
    assert [r["trajectories"] for r in res["table"]] == [3, 2, 2, 2, 6, 3, 3, 3, 9]
    media = {p.name for p in (run_dir / "media").glob("*.png")}
    assert {
        "linearised_multitask_progress_curves.png",
        "linearised_multitask_plan_strip_box_0.png",
        "linearised_multitask_plan_strip_kuka_0.png",
        "linearised_multitask_plan_strip_pointmass_0.png",
    } <= media
    models = {p.name for p in (run_dir / "models").iterdir()}
    assert {
        "pixels-lin-lat8-lerp-seed0",
        "kuka-pixels-lin-lat8-lerp-seed0",
        "box-pixels-lin-lat8-lerp-seed0",
        "multitask-b2-pixels-lin-lat8-lerp-seed0",
        "multitask-b1-pixels-lin-lat8-lerp-seed0",
    } <= models
    report = (run_dir / "report.md").read_text()
    assert "One model across tasks" in report and "scored by the state read-out" in report
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0 and "[multitask] done before" in again.stdout


# ----------------------------------------------------------------------------- stored data reuse
def _cached_study(tmp_path, overrides=()):
    cfg = _compose(
        [
            "preset=multitask",
            f"kuka.root={tmp_path / 'kuka'}",
            f"multitask.box.root={tmp_path / 'box'}",
            "data.image_size=16",
            *overrides,
        ]
    )
    return types.SimpleNamespace(cfg=cfg, run_dir=tmp_path / "run", _box=None, _kuka=None)


def test_stored_kuka_and_box_datasets_made_with_other_settings_are_refused(tmp_path):
    """A dataset file whose recorded settings disagree with the config (renamed, copied, or
    written under another name) is refused, naming the key; one with none is reused, warned."""
    rec = _recipe()
    study = _cached_study(tmp_path)
    path = rec.kuka_dataset_path(study.cfg, "train")
    path.parent.mkdir(parents=True)
    stored = {"image_size": 16, "num_objects": 99, "views": list(study.cfg.kuka.views)}
    torch.save({"settings": {**stored, "episodes": 1, "seed": 0}, "seeds": []}, path)
    with pytest.raises(rec.SettingsMismatch, match=r"kuka train dataset.*num_objects: stored 99"):
        rec.kuka_episodes(study.cfg, "train")
    torch.save({"seeds": [7]}, path)
    with pytest.warns(UserWarning, match="records no settings"):
        assert rec.kuka_episodes(study.cfg, "train")["seeds"] == [7]

    for split in ("train", "test"):
        box = rec.box_dataset_path(study.cfg, split)
        box.parent.mkdir(parents=True, exist_ok=True)
        b = study.cfg.multitask.box
        stored = {"image_size": 16, "views": list(b.views), "seed": int(b.train_seed)}
        stored |= {"min_moves": int(b.min_moves), "nuisance": str(b.nuisance), "sequences": 3}
        torch.save({"goal_frames": {}, "settings": stored}, box)
    with pytest.raises(rec.SettingsMismatch, match=r"box train dataset.*sequences: stored 3"):
        rec.box_data(study)


def test_stored_box_readout_made_with_other_settings_is_refused(tmp_path):
    """The read-out cached in models/ is keyed by image size, views and seed only: another
    ``multitask.box.readout.steps`` in the same run folder must not reuse it silently."""
    from trl_staterep.eval.box_readout import BoxStateReadout, save_box_readout

    rec = _recipe()
    study = _cached_study(tmp_path)
    r = study.cfg.multitask.box.readout
    path = (
        study.run_dir
        / "models"
        / f"box-readout-16px-{'-'.join(study.cfg.multitask.box.views)}-seed{int(r.seed)}"
        / "readout.pt"
    )
    keys = ("data.image_size", "multitask.box.views", "multitask.box.readout")
    settings = rec.select_settings(study.cfg, keys)
    save_box_readout(path, BoxStateReadout(16, 4), {"test_accuracy": 0.5, "settings": settings})
    model, info = rec.box_readout(study)  # the same settings: reused
    assert info["test_accuracy"] == 0.5 and isinstance(model, BoxStateReadout)
    other = _cached_study(tmp_path, [f"multitask.box.readout.steps={int(r.steps) + 1}"])
    with pytest.raises(rec.SettingsMismatch, match=r"box read-out.*readout\.steps: stored"):
        rec.box_readout(other)
