"""PPO known answers on a one-step TorchRL bandit built here: learning, coefficients, GAE.

Only the public names of ``trl_staterep.rl.ppo`` are used (``PPOConfig``, ``train_ppo``,
``make_ppo_loss``); every expected value is computed by hand or with ``torch.distributions``.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Composite, OneHot, Unbounded
from torchrl.envs import EnvBase
from torchrl.modules import OneHotCategorical, ProbabilisticActor, ValueOperator

from trl_staterep.rl.ppo import PPOConfig, make_ppo_loss, train_ppo


class SignBandit(EnvBase):
    """One-step contextual bandit: observe ``s`` in {-1, +1}, reward 1 for action ``(s + 1) / 2``.

    Every episode ends after one step, so the optimal policy's reward is 1 per step and a
    uniform policy's 0.5; the policy must read the observation to beat 0.5.
    """

    def __init__(self, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = OneHot(2)
        self.reward_spec = Unbounded(shape=(1,))
        self._gen = torch.Generator().manual_seed(seed)

    def _reset(self, tensordict=None):
        sign = 1.0 if torch.rand((), generator=self._gen) < 0.5 else -1.0
        return TensorDict({"observation": torch.tensor([sign])}, [])

    def _step(self, tensordict):
        right = int(tensordict["observation"].item() > 0)
        reward = float(tensordict["action"].argmax(-1).item() == right)
        return TensorDict(
            {
                "observation": tensordict["observation"].clone(),
                "reward": torch.tensor([reward]),
                "done": torch.tensor([True]),
                "terminated": torch.tensor([True]),
            },
            [],
        )

    def _set_seed(self, seed):
        if seed is not None:
            self._gen.manual_seed(int(seed))


def make_bandit():
    return SignBandit()


def bandit_models(seed: int = 0):
    """A linear softmax policy and a linear critic on the 1-D observation."""
    torch.manual_seed(seed)
    env = SignBandit()
    policy_net = nn.Linear(1, 2)
    nn.init.zeros_(policy_net.weight)
    nn.init.zeros_(policy_net.bias)  # uniform policy: reward 0.5 before training
    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"],
        spec=env.action_spec,
        distribution_class=OneHotCategorical,
        return_log_prob=True,
    )
    critic = ValueOperator(nn.Linear(1, 1), in_keys=["observation"])
    return actor, critic


def p_right(actor) -> torch.Tensor:
    """The policy's probability of the rewarded action for s = -1 and s = +1."""
    logits = actor.module[0].module(torch.tensor([[-1.0], [1.0]]))
    probs = logits.softmax(-1)
    return torch.stack([probs[0, 0], probs[1, 1]])


# ------------------------------------------------------------------------------- learning
def test_train_ppo_solves_the_one_step_bandit():
    actor, critic = bandit_models()
    assert torch.allclose(p_right(actor), torch.full((2,), 0.5))
    cfg = {
        "total_frames": 384,
        "frames_per_batch": 64,
        "minibatch_size": 32,
        "epochs": 4,
        "lr": 0.05,
        "seed": 0,
    }
    res = train_ppo(make_bandit, actor, critic, cfg, progress=False)
    assert res.frames == 384 and res.batches == 6 and res.updates == 6 * 4 * 2
    with torch.no_grad():
        assert (p_right(actor) > 0.9).all(), p_right(actor)
        # The critic learns E[reward | s] = P(right action | s), which is near 1 by now.
        values = critic.module(torch.tensor([[-1.0], [1.0]])).squeeze(-1)
    assert (values > 0.6).all(), values
    assert res.last_metrics["train/reward"] > 0.8


