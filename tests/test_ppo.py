"""PPO library (trl_staterep.rl) and the ppo_vae recipe, on tiny PointMassPush images."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs import Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from tests.helpers import load_script
from trl_staterep.modules import build_decoder, build_encoder, save_encoder
from trl_staterep.objectives.vae import VAELoss
from trl_staterep.rl.collection import add_episode_stats
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.evaluation import (
    bootstrap_interval,
    evaluate_gym_policy,
    evaluate_policy,
    image_strip,
    summarise_episodes,
    t_interval,
    wilson_interval,
)
from trl_staterep.rl.frames import FrameSink
from trl_staterep.rl.loop import load_ppo_checkpoint, train_ppo
from trl_staterep.rl.models import NatureCNN, make_ppo_models
from trl_staterep.rl.update import RepresentationAuxLoss, make_ppo_loss
from trl_staterep.transforms.encoder import EncoderTransform

ROOT = Path(__file__).resolve().parents[1]
SIZE = 32
SMALL_CNN = {"channels": [8, 8, 8], "kernels": [4, 3, 3], "strides": [2, 2, 1], "features_dim": 32}
ENV_KW = {"reward_type": "dense", "terminate_on_success": True, "max_episode_steps": 16}
TINY = {"total_frames": 64, "frames_per_batch": 32, "minibatch_size": 16, "epochs": 2}


def env_fn():
    return PPOEnvFactory("PointMassPush", image_size=SIZE, env_kwargs=ENV_KW)()


def tiny_encoder(latent: int = 4):
    return build_encoder({"family": "conv", "latent_dim": latent, "image_size": SIZE, "width": 4})


def params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def changed(before: list[torch.Tensor], module: nn.Module) -> bool:
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


def collected_batch(models, env, n: int = 32):
    """A rollout with GAE applied, as train_ppo's minibatches look."""
    with torch.no_grad():  # as collectors roll out
        td = add_episode_stats(env).rollout(n, models.actor, break_when_any_done=False)
    loss, gae = make_ppo_loss(
        models.actor, models.critic, PPOConfig(frames_per_batch=n, minibatch_size=n)
    )
    with torch.no_grad():
        gae(td)
    return td, loss


# ------------------------------------------------------------------------------- models
@pytest.mark.parametrize("arch", ["cnn", "mlp", "frozen", "finetune"])
def test_models_output_shapes_and_bounds(arch):
    env = env_fn()
    kwargs = {}
    if arch == "frozen":
        env = TransformedEnv(env, EncoderTransform(tiny_encoder()))
    elif arch == "finetune":
        kwargs["encoder"] = tiny_encoder()
    elif arch == "cnn":
        kwargs["cnn"] = SMALL_CNN
    m = make_ppo_models(env, arch, **kwargs)
    td = env.rollout(5, m.actor, break_when_any_done=False)
    assert td["action"].shape == (5, 2)
    assert td["action_log_prob"].shape == (5,)
    assert bool((td["action"].abs() <= 1).all())
    assert m.critic(td)["state_value"].shape == (5, 1)
    assert (m.operator is not None) == (arch in ("cnn", "finetune"))
    if arch == "finetune":
        assert td["latent"].shape == (5, 4)
    # The deterministic action is tanh(loc) rescaled to the box ([-1, 1] here).
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = m.actor(td[:1].clone())
    torch.testing.assert_close(out["action"], torch.tanh(out["loc"]))


def test_finetune_latent_is_the_encoder_mean():
    enc = tiny_encoder()
    env = env_fn()
    m = make_ppo_models(env, "finetune", encoder=enc)
    td = env.reset()
    with set_exploration_type(ExplorationType.RANDOM):
        out = m.actor(td.clone())
    x = td["pixels"].permute(2, 0, 1).float()[None] / 255
    torch.testing.assert_close(out["latent"], enc.encode(x)[0][0])


def test_mlp_pixels_scaling_flag():
    env = env_fn()
    frame = env.reset()
    for scale, top in ((True, 1.0), (False, 255.0)):
        m = make_ppo_models(env, "mlp", scale_pixels=scale)
        flat = m.critic.module[0](frame["pixels"])
        assert float(flat.max()) <= top and float(flat.max()) > top / 10


def test_models_bad_input():
    env = env_fn()
    with pytest.raises(ValueError, match="architecture must be one of"):
        make_ppo_models(env, "transformer")
    with pytest.raises(ValueError, match="needs an encoder"):
        make_ppo_models(env, "finetune")
    with pytest.raises(ValueError, match="only used with architecture='finetune'"):
        make_ppo_models(env, "cnn", encoder=tiny_encoder())
    with pytest.raises(KeyError, match="latent"):
        make_ppo_models(env, "frozen")
    with pytest.raises(ValueError, match="too small"):
        make_ppo_models(env, "cnn")  # NatureCNN's default kernels need >= 36 px
    with pytest.raises(ValueError, match="activation"):
        make_ppo_models(env, "mlp", activation="sigmoid")
    assert NatureCNN((3, 36, 36))(torch.rand(2, 3, 36, 36)).shape == (2, 512)


class SpecsOnly:
    """What make_ppo_models reads of an env: its specs (a 2-D action in [-1, 1])."""

    def __init__(self, **observations):
        from torchrl.data import Bounded, Composite

        self.action_spec = Bounded(-1.0, 1.0, shape=(2,))
        self.observation_spec = Composite(observations)


@pytest.mark.parametrize("arch", ["cnn", "mlp", "finetune"])
def test_pixel_models_refuse_float_images_declared_outside_0_1(arch):
    """Float frames declared Bounded(0, 255) used to go into the network raw."""
    from torchrl.data import Bounded, Unbounded

    kwargs = {"cnn": {"cnn": SMALL_CNN}, "finetune": {"encoder": tiny_encoder()}}.get(arch, {})
    chw = (3, SIZE, SIZE)
    for low, high in ((0.0, 255.0), (-1.0, 1.0)):
        env = SpecsOnly(pixels=Bounded(low, high, shape=chw))
        with pytest.raises(ValueError, match=r"'pixels' must lie in \[0, 1\].*ToTensorImage"):
            make_ppo_models(env, arch, **kwargs)
    for ok in (
        Bounded(0.0, 1.0, shape=chw),  # what ToTensorImage declares
        Unbounded(shape=chw),  # no bounds declared: nothing to check
        Bounded(0, 255, shape=(SIZE, SIZE, 3), dtype=torch.uint8),
    ):
        make_ppo_models(SpecsOnly(pixels=ok), arch, **kwargs)


def test_frozen_models_refuse_a_latent_of_more_than_one_dimension():
    """A [4, 3] latent used to give [4, 2] actions for a [2] action spec."""
    from torchrl.data import Unbounded

    with pytest.raises(ValueError, match=r"'latent' must be a vector \[d\].*\(4, 3\)"):
        make_ppo_models(SpecsOnly(latent=Unbounded((4, 3))), "frozen", hidden_sizes=[8])
    m = make_ppo_models(SpecsOnly(latent=Unbounded((12,))), "frozen", hidden_sizes=[8])
    assert m.actor(TensorDict(latent=torch.zeros(12)))["action"].shape == (2,)


