"""The lean collection path (trl_staterep.rl.lean) against TorchRL's Collector: same seed,
same batches, losses, gradients and final weights, compared with torch.equal."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from trl_staterep.envs import make_env
from trl_staterep.modules import build_encoder
from trl_staterep.rl.collection import EpisodeStatsEnvFactory, add_episode_stats
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.lean import LeanCollector, lean_support, make_lean_collector
from trl_staterep.rl.loop import train_ppo
from trl_staterep.rl.models import make_ppo_models

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_ppo_sb3  # noqa: E402  (the benchmark's synthetic env)


class StateEnv:
    """PointMassPush on its state vector (picklable env_fn)."""

    def __init__(self, n: int):
        self.n = n

    def __call__(self):
        return make_env("PointMassPush", pixels=False, num_workers=self.n, parallel=False)


class SyntheticEnv:
    def __init__(self, n: int, encoder: nn.Module):
        self.n, self.encoder = n, encoder

    def __call__(self):
        return bench_ppo_sb3.TorchRLEnvFn("synthetic", self.encoder, self.n)()


def _conv_encoder(size: int) -> nn.Module:
    torch.manual_seed(3)
    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": size, "width": 4})
    return enc.eval().requires_grad_(False)


class CatEnv:
    """PointMassPush with the state and the goal concatenated into one policy input, as the
    linearised recipe's RL stage builds it (CatTensors, the inputs kept)."""

    def __init__(self, n: int):
        self.n = n

    def __call__(self):
        from torchrl.envs import CatTensors, TransformedEnv

        keys = ["observation", "desired_goal"]
        cat = CatTensors(in_keys=keys, out_key="policy_input", del_keys=False, sort=False)
        return TransformedEnv(StateEnv(self.n)(), cat)


