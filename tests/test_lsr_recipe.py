"""recipes/lsr_box_stacking.py: write-up 002's study from data to the results table.

Tiny sizes: 40 training / 30 holdout pairs at 32 px (the Siamese net's smallest input), one
epoch, 30 holdout plans. The figures of such runs mean nothing; the tests check what the
recipe promises: every stage's files, the table's arithmetic, reuse of finished cells, an
exact resume after a kill, and refusals with a message naming what to change.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from tests.helpers import load_script

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "lsr_box_stacking.py"
CONFIG_DIR = REPO / "recipes" / "configs" / "lsr_box_stacking"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _recipe():
    return load_script("recipes/lsr_box_stacking.py", "lsr_box_stacking_recipe")


lsr = _recipe()


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return compose(config_name="config", overrides=overrides)


def _tiny(out: Path, data_root: Path, *extra: str):
    return _compose(
        [
            "preset=quick",
            "logger=csv",
            f"out_dir={out}",
            f"data.root={data_root}",
            "data.size=40",
            "data.holdout_size=30",
            "datasets=D_f",
            "seeds=0",
            "models=[pca,vae_a,siamese]",
            "model.vae.epochs=2",
            "model.vae_a.epochs=2",
            "model.siamese.epochs=1",
            "train.batch_size=16",
            "train.keep_checkpoints=2",
            "eval.n_pairs=30",
            "eval.tsne_points=40",
            "eval.tsne_iter=250",
            "eval.silhouette_sample_size=60",
            "progress=false",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny run (pca, vae, vae_a, siamese on D_f, seed 0) and its config."""
    root = tmp_path_factory.mktemp("lsr")
    cfg = _tiny(root / "run", root / "datasets")
    summary = lsr.run(cfg, root / "run")
    return root, summary


# ----------------------------------------------------------------------------- the summariser


def _cell(model, dataset, seed, **metrics):
    return {"spec": {"model": model, "dataset": dataset, "seed": seed}, "metrics": metrics}


def test_summarise_mean_and_sample_spread_over_seeds():
    vals = [100.0, 90.0, 95.5]
    cells = [
        _cell("siamese", "D_m", s, paths_all_pct=v, n_clusters=12.0 + s)
        for s, v in zip((2, 0, 1), vals, strict=True)
    ]
    cells.append(_cell("vae_a", "D_f", 0, paths_all_pct=50.0, n_clusters=float("nan")))
    rows = lsr.summarise(cells)
    # Datasets in D_f, D_l, D_r, D_m order, models in the recipe's order.
    assert [(r["model"], r["dataset"]) for r in rows] == [("vae_a", "D_f"), ("siamese", "D_m")]
    sia = rows[1]
    assert sia["seeds"] == [0, 1, 2]
    assert sia["mean"]["paths_all_pct"] == pytest.approx(np.mean(vals))
    assert sia["std"]["paths_all_pct"] == pytest.approx(np.std(vals, ddof=1))
    assert sia["mean"]["n_clusters"] == pytest.approx(13.0)
    assert sia["writeup"] == {
        "n_clusters": 25,
        "homogeneity": 0.95,
        "n_edges": 64,
        "edge_correctness": 0.88,
        "paths_all_pct": 49.47,
        "paths_any_pct": 52.6,
    }
    # One seed: no spread; a NaN-only metric stays NaN rather than failing.
    assert math.isnan(rows[0]["std"]["paths_all_pct"])
    assert math.isnan(rows[0]["mean"]["n_clusters"])