def test_torchrl_convnet_and_mlp_keep_the_hand_written_layers_names_and_numbers():
    """Issue 11.7: NatureCNN and the heads are TorchRL's ConvNet / MLP; checkpoints of the
    hand-written layers they replaced load strictly and give the same outputs, and one seed
    gives the same initial weights."""
    from torchrl.modules import MLP, ConvNet

    from trl_staterep.rl.models import _head, _orthogonal_

    def old_cnn():  # the layers of NatureCNN before it used TorchRL's pieces
        net = nn.Module()
        net.convs = nn.Sequential(
            nn.Conv2d(3, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        net.linear = nn.Sequential(nn.Linear(64 * 2 * 2, 512), nn.ReLU())
        return net

    torch.manual_seed(0)
    old = old_cnn()
    torch.manual_seed(0)
    new = NatureCNN((3, 48, 48))
    assert isinstance(new.convs, ConvNet) and isinstance(new.linear, MLP)
    assert {k: v.shape for k, v in new.state_dict().items()} == {
        k: v.shape for k, v in old.state_dict().items()
    }
    assert all(torch.equal(v, old.state_dict()[k]) for k, v in new.state_dict().items())
    torch.manual_seed(1)
    other = old_cnn()
    new.load_state_dict(other.state_dict(), strict=True)
    x = torch.rand(2, 5, 3, 48, 48)
    want = other.linear(other.convs(x.reshape(-1, 3, 48, 48))).reshape(2, 5, 512)
    assert torch.equal(new(x), want)

    for hidden in ((64, 64), (32,), ()):
        torch.manual_seed(0)
        head = _head(10, hidden, "tanh", 2, 0.01)
        assert isinstance(head[0], MLP) == bool(hidden)
        torch.manual_seed(0)
        layers, n = [], 10
        for h in hidden:
            layers += [nn.Linear(n, h), nn.Tanh()]
            n = h
        body = nn.Sequential(*layers)
        _orthogonal_(body, math.sqrt(2))  # as _head initialises them, in its order
        last = nn.Linear(n, 2)
        _orthogonal_(last, 0.01)
        ref = nn.Sequential(body, last)
        ref_sd = ref.state_dict()
        assert list(head.state_dict()) == list(ref_sd)
        assert all(torch.equal(v, ref_sd[k]) for k, v in head.state_dict().items())
        torch.manual_seed(1)
        ref = nn.Sequential(nn.Sequential(*layers), nn.Linear(n, 2))
        head.load_state_dict(ref.state_dict(), strict=True)
        z = torch.randn(7, 10)
        assert torch.equal(head(z), ref(z))


@pytest.mark.parametrize("old, new", [("mlp_pixels", "mlp"), ("latent", "frozen")])
def test_old_architecture_spellings_warn_and_build_the_same_models(old, new):
    """One vocabulary: the older names still work, with a DeprecationWarning, and build the
    same modules (same parameter names and, from one seed, the same weights)."""
    env = env_fn()
    if new == "frozen":
        env = TransformedEnv(env, EncoderTransform(tiny_encoder()))
    torch.manual_seed(0)
    ref = make_ppo_models(env, new)
    torch.manual_seed(0)
    with pytest.warns(DeprecationWarning, match=f"{old!r} is now spelled {new!r}"):
        m = make_ppo_models(env, old)
    assert m.architecture == ref.architecture == new
    for a, b in ((m.actor, ref.actor), (m.critic, ref.critic)):
        sa, sb = a.state_dict(), b.state_dict()
        assert list(sa) == list(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)


# ------------------------------------------------------------------------------- config
def test_ppo_config_defaults_and_validation():
    cfg = PPOConfig()
    assert (cfg.total_frames, cfg.frames_per_batch, cfg.minibatch_size, cfg.epochs) == (
        100_000,
        2048,
        1024,
        10,
    )
    assert (cfg.lr, cfg.gamma, cfg.gae_lambda, cfg.clip_epsilon) == (1e-4, 0.99, 0.95, 0.2)
    assert cfg.num_batches == 49 and cfg.updates_per_batch == 20
    with pytest.raises(ValueError, match="unknown key"):
        PPOConfig.from_dict({"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="minibatch_size"):
        PPOConfig(frames_per_batch=64, minibatch_size=128)
    with pytest.raises(ValueError, match="backend"):
        PPOConfig(backend="slurm")
    with pytest.raises(ValueError, match="num_collectors"):
        PPOConfig(num_collectors=2)
    with pytest.raises(ValueError, match="gamma"):
        PPOConfig(gamma=1.5)


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_ray_backend_without_ray_is_a_clear_error():
    m = make_ppo_models(env_fn(), "mlp")
    with pytest.raises(ImportError, match="needs the ray package"):
        train_ppo(
            env_fn,
            m.actor,
            m.critic,
            {**TINY, "backend": "ray", "num_collectors": 2},
            progress=False,
        )


def test_train_ppo_refuses_an_env_instance_and_says_to_pass_a_callable():
    """An instance used to be called as the factory: TorchRL's NotImplementedError."""
    env = env_fn()
    m = make_ppo_models(env, "mlp")
    with pytest.raises(TypeError, match=r"callable.*lambda: env"):
        train_ppo(env, m.actor, m.critic, TINY, progress=False)


# ------------------------------------------------------------------------------- training
class ListLogger:
    def __init__(self):
        self.rows: list[tuple[int, dict]] = []

    def log_scalars(self, metrics, step):
        self.rows.append((step, dict(metrics)))


def test_ppo_iterations_change_weights_and_log(tmp_path):
    m = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
    before_actor, before_critic = params(m.actor), params(m.critic)
    log = ListLogger()
    res = train_ppo(env_fn, m.actor, m.critic, TINY, log, checkpoint_dir=tmp_path, progress=False)
    assert (res.frames, res.batches, res.updates) == (64, 2, 8)
    assert changed(before_actor, m.actor) and changed(before_critic, m.critic)
    assert [step for step, _ in log.rows] == [32, 64]
    last = log.rows[-1][1]
    for key in (
        "train/loss_objective",
        "train/loss_critic",
        "train/loss_entropy",
        "train/kl_approx",
        "train/clip_fraction",
        "train/entropy",
        "time/frames_per_s",
        "train/lr",
    ):
        assert key in last and math.isfinite(last[key]), key
    assert Path(res.checkpoint).is_file()


def _seeded_run(seed: int, **extra):
    """A tiny pixel-CNN run: its final weights and every logged loss."""
    torch.manual_seed(seed)  # the models' initial weights
    m = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
    log = ListLogger()
    train_ppo(env_fn, m.actor, m.critic, {**TINY, "seed": seed, **extra}, log, progress=False)
    losses = [
        (step, {k: v for k, v in row.items() if k.startswith("train/")}) for step, row in log.rows
    ]
    return params(m.actor) + params(m.critic), losses


def _same_weights(a, b) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_same_seed_gives_bit_identical_runs():
    """Issue 12.7: the first episode was unseeded (the collector reset before set_seed)."""
    w0, l0 = _seeded_run(0)
    w1, l1 = _seeded_run(0)
    assert _same_weights(w0, w1)
    assert l0 == l1 and l0[-1][1]["train/loss_critic"] > 0
    w2, l2 = _seeded_run(1)
    assert not _same_weights(w0, w2) and l0 != l2


def test_killed_and_resumed_run_is_the_uninterrupted_run_bit_for_bit(tmp_path):
    """A checkpoint holds no env state; both runs restart their episodes at each checkpoint."""
    cfg = {**TINY, "total_frames": 128, "frames_per_batch": 32, "checkpoint_every": 1}

    def run(folder, kill_at=None, resume=False):
        torch.manual_seed(0)
        m = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
        seen = []

        def on_batch(data):
            seen.append(data["pixels"].clone())
            if kill_at is not None and len(seen) == kill_at:
                raise KeyboardInterrupt  # killed after batch kill_at - 1 was checkpointed

        train_ppo(
            env_fn,
            m.actor,
            m.critic,
            cfg,
            progress=False,
            on_batch=on_batch,
            checkpoint_dir=folder,
            resume=resume,
        )
        return params(m.actor) + params(m.critic), seen

    whole, frames = run(tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "killed", kill_at=3)
    resumed, later = run(tmp_path / "killed", resume=True)
    assert len(later) == 2  # batches 3 and 4, collected again
    assert all(torch.equal(a, b) for a, b in zip(frames[2:], later, strict=True))
    assert _same_weights(whole, resumed)


def test_checkpoint_every_cuts_episodes_only_when_a_checkpoint_is_written(tmp_path):
    """Without a checkpoint_dir, checkpoint_every used to restart every episode anyway."""

    def long_episodes():  # 16-step episodes, two batches of 8 frames each
        kw = {**ENV_KW, "terminate_on_success": False}
        return PPOEnvFactory("PointMassPush", image_size=SIZE, env_kwargs=kw)()

    cfg = {"total_frames": 32, "frames_per_batch": 8, "minibatch_size": 8, "epochs": 1}

    def longest_episode(folder):
        m = make_ppo_models(long_episodes(), "mlp", hidden_sizes=[8])
        steps = []
        train_ppo(
            long_episodes,
            m.actor,
            m.critic,
            {**cfg, "checkpoint_every": 1},
            checkpoint_dir=folder,
            progress=False,
            on_batch=lambda d: steps.append(int(d["next", "step_count"].max())),
        )
        return max(steps)

    assert longest_episode(None) == 16  # the episodes run to their time limit
    assert longest_episode(tmp_path) == 8  # each written checkpoint restarts them


@pytest.mark.slow
def test_same_seed_gives_bit_identical_runs_with_collector_processes():
    extra = {"backend": "process", "num_collectors": 2}
    w0, l0 = _seeded_run(0, **extra)
    w1, l1 = _seeded_run(0, **extra)
    assert _same_weights(w0, w1) and l0 == l1


def test_lr_and_clip_annealing():
    m = make_ppo_models(env_fn(), "mlp")
    log = ListLogger()
    train_ppo(
        env_fn,
        m.actor,
        m.critic,
        {**TINY, "anneal_lr": True, "anneal_clip_epsilon": True},
        log,
        progress=False,
    )
    first, last = log.rows[0][1], log.rows[-1][1]
    # 8 updates in all: after the last one alpha = 1 - 7/8.
    assert last["train/lr"] == pytest.approx(1e-4 / 8)
    assert last["train/clip_epsilon"] == pytest.approx(0.2 / 8, rel=1e-5)
    assert first["train/lr"] == pytest.approx(1e-4 * 5 / 8)


def test_annealing_counts_the_updates_of_batches_rounded_up_to_the_envs():
    """3 envs: TorchRL makes each 10-frame batch 12 frames (5 + 5 + 2 rows), 9 updates in
    all where the config's 3 * 2 = 6 drove the lr and clip range below 0 after update 7."""

    def three_envs():
        return PPOEnvFactory("PointMassPush", image_size=SIZE, env_kwargs=ENV_KW, num_workers=3)()

    m = make_ppo_models(three_envs(), "mlp", hidden_sizes=[8])
    log = ListLogger()
    cfg = {"total_frames": 30, "frames_per_batch": 10, "minibatch_size": 5, "epochs": 1}
    res = train_ppo(
        three_envs,
        m.actor,
        m.critic,
        {**cfg, "anneal_lr": True, "anneal_clip_epsilon": True},
        log,
        progress=False,
    )
    assert (res.frames, res.batches, res.updates) == (36, 3, 9)
    assert [step for step, _ in log.rows] == [12, 24, 36]
    last = log.rows[-1][1]  # after the last update: alpha = 1 - 8/9
    assert last["train/lr"] == pytest.approx(1e-4 / 9)
    assert last["train/clip_epsilon"] == pytest.approx(0.2 / 9, rel=1e-5)


def _check_batches_come_from_current_weights(backend: str):
    """Every batch's stored log-probs are the learner's current policy: weights were synced."""
    m = make_ppo_models(env_fn(), "mlp")
    before = params(m.actor)
    gaps: list[float] = []

    def on_batch(batch):
        with torch.no_grad():
            dist = m.actor.get_dist(batch.copy())
            lp = dist.log_prob(batch["action"]).reshape(-1)
        gaps.append(float((lp - batch["action_log_prob"].reshape(-1)).abs().max()))

    cfg = {**TINY, "total_frames": 96, "backend": backend, "num_collectors": 2}
    res = train_ppo(env_fn, m.actor, m.critic, cfg, on_batch=on_batch, progress=False)
    assert res.frames == 96 and res.batches == 3 and changed(before, m.actor)
    # Measured: < 1e-6 when synced; with the weight push disabled, 0.07 and 0.14 after 1 and 2 updates.
    assert len(gaps) == 3 and max(gaps) < 1e-3, gaps


@pytest.mark.slow
def test_process_backend_trains_with_two_collectors_and_synced_weights():
    _check_batches_come_from_current_weights("process")


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the distributed extra")
def test_ray_backend_trains_with_two_collectors_and_synced_weights():
    import ray

    try:
        _check_batches_come_from_current_weights("ray")
    finally:
        ray.shutdown()


def test_finetune_gradients_reach_encoder_and_critic_detach_stops_critic():
    for detach in (False, True):
        enc = tiny_encoder()
        env = env_fn()
        m = make_ppo_models(env, "finetune", encoder=enc)
        td, _ = collected_batch(m, env)
        loss, _ = make_ppo_loss(
            m.actor, m.critic, PPOConfig(critic_detach=detach), operator=m.operator
        )
        out = loss(m.operator.module[0](td))
        out["loss_critic"].backward(retain_graph=True)
        critic_grad = sum(float(p.grad.abs().sum()) for p in enc.parameters() if p.grad is not None)
        assert (critic_grad == 0.0) == detach
        enc.zero_grad()
        out["loss_objective"].backward()
        policy_grad = sum(float(p.grad.abs().sum()) for p in enc.parameters() if p.grad is not None)
        assert policy_grad > 0.0


def test_old_ppo_module_still_exports_the_public_names():
    import trl_staterep.rl.ppo as old

    assert old.train_ppo is train_ppo and old.PPOConfig is PPOConfig
    assert old.RepresentationAuxLoss is RepresentationAuxLoss and old.make_ppo_loss is make_ppo_loss
    for name in old.__all__:
        assert getattr(old, name) is not None


def test_critic_detach_is_one_key_and_needs_the_shared_trunk():
    """critic_detach is the one name; the old separate_losses key is read as it."""
    with pytest.warns(DeprecationWarning, match="separate_losses"):
        assert PPOConfig.from_dict({"separate_losses": True}).critic_detach is True
    with pytest.raises(ValueError, match="disagree"):
        PPOConfig.from_dict({"separate_losses": True, "critic_detach": False})
    assert "separate_losses" not in PPOConfig().to_dict()
    m = make_ppo_models(env_fn(), "finetune", encoder=tiny_encoder())
    with pytest.raises(ValueError, match="needs operator="):
        make_ppo_loss(m.actor, m.critic, PPOConfig(critic_detach=True))
    loss, _ = make_ppo_loss(m.actor, m.critic, PPOConfig(critic_detach=True), operator=m.operator)
    assert loss.separate_losses is False  # one mechanism: the detach in front of the value head


def test_finetune_training_with_vae_aux_loss_updates_encoder_and_decoder():
    cfg = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    m = make_ppo_models(env_fn(), "finetune", encoder=enc)
    aux = RepresentationAuxLoss(VAELoss(enc, dec, beta=0.1))
    e0, d0 = params(enc), params(dec)
    log = ListLogger()
    train_ppo(
        env_fn,
        m.actor,
        m.critic,
        {**TINY, "aux_loss_weight": 1e-3, "encoder_lr": 1e-3, "critic_detach": True},
        log,
        aux,
        encoder=enc,
        operator=m.operator,
        progress=False,
    )
    assert changed(e0, enc) and changed(d0, dec)
    assert "train/aux_loss_reconstruction" in log.rows[-1][1]


def _grads(*modules: nn.Module) -> list[torch.Tensor]:
    seen, out = set(), []
    for mod in modules:
        for p in mod.parameters():
            if id(p) not in seen:
                seen.add(id(p))
                out.append(torch.zeros_like(p) if p.grad is None else p.grad.clone())
    return out


@pytest.mark.parametrize("detach", [False, True])
@pytest.mark.parametrize("arch", ["cnn", "finetune"])
def test_shared_trunk_update_gives_the_full_networks_gradients(arch, detach):
    """operator=: one trunk forward per minibatch, the same gradients as actor + critic (+ VAE)."""
    torch.manual_seed(0)
    cfg_enc = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg_enc), build_decoder(cfg_enc)
    env = env_fn()
    kw = {"encoder": enc} if arch == "finetune" else {"cnn": SMALL_CNN}
    m = make_ppo_models(env, arch, **kw)
    td, _ = collected_batch(m, env)
    cfg = PPOConfig(critic_detach=detach)
    aux_full = aux_shared = None
    if arch == "finetune":
        assert m.posterior_keys == ("latent", "latent_scale")
        aux_full = RepresentationAuxLoss(VAELoss(enc, dec, beta=0.1))
        aux_shared = RepresentationAuxLoss(
            VAELoss(enc, dec, beta=0.1), posterior_keys=m.posterior_keys
        )
    modules = [m.actor, m.critic, dec]

    def total(loss_td, aux_td):
        t = loss_td["loss_objective"] + loss_td["loss_critic"] + loss_td["loss_entropy"]
        return (
            t if aux_td is None else t + 1e-3 * (aux_td["loss_reconstruction"] + aux_td["loss_kl"])
        )

    # The reference: TorchRL's own loss on the full networks (its separate_losses stops the
    # critic term at the parameters the critic shares with the actor).
    full = ClipPPOLoss(
        m.actor,
        m.critic,
        clip_epsilon=0.2,
        entropy_coeff=0.0,
        critic_coeff=0.5,
        loss_critic_type="l2",
        normalize_advantage=True,
        separate_losses=detach,
    )
    torch.manual_seed(1)
    batch = td.clone()
    total(full(batch), aux_full(batch) if aux_full else None).backward()
    want = _grads(*modules)
    for mod in modules:
        mod.zero_grad(set_to_none=True)

    shared, _ = make_ppo_loss(m.actor, m.critic, cfg, operator=m.operator)
    assert "pixels" not in shared.in_keys  # the heads read the trunk's output
    torch.manual_seed(1)
    batch = m.operator.module[0](td.clone())
    total(shared(batch), aux_shared(batch) if aux_shared else None).backward()
    got = _grads(*modules)
    assert len(got) == len(want) and any(float(g.abs().sum()) > 0 for g in got)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, atol=1e-6, rtol=1e-4)


def test_shared_trunk_training_keeps_the_optimiser_order_and_trains_everything():
    from trl_staterep.rl.update import param_groups as _param_groups

    cfg_enc = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg_enc), build_decoder(cfg_enc)
    m = make_ppo_models(env_fn(), "finetune", encoder=enc)
    aux = RepresentationAuxLoss(VAELoss(enc, dec, beta=0.1), posterior_keys=m.posterior_keys)
    cfg = PPOConfig(**TINY)
    full, _ = make_ppo_loss(m.actor, m.critic, cfg)
    heads, _ = make_ppo_loss(m.actor, m.critic, cfg, operator=m.operator)
    order = [[id(p) for p in g["params"]] for g in _param_groups(full, aux, enc, cfg)]
    assert order == [
        [id(p) for p in g["params"]]
        for g in _param_groups(heads, aux, enc, cfg, m.operator.module[0])
    ]
    e0, d0, a0 = params(enc), params(dec), params(m.actor)
    log = ListLogger()
    train_ppo(
        env_fn,
        m.actor,
        m.critic,
        {**TINY, "aux_loss_weight": 1e-3},
        log,
        aux,
        encoder=enc,
        operator=m.operator,
        progress=False,
    )
    assert changed(e0, enc) and changed(d0, dec) and changed(a0, m.actor)
    assert math.isfinite(log.rows[-1][1]["train/aux_loss_reconstruction"])
    other = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
    with pytest.raises(ValueError, match="not shared by this actor and critic"):
        train_ppo(env_fn, m.actor, m.critic, TINY, operator=other.operator, progress=False)


def test_posterior_reuse_refuses_a_stale_or_missing_latent():
    cfg_enc = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg_enc), build_decoder(cfg_enc)
    env = env_fn()
    m = make_ppo_models(env, "finetune", encoder=enc)
    td, _ = collected_batch(m, env)  # the rollout's latent has no graph
    aux = RepresentationAuxLoss(VAELoss(enc, dec), posterior_keys=m.posterior_keys)
    with pytest.raises(ValueError, match="carries no gradient"):
        aux(td)
    with pytest.raises(KeyError, match="posterior key 'latent' not in the minibatch"):
        aux(td.exclude("latent"))
    with pytest.raises(ValueError, match="needs a loss that reads a precomputed posterior"):
        RepresentationAuxLoss(CountingAux(), posterior_keys=("latent", None))
    loss = VAELoss(enc, dec)
    loss.set_keys(loc="z", scale="z_scale")
    x = torch.rand(3, 3, SIZE, SIZE)
    with pytest.raises(KeyError, match="posterior loc key 'z'"):
        loss(TensorDict({"pixels": x}, [3]))
    with pytest.raises(ValueError, match="has shape"):
        loss(TensorDict({"pixels": x, "z": torch.zeros(2, 4)}, []))


