import re

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler, window_indices
from trl_staterep.data.store import DatasetError


def _rows(n, start=0):
    return TensorDict(
        {
            "pixels": torch.randint(0, 256, (n, 8, 8, 3), dtype=torch.uint8),
            "step": torch.arange(start, start + n),
        },
        [n],
    )


def test_memmap_dataset_appends_reopens_and_resumes(tmp_path):
    ds = MemmapDataset(tmp_path, max_size=50, metadata={"env": "test"})
    first = _rows(10)
    ds.extend(first)
    ds.extend(_rows(5, start=10))
    reopened = MemmapDataset.open(tmp_path)
    assert len(reopened) == 15
    assert reopened.metadata == {"env": "test"}
    assert torch.equal(reopened.data["step"], torch.arange(15))
    assert torch.equal(reopened.data["pixels"][:10], first["pixels"])
    # Resume appending after a "kill": the row count on disk is the truth.
    reopened.extend(_rows(5, start=15))
    assert torch.equal(MemmapDataset.open(tmp_path).data["step"], torch.arange(20))


def test_memmap_dataset_data_stays_memory_mapped(tmp_path):
    ds = MemmapDataset(tmp_path, max_size=20)
    ds.extend(_rows(4))
    assert type(ds.data.get("pixels")).__name__ == "MemoryMappedTensor"


def test_replay_buffer_epoch_visits_every_row_once(tmp_path):
    ds = MemmapDataset(tmp_path, max_size=64)
    ds.extend(_rows(12))
    rb = ds.as_replay_buffer(batch_size=4)
    seen = torch.cat([rb.sample()["step"] for _ in range(3)])
    assert sorted(seen.tolist()) == list(range(12))


def test_plain_tensordict_memmap_folder_opens(tmp_path):
    _rows(7).memmap_(tmp_path / "pairs")
    ds = MemmapDataset.open(tmp_path / "pairs")
    assert len(ds) == 7


@pytest.mark.parametrize(
    "bad, match",
    [
        (TensorDict({"pixels": torch.zeros(2, 8, 8, 3, dtype=torch.uint8)}, [2]), "missing"),
        (
            TensorDict(
                {"pixels": torch.zeros(2, 8, 8, 3), "step": torch.zeros(2, dtype=torch.long)}, [2]
            ),
            "dtype",
        ),
    ],
)
def test_schema_mismatch_names_the_key(tmp_path, bad, match):
    ds = MemmapDataset(tmp_path, max_size=10)
    ds.extend(_rows(2))
    with pytest.raises(ValueError, match=match):
        ds.extend(bad)


def test_extending_with_zero_rows_is_a_no_op(tmp_path):
    # probe14: a first extend with 0 rows (a filtered collection that kept nothing) crashed
    # in torch's expand ("Incompatible expanded shape"), and left no dataset to extend later.
    ds = MemmapDataset(tmp_path, max_size=10)
    ds.extend(_rows(0))
    assert len(ds) == 0
    ds.extend(_rows(3))
    ds.extend(_rows(0))
    assert len(MemmapDataset.open(tmp_path)) == 3
    with pytest.raises(ValueError, match="missing"):  # the schema still holds for 0 rows
        ds.extend(TensorDict({"pixels": torch.zeros(0, 8, 8, 3, dtype=torch.uint8)}, [0]))


def test_a_batched_rollout_is_refused_with_the_reshape_that_takes_it(tmp_path):
    # Audit 22: the README said "from any TorchRL env"; a batched env's [B, T] rollout was
    # refused without saying how to put it in.
    ds = MemmapDataset(tmp_path, max_size=10)
    grid = _rows(6).reshape(2, 3)
    with pytest.raises(ValueError, match=r"batch size torch.Size\(\[2, 3\]\).*reshape\(-1\)"):
        ds.extend(grid)
    ds.extend(grid.reshape(-1))
    assert len(ds) == 6
    with pytest.raises(ValueError, match=r"exactly one batch dimension, got dict") as info:
        ds.extend({"pixels": torch.zeros(2, 8, 8, 3)})
    assert "reshape" not in str(info.value)