def test_format_table_puts_the_writeup_row_under_ours():
    rows = lsr.summarise(
        [
            _cell("vae", "D_l", 0, n_clusters=40.0, paths_all_pct=10.0),
            _cell("vae", "D_l", 1, n_clusters=44.0, paths_all_pct=14.0),
            _cell("pixels", "D_l", 0, n_clusters=3.0),
        ]
    )
    cols = (lsr.TABLE_COLUMNS[0], lsr.TABLE_COLUMNS[4])
    lines = lsr.format_table(rows, columns=cols).splitlines()
    assert lines[0] == "| model | dataset | seeds | clusters | % all |"
    assert lines[2] == "| pixels | D_l | 0 | 3.0 | - |"
    spread = np.std([40.0, 44.0], ddof=1)
    assert (
        lines[3]
        == f"| vae | D_l | 0,1 | 42.0 ± {spread:.1f} | 12.0 ± {np.std([10, 14], ddof=1):.1f} |"
    )
    assert lines[4] == "| *write-up beta-VAE* | D_l | 1 | 41 | 10.1 |"
    assert len(lines) == 5  # no write-up row for a baseline


# ----------------------------------------------------------------------------- config


def test_scaled_objective_lays_the_writeup_schedules_over_the_epochs():
    cfg = _compose([])
    obj = lsr.scaled_objective(cfg.model.vae_a)
    assert cfg.model.vae_a.epochs == 10
    assert obj["beta"] == {"kind": "linear", "start": 0.0, "end": 1.5, "steps": 9}
    # 10 % warm-up at gamma 0 (write-up: 50 of 500 epochs), then 40 -> 100 over the rest.
    assert (obj["gamma"]["delay"], obj["gamma"]["steps"]) == (1, 8)
    assert (obj["gamma"]["start"], obj["gamma"]["end"], obj["gamma"]["before"]) == (40, 100, 0)
    # Epoch e trains at schedule step e: the values each epoch trains at, first to last. The
    # last epoch trains at the written end values (it trained at beta 1.35 and gamma 93.3
    # before session 18: the ramps had one step too many).
    from trl_staterep.objectives.schedules import make_schedule

    beta, gamma = make_schedule(obj["beta"]), make_schedule(obj["gamma"])
    np.testing.assert_allclose([beta(e) for e in range(10)], np.linspace(0.0, 1.5, 10))
    np.testing.assert_allclose([gamma(e) for e in range(10)], [0.0, *np.linspace(40, 100, 9)])
    one = lsr.scaled_objective({**OmegaConf.to_container(cfg.model.vae_a), "epochs": 1})
    assert make_schedule(one["beta"])(0) == 1.5 and make_schedule(one["gamma"])(0) == 100
    assert obj["margin"] == "auto" and obj["distance"] == "l1" and obj["on"] == "mean"
    assert obj["encoder"]["latent_dim"] == 12
    explicit = lsr.scaled_objective({"epochs": 4, "objective": {"gamma": {"delay": 3, "steps": 7}}})
    assert explicit["gamma"] == {"delay": 3, "steps": 7}
    sia = lsr.scaled_objective(_compose([]).model.siamese)
    # Since session 10: the follow-up code's form (normalised embedding, Hadsell, margin 1) on
    # the write-up's layers with ceil pooling and a linear FC (results/lsr_box_stacking.md).
    assert (sia["loss"], sia["form"], sia["margin"]) == ("contrastive", "hadsell", 1.0)
    enc = sia["encoder"]
    assert (enc["pool"], enc["output_activation"], enc["normalize"]) == ("ceil", "none", True)


def test_selection_orders_models_and_adds_the_beta_vae_for_d_m(capsys):
    cfg = _compose(["models=[siamese,vae_a,pixels]", "datasets=D_m", "seeds=[2,0]"])
    models, datasets, seeds = lsr.selection(cfg)
    assert models == ["pixels", "vae", "vae_a", "siamese"]
    assert "adding model vae" in capsys.readouterr().out
    assert (datasets, seeds) == (["D_m"], [2, 0])
    assert lsr.selection(_compose(["models=vae_a", "model.vae_a.objective.margin=14.7"]))[0] == [
        "vae_a"
    ]
    with pytest.raises(ValueError, match="models"):
        lsr.selection(_compose(["models=[vae,beta_vae]"]))
    with pytest.raises(ValueError, match="datasets"):
        lsr.selection(_compose(["datasets=[D_x]"]))
    with pytest.raises(ValueError, match="seeds"):
        lsr.selection(_compose(["seeds=[-1]"]))


