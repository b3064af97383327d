"""One sidecar (``dataset.json``, one format) for every dataset on disk; older ones still open."""

import json

import pytest
import torch
from tensordict import TensorDict

from trl_staterep.data import (
    FrameSink,
    box_stacking_pairs,
    collect_frames,
    dataset_status,
    point_mass_trajectories,
)
from trl_staterep.data.box_stacking import box_stacking_dataset_info, load_box_stacking_dataset
from trl_staterep.data.expert import load_expert_trajectories
from trl_staterep.data.store import (
    LEGACY_SIDECARS,
    SIDECAR,
    DatasetError,
    read_sidecar,
    upgrade_sidecar,
    write_json_atomic,
    write_sidecar,
)
from trl_staterep.data.upgrade import main


def _files(folder):
    return {p: p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))}


def _all_four(tmp_path):
    sink = FrameSink(tmp_path / "sink", max_frames=8)
    sink(TensorDict({"pixels": torch.zeros(2, 4, 8, 8, 3, dtype=torch.uint8)}, [2, 4]))
    sink.finish()
    collect_frames(
        tmp_path / "frames", "PointMassPush", 6, image_size=16, episode_steps=3, progress=False
    )
    point_mass_trajectories(tmp_path / "traj", 1, image_size=8, progress=False)
    box_stacking_pairs(tmp_path / "pairs", "D_f", 3, image_size=16, progress=False)
    return {
        "sink": "frames",
        "frames": "frames",
        "traj": "trajectories",
        "pairs": "box_stacking_pairs",
    }


def test_every_writer_writes_the_one_sidecar(tmp_path):
    for name, kind in _all_four(tmp_path).items():
        folder = tmp_path / name
        on_disk = json.loads((folder / SIDECAR).read_text())
        assert on_disk["format"] == "trl_staterep.dataset" and on_disk["version"] == 1, name
        assert on_disk["complete"] is True and on_disk["metadata"]["kind"] == kind, name
        assert "complete" not in on_disk["metadata"], name  # one marker, not two
        assert not any((folder / legacy).exists() for legacy in LEGACY_SIDECARS), name
        assert not (folder / ".incomplete").exists(), name
        assert dataset_status(folder)[0] == "complete", name


def _to_legacy_pairs(folder, complete=True):
    """The folder as the pair writer of session 7 left it: ``box_stacking.json`` only."""
    info = json.loads((folder / SIDECAR).read_text())["metadata"]
    info.pop("kind")
    legacy = {"format": "trl_staterep.box_stacking_pairs", "version": 1, **info}
    (folder / "box_stacking.json").write_text(
        json.dumps({**legacy, "complete": complete}, indent=2, sort_keys=True)
    )
    (folder / SIDECAR).unlink()


def test_legacy_pair_dataset_opens_without_writing(tmp_path):
    ref = box_stacking_pairs(tmp_path / "p", "D_f", 4, image_size=16, progress=False)
    ref_images = ref["image1"].clone()
    _to_legacy_pairs(tmp_path / "p")
    before = _files(tmp_path / "p")
    status, params = dataset_status(tmp_path / "p")
    assert status == "complete" and params["variant"] == "D_f" and params["n_pairs"] == 4
    assert read_sidecar(tmp_path / "p").legacy == "box_stacking.json"
    info = box_stacking_dataset_info(tmp_path / "p")
    assert info["complete"] is True and info["kind"] == "box_stacking_pairs"
    assert torch.equal(load_box_stacking_dataset(tmp_path / "p")["image1"], ref_images)
    again = box_stacking_pairs(tmp_path / "p", "D_f", 4, image_size=16, progress=False)
    assert torch.equal(again["image1"], ref_images)
    with pytest.raises(ValueError, match="other parameters"):
        box_stacking_pairs(tmp_path / "p", "D_f", 4, image_size=16, seed=1, progress=False)
    assert _files(tmp_path / "p") == before  # opening an old folder never rewrites it


def test_legacy_incomplete_pair_dataset_is_refused(tmp_path):
    box_stacking_pairs(tmp_path / "p", "D_f", 2, image_size=16, progress=False)
    _to_legacy_pairs(tmp_path / "p", complete=False)
    assert dataset_status(tmp_path / "p")[0] == "partial"
    with pytest.raises(ValueError, match="incomplete"):
        load_box_stacking_dataset(tmp_path / "p")


def test_legacy_trajectory_marker_and_incomplete_file(tmp_path):
    td = point_mass_trajectories(tmp_path / "t", 1, image_size=8, progress=False)
    meta = json.loads((tmp_path / "t" / SIDECAR).read_text())["metadata"]
    (tmp_path / "t" / SIDECAR).unlink()
    params = {k: meta[k] for k in ("kind", "n_trajectories", "image_size", "seed", "max_steps")}
    (tmp_path / "t" / "trl_staterep_dataset.json").write_text(json.dumps(params))
    assert dataset_status(tmp_path / "t") == ("complete", params)
    assert torch.equal(load_expert_trajectories(tmp_path / "t")["pixels"], td["pixels"])
    again = point_mass_trajectories(tmp_path / "t", 1, image_size=8, progress=False)
    assert torch.equal(again["pixels"], td["pixels"])
    (tmp_path / "t" / ".incomplete").write_text("")  # a killed collection of older code
    assert dataset_status(tmp_path / "t")[0] == "partial"
    with pytest.raises(DatasetError, match="did not finish"):
        load_expert_trajectories(tmp_path / "t")