# ------------------------------------------------------------------------------- coefficients
def on_policy_batch(actor, n: int = 8, seed: int = 0) -> TensorDict:
    """A batch whose stored log-probs are the current policy's (PPO ratio exactly 1)."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.where(torch.rand(n, 1, generator=gen) < 0.5, -1.0, 1.0)
    action = nn.functional.one_hot(torch.randint(2, (n,), generator=gen), 2)
    logits = actor.module[0].module(obs).detach()
    log_prob = torch.distributions.Categorical(logits=logits).log_prob(action.argmax(-1))
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            "action_log_prob": log_prob,
            "advantage": torch.randn(n, 1, generator=gen) + 0.5,
            "value_target": torch.randn(n, 1, generator=gen) * 3,
            "state_value": torch.randn(n, 1, generator=gen),
        },
        [n],
    )


@pytest.fixture
def models():
    actor, critic = bandit_models()
    with torch.no_grad():  # a non-uniform policy, so the entropy is not log 2 by symmetry
        actor.module[0].module.weight.copy_(torch.tensor([[0.7], [-0.4]]))
        actor.module[0].module.bias.copy_(torch.tensor([0.3, -0.2]))
    return actor, critic


def _loss(models, batch, **cfg):
    loss, _ = make_ppo_loss(*models, PPOConfig(**cfg))
    return loss(batch.clone())


def test_entropy_coeff_scales_the_entropy_term(models):
    batch = on_policy_batch(models[0])
    logits = models[0].module[0].module(batch["observation"]).detach()
    entropy = torch.distributions.Categorical(logits=logits).entropy().mean()
    for coeff in (0.0, 0.01, 0.3):
        out = _loss(models, batch, entropy_coeff=coeff)
        torch.testing.assert_close(out["loss_entropy"], -coeff * entropy, rtol=1e-5, atol=1e-7)


def test_critic_coeff_scales_the_squared_value_error(models):
    batch = on_policy_batch(models[0])
    with torch.no_grad():
        value = models[1].module(batch["observation"])
    mse = (value - batch["value_target"]).pow(2).mean()
    for coeff in (0.5, 2.0):
        out = _loss(models, batch, critic_coeff=coeff)
        torch.testing.assert_close(out["loss_critic"], coeff * mse, rtol=1e-5, atol=1e-6)


def test_normalize_advantage_reaches_the_objective(models):
    # With ratio 1 the clipped objective is -mean(A): normalised advantages have mean 0.
    batch = on_policy_batch(models[0])
    raw = _loss(models, batch, normalize_advantage=False)["loss_objective"]
    torch.testing.assert_close(raw, -batch["advantage"].mean(), rtol=1e-5, atol=1e-6)
    normalised = _loss(models, batch, normalize_advantage=True)["loss_objective"]
    assert abs(float(normalised.detach())) < 1e-5 < abs(float(raw.detach()))


def test_clip_value_clips_the_value_step_around_the_stored_value(models):
    batch = on_policy_batch(models[0])
    with torch.no_grad():
        value = models[1].module(batch["observation"])
    old, target, c = batch["state_value"], batch["value_target"], 0.1
    clipped = old + (value - old).clamp(-c, c)
    expected = 0.5 * torch.maximum((value - target) ** 2, (clipped - target) ** 2).mean()
    got = _loss(models, batch, critic_coeff=0.5, clip_value=c)["loss_critic"]
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    unclipped = _loss(models, batch, critic_coeff=0.5)["loss_critic"]
    assert (
        float(got.detach()) > float(unclipped.detach()) + 1e-3
    )  # the clipped branch is larger here


def test_max_grad_norm_reaches_the_update():
    # Adam's first step is lr * g / (|g| + eps): clipping the gradient norm far below eps
    # (1e-5) shrinks it by orders of magnitude, while any norm >> eps leaves it at ~lr.
    def displacement(max_grad_norm):
        actor, critic = bandit_models()
        before = [p.detach().clone() for p in (*actor.parameters(), *critic.parameters())]
        cfg = {
            "total_frames": 16,
            "frames_per_batch": 16,
            "minibatch_size": 16,
            "epochs": 1,
            "lr": 0.01,
            "max_grad_norm": max_grad_norm,
        }
        train_ppo(make_bandit, actor, critic, cfg, progress=False)
        after = [*actor.parameters(), *critic.parameters()]
        return max(float((a.detach() - b).abs().max()) for a, b in zip(after, before, strict=True))

    free, clipped = displacement(None), displacement(1e-10)
    assert free == pytest.approx(0.01, rel=0.05)
    assert clipped < 1e-6


# ------------------------------------------------------------------------------- GAE
def gae_reference(gamma, lmbda, value, next_value, reward, done, terminated):
    """GAE by its definition, one step at a time in plain Python (no torchrl)."""
    advantages = [0.0] * len(reward)
    running = 0.0
    for t in reversed(range(len(reward))):
        bootstrap = 0.0 if terminated[t] else gamma * next_value[t]
        delta = reward[t] + bootstrap - value[t]
        # A truncated or terminated step starts a new trace.
        running = delta + (0.0 if done[t] else gamma * lmbda * running)
        advantages[t] = running
    return advantages, [a + v for a, v in zip(advantages, value, strict=True)]


def test_gae_from_make_ppo_loss_matches_the_definition():
    # Two episodes in one time-ordered batch: one terminated at t=2, one truncated at t=5.
    value = [0.5, -0.2, 1.0, 0.3, 0.0, 2.0]
    next_value = [-0.2, 1.0, 9.0, 0.0, 2.0, 4.0]  # 9.0 follows a terminal: must be ignored
    reward = [1.0, 0.0, 2.0, -1.0, 0.5, 1.0]
    done = [False, False, True, False, False, True]
    terminated = [False, False, True, False, False, False]
    adv, target = gae_reference(0.9, 0.8, value, next_value, reward, done, terminated)
    # Hand check of the last, truncated step: r + gamma * V(next) - V = 1 + 0.9 * 4 - 2.
    assert adv[5] == pytest.approx(2.6)

    def col(xs, dtype=torch.float32):
        return torch.tensor(xs, dtype=dtype).unsqueeze(-1)

    td = TensorDict(
        {
            "observation": col(value),
            "next": {
                "observation": col(next_value),
                "reward": col(reward),
                "done": col(done, torch.bool),
                "terminated": col(terminated, torch.bool),
            },
        },
        [6],
    )
    identity = nn.Linear(1, 1)
    with torch.no_grad():  # the critic returns its input: V(s) = s
        identity.weight.fill_(1.0)
        identity.bias.zero_()
    critic = ValueOperator(identity, in_keys=["observation"])
    actor, _ = bandit_models()
    _, gae = make_ppo_loss(actor, critic, PPOConfig(gamma=0.9, gae_lambda=0.8))
    with torch.no_grad():
        gae(td)
    torch.testing.assert_close(td["advantage"], col(adv), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(td["value_target"], col(target), rtol=1e-5, atol=1e-6)


# ------------------------------------------------- session 19: known answers for rl/ mutants
def test_auto_device_is_cuda_only_where_cuda_is_available():
    from trl_staterep.rl.config import resolve_device

    expected = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("auto") == expected
    assert resolve_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize(
    "name", ["lr", "adam_eps", "weight_decay", "entropy_coeff", "critic_coeff", "aux_loss_weight"]
)
def test_ppo_config_refuses_a_negative_coefficient_naming_it(name):
    with pytest.raises(ValueError, match=rf"{name} must be"):
        PPOConfig(**{name: -0.5})
    assert getattr(PPOConfig(**{name: 0.0}), name) == 0.0  # the bound itself is allowed


def test_evaluate_runs_every_eval_every_batches_and_after_the_last():
    # 4 batches of 16 frames, eval_every=3: after batch 3 (48 frames) and the last (64).
    actor, critic = bandit_models()
    cfg = {"total_frames": 64, "frames_per_batch": 16, "minibatch_size": 16, "epochs": 1}
    calls = []

    def evaluate(frames):
        calls.append(frames)
        return {"eval/calls": float(len(calls))}

    res = train_ppo(
        make_bandit, actor, critic, cfg, evaluate=evaluate, eval_every=3, progress=False
    )
    assert calls == [48, 64] and res.last_metrics["eval/calls"] == 2.0
    # No evaluate: eval_every alone calls nothing.
    res = train_ppo(make_bandit, *bandit_models(), cfg, eval_every=1, progress=False)
    assert res.batches == 4 and not any(k.startswith("eval/") for k in res.last_metrics)


def test_encoder_parameters_train_at_encoder_lr_in_their_own_group():
    from trl_staterep.rl.update import PPOUpdate

    actor, critic = bandit_models()
    encoder = critic.module  # stands in for a fine-tuned encoder: its weights get encoder_lr
    update = PPOUpdate(actor, critic, PPOConfig(lr=1e-3, encoder_lr=2e-5), encoder=encoder)
    groups = {g["name"]: g for g in update.optimizer.param_groups}
    assert sorted(groups) == ["encoder", "policy"]
    assert groups["encoder"]["lr"] == groups["encoder"]["base_lr"] == 2e-5
    assert groups["policy"]["lr"] == 1e-3
    assert [id(p) for p in groups["encoder"]["params"]] == [id(p) for p in encoder.parameters()]
    assert [id(p) for p in groups["policy"]["params"]] == [id(p) for p in actor.parameters()]
    # Without encoder_lr the encoder group falls back to lr.
    actor, critic = bandit_models()
    update = PPOUpdate(actor, critic, PPOConfig(lr=1e-3), encoder=critic.module)
    assert [g["lr"] for g in update.optimizer.param_groups] == [1e-3, 1e-3]
    # Audit 22: an encoder that no network uses (a trainable EncoderTransform on the env,
    # whose latents reach the batch detached) was dropped from the optimiser without a word.
    with pytest.raises(ValueError, match="encoder= is a module whose parameters none of"):
        PPOUpdate(*bandit_models(), PPOConfig(lr=1e-3), encoder=bandit_models()[1].module)
    frozen = bandit_models()[1].module.requires_grad_(False)  # nothing to train: no refusal
    assert len(PPOUpdate(*bandit_models(), PPOConfig(), encoder=frozen).optimizer.param_groups) == 1


def test_zero_entropy_coeff_computes_the_entropy_without_a_graph(models, monkeypatch):
    import trl_staterep.rl.update as update_module

    # The loss class is built once per process and cached: build it afresh here.
    monkeypatch.setattr(update_module, "_CLIP_PPO_LOSS", None)
    batch = on_policy_batch(models[0])
    logits = models[0].module[0].module(batch["observation"]).detach()
    entropy = torch.distributions.Categorical(logits=logits).entropy().mean()
    zero = _loss(models, batch, entropy_coeff=0.0)
    assert float(zero["loss_entropy"]) == 0.0 and not zero["loss_entropy"].requires_grad
    torch.testing.assert_close(zero["entropy"].mean(), entropy, rtol=1e-5, atol=1e-7)
    some = _loss(models, batch, entropy_coeff=0.01)
    assert some["loss_entropy"].requires_grad  # any other coefficient: ClipPPOLoss's own path


# ------------------------------------------------------------ GAE without a critic (session 20)
def _step_value_batch(value, next_value, reward, done, terminated, shape):
    """A batch of ``shape`` (time last) holding the values GAE reads when it has no critic."""

    def col(xs, dtype=torch.float32):
        return torch.as_tensor(xs, dtype=dtype).reshape(*shape, 1)

    return TensorDict(
        {
            "state_value": col(value),
            "next": {
                "state_value": col(next_value),
                "reward": col(reward),
                "done": col(done, torch.bool),
                "terminated": col(terminated, torch.bool),
            },
        },
        shape,
        names=[None] * (len(shape) - 1) + ["time"],
    )


def test_gae_on_step_values_matches_the_definition_and_writes_raw_advantages():
    """make_gae(cfg, None), the GAE train_ppo runs on StepValues' values: the hand-checked
    recursion (terminated drops the bootstrap, truncated keeps it, both cut the trace), gamma
    and lambda from the config, advantages not standardised (average_gae=False), vectorised."""
    from trl_staterep.rl.advantage import make_gae

    value = [0.5, -0.2, 1.0, 0.3, 0.0, 2.0, 1.5]
    next_value = [-0.2, 1.0, 9.0, 0.0, 2.0, 4.0, 3.0]  # 9.0 follows a terminal: ignored
    reward = [1.0, 0.0, 2.0, -1.0, 0.5, 1.0, 0.0]
    done = [False, False, True, False, False, True, False]  # terminated at 2, truncated at 5
    terminated = [False, False, True, False, False, False, False]
    adv, target = gae_reference(0.9, 0.8, value, next_value, reward, done, terminated)
    # By hand: the truncated step bootstraps (1 + 0.9 * 4 - 2), the last step of the batch
    # too (0 + 0.9 * 3 - 1.5), the terminal one does not (2 - 1).
    assert adv[5] == pytest.approx(2.6) and adv[6] == pytest.approx(1.2)
    assert adv[2] == pytest.approx(1.0)
    assert adv[1] == pytest.approx(0.0 + 0.9 * 1.0 + 0.2 + 0.9 * 0.8 * 1.0)
    td = _step_value_batch(value, next_value, reward, done, terminated, (7,))
    gae = make_gae(PPOConfig(gamma=0.9, gae_lambda=0.8), None)
    assert gae.vectorized  # the per-step loop is 30x slower (same values)
    with torch.no_grad():
        gae(td)
    torch.testing.assert_close(td["advantage"], torch.tensor(adv).unsqueeze(-1))
    torch.testing.assert_close(td["value_target"], torch.tensor(target).unsqueeze(-1))


def test_gae_sits_on_the_configs_device_not_torchs_default_one():
    """make_gae puts gamma and lambda on cfg.device; GAE's own default is torch's default
    device ('meta' here stands in for a CUDA default that a CPU run must not pick up)."""
    from trl_staterep.rl.advantage import make_gae

    with torch.device("meta"):
        gae = make_gae(PPOConfig(device="cpu"), None)
    assert gae.gamma.device.type == "cpu" and gae.lmbda.device.type == "cpu"


def test_gae_on_step_values_matches_torchrls_functional_gae_on_random_env_by_time_batches():
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    from trl_staterep.rl.advantage import make_gae

    gen = torch.Generator().manual_seed(0)
    shape = (3, 9)  # [env, time]
    value, next_value, reward = (torch.randn(*shape, generator=gen) for _ in range(3))
    done = torch.rand(*shape, generator=gen) < 0.3
    terminated = done & (torch.rand(*shape, generator=gen) < 0.5)  # the rest truncated
    assert terminated.any() and (done & ~terminated).any()
    td = _step_value_batch(value, next_value, reward, done, terminated, shape)
    with torch.no_grad():
        make_gae(PPOConfig(gamma=0.97, gae_lambda=0.9), None)(td)
    want_adv, want_target = generalized_advantage_estimate(
        0.97,
        0.9,
        td["state_value"],
        td["next", "state_value"],
        td["next", "reward"],
        td["next", "done"],
        td["next", "terminated"],
        time_dim=-2,
    )
    torch.testing.assert_close(td["advantage"], want_adv, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(td["value_target"], want_target, rtol=1e-5, atol=1e-5)
    for e in range(3):  # and each env's row is the plain-Python recursion
        adv, _ = gae_reference(
            0.97,
            0.9,
            value[e].tolist(),
            next_value[e].tolist(),
            reward[e].tolist(),
            done[e].tolist(),
            terminated[e].tolist(),
        )
        torch.testing.assert_close(td["advantage"][e, :, 0], torch.tensor(adv))


def test_gae_with_a_critic_recomputes_stale_state_values():
    """Each epoch runs GAE again with the updated critic: values left in the batch by the
    previous epoch must not be reused (skip_existing=False)."""
    from trl_staterep.rl.advantage import make_gae

    critic = ValueOperator(_scale_net(2.0), in_keys=["observation"])
    obs = torch.tensor([[1.0], [2.0], [3.0]])
    td = TensorDict(
        {
            "observation": obs,
            "state_value": torch.full((3, 1), 100.0),  # stale
            "next": {
                "observation": obs + 1,
                "state_value": torch.full((3, 1), 100.0),
                "reward": torch.zeros(3, 1),
                "done": torch.tensor([[False], [False], [True]]),
                "terminated": torch.tensor([[False], [False], [True]]),
            },
        },
        [3],
    )
    with torch.no_grad():
        make_gae(PPOConfig(gamma=0.5, gae_lambda=1.0), critic)(td)
    torch.testing.assert_close(td["state_value"], 2 * obs)
    torch.testing.assert_close(td["next", "state_value"], 2 * (obs + 1))
    # delta = 0.5 * V(s') - V(s) = 0, -1, -6 (terminal: no bootstrap); with lambda 1 the
    # advantages are -6, -1 + 0.5 * -6 = -4, 0 + 0.5 * -4 = -2.
    torch.testing.assert_close(td["advantage"], torch.tensor([[-2.0], [-4.0], [-6.0]]))


def _scale_net(w: float) -> nn.Linear:
    net = nn.Linear(1, 1)
    with torch.no_grad():
        net.weight.fill_(w)
        net.bias.zero_()
    return net


# ----------------------------------------------------------------- StepValues (session 20)
class _RowCounter(nn.Module):
    """V(s) = s . (1, 2) + 0.5, counting the rows it is run on."""

    def __init__(self):
        super().__init__()
        self.rows = 0

    def forward(self, obs):
        self.rows += obs.shape[:-1].numel()
        return (obs * torch.tensor([1.0, 2.0])).sum(-1, keepdim=True) + 0.5


def _counting_critic():
    net = _RowCounter()
    return TensorDictModule(net, ["obs"], ["state_value"]), net


def _trajectory_batch(shape, done_at, gen_seed=0):
    """Root ``obs`` and ``("next", obs)`` of time-ordered trajectories: the next frame is the
    following root frame except after a done step (a reset) and at the batch's last step."""
    gen = torch.Generator().manual_seed(gen_seed)
    obs = torch.randn(*shape, 2, generator=gen)
    nxt = torch.cat([obs[..., 1:, :], torch.randn(*shape[:-1], 1, 2, generator=gen)], -2)
    done = torch.zeros(*shape, 1, dtype=torch.bool)
    for idx in done_at:
        done[idx] = True
        nxt[idx] = torch.randn(2, generator=gen)  # the episode's last frame, not the reset
    names = [None] * (len(shape) - 1) + ["time"]
    return TensorDict({"obs": obs, "next": {"obs": nxt, "done": done}}, shape, names=names)


