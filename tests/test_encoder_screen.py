"""Issue 15's encoder screen: grasp probe targets, VAELoss's free bits and weighted terms."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict

from trl_staterep.eval.representation import grasp_targets, linear_probe_r2
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives.vae import VAELoss, pixel_weights
from trl_staterep.training import make_loss


# --------------------------------------------------------------------------- grasp targets
def test_grasp_targets_known_answer():
    # Frame 0: objects at +2 cm x and +20 cm y of the gripper; the first is nearest and under
    # it. Frame 1: the nearest lies 5 cm away (outside the 3 cm radius); a third object
    # fell out of the tray and is ignored although it is nearest in xy.
    ee = np.array([[0.50, 0.00, 0.30, 0.7], [0.60, 0.10, 0.05, -0.2]])
    objs = np.array(
        [
            [[0.52, 0.00, -0.15], [0.50, 0.20, -0.15], [0.9, 0.9, -0.15]],
            [[0.60, 0.15, -0.15], [0.40, 0.10, -0.14], [0.60, 0.10, -0.50]],
        ]
    )
    t = grasp_targets(ee, objs)
    np.testing.assert_allclose(t["ee_xy"], [[0.5, 0.0], [0.6, 0.1]])
    np.testing.assert_allclose(t["gripper_height"], [0.30, 0.05])
    np.testing.assert_allclose(t["nearest_object_xy"], [[0.02, 0.0], [0.0, 0.05]], atol=1e-12)
    np.testing.assert_allclose(t["nearest_object_distance"], [0.02, 0.05], atol=1e-12)
    np.testing.assert_array_equal(t["object_under_gripper"], [1.0, 0.0])
    # The flattened [N, 3n] layout of a frame dataset's rows gives the same, and a larger
    # radius puts frame 1's object under the gripper.
    flat = grasp_targets(torch.tensor(ee), torch.tensor(objs.reshape(2, -1)), radius=0.06)
    np.testing.assert_allclose(flat["nearest_object_xy"], t["nearest_object_xy"])
    np.testing.assert_array_equal(flat["object_under_gripper"], [1.0, 1.0])


def test_grasp_targets_all_fallen_gives_nan_and_nothing_under():
    t = grasp_targets(np.array([[0.5, 0.0, 0.3]]), np.array([[[0.5, 0.0, -0.6]]]))
    assert np.isnan(t["nearest_object_xy"]).all() and np.isnan(t["nearest_object_distance"]).all()
    assert t["object_under_gripper"].tolist() == [0.0]


@pytest.mark.parametrize(
    ("ee", "objs", "kwargs", "match"),
    [
        (np.zeros((2, 2)), np.zeros((2, 1, 3)), {}, "ee_position must be"),
        (np.zeros((2, 3)), np.zeros((2, 4)), {}, "object_positions must be"),
        (np.zeros((2, 3)), np.zeros((3, 1, 3)), {}, "2 frames but object_positions 3"),
        (np.zeros((2, 3)), np.zeros((2, 1, 3)), {"radius": 0}, "radius must be"),
    ],
)
def test_grasp_targets_bad_input(ee, objs, kwargs, match):
    with pytest.raises(ValueError, match=match):
        grasp_targets(ee, objs, **kwargs)


def test_grasp_targets_radius_takes_numpy_scalars_and_refuses_bools():
    # Audit 20: radius=np.float32(0.05) was refused ("radius must be a number > 0, got
    # np.float32(0.05)"); it goes through check_number, as the probes' arguments do.
    ee = np.array([[0.50, 0.00, 0.30]])
    objs = np.array([[[0.54, 0.00, -0.15]]])  # 4 cm from the gripper in xy
    want = grasp_targets(ee, objs, radius=0.05)["object_under_gripper"].tolist()
    for radius in (np.float32(0.05), np.float64(0.05), np.int64(1)):
        got = grasp_targets(ee, objs, radius=radius)["object_under_gripper"].tolist()
        assert got == want == [1.0], radius
    outside = grasp_targets(ee, objs, radius=np.float32(0.03))["object_under_gripper"]
    assert outside.tolist() == [0.0]
    for bad in (True, np.float32(0.0), -0.1, float("nan"), float("inf"), "0.05"):
        with pytest.raises(ValueError) as err:
            grasp_targets(ee, objs, radius=bad)
        message = f"grasp_targets: radius must be a finite number > 0, got {bad!r}"
        assert err.value.args[0] == message


def test_probe_recovers_relative_position_only_when_the_latent_holds_both():
    # A latent with gripper and object positions linearly mixed predicts the relative xy
    # (a difference); one with the gripper alone does not, while both predict the height.
    rng = np.random.default_rng(0)
    n = 600
    ee = np.column_stack(
        [rng.uniform(0.4, 0.7, n), rng.uniform(-0.2, 0.2, n), rng.uniform(0, 0.5, n)]
    )
    objs = np.stack([ee[:, :2] + rng.uniform(-0.1, 0.1, (n, 2))], 1)
    objs = np.concatenate([objs, np.full((n, 1, 1), -0.15)], -1)
    t = grasp_targets(ee, objs)
    mix = rng.normal(size=(5, 5))
    z_both = np.column_stack([ee, objs[:, 0, :2]]) @ mix
    z_ee = np.column_stack([ee, rng.normal(size=(n, 2))]) @ mix
    assert linear_probe_r2(z_both, t["nearest_object_xy"])["r2"] > 0.999
    assert linear_probe_r2(z_ee, t["nearest_object_xy"])["r2"] < 0.6
    for z in (z_both, z_ee):
        assert linear_probe_r2(z, t["gripper_height"])["r2"] > 0.999


# --------------------------------------------------------------------------- VAELoss options
def _loss(**kw):
    torch.manual_seed(0)
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8}
    return VAELoss(build_encoder(cfg), build_decoder(cfg), beta=0.5, **kw)


def _batch():
    return TensorDict(
        {"pixels": torch.rand(6, 3, 16, 16, generator=torch.Generator().manual_seed(1))}, [6]
    )


def test_options_off_give_the_default_loss_exactly():
    torch.manual_seed(3)
    a = _loss()(_batch())
    torch.manual_seed(3)
    b = _loss(free_bits=0.0, recon_weighting="edges", recon_weight=0.0)(_batch())
    assert set(a.keys()) == set(b.keys())
    for k in a.keys():
        assert torch.equal(a[k], b[k]), k


def test_free_bits_floor_known_answer():
    loss = _loss(free_bits=0.25)
    loc = torch.tensor([[0.0, 1.0, 0.0, 0.0]])
    scale = torch.ones(1, 4)
    # KL per dim: 0, 0.5, 0, 0 -> floored: 0.25, 0.5, 0.25, 0.25 = 1.25 nats; beta 0.5.
    loss.set_keys(loc="loc", scale="scale")
    td = TensorDict({"pixels": torch.rand(1, 3, 16, 16), "loc": loc, "scale": scale}, [1])
    out = loss(td)
    assert math.isclose(float(out["loss_kl"]), 0.5 * 1.25, rel_tol=1e-6)
    assert math.isclose(float(out["kl"]), 0.5, rel_tol=1e-6)  # the diagnostic has no floor
    # Below the floor a dimension gets no gradient from the KL term.
    loc = loc.clone().requires_grad_(True)
    td = TensorDict({"pixels": torch.rand(1, 3, 16, 16), "loc": loc, "scale": scale}, [1])
    loss(td)["loss_kl"].backward()
    assert loc.grad[0, 0] == 0 and loc.grad[0, 1] > 0


def test_foreground_and_edge_weights_known_answer():
    x = torch.zeros(3, 3, 8, 8)
    x[0, :, 2:4, 2:4] = 1.0
    fg = pixel_weights(x, "foreground")
    assert fg.shape == x.shape and fg[0, :, 2:4, 2:4].eq(1).all() and fg.sum() == 3 * 4
    edges = pixel_weights(x, "edges")
    assert edges[0].amax() == 1.0 and edges[0, :, 0, 0].eq(0).all() and edges[1:].eq(0).all()
    assert edges[0, 0, 2, 2] > 0 and edges[0, 0, 6, 6] == 0
    with pytest.raises(ValueError, match="kind must be one of"):
        pixel_weights(x, "sky")


def test_weighted_reconstruction_term_sums_masked_nll_and_trains():
    loss = _loss(recon_weighting="foreground", recon_weight=2.0)
    pixels = torch.zeros(4, 3, 16, 16)
    pixels[0, :, 4:8, 4:8] = 1.0
    out = loss(TensorDict({"pixels": pixels}, [4]))
    assert "loss_weighted_reconstruction" in out.keys()
    assert out["loss_weighted_reconstruction"] > 0
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.decoder.parameters())


def test_weighted_term_value_matches_a_hand_computation():
    loss = _loss(recon_weighting="edges", recon_weight=1.5).eval()
    loss.deterministic = True
    pixels = torch.rand(2, 3, 16, 16, generator=torch.Generator().manual_seed(2))
    out = loss(TensorDict({"pixels": pixels}, [2]))
    logits = loss.decoder(loss.encoder(pixels))
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, pixels, reduction="none")
    expect = 1.5 * (pixel_weights(pixels, "edges") * bce).sum((1, 2, 3)).mean()
    assert torch.allclose(out["loss_weighted_reconstruction"], expect, rtol=1e-5)


def test_batch_pixel_weights_shapes_dtypes_and_errors():
    from trl_staterep.objectives.vae import batch_pixel_weights

    x = torch.zeros(2, 3, 4, 4)
    ids = torch.zeros(2, 4, 4, dtype=torch.uint8)
    ids[0, 0, 0] = 3
    w = batch_pixel_weights(ids, x, "object_ids")
    assert w.shape == x.shape and w.dtype == x.dtype and w.sum() == 3  # 3 channels, 1 pixel
    soft = torch.full((2, 1, 4, 4), 0.5)
    assert torch.equal(batch_pixel_weights(soft, x), torch.full_like(x, 0.5))
    assert torch.equal(batch_pixel_weights(ids.bool().unsqueeze(1).expand(2, 3, 4, 4), x), w)
    with pytest.raises(ValueError, match="'m' has shape \\[2, 5, 4\\], expected"):
        batch_pixel_weights(torch.zeros(2, 5, 4), x, "m")
    with pytest.raises(ValueError, match="'m' has shape \\[2, 4, 4, 1\\]"):
        batch_pixel_weights(torch.zeros(2, 4, 4, 1), x, "m")  # HWC is not a layout it takes
    with pytest.raises(ValueError, match="must lie in \\[0, 1\\]"):
        batch_pixel_weights(torch.full((2, 4, 4), 2.0), x, "m")
    with pytest.raises(TypeError, match="'m' must be a tensor"):
        batch_pixel_weights(None, x, "m")
    # dilate: one pixel grows to its 3x3 (5x5) square, cut at the border.
    grown = batch_pixel_weights(ids, x, "object_ids", dilate=1)
    assert grown[0, 0].sum() == 4 and grown[0, :, :2, :2].eq(1).all()  # the corner pixel
    assert batch_pixel_weights(ids, x, dilate=2)[0, 0].sum() == 9 and grown[1].sum() == 0


def test_mask_term_sums_the_nll_on_the_batch_weights():
    loss = _loss(recon_mask_key="object_ids", recon_mask_weight=3.0).eval()
    loss.deterministic = True
    pixels = torch.rand(2, 3, 16, 16, generator=torch.Generator().manual_seed(2))
    ids = torch.zeros(2, 16, 16, dtype=torch.uint8)
    ids[0, 4:8, 4:8], ids[1, 10:12, 2:9] = 1, 2
    out = loss(TensorDict({"pixels": pixels, "object_ids": ids}, [2]))
    logits = loss.decoder(loss.encoder(pixels))
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, pixels, reduction="none")
    mask = (ids > 0).float().unsqueeze(1)
    expect = 3.0 * (mask * bce).sum((1, 2, 3)).mean()
    assert torch.allclose(out["loss_mask_reconstruction"], expect, rtol=1e-5)
    # Everything else is the plain loss's (the term only adds), and it trains the decoder.
    plain = _loss().eval()
    plain.deterministic = True
    ref = plain(TensorDict({"pixels": pixels}, [2]))
    assert set(out.keys()) == set(ref.keys()) | {"loss_mask_reconstruction"}
    for k in ref.keys():
        assert torch.equal(out[k], ref[k]), k
    out["loss_mask_reconstruction"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.decoder.parameters())
    # With edges as well, both terms are there (arm and objects).
    both = _loss(
        recon_weighting="edges", recon_weight=1.0, recon_mask_key="object_ids", recon_mask_weight=1
    )(TensorDict({"pixels": pixels, "object_ids": ids}, [2]))
    assert {"loss_weighted_reconstruction", "loss_mask_reconstruction"} <= set(both.keys())


def test_mask_term_errors_name_the_key():
    loss = _loss(recon_mask_key="object_ids", recon_mask_weight=1.0)
    with pytest.raises(KeyError, match="recon_mask_key 'object_ids' is not in the batch"):
        loss(_batch())
    bad = TensorDict({"pixels": _batch()["pixels"], "object_ids": torch.zeros(6, 8, 8)}, [6])
    with pytest.raises(ValueError, match="'object_ids' has shape \\[6, 8, 8\\], expected"):
        loss(bad)
    with pytest.raises(ValueError, match="recon_mask_weight > 0 needs recon_mask_key"):
        _loss(recon_mask_weight=1.0)
    with pytest.raises(ValueError, match="recon_mask_key must be a batch key"):
        _loss(recon_mask_key=3, recon_mask_weight=1.0)
    with pytest.raises(ValueError, match="recon_mask_dilate must be an int"):
        _loss(recon_mask_key="object_ids", recon_mask_weight=1.0, recon_mask_dilate=1.5)
    with pytest.raises(ValueError, match="recon_mask_weight must be"):
        _loss(recon_mask_key="object_ids", recon_mask_weight=-1.0)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"free_bits": -1.0}, "free_bits must be"),
        ({"recon_weight": float("nan")}, "recon_weight must be"),
        ({"recon_weighting": "sky"}, "recon_weighting must be one of"),
    ],
)
def test_bad_options(kw, match):
    with pytest.raises(ValueError, match=match):
        _loss(**kw)


def test_make_loss_passes_the_new_options():
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8}
    loss = make_loss(
        {
            "loss": "vae",
            "beta": 0.1,
            "free_bits": 0.5,
            "recon_weighting": "edges",
            "recon_weight": 1.0,
        },
        build_encoder(cfg),
        build_decoder(cfg),
    )
    assert (loss.free_bits, loss.recon_weighting, loss.recon_weight) == (0.5, "edges", 1.0)
    masked = make_loss(
        {"loss": "vae", "recon_mask_key": "object_ids", "recon_mask_weight": 10.0},
        build_encoder(cfg),
        build_decoder(cfg),
    )
    assert (masked.recon_mask_key, masked.recon_mask_weight) == ("object_ids", 10.0)


# --------------------------------------------------------------------------- the screen recipe
@pytest.fixture(scope="module")
def screen():
    from tests.helpers import load_script

    return load_script("recipes/compare_encoders.py", "compare_encoders_recipe")


def test_grid_candidates_replace_latent_and_beta_only(screen):
    base = {
        "encoder": {"family": "conv", "latent_dim": 10, "width": 32},
        "loss": {"beta": 0.1, "recon_weighting": "foreground", "recon_weight": 10.0},
        "epochs": 3,
    }
    grid = screen.grid_candidates(base, [1, 10, 1000], [0.1, 10.0])
    # Latent 10 comes first, so a grid stopped early still has the target cell.
    assert list(grid)[:2] == ["grid_lat10_beta0.1", "grid_lat10_beta10"]
    assert len(grid) == 6
    cell = grid["grid_lat1000_beta10"]
    assert cell["encoder"] == {"family": "conv", "latent_dim": 1000, "width": 32}
    assert cell["loss"] == {"beta": 10.0, "recon_weighting": "foreground", "recon_weight": 10.0}
    assert base["encoder"]["latent_dim"] == 10 and base["loss"]["beta"] == 0.1  # not mutated
    assert screen.writeup_figure8()[(10, 0.1)] == 0.54


def test_grid_base_sets_epochs_and_a_per_cell_budget(screen):
    base = {"epochs": 100, "stop": {"plateau": 0.001, "patience": 3, "budget_s": 1500}}
    cell = screen.grid_base(base, epochs=3, budget_s=120)
    assert cell == {"epochs": 3, "stop": {"plateau": 0.001, "patience": 3, "budget_s": 120.0}}
    assert base["stop"]["budget_s"] == 1500  # not mutated
    assert screen.grid_base({"epochs": 5}, budget_s=60)["stop"] == {"budget_s": 60.0}
    for bad in ({"epochs": 0}, {"budget_s": -1.0}, {"budget_s": 0}):
        with pytest.raises(SystemExit, match="--grid-"):
            screen.grid_base(base, **bad)


def test_split_episodes_holds_out_the_last_episodes(screen):
    td = TensorDict({"episode": torch.tensor([0, 0, 1, 1, 1, 2, 3, 3, 4, 4])}, [10])
    train, test = screen.split_episodes(td, 0.4)  # 2 of the 5 episodes
    assert train.tolist() == [0, 1, 2, 3, 4, 5] and test.tolist() == [6, 7, 8, 9]
    both = screen.split_episodes(td, 0.0)
    assert both[0].tolist() == both[1].tolist() == list(range(10))


def test_candidates_file_errors_name_the_candidate(screen, tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("candidates:\n  bad:\n    encoder: {latent_dim: 4}\n    epoch: 3\n")
    with pytest.raises(SystemExit, match="'bad'.*unknown keys \\['epoch'\\]"):
        screen.load_candidates(path)


@pytest.mark.slow
def test_screen_trains_probes_and_reuses_a_candidate(screen, tmp_path, monkeypatch):
    # End to end on real KukaGrasp frames: one tiny candidate is trained on the first
    # episodes, probed on the held-out ones, its grid drawn; a second call reuses it.
    import json
    import sys

    from trl_staterep.data import collect_frames

    collect_frames(
        tmp_path / "f",
        "KukaGrasp",
        60,
        image_size=32,
        episode_steps=10,
        env_kwargs={"num_objects": 2},
        progress=False,
    )
    cands = tmp_path / "c.yaml"
    cands.write_text(
        "defaults: {epochs: 2, batch_size: 16}\ncandidates:\n  tiny:\n"
        "    encoder: {family: conv, latent_dim: 3, width: 8}\n"
        "    stop: {plateau: 0.5, patience: 1, budget_s: 1.0e+9}\n"
        "    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 1.0}\n"
    )
    argv = [
        "compare_encoders.py",
        "--frames",
        str(tmp_path / "f"),
        "--train",
        str(cands),
        "--holdout",
        "0.34",
        "--runs",
        str(tmp_path / "runs"),
        "--figures",
        str(tmp_path / "fig"),
        "--out",
        str(tmp_path / "out.json"),
    ]
    monkeypatch.setattr(sys, "argv", argv)
    screen.main()
    out = json.loads((tmp_path / "out.json").read_text())
    row = out["encoders"]["tiny"]
    assert out["train_frames"] + out["n"] == 60 and 0 < out["n"] < 30  # the last 2 episodes
    for key in ("mse", "r2_state", "r2_ee_xy", "r2_gripper_height", "r2_nearest_object"):
        assert math.isfinite(row[key]), key
    assert (tmp_path / "fig" / "tiny_reconstruction.png").stat().st_size > 0
    first = json.loads((tmp_path / "runs" / "tiny" / "screen.json").read_text())
    # The per-epoch log: 2 epochs, too few for the plateau test (the first is no baseline).
    epochs = (tmp_path / "runs" / "tiny" / "epochs.jsonl").read_text().splitlines()
    assert [json.loads(r)["epoch"] for r in epochs] == [1, 2]
    assert len(first["epoch_losses"]) == 2 and first["stopped"] is None
    screen.main()  # reused: same encoder, same figures
    again = json.loads((tmp_path / "out.json").read_text())["encoders"]["tiny"]
    assert again["train_time_s"] == first["train_time_s"] and again["mse"] == row["mse"]


def test_probe_grouped_split_keeps_episodes_whole_and_stops_memorising():
    # Each episode has its own constant target (an object layout); a latent that only
    # identifies the episode (one-hot) predicts it on a frame split, not on an episode split.
    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(40), 10)
    target = rng.normal(size=40)[episodes]
    z = np.eye(40)[episodes] + 1e-3 * rng.normal(size=(400, 40))
    assert linear_probe_r2(z, target)["r2"] > 0.99
    grouped = linear_probe_r2(z, target, groups=episodes)
    assert grouped["r2"] < 0.1
    assert grouped["n_train"] % 10 == 0 and grouped["n_train"] >= 0.8 * 400
    # Without groups the result is what it always was.
    assert (
        linear_probe_r2(z, target, seed=3)["r2"]
        == linear_probe_r2(z, target, seed=3, groups=None)["r2"]
    )
    with pytest.raises(ValueError, match="groups must have N = 400"):
        linear_probe_r2(z, target, groups=episodes[:-1])


@pytest.mark.parametrize(
    ("group", "mode"), [("frozen_screen", "frozen"), ("finetune_screen", "finetune")]
)
def test_screen_encoder_configs_compose_with_the_screen_checkpoint(group, mode):
    # Step 3's configs: the mode's schema, and the checkpoint the screen's candidate writes.
    from hydra import compose, initialize_config_dir

    from trl_staterep.configs import register_configs

    root = Path(__file__).resolve().parents[1]
    register_configs()
    with initialize_config_dir(str(root / "recipes" / "configs" / "ppo_vae"), version_base=None):
        cfg = compose("config", overrides=[f"encoder={group}"])
    assert cfg.encoder.mode == mode and cfg.vae.latent_dim == 10
    name = Path(cfg.encoder.checkpoint).parent.name
    cands_file = root / "results" / "ppo_vae_encoders_candidates_s13.yaml"
    spec = yaml.safe_load(cands_file.read_text())["candidates"][name]
    assert spec["encoder"]["latent_dim"] == 10 and spec["loss"]["beta"] == 0.1
    # The queue script that rebuilds it writes to the same path.
    queue = (root / "tools" / "studies" / "ppo_vae" / "runs_s13.sh").read_text()
    assert f"ENC={cfg.encoder.checkpoint}" in queue


# --- known answers for the session-8 mutation survivors of grasp_targets / linear_probe_r2 ---


def test_grasp_targets_boundaries_radius_strict_and_the_tray_floor_inclusive():
    from trl_staterep.eval.representation import KUKA_TRAY_FLOOR, grasp_targets

    ee = np.array([[0.0, 0.0, 0.2]])
    at_radius = np.array([[[3.0, 4.0, 0.0]]])  # xy distance exactly 5
    out = grasp_targets(ee, at_radius, radius=5)
    assert out["nearest_object_distance"].tolist() == [5.0]
    assert out["object_under_gripper"].tolist() == [0.0]  # "under" is strictly inside
    on_floor = np.array([[[3.0, 4.0, 0.0], [1.0, 0.0, KUKA_TRAY_FLOOR]]])
    out = grasp_targets(ee, on_floor, radius=5)  # an object on the floor height is in the tray
    assert out["nearest_object_xy"].tolist() == [[1.0, 0.0]]
    assert out["object_under_gripper"].tolist() == [1.0]


def test_grasp_targets_bad_inputs_name_the_argument():
    from trl_staterep.eval.representation import grasp_targets

    ee, obj = np.zeros((1, 3)), np.zeros((1, 2, 3))
    with pytest.raises(TypeError, match="ee_position"):
        grasp_targets("x", obj)
    with pytest.raises(TypeError, match="object_positions"):
        grasp_targets(ee, "x")
    for shape in [(1, 2, 2), (1, 0, 3)]:
        with pytest.raises(ValueError, match="object_positions must be"):
            grasp_targets(ee, np.zeros(shape))
    with pytest.raises(ValueError, match="radius"):
        grasp_targets(ee, obj, radius=True)


def test_linear_probe_groups_split_counts_and_seeding():
    from trl_staterep.eval.representation import linear_probe_r2

    rng = np.random.default_rng(0)
    z = rng.normal(size=(40, 3))
    s = z @ rng.normal(size=(3, 2)) + 0.1 * rng.normal(size=(40, 2))
    groups = np.repeat(np.arange(4), 10)  # 4 equal groups of 10
    # half the samples: the second group completes them (2 groups, 20 frames)
    assert linear_probe_r2(z, s, train_fraction=0.5, groups=groups)["n_train"] == 20
    # 95 %: all four would be needed, but one group is always kept for the test split
    out = linear_probe_r2(z, s, train_fraction=0.95, groups=groups)
    assert (out["n_train"], out["n_test"]) == (30, 10)
    # a column of labels is the same labels (the same split: equal up to rounding -- the
    # solve's float sums differed in the last bit between two identical calls, session 9)
    col = linear_probe_r2(z, s, train_fraction=0.5, groups=groups[:, None])
    np.testing.assert_allclose(
        col["r2_per_dim"], linear_probe_r2(z, s, 0.5, groups=groups)["r2_per_dim"], rtol=1e-12
    )
    # the split depends on `seed` only, not on torch's global RNG
    uneven = np.repeat(np.arange(8), np.arange(1, 9))[:36]
    zz, ss = z[:36], s[:36]
    results = []
    for global_seed in (1, 2, 3):
        torch.manual_seed(global_seed)
        results.append(linear_probe_r2(zz, ss, train_fraction=0.5, seed=7, groups=uneven))
    for r in results[1:]:
        assert r["n_train"] == results[0]["n_train"]
        np.testing.assert_allclose(r["r2_per_dim"], results[0]["r2_per_dim"], rtol=1e-12)


def test_should_stop_plateau_patience_and_budget(screen):
    def log(losses, dt=10.0):
        return [{"epoch": e, "loss": v, "train_s": dt * e} for e, v in enumerate(losses, 1)]

    falling = log([100.0, 80.0, 70.0, 60.0])
    assert screen.should_stop(falling, {"plateau": 0.01}) is None
    flat = log([100.0, 80.0, 79.9, 79.95])
    assert screen.should_stop(flat, {"plateau": 0.01}).startswith("plateau")
    # A longer patience looks back past the flat stretch: 80 -> 79.9 is still < 1 %,
    # but a 3-epoch window with the 80 in it compares against the first epoch only.
    assert screen.should_stop(flat, {"plateau": 0.01, "patience": 3}) is None
    # One noisy epoch does not stop it when the best of the window still improved.
    noisy = log([100.0, 80.0, 70.0, 75.0])
    assert screen.should_stop(noisy, {"plateau": 0.01, "patience": 2}) is None
    assert screen.should_stop(falling, {"budget_s": 40}).startswith("budget")
    assert screen.should_stop(falling, {"budget_s": 41}) is None
    assert screen.should_stop([], {"budget_s": 1}) is None


@pytest.mark.parametrize(
    "stop, match",
    [
        ({"plateu": 0.01}, "'stop' must be a mapping"),
        ([0.01], "'stop' must be a mapping"),
        ({}, "'stop' must be a mapping"),
        ({"plateau": -0.1}, "stop.plateau must be a positive number"),
        ({"plateau": 0.01, "patience": 1.5}, "stop.patience must be a positive integer"),
        ({"budget_s": True}, "stop.budget_s must be a positive number"),
        ({"patience": 2}, "stop.patience needs stop.plateau"),
    ],
)
def test_candidate_stop_errors_name_the_key(screen, tmp_path, stop, match):
    import json

    path = tmp_path / "c.yaml"
    path.write_text(
        "candidates:\n  c:\n    encoder: {latent_dim: 4}\n    stop: " + json.dumps(stop) + "\n"
    )
    with pytest.raises(SystemExit, match=match):
        screen.load_candidates(path)
    ok = tmp_path / "ok.yaml"
    ok.write_text("candidates:\n  c:\n    encoder: {latent_dim: 4}\n    stop: {plateau: 0.01}\n")
    assert screen.load_candidates(ok)["c"]["stop"] == {"plateau": 0.01}


@pytest.mark.slow
def test_screen_trains_an_object_mask_candidate(screen, tmp_path, monkeypatch):
    # End to end with KukaGrasp(object_mask=True) frames: the candidate's loss reads
    # object_ids from the batches, and the probe rows add the object pixels' MSE.
    import json
    import sys

    from trl_staterep.data import collect_frames

    ds = collect_frames(
        tmp_path / "f",
        "KukaGrasp",
        60,
        image_size=32,
        episode_steps=10,
        env_kwargs={"num_objects": 2, "object_mask": True},
        progress=False,
    )
    ids = ds.data["object_ids"][: len(ds)]
    assert ids.shape == (60, 32, 32) and ids.dtype == torch.uint8 and (ids > 0).any()
    cands = tmp_path / "c.yaml"
    cands.write_text(
        "defaults: {epochs: 1, batch_size: 16}\ncandidates:\n  m:\n"
        "    encoder: {family: conv, latent_dim: 3, width: 8}\n"
        "    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 1.0,\n"
        "           recon_mask_key: object_ids, recon_mask_weight: 10.0}\n"
        "  nokey:\n    encoder: {family: conv, latent_dim: 3, width: 8}\n"
        "    loss: {recon_mask_key: masks, recon_mask_weight: 1.0}\n"
    )
    argv = ["compare_encoders.py", "--frames", str(tmp_path / "f"), "--train", str(cands)]
    argv += ["--holdout", "0.34", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "o")]
    monkeypatch.setattr(sys, "argv", [*argv, "--only", "m"])
    screen.main()
    row = json.loads((tmp_path / "o").read_text())["encoders"]["m"]
    assert math.isfinite(row["mse_objects"]) and math.isfinite(row["r2_ee_xy"])
    summary = json.loads((tmp_path / "runs" / "m" / "screen.json").read_text())
    assert len(summary["epoch_losses"]) == 1
    monkeypatch.setattr(sys, "argv", [*argv, "--only", "nokey"])
    with pytest.raises(SystemExit, match="recon_mask_key 'masks' is not in the frames"):
        screen.main()


# --- session 12: the nonlinear probes beside the linear one ---------------------------------
def test_probe_split_is_linear_probes_split():
    from trl_staterep.eval.representation import probe_split

    rng = np.random.default_rng(1)
    z, s = rng.normal(size=(60, 3)), rng.normal(size=(60, 2))
    groups = np.repeat(np.arange(12), 5)
    tr, te = probe_split(60, 0.8, seed=4, groups=groups)
    assert len(tr) == linear_probe_r2(z, s, seed=4, groups=groups)["n_train"]
    assert not set(groups[tr.numpy()]) & set(groups[te.numpy()])  # whole episodes
    with pytest.raises(ValueError, match="my_probe: train_fraction"):
        probe_split(60, 1.5, where="my_probe")


@pytest.mark.parametrize("kind", ["knn", "mlp"])
def test_nonlinear_probe_reads_what_a_linear_probe_misses(kind):
    from trl_staterep.eval.representation import nonlinear_probe_r2

    rng = np.random.default_rng(0)
    z = rng.uniform(-1, 1, size=(600, 2))
    s = np.c_[np.sin(3 * z[:, 0]) * np.cos(3 * z[:, 1]), np.abs(z[:, 0])]
    groups = np.repeat(np.arange(60), 10)
    out = nonlinear_probe_r2(z, s, kind=kind, groups=groups)
    assert linear_probe_r2(z, s, groups=groups)["r2"] < 0.3 < 0.8 < out["r2"]
    assert out["n_train"] == linear_probe_r2(z, s, groups=groups)["n_train"]
    assert set(out["params"]) == {"n_neighbors"} if kind == "knn" else {"alpha"}
    again = nonlinear_probe_r2(z, s, kind=kind, groups=groups)
    assert again["r2"] == out["r2"]  # seeded


def test_nonlinear_probe_bad_input_names_the_argument():
    from trl_staterep.eval.representation import nonlinear_probe_r2

    z = np.zeros((20, 2))
    with pytest.raises(ValueError, match="kind must be one of"):
        nonlinear_probe_r2(z, z, kind="svm")
    with pytest.raises(ValueError, match="cv must be an int >= 2"):
        nonlinear_probe_r2(z, z, cv=1)


@pytest.mark.parametrize("ridge", [float("nan"), float("inf"), -1.0, True, "0.1"])
def test_linear_probe_refuses_a_ridge_that_is_not_a_finite_number_ge_0(ridge):
    # Audit 19: NaN or inf ended in a PyTorch internal assert inside lstsq.
    z = np.random.default_rng(0).normal(size=(40, 3))
    with pytest.raises(ValueError) as err:
        linear_probe_r2(z, z, ridge=ridge)
    assert err.value.args[0] == (
        f"linear_probe_r2: ridge must be a finite number >= 0.0, got {ridge!r}"
    )


def test_probe_arguments_take_numpy_scalars():
    # Audit 19: numpy scalars (a count or penalty computed with numpy) were refused with
    # messages that contradicted themselves ("ridge must be >= 0, got np.float32(0.1)").
    from trl_staterep.eval.representation import knn_mse, nonlinear_probe_r2, probe_split

    rng = np.random.default_rng(0)
    z = rng.normal(size=(40, 3))
    s = z @ rng.normal(size=(3, 2))
    want = linear_probe_r2(z, s, ridge=float(np.float32(0.1)))
    got = linear_probe_r2(z, s, ridge=np.float32(0.1))
    np.testing.assert_array_equal(got["r2_per_dim"], want["r2_per_dim"])
    assert knn_mse(z, s, k=np.int64(2), chunk_size=np.int32(7)) == knn_mse(z, s, k=2)
    assert nonlinear_probe_r2(z, s, cv=np.int64(3))["r2"] == nonlinear_probe_r2(z, s, cv=3)["r2"]
    tr, _ = probe_split(40, np.float32(0.75))
    assert len(tr) == 30
    with pytest.raises(ValueError) as err:
        knn_mse(z, s, k=np.int64(40))
    assert err.value.args[0] == "knn_mse: k must be an int in [1, 39], got np.int64(40)"


def test_probe_split_with_one_group_says_two_are_needed():
    # Audit 19: one group left "0 train / 10 test samples", which hid the cause.
    from trl_staterep.eval.representation import probe_split

    with pytest.raises(ValueError) as err:
        probe_split(10, groups=np.zeros(10), where="linear_probe_r2")
    assert err.value.args[0] == (
        "linear_probe_r2: groups must hold at least 2 distinct groups (one to train on, one "
        "to test on), got 1"
    )


def test_probe_rows_nonlinear_suffixes_the_grasp_labels(screen):
    rng = np.random.default_rng(0)
    n = 120
    state = np.c_[rng.uniform(0.4, 0.6, (n, 2)), rng.uniform(0.1, 0.4, (n, 1)), np.zeros((n, 1))]
    objs = np.c_[rng.uniform(0.4, 0.6, (n, 2)), np.full((n, 1), -0.15)]
    truth = {"state": state, "object_positions": objs}
    grasp = screen.grasp_targets(state, objs)
    z = np.c_[state[:, :3], objs[:, :2]]
    groups = np.repeat(np.arange(24), 5)
    row = screen.probe_rows(z, truth, grasp, groups, probe="knn")
    assert set(row) == {f"{k}_knn" for k in screen.GRASP_PROBES}
    assert row["r2_gripper_height_knn"] > 0.8
    lin = screen.probe_rows(z, truth, grasp, groups)
    assert {"r2_state", "r2_objects", "under_rate", *screen.GRASP_PROBES} == set(lin)


def test_the_probes_are_public_in_trl_staterep_eval():
    """Every public name of eval.representation is importable from trl_staterep.eval."""
    import trl_staterep.eval as ev
    from trl_staterep.eval import representation

    missing = [n for n in representation.__all__ if n != "KUKA_TRAY_FLOOR" and n not in ev.__all__]
    assert not missing and all(
        getattr(ev, n) is getattr(representation, n)
        for n in ev.__all__
        if n in representation.__all__
    )


def test_screen_cli_refusals_and_heatmap_with_out(screen, tmp_path, monkeypatch):
    """An audit of compare_encoders.py: --heatmap with --out crashed before the JSON, frames
    without pixels gave a raw KeyError, a holdout of one episode failed deep in the probe, a
    repeated --encoders name replaced the first, --only was ignored without --train, and a
    finished candidate was reused on other frames."""
    import json
    import sys

    from trl_staterep.data import collect_frames
    from trl_staterep.modules import build_encoder, save_encoder

    collect_frames(
        tmp_path / "f", "PointMassPush", 40, image_size=16, episode_steps=5, progress=False
    )
    enc = build_encoder({"family": "conv", "latent_dim": 3, "image_size": 16, "width": 4})
    save_encoder(tmp_path / "a.pt", enc)

    def run(*args):
        monkeypatch.setattr(sys, "argv", ["compare_encoders.py", "--frames", *args])
        screen.main()

    frames = str(tmp_path / "f")
    a = f"a={tmp_path / 'a.pt'}"
    run(
        frames,
        "--encoders",
        a,
        "--heatmap",
        str(tmp_path / "h.png"),
        "--out",
        str(tmp_path / "o.json"),
    )
    out = json.loads((tmp_path / "o.json").read_text())
    assert out["n"] > 0 and "a" in out["encoders"] and (tmp_path / "h.png").stat().st_size
    with pytest.raises(SystemExit, match="the name 'a' is given twice"):
        run(frames, "--encoders", a, a)
    with pytest.raises(SystemExit, match="--only picks among the candidates of --train"):
        run(frames, "--encoders", a, "--only", "a")
    with pytest.raises(
        SystemExit, match=r"holds out 1 of \d+ episodes; the probes need at least 2"
    ):
        run(frames, "--encoders", a, "--holdout", "0.1")
    nopix = tmp_path / "nopix"
    data = screen.open_complete_dataset(tmp_path / "f").data
    td = data[: len(data)].to_tensordict()
    td.rename_key_("pixels", "image")
    from trl_staterep.data import MemmapDataset

    MemmapDataset(nopix, max_size=len(td), metadata={"complete": True}).extend(td)
    with pytest.raises(SystemExit, match="no 'pixels' entry"):
        run(str(nopix), "--encoders", a)
    # A finished candidate trained on other frames is not reused.
    runs = tmp_path / "runs"
    (runs / "tiny").mkdir(parents=True)
    cand = {
        "epochs": 1,
        "batch_size": 8,
        "lr": 1e-3,
        "seed": 0,
        "encoder": {"family": "conv", "latent_dim": 3, "width": 4},
    }
    (runs / "tiny" / "screen.json").write_text(
        json.dumps(
            {
                "candidate": cand,
                "encoder_path": str(tmp_path / "a.pt"),
                "train_time_s": 1.0,
                "frames": 7,
            }
        )
    )
    with pytest.raises(SystemExit, match="was trained on other frames"):
        screen.train_candidate("tiny", cand, td.rename_key_("image", "pixels"), runs)


def test_linear_probe_warns_when_it_has_no_more_samples_than_latent_dims():
    """With n_train <= D the ridge probe interpolates noise: the R^2 is the split's luck."""
    import warnings

    from trl_staterep.eval.representation import linear_probe_r2

    rng = np.random.default_rng(0)
    z, s = rng.normal(size=(10, 16)), rng.normal(size=(10, 2))
    with pytest.warns(UserWarning, match=r"8 training samples for a 16-D latent"):
        linear_probe_r2(z, s)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        linear_probe_r2(rng.normal(size=(40, 3)), rng.normal(size=(40, 2)))


