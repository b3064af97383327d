"""The encoder training loop, its data and pictures, and recipes/train_encoder.py.

Tiny sizes throughout: 16-32 px frames rendered by our envs, a few dozen samples, 1-3 epochs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.helpers import load_script
from trl_staterep.data import box_stacking_pairs, collect_frames, point_mass_trajectories
from trl_staterep.loggers import RunLogger
from trl_staterep.modules import build_decoder, build_encoder, load_decoder, load_encoder
from trl_staterep.modules.checkpoint import read_checkpoint
from trl_staterep.objectives import (
    ActionContrastiveLoss,
    ContrastiveLoss,
    LinearisedVAELoss,
    VAELoss,
)
from trl_staterep.training import (
    FrameData,
    PairData,
    WindowData,
    describe,
    encoder_config,
    find_checkpoints,
    make_loss,
    make_training_data,
    train_encoder,
)
from trl_staterep.training.visuals import (
    interpolation_figure,
    latent_scatter_figure,
    loss_curve_figure,
    reconstruction_figure,
)

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "train_encoder.py"
# Subprocesses import this checkout's trl_staterep, not whichever one is installed.
CHECKOUT_ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
}
CONFIG_DIR = REPO / "recipes" / "configs" / "train_encoder"
ENC16 = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8}


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """48 PointMassPush frames at 16 px from random rollouts (a MemmapDataset)."""
    path = tmp_path_factory.mktemp("data") / "pm_frames"
    return collect_frames(
        path, "PointMassPush", 48, image_size=16, episode_steps=12, progress=False
    )


@pytest.fixture(scope="module")
def trajectories(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "pm_traj"
    return point_mass_trajectories(path, 4, image_size=16, progress=False)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "box"
    return box_stacking_pairs(path, "D_f", 40, image_size=32, progress=False)


def vae_loss(latent_dim: int = 4, **kwargs) -> VAELoss:
    cfg = {**ENC16, "latent_dim": latent_dim}
    return VAELoss(build_encoder(cfg), build_decoder(cfg), **kwargs)


def params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {
        k: v.detach().clone() for k, v in module.state_dict().items() if isinstance(v, torch.Tensor)
    }


# ----------------------------------------------------------------------------- data


def test_collect_frames_rows_and_resume_check(frames, tmp_path):
    rows = frames.data
    assert len(frames) == 48
    assert rows["pixels"].shape[1:] == (16, 16, 3) and rows["pixels"].dtype == torch.uint8
    assert rows["state"].shape[1:] == (8,)
    # Episodes of at most 12 actions = 13 frames, numbered from 0 within each.
    assert int(rows["step"].max()) <= 12 and int(rows["step"][0]) == 0
    assert frames.metadata["complete"] is True
    # Reopening with the same parameters returns the data; other parameters are refused.
    again = collect_frames(
        frames.path, "PointMassPush", 48, image_size=16, episode_steps=12, progress=False
    )
    assert torch.equal(torch.as_tensor(again.data["pixels"]), torch.as_tensor(rows["pixels"]))
    with pytest.raises(ValueError, match="image_size: on disk 16, asked for 32"):
        collect_frames(
            frames.path, "PointMassPush", 48, image_size=32, episode_steps=12, progress=False
        )
    with pytest.raises(ValueError, match="policy"):
        collect_frames(tmp_path / "x", "KukaGrasp", 4, policy="expert", progress=False)


def test_frame_batches_are_loss_ready_and_fixed_per_epoch(frames):
    data = FrameData(frames, batch_size=10, seed=3)
    b0 = list(data.batches(0))
    assert [b["pixels"].shape[0] for b in b0] == [10, 10, 10, 10, 8] == [10] * 4 + [8]
    assert data.steps_per_epoch == 5
    x = b0[0]["pixels"]
    assert x.dtype == torch.float32 and x.shape[1:] == (3, 16, 16) and 0 <= x.min() <= x.max() <= 1
    # One epoch visits every frame once; the order is a function of (seed, epoch).
    allx = torch.cat([b["pixels"] for b in b0])
    ref = torch.as_tensor(frames.data["pixels"]).permute(0, 3, 1, 2).float() / 255
    assert sorted(allx.flatten(1).sum(1).tolist()) == pytest.approx(
        sorted(ref.flatten(1).sum(1).tolist())
    )
    again = torch.cat([b["pixels"] for b in data.batches(0)])
    other = torch.cat([b["pixels"] for b in data.batches(1)])
    assert torch.equal(allx, again) and not torch.equal(allx, other)
    assert data.input_fields() == {"image_size": 16, "channels": 3}
    ev = data.eval_set(20)
    assert ev["frames"].shape == (20, 3, 16, 16) and ev["states"].shape == (20, 8)


def test_window_and_pair_batches(trajectories, pairs):
    win = WindowData(trajectories, "observation", batch_size=5, num_intermediate=3, seed=0)
    b = next(win.batches(0))
    assert b["start"].shape == (5, 8) and b["intermediate"].shape == (5, 3, 8)
    assert bool(((b["progress"] > 0) & (b["progress"] < 1)).all())
    pix = WindowData(trajectories, "pixels", batch_size=2, num_intermediate=3)
    bp = next(pix.batches(0))
    assert (
        bp["intermediate"].shape == (2, 3, 3, 16, 16) and bp["intermediate"].dtype == torch.float32
    )
    assert pix.preview()["path"]["truth"].shape == (8, 3, 16, 16)

    pd = PairData(pairs, batch_size=16)
    bb = next(pd.batches(0))
    assert bb["image1"].shape == (16, 3, 32, 32) and set(bb["action"].unique().tolist()) <= {0, 1}
    as_frames = PairData(pairs, batch_size=16, as_frames=True)
    assert next(as_frames.batches(0))["pixels"].shape == (16, 3, 32, 32)  # 8 pairs, both images
    ev = pd.eval_set(40)
    assert ev["labels"] is not None and int(ev["labels"].max()) < 12


def test_make_training_data_errors(tmp_path):
    base = {"path": str(tmp_path / "f"), "size": 8, "image_size": 16, "episode_steps": 4}
    with pytest.raises(ValueError, match="data.name must be one of"):
        make_training_data({**base, "name": "mnist"}, loss="vae", batch_size=4)
    with pytest.raises(ValueError, match="point_mass_trajectories"):
        make_training_data({**base, "name": "point_mass_frames"}, loss="linearised", batch_size=4)
    with pytest.raises(ValueError, match="box_stacking"):
        make_training_data({**base, "name": "point_mass_frames"}, loss="vae_a", batch_size=4)
    with pytest.raises(ValueError, match="data.size must be an int >= 1"):
        make_training_data(
            {**base, "name": "point_mass_frames", "size": 0}, loss="vae", batch_size=4
        )


def test_encoder_config_reads_the_input_from_the_data():
    cfg = encoder_config({"family": "auto", "latent_dim": 5}, {"input_dim": 8})
    assert (cfg.family, cfg.input_dim, cfg.latent_dim) == ("mlp", 8, 5)
    with pytest.raises(ValueError, match="contradicts the data"):
        encoder_config({"latent_dim": 5, "image_size": 64}, {"image_size": 32, "channels": 3})


# ----------------------------------------------------------------------------- the loop


def test_training_lowers_the_loss_and_writes_everything(frames, tmp_path):
    torch.manual_seed(0)
    loss = vae_loss()
    data = FrameData(frames, batch_size=8)
    logger = RunLogger(tmp_path, "tiny", backends=("csv", "wandb"), mode="offline")
    res = train_encoder(
        loss,
        data,
        run_dir=tmp_path,
        epochs=3,
        logger=logger,
        log_every=2,
        optimizer={"name": "adam", "lr": 3e-3},
        config={"note": "test"},
        progress=False,
    )
    logger.finish()
    assert res.steps == 18 and res.epochs == 3 and loss.global_step == 18
    # A real decrease: the last epoch's mean loss is well below the first step's loss.
    assert res.final_loss < 0.9 * res.first_loss
    assert res.history[-1]["loss"] < res.history[0]["loss"]

    ckpts = find_checkpoints(tmp_path / "checkpoints")
    assert [p.name for p in ckpts] == ["epoch_0002.pt", "epoch_0003.pt"]  # keep_checkpoints=2
    payload = read_checkpoint(ckpts[-1])
    extra = payload["extra"]
    assert payload["step"] == 18 and extra["epoch"] == 3 and extra["global_step"] == 18
    assert extra["optimizer_class"] == "Adam" and extra["optimizer"]["state"]
    assert extra["config"] == {"note": "test"}
    yaml = ckpts[-1].with_suffix(".yaml").read_text()
    assert "note: test" in yaml and "latent_dim: 4" in yaml
    enc = load_encoder(res.encoder_path, expected_config={"latent_dim": 4})
    assert torch.equal(
        enc.state_dict()["head.loc.weight"], loss.encoder.state_dict()["head.loc.weight"]
    )
    assert load_decoder(res.encoder_path).output_type == "logits"

    media = sorted(p.name for p in (tmp_path / "media").glob("*.png"))
    assert sum(n.startswith("encoder_reconstruction_") for n in media) == 3
    assert sum(n.startswith("encoder_interpolation_") for n in media) == 3
    rows = (tmp_path / "csv" / "tiny" / "scalars" / "encoder" / "loss.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[-1].startswith("18,")
    assert (tmp_path / "csv" / "tiny" / "scalars" / "encoder" / "kl.csv").exists()
    assert list((tmp_path / "wandb").glob("offline-run-*/run-*.wandb"))


def test_resume_continues_a_killed_run_exactly(frames, tmp_path):
    data = FrameData(frames, batch_size=8)  # 6 steps per epoch
    beta = {"kind": "linear", "start": 0.0, "end": 1.0, "steps": 12}

    torch.manual_seed(0)
    straight = vae_loss(beta=beta)
    ref = train_encoder(
        straight, data, run_dir=tmp_path / "a", epochs=2, visuals=False, progress=False
    )

    def kill_after_first_epoch(info):
        if info["epoch"] == 1:
            raise KeyboardInterrupt

    torch.manual_seed(0)
    killed = vae_loss(beta=beta)
    with pytest.raises(KeyboardInterrupt):
        train_encoder(
            killed,
            data,
            run_dir=tmp_path / "b",
            epochs=2,
            visuals=False,
            progress=False,
            on_epoch_end=kill_after_first_epoch,
        )
    assert [p.name for p in find_checkpoints(tmp_path / "b" / "checkpoints")] == ["epoch_0001.pt"]
    with pytest.raises(FileExistsError, match="resume=True"):
        train_encoder(vae_loss(beta=beta), data, run_dir=tmp_path / "b", epochs=2, progress=False)

    torch.manual_seed(123)  # a different initialisation: everything must come from the checkpoint
    resumed = vae_loss(beta=beta)
    res = train_encoder(
        resumed, data, run_dir=tmp_path / "b", epochs=2, visuals=False, progress=False, resume=True
    )
    assert res.resumed_from.name == "epoch_0001.pt"
    assert res.steps == ref.steps == 12 and res.epochs == 2 and resumed.global_step == 12
    assert resumed.beta == straight.beta == 1.0
    assert res.first_loss == ref.first_loss and len(res.history) == 2
    a, b = params(straight), params(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # Resuming a finished run trains nothing more.
    again = train_encoder(
        resumed, data, run_dir=tmp_path / "b", epochs=2, visuals=False, progress=False, resume=True
    )
    assert again.steps == 12


class _ListLogger:
    """Keeps every scalar row; ``resume_at`` drops rows past the checkpoint, as RunLogger does."""

    def __init__(self):
        self.rows = []

    def log_scalars(self, metrics, step):
        self.rows.append((step, dict(metrics)))

    def resume_at(self, step):
        self.rows = [r for r in self.rows if r[0] <= step]

    def means(self, key="encoder/loss"):
        return [(step, m[key]) for step, m in self.rows if key in m]


def test_resume_logs_the_intervals_of_the_uninterrupted_run(frames, tmp_path):
    """The steps between the last log and the checkpoint count in the first interval after a
    resume, and a cut epoch's earlier batches in its mean: the logged curve and the history
    equal the uninterrupted run's."""
    data = FrameData(frames, batch_size=8)  # 6 steps per epoch; logs every 4 steps

    torch.manual_seed(0)
    ref_log = _ListLogger()
    ref = train_encoder(
        vae_loss(),
        data,
        run_dir=tmp_path / "a",
        epochs=3,
        log_every=4,
        logger=ref_log,
        visuals=False,
        progress=False,
    )
    assert [s for s, _ in ref_log.means()] == [4, 8, 12, 16]

    torch.manual_seed(0)
    log = _ListLogger()
    kw = dict(run_dir=tmp_path / "b", log_every=4, logger=log, visuals=False, progress=False)
    train_encoder(vae_loss(), data, steps=9, **kw)  # cut inside epoch 2, after the log at 8
    res = train_encoder(vae_loss(), data, epochs=3, resume=True, **kw)
    assert res.steps == ref.steps == 18
    got, want = log.means(), ref_log.means()
    assert [s for s, _ in got] == [s for s, _ in want]
    assert all(g == pytest.approx(w, rel=1e-6) for (_, g), (_, w) in zip(got, want, strict=True))
    assert [h["step"] for h in res.history] == [h["step"] for h in ref.history] == [6, 12, 18]
    for h, r in zip(res.history, ref.history, strict=True):
        assert h["loss"] == pytest.approx(r["loss"], rel=1e-6)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(frames, tmp_path):
    data = FrameData(frames, batch_size=8)
    batches0 = list(data.batches(0))
    bad = [b.clone() for b in data.batches(1)]
    bad[1]["pixels"][0, 0, 0, 0] = float("nan")
    loss = vae_loss(validate_inputs=False)  # let the NaN reach the loss value
    with pytest.raises(FloatingPointError) as err:
        train_encoder(
            loss,
            lambda epoch: batches0 if epoch == 0 else bad,
            run_dir=tmp_path,
            epochs=3,
            visuals=False,
            progress=False,
        )
    msg = str(err.value)
    good = tmp_path / "checkpoints" / "epoch_0001.pt"
    assert "step 8" in msg and str(good) in msg and "loss_reconstruction=nan" in msg
    assert [p.name for p in find_checkpoints(tmp_path / "checkpoints")] == ["epoch_0001.pt"]
    payload = read_checkpoint(good)
    assert payload["step"] == 6
    assert all(bool(torch.isfinite(v).all()) for v in payload["state_dict"].values())
    assert not (tmp_path / "encoder.pt").exists()
    # The in-memory weights were not updated by the NaN step either.
    assert all(bool(torch.isfinite(p).all()) for p in loss.parameters())