def _values_by_critic(td):
    v = (td["obs"] * torch.tensor([1.0, 2.0])).sum(-1, keepdim=True) + 0.5
    nv = (td["next", "obs"] * torch.tensor([1.0, 2.0])).sum(-1, keepdim=True) + 0.5
    return v, nv


@pytest.mark.parametrize(
    ("shape", "done_at", "rows"),
    [
        ((6,), [(2,)], 6 + 2),  # an episode end and the batch's last step
        ((5,), [(1,), (4,)], 5 + 2),  # the last step done: counted once
        ((2,), [], 2 + 1),  # the shortest batch that can reuse frames
        ((1, 4), [(0, 1)], 4 + 2),  # [env, time] with one env
        ((2, 4), [(0, 1), (1, 2)], 8 + 2 + 2),  # each env's row shifted on its own
    ],
)
def test_step_values_run_the_critic_once_per_distinct_frame_with_its_values(shape, done_at, rows):
    from trl_staterep.rl.advantage import StepValues

    critic, net = _counting_critic()
    td = _trajectory_batch(shape, done_at)
    sv = StepValues(critic)
    assert sv.critic_rows == 0
    assert sv.plan(td) is True and sv.critic_rows == rows
    net.rows = 0
    out = sv(td)
    assert out is td and net.rows == rows  # the reuse really happened
    v, nv = _values_by_critic(td)
    torch.testing.assert_close(td["state_value"], v)
    torch.testing.assert_close(td["next", "state_value"], nv)