class CountingAux(nn.Module):
    """An auxiliary loss with its own parameter: (w - 3)^2, counting its calls."""

    def __init__(self, value: float = 0.0):
        super().__init__()
        self.w = nn.Parameter(torch.tensor(value))
        self.calls = 0
        self.steps = 0

    def forward(self, batch):
        self.calls += 1
        assert "pixels" in batch.keys() and "advantage" in batch.keys()
        return TensorDict({"loss_aux": (self.w - 3.0) ** 2, "diag": self.w.detach()}, [])

    def step(self, n=1):
        self.steps += n


def test_gae_matches_the_per_step_recursion():
    """The vectorised GAE train_ppo uses gives the textbook recursion's answer."""
    env = TransformedEnv(env_fn(), EncoderTransform(tiny_encoder(), in_keys=["pixels"]))
    m = make_ppo_models(env, "frozen")
    td, _ = collected_batch(m, env, n=48)  # 16-step episodes: several dones in the batch
    assert td["next", "done"].sum() >= 2
    with torch.no_grad():
        value, next_value = (
            m.critic(td.clone())["state_value"],
            m.critic(td["next"].clone())["state_value"],
        )
    # The recursion in plain Python (not torchrl's): terminated drops the bootstrap, done the trace.
    reward, done, term = td["next", "reward"], td["next", "done"], td["next", "terminated"]
    adv, running = torch.zeros_like(value), 0.0
    for t in reversed(range(len(value))):
        delta = (
            float(reward[t]) + (0.0 if term[t] else 0.99 * float(next_value[t])) - float(value[t])
        )
        running = delta + (0.0 if done[t] else 0.99 * 0.95 * running)
        adv[t] = running
    target = adv + value
    torch.testing.assert_close(td["advantage"], adv, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(td["value_target"], target, atol=1e-5, rtol=1e-5)


def test_step_values_reuse_the_next_frames_and_give_gae_the_same_answer():
    """GAE on StepValues (one critic pass over distinct frames) = GAE running the critic."""
    from trl_staterep.rl.advantage import StepValues
    from trl_staterep.rl.advantage import make_gae as _gae

    m = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
    td, _ = collected_batch(m, env_fn(), n=48)
    td.refine_names(..., "time")  # as collectors name it
    ends = int(td["next", "done"].sum())
    assert ends >= 2
    want = td.clone()
    sv = StepValues(m.critic)
    assert sv.plan(td) and sv.critic_rows == 48 + ends + (0 if td["next", "done"][-1] else 1)
    with torch.no_grad():
        got = _gae(PPOConfig(), None)(sv(td.exclude("advantage", "value_target")))
    for key in ("state_value", ("next", "state_value"), "advantage", "value_target"):
        torch.testing.assert_close(got[key], want[key], atol=1e-5, rtol=1e-5)
    # A batch whose next frames are not the following root frames is not reused.
    bad = td.clone()
    bad["next", "pixels"][0] = 255 - bad["next", "pixels"][0]
    assert not bad["next", "done"][0] and not StepValues(m.critic).plan(bad)
    assert not StepValues(m.critic).plan(td.clone().rename(None))  # no time dimension
    two = torch.stack([td, td], 0)  # [env, time]: reuse per row
    assert StepValues(m.critic).plan(two)


def test_updates_keep_only_the_keys_the_losses_read():
    """Frozen latents: the frames are dropped before the replay buffer; finetune keeps them."""
    from trl_staterep.rl.update import update_keys as _update_keys

    env = TransformedEnv(env_fn(), EncoderTransform(tiny_encoder(), in_keys=["pixels"]))
    m = make_ppo_models(env, "frozen")
    loss, gae = make_ppo_loss(m.actor, m.critic, PPOConfig())
    keys = _update_keys(loss, gae, None)
    assert "latent" in keys and ("next", "latent") in keys and "action_log_prob" in keys
    assert "pixels" not in keys and ("next", "pixels") not in keys
    cfg_enc = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg_enc), build_decoder(cfg_enc)
    ft = make_ppo_models(env_fn(), "finetune", encoder=enc)
    loss, gae = make_ppo_loss(ft.actor, ft.critic, PPOConfig())
    assert "pixels" in _update_keys(loss, gae, RepresentationAuxLoss(VAELoss(enc, dec)))
    assert _update_keys(loss, gae, lambda batch: TensorDict()) is None  # opaque: keep all