def test_legacy_memmap_dataset_json(tmp_path):
    collect_frames(
        tmp_path / "f", "PointMassPush", 4, image_size=16, episode_steps=3, progress=False
    )
    new = json.loads((tmp_path / "f" / SIDECAR).read_text())
    for complete, flag in ((True, {"complete": True}), (False, {"complete": False}), (True, {})):
        old = {
            "len": new["len"],
            "max_size": new["max_size"],
            "metadata": {**new["metadata"], **flag},
        }
        (tmp_path / "f" / SIDECAR).write_text(json.dumps(old, indent=2, sort_keys=True))
        sidecar = read_sidecar(tmp_path / "f")
        assert sidecar.legacy == SIDECAR and sidecar.complete is complete  # {}: full = complete
        assert "complete" not in sidecar.metadata


def test_upgrade_rewrites_old_sidecars_in_the_one_format(tmp_path, capsys):
    ref = box_stacking_pairs(tmp_path / "p", "D_f", 2, image_size=16, progress=False)
    images = ref["image2"].clone()
    expected = box_stacking_dataset_info(tmp_path / "p")
    _to_legacy_pairs(tmp_path / "p")
    assert main([str(tmp_path / "p")]) == 0
    assert "upgraded" in capsys.readouterr().out
    assert not (tmp_path / "p" / "box_stacking.json").exists()
    assert read_sidecar(tmp_path / "p").legacy is None
    info = box_stacking_dataset_info(tmp_path / "p")
    assert {k: v for k, v in info.items() if k not in ("format", "version")} == expected
    assert torch.equal(load_box_stacking_dataset(tmp_path / "p")["image2"], images)
    assert upgrade_sidecar(tmp_path / "p") is False  # already current
    with pytest.raises(DatasetError, match="no dataset sidecar"):
        upgrade_sidecar(tmp_path)


@pytest.mark.parametrize(
    "payload, match",
    [
        ({"format": "someone.else", "version": 1, "complete": True, "metadata": {}}, "someone"),
        ({"format": "trl_staterep.dataset", "version": 9, "complete": True, "metadata": {}}, "9"),
        (
            {"format": "trl_staterep.dataset", "version": 1, "complete": "yes", "metadata": {}},
            "bool 'complete'",
        ),
        ([1, 2], "not a JSON object"),
    ],
)
def test_unreadable_sidecar_is_an_error_naming_it(tmp_path, payload, match):
    (tmp_path / SIDECAR).write_text(json.dumps(payload))
    with pytest.raises(DatasetError, match=match):
        read_sidecar(tmp_path)
    assert dataset_status(tmp_path)[0] == "corrupt"


def test_write_sidecar_keeps_the_marker_out_of_metadata(tmp_path):
    write_sidecar(tmp_path, complete=False, metadata={"kind": "x", "complete": True}, len=1)
    s = read_sidecar(tmp_path)
    assert s.complete is False and s.metadata == {"kind": "x"} and s.extra == {"len": 1}
    with pytest.raises(ValueError, match="format's own keys"):
        write_sidecar(tmp_path, complete=True, metadata={}, version=2)


def test_a_second_identical_call_reopens_a_dataset_whose_params_hold_a_tuple(tmp_path):
    # Session 17 audit: the sidecar's JSON turns a tuple into a list, and the list on disk
    # never equalled the tuple asked for, so the same call twice was refused (collect_frames
    # with env_kwargs={"views": ("gripper",)} on KukaGrasp, FrameSink's metadata).
    from trl_staterep.data.store import check_params

    check_params("d", {"views": ["gripper"], "n": 2}, {"views": ("gripper",)})
    meta = {"views": ("front", "side")}
    sink = FrameSink(tmp_path / "s", max_frames=4, metadata=meta)
    sink(TensorDict({"pixels": torch.zeros(4, 8, 8, 3, dtype=torch.uint8)}, [4]))
    sink.finish()
    assert len(FrameSink(tmp_path / "s", max_frames=4, metadata=meta).dataset) == 4
    with pytest.raises(ValueError, match="other parameters"):
        FrameSink(tmp_path / "s", max_frames=4, metadata={"views": ("front",)})


def test_frame_sink_refuses_a_dataset_of_another_capacity(tmp_path):
    # Session 17 audit: max_frames was ignored when the folder held a dataset already.
    sink = FrameSink(tmp_path / "s", max_frames=8)
    sink(TensorDict({"pixels": torch.zeros(8, 8, 8, 3, dtype=torch.uint8)}, [8]))
    sink.finish()
    assert len(FrameSink(tmp_path / "s", max_frames=8).dataset) == 8
    with pytest.raises(ValueError, match=r"holds up to 8 frames, asked for max_frames=100"):
        FrameSink(tmp_path / "s", max_frames=100)