def test_default_config_is_the_writeup_study():
    cfg = _compose([])
    assert list(cfg.models) == ["pixels", "pca", "ae", "vae", "vae_a", "siamese"]
    assert list(cfg.datasets) == ["D_f", "D_l", "D_r", "D_m"]
    assert list(cfg.seeds) == [0, 1, 2]
    assert (cfg.data.size, cfg.data.holdout_size) == (2500, 2500)
    assert cfg.roadmap.min_cluster_size == 5 and cfg.eval.n_pairs == 1000
    for m in ("ae", "vae", "vae_a", "siamese"):
        assert cfg.model[m].objective.encoder.latent_dim == 12
    assert cfg.model.pca.latent_dim == 12


def test_siamese_default_and_the_writeup_net_build():
    """The default Siamese gives unit-norm signed codes; the write-up's net and eq. 5 are one
    override line away (the rows of sessions 6-9)."""
    from trl_staterep.modules import build_encoder

    x = torch.rand(4, 3, 64, 64)
    enc = build_encoder({**_compose([]).model.siamese.objective.encoder, "image_size": 64})
    z = enc(x)
    assert z.shape == (4, 12) and torch.allclose(z.norm(dim=-1), torch.ones(4), atol=1e-5)
    writeup = _compose(
        [
            "model.siamese.objective.encoder.pool=flatten",
            "model.siamese.objective.encoder.output_activation=relu",
            "model.siamese.objective.encoder.normalize=false",
            "model.siamese.objective.form=writeup",
            "model.siamese.objective.margin=0.5",
        ]
    ).model.siamese.objective
    enc = build_encoder({**writeup.encoder, "image_size": 64})
    assert enc.trunk.out_features == 64 * 3 * 3 and (enc(x) >= 0).all()
    assert (writeup.form, writeup.margin) == ("writeup", 0.5)
    # ... or one config choice: model/siamese_writeup.yaml holds exactly those settings.
    chosen = _compose(["model@model.siamese=siamese_writeup"]).model.siamese.objective
    assert OmegaConf.to_container(chosen) == OmegaConf.to_container(writeup)


# ----------------------------------------------------------------------------- end to end


def test_tiny_run_writes_every_stage(tiny_run):
    root, summary = tiny_run
    cells = root / "run" / "cells"
    names = ["pca-D_f-seed0", "vae-D_f-seed0", "vae_a-D_f-seed0", "siamese-D_f-seed0"]
    assert sorted(summary["ran"]) == sorted(names) and summary["reused"] == []
    for name in names:
        cell = json.loads((cells / name / "metrics.json").read_text())
        m = cell["metrics"]
        assert cell["spec"]["model"] == name.split("-")[0]
        assert float(m["n_clusters"]).is_integer() and float(m["n_edges"]).is_integer()
        for k in ("paths_all_pct", "paths_any_pct", "exec_all_pct", "exec_any_pct"):
            assert 0.0 <= m[k] <= 100.0
        assert m["paths_all_pct"] <= m["paths_any_pct"] and m["exec_all_pct"] <= m["exec_any_pct"]
        for png in ("tsne.png", "roadmap.png"):
            assert (cells / name / png).read_bytes()[:8] == PNG_MAGIC
        assert (cells / name / "roadmap.npz").exists()
    assert m["latent_dim"] == 12.0
    # VAE-A's d_m was measured on the beta-VAE cell of the same dataset and seed.
    vae_a = json.loads((cells / "vae_a-D_f-seed0" / "metrics.json").read_text())
    assert vae_a["train"]["margin"] > 0 and vae_a["train"]["epochs"] == 2
    assert (cells / "vae-D_f-seed0" / "train" / "encoder.pt").exists()
    # The report: one row per model, the write-up's rows beside ours; PNGs in the run's media.
    report = (root / "run" / "report.md").read_text()
    assert "| vae_a | D_f | 0 |" in report and "*write-up VAE-A* | D_f | 1 | 12 | 1 | 24" in report
    assert [r["model"] for r in summary["table"]] == ["pca", "vae", "vae_a", "siamese"]
    media = {p.name.rsplit("_", 1)[0] for p in (root / "run" / "media").glob("*.png")}
    assert {"tsne_siamese-D_f-seed0", "roadmap_pca-D_f-seed0"} <= media
    assert (root / "datasets" / "box_stacking_D_f_32px_30_seed0_holdout").is_dir()


