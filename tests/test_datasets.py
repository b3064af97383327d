import pytest
import torch
from tensordict import TensorDict

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler, window_indices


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


def test_overflow_and_bad_sizes_are_errors(tmp_path):
    ds = MemmapDataset(tmp_path / "a", max_size=3)
    with pytest.raises(ValueError, match="max_size"):
        ds.extend(_rows(4))
    with pytest.raises(ValueError, match="max_size"):
        MemmapDataset(tmp_path / "b", max_size=0)
    with pytest.raises(FileNotFoundError):
        MemmapDataset.open(tmp_path / "missing")


def test_window_indices_follow_algorithm_1():
    lengths = torch.tensor([12, 40, 3, 25])
    g = torch.Generator().manual_seed(0)
    idx = window_indices(lengths, batch_size=500, num_intermediate=7, endpoint_window=5, generator=g)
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
    (tmp_path / "dataset.json").write_text(json.dumps({**info, "len": 0}))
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


@pytest.mark.parametrize("content", ["", "{\"len\": 3", "[]", "{\"len\": \"x\", \"max_size\": 4}"])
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