def test_aux_loss_hook_is_applied_on_each_minibatch():
    m = make_ppo_models(env_fn(), "mlp")
    aux = CountingAux()
    log = ListLogger()
    res = train_ppo(
        env_fn,
        m.actor,
        m.critic,
        {**TINY, "aux_loss_weight": 2.0, "encoder_lr": 0.05},
        log,
        aux,
        progress=False,
    )
    assert aux.calls == res.updates == aux.steps == 8
    assert 0.0 < float(aux.w.detach()) < 3.0  # trained towards 3 by its own loss
    last = log.rows[-1][1]
    assert "train/aux_loss_aux" in last and "train/aux_diag" in last


def test_nan_loss_raises_naming_step_and_checkpoint(tmp_path):
    m = make_ppo_models(env_fn(), "mlp")

    class NaNAux(CountingAux):
        def forward(self, batch):
            self.calls += 1
            bad = self.calls > 4  # the second batch
            return TensorDict({"loss_aux": self.w * (float("nan") if bad else 0.0)}, [])

    cfg = {**TINY, "checkpoint_every": 1}
    with pytest.raises(FloatingPointError) as err:
        train_ppo(
            env_fn,
            m.actor,
            m.critic,
            cfg,
            None,
            NaNAux(),
            checkpoint_dir=tmp_path,
            progress=False,
            on_batch=lambda d: None,
        )
    msg = str(err.value)
    assert "step 64" in msg and "batch 2" in msg and "loss_aux" in msg
    assert str(tmp_path / "ppo_last.pt") in msg
    state = load_ppo_checkpoint(tmp_path / "ppo_last.pt")
    assert state["frames"] == 32


class NaNRewardAt(Transform):
    """The env's reward is NaN at one step of each episode (``step_count`` == ``at``)."""

    def __init__(self, at: int):
        super().__init__()
        self.at = at

    def _step(self, tensordict, next_tensordict):
        bad = next_tensordict["step_count"] == self.at
        next_tensordict["reward"] = torch.where(bad, float("nan"), next_tensordict["reward"])
        return next_tensordict


def nan_reward_env():
    env = add_episode_stats(env_fn())  # StepCounter first: the transform reads step_count
    env.append_transform(NaNRewardAt(2))
    return env


def test_nan_reward_in_a_batch_is_named_instead_of_the_learning_rate():
    """A NaN reward used to surface as the loss's 'Non-finite loss ... Lower the lr'."""
    m = make_ppo_models(env_fn(), "mlp", hidden_sizes=[8])
    with pytest.raises(FloatingPointError) as err:
        train_ppo(nan_reward_env, m.actor, m.critic, TINY, progress=False)
    msg = str(err.value)
    assert "reward ('next', 'reward') is not finite in batch 1" in msg and "step 32" in msg
    assert "learning rate" not in msg
    assert "Non-finite loss" in str(err.value.__cause__)  # the loss check that found it


def test_resume_continues_frame_count_and_weights(tmp_path):
    m = make_ppo_models(env_fn(), "mlp")
    first = train_ppo(env_fn, m.actor, m.critic, TINY, checkpoint_dir=tmp_path, progress=False)
    assert first.frames == 64
    with pytest.raises(FileExistsError, match="resume=True"):
        train_ppo(env_fn, m.actor, m.critic, TINY, checkpoint_dir=tmp_path, progress=False)
    saved = {k: v.clone() for k, v in m.actor.state_dict().items()}
    fresh = make_ppo_models(env_fn(), "mlp")
    log = ListLogger()
    # Zero epochs beyond the checkpoint: the resumed run only loads.
    done = train_ppo(
        env_fn,
        fresh.actor,
        fresh.critic,
        TINY,
        log,
        checkpoint_dir=tmp_path,
        resume=True,
        progress=False,
    )
    assert done.frames == 64 and not log.rows
    more = train_ppo(
        env_fn,
        fresh.actor,
        fresh.critic,
        {**TINY, "total_frames": 128},
        log,
        checkpoint_dir=tmp_path,
        resume=True,
        progress=False,
    )
    assert (more.frames, more.batches, more.updates) == (128, 4, 16)
    assert [s for s, _ in log.rows] == [96, 128]
    assert load_ppo_checkpoint(tmp_path / "ppo_last.pt")["frames"] == 128
    assert any(not torch.equal(saved[k], v) for k, v in fresh.actor.state_dict().items())
    # A checkpoint from other models is refused with a clear message.
    other = make_ppo_models(env_fn(), "cnn", cnn=SMALL_CNN)
    with pytest.raises(ValueError, match="does not fit this run's actor"):
        train_ppo(
            env_fn,
            other.actor,
            other.critic,
            {**TINY, "total_frames": 192},
            checkpoint_dir=tmp_path,
            resume=True,
            progress=False,
        )


def test_frame_sink_collects_ppo_frames(tmp_path):
    m = make_ppo_models(env_fn(), "mlp")
    sink = FrameSink(tmp_path / "frames", max_frames=50)
    train_ppo(env_fn, m.actor, m.critic, TINY, on_batch=sink, progress=False)
    ds = sink.dataset
    assert len(ds) == 50 and ds.metadata["complete"]
    assert ds.data["pixels"].shape[1:] == (SIZE, SIZE, 3) and ds.data["pixels"].dtype == torch.uint8


# ------------------------------------------------------------------------------- evaluation
def test_confidence_intervals_known_values():
    lo, hi = wilson_interval(42, 100)
    assert lo == pytest.approx(0.3280, abs=1e-3) and hi == pytest.approx(0.5179, abs=1e-3)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert 0 < wilson_interval(0, 20)[1] < 0.2
    lo, hi = t_interval([0.4, 0.5, 0.6])  # mean 0.5, sd 0.1, t(0.975, 2) = 4.303
    assert lo == pytest.approx(0.5 - 4.303 * 0.1 / math.sqrt(3), abs=1e-3)
    lo, hi = bootstrap_interval([0.1, 0.9, 0.5, 0.3, 0.7])
    assert lo < 0.5 < hi
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 4)
    with pytest.raises(ValueError, match="confidence"):
        t_interval([1.0, 2.0], confidence=95)


def test_summarise_episodes_known_answer_and_bad_input():
    res = summarise_episodes([1.0, 0.0, 1.0, 1.0], [3, 20, 5, 4], success_threshold=0.5)
    assert res.success_rate == 0.75 and res.mean_length == 8.0 and res.mean_reward == 0.75
    assert res.success_ci == pytest.approx(wilson_interval(3, 4))
    assert summarise_episodes([0.0, 0.0], [20, 20]).reward_ci == (0.0, 0.0)
    with pytest.raises(ValueError, match="equally long"):
        summarise_episodes([1.0], [3, 4])


def test_both_evaluators_score_the_same_episodes_for_one_seed():
    # Audit 22: TorchRL's GymWrapper.set_seed resets (and drops that start), so
    # evaluate_policy's episodes were one reset behind evaluate_gym_policy's, and the
    # reference rows scored other start states than the PPO runs (CartPole: 1 per step).
    import gymnasium as gym
    from tensordict.nn import TensorDictModule
    from torchrl.envs import GymWrapper

    class Lean(nn.Module):  # push toward the pole's lean: episode lengths vary with the start
        def forward(self, obs):
            return nn.functional.one_hot((obs[..., 2] > 0).long(), 2)

    torch_policy = TensorDictModule(Lean(), in_keys=["observation"], out_keys=["action"])
    torch_env = GymWrapper(gym.make("CartPole-v1"))
    gym_env = gym.make("CartPole-v1")
    try:
        ours = evaluate_policy(torch_env, torch_policy, 6, seed=3, success_threshold=None)
        ref = evaluate_gym_policy(
            gym_env, lambda obs, info: int(obs[2] > 0), 6, seed=3, success_threshold=None
        )
    finally:
        torch_env.close()
        gym_env.close()
    assert ours.rewards == ref.rewards and len(set(ref.rewards)) > 1
    assert ours.lengths == ref.lengths == [int(r) for r in ref.rewards]