def test_resume_with_another_architecture_is_refused(frames, tmp_path):
    data = FrameData(frames, batch_size=16)
    train_encoder(vae_loss(4), data, run_dir=tmp_path, epochs=1, visuals=False, progress=False)
    good = tmp_path / "checkpoints" / "epoch_0001.pt"
    before = good.read_bytes()
    with pytest.raises(ValueError, match=r"encoder.latent_dim: checkpoint 4, requested 3"):
        train_encoder(vae_loss(3), data, run_dir=tmp_path, epochs=2, resume=True, progress=False)
    other_loss = ActionContrastiveLoss(vae_loss().encoder, vae_loss().decoder, margin=1.0)
    with pytest.raises(
        ValueError, match="loss: checkpoint 'VAELoss', requested 'ActionContrastiveLoss'"
    ):
        train_encoder(other_loss, data, run_dir=tmp_path, epochs=2, resume=True, progress=False)
    with pytest.raises(ValueError, match="optimizer: checkpoint 'Adam', requested 'SGD'"):
        train_encoder(
            vae_loss(4),
            data,
            run_dir=tmp_path,
            epochs=2,
            resume=True,
            progress=False,
            optimizer={"name": "sgd", "lr": 0.1},
        )
    assert good.read_bytes() == before


def test_bad_arguments(frames, tmp_path):
    data = FrameData(frames, batch_size=16)
    with pytest.raises(ValueError, match="needs epochs or steps"):
        train_encoder(vae_loss(), data, run_dir=tmp_path)
    with pytest.raises(ValueError, match="schedule_unit"):
        train_encoder(vae_loss(), data, run_dir=tmp_path, epochs=1, schedule_unit="batch")
    with pytest.raises(ValueError, match="optimizer name"):
        train_encoder(vae_loss(), data, run_dir=tmp_path, epochs=1, optimizer={"name": "lbfgs2"})
    plain = VAELoss(torch.nn.Linear(3, 2), torch.nn.Linear(2, 3), beta=0.0, likelihood="gaussian")
    with pytest.raises(TypeError, match="StateEncoder"):
        train_encoder(plain, data, run_dir=tmp_path, epochs=1)