def test_step_values_fall_back_to_two_critic_passes_where_frames_cannot_be_reused():
    from trl_staterep.rl.advantage import StepValues

    critic, net = _counting_critic()
    td = _trajectory_batch((6,), [(2,)])

    def plans(batch):
        return StepValues(critic).plan(batch)

    assert plans(td)
    assert not plans(td.clone().rename(None))  # unnamed: no time dimension known
    assert not plans(td.clone().rename("env"))  # named, but not time
    two = torch.stack([td, td], -1)  # [time, env]: time not the last dimension
    assert not plans(two.refine_names("time", "env"))
    assert not plans(_trajectory_batch((1,), []))  # one step: nothing to shift
    assert not plans(td.exclude(("next", "done")))  # no done flag: the ends are unknown
    assert not plans(td.exclude("obs"))  # the critic's input missing at the root ...
    assert not plans(td.exclude(("next", "obs")))  # ... or under "next"
    for t in (0, 3):  # a next frame that is not the following root frame, the episode going on
        bad = td.clone()
        bad["next", "obs"][t] += 1.0
        assert not plans(bad), t
    reset = td.clone()
    reset["next", "obs"][2] += 1.0  # after the done step any frame may follow
    assert plans(reset)

    # Without a plan, or planned on a batch of another shape: the critic on both, 2 x rows.
    for planned, batch in ((False, td.clone()), (True, _trajectory_batch((2, 3), []))):
        sv = StepValues(critic)
        if planned:
            assert sv.plan(td)  # a plan for a [6] batch, then a [2, 3] one
        net.rows = 0
        sv(batch)
        assert net.rows == 2 * batch.numel()
        v, nv = _values_by_critic(batch)
        torch.testing.assert_close(batch["state_value"], v)
        torch.testing.assert_close(batch["next", "state_value"], nv)
    # A failed plan drops the previous one.
    sv = StepValues(critic)
    assert sv.plan(td) and not sv.plan(td.clone().rename(None))
    net.rows = 0
    sv(td.clone())
    assert net.rows == 12