def _csv_rows(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """The run folder's logged scalars: ``{"<exp>:<key>": [(step, value), ...]}``."""
    out = {}
    for path in sorted((run_dir / "csv").glob("*/scalars/**/*.csv")):
        exp = path.relative_to(run_dir / "csv").parts[0]
        key = path.relative_to(run_dir / "csv" / exp / "scalars").with_suffix("").as_posix()
        rows = [ln.split(",") for ln in path.read_text().splitlines() if ln.strip()]
        out[f"{exp}:{key}"] = [(int(a), float(b)) for a, b in rows]
    return out


def _assert_csv_matches_summary(run_dir: Path) -> None:
    """One row per cell of summary.json (one step each), and no other rows."""
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = {k: v for k, v in _csv_rows(run_dir).items() if v}
    names = list(summary["cells"])
    (seed_key,) = [k for k in rows if k.endswith(":lsr/seed")]
    assert sorted(step for step, _ in rows[seed_key]) == list(range(len(names)))
    steps = []
    for name, metrics in summary["cells"].items():
        model, dataset, seed = name.split("-")
        key = seed_key.replace("lsr/seed", f"lsr/{model}/{dataset}/n_clusters")
        ((step, value),) = rows[key]
        assert value == pytest.approx(metrics["n_clusters"])
        assert (step, float(seed.removeprefix("seed"))) in rows[seed_key]
        steps.append(step)
    assert sorted(steps) == list(range(len(names)))
    prefixes = tuple(f":lsr/{n.split('-')[0]}/{n.split('-')[1]}/" for n in names)
    assert all(k == seed_key or any(p in k for p in prefixes) for k in rows)


def test_finished_cells_are_reused_and_other_settings_refused(tiny_run):
    root, first = tiny_run
    _assert_csv_matches_summary(root / "run")
    again = lsr.run(_tiny(root / "run", root / "datasets"), root / "run")
    assert again["ran"] == [] and len(again["reused"]) == 4
    assert again["cells"] == first["cells"]
    # Audit 20: the rerun appended its scalars to the first run's at the same steps (a plain
    # rerun doubled every CSV); the folder's records are now the last run's, CSVs included.
    _assert_csv_matches_summary(root / "run")
    records = {p: p.read_bytes() for p in (root / "run").glob("*/**/*") if p.is_file()}
    records = {p: b for p, b in records.items() if "cells" not in p.parts}
    with pytest.raises(ValueError, match=r"eval\.n_pairs: cell 30, requested 31.*run_name"):
        lsr.run(_tiny(root / "run", root / "datasets", "eval.n_pairs=31"), root / "run")
    # refused before anything was cleared or written
    assert {p: p.read_bytes() for p in records} == records
    assert (root / "run" / "summary.json").is_file()
    # a run of fewer cells into the folder: its CSVs hold those cells only
    fewer = lsr.run(_tiny(root / "run", root / "datasets", "models=[pca]"), root / "run")
    assert list(fewer["cells"]) == ["pca-D_f-seed0"] and fewer["ran"] == []
    _assert_csv_matches_summary(root / "run")
    assert not any(k.endswith("lsr/vae/D_f/n_clusters") for k in _csv_rows(root / "run"))


def test_report_only_tabulates_finished_cells_and_names_the_rest(tiny_run):
    root, first = tiny_run
    # Seed 1 was never run; the Siamese cell was made with 1 epoch, this config asks for 3.
    cfg = _tiny(
        root / "run",
        root / "datasets",
        "report_only=true",
        "seeds=[0,1]",
        "model.siamese.epochs=3",
        "logger=none",
    )
    summary = lsr.run(cfg, root / "report")
    assert summary["ran"] == [] and sorted(summary["cells"]) == sorted(first["cells"])
    assert summary["cells"] == first["cells"]
    assert summary["missing"] == [f"{m}-D_f-seed1" for m in ("pca", "vae", "vae_a", "siamese")]
    assert list(summary["stale"]) == ["siamese-D_f-seed0"]
    assert summary["stale"]["siamese-D_f-seed0"] == ["config.epochs: cell 1, requested 3"]
    report = (root / "report" / "report.md").read_text()
    assert "| siamese | D_f | 0 |" in report and "Not finished (4" in report
    assert "- siamese-D_f-seed0: config.epochs: cell 1, requested 3" in report
    # Nothing was rendered or trained: no seed-1 cell folder appeared.
    assert not (root / "run" / "cells" / "pca-D_f-seed1").exists()
    with pytest.raises(FileNotFoundError, match="report_only=true: no finished cell"):
        lsr.run(_tiny(root / "run", root / "datasets", "report_only=true", "seeds=7"), root / "r2")


def test_a_killed_cell_resumes_to_the_same_figures(tiny_run):
    root, first = tiny_run
    cell = root / "run" / "cells" / "vae_a-D_f-seed0"
    # A kill after epoch 1 of 2: no metrics.json, no final encoder, only the epoch-1 checkpoint.
    (cell / "metrics.json").unlink()
    (cell / "train" / "encoder.pt").unlink()
    for f in (cell / "train" / "checkpoints").glob("epoch_0002.*"):
        f.unlink()
    cfg = _tiny(root / "run", root / "datasets")
    with pytest.raises(FileExistsError, match="resume=true"):
        lsr.run(cfg, root / "run")
    resumed = lsr.run(_tiny(root / "run", root / "datasets", "resume=true"), root / "run")
    assert resumed["ran"] == ["vae_a-D_f-seed0"]
    train = json.loads((cell / "metrics.json").read_text())["train"]
    assert train["resumed_from"].endswith("epoch_0001.pt") and train["epochs"] == 2
    keys = [k for k in first["cells"]["vae_a-D_f-seed0"] if not k.startswith("time_")]
    for k in keys:
        a, b = first["cells"]["vae_a-D_f-seed0"][k], resumed["cells"]["vae_a-D_f-seed0"][k]
        # summary.json writes a non-finite number as null (bare NaN is not JSON)
        assert (a is None and b is None) or a == pytest.approx(b, rel=1e-6), k


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("model.siamese.objective.margin=-1", r"model\.siamese\.objective\.margin must be a num"),
        ("model.vae_a.objective.margin=autoo", r"model\.vae_a\.objective\.margin must be a num"),
        ("model.vae.objective.beta=-1", r"model\.vae\.objective\.beta must be a finite"),
        ("model.vae_a.objective.distance=l3", r"model\.vae_a\.objective\.distance must be one"),
        ("model.siamese.objective.form=x", r"model\.siamese\.objective\.form must be one of"),
    ],
)
def test_a_bad_loss_option_is_refused_before_any_dataset_or_cell(
    override, match, tmp_path, monkeypatch
):
    """Audit 22: a loss option the loss refuses (``margin=-1``) passed the config check and
    was refused by make_loss when its cell's turn came, after the datasets were rendered and
    the earlier cells trained, naming ``margin``, not the key."""

    def stage_data(*args, **kwargs):
        raise RuntimeError("the data stage started")

    monkeypatch.setattr(lsr, "stage_data", stage_data)
    cfg = _tiny(tmp_path / "run", tmp_path / "datasets", override)
    with pytest.raises(ValueError, match=rf"^lsr_box_stacking: {match}"):
        lsr.run(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "cells").exists() and not (tmp_path / "datasets").exists()