def test_a_torchrl_replay_buffer_is_data_too(frames, tmp_path):
    from torchrl.envs import ToTensorImage

    rb = frames.as_replay_buffer(16, transform=ToTensorImage(in_keys=["pixels"]))
    res = train_encoder(vae_loss(), rb, run_dir=tmp_path, epochs=2, visuals=False, progress=False)
    assert res.steps == 6 and res.epochs == 2  # 48 frames / 16 per batch, two epochs


def test_steps_limit_and_epoch_schedule(frames, tmp_path):
    data = FrameData(frames, batch_size=8)
    loss = vae_loss(beta={"kind": "linear", "start": 0.0, "end": 1.0, "steps": 4})
    res = train_encoder(
        loss,
        data,
        run_dir=tmp_path,
        epochs=5,
        steps=9,
        schedule_unit="epoch",
        visuals=False,
        progress=False,
    )
    assert res.steps == 9 and res.epochs == 2 and loss.global_step == 2
    assert read_checkpoint(res.checkpoint)["step"] == 9


def test_linearised_states_and_siamese_pairs_train(trajectories, pairs, tmp_path):
    win = WindowData(
        trajectories, "observation", batch_size=8, num_intermediate=4, steps_per_epoch=5
    )
    enc_cfg = encoder_config({"latent_dim": 4, "stochastic": False}, win.input_fields())
    lin = LinearisedVAELoss(build_encoder(enc_cfg), build_decoder(enc_cfg), deterministic=True)
    res = train_encoder(lin, win, run_dir=tmp_path / "lin", epochs=2, progress=False)
    assert res.final_loss < res.first_loss
    assert len(list((tmp_path / "lin" / "media").glob("encoder_interpolation_*.png"))) == 2

    pd = PairData(pairs, batch_size=20)
    sia_cfg = encoder_config({"family": "siamese", "latent_dim": 6}, pd.input_fields())
    sia = ContrastiveLoss(build_encoder(sia_cfg))
    res = train_encoder(sia, pd, run_dir=tmp_path / "sia", epochs=1, progress=False)
    assert res.steps == 2 and "loss_contrastive" in res.history[0]
    assert len(list((tmp_path / "sia" / "media").glob("encoder_latent_*.png"))) == 1
    assert load_encoder(res.encoder_path).config["family"] == "siamese"