# ------------------------------------------------------------ EpochMinibatches (session 20)
def _epochs(mb, data, epochs, cap):
    """Run ``epochs`` epochs, drawing from torch's RNG after each minibatch (as an update step
    does); at most ``cap`` minibatches an epoch, so a sampler that never runs out fails."""
    import itertools

    out = []
    for _ in range(epochs):
        batches = []
        for b in itertools.islice(mb.epoch(data), cap):
            batches.append((b["x"].clone(), b["sub", "y"].clone(), torch.rand(1)))
        out.append(batches)
    return out


def test_epoch_minibatches_known_order_sizes_and_the_next_permutation_drawn_at_the_last():
    """A frames_per_batch batch on the CPU: minibatches are consecutive slices of
    torch.randperm(n) (the last one shorter, none dropped), each row exactly once per epoch;
    the next epoch's permutation is drawn as the last minibatch is taken, before the update
    step that uses it; a [env, time] batch is flattened; the buffer is not used."""
    from trl_staterep.rl.loop import EpochMinibatches

    x = torch.arange(10).reshape(2, 5)
    data = TensorDict({"x": x, "sub": {"y": -x}}, [2, 5])
    mb = EpochMinibatches(10, 4, "cpu")
    torch.manual_seed(3)
    got = _epochs(mb, data, 2, 5)
    assert mb._buffer is None  # the fast path: no copy into a replay buffer

    torch.manual_seed(3)  # the expected RNG sequence
    p1 = torch.randperm(10)
    r = [torch.rand(1), torch.rand(1)]
    p2 = torch.randperm(10)  # drawn when the last minibatch is taken
    r += [torch.rand(1) for _ in range(3)]
    torch.randperm(10)
    r += [torch.rand(1)]
    want = [list(p1.split(4)), list(p2.split(4))]
    assert [[len(b[0]) for b in e] for e in got] == [[4, 4, 2], [4, 4, 2]]
    flat = [b for e in got for b in e]
    for (bx, by, br), idx, rr in zip(flat, [*want[0], *want[1]], r, strict=True):
        assert torch.equal(bx, idx) and torch.equal(by, -idx) and torch.equal(br, rr)
    for e in got:
        assert sorted(torch.cat([b[0] for b in e]).tolist()) == list(range(10))