def test_overflow_and_bad_sizes_are_errors(tmp_path):
    ds = MemmapDataset(tmp_path / "a", max_size=3)
    with pytest.raises(ValueError, match="max_size"):
        ds.extend(_rows(4))
    with pytest.raises(ValueError, match="max_size"):
        MemmapDataset(tmp_path / "b", max_size=0)
    with pytest.raises(FileNotFoundError):
        MemmapDataset.open(tmp_path / "missing")


def test_max_size_must_be_an_int_not_a_bool(tmp_path):
    # Audit 19: max_size=True passed isinstance(x, int) and left a folder that could be neither
    # extended nor reopened (its sidecar's max_size is not an int).
    for i, bad in enumerate((True, False, 2.5, "3")):
        with pytest.raises(ValueError, match=rf"needs max_size, an int >= 1; got {bad!r}"):
            MemmapDataset(tmp_path / f"bad{i}", max_size=bad)
        assert not (tmp_path / f"bad{i}").exists()  # nothing written
    ds = MemmapDataset(tmp_path / "np", max_size=np.int64(3))  # a numpy int is an int
    ds.extend(_rows(3))
    reopened = MemmapDataset.open(tmp_path / "np")
    assert type(reopened.max_size) is int and len(reopened) == 3


def test_a_zero_size_entry_reopens(tmp_path):
    # Audit 19: tensordict writes no file for an empty entry ([N, 0, 3]: an env with no
    # objects), and opening demanded one, so the dataset could be written but never reopened.
    ds = MemmapDataset(tmp_path, max_size=4)
    ds.extend(TensorDict({"object_positions": torch.zeros(2, 0, 3), "x": torch.arange(2)}, [2]))
    reopened = MemmapDataset.open(tmp_path)
    assert len(reopened) == 2 and reopened.data["object_positions"].shape == (2, 0, 3)
    assert reopened.data["x"].tolist() == [0, 1]
    reopened.extend(
        TensorDict({"object_positions": torch.zeros(1, 0, 3), "x": torch.arange(1)}, [1])
    )
    assert len(MemmapDataset.open(tmp_path)) == 3


def test_a_memmap_folder_without_a_batch_dimension_is_a_clear_error(tmp_path):
    # Audit 19: a batch size [] folder was a raw IndexError (shape[0] of no shape).
    TensorDict({"x": torch.arange(3)}, []).memmap_(tmp_path / "scalar")
    with pytest.raises(DatasetError, match=r"batch size \[\].*needs a batch dimension"):
        MemmapDataset.open(tmp_path / "scalar")


@pytest.mark.parametrize("bad", [0, -1, True, 2.5, "4", None])
def test_replay_buffer_refuses_a_bad_batch_size(tmp_path, bad):
    # Audit 19: torchrl does not check it: 0 divided by zero at sample(), -1 silently sampled
    # len - 1 rows, True one row, 2.5 a slice TypeError.
    ds = MemmapDataset(tmp_path, max_size=8)
    ds.extend(_rows(8))
    with pytest.raises(
        ValueError,
        match=rf"^MemmapDataset.as_replay_buffer: batch_size must be an int >= 1, got {re.escape(repr(bad))}$",
    ):
        ds.as_replay_buffer(batch_size=bad)
    assert ds.as_replay_buffer(batch_size=np.int64(3)).sample().batch_size == (3,)


def test_window_indices_follow_algorithm_1():
    lengths = torch.tensor([12, 40, 3, 25])
    g = torch.Generator().manual_seed(0)
    idx = window_indices(
        lengths, batch_size=500, num_intermediate=7, endpoint_window=5, generator=g
    )
    last = lengths[idx["trajectory"]] - 1
    assert (idx["start"] >= 0).all() and (idx["start"] <= 5).all()
    assert (idx["goal"] <= last).all() and (idx["goal"] >= last - 5).all()
    assert (idx["intermediate"] > idx["start"][:, None]).all()
    assert (idx["intermediate"] < idx["goal"][:, None]).all()
    c = idx["progress"]
    assert (c > 0).all() and (c < 1).all()
    expected = (idx["intermediate"] - idx["start"][:, None]) / (idx["goal"] - idx["start"])[:, None]
    assert torch.allclose(c, expected.float())
    # A 3-frame trajectory has exactly one window: 0 -> 2 through 1.
    short = idx["trajectory"] == 2
    assert short.any()
    assert (idx["start"][short] == 0).all() and (idx["goal"][short] == 2).all()