def test_a_refused_rerun_puts_back_the_hydra_files(tiny_run):
    """Audit 22: a rerun refused for a cell made with other settings left .hydra/config.yaml
    and overrides.yaml rewritten (by Hydra, before the recipe starts) with the refused values,
    beside the accepted run's summary.json, report.md and cells."""
    root, _ = tiny_run
    run_dir = root / "hydra_rerun"  # out_dir stays root / "run": its cells are reused
    hydra = run_dir / ".hydra"
    hydra.mkdir(parents=True)
    names = ("config.yaml", "hydra.yaml", "overrides.yaml")
    for name in names:
        (hydra / name).write_text(f"accepted {name}\n")
    lsr.run(_tiny(root / "run", root / "datasets"), run_dir)  # accepted: all cells reused
    before = {n: (hydra / n).read_bytes() for n in names}
    summary = (run_dir / "summary.json").read_bytes()
    for name in names:  # what Hydra writes for the refused call below
        (hydra / name).write_text(f"refused {name}\n")
    with pytest.raises(ValueError, match="made with other settings") as refused:
        lsr.run(_tiny(root / "run", root / "datasets", "eval.n_pairs=31"), run_dir)
    assert {n: (hydra / n).read_bytes() for n in names} == before
    assert ".hydra/*.yaml were put back" in "".join(getattr(refused.value, "__notes__", []))
    assert (run_dir / "summary.json").read_bytes() == summary
    # a bad value refused by the config check puts them back too
    (hydra / "config.yaml").write_text("refused\n")
    with pytest.raises(ValueError, match="model.siamese.objective.margin"):
        lsr.run(_tiny(root / "run", root / "datasets", "model.siamese.objective.margin=0"), run_dir)
    assert (hydra / "config.yaml").read_bytes() == before["config.yaml"]