def test_evaluate_gym_policy_reference_policies_on_kuka():
    """The scripted grasp reads privileged poses from ``info``; reruns are reproducible."""
    import gymnasium as gym

    from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy

    env = gym.make("trl_staterep/KukaGrasp-v0", image_size=32, num_objects=2, max_steps=8)
    try:
        res = evaluate_gym_policy(env, ScriptedGraspPolicy(), num_episodes=3, seed=5)
        again = evaluate_gym_policy(env, ScriptedGraspPolicy(), num_episodes=3, seed=5)
        assert res.rewards == again.rewards and res.lengths == again.lengths
        assert all(1 <= n <= 8 for n in res.lengths) and res.mean_length < 8  # it grasps early
        rnd = evaluate_gym_policy(env, lambda o, i: env.action_space.sample(), 2, seed=5)
        assert rnd.num_episodes == 2 and set(rnd.rewards) <= {0.0, 1.0}
        with pytest.raises(ValueError, match="num_episodes"):
            evaluate_gym_policy(env, ScriptedGraspPolicy(), num_episodes=0)
    finally:
        env.close()


def test_evaluate_policy_returns_ci_containing_mean(tmp_path):
    env = add_episode_stats(env_fn())
    res = evaluate_policy(
        env, RandomPolicy(env.action_spec), num_episodes=6, seed=3, success_threshold=-0.05
    )
    assert res.num_episodes == 6 and len(res.rewards) == 6
    assert res.reward_ci[0] <= res.mean_reward <= res.reward_ci[1]
    assert res.success_ci[0] <= res.success_rate <= res.success_ci[1]
    assert 1 <= res.mean_length <= 16
    again = evaluate_policy(
        env, RandomPolicy(env.action_spec), num_episodes=6, seed=3, success_threshold=None
    )
    assert again.success_rate is None
    m = make_ppo_models(env, "mlp")

    class ImageLog:
        images = {}

        def log_image(self, name, image, step=None):
            self.images[name] = image

    log = ImageLog()
    det = evaluate_policy(env, m.actor, num_episodes=2, seed=0, logger=log, image_name="eval/strip")
    assert evaluate_policy(env, m.actor, num_episodes=2, seed=0).rewards == det.rewards
    strip = log.images["eval/strip"]
    assert strip.shape[0] == SIZE and strip.shape[1] % SIZE == 0
    with pytest.raises(ValueError, match="num_episodes"):
        evaluate_policy(env, m.actor, num_episodes=0)
    assert image_strip(torch.zeros(3, 4, 4, 3, dtype=torch.uint8)).shape == (4, 12, 3)


def test_evaluate_policy_gives_each_submodule_its_own_mode_back():
    # Audit 21 D7: evaluate_policy restored with policy.train(was_training), which put a
    # batch norm that a trainer had frozen (eval inside a policy in train mode) back in
    # train mode.
    from tensordict.nn import TensorDictModule, TensorDictSequential

    env = env_fn()
    probe = nn.Sequential(nn.Unflatten(0, (1, 2)), nn.BatchNorm1d(2))
    policy = TensorDictSequential(
        make_ppo_models(env, "mlp").actor,
        TensorDictModule(probe, in_keys=["action"], out_keys=["probe"]),
    ).train()
    probe[1].eval()
    evaluate_policy(env, policy, num_episodes=1, seed=0, success_threshold=None)
    assert policy.training and probe[0].training and not probe[1].training


@pytest.mark.parametrize("episodes", [1, 3])
def test_evaluate_policy_refuses_a_nan_reward_naming_key_episode_and_step(episodes):
    """It used to give mean_reward nan (1 episode) or t_interval's error (3 episodes)."""
    env = nan_reward_env()
    with pytest.raises(ValueError, match=r"\('next', 'reward'\).* episode 0, step 1 "):
        evaluate_policy(env, RandomPolicy(env.action_spec), num_episodes=episodes)


# ------------------------------------------------------------------------------- recipe
def _recipe():
    return load_script("recipes/ppo_vae.py", "ppo_vae_recipe")


def test_compare_encoders_reports_drift_and_probes(tmp_path, monkeypatch, capsys):
    """recipes/compare_encoders.py: an encoder against itself has no drift; a moved one has."""
    from trl_staterep.data.datasets import MemmapDataset

    torch.manual_seed(0)
    n = 40
    ds = MemmapDataset(tmp_path / "frames", max_size=n, metadata={"complete": True})
    ds.extend(
        TensorDict(
            {
                "pixels": torch.randint(0, 256, (n, SIZE, SIZE, 3), dtype=torch.uint8),
                "state": torch.randn(n, 4),
                "object_positions": torch.randn(n, 2, 3),
            },
            [n],
        )
    )
    cfg = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    save_encoder(tmp_path / "a.pt", enc, decoder=dec)
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(0.5 * torch.randn_like(p))
    save_encoder(tmp_path / "b.pt", enc)  # no decoder: no mse
    module = load_script("recipes/compare_encoders.py", "compare_encoders")
    out = tmp_path / "cmp.json"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "x",
            "--frames",
            str(tmp_path / "frames"),
            "--encoders",
            f"a={tmp_path / 'a.pt'}",
            f"b={tmp_path / 'b.pt'}",
            "--reference",
            "a",
            "--out",
            str(out),
        ],
    )
    module.main()
    rows = json.loads(out.read_text())["encoders"]
    assert rows["a"]["shift"] == 0.0 and rows["a"]["r2_from_reference"] == pytest.approx(1.0)
    assert rows["b"]["shift"] > 0.1 and rows["b"]["r2_from_reference"] < 0.999
    assert 0.0 < rows["a"]["mse"] < 1.0 and rows["b"]["mse"] is None
    assert "r2_state" in rows["a"] and "r2_objects" in rows["b"]
    assert "| a |" in capsys.readouterr().out
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "x",
            "--frames",
            str(tmp_path / "frames"),
            "--encoders",
            f"a={tmp_path / 'a.pt'}",
            "--reference",
            "c",
        ],
    )
    with pytest.raises(SystemExit, match="not one of"):
        module.main()


def _summarise_sweep():
    return load_script("recipes/summarise_sweep.py", "summarise_sweep")


def _tiny_run(tmp_path) -> list[str]:
    """Overrides for a seconds-long ``ppo_vae.py`` run on PointMassPush pixels."""
    return [
        "env=point_mass",
        f"env.image_size={SIZE}",
        "logger=csv",
        "progress=false",
        "device=cpu",
        "ppo.total_frames=64",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "eval.episodes=2",
        f"frames.path={tmp_path}/frames",
        "frames.size=64",
        "vae.family=conv",
        "vae.width=4",
        "vae.epochs=1",
        "vae.batch_size=32",
    ]


def _compose(tmp_path, *overrides):
    from hydra import compose, initialize_config_dir

    from trl_staterep.configs import register_configs

    register_configs()  # the schemas the recipe's yaml extends (the recipe registers them too)
    base = [*_tiny_run(tmp_path), "vae.latent_dim=4", "vae.log_every=1"]
    with initialize_config_dir(str(ROOT / "recipes" / "configs" / "ppo_vae"), version_base=None):
        return compose("config", overrides=[*base, *overrides])


def test_recipe_pixel_baseline_end_to_end(tmp_path):
    cfg = _compose(tmp_path, "encoder=none", "encoder.pixel_policy=mlp")
    summary = _recipe().run(cfg, tmp_path / "run")
    assert summary["ppo"]["frames"] == 64
    assert summary["eval"]["train"]["num_episodes"] == 2
    # Provenance: the commit of the code the run imported (this checkout), and when.
    assert len(summary["code"]["commit"]) == 40 and isinstance(summary["code"]["dirty"], bool)
    assert summary["code"]["packages"]["torchrl"] == importlib.metadata.version("torchrl")
    assert summary["started"] <= summary["finished"]
    run = tmp_path / "run"
    for name in ("summary.json", "report.md", "checkpoints/ppo_last.pt", "checkpoints/config.yaml"):
        assert (run / name).is_file(), name
    assert list((run / "media").glob("eval_episode_train*.png"))


def test_recipe_bad_encoder_inputs(tmp_path):
    recipe = _recipe()
    with pytest.raises(FileNotFoundError, match="encoder.checkpoint"):
        recipe.run(
            _compose(tmp_path, "encoder=frozen", "encoder.checkpoint=/nonexistent/enc.pt"),
            tmp_path / "a",
        )
    path = save_encoder(tmp_path / "enc.pt", tiny_encoder(latent=3))
    with pytest.raises(ValueError, match="vae.latent_dim"):
        recipe.run(
            _compose(tmp_path, "encoder=frozen", f"encoder.checkpoint={path}"), tmp_path / "b"
        )
    with pytest.raises(ValueError, match="needs the decoder"):
        recipe.run(
            _compose(
                tmp_path, "encoder=finetune", "vae.latent_dim=3", f"encoder.checkpoint={path}"
            ),
            tmp_path / "c",
        )
    with pytest.raises(ValueError, match="encoder.mode"):
        recipe.run(_compose(tmp_path, "encoder.mode=partial"), tmp_path / "d")


def test_recipe_finetune_saves_the_tuned_encoder_and_its_reconstructions(tmp_path):
    from trl_staterep.modules import load_decoder, load_encoder

    cfg_enc = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4}
    torch.manual_seed(0)
    enc, dec = build_encoder(cfg_enc), build_decoder(cfg_enc)
    path = save_encoder(tmp_path / "pre.pt", enc, decoder=dec)
    cfg = _compose(
        tmp_path, "encoder=finetune", f"encoder.checkpoint={path}", "eval.reconstruction_frames=5"
    )
    summary = _recipe().run(cfg, tmp_path / "run")
    tuned = summary["encoder"]["finetuned_path"]
    assert tuned == str(tmp_path / "run" / "encoder" / "encoder_finetuned.pt")
    tuned_enc, tuned_dec = load_encoder(tuned), load_decoder(tuned)
    assert tuned_enc.latent_dim == 4 and tuned_dec is not None
    # PPO + the VAE loss moved the encoder and the decoder away from the checkpoint.
    assert changed(params(enc), tuned_enc) and changed(params(dec), tuned_dec)
    assert math.isfinite(summary["encoder"]["finetuned_reconstruction_mse"])
    assert list((tmp_path / "run" / "media").glob("encoder_reconstruction_finetuned*.png"))
    # The saved encoder serves a later run as a frozen encoder.
    frozen = _compose(tmp_path, "encoder=frozen", f"encoder.checkpoint={tuned}")
    assert _recipe().run(frozen, tmp_path / "frozen")["ppo"]["frames"] == 64