def test_window_indices_rejects_too_short_trajectories():
    with pytest.raises(ValueError, match=">= 3 valid frames"):
        window_indices(torch.tensor([10, 2]), 4, 2)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"batch_size": 2.0}, "batch_size must be an int >= 1, got 2.0"),
        ({"batch_size": 0}, "batch_size must be an int >= 1, got 0"),
        ({"num_intermediate": True}, "num_intermediate must be an int >= 1, got True"),
        ({"endpoint_window": -1}, "endpoint_window must be an int >= 0, got -1"),
    ],
)
def test_window_indices_errors_name_the_argument(kwargs, name):
    # Audit 19: batch_size=2.0 was a raw torch TypeError from randint.
    args = {"batch_size": 4, "num_intermediate": 2, **kwargs}
    with pytest.raises(ValueError, match=rf"^window_indices: {name}$"):
        window_indices(torch.tensor([10, 12]), **args)
    ok = window_indices(torch.tensor([10, 12]), np.int64(3), np.int64(2))
    assert ok["intermediate"].shape == (3, 2)


def test_trajectory_window_sampler_gathers_the_indexed_frames():
    n, T = 3, 20
    obs = torch.arange(n * T, dtype=torch.float32).reshape(n, T, 1).expand(n, T, 8).clone()
    lengths = torch.tensor([20, 9, 14])
    mask = torch.arange(T)[None] < lengths[:, None]
    sampler = TrajectoryWindowSampler(
        TensorDict({"observation": obs, "mask": mask}, [n, T]), num_intermediate=4, seed=3
    )
    batch = sampler.sample(32)
    ix = batch["frame_index"]
    assert batch["intermediate"].shape == (32, 4, 8)
    expected_start = (ix["trajectory"] * T + ix["start"]).float()
    assert torch.equal(batch["start"][:, 0], expected_start)
    expected_inter = (ix["trajectory"][:, None] * T + ix["intermediate"]).float()
    assert torch.equal(batch["intermediate"][..., 0], expected_inter)
    assert (ix["goal"] < lengths[ix["trajectory"]]).all()


def test_trajectory_window_sampler_validates_input():
    td = TensorDict({"observation": torch.zeros(2, 5, 8)}, [2, 5])
    with pytest.raises(KeyError, match="mask"):
        TrajectoryWindowSampler(td)
    bad_mask = torch.tensor([[True, False, True, True, True]] * 2)
    td["mask"] = bad_mask
    with pytest.raises(ValueError, match="prefix"):
        TrajectoryWindowSampler(td)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_intermediate": 0}, "num_intermediate must be an int >= 1, got 0"),
        ({"num_intermediate": -3}, "num_intermediate must be an int >= 1, got -3"),
        ({"num_intermediate": 2.5}, "num_intermediate must be an int >= 1, got 2.5"),
        ({"endpoint_window": -1}, "endpoint_window must be an int >= 0, got -1"),
    ],
)
def test_trajectory_window_sampler_checks_its_arguments_at_construction(kwargs, message):
    # Audit 19: the early check ran with num_intermediate=1 hard-coded, so 0 was accepted and
    # failed only at the first sample().
    td = TensorDict(
        {"observation": torch.randn(2, 10, 4), "mask": torch.ones(2, 10, dtype=torch.bool)},
        [2, 10],
    )
    with pytest.raises(ValueError, match=rf"^TrajectoryWindowSampler: {message}$"):
        TrajectoryWindowSampler(td, **kwargs)


def test_window_sampler_reads_expert_dataset(tmp_path):
    from trl_staterep.data.expert import collect_expert_trajectories

    path = tmp_path / "expert"
    collect_expert_trajectories(3, seed=0, image_size=16, path=path, progress=False)
    sampler = TrajectoryWindowSampler(path, frame_key="pixels", num_intermediate=3)
    batch = sampler.sample(5)
    assert batch["start"].shape == (5, 16, 16, 3) and batch["start"].dtype == torch.uint8
    assert batch["intermediate"].shape == (5, 3, 16, 16, 3)