@pytest.mark.parametrize(
    "bad, match",
    [
        ("lr: -1.0", r"candidate 'second': lr must be a finite number > 0"),
        ("epochs: 0", r"candidate 'second': epochs must be an int >= 1"),
        ("encoder: {family: conv, latent_dim: 0}", r"candidate 'second': .*latent_dim"),
        ("loss: {betta: 0.1}", r"candidate 'second': .*betta"),
    ],
)
def test_screen_refuses_a_bad_candidate_before_any_trains(
    screen, tmp_path, monkeypatch, bad, match
):
    """A grid's later candidate with a bad lr, size, encoder or loss option failed only when
    training reached it, after every earlier candidate had trained."""
    import sys

    from trl_staterep.data import collect_frames

    collect_frames(
        tmp_path / "f", "PointMassPush", 24, image_size=16, episode_steps=4, progress=False
    )
    second = "    encoder: {family: conv, latent_dim: 3, width: 4}\n"
    key = bad.split(":")[0]
    second = f"    {bad}\n" if key == "encoder" else second + f"    {bad}\n"
    cands = tmp_path / "c.yaml"
    cands.write_text(
        "defaults: {epochs: 1, batch_size: 8}\ncandidates:\n"
        "  first:\n    encoder: {family: conv, latent_dim: 3, width: 4}\n"
        f"  second:\n{second}"
    )
    argv = ["compare_encoders.py", "--frames", str(tmp_path / "f"), "--train", str(cands)]
    argv += ["--holdout", "0.5", "--runs", str(tmp_path / "runs")]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match=match):
        screen.main()
    assert not (tmp_path / "runs" / "first").exists()  # nothing trained
    # A --reference that names no encoder nor candidate: refused before training, too.
    cands.write_text(
        "defaults: {epochs: 1, batch_size: 8}\ncandidates:\n"
        "  first:\n    encoder: {family: conv, latent_dim: 3, width: 4}\n"
    )
    monkeypatch.setattr(sys, "argv", [*argv, "--reference", "frist"])
    with pytest.raises(SystemExit, match=r"--reference 'frist' is not one of \['first'\]"):
        screen.main()
    assert not (tmp_path / "runs" / "first").exists()