def test_recipe_resumed_evaluation_logs_each_step_once(tmp_path):
    """A resume after PPO's last checkpoint repeats the evaluation: its rows are not doubled."""
    recipe = _recipe()
    recipe.run(_compose(tmp_path, "encoder=none", "env.image_size=36"), tmp_path / "run")
    recipe.run(
        _compose(tmp_path, "encoder=none", "env.image_size=36", "resume=true"), tmp_path / "run"
    )
    evals = list((tmp_path / "run" / "csv").rglob("eval/train/*.csv"))
    assert evals and all(len(p.read_text().splitlines()) == 1 for p in evals)
    losses = [p for p in (tmp_path / "run" / "csv").rglob("*.csv") if p.name == "loss_critic.csv"]
    assert losses and all(len(p.read_text().splitlines()) == 2 for p in losses)  # 2 batches


def test_recipe_ppo_frames_stage_keeps_the_pixel_ppo_frames(tmp_path):
    """``frames.policy=ppo``: a pixel PPO run's frames become the dataset, and are reused."""
    recipe = _recipe()
    cfg = _compose(
        tmp_path,
        "frames.policy=ppo",
        "frames.size=64",
        "stop_after=frames",
        "env.image_size=36",
        f"frames.path={tmp_path}/ppo_frames",
    )
    summary = recipe.run(cfg, tmp_path / "run")
    assert summary["frames"]["frames"] == 64 and summary["frames"]["complete"] is True
    assert (tmp_path / "run" / "frames_ppo" / "ppo_last.pt").exists()  # the PPO stage ran
    csv_dir = tmp_path / "run" / "csv"
    assert any(p.parent.name == "frames_ppo" for p in csv_dir.rglob("*.csv"))  # its metrics
    again = recipe.run(cfg, tmp_path / "run2")  # complete: reused, no second PPO run
    assert again["frames"]["frames"] == 64 and not (tmp_path / "run2" / "frames_ppo").exists()


def test_recipe_stop_after_encoder_then_reuse_it(tmp_path):
    """``stop_after=encoder`` trains the shared encoder once; later runs load it."""
    import json

    recipe = _recipe()
    summary = recipe.run(_compose(tmp_path, "stop_after=encoder"), tmp_path / "vae")
    enc_path = tmp_path / "vae" / "encoder" / "encoder.pt"
    assert summary["stopped_after"] == "encoder" and summary["encoder"]["path"] == str(enc_path)
    assert summary["frames"]["frames"] == 64 and "ppo" not in summary
    on_disk = json.loads((tmp_path / "vae" / "summary.json").read_text())
    assert on_disk["stopped_after"] == "encoder" and "eval" not in on_disk  # sweeps skip it
    assert len(on_disk["code"]["commit"]) == 40 and on_disk["started"] <= on_disk["finished"]
    assert not (tmp_path / "vae" / "checkpoints" / "ppo_last.pt").exists()
    frames_only = recipe.run(_compose(tmp_path, "stop_after=frames"), tmp_path / "frames_only")
    assert "encoder" not in frames_only and frames_only["frames"]["frames"] == 64
    reused = recipe.run(
        _compose(tmp_path, "encoder=finetune", f"encoder.checkpoint={enc_path}"), tmp_path / "ft"
    )
    assert reused["encoder"]["source"] == "checkpoint" and reused["ppo"]["frames"] == 64
    with pytest.raises(ValueError, match="stop_after"):
        recipe.run(_compose(tmp_path, "stop_after=ppo"), tmp_path / "bad")
    with pytest.raises(ValueError, match="stop_after"):
        recipe.run(_compose(tmp_path, "encoder=none", "stop_after=encoder"), tmp_path / "bad2")


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["frozen", "finetune"])
def test_recipe_frames_vae_ppo_eval_and_resume(tmp_path, mode):
    recipe = _recipe()
    cfg = _compose(tmp_path, f"encoder={mode}")
    summary = recipe.run(cfg, tmp_path / "run")
    assert summary["frames"]["frames"] == 64
    assert summary["encoder"]["source"] == "trained"
    assert (tmp_path / "run" / "encoder" / "encoder.pt").is_file()
    assert summary["ppo"]["frames"] == 64
    # Resume with a larger budget: frames and encoder are reused, PPO continues.
    more = _compose(tmp_path, f"encoder={mode}", "resume=true", "ppo.total_frames=96")
    summary = recipe.run(more, tmp_path / "run")
    assert summary["ppo"]["frames"] == 96 and summary["ppo"]["batches"] == 3


@pytest.mark.slow
def test_recipe_multirun_sweep_then_summarise(tmp_path):
    """``ppo_vae.py -m`` (Hydra's basic launcher) runs the grid; the summariser reads it."""
    import subprocess

    sweep = tmp_path / "sweep"
    args = [
        *_tiny_run(tmp_path),
        "num_threads=1",
        f"hydra.sweep.dir={sweep}",
        "vae.latent_dim=2,4",
        "vae.beta=0.1,1",
    ]
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "ppo_vae.py"), "-m", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(p.parent.name for p in sweep.rglob("summary.json"))
    assert len(runs) == 4 and all(r.startswith("frozen-PointMassPush-lat") for r in runs), runs
    assert (sweep / "multirun.yaml").is_file()
    for run in (p for p in sweep.iterdir() if p.is_dir()):  # resolved config beside outputs
        assert (run / "checkpoints" / "config.yaml").is_file(), run
    mod = _summarise_sweep()
    result = mod.summarise(sweep)
    cells = {(r["latent_dim"], r["beta"]) for r in result["rows"]}
    assert cells == {(2, 0.1), (2, 1.0), (4, 0.1), (4, 1.0)}
    assert (sweep / "heatmap_frozen_train.png").is_file() and (sweep / "summary.md").is_file()


def test_summarise_sweep_heatmap_and_table(tmp_path):
    mod = _summarise_sweep()
    rates = {(2, 0.1): [0.4, 0.5, 0.6], (2, 1.0): [0.2, 0.2, 0.2], (10, 0.1): [0.5, 0.7, 0.6]}
    for (latent, beta), values in rates.items():
        for seed, rate in enumerate(values):
            wins = int(rate * 100)
            run = tmp_path / f"frozen-lat{latent}-beta{beta}-seed{seed}"
            run.mkdir()
            ev = {
                "num_episodes": 100,
                "success_rate": rate,
                "success_ci": list(wilson_interval(wins, 100)),
                "mean_reward": rate,
                "reward_ci": [rate - 0.1, rate + 0.1],
                "mean_length": 12.0,
            }
            if latent == 2:  # training curves as RunLogger's csv writes them
                csv = run / "csv" / run.name / "scalars" / "train"
                csv.mkdir(parents=True)
                (csv / "success_rate.csv").write_text(f"2048,0.0\n4096,{rate}\n")
            (run / "summary.json").write_text(
                json.dumps(
                    {
                        "config": {
                            "mode": "frozen",
                            "latent_dim": latent,
                            "beta": beta,
                            "seed": seed,
                            "pixel_policy": None,
                        },
                        "eval": {"train": ev, "test": {**ev, "success_rate": rate / 2}},
                    }
                )
            )
    result = mod.summarise(tmp_path)
    rows = {(r["latent_dim"], r["beta"]): r for r in result["rows"]}
    assert rows[(2, 0.1)]["mean"] == pytest.approx(0.5) and rows[(2, 0.1)]["n"] == 3
    lo, hi = rows[(2, 0.1)]["ci"]
    assert lo < 0.5 < hi and (lo, hi) == pytest.approx(t_interval([0.4, 0.5, 0.6]))
    assert rows[(10, 0.1)]["test_mean"] == pytest.approx(0.3)
    assert rows[(10, 0.1)]["writeup_001"] == 0.54
    assert (tmp_path / "heatmap_frozen_train.png").is_file()
    assert str(tmp_path / "curves_train_success_rate.png") in result["heatmaps"]
    assert (
        mod.learning_curves(
            mod.load_runs(tmp_path / "frozen-lat10-beta0.1-seed0"), tmp_path / "none.png"
        )
        is None
    )  # no csv: no figure
    md = (tmp_path / "summary.md").read_text()
    assert "| - | frozen | 2 | 0.1 | - | 3 | success_rate | 0.500 |" in md
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no ppo_vae summary.json"):
        mod.summarise(tmp_path / "empty")
    with pytest.raises(ValueError, match="split"):
        mod.summarise(tmp_path, split="validation")


# ------------------------------------------------------------------------------- checkpoints
def test_resume_reads_a_version_1_checkpoint(tmp_path):
    """The first PPO format (everything at the top level, a bare torch RNG state) still loads."""
    from trl_staterep.rl.update import PPOUpdate

    m = make_ppo_models(env_fn(), "mlp")
    upd = PPOUpdate(m.actor, m.critic, PPOConfig(**TINY))
    with torch.no_grad():
        for p in m.actor.parameters():
            p.add_(0.5)
    old = {  # as train_ppo wrote it before the shared checkpoint module
        "format": "trl_staterep.ppo",
        "version": 1,
        "actor": {k: v.clone() for k, v in m.actor.state_dict().items()},
        "critic": {k: v.clone() for k, v in m.critic.state_dict().items()},
        "aux": None,
        "optimizer": upd.optimizer.state_dict(),
        "frames": 32,
        "batches": 1,
        "updates": 4,
        "logger_step": 32,
        "config": {**PPOConfig(**TINY).to_dict(), "separate_losses": False},
        "rng": torch.get_rng_state(),
        "extra": None,
    }
    torch.save(old, tmp_path / "ppo_last.pt")
    state = load_ppo_checkpoint(tmp_path / "ppo_last.pt")
    assert (state["frames"], state["counters"]["updates"], state["version"]) == (32, 4, 1)
    fresh = make_ppo_models(env_fn(), "mlp")
    log = ListLogger()
    res = train_ppo(
        env_fn,
        fresh.actor,
        fresh.critic,
        TINY,
        log,
        checkpoint_dir=tmp_path,
        resume=True,
        progress=False,
    )
    assert (res.frames, res.batches, res.updates) == (64, 2, 8) and [s for s, _ in log.rows] == [64]
    assert load_ppo_checkpoint(tmp_path / "ppo_last.pt")["version"] == 2