# ------------------------------------------------------------- corrupt and half-made datasets
def _files(root):
    return {p: (p.stat().st_size, p.read_bytes()) for p in sorted(root.rglob("*")) if p.is_file()}


def test_truncated_memmap_raises_naming_the_file_and_opening_never_writes(tmp_path):
    ds = MemmapDataset(tmp_path, max_size=10)
    ds.extend(_rows(10))
    pixels = tmp_path / "data" / "pixels.memmap"
    with open(pixels, "r+b") as f:
        f.truncate(100)
    before = _files(tmp_path)
    with pytest.raises(ValueError, match="pixels.memmap"):
        MemmapDataset.open(tmp_path)
    assert _files(tmp_path) == before  # the truncated file is not grown back


def test_opening_a_sound_dataset_writes_nothing(tmp_path):
    MemmapDataset(tmp_path, max_size=10, metadata={"a": 1}).extend(_rows(4))
    before = _files(tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in before}
    ds = MemmapDataset.open(tmp_path)
    assert len(ds) == 4 and torch.equal(ds.data["step"], torch.arange(4))
    assert _files(tmp_path) == before
    assert {p: p.stat().st_mtime_ns for p in before} == stamps


def test_row_count_beyond_the_data_raises(tmp_path):
    import json

    MemmapDataset(tmp_path, max_size=10).extend(_rows(4))
    meta = tmp_path / "dataset.json"
    info = json.loads(meta.read_text())
    meta.write_text(json.dumps({**info, "len": 11}))
    with pytest.raises(ValueError, match="dataset.json.*11 rows"):
        MemmapDataset.open(tmp_path)
    meta.write_text(json.dumps({**info, "len": 4, "max_size": 20}))
    with pytest.raises(ValueError, match="dataset.json"):
        MemmapDataset.open(tmp_path)


@pytest.mark.parametrize("state", ["no_data_meta", "empty_data_meta", "garbage_data_meta"])
def test_kill_during_the_first_write_resumes_as_empty(tmp_path, state):
    """A kill inside the first extend (data files made, row count still 0) is resumable."""
    ds = MemmapDataset(tmp_path, max_size=6, metadata={"k": 1})
    ds.extend(_rows(6))
    # Rewind to the state of a kill during the first write: dataset.json says 0 rows.
    import json

    info = json.loads((tmp_path / "dataset.json").read_text())
    (tmp_path / "dataset.json").write_text(json.dumps({**info, "len": 0, "complete": False}))
    data_meta = tmp_path / "data" / "meta.json"
    if state == "no_data_meta":
        data_meta.unlink()
    elif state == "empty_data_meta":
        data_meta.write_text("")
    else:
        data_meta.write_text("{not json")
    del ds
    again = MemmapDataset.open(tmp_path)
    assert len(again) == 0 and again.metadata == {"k": 1}
    rows = _rows(6)
    again.extend(rows)
    assert torch.equal(MemmapDataset.open(tmp_path).data["pixels"], rows["pixels"])


@pytest.mark.parametrize("content", ["", '{"len": 3', "[]", '{"len": "x", "max_size": 4}'])
def test_garbage_dataset_json_is_a_clear_error(tmp_path, content):
    MemmapDataset(tmp_path, max_size=4).extend(_rows(3))
    (tmp_path / "dataset.json").write_text(content)
    with pytest.raises(ValueError, match="dataset.json"):
        MemmapDataset.open(tmp_path)


def test_rows_without_their_data_are_a_clear_error(tmp_path):
    import shutil

    MemmapDataset(tmp_path, max_size=4).extend(_rows(3))
    shutil.rmtree(tmp_path / "data")
    with pytest.raises(ValueError, match="3 rows"):
        MemmapDataset.open(tmp_path)