def test_make_loss_and_auto_margin(pairs, tmp_path):
    pd = PairData(pairs, batch_size=20)
    cfg = encoder_config({"latent_dim": 6}, pd.input_fields())
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    with pytest.raises(ValueError, match="margin_reference"):
        make_loss({"loss": "vae_a", "margin": "auto"}, enc, dec, margin_pairs=pd.pair_batches())
    ref = train_encoder(
        VAELoss(build_encoder(cfg), build_decoder(cfg)),
        PairData(pairs, 20, as_frames=True),
        run_dir=tmp_path / "ref",
        epochs=1,
        visuals=False,
        progress=False,
    )
    loss = make_loss(
        {
            "loss": "vae_a",
            "margin": "auto",
            "margin_reference": str(tmp_path / "ref"),
            "gamma": 40.0,
        },
        enc,
        dec,
        margin_pairs=pd.pair_batches(),
    )
    # d_m by hand (not with estimate_margin, which make_loss calls): the mean L1 distance
    # between the reference encoder's posterior means over the action pairs.
    ref_enc = load_encoder(ref.encoder_path).eval()
    with torch.no_grad():
        dists = [
            (ref_enc.encode(b["image1"])[0] - ref_enc.encode(b["image2"])[0])
            .abs()
            .sum(-1)[b["action"].reshape(-1) == 1]
            for b in pd.pair_batches()
        ]
    expected = float(torch.cat(dists).mean())
    assert isinstance(loss, ActionContrastiveLoss) and loss.margin == pytest.approx(expected)
    assert loss.margin > 0
    with pytest.raises(ValueError, match="do not apply to loss 'contrastive'"):
        make_loss({"loss": "contrastive", "beta": 1.0}, enc)
    with pytest.raises(ValueError, match="model.loss must be one of"):
        make_loss({"loss": "gan"}, enc, dec)


def test_figures():
    x = torch.rand(4, 3, 16, 16)
    assert len(reconstruction_figure(x, x).axes) == 8
    v = torch.randn(4, 8)
    assert reconstruction_figure(v, v + 0.1).axes[0].get_xlabel() == "true entry"
    assert len(interpolation_figure(torch.rand(5, 8), torch.rand(5, 8)).axes) == 1
    fig = latent_scatter_figure(torch.randn(30, 3), labels=torch.arange(30) % 4, label_name="s")
    assert "PC1" in fig.axes[0].get_xlabel()
    loss_curve_figure([{"epoch": 1, "loss": 3.0, "loss_kl": 1.0}, {"epoch": 2, "loss": 2.0}])
    with pytest.raises(ValueError, match="differ"):
        reconstruction_figure(x, x[:2])


def test_reconstruct_gives_each_submodule_its_own_mode_back():
    # Audit 21 D7: reconstruct restored with encoder.train(True), which put a batch norm
    # frozen inside a training encoder (freeze_batchnorm) back in train mode.
    from torch import nn

    from trl_staterep.training.visuals import reconstruct

    enc = nn.Sequential(nn.Flatten(), nn.Linear(3 * 4 * 4, 2), nn.BatchNorm1d(2)).train()
    dec = nn.Sequential(nn.Linear(2, 3 * 4 * 4), nn.Dropout(0.5)).eval()
    enc[2].eval()
    dec[0].train()
    assert reconstruct(enc, dec, torch.rand(2, 3, 4, 4)).shape == (2, 3 * 4 * 4)
    assert [m.training for m in enc.modules()] == [True, True, True, False]
    assert [m.training for m in dec.modules()] == [False, True, False]


# ----------------------------------------------------------------------------- the recipe


def _recipe():
    return load_script("recipes/train_encoder.py", "train_encoder_recipe")


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    from trl_staterep.configs import register_configs

    register_configs()  # the schemas the recipe's yaml extends (the recipe registers them too)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return compose(config_name="config", overrides=overrides)


def _tiny(tmp_path: Path, data: str, size: int, image_size: int) -> list[str]:
    return [
        f"data={data}",
        f"data.size={size}",
        f"data.image_size={image_size}",
        f"data.path={tmp_path / 'data' / data}",
        "logger=csv",
        "train.epochs=1",
        "train.batch_size=16",
        "train.progress=false",
        "eval.samples=32",
        "model.encoder.latent_dim=4",
    ]


def test_recipe_smoke_through_hydra_main(tmp_path):
    """The real entry point: Hydra run folder with .hydra/config.yaml, outputs, resume."""
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(RECIPE),
        "model=vae",
        f"hydra.run.dir={run_dir}",
        *_tiny(tmp_path, "point_mass_frames", 40, 16),
        "data.episode_steps=10",
        "model.encoder.width=8",
    ]
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=CHECKOUT_ENV
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert (run_dir / ".hydra" / "config.yaml").exists()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert (
        summary["steps"] == 3
        and summary["model"] == "vae"
        and summary["encoder"]["image_size"] == 16
    )
    assert summary["final_loss"] < summary["first_loss"]
    assert (run_dir / "checkpoints" / "epoch_0001.yaml").exists()
    for name in ("final_reconstruction", "final_interpolation", "final_latent", "final_loss_curve"):
        assert (run_dir / "media" / f"{name}.png").exists()
    # resume=true continues the same run to more epochs.
    out = subprocess.run(
        [*cmd, "resume=true", "train.epochs=2"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env=CHECKOUT_ENV,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["resumed_from"].endswith("epoch_0001.pt")
    # Without resume=true an existing run is not overwritten.
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=CHECKOUT_ENV
    )
    assert out.returncode != 0 and "already holds a run" in out.stderr


def test_recipe_multirun_over_a_key_outside_run_name(tmp_path):
    """``-m model.encoder.latent_dim=2,3``: both points share one run_name, yet each gets its own
    folder, config and encoder (they shared one folder: the second overwrote the first's
    .hydra/config.yaml, then stopped the sweep on the first's checkpoints)."""
    sweep = tmp_path / "sweep"
    tiny = [a for a in _tiny(tmp_path, "point_mass_frames", 16, 16) if "latent_dim" not in a]
    cmd = [
        sys.executable,
        str(RECIPE),
        "-m",
        "model=ae",
        f"hydra.sweep.dir={sweep}",
        *tiny,
        "data.episode_steps=8",
        "model.encoder.width=4",
        "logger=none",
        "model.encoder.latent_dim=2,3",
    ]
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=CHECKOUT_ENV
    )
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(p.parent for p in sweep.glob("*/summary.json"))
    assert len(runs) == 2, sorted(p.name for p in sweep.iterdir())
    for run, latent in zip(runs, (2, 3), strict=True):
        assert json.loads((run / "summary.json").read_text())["encoder"]["latent_dim"] == latent
        config = (run / ".hydra" / "config.yaml").read_text()
        assert f"latent_dim: {latent}" in config, run


FAMILIES = [
    ("ae", "kuka_frames", 24, 32, []),
    ("linearised", "point_mass_trajectories", 4, 16, ["data.steps_per_epoch=3"]),
    ("vae", "box_stacking", 32, 32, []),
    ("vae_a", "box_stacking", 32, 32, ["model.margin=2.0", "model.gamma=10.0"]),
    ("siamese", "box_stacking", 32, 32, []),
]