def test_training_checkpoint_restores_torch_numpy_and_python_rngs(tmp_path):
    import random

    import numpy as np

    from trl_staterep.modules.checkpoint import (
        load_training_checkpoint,
        restore_training_state,
        save_training_checkpoint,
    )

    net = nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters())
    net(torch.ones(3)).sum().backward()
    opt.step()
    path = save_training_checkpoint(
        tmp_path / "c.pt",
        "demo",
        modules={"net": net, "none": None},
        optimizers={"adam": opt},
        counters={"steps": 7},
    )
    want = (torch.rand(3), np.random.rand(3), random.random())
    other = nn.Linear(3, 2)
    other_opt = torch.optim.Adam(other.parameters())
    payload = load_training_checkpoint(path, "demo")
    assert restore_training_state(
        payload, {"net": other, "none": None}, {"adam": other_opt}, path
    ) == {"steps": 7}
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(want[0], got[0]) and np.array_equal(want[1], got[1]) and want[2] == got[2]
    assert torch.equal(other.weight, net.weight)
    assert other_opt.state_dict()["state"][0]["step"] == 1
    with pytest.raises(ValueError, match="is not a other checkpoint"):
        load_training_checkpoint(path, "other")
    with pytest.raises(ValueError, match="does not fit this run's net"):
        restore_training_state(payload, {"net": nn.Linear(4, 2)}, {}, path)


def test_one_finiteness_check_for_both_loops():
    from trl_staterep.objectives.common import check_finite as objectives_check
    from trl_staterep.validation import check_finite

    assert objectives_check is check_finite
    terms = TensorDict(
        {
            "loss_critic": torch.tensor(1.0),
            "aux_loss_kl": torch.tensor(float("inf")),
            "kl_approx": torch.tensor(float("nan")),
        },
        [],
    )
    check_finite(terms)  # only loss_* by default: diagnostics may be NaN
    with pytest.raises(
        FloatingPointError,
        match=r"train_ppo: Non-finite loss at step 5 \(batch 2\): aux_loss_kl=inf",
    ):
        check_finite(
            terms, step=5, owner="train_ppo", where="batch 2", prefixes=("loss", "aux_loss")
        )


def test_resume_after_a_kill_logs_each_step_once_and_removes_orphaned_tmp(tmp_path):
    """Issue 12.8: the csv kept the killed run's rows after the checkpoint and the resumed ones."""
    import csv

    from trl_staterep.loggers import RunLogger

    cfg = {**TINY, "total_frames": 128, "checkpoint_every": 2}
    m = make_ppo_models(env_fn(), "mlp")
    calls = []

    def kill_at_batch_4(batch):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt  # after batches 1-3 were logged, batch 2 checkpointed

    log = RunLogger(tmp_path / "run", "ppo", backends=("csv",))
    with pytest.raises(KeyboardInterrupt):
        train_ppo(
            env_fn,
            m.actor,
            m.critic,
            cfg,
            log,
            checkpoint_dir=tmp_path / "ckpt",
            on_batch=kill_at_batch_4,
            progress=False,
        )
    assert load_ppo_checkpoint(tmp_path / "ckpt" / "ppo_last.pt")["frames"] == 64
    orphan = tmp_path / "ckpt" / ".ppo_last.pt.tmp-999999999-0a1b2c3d"  # a kill mid-write
    orphan.write_bytes(b"partial")
    log = RunLogger(tmp_path / "run", "ppo", backends=("csv",))
    res = train_ppo(
        env_fn,
        m.actor,
        m.critic,
        cfg,
        log,
        checkpoint_dir=tmp_path / "ckpt",
        resume=True,
        progress=False,
    )
    assert res.frames == 128 and not orphan.exists()
    path = next((tmp_path / "run" / "csv").rglob("train/loss_critic.csv"))
    steps = [int(row[0]) for row in csv.reader(open(path))]
    assert steps == [32, 64, 96, 128]


def test_make_ppo_models_takes_stacked_frames():
    # probe14: CatFrames' stacked RGB frames (6 channels) were refused by every pixel
    # architecture ("C in (1, 2, 3, 4)"), whatever the user passed.
    from torchrl.envs import CatFrames

    from trl_staterep.envs import make_env

    env = TransformedEnv(make_env("PointMassPush", image_size=36), CatFrames(2, dim=-1))
    td = env.reset()
    assert td["pixels"].shape[-1] == 6
    for arch in ("cnn", "mlp"):
        with pytest.raises(ValueError, match=r"C in \(1, 2, 3, 4\)"):
            make_ppo_models(env, arch)
        out = make_ppo_models(env, arch, channels=6).actor(td.clone())
        assert out["action"].shape == (2,) and torch.isfinite(out["action_log_prob"])
    # finetune reads the count from the encoder it is given
    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 36, "channels": 6})
    m = make_ppo_models(env, "finetune", encoder=enc)
    out = m.actor(td.clone())
    assert out["latent"].shape == (4,)
    with torch.no_grad():
        torch.testing.assert_close(out["latent"], enc(td["pixels"]))
    rgb = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 36})
    with pytest.raises(ValueError, match=r"C = 3"):
        make_ppo_models(env, "finetune", encoder=rgb)


@pytest.mark.parametrize("clip_value", [0.2, None])
def test_clip_value_is_anchored_on_the_rollout_values_in_every_epoch(monkeypatch, clip_value):
    """SB3's clip_range_vf clips around the rollout's value. The advantages are computed
    again each epoch, which wrote that epoch's critic values under state_value, the key
    ClipPPOLoss clips around: the anchor drifted 0.6 by the second epoch (an audit)."""
    import trl_staterep.rl.loop as loop
    from trl_staterep.rl.envs import PPOEnvFactory
    from trl_staterep.rl.models import make_ppo_models

    factory = PPOEnvFactory(
        "PointMassPush", image_size=16, env_kwargs={"max_episode_steps": 7, "reward_type": "dense"}
    )
    torch.manual_seed(0)
    models = make_ppo_models(factory(), "mlp")
    anchors = []
    epoch = loop.EpochMinibatches.epoch

    def spy(self, data):
        anchors.append(data["state_value"].clone())
        yield from epoch(self, data)

    monkeypatch.setattr(loop.EpochMinibatches, "epoch", spy)
    cfg = dict(
        total_frames=64,
        frames_per_batch=64,
        minibatch_size=16,
        epochs=3,
        lr=3e-3,
        clip_value=clip_value,
        checkpoint_every=0,
    )
    loop.train_ppo(factory, models.actor, models.critic, cfg, progress=False)
    drift = [float((a - anchors[0]).abs().max()) for a in anchors[1:]]
    if clip_value is None:
        assert min(drift) > 1e-3  # without clipping the values are this epoch's critic's
    else:
        assert drift == [0.0, 0.0]


def _fake_run(
    folder, env="KukaGrasp", seed=0, lr=1e-4, rate=0.5, episodes=100, summary=True, extra=""
):
    """A ppo_vae run folder: summary.json and the composed config Hydra keeps."""
    folder.mkdir(parents=True)
    (folder / ".hydra").mkdir()
    (folder / ".hydra" / "config.yaml").write_text(
        f"seed: {seed}\nrun_name: r${{seed}}\nenv:\n  name: {env}\nppo:\n  lr: {lr}\n"
        f"vae:\n  latent_dim: 10\n  beta: 0.1\n{extra}"
    )
    if not summary:
        return
    kuka = env == "KukaGrasp"
    ev = {
        "num_episodes": episodes,
        "success_rate": rate if kuka else None,
        "success_ci": [rate - 0.1, rate + 0.1] if kuka else None,
        "mean_reward": rate,
        "reward_ci": [float("nan"), float("nan")],
        "mean_length": 10.0,
    }
    config = {"mode": "frozen", "latent_dim": 10, "beta": 0.1, "seed": seed, "env": env}
    (folder / "summary.json").write_text(json.dumps({"config": config, "eval": {"train": ev}}))


def test_summarise_sweep_names_heat_maps_of_long_settings_within_file_system_limits(tmp_path):
    # Audit 22: a sweep over two 223-character checkpoint paths made a heat-map name past
    # 255 bytes: OSError, and no table at all.
    mod = _summarise_sweep()
    long = "/tmp/" + "frozen_encoder_screen_candidates_session13_edges5_long_" * 4
    for i in (0, 1):
        _fake_run(tmp_path / str(i), extra=f"encoder:\n  checkpoint: {long}{i}/encoder.pt\n")
    result = mod.summarise(tmp_path)
    assert len(result["rows"]) == 2 and (tmp_path / "summary.md").is_file()
    names = [Path(p).name for p in result["heatmaps"] if "heatmap" in p]
    assert len(names) == 2 and len(set(names)) == 2  # the hash keeps the two apart
    assert all(len(n) <= 130 and Path(tmp_path / n).is_file() for n in names)