def test_metadata_writes_are_atomic(tmp_path, monkeypatch):
    """A kill while dataset.json is written leaves the previous, complete file."""
    import os

    ds = MemmapDataset(tmp_path, max_size=10, metadata={"k": 1})
    ds.extend(_rows(2))
    good = (tmp_path / "dataset.json").read_text()

    def killed(src, dst):
        raise KeyboardInterrupt("killed between the temporary write and the rename")

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        ds.extend(_rows(2, start=2))
    monkeypatch.undo()
    assert (tmp_path / "dataset.json").read_text() == good
    assert len(MemmapDataset.open(tmp_path)) == 2


# ------------------------------------------------------------------ collectors: open or build
def test_collect_frames_rebuilds_a_corrupt_dataset_with_a_message(tmp_path, capsys):
    import json

    from trl_staterep.data import collect_frames

    kw = dict(image_size=16, episode_steps=5, progress=False)
    ref = collect_frames(tmp_path / "ref", "PointMassPush", 12, **kw)
    for state in ("garbage_sidecar", "partial_rows_without_data_meta"):
        path = tmp_path / state
        collect_frames(path, "PointMassPush", 12, **kw)
        if state == "garbage_sidecar":
            (path / "dataset.json").write_text("")
        else:
            info = json.loads((path / "dataset.json").read_text())
            info["len"], info["complete"] = 6, False
            (path / "dataset.json").write_text(json.dumps(info))
            (path / "data" / "meta.json").unlink()
        capsys.readouterr()
        ds = collect_frames(path, "PointMassPush", 12, **kw)
        assert "generating it again" in capsys.readouterr().err
        assert torch.equal(ds.data["pixels"], ref.data["pixels"]) and ds.metadata["complete"]
    # A complete dataset with a damaged file is an error naming it, never replaced silently.
    path = tmp_path / "damaged"
    collect_frames(path, "PointMassPush", 12, **kw)
    with open(path / "data" / "state.memmap", "r+b") as f:
        f.truncate(8)
    with pytest.raises(ValueError, match="state.memmap"):
        collect_frames(path, "PointMassPush", 12, **kw)


def test_collect_frames_resumes_a_kill_inside_the_first_write(tmp_path):
    import json

    from trl_staterep.data import collect_frames

    kw = dict(image_size=16, episode_steps=5, progress=False)
    ref = collect_frames(tmp_path / "ref", "PointMassPush", 12, **kw)
    path = tmp_path / "killed"
    collect_frames(path, "PointMassPush", 12, **kw)
    info = json.loads((path / "dataset.json").read_text())
    info["len"], info["metadata"]["episodes"], info["complete"] = 0, 0, False
    (path / "dataset.json").write_text(json.dumps(info))
    (path / "data" / "meta.json").write_text("")  # killed while tensordict wrote it
    ds = collect_frames(path, "PointMassPush", 12, **kw)
    assert len(ds) == 12 and torch.equal(ds.data["pixels"], ref.data["pixels"])


def test_half_made_pair_dataset_is_rendered_again(tmp_path, capsys):
    import json

    from trl_staterep.data import box_stacking_pairs

    ref = box_stacking_pairs(tmp_path / "ref", "D_f", 4, image_size=16, progress=False)
    path = tmp_path / "p"
    box_stacking_pairs(path, "D_f", 4, image_size=16, progress=False)
    info = json.loads((path / "dataset.json").read_text())
    (path / "dataset.json").write_text(json.dumps({**info, "complete": False}))
    (path / "image1.memmap").write_bytes(b"")
    capsys.readouterr()
    td = box_stacking_pairs(path, "D_f", 4, image_size=16, progress=False)
    assert "half-made" in capsys.readouterr().err
    assert torch.equal(td["image1"], ref["image1"])


def test_truncated_trajectory_and_pair_files_are_errors_naming_the_file(tmp_path):
    from trl_staterep.data import point_mass_trajectories
    from trl_staterep.data.box_stacking import box_stacking_pairs, load_box_stacking_dataset
    from trl_staterep.data.expert import load_expert_trajectories

    point_mass_trajectories(tmp_path / "t", 1, image_size=8, progress=False)
    box_stacking_pairs(tmp_path / "p", "D_f", 3, image_size=16, progress=False)
    for folder, name, load in (
        ("t", "pixels.memmap", load_expert_trajectories),
        ("p", "image2.memmap", load_box_stacking_dataset),
    ):
        file = tmp_path / folder / name
        with open(file, "r+b") as f:
            f.truncate(10)
        with pytest.raises(ValueError, match=name):
            load(tmp_path / folder)
        assert file.stat().st_size == 10