def test_a_root_data_folder_shows_its_metadata_and_refuses_writes(tmp_path):
    # Session 17 audit: MemmapDataset on a pair/trajectory folder (data at the root) showed
    # empty metadata, and flush()/truncate() rewrote its sidecar so no loader opened it again.
    from trl_staterep.data import MemmapDataset

    d = tmp_path / "pairs"
    TensorDict({"x": torch.arange(6)}, [6]).memmap_(d)
    write_sidecar(d, complete=True, metadata={"kind": "box_stacking_pairs", "seed": 0})
    before = read_sidecar(d)
    ds = MemmapDataset(d)
    assert len(ds) == 6 and ds.metadata["kind"] == "box_stacking_pairs" and ds.metadata["complete"]
    for write in (ds.flush, lambda: ds.truncate(4), lambda: ds.extend(ds.data[:1])):
        with pytest.raises(DatasetError, match="read-only dataset folder"):
            write()
    assert read_sidecar(d) == before and len(MemmapDataset(d)) == 6


def test_a_user_folder_with_a_data_subfolder_is_never_taken_for_a_half_made_dataset(tmp_path):
    """A folder without a sidecar is ours to remove only if it holds nothing but memmap files
    (a kill before the first sidecar write); a user's project folder with a data/ subfolder
    used to be removed by box_stacking_pairs and MemmapDataset.extend."""
    from trl_staterep.data import MemmapDataset

    rows = TensorDict({"pixels": torch.zeros(2, 8, 8, 3, dtype=torch.uint8)}, [2])
    for name in ("pairs", "frames"):
        project = tmp_path / name
        (project / "data").mkdir(parents=True)
        (project / "data" / "results.csv").write_text("precious")
        assert dataset_status(project)[0] == "missing"
        with pytest.raises(ValueError, match="not empty and holds no dataset"):
            if name == "pairs":
                box_stacking_pairs(project, "D_f", 2, image_size=16, progress=False)
            else:
                MemmapDataset(project, max_size=2).extend(rows)
        assert (project / "data" / "results.csv").read_text() == "precious"
        assert sorted(p.name for p in project.iterdir()) == ["data"]  # nothing written there
    # Our own remains still count as half-made: memmap files and their meta.json only.
    killed = tmp_path / "killed"
    ds = MemmapDataset(killed, max_size=2)
    ds.extend(rows)
    (killed / SIDECAR).unlink()
    assert dataset_status(killed)[0] == "partial"
    again = MemmapDataset(killed, max_size=2)
    again.extend(rows)
    assert len(again) == 2
    # ...but not once a file of the user's lies beside them.
    (killed / SIDECAR).unlink()
    (killed / "notes.txt").write_text("mine")
    assert dataset_status(killed)[0] == "missing"


def test_truncating_a_reopened_complete_dataset_makes_it_partial(tmp_path):
    # Audit 19: opening put complete=True into metadata, flush() kept it and truncate() never
    # cleared it, so a truncated dataset was served as complete (collect_frames(6) returned 3).
    from trl_staterep.data import MemmapDataset

    for name in ("writer", "reopened"):
        ds = MemmapDataset(tmp_path / name, max_size=4)
        ds.extend(TensorDict({"x": torch.arange(4)}, [4]))
        assert dataset_status(tmp_path / name)[0] == "complete"
        (ds if name == "writer" else MemmapDataset.open(tmp_path / name)).truncate(2)
        assert dataset_status(tmp_path / name)[0] == "partial", name
        assert "complete" not in MemmapDataset.open(tmp_path / name).metadata
    full = MemmapDataset.open(tmp_path / "writer")
    full.extend(TensorDict({"x": torch.arange(2)}, [2]))  # full again: complete again
    assert dataset_status(tmp_path / "writer")[0] == "complete"
    full.truncate(4)  # keeps every row: still complete
    assert dataset_status(tmp_path / "writer")[0] == "complete"
    # The collector resumes a truncated dataset instead of returning it short.
    p = tmp_path / "frames"
    collect_frames(p, "PointMassPush", 6, image_size=16, episode_steps=10, progress=False)
    MemmapDataset.open(p).truncate(3)
    again = collect_frames(p, "PointMassPush", 6, image_size=16, episode_steps=10, progress=False)
    assert len(again) == 6 and dataset_status(p)[0] == "complete"


def test_upgrade_cli_reports_a_path_without_sidecar_without_a_traceback(tmp_path, capsys):
    # Audit 19: a path with no sidecar ended the command in a DatasetError traceback.
    (tmp_path / "old").mkdir()
    write_json_atomic(tmp_path / "old" / "trl_staterep_dataset.json", {"kind": "trajectories"})
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), str(tmp_path / "old")]) == 1
    out = capsys.readouterr()
    assert out.err.strip() == (
        f"python -m trl_staterep.data.upgrade: error: {tmp_path / 'empty'}: upgrade_sidecar: "
        f"{str(tmp_path / 'empty')!r} holds no dataset sidecar"
    )
    assert out.out.strip() == f"{tmp_path / 'old'}: upgraded"  # the other path is still done
    assert read_sidecar(tmp_path / "old").legacy is None