@pytest.mark.parametrize(("model", "data", "size", "image_size", "extra"), FAMILIES)
def test_recipe_each_family(tmp_path, model, data, size, image_size, extra):
    cfg = _compose([f"model={model}", *_tiny(tmp_path, data, size, image_size), *extra])
    summary = _recipe().run(cfg, tmp_path / "run")
    assert summary["model"] == model and summary["steps"] >= 1
    assert (tmp_path / "run" / "checkpoints" / "epoch_0001.pt").exists()
    assert (tmp_path / "run" / "media" / "final_latent.png").exists()
    enc = load_encoder(tmp_path / "run" / "encoder.pt")
    assert enc.latent_dim == 4


def test_preset_quick_composes_each_dataset_size():
    for data, quick in (("point_mass_frames", 2000), ("box_stacking", 300), ("kuka_frames", 600)):
        cfg = _compose([f"data={data}", "preset=quick"])
        assert cfg.data.size == quick and cfg.train.epochs == 2
        assert str(quick) in cfg.data.path
    cfg = _compose(["model=vae_a", "data=box_stacking"])
    assert cfg.train.schedule_unit == "epoch" and cfg.model.on == "mean"
    assert _compose([]).train.schedule_unit == "step"


def test_train_step_total_is_the_sum_of_the_loss_terms_and_needs_one():
    from tensordict import TensorDict

    from trl_staterep.training import train_step

    cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
    torch.manual_seed(0)
    loss = VAELoss(build_encoder(cfg), build_decoder(cfg))
    loss.set_keys(pixels="x")
    opt = torch.optim.Adam(loss.parameters(), 1e-3)
    batch = TensorDict({"x": torch.randn(8, 4)}, [8])
    out, total = train_step(loss, batch, opt, step=1)
    terms = [out.get(k) for k in out.keys() if isinstance(k, str) and k.startswith("loss_")]
    assert len(terms) >= 2
    assert torch.equal(total.detach(), sum(terms).detach())  # the builtin sum's value, bit for bit

    class NoTerms(torch.nn.Module):
        def forward(self, td):
            return TensorDict({"latent": torch.zeros(())}, [])

    with pytest.raises(ValueError, match="no 'loss_\\*' entry"):
        train_step(NoTerms(), batch, opt, step=1)


class _OutsideImageEnv:
    """A gymnasium env the project has never seen: 20 px frames of a moving square, and its
    2-D position as the state."""

    @staticmethod
    def make():
        import gymnasium as gym
        import numpy as np

        class Env(gym.Env):
            observation_space = gym.spaces.Dict(
                {
                    "pixels": gym.spaces.Box(0, 255, (20, 20, 3), np.uint8),
                    "state": gym.spaces.Box(0, 15, (2,), np.float32),
                }
            )
            action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

            def _obs(self):
                img = np.zeros((20, 20, 3), np.uint8)
                x, y = self.pos.astype(int)
                img[y : y + 5, x : x + 5] = (255, 128, 0)
                return {"pixels": img, "state": self.pos.astype(np.float32)}

            def reset(self, seed=None, options=None):
                super().reset(seed=seed)
                self.pos = self.np_random.uniform(0, 15, 2)
                return self._obs(), {}

            def step(self, a):
                self.pos = np.clip(self.pos + 2 * np.asarray(a), 0, 15)
                return self._obs(), 0.0, False, False, {}

        return Env()


def test_recipe_trains_on_frames_the_user_wrote_from_any_env(tmp_path):
    """data=frames: an outside env's rollout written with MemmapDataset, trained on as it is."""
    from torchrl.envs import GymWrapper

    from trl_staterep.data import MemmapDataset

    env = GymWrapper(_OutsideImageEnv.make())
    env.set_seed(0)
    rollout = env.rollout(48, break_when_any_done=False)
    ds = MemmapDataset(tmp_path / "mine", max_size=48, metadata={"env": "outside"})
    ds.extend(rollout.select("pixels", "observation"))  # TorchRL names the env's "state" so
    overrides = [
        "model=vae",
        "data=frames",
        f"data.path={tmp_path / 'mine'}",
        "data.size=40",
        "data.state_key=observation",
        "logger=csv",
        "train.epochs=1",
        "train.batch_size=16",
        "train.progress=false",
        "eval.samples=32",
        "model.encoder.latent_dim=3",
        "model.encoder.width=8",
    ]
    summary = _recipe().run(_compose(overrides), tmp_path / "run")
    assert summary["model"] == "vae" and summary["steps"] == 3  # 40 rows, batches of 16
    assert summary["encoder"]["image_size"] == 20  # read from the frames
    enc = load_encoder(tmp_path / "run" / "encoder.pt")
    assert enc.latent_dim == 3
    # the state key gave the ground-truth metrics; the folder's metadata is in the summary
    assert "eval/linear_probe_r2" in summary and summary["data"]["env"] == "outside"
    assert summary["data"]["name"] == "frames" and summary["data"]["rows"] == 40


def test_own_frames_bad_input_is_named(tmp_path):
    from tensordict import TensorDict

    from trl_staterep.data import MemmapDataset

    base = {"name": "frames", "frame_key": "pixels"}
    with pytest.raises(FileNotFoundError, match="data=frames: no dataset at"):
        make_training_data({**base, "path": str(tmp_path / "none")}, loss="vae", batch_size=4)
    ds = MemmapDataset(tmp_path / "f", max_size=8)
    ds.extend(TensorDict({"obs": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8]))
    with pytest.raises(KeyError, match=r"frame_key 'pixels' is not in .*'obs'"):
        make_training_data({**base, "path": str(tmp_path / "f")}, loss="vae", batch_size=4)
    with pytest.raises(ValueError, match="feed model=vae/ae only"):
        make_training_data(
            {**base, "path": str(tmp_path / "f"), "frame_key": "obs"},
            loss="linearised",
            batch_size=4,
        )
    ds = MemmapDataset(tmp_path / "g", max_size=8)
    ds.extend(TensorDict({"pixels": torch.zeros(8, 16, 16, dtype=torch.int64)}, [8]))
    with pytest.raises(ValueError, match=r"must be uint8 images \[N, H, W, C\].*int64"):
        make_training_data({**base, "path": str(tmp_path / "g")}, loss="vae", batch_size=4)