def test_datasets_written_by_old_code_still_open(tmp_path):
    """Formats are unchanged: a dataset laid out as older code wrote it (no new files) opens."""
    import json

    from trl_staterep.data import collect_frames, open_complete_dataset

    path = tmp_path / "old"
    ds = MemmapDataset(path, max_size=4, metadata={"kind": "frames", "policy": "ppo"})
    ds.extend(_rows(4))
    ds.metadata["complete"] = True
    # Exactly the bytes of the old writer (json.dumps(indent=2, sort_keys=True)).
    old = {
        "len": 4,
        "max_size": 4,
        "metadata": {"complete": True, "kind": "frames", "policy": "ppo"},
    }
    (path / "dataset.json").write_text(json.dumps(old, indent=2, sort_keys=True))
    assert len(open_complete_dataset(path)) == 4
    with pytest.raises(ValueError, match="other parameters"):
        collect_frames(path, "PointMassPush", 4, progress=False)


# -------------------------------------------------------------- PPO frames: resume after a kill
class _Killed(Exception):
    pass


def test_ppo_frame_sink_resume_keeps_only_checkpointed_batches(tmp_path):
    """A kill after the sink flushed batch 3 but before its checkpoint (every 2 batches)."""
    from trl_staterep.data import FrameSink
    from trl_staterep.rl.envs import PPOEnvFactory
    from trl_staterep.rl.models import make_ppo_models
    from trl_staterep.rl.ppo import load_ppo_checkpoint, train_ppo

    def env_fn():
        return PPOEnvFactory("PointMassPush", image_size=16, env_kwargs={"max_episode_steps": 8})()

    cfg = {
        "total_frames": 128,
        "frames_per_batch": 32,
        "minibatch_size": 32,
        "epochs": 1,
        "checkpoint_every": 2,
    }
    ckpt_dir = tmp_path / "frames_ppo"
    ckpt = ckpt_dir / "ppo_last.pt"
    frames = tmp_path / "frames"
    seen: list[torch.Tensor] = []

    sink = FrameSink(frames, max_frames=128, checkpoint=ckpt)

    def killed_after_third_flush(batch):
        sink(batch)
        seen.append(batch["pixels"].reshape(-1, 16, 16, 3).clone())
        if len(seen) == 3:
            raise _Killed

    m = make_ppo_models(env_fn(), "mlp")
    with pytest.raises(_Killed):
        train_ppo(
            env_fn,
            m.actor,
            m.critic,
            cfg,
            checkpoint_dir=ckpt_dir,
            on_batch=killed_after_third_flush,
            progress=False,
        )
    assert len(MemmapDataset.open(frames)) == 96 and load_ppo_checkpoint(ckpt)["frames"] == 64

    resumed = FrameSink(frames, max_frames=128, checkpoint=ckpt)
    assert len(resumed.dataset) == 64  # the batch the checkpoint never saw is dropped
    again: list[torch.Tensor] = []

    def record(batch):
        resumed(batch)
        again.append(batch["pixels"].reshape(-1, 16, 16, 3).clone())

    m = make_ppo_models(env_fn(), "mlp")
    train_ppo(
        env_fn,
        m.actor,
        m.critic,
        cfg,
        checkpoint_dir=ckpt_dir,
        resume=True,
        on_batch=record,
        progress=False,
    )
    ds = resumed.finish()
    assert len(again) == 2 and len(ds) == 128 and ds.metadata["complete"]
    # Every stored frame comes from exactly one batch the final checkpoint counts.
    assert torch.equal(ds.data["pixels"][:64], torch.cat(seen[:2]))
    assert torch.equal(ds.data["pixels"][64:], torch.cat(again))
    assert load_ppo_checkpoint(ckpt)["frames"] == 128