def test_report_only_header_states_the_tabulated_cells_settings(tiny_run):
    """Audit 22: report_only with eval.n_pairs=150 over cells made with 200 wrote "Path scores
    over 150 holdout pairs" above a table of 200-pair cells."""
    root, _ = tiny_run
    cfg = _tiny(
        root / "run",
        root / "datasets",
        "report_only=true",
        "eval.n_pairs=31",
        "data.holdout_size=35",
        "roadmap.min_cluster_size=6",
        "logger=none",
    )
    summary = lsr.run(cfg, root / "report_settings")
    assert all("eval.n_pairs: cell 30, requested 31" in diff for diff in summary["stale"].values())
    header = (root / "report_settings" / "report.md").read_text().splitlines()[2]
    assert "Path scores over 30 holdout (start, goal) pairs" in header
    assert "40 training and 30 holdout pairs" in header and "min cluster size 5." in header
    assert "31" not in header and "35" not in header and "size 6" not in header
    # cells that differ among themselves are said to
    cells = [{"spec": {"eval": {"n_pairs": n}}} for n in (200, 150, 200)]
    assert lsr._cells_setting(cells, "eval.n_pairs", 1) == "200 or 150 (the tabulated cells differ)"
    assert lsr._cells_setting([{"spec": {}}], "eval.n_pairs", 7) == "7"


@pytest.mark.slow
def test_quick_preset_end_to_end(tmp_path):
    """``preset=quick`` as a user runs it: all six models on all four datasets."""
    out = tmp_path / "quick"
    proc = subprocess.run(
        [
            sys.executable,
            str(RECIPE),
            "preset=quick",
            "logger=csv",
            "progress=false",
            f"out_dir={out}",
            f"data.root={tmp_path / 'datasets'}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["ran"]) == 24 and len(summary["table"]) == 24
    assert "*write-up Siamese* | D_m" in (out / "report.md").read_text()