def test_own_float_frames_with_nan_or_0_255_values_are_refused_before_training(tmp_path):
    """Audit 22: a NaN in row 600 of 640 float frames stopped the run 33 steps into epoch 0,
    naming neither the dataset nor the row; 0-255 floats failed at the first step."""
    from tensordict import TensorDict

    from trl_staterep.data import MemmapDataset

    good = torch.rand(10, 3, 8, 8)
    nan, big, vec = good.clone(), good.clone(), torch.randn(10, 4)
    nan[7, 1, 2, 3] = float("nan")
    big[4] *= 255
    vec[9, 0] = float("inf")
    for name, frames, match in (
        ("nan", nan, r"'pixels' in .*nan' holds NaN or inf values, first in row 7; float images"),
        ("big", big, r"values outside \[0, 1\] \(0-255 floats\? .*first in row 4"),
        ("vec", vec, r"NaN or inf values, first in row 9; float vectors \[N, D\] must be finite"),
    ):
        MemmapDataset(tmp_path / name, max_size=10).extend(
            TensorDict(pixels=frames, batch_size=[10])
        )
        cfg = {"name": "frames", "path": str(tmp_path / name), "frame_key": "pixels"}
        with pytest.raises(ValueError, match=match):
            make_training_data(cfg, loss="vae", batch_size=4)
        # the rows before the bad one are what data.size can keep
        bad_row = int(match.split("row ")[1][0])
        make_training_data({**cfg, "size": bad_row}, loss="vae", batch_size=2)


def test_own_frames_refuse_a_size_above_the_dataset_rows(tmp_path):
    """data=frames with data.size above the dataset's rows trained on fewer rows, and only
    summary.json's `rows` said so. It is refused, naming data.size and both counts, as
    ppo_vae's frames stage refuses a dataset with fewer frames than frames.size."""
    from tensordict import TensorDict

    from trl_staterep.data import MemmapDataset

    ds = MemmapDataset(tmp_path / "f", max_size=8)
    ds.extend(TensorDict({"pixels": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8]))
    cfg = {"name": "frames", "path": str(tmp_path / "f"), "frame_key": "pixels"}
    with pytest.raises(ValueError, match=r"data\.size=12 asks for the first 12 rows.*holds 8"):
        make_training_data({**cfg, "size": 12}, loss="vae", batch_size=4)
    for size, rows in ((8, 8), (5, 5), (None, 8)):  # at most the dataset's rows, or all
        data = make_training_data({**cfg, "size": size}, loss="vae", batch_size=4)
        assert describe(data)["rows"] == rows


def test_vae_a_default_gamma_is_laid_over_the_run_and_reaches_100_in_its_last_epoch(tmp_path):
    """`train_encoder.py model=vae_a` used to keep write-up 002's 50-epoch warm-up at any
    length: at its 20 default epochs the action loss never acted (gamma 0 throughout). Now
    the warm-up is a tenth of the run and the ramp ends at 100 in the last epoch; an explicit
    warm-up longer than the run is refused, naming gamma."""
    base = [
        "model=vae_a",
        *_tiny(tmp_path, "box_stacking", 32, 32),
        "model.margin=2.0",
        "train.epochs=5",
    ]
    cfg = _compose(base)
    assert cfg.model.gamma.delay is None and cfg.model.gamma.steps is None
    summary = _recipe().run(cfg, tmp_path / "run")
    assert summary["final"]["gamma"] == 100.0
    extra = read_checkpoint(summary["checkpoint"])["extra"]
    # delay round(0.1 * 5) = 0 -> 40 at epoch 0, then 55, 70, 85, 100
    np.testing.assert_allclose([row["gamma"] for row in extra["history"]], [40, 55, 70, 85, 100])
    assert extra["config"]["model"]["gamma"]["steps"] == 4  # the run's config holds the fit
    long_wait = _compose([*base, "model.gamma.delay=50", "model.gamma.steps=50"])
    with pytest.raises(ValueError, match="gamma waits 50 epochs at 0.0 before its ramp"):
        _recipe().run(long_wait, tmp_path / "run2")


def test_a_ramp_cut_by_steps_inside_epoch_1_warns_with_the_steps_not_epoch_0(frames, tmp_path):
    """Per-epoch beta over 3 epochs, and steps=4 of a 6-batch epoch: the warning said
    "training ends at epoch 0", which reads as no training. It names the step count and the
    incomplete epoch 1 (counted from 1, as the logs and history count epochs)."""
    data = FrameData(frames, batch_size=8)  # 6 steps per epoch
    beta = {"kind": "linear", "start": 0.0, "end": 1.0, "steps": 3}
    kw = dict(visuals=False, progress=False, schedule_unit="epoch")
    with pytest.warns(UserWarning) as record:
        train_encoder(vae_loss(beta=beta), data, run_dir=tmp_path / "a", steps=4, **kw)
    (msg,) = [str(w.message) for w in record if "ramps" in str(w.message)]
    assert msg == (
        "beta ramps 0.0 -> 1.0 until epoch 3, but training stops after 4 steps, 4 of the 6 "
        "batches into epoch 1, which stays incomplete: it reaches only 0."
    )
    # Cut inside epoch 2, and whole epochs (a steps limit at an epoch's end): counted as run.
    with pytest.warns(UserWarning, match=r"stops after 8 steps, 2 of the 6 batches into epoch 2"):
        train_encoder(vae_loss(beta=beta), data, run_dir=tmp_path / "b", steps=8, **kw)
    with pytest.warns(UserWarning, match=r"until epoch 3, but training runs 2 epochs: it reaches"):
        train_encoder(vae_loss(beta=beta), data, run_dir=tmp_path / "c", steps=12, **kw)


@pytest.mark.parametrize("unit", ["step", "epoch"])
def test_a_run_cut_by_steps_mid_epoch_resumes_into_that_epoch_exactly(frames, tmp_path, unit):
    """An audit: steps=4 then resume to steps=14 skipped the rest of the cut epoch (its
    checkpoint counted the epoch as done), so the weights differed from one steps=14 run."""
    data = FrameData(frames, batch_size=8)  # 6 steps per epoch
    beta = {"kind": "linear", "start": 0.0, "end": 1.0, "steps": 3}
    kw = dict(visuals=False, progress=False, schedule_unit=unit)
    torch.manual_seed(0)
    straight = vae_loss(beta=beta)
    ref = train_encoder(straight, data, run_dir=tmp_path / "a", steps=14, **kw)
    torch.manual_seed(0)
    first = vae_loss(beta=beta)
    cut = train_encoder(first, data, run_dir=tmp_path / "b", steps=4, **kw)
    assert read_checkpoint(cut.checkpoint)["extra"]["partial_epoch_batches"] == 4
    again = train_encoder(first, data, run_dir=tmp_path / "b", steps=4, resume=True, **kw)
    assert again.epochs == cut.epochs and len(again.history) == len(cut.history)
    torch.manual_seed(5)  # the resume restores its RNG state
    resumed = vae_loss(beta=beta)
    out = train_encoder(resumed, data, run_dir=tmp_path / "b", steps=14, resume=True, **kw)
    assert (
        [(h["epoch"], h["step"]) for h in out.history]
        == [(h["epoch"], h["step"]) for h in ref.history]
        == [(1, 6), (2, 12), (3, 14)]
    )
    for k, v in params(straight).items():
        assert torch.equal(v, params(resumed)[k]), k
    assert resumed.global_step == straight.global_step