def test_summarise_sweep_keeps_settings_and_envs_apart_and_lists_unfinished_runs(tmp_path):
    """An audit: -m ppo.lr=1e-4,3e-2 was averaged as two 'seeds' of one row (with a t
    interval), a PointMassPush mean reward with a KukaGrasp success rate, and runs without a
    summary were left out without a word."""
    mod = _summarise_sweep()
    sweep = tmp_path / "sweep"
    _fake_run(sweep / "0", seed=0, lr=1e-4, rate=0.4)
    _fake_run(sweep / "1", seed=0, lr=3e-2, rate=0.0)
    _fake_run(sweep / "2", seed=1, lr=1e-4, rate=0.6)
    _fake_run(sweep / "3", env="PointMassPush", seed=0, rate=-3.0)
    _fake_run(sweep / "4", seed=2, lr=1e-4, summary=False)
    result = mod.summarise(sweep)
    rows = {(r["env"], json.dumps(r["setting"])): r for r in result["rows"]}
    slow = rows[("KukaGrasp", json.dumps({"ppo.lr": 0.0001}))]
    assert slow["seeds"] == [0, 1] and slow["mean"] == pytest.approx(0.5)
    assert rows[("KukaGrasp", json.dumps({"ppo.lr": 0.03}))]["seeds"] == [0]
    push = rows[("PointMassPush", "{}")]
    assert push["metric"] == "mean_reward" and push["mean"] == -3.0 and push["writeup_001"] is None
    assert slow["writeup_001"] is None  # a setting of its own is not figure 8's cell
    assert result["unfinished"] == [str(sweep / "4")]
    md = (sweep / "summary.md").read_text()
    assert "ppo.lr=0.03" in md and "Not finished" in md and str(sweep / "4") in md
    stored = json.loads((sweep / "summary.json").read_text())  # strict JSON: no NaN
    assert stored["rows"] and "NaN" not in (sweep / "summary.json").read_text()
    # one heat map per env and setting (latent x beta of the rows that share the rest)
    names = {Path(p).name for p in result["heatmaps"]}
    assert {
        "heatmap_PointMassPush_frozen_train.png",
        "heatmap_KukaGrasp_ppo.lr=0.03_frozen_train.png",
        "heatmap_KukaGrasp_ppo.lr=0.0001_frozen_train.png",
    } <= names
    # The same setting and seed twice is not two seeds: refused, naming both runs.
    twice = tmp_path / "twice"
    _fake_run(twice / "a", seed=0)
    _fake_run(twice / "b", seed=0)
    with pytest.raises(ValueError, match="same seed 0"):
        mod.summarise(twice)


def test_make_ppo_models_refuses_a_bad_init_scale_naming_it():
    # Checked before the env is read: the message names the argument and the value.
    for bad in (0, -1.0, "1"):
        with pytest.raises(ValueError, match=r"init_scale must be a number > 0, got"):
            make_ppo_models(None, "mlp", init_scale=bad)


def test_recipe_frames_stage_refuses_a_dataset_made_with_other_parameters(tmp_path):
    """Stage 1 reused any complete dataset at ``frames.path`` (another env, policy, seed,
    image size, or fewer frames than asked): the VAE trained on frames the run never asked
    for. It is refused as train_encoder refuses it, and the same parameters still reuse it."""
    recipe = _recipe()
    made = recipe.stage_frames(_compose(tmp_path), tmp_path / "run", {})
    assert len(made) == 64
    assert len(recipe.stage_frames(_compose(tmp_path), tmp_path / "run", {})) == 64  # reused
    for override in ("frames.seed=7", "frames.size=5000", f"env.image_size={SIZE * 2}"):
        with pytest.raises(ValueError, match="generated with other parameters"):
            recipe.stage_frames(_compose(tmp_path, override), tmp_path / "run", {})
    with pytest.raises(ValueError, match="generated with other parameters.*policy"):
        recipe.stage_frames(_compose(tmp_path, "frames.policy=ppo"), tmp_path / "run", {})
    # A complete PPO-frames dataset with fewer frames than frames.size asks for.
    from trl_staterep.data import FrameSink

    cfg = _compose(tmp_path, "frames.policy=ppo", f"frames.path={tmp_path}/ppo")
    sink = FrameSink(tmp_path / "ppo", 8, metadata={"env": "PointMassPush", "image_size": SIZE})
    sink(TensorDict({"pixels": torch.zeros(1, 8, SIZE, SIZE, 3, dtype=torch.uint8)}, [1, 8]))
    sink.finish()
    with pytest.raises(ValueError, match="holds 8 frames, fewer than the 64"):
        recipe.stage_frames(cfg, tmp_path / "run", {})


def test_recipe_refuses_a_fresh_run_over_a_run_before_its_record(tmp_path, monkeypatch):
    """``report.open_run`` rewrote run.json before the PPO / VAE loop refused a run without
    resume=true in a folder holding one; the refusal now comes first, and the earlier run's
    run.json (with its resolved config) stays as it was."""
    import json

    recipe = _recipe()
    run = tmp_path / "run"
    run.mkdir()
    recipe.report.open_run(run, "first", resume=False, config={"seed": 1})
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "ppo_last.pt").write_bytes(b"x")
    before = (run / "run.json").read_text()
    assert json.loads(before)["config"] == {"seed": 1}

    def first_stage(*args, **kwargs):
        raise AssertionError("the frames stage started")

    monkeypatch.setattr(recipe, "stage_frames", first_stage)
    with pytest.raises(FileExistsError, match=r"already holds a run \(checkpoints\).*run\.json"):
        recipe.run(_compose(tmp_path), run)
    assert (run / "run.json").read_text() == before
    # run.json alone (a run stopped in its frame collection) does not block a fresh start.
    (run / "checkpoints" / "ppo_last.pt").unlink()
    with pytest.raises(AssertionError, match="frames stage"):
        recipe.run(_compose(tmp_path), run)
    assert json.loads((run / "run.json").read_text())["config"]["seed"] == 0


def test_recipe_refuses_a_checkpoint_of_other_channels_before_any_stage(tmp_path):
    """An encoder.checkpoint trained on 1-channel images passed the checkpoint check and
    failed late, inside EncoderTransform, with a message that named no key. It is refused
    where the checkpoint is loaded, naming encoder.checkpoint, its channels and the env's."""
    one = build_encoder(
        {"family": "conv", "latent_dim": 4, "image_size": SIZE, "channels": 1, "width": 4}
    )
    path = save_encoder(tmp_path / "gray.pt", one)
    # finetune without the VAE term: it needs no decoder, so that check is not what refuses it
    for mode, more in (("frozen", []), ("finetune", ["encoder.aux_weight=0"])):
        cfg = _compose(tmp_path, f"encoder={mode}", f"encoder.checkpoint={path}", *more)
        with pytest.raises(ValueError) as err:
            _recipe().run(cfg, tmp_path / mode)
        msg = str(err.value)
        assert msg.startswith(f"encoder.checkpoint={str(path)!r} does not match this run")
        assert "channels: expected 3, checkpoint has 1" in msg
        assert f"renders 3-channel (RGB) {SIZE}x{SIZE} frames" in msg
        assert not (tmp_path / mode / "checkpoints").exists()  # no PPO ran


def test_recipe_run_on_a_checkpoint_is_labelled_with_its_own_beta(tmp_path):
    """A frozen run on ``encoder.checkpoint`` was named and reported with ``vae.beta``, which
    trains no VAE there: run_name leaves beta out, and summary.json / report.md give the
    checkpoint's own beta (its training's last), or none when the file records none."""
    import json

    torch.manual_seed(0)
    path = save_encoder(tmp_path / "enc.pt", tiny_encoder(), extra={"history": [{"beta": 1.0}]})
    assert "-beta10" in _compose(tmp_path, "vae.beta=10").run_name  # a VAE it trains
    cfg = _compose(tmp_path, "encoder=frozen", f"encoder.checkpoint={path}", "vae.beta=10")
    assert "beta" not in cfg.run_name
    summary = _recipe().run(cfg, tmp_path / "run")
    assert summary["config"]["beta"] == 1.0 and summary["encoder"]["beta"] == 1.0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["config"]["beta"] == 1.0
    report_md = (tmp_path / "run" / "report.md").read_text()
    assert "beta 1 (encoder" in report_md and "beta 10" not in report_md
    bare = save_encoder(tmp_path / "bare.pt", tiny_encoder())  # records no beta
    cfg = _compose(tmp_path, "encoder=frozen", f"encoder.checkpoint={bare}", "ppo.total_frames=32")
    summary = _recipe().run(cfg, tmp_path / "bare")
    assert summary["config"]["beta"] is None
    assert "beta" not in (tmp_path / "bare" / "report.md").read_text().splitlines()[2]
    rows = load_script("recipes/summarise_sweep.py", "summarise_sweep").summarise(tmp_path)
    assert rows is not None  # a run without beta is summarised, not a crash


def test_recipe_resume_on_another_encoder_checkpoint_is_refused(tmp_path):
    """Resuming PPO with another ``encoder.checkpoint`` went on silently on the new encoder,
    under the old policy; the PPO checkpoint now records the file's checksum, and a resume on
    another file is refused naming both. The same file resumes."""
    torch.manual_seed(0)
    a = save_encoder(tmp_path / "a.pt", tiny_encoder())
    b = save_encoder(tmp_path / "b.pt", tiny_encoder())
    recipe, run = _recipe(), tmp_path / "run"
    args = ("encoder=frozen", "ppo.total_frames=32")
    recipe.run(_compose(tmp_path, *args, f"encoder.checkpoint={a}"), run)
    more = (*args[:1], "resume=true", "ppo.total_frames=64")
    with pytest.raises(ValueError, match=r"a\.pt.*checksum.*b\.pt.*checksum"):
        recipe.run(_compose(tmp_path, *more, f"encoder.checkpoint={b}"), run)
    resumed = recipe.run(_compose(tmp_path, *more, f"encoder.checkpoint={a}"), run)
    assert resumed["ppo"]["frames"] == 64


def test_write_report_saves_the_resolved_config_beside_the_checkpoints(tmp_path):
    """checkpoints/config.yaml was a copy of Hydra's unresolved .hydra/config.yaml: under
    preset=quick its run_name kept ``${now:...}``, which names another run (or fails) when
    read later. It is the run's resolved config."""
    from omegaconf import OmegaConf

    from trl_staterep import report

    cfg = _compose(tmp_path, "preset=quick")
    run_name = cfg.run_name  # resolved once, as the run sees it
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    OmegaConf.save(cfg, run / ".hydra" / "config.yaml")  # as Hydra writes it: unresolved
    assert "${now:" in (run / ".hydra" / "config.yaml").read_text()

    class Logger:
        wandb_dir = None

        def log_summary(self, summary):
            pass

    summary = {
        "config": {"beta": 0.1},
        "eval": {},
        "ppo": {"frames": 64, "frames_per_second": 10.0, "batches": 2},
        "time_s": 1.0,
    }
    report.write_report(cfg, run, Logger(), summary)
    saved = (run / "checkpoints" / "config.yaml").read_text()
    assert "${" not in saved
    assert OmegaConf.load(run / "checkpoints" / "config.yaml").run_name.startswith("quick-")
    assert run_name.startswith("quick-")