@pytest.mark.parametrize("sizes", [(6, 6, 11, 11, 3), (8, 12)])
def test_epoch_minibatches_of_another_size_are_torchrls_replay_buffers(sizes):
    """A batch of another size than the capacity goes through a replay buffer of exactly its
    rows, kept while the size stays (so its sampler's state carries over, RNG draws and
    all), made again when it changes: the same minibatches as TorchRL's buffer."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

    from trl_staterep.rl.loop import EpochMinibatches

    def batch(n):
        return TensorDict({"x": torch.arange(n), "sub": {"y": -torch.arange(n)}}, [n])

    mb = EpochMinibatches(8, 4, "cpu")
    torch.manual_seed(5)
    got = [_epochs(mb, batch(n), 2, n + 1) for n in sizes]
    torch.manual_seed(5)
    want, ref, ref_rows = [], None, None
    for n in sizes:
        if n != ref_rows:
            ref = TensorDictReplayBuffer(
                storage=LazyTensorStorage(n), sampler=SamplerWithoutReplacement(), batch_size=4
            )
            ref_rows = n

        class Ref:
            def epoch(self, data, ref=ref):
                ref.extend(data)
                yield from ref

        want.append(_epochs(Ref(), batch(n), 2, n + 1))
    for n, g, w in zip(sizes, got, want, strict=True):
        for ge, we in zip(g, w, strict=True):
            assert sorted(torch.cat([b[0] for b in ge]).tolist()) == list(range(n)), n
            assert [len(b[0]) for b in ge] == [len(b[0]) for b in we]
            for gb, wb in zip(ge, we, strict=True):
                assert all(torch.equal(a, b) for a, b in zip(gb, wb, strict=True)), n


def test_epoch_minibatches_on_another_device_sit_in_a_storage_on_that_device():
    """device= is the storage's: a CPU batch of frames_per_batch rows for a non-CPU device
    goes through the buffer and comes back on that device ('meta' stands in for a GPU)."""
    from trl_staterep.rl.loop import EpochMinibatches

    mb = EpochMinibatches(6, 4, "meta")
    out = list(mb.epoch(TensorDict({"x": torch.arange(6)}, [6])))
    assert [b["x"].device.type for b in out] == ["meta", "meta"]
    assert [b.shape[0] for b in out] == [4, 2]