def test_checkpoints_sort_by_epoch_number_past_9999(tmp_path):
    from trl_staterep.training import find_checkpoints

    for epoch in (9998, 9999, 10000, 10001):
        (tmp_path / f"epoch_{epoch:04d}.pt").write_bytes(b"")
    names = [p.name for p in find_checkpoints(tmp_path)]
    assert names == ["epoch_9998.pt", "epoch_9999.pt", "epoch_10000.pt", "epoch_10001.pt"]


def test_an_infinite_lr_and_float_hwc_frames_are_refused_by_name():
    from tensordict import TensorDict

    from trl_staterep.training import make_optimizer

    with pytest.raises(ValueError, match="lr must be a finite number > 0, got inf"):
        make_optimizer({"name": "adam", "lr": float("inf")}, torch.nn.Linear(2, 2).parameters())
    hwc = TensorDict({"pixels": torch.rand(8, 16, 16, 3)}, [8])
    with pytest.raises(ValueError, match="look like HWC: float images must be CHW"):
        FrameData(hwc, batch_size=4).input_fields()


def test_resume_refuses_other_optimiser_settings(frames, tmp_path):
    """An audit: load_state_dict replaced a resumed run's requested lr by the checkpoint's,
    without a word."""
    data = FrameData(frames, batch_size=8)
    kw = dict(run_dir=tmp_path / "r", visuals=False, progress=False)
    train_encoder(vae_loss(), data, epochs=1, optimizer={"name": "adam", "lr": 1e-3}, **kw)
    with pytest.raises(ValueError, match="param group 0 lr: checkpoint 0.001, requested 1e-05"):
        train_encoder(
            vae_loss(), data, epochs=2, optimizer={"name": "adam", "lr": 1e-5}, resume=True, **kw
        )


def test_resume_refuses_another_run_config_naming_each_key(frames, tmp_path):
    """An audit: resume=true with a changed model.beta, data.size or train.batch_size was
    accepted (only the architecture, loss, optimiser and schedule unit were compared); the
    run's csv then averaged two betas and its records showed only the new values."""
    data = FrameData(frames, batch_size=8)
    kw = dict(run_dir=tmp_path / "r", visuals=False, progress=False)
    run = {
        "seed": 0,
        "model": {"beta": 1.0},
        "data": {"size": 48},
        "train": {"epochs": 1, "batch_size": 8, "log_every": 10},
        "logger": {"backends": ["csv"]},
        "resume": False,
    }
    train_encoder(vae_loss(), data, epochs=1, config=run, **kw)
    other = {
        **run,
        "model": {"beta": 0.25},
        "data": {"size": 96},
        "train": {**run["train"], "epochs": 2, "batch_size": 16},
        "resume": True,
    }
    with pytest.raises(ValueError, match="does not match the requested run") as info:
        train_encoder(vae_loss(), data, epochs=2, config=other, resume=True, **kw)
    message = str(info.value)
    for key in (
        "data.size: stored 48, requested 96",
        "model.beta: stored 1.0, requested 0.25",
        "train.batch_size: stored 8, requested 16",
    ):
        assert key in message
    assert "train.epochs" not in message and "resume:" in message and "epoch_0001.yaml" in message
    # Audit 22: a folder holding the .pt alone was pointed at a .yaml that is not there.
    (tmp_path / "r" / "checkpoints" / "epoch_0001.yaml").unlink()
    with pytest.raises(ValueError, match=r"epoch_0001\.pt under extra\['config'\]"):
        train_encoder(vae_loss(), data, epochs=2, config=other, resume=True, **kw)
    assert [p.name for p in find_checkpoints(tmp_path / "r" / "checkpoints")] == ["epoch_0001.pt"]
    # Extending the run (train.epochs), other logging and resume itself may change.
    longer = {**run, "train": {**run["train"], "epochs": 2, "log_every": 5}, "logger": {}}
    res = train_encoder(
        vae_loss(), data, epochs=2, config={**longer, "resume": True}, resume=True, **kw
    )
    assert res.epochs == 2 and res.resumed_from.name == "epoch_0001.pt"


def test_resume_of_a_checkpoint_without_a_run_config_warns(frames, tmp_path):
    """A checkpoint that records no run config (an older one) still resumes, with a warning."""
    data = FrameData(frames, batch_size=8)
    kw = dict(run_dir=tmp_path / "r", visuals=False, progress=False)
    train_encoder(vae_loss(), data, epochs=1, **kw)
    with pytest.warns(UserWarning, match="records no run config"):
        res = train_encoder(vae_loss(), data, epochs=2, config={"a": 1}, resume=True, **kw)
    assert res.epochs == 2


def test_resume_config_differences_flattens_and_skips_neutral_keys():
    from trl_staterep.training.encoder import resume_config_differences

    stored = {"model": {"beta": 1.0, "betas": [0.9, 0.99]}, "logger": {"mode": "offline"}}
    requested = {"model": {"beta": 1.0, "betas": (0.9, 0.99), "new": 1}, "logger": {"mode": None}}
    assert resume_config_differences(stored, requested, ["logger"]) == [
        ("model.new", "<absent>", 1)
    ]


def test_resume_config_keys_on_one_side_only_warn_and_values_still_refuse():
    """A key only one config holds is schema drift between package versions (the run cannot
    say what it trained with): warned, so an upgrade does not strand a run; a value that
    both hold and that differs is still refused."""
    from trl_staterep.training import check_resume_config

    stored = {"model": {"beta": 1.0, "gone": 2}}
    with pytest.warns(UserWarning, match=r"model\.gone, model\.new: written by another"):
        check_resume_config(stored, {"model": {"beta": 1.0, "new": 1}}, source="ckpt")
    with pytest.raises(ValueError, match=r"model\.beta: stored 1\.0, requested 0\.5") as err:
        with pytest.warns(UserWarning, match="model.new"):
            check_resume_config(
                stored | {}, {"model": {"beta": 0.5, "gone": 2, "new": 1}}, source="ckpt"
            )
    assert "model.new" not in str(err.value)