def _linearised_recipe():
    import importlib.util

    if "linearised_recipe" in sys.modules:
        return sys.modules["linearised_recipe"]
    path = Path(__file__).resolve().parents[1] / "recipes" / "linearised.py"
    spec = importlib.util.spec_from_file_location("linearised_recipe", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["linearised_recipe"] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


class _StateEncoder(nn.Module):
    """A frozen linear map of the 8-D state (the recipe's state-input latent reward)."""

    latent_dim = 3
    input_spec = {"kind": "vector"}

    def __init__(self):
        super().__init__()
        torch.manual_seed(4)
        self.net = nn.Linear(8, 3)
        self.requires_grad_(False)

    def forward(self, x):
        return self.net(x)


def _latent_env(name: str):
    """The linearised recipe's RL-stage env with a latent reward (``RewardEnvFactory``):
    ``latent<kind><n>``, kind ``p`` = sparse + latent potential on the state, ``d`` = the
    negative latent distance alone (it replaces the env reward) on the state, ``x`` = push +
    latent potential on 32 px frames with a conv encoder."""
    rec = _linearised_recipe()
    kind, n = name[len("latent")], int(name[-1])
    if kind == "x":
        return rec.RewardEnvFactory(
            "push+latent_potential",
            _conv_encoder(32),
            32,
            20,
            reward_input="pixels",
            added_scale=0.5,
            num_envs=n,
        )
    reward = "sparse+latent_potential" if kind == "p" else "latent_distance"
    return rec.RewardEnvFactory(
        reward,
        _StateEncoder(),
        32,
        20,
        scale=2.0,
        reward_input="state",
        pixels=False,
        num_envs=n,
    )


def _stack(name: str):
    """(env_fn, latent key) of the stacks the lean path must reproduce."""
    if name.startswith("latent"):
        return _latent_env(name), _linearised_recipe().POLICY_KEY
    if name.startswith("cat"):
        return CatEnv(int(name[-1])), "policy_input"
    if name.startswith("state"):
        return StateEnv(int(name[-1])), "observation"
    if name.startswith("pixels"):
        enc = _conv_encoder(32)
        return PPOEnvFactory(
            "PointMassPush", image_size=32, encoder=enc, num_workers=int(name[-1])
        ), "latent"
    return SyntheticEnv(int(name[-1]), _conv_encoder(48)), "latent"


class _Log:
    def __init__(self):
        self.rows = []

    def log_scalars(self, metrics, step):
        self.rows.append((step, {k: v for k, v in metrics.items() if not k.startswith("time/")}))


def _train(env_fn, key, collector: str, tmp: Path, **cfg):
    torch.manual_seed(11)
    models = make_ppo_models(env_fn(), "frozen", latent_key=key)
    batches, log = [], _Log()
    config = {
        "total_frames": 96,
        "frames_per_batch": 32,
        "minibatch_size": 16,
        "epochs": 2,
        "seed": 5,
        "collector": collector,
        "checkpoint_every": 2,
        **cfg,
    }
    res = train_ppo(
        env_fn,
        models.actor,
        models.critic,
        config,
        logger=log,
        progress=False,
        on_batch=lambda d: batches.append(d.clone()),
        checkpoint_dir=tmp / collector,
    )
    return res, models, batches, log.rows


def _assert_same_batches(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.batch_size == y.batch_size and x.names == y.names
        keys = set(x.keys(True, True))
        assert keys == set(y.keys(True, True))
        for k in keys:
            u, v = x.get(k), y.get(k)
            assert u.dtype == v.dtype and u.shape == v.shape, k
            assert torch.equal(u, v), k
            assert not v.is_inference(), k  # the lean steps run in inference mode; not its batch


@pytest.mark.parametrize(
    "stack",
    [
        "state1",
        "state4",
        "cat1",
        "cat4",
        "pixels1",
        "synthetic1",
        "synthetic4",
        "latentp1",
        "latentp4",
        "latentd4",
        "latentx1",
        "latentx4",
    ],
)
def test_lean_path_is_bit_identical_to_the_collector(stack, tmp_path):
    env_fn, key = _stack(stack)
    ref, ref_models, ref_batches, ref_log = _train(env_fn, key, "torchrl", tmp_path)
    got, models, batches, log = _train(env_fn, key, "lean", tmp_path)
    assert ref.collector == "torchrl" and got.collector == "lean"
    _assert_same_batches(ref_batches, batches)
    assert ref_log == log  # every loss and metric of every batch
    for m_ref, m in ((ref_models.actor, models.actor), (ref_models.critic, models.critic)):
        for (n, p_ref), (_, p) in zip(m_ref.named_parameters(), m.named_parameters(), strict=True):
            assert torch.equal(p_ref, p), n
            assert torch.equal(p_ref.grad, p.grad), n  # the last update's gradients
    assert (got.frames, got.batches, got.updates) == (ref.frames, ref.batches, ref.updates)


@pytest.mark.parametrize("stack", ["state1", "latentp4"])
def test_inference_mode_steps_give_the_no_grad_batches_and_ordinary_state(stack):
    env_fn, key = _stack(stack)
    batches, cols = {}, {}
    for fast in (False, True):
        env = add_episode_stats(env_fn())
        torch.manual_seed(0)
        actor = make_ppo_models(env, "frozen", latent_key=key).actor
        col = LeanCollector(env, actor, frames_per_batch=64, total_frames=10**6)
        col.inference_mode = fast
        col.set_seed(0)
        col.reset()
        torch.manual_seed(1)
        batches[fast] = [col.rollout() for _ in range(3)]  # episodes end inside the batches
        cols[fast] = col
    _assert_same_batches(batches[False], batches[True])
    col = cols[True]
    # what outlives a batch is ordinary: the next batch's root, the trajectory ids, and the
    # env itself, which steps on outside inference mode and takes in-place writes
    assert not any(v.is_inference() for v in col._carrier.values())
    assert not col._traj_ids.is_inference()
    td = col.env.rollout(3, break_when_any_done=False)
    td.apply_(lambda x: x.zero_() if x.is_floating_point() else x)
    for c in cols.values():
        c.shutdown()


def test_lean_path_with_batches_not_a_multiple_of_the_total(tmp_path):
    env_fn, key = _stack("state4")
    ref, _, ref_batches, ref_log = _train(env_fn, key, "torchrl", tmp_path, total_frames=80)
    got, _, batches, log = _train(env_fn, key, "lean", tmp_path, total_frames=80)
    assert got.collector == "lean" and got.frames == ref.frames == 96
    _assert_same_batches(ref_batches, batches)
    assert ref_log == log


def test_unsupported_stacks_fall_back_to_the_collector_with_a_reason(tmp_path, caplog):
    env_fn = PPOEnvFactory("PointMassPush", image_size=36)
    m = make_ppo_models(env_fn(), "cnn")  # shared trunk: the actor is [trunk, head, dist]
    cfg = {"total_frames": 32, "frames_per_batch": 32, "minibatch_size": 16, "epochs": 1}
    with caplog.at_level("INFO", logger="trl_staterep.rl.loop"):
        res = train_ppo(env_fn, m.actor, m.critic, cfg, progress=False)
    assert res.collector.startswith("torchrl: the actor has 3 modules")
    assert "collecting with TorchRL's Collector" in caplog.text
    res = train_ppo(env_fn, m.actor, m.critic, {**cfg, "collector": "torchrl"}, progress=False)
    assert res.collector == "torchrl"


def test_lean_support_names_what_it_does_not_mirror():
    from torchrl.envs import ObservationNorm, TransformedEnv

    env = add_episode_stats(make_env("PointMassPush", pixels=False))
    actor = make_ppo_models(env, "frozen", latent_key="observation").actor
    cfg = PPOConfig(frames_per_batch=32, minibatch_size=16)
    assert lean_support(env, actor, cfg, torch.device("cpu")) is None
    assert "CPU only" in lean_support(env, actor, cfg, torch.device("meta"))
    normed = TransformedEnv(
        make_env("PointMassPush", pixels=False),
        ObservationNorm(loc=0.0, scale=1.0, in_keys=["observation"]),
    )
    assert "ObservationNorm" in lean_support(add_episode_stats(normed), actor, cfg, "cpu")
    assert "multiple of 3" in lean_support(
        add_episode_stats(make_env("PointMassPush", pixels=False, num_workers=3, parallel=False)),
        actor,
        cfg,
        "cpu",
    )
    col, why = make_lean_collector(
        EpisodeStatsEnvFactory(StateEnv(1)), nn.Linear(2, 2), cfg, torch.device("cpu"), 32
    )
    assert col is None and "not a ProbabilisticActor" in why
    with pytest.raises(ValueError, match="unsupported actor"):
        LeanCollector(env, nn.Linear(2, 2), 32, 32)


def test_collector_option_is_checked():
    with pytest.raises(ValueError, match="collector must be one of"):
        PPOConfig(collector="fast")


@pytest.mark.parametrize("low, high", [(-1.0, 1.0), (-2.0, 3.0)])
@pytest.mark.parametrize("shape", [(3,), (500, 3)])
def test_tanh_normal_sampler_is_the_distribution_op_for_op(low, high, shape):
    from torchrl.modules.distributions import TanhNormal

    from trl_staterep.rl.lean import _TanhNormalSampler

    kwargs = {"low": torch.full((3,), low), "high": torch.full((3,), high), "tanh_loc": False}
    sampler = _TanhNormalSampler.build(TanhNormal, kwargs)
    assert sampler is not None and (sampler.affine is None) == (low == -1.0)
    loc = torch.randn(shape) * 10  # many saturated tanh values
    scale = torch.rand(shape) * 2 + 1e-4
    state = torch.get_rng_state()
    want = TanhNormal(loc, scale, **kwargs).rsample_and_log_prob(())
    after = torch.get_rng_state()
    torch.set_rng_state(state)
    got = sampler(loc, scale)
    assert torch.equal(torch.get_rng_state(), after)  # the same draws
    assert torch.equal(want[0], got[0]) and torch.equal(want[1], got[1])
    assert _TanhNormalSampler.build(TanhNormal, {**kwargs, "tanh_loc": True}) is None
    assert _TanhNormalSampler.build(torch.distributions.Normal, {}) is None


@pytest.mark.slow
def test_lean_path_is_bit_identical_on_kuka_grasp(tmp_path):
    """KukaGrasp's image observation (not a dict) through the lean path."""
    env_fn = PPOEnvFactory(
        "KukaGrasp", image_size=32, encoder=_conv_encoder(32), env_kwargs={"max_steps": 8}
    )
    ref, ref_models, ref_batches, ref_log = _train(
        env_fn, "latent", "torchrl", tmp_path, total_frames=32, frames_per_batch=16
    )
    got, models, batches, log = _train(
        env_fn, "latent", "lean", tmp_path, total_frames=32, frames_per_batch=16
    )
    assert got.collector == "lean"
    _assert_same_batches(ref_batches, batches)
    assert ref_log == log
    for p_ref, p in zip(ref_models.actor.parameters(), models.actor.parameters(), strict=True):
        assert torch.equal(p_ref, p)


def test_lean_support_names_the_latent_rewards_it_does_not_mirror():
    from torchrl.envs import TransformedEnv

    from trl_staterep.transforms import LatentDistanceReward

    def env_with(**kw):
        t = LatentDistanceReward(
            nn.Identity(), in_key="observation", input_kind="vector", latent_dim=8, **kw
        )
        return add_episode_stats(TransformedEnv(make_env("PointMassPush", pixels=False), t))

    cfg = PPOConfig(frames_per_batch=32, minibatch_size=16)
    fixed = env_with(goal_key="goal_obs", goal_latent=torch.zeros(8))
    actor = make_ppo_models(fixed, "frozen", latent_key="observation").actor
    assert "fixed goal" in lean_support(fixed, actor, cfg, torch.device("cpu"))
    given = env_with(goal_key="goal_obs")  # a goal given at reset, not emitted by the env
    assert "does not emit" in lean_support(given, actor, cfg, torch.device("cpu"))


def test_lean_rollout_through_the_distribution_itself_gives_the_sampler_batches():
    # Where the op-for-op sampler does not apply (another distribution, tanh_loc, an input
    # it does not mirror) each step builds the actor's distribution with its kwargs; both
    # paths draw the same actions from the same RNG state.
    batches = {}
    for use_sampler in (True, False):
        env = add_episode_stats(StateEnv(1)())
        torch.manual_seed(0)
        actor = make_ppo_models(env, "frozen", latent_key="observation").actor
        col = LeanCollector(env, actor, frames_per_batch=32, total_frames=10**6)
        assert col._sampler is not None  # TanhNormal on PointMassPush's state: it applies
        if not use_sampler:
            col._sampler = None
        col.set_seed(0)
        col.reset()
        torch.manual_seed(1)
        batches[use_sampler] = [col.rollout() for _ in range(2)]
        col.shutdown()
    _assert_same_batches(batches[True], batches[False])