def test_frame_sink_without_a_checkpoint_starts_afresh_and_refuses_a_short_dataset(tmp_path):
    from trl_staterep.data import FrameSink
    from trl_staterep.data.store import DatasetError

    batch = TensorDict({"pixels": torch.ones(2, 4, 8, 8, 3, dtype=torch.uint8)}, [2, 4])
    sink = FrameSink(tmp_path / "f", max_frames=20, checkpoint=tmp_path / "none.pt")
    sink(batch)
    # No PPO checkpoint yet: the PPO run starts from frame 0, so must the frames.
    assert (
        len(FrameSink(tmp_path / "f", max_frames=20, checkpoint=tmp_path / "none.pt").dataset) == 0
    )

    import trl_staterep.data.frames as frames_mod

    sink = FrameSink(tmp_path / "g", max_frames=20)
    sink(batch)
    original = frames_mod._checkpoint_frames
    try:
        frames_mod._checkpoint_frames = lambda path: 16
        with pytest.raises(DatasetError, match="counts 16 frames"):
            FrameSink(tmp_path / "g", max_frames=20, checkpoint=tmp_path / "x.pt")
    finally:
        frames_mod._checkpoint_frames = original


def test_old_import_paths_re_export_the_data_collectors():
    import trl_staterep.data as data
    import trl_staterep.rl.frames as rl_frames
    import trl_staterep.training as training
    import trl_staterep.training.datasets as training_datasets

    for name in ("collect_frames", "point_mass_trajectories", "box_stacking_pairs"):
        assert getattr(training, name) is getattr(data, name)
        assert getattr(training_datasets, name) is getattr(data, name)
    for name in ("FrameSink", "open_complete_dataset", "collect_frames"):
        assert getattr(rl_frames, name) is getattr(data, name)


def test_killed_expert_collection_does_not_load_as_trajectories(tmp_path, monkeypatch):
    # A collection that dies after preallocating its files leaves zero-filled rows; loading
    # them must be an error naming the folder, not a dataset of blank trajectories.
    import trl_staterep.data.expert as expert
    from trl_staterep.data.store import DatasetError, read_sidecar

    run_episode = expert._run_episode

    def dies_in_the_pixel_pass(env, policy, seed, max_steps, render=False):
        if render and seed > 0:  # the second rendered episode: files exist, row 1 unwritten
            raise KeyboardInterrupt
        return run_episode(env, policy, seed, max_steps, render=render)

    monkeypatch.setattr(expert, "_run_episode", dies_in_the_pixel_pass)
    with pytest.raises(KeyboardInterrupt):
        expert.collect_expert_trajectories(2, image_size=8, path=tmp_path / "d", progress=False)
    assert read_sidecar(tmp_path / "d").complete is False
    with pytest.raises(DatasetError, match=r"did not finish.*Delete the folder"):
        expert.load_expert_trajectories(tmp_path / "d")
    monkeypatch.setattr(expert, "_run_episode", run_episode)
    expert.collect_expert_trajectories(1, image_size=8, path=tmp_path / "ok", progress=False)
    assert read_sidecar(tmp_path / "ok").complete is True
    assert expert.load_expert_trajectories(tmp_path / "ok")["length"].shape == (1,)


# ------------------------------------------------- session 19: known answers for data/ mutants
def test_collect_frames_episode_and_step_columns_and_a_one_row_last_episode(tmp_path):
    # episode_steps=2: every episode is its reset frame plus two steps (3 rows), and 7 frames
    # leave a last episode of one row. Frame t of episode k is the image of reset(seed=k)
    # after t actions, rendered here independently for the first frame of each episode.
    import gymnasium as gym

    from trl_staterep.data import collect_frames

    ds = collect_frames(
        tmp_path / "f", "PointMassPush", 7, image_size=16, episode_steps=2, progress=False
    )
    assert len(ds) == 7 and ds.metadata["episodes"] == 3 and ds.metadata["complete"]
    assert ds.data["episode"][:7].tolist() == [0, 0, 0, 1, 1, 1, 2]
    assert ds.data["step"][:7].tolist() == [0, 1, 2, 0, 1, 2, 0]
    env = gym.make("trl_staterep/PointMassPush-v0", render_mode="rgb_array", image_size=16)
    try:
        for row, seed in ((0, 0), (3, 1), (6, 2)):
            obs, _ = env.reset(seed=seed)
            assert np.array_equal(ds.data["pixels"][row].numpy(), env.render()), row
            assert np.array_equal(ds.data["state"][row].numpy(), obs["observation"]), row
    finally:
        env.close()
    one = collect_frames(tmp_path / "one", "PointMassPush", 1, image_size=16, progress=False)
    assert len(one) == 1 and one.data["step"][:1].tolist() == [0]