def test_resume_config_compares_path_keys_by_the_place_they_name(tmp_path, monkeypatch):
    """An audit: a run started with data.path=data was refused on resume with the absolute
    path of the same folder, or from another directory with a path that reaches it."""
    from trl_staterep.training import check_resume_config

    (tmp_path / "te" / "data").mkdir(parents=True)
    (tmp_path / "other").mkdir()
    stored = {"data": {"path": "data"}}
    monkeypatch.chdir(tmp_path / "te")
    check_resume_config(stored, {"data": {"path": str(tmp_path / "te" / "data")}}, source="c")
    check_resume_config(stored, {"data": {"path": "./data/"}}, source="c")
    with pytest.raises(ValueError, match=r"data\.path: stored 'data', requested '.*other'"):
        check_resume_config(stored, {"data": {"path": str(tmp_path / "other")}}, source="c")
    monkeypatch.chdir(tmp_path)  # 'data' is not there: relative to the first call's folder
    with pytest.warns(UserWarning, match=r"data\.path .*relative to the first call"):
        check_resume_config(stored, {"data": {"path": "te/data"}}, source="c")
    # not a path key: spelled otherwise, still another value
    with pytest.raises(ValueError, match=r"model\.name"):
        check_resume_config({"model": {"name": "data"}}, {"model": {"name": "./data"}}, source="c")


def test_recipe_resume_under_another_beta_is_refused_before_the_logger(tmp_path):
    """An audit: a -m sweep resumed with its values in another order continued each job on
    the other point's model; the recipe now refuses it before its logger writes, and puts
    back the .hydra files Hydra rewrote."""
    recipe = _recipe()
    run = tmp_path / "run"
    base = ["model=vae", *_tiny(tmp_path, "point_mass_frames", 16, 16), "model.encoder.width=4"]
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("model:\n  beta: 0.1\n")
    recipe.run(_compose([*base, "model.beta=0.1"]), run)
    (run / ".hydra" / "config.yaml").write_text("model:\n  beta: 1.0\n")  # Hydra, for call 2
    csv_before = {p: p.read_bytes() for p in (run / "csv").rglob("*") if p.is_file()}
    again = _compose([*base, "model.beta=1.0", "train.epochs=2", "resume=true"])
    with pytest.raises(ValueError, match=r"model\.beta: stored 0\.1, requested 1\.0"):
        recipe.run(again, run)
    assert (run / ".hydra" / "config.yaml").read_text() == "model:\n  beta: 0.1\n"
    assert {p: p.read_bytes() for p in (run / "csv").rglob("*") if p.is_file()} == csv_before
    assert [p.name for p in find_checkpoints(run / "checkpoints")] == ["epoch_0001.pt"]
    # The same point extended to more epochs resumes.
    more = recipe.run(_compose([*base, "model.beta=0.1", "train.epochs=2", "resume=true"]), run)
    assert more["epochs"] == 2 and more["resumed_from"].endswith("epoch_0001.pt")


def test_encoder_config_refuses_an_input_description_of_the_other_kind():
    """An audit: image_size with vector data built an mlp, input_dim with images a conv,
    the contradicting field dropped without a word."""
    with pytest.raises(ValueError, match="model.encoder.image_size=32 contradicts the data"):
        encoder_config({"latent_dim": 4, "image_size": 32}, {"input_dim": 8})
    with pytest.raises(ValueError, match="model.encoder.input_dim=5 contradicts the data"):
        encoder_config({"latent_dim": 4, "input_dim": 5}, {"image_size": 16, "channels": 3})


def test_bad_batch_error_names_its_epoch_and_step(tmp_path):
    """A loss names the bad key; train_encoder adds which batch of which epoch raised it."""
    from tensordict import TensorDict

    cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
    loss = VAELoss(build_encoder(cfg), build_decoder(cfg))
    loss.set_keys(pixels="x")
    torch.manual_seed(0)
    batches = [TensorDict({"x": torch.rand(8, 4)}, [8]) for _ in range(3)]
    batches[2]["x"][0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"^VAELoss: 'x' contains NaN or inf values\.") as info:
        train_encoder(loss, batches, epochs=2, progress=False, run_dir=tmp_path / "run")
    assert info.value.__notes__ == [
        "train_encoder: raised by batch 3 of epoch 1 (step 3); nothing of this step was applied."
    ]


def test_recipe_refuses_a_fresh_run_over_a_run_before_writing_anything(tmp_path, monkeypatch):
    """A second run without resume=true into a finished run's folder was refused only by the
    training loop, after the data stage and a new logger had run over the folder; now it is
    refused first, the earlier run's files untouched, and the message names what Hydra did
    rewrite (.hydra/config.yaml) and where the run's own config is."""
    recipe = _recipe()

    def data_stage(*args, **kwargs):
        raise AssertionError("the data stage started")

    monkeypatch.setattr(recipe, "make_training_data", data_stage)
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "epoch_0001.yaml").write_text("beta: 1.0\n")
    (run / "summary.json").write_text('{"steps": 3}')
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    cfg = _compose(["model=vae", *_tiny(tmp_path, "point_mass_frames", 16, 16)])
    with pytest.raises(FileExistsError, match=r"already holds a run.*\.hydra/config\.yaml"):
        recipe.run(cfg, run)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    # An empty folder (as Hydra creates it) is no earlier run.
    monkeypatch.setattr(recipe, "make_training_data", data_stage)
    with pytest.raises(AssertionError, match="data stage"):
        recipe.run(cfg, tmp_path / "empty")


def test_recipe_refuses_a_logger_mode_typo_before_the_data_stage(tmp_path, monkeypatch):
    """An audit: logger.mode=ofline failed inside wandb after the data was generated, and
    the csv/ it had made blocked the corrected command."""
    recipe = _recipe()

    def data_stage(*args, **kwargs):
        raise AssertionError("the data stage started")

    monkeypatch.setattr(recipe, "make_training_data", data_stage)
    cfg = _compose(["model=vae", *_tiny(tmp_path, "point_mass_frames", 16, 16)])
    cfg.logger.mode = "ofline"
    with pytest.raises(ValueError, match=r"^logger\.mode: unknown wandb mode 'ofline'"):
        recipe.run(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "csv").exists()


def test_recipe_refused_run_puts_back_the_hydra_files_it_rewrote(tmp_path, monkeypatch):
    """Hydra rewrites .hydra/config.yaml before any recipe code runs, so a refused call left
    the finished run's folder with the refused call's config. The run's start keeps a copy,
    and the refusal puts it back."""
    from trl_staterep.loggers import keep_hydra_files

    recipe = _recipe()
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("beta: 1.0\n")
    (run / ".hydra" / "overrides.yaml").write_text("- model.beta=1.0\n")
    keep_hydra_files(run)  # as the first run's start does
    (run / "encoder.pt").write_bytes(b"x")
    (run / ".hydra" / "config.yaml").write_text("beta: 5\n")  # what Hydra did for call 2
    cfg = _compose(["model=vae", *_tiny(tmp_path, "point_mass_frames", 16, 16)])
    with pytest.raises(FileExistsError, match=r"were put back"):
        recipe.run(cfg, run)
    assert (run / ".hydra" / "config.yaml").read_text() == "beta: 1.0\n"
    assert (run / ".hydra" / "overrides.yaml").read_text() == "- model.beta=1.0\n"