def test_collect_frames_refuses_a_policy_the_env_does_not_have(tmp_path):
    from trl_staterep.data import collect_frames

    with pytest.raises(ValueError, match=r"policy='scripted' exists for KukaGrasp only"):
        collect_frames(tmp_path / "a", "PointMassPush", 4, policy="scripted", progress=False)
    with pytest.raises(ValueError, match=r"policy='expert' exists for PointMassPush only"):
        collect_frames(tmp_path / "b", "KukaGrasp", 4, policy="expert", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_collect_frames_stores_kuka_object_ids_as_the_env_reports_them(tmp_path):
    import gymnasium as gym

    from trl_staterep.data import collect_frames

    kw = {"num_objects": 2, "object_mask": True}
    ds = collect_frames(
        tmp_path / "k",
        "KukaGrasp",
        2,
        image_size=16,
        episode_steps=3,
        env_kwargs=kw,
        progress=False,
    )
    ids = ds.data["object_ids"][:2]
    assert ids.shape == (2, 16, 16) and ids.dtype == torch.uint8
    env = gym.make("trl_staterep/KukaGrasp-v0", render_mode="rgb_array", image_size=16, **kw)
    try:
        _, info = env.reset(seed=0)
        assert np.array_equal(ids[0].numpy(), np.asarray(info["object_ids"], np.uint8))
    finally:
        env.close()


def test_frame_sink_and_expert_collection_refuse_sizes_below_one(tmp_path):
    from trl_staterep.data import FrameSink
    from trl_staterep.data.expert import ScriptedPusher, collect_expert_trajectories

    with pytest.raises(ValueError, match="max_frames must be an int >= 1, got 0"):
        FrameSink(tmp_path / "s", max_frames=0)
    with pytest.raises(ValueError, match="max_steps must be an int >= 1, got 0"):
        collect_expert_trajectories(1, image_size=8, max_steps=0, progress=False)
    with pytest.raises(ValueError, match="clearance must be a finite number >= 0, got -1"):
        ScriptedPusher(clearance=-1)


def test_trajectory_window_sampler_batch_and_default_seed():
    # sample(B) is a TensorDict of batch [B]; the default seed is 0 (documented), so a
    # sampler built without one draws the windows a seed=0 sampler draws.
    n, T = 3, 12
    td = TensorDict(
        {"observation": torch.randn(n, T, 2), "mask": torch.ones(n, T, dtype=torch.bool)},
        [n, T],
    )
    default = TrajectoryWindowSampler(td, num_intermediate=2).sample(6)
    seeded = TrajectoryWindowSampler(td, num_intermediate=2, seed=0).sample(6)
    assert default.batch_size == (6,) and default["frame_index"].batch_size == (6,)
    for key in ("trajectory", "start", "goal", "intermediate"):
        assert torch.equal(default["frame_index", key], seeded["frame_index", key]), key


def test_trajectory_frames_has_the_mask_batch():
    from trl_staterep.data.expert import trajectory_frames

    td = TensorDict(
        {
            "pixels": torch.zeros(2, 5, 4, 4, 3, dtype=torch.uint8),
            "mask": torch.ones(2, 5, dtype=torch.bool),
            "desired_goal": torch.zeros(2, 2),  # per trajectory: not a frame entry
        },
        [2],
    )
    frames = trajectory_frames(td)
    assert frames.batch_size == (2, 5) and set(frames.keys()) == {"pixels", "mask"}
