"""EncoderTransform, LatentDistanceReward and Resize, following TorchRL's transform checklist.

The env is a tiny gymnasium env defined here (a dot moving towards a goal dot, 16x16 pixels,
with its goal image), so batched-env workers can import it and no renderer is needed.
"""

from __future__ import annotations

import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import (
    Compose,
    EnvCreator,
    GymWrapper,
    ParallelEnv,
    SerialEnv,
    StepCounter,
    ToTensorImage,
    TransformedEnv,
    check_env_specs,
)
from torchrl.envs.utils import RandomPolicy, step_mdp

from trl_staterep.transforms.encoder import EncoderTransform
from trl_staterep.transforms.image import Resize, to_float_chw
from trl_staterep.transforms.latent_reward import LatentDistanceReward

SIZE = 16


class TinyDotEnv(gym.Env):
    """A red dot moved by 2-D velocity actions towards a goal dot; pixels and goal pixels."""

    metadata = {"render_modes": []}

    def __init__(self, size: int = SIZE, max_steps: int = 6, goal_image: bool = True):
        self.size, self.max_steps, self.goal_image = size, max_steps, goal_image
        spaces = {
            "observation": gym.spaces.Box(0.0, 1.0, (4,), np.float32),
            "pixels": gym.spaces.Box(0, 255, (size, size, 3), np.uint8),
        }
        if goal_image:
            spaces["goal_pixels"] = gym.spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        grid = (np.arange(size) + 0.5) / size
        self._gx, self._gy = grid[None, :], grid[:, None]

    def _render(self, p: np.ndarray) -> np.ndarray:
        blob = np.exp(-((self._gx - p[0]) ** 2 + (self._gy - p[1]) ** 2) / 0.02)
        img = np.zeros((self.size, self.size, 3), np.uint8)
        img[..., 0] = np.round(255 * blob).astype(np.uint8)
        img[..., 2] = 40
        return img

    def _obs(self) -> dict:
        obs = {
            "observation": np.concatenate([self.pos, self.goal]).astype(np.float32),
            "pixels": self._render(self.pos),
        }
        if self.goal_image:
            obs["goal_pixels"] = self._render(self.goal)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(0.1, 0.9, 2)
        self.goal = self.np_random.uniform(0.1, 0.9, 2)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.asarray(action, dtype=np.float64), 0.0, 1.0)
        self.t += 1
        dist = float(np.linalg.norm(self.pos - self.goal))
        return self._obs(), -dist, dist < 0.05, self.t >= self.max_steps, {}


class TinyConv(nn.Module):
    """Conv encoder following the StateEncoder contract (latent_dim, input_spec)."""

    def __init__(self, size: int = SIZE, latent_dim: int = 4, batch_norm: bool = False):
        super().__init__()
        layers = [nn.Conv2d(3, 4, 3, stride=2)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(4))
        layers += [nn.ReLU(), nn.Flatten(), nn.Linear(4 * ((size - 3) // 2 + 1) ** 2, latent_dim)]
        self.net = nn.Sequential(*layers)
        self.latent_dim = latent_dim
        self.input_spec = {"kind": "image", "shape": [3, size, size], "value_range": [0.0, 1.0]}

    def forward(self, x):
        return self.net(x)


class ChannelMean(nn.Module):
    """Parameter-free known-answer encoder: the mean of each channel."""

    def forward(self, x):
        return x.mean(dim=(-2, -1))


class CallCounter(nn.Module):
    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner, self.calls = inner, 0

    def forward(self, x):
        self.calls += 1
        return self.inner(x)


def make_base_env(goal_image: bool = True, max_steps: int = 6):
    return GymWrapper(TinyDotEnv(goal_image=goal_image, max_steps=max_steps))


def make_encoded_env(encoder: nn.Module | None = None):
    """Factory for batched-env workers and collectors: the transforms live in each worker."""
    encoder = ChannelMean() if encoder is None else encoder
    return TransformedEnv(
        make_base_env(),
        Compose(EncoderTransform(encoder), LatentDistanceReward(encoder)),
    )


def manual(encoder: nn.Module, pixels: torch.Tensor) -> torch.Tensor:
    """Reference encoding: one image at a time, no batching tricks."""
    flat = pixels.reshape(-1, *pixels.shape[-3:])
    with torch.no_grad():
        out = torch.stack([encoder(to_float_chw(p)[None])[0] for p in flat])
    return out.reshape(*pixels.shape[:-3], -1)


def uint8_images(*batch: int, size: int = SIZE) -> torch.Tensor:
    return torch.randint(0, 256, (*batch, size, size, 3), dtype=torch.uint8)


# --------------------------------------------------------------------------- EncoderTransform
def test_uint8_hwc_and_float_chw_agree_for_any_batch_shape():
    enc = TinyConv()
    t = EncoderTransform(enc)
    pixels = uint8_images(2, 3)
    out = t(TensorDict(pixels=pixels, batch_size=[2, 3]))["latent"]
    assert out.shape == (2, 3, 4) and out.dtype == torch.float32
    torch.testing.assert_close(out, manual(enc, pixels))
    as_float = pixels.permute(0, 1, 4, 2, 3).float() / 255
    out_f = t(TensorDict(pixels=as_float, batch_size=[2, 3]))["latent"]
    torch.testing.assert_close(out_f, out)
    single = t(TensorDict(pixels=pixels[0, 0], batch_size=[]))["latent"]
    torch.testing.assert_close(single, out[0, 0])


def test_channel_mean_known_answer_and_one_encoder_call():
    counter = CallCounter(ChannelMean())
    t = EncoderTransform(counter)
    pixels = torch.zeros(4, 5, SIZE, SIZE, 3, dtype=torch.uint8)
    pixels[..., 0] = 255
    pixels[..., 2] = 51
    out = t(TensorDict(pixels=pixels, batch_size=[4, 5]))["latent"]
    assert t.encoder.calls == 1  # the frozen transform encodes with its own copy
    torch.testing.assert_close(out, torch.tensor([1.0, 0.0, 0.2]).expand(4, 5, 3))


@pytest.mark.parametrize(
    "pixels, match",
    [
        (torch.rand(2, SIZE, SIZE, 3), "HWC"),  # float HWC
        (torch.zeros(2, 3, SIZE, SIZE, dtype=torch.uint8), "CHW"),  # uint8 CHW
        (torch.rand(SIZE, SIZE), "shape"),  # too few dims
        (torch.rand(2, 3, SIZE, SIZE) * 2, r"\[0, 1\]"),  # out of range
        (torch.full((2, 3, SIZE, SIZE), float("nan")), "NaN"),
        (torch.zeros(2, SIZE, SIZE, 3, dtype=torch.int32), "dtype"),
        (uint8_images(2, size=8), r"\(3, 16, 16\)"),  # not the encoder's input_spec
    ],
)
def test_bad_images_raise_naming_the_key(pixels, match):
    t = EncoderTransform(TinyConv(), in_keys=["cam"], out_keys=["z"])
    with pytest.raises((ValueError, TypeError), match=match) as info:
        t(TensorDict(cam=pixels, batch_size=[]))
    assert "'cam'" in str(info.value)


class GreyDotEnv(TinyDotEnv):
    """TinyDotEnv with grey-scale pixels that have no channel dim: uint8 [H, W]."""

    def __init__(self):
        super().__init__(goal_image=False)
        self.observation_space["pixels"] = gym.spaces.Box(0, 255, (SIZE, SIZE), np.uint8)

    def _obs(self) -> dict:
        obs = super()._obs()
        obs["pixels"] = obs["pixels"][..., 0]
        return obs


def test_frames_without_a_channel_dim_are_named_so_not_chw():
    # Audit 21 D5: the check read the env's batch dim (2) of [2, H, W] as the channel dim
    # and said "it looks like CHW".
    from torchrl.envs import UnsqueezeTransform

    for env_fn, shape in (
        (lambda: GymWrapper(GreyDotEnv()), [SIZE, SIZE]),
        (lambda: SerialEnv(2, lambda: GymWrapper(GreyDotEnv())), [2, SIZE, SIZE]),
    ):
        with pytest.raises(ValueError, match="missing channel dimension") as info:
            TransformedEnv(env_fn(), EncoderTransform(ChannelMean()))
        message = str(info.value)
        assert f"shape {shape}" in message and "UnsqueezeTransform(-1" in message
        assert "CHW" not in message
        fixed = TransformedEnv(
            env_fn(),
            Compose(UnsqueezeTransform(-1, in_keys=["pixels"]), EncoderTransform(ChannelMean())),
        )
        assert fixed.observation_spec["latent"].shape == (*shape[:-2], 1)
        assert fixed.rollout(2)["latent"].shape == (2, *shape[:-2], 1)


def test_batched_frames_without_a_channel_dim_called_directly_are_named_so_not_chw():
    # Session 21's open item: called on a tensordict (a replay-buffer sample), [B, H, W]
    # grey frames read as CHW; the tensordict's batch_size says B is a batch dim.
    t = EncoderTransform(ChannelMean())
    grey = torch.zeros(4, SIZE, SIZE, dtype=torch.uint8)
    for td, key in (
        (TensorDict(pixels=grey, batch_size=[4]), "'pixels'"),
        (
            TensorDict(next=TensorDict(pixels=grey, batch_size=[4]), batch_size=[4]),
            "('next', 'pixels')",
        ),
    ):
        with pytest.raises(ValueError, match="missing channel dimension") as info:
            t(td)
        assert key in str(info.value) and "CHW" not in str(info.value)
    # a CHW uint8 batch is still called CHW, and a good batch still encodes
    with pytest.raises(ValueError, match="looks like CHW"):
        t(TensorDict(pixels=torch.zeros(4, 3, SIZE, SIZE, dtype=torch.uint8), batch_size=[4]))
    out = t(TensorDict(pixels=grey.unsqueeze(-1), batch_size=[4]))
    assert out["latent"].shape == (4, 1)


def test_bad_arguments_and_missing_key():
    t = EncoderTransform(TinyConv())
    with pytest.raises(KeyError, match="'pixels'"):
        t(TensorDict(other=uint8_images(2), batch_size=[2]))
    with pytest.raises(TypeError, match="nn.Module"):
        EncoderTransform(lambda x: x)
    with pytest.raises(ValueError, match="same length|equal length"):
        EncoderTransform(TinyConv(), in_keys=["a", "b"], out_keys=["z"])
    with pytest.raises(ValueError, match="input_kind"):
        EncoderTransform(TinyConv(), input_kind="audio")
    with pytest.raises(ValueError, match="lazy"):
        EncoderTransform(nn.LazyLinear(3), input_kind="vector")
    bad_out = EncoderTransform(nn.Flatten(0), input_kind="vector")
    with pytest.raises(ValueError, match="latent_dim"):
        bad_out(TensorDict(x=torch.zeros(2, 3), batch_size=[2]).rename_key_("x", "pixels"))


def test_vector_input_kind_in_env():
    enc = nn.Linear(4, 3)
    t = EncoderTransform(enc, in_keys=["observation"], out_keys=["z"], input_kind="vector")
    env = TransformedEnv(make_base_env(), t)
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    with torch.no_grad():
        torch.testing.assert_close(td["z"], enc(td["observation"]))
    with pytest.raises(TypeError, match="floating"):
        t(TensorDict(observation=torch.zeros(2, 4, dtype=torch.long), batch_size=[2]))


def test_single_env_specs_and_every_observation_encoded():
    enc = TinyConv()
    env = TransformedEnv(make_base_env(max_steps=3), EncoderTransform(enc))
    check_env_specs(env)
    spec = env.observation_spec["latent"]
    assert spec.shape == (4,) and spec.dtype == torch.float32
    assert "pixels" in env.observation_spec.keys()
    td = env.rollout(7, break_when_any_done=False)  # crosses two automatic resets
    torch.testing.assert_close(td["latent"], manual(enc, td["pixels"]))
    torch.testing.assert_close(td["next", "latent"], manual(enc, td["next", "pixels"]))
    first = env.reset()
    torch.testing.assert_close(first["latent"], manual(enc, first["pixels"]))


def test_keep_input_false_drops_pixels_from_specs_and_data():
    env = TransformedEnv(make_base_env(), EncoderTransform(TinyConv(), keep_input=False))
    check_env_specs(env)
    assert "pixels" not in env.observation_spec.keys()
    td = env.rollout(3, break_when_any_done=False)
    assert "pixels" not in td.keys() and "pixels" not in td["next"].keys()
    assert td["next", "latent"].shape == (3, 4)


def test_latent_dim_inferred_without_touching_batchnorm_stats():
    enc = nn.Sequential(
        nn.Conv2d(3, 2, 3), nn.BatchNorm2d(2), nn.Flatten(), nn.Linear(2 * 14 * 14, 5)
    )
    t = EncoderTransform(enc, trainable=True)
    assert t.latent_dim is None
    env = TransformedEnv(make_base_env(), t)
    assert env.observation_spec["latent"].shape == (5,) and t.latent_dim == 5
    assert enc.training
    assert int(enc[1].num_batches_tracked) == 0


def test_serial_env_outside():
    enc = TinyConv()
    env = TransformedEnv(SerialEnv(2, make_base_env), EncoderTransform(enc))
    check_env_specs(env)
    assert env.observation_spec["latent"].shape == (2, 4)
    td = env.rollout(3, break_when_any_done=False)
    torch.testing.assert_close(td["next", "latent"], manual(enc, td["next", "pixels"]))


def test_parallel_env_outside_with_both_transforms():
    enc = TinyConv()
    env = TransformedEnv(
        ParallelEnv(2, EnvCreator(make_base_env)),
        Compose(EncoderTransform(enc), LatentDistanceReward(enc)),
    )
    try:
        check_env_specs(env)
        td = env.rollout(3, break_when_any_done=False)
        torch.testing.assert_close(td["latent"], manual(enc, td["pixels"]))
        torch.testing.assert_close(td["goal_latent"], manual(enc, td["goal_pixels"]))
    finally:
        env.close()


def test_transforms_inside_serial_env():
    env = SerialEnv(2, make_encoded_env)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    torch.testing.assert_close(td["latent"], manual(ChannelMean(), td["pixels"]))


def test_transforms_inside_parallel_env():
    env = ParallelEnv(2, EnvCreator(make_encoded_env))
    try:
        check_env_specs(env)
        td = env.rollout(3, break_when_any_done=False)
        torch.testing.assert_close(
            td["next", "latent"], manual(ChannelMean(), td["next", "pixels"])
        )
    finally:
        env.close()


def test_in_compose_after_to_tensor_image_and_resize():
    enc = TinyConv(size=8)
    env = TransformedEnv(
        make_base_env(),
        Compose(
            ToTensorImage(in_keys=["pixels"], out_keys=["image"]),
            Resize(8, in_keys=["image"]),
            EncoderTransform(enc, in_keys=["image"]),
            StepCounter(),
        ),
    )
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    assert td["image"].shape == (3, 3, 8, 8) and td["image"].dtype == torch.float32
    with torch.no_grad():
        torch.testing.assert_close(td["next", "latent"], enc(td["next", "image"]))


def test_encoder_mismatching_env_spec_is_reported_on_attach():
    # Issue 12 item 16: when the transform is attached, not at the first rollout/spec read.
    with pytest.raises(ValueError, match=r"\(3, 32, 32\).*\(3, 16, 16\)"):
        TransformedEnv(make_base_env(), EncoderTransform(TinyConv(size=32)))
    env = make_base_env()
    with pytest.raises(KeyError, match="'image'.*observation spec"):
        env.append_transform(EncoderTransform(TinyConv(), in_keys=["image"]))
    with pytest.raises(ValueError, match=r"\(3, 32, 32\)"):
        TransformedEnv(make_base_env(), Compose(Resize(24), EncoderTransform(TinyConv(size=32))))


def test_called_without_env_and_as_model():
    enc = TinyConv()
    t = EncoderTransform(enc)
    head = TensorDictModule(nn.Linear(4, 1), in_keys=["latent"], out_keys=["value"])
    model = TensorDictSequential(t, head)
    td = TensorDict(
        pixels=uint8_images(5),
        next=TensorDict(pixels=uint8_images(5), batch_size=[5]),
        batch_size=[5],
    )
    out = model(td)
    assert out["value"].shape == (5, 1)
    torch.testing.assert_close(out["next", "latent"], manual(enc, td["next", "pixels"]))
    only_next = TensorDict(next=TensorDict(pixels=uint8_images(2), batch_size=[2]), batch_size=[2])
    assert t(only_next)["next", "latent"].shape == (2, 4)


def collect_rollout(n: int = 12):
    return make_base_env().rollout(n, break_when_any_done=False)


def test_replay_buffer_transform_encodes_samples():
    enc = TinyConv()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(50), transform=EncoderTransform(enc))
    data = collect_rollout()
    rb.extend(data)
    assert "latent" not in rb.storage[: len(rb)].keys()  # stored raw, encoded on sample only
    sample = rb.sample(6)
    assert sample["latent"].shape == (6, 4)
    torch.testing.assert_close(sample["latent"], manual(enc, sample["pixels"]))
    torch.testing.assert_close(sample["next", "latent"], manual(enc, sample["next", "pixels"]))


def test_frozen_gives_no_gradients():
    enc = TinyConv()
    t = EncoderTransform(enc)
    frozen = t.encoder
    assert not any(p.requires_grad for p in frozen.parameters()) and not frozen.training
    t.train()
    assert not frozen.training  # frozen encoders stay in eval mode
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(50), transform=t)
    rb.extend(collect_rollout())
    assert not rb.sample(4)["latent"].requires_grad


def test_trainable_gets_gradients_through_replay_buffer_despite_eval():
    enc = TinyConv(batch_norm=True)
    enc.train()
    t = EncoderTransform(enc, trainable=True)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(50), transform=t)
    assert not t.training  # the buffer called eval() on its transform ...
    assert enc.training  # ... which leaves the trainer's mode alone
    rb.extend(collect_rollout())
    sample = rb.sample(6)
    loss = sample["latent"].pow(2).mean() + sample["next", "latent"].pow(2).mean()
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    enc.eval()
    t.train()
    assert not enc.training


def test_partial_reset_in_batched_env_encodes_new_first_observation():
    enc = TinyConv()
    env = TransformedEnv(SerialEnv(2, make_base_env), EncoderTransform(enc))
    env.set_seed(0)
    td = step_mdp(env.rand_step(env.reset()))
    td["_reset"] = torch.tensor([[True], [False]])
    out = env.reset(td.clone())  # reset updates its input in place
    torch.testing.assert_close(out["latent"], manual(enc, out["pixels"]))
    assert torch.equal(out["pixels"][1], td["pixels"][1])
    assert not torch.equal(out["pixels"][0], td["pixels"][0])


def test_collector_with_policy_reading_latents():
    enc = TinyConv()
    env = TransformedEnv(make_base_env(max_steps=4), EncoderTransform(enc))
    policy = TensorDictModule(
        nn.Sequential(nn.Linear(4, 2), nn.Tanh()), in_keys=["latent"], out_keys=["action"]
    )
    collector = Collector(
        env, policy, frames_per_batch=10, total_frames=20, auto_register_policy_transforms=False
    )
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    for data in batches:
        assert not data["latent"].requires_grad
        torch.testing.assert_close(data["latent"], manual(enc, data["pixels"]))
        assert data["next", "done"].any()  # episodes of 4 steps: resets happened in the batch


def test_multi_sync_collector_two_workers():
    enc = TinyConv()  # its weights travel to the spawned workers with the factory
    factory = functools.partial(make_encoded_env, enc)
    policy = RandomPolicy(make_base_env().action_spec)
    threads = torch.get_num_threads()
    collector = MultiSyncCollector([factory, factory], policy, frames_per_batch=16, total_frames=32)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)  # shutdown() resets the thread count of this process
    assert sum(b.numel() for b in batches) == 32
    for data in batches:
        torch.testing.assert_close(data["latent"], manual(enc, data["pixels"]))
        torch.testing.assert_close(data["goal_latent"], manual(enc, data["goal_pixels"]))


class DeviceSpy(TinyConv):
    """Records the device its input arrives on and answers with CPU zeros."""

    def __init__(self):
        super().__init__()
        self.seen: list[torch.device] = []

    def forward(self, x):
        self.seen.append(x.device)
        return torch.zeros(x.shape[0], self.latent_dim)


def test_explicit_device_moves_encoder():
    # The meta device makes the moves observable on a CPU-only machine.
    assert {p.device.type for p in EncoderTransform(TinyConv()).encoder.parameters()} == {"cpu"}
    t = EncoderTransform(TinyConv(), device="meta")
    assert {p.device.type for p in t.encoder.parameters()} == {"meta"}
    later = EncoderTransform(TinyConv()).to("meta")
    assert {p.device.type for p in later.encoder.parameters()} == {"meta"}
    # Inputs go to the encoder's device, latents come back to the input's.
    spy = EncoderTransform(DeviceSpy(), device="meta")
    out = spy(TensorDict(pixels=uint8_images(3), batch_size=[3]))["latent"]
    assert spy.encoder.seen[-1].type == "meta" and out.device.type == "cpu"
    # A float64 encoder still gives float32 latents.
    out = EncoderTransform(TinyConv().double(), device="cpu")(
        TensorDict(pixels=uint8_images(3), batch_size=[3])
    )["latent"]
    assert out.dtype == torch.float32 and out.device.type == "cpu"


# --------------------------------------------------------------------------- LatentDistanceReward
def vector_transition(obs, nxt, goal, reward=0.0):
    return TensorDict(
        obs=torch.tensor([obs]),
        goal=torch.tensor([goal]),
        next=TensorDict(obs=torch.tensor([nxt]), reward=torch.tensor([[reward]]), batch_size=[1]),
        batch_size=[1],
    )


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        ({}, 0.5 + (5.0 - 3.0)),  # potential: d_t - d_{t+1}, added to the env reward
        ({"scale": 2.0}, 0.5 + 2 * (5.0 - 3.0)),
        ({"mode": "distance"}, 0.5 - 3.0),
        ({"replace_reward": True}, 5.0 - 3.0),
        ({"distance": "l1"}, 0.5 + (7.0 - 3.0)),
        ({"distance": "cosine", "mode": "distance"}, 0.5 - (1 - 0.6)),
    ],
)
def test_reward_known_answers(kwargs, expected):
    t = LatentDistanceReward(
        nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", **kwargs
    )
    # |(3,4)-0| = 5, |(3,0)-0| = 3; l1: 7 and 3; cosine((3,0), (1,1.333)) = 0.6
    goal = [1.0, 4.0 / 3.0] if kwargs.get("distance") == "cosine" else [0.0, 0.0]
    td = t(vector_transition([3.0, 4.0], [3.0, 0.0], goal, reward=0.5))
    assert td["next", "reward"].item() == pytest.approx(expected, abs=1e-5)
    assert td["next", "latent_reward"].item() == pytest.approx(
        expected - (0 if kwargs.get("replace_reward") else 0.5), abs=1e-5
    )


def test_reward_bad_arguments():
    with pytest.raises(ValueError, match="mode"):
        LatentDistanceReward(ChannelMean(), mode="sparse")
    with pytest.raises(ValueError, match="distance"):
        LatentDistanceReward(ChannelMean(), distance="l3")
    with pytest.raises(ValueError, match="scale"):
        LatentDistanceReward(ChannelMean(), scale=float("nan"))
    for inf in (float("inf"), -float("inf")):  # probe14: "finite" was only checked for NaN
        with pytest.raises(ValueError, match="scale must be a finite number"):
            LatentDistanceReward(ChannelMean(), scale=inf)
    with pytest.raises(ValueError, match="distinct"):
        LatentDistanceReward(ChannelMean(), goal_key="pixels")


def test_reward_with_env_goal_image_matches_definition():
    enc = TinyConv()
    env = TransformedEnv(make_base_env(max_steps=3), LatentDistanceReward(enc, scale=3.0))
    check_env_specs(env)
    for key in ("goal_latent", "latent_distance", "latent_reward"):
        assert key in env.observation_spec.keys()
    assert {"goal_latent", "latent_distance"} <= set(env.state_spec.keys())
    base = make_base_env(max_steps=3)
    env.set_seed(3)
    base.set_seed(3)
    policy = RandomPolicy(env.action_spec)
    torch.manual_seed(1)
    td = env.rollout(7, policy, break_when_any_done=False)
    torch.manual_seed(1)
    raw = base.rollout(7, policy, break_when_any_done=False)
    z_goal = manual(enc, td["goal_pixels"])
    torch.testing.assert_close(td["goal_latent"], z_goal)
    d_t = (manual(enc, td["pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    d_next = (manual(enc, td["next", "pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td["latent_distance"], d_t)
    torch.testing.assert_close(td["next", "latent_reward"], 3.0 * (d_t - d_next))
    torch.testing.assert_close(td["next", "reward"], raw["next", "reward"] + 3.0 * (d_t - d_next))


def test_a_goal_given_to_reset_yields_to_the_envs_own_goal():
    # Session 17 audit: the documented rule. The latent is a carried state entry, so a
    # batched env hands the last episode's latent to every reset; the env's new goal wins.
    enc = TinyConv()
    env = TransformedEnv(make_base_env(), LatentDistanceReward(enc))
    stale = torch.full((4,), 7.0)
    for given in (TensorDict(goal_latent=stale), TensorDict(goal_pixels=uint8_images())):
        td = env.reset(given)
        torch.testing.assert_close(td["goal_latent"], manual(enc, td["goal_pixels"]))
    # without an env goal, a given latent is the goal (resets that give latents say so)
    own = TransformedEnv(
        make_base_env(goal_image=False), LatentDistanceReward(enc, reset_goal="latent")
    )
    torch.testing.assert_close(own.reset(TensorDict(goal_latent=stale))["goal_latent"], stale)


def test_goal_given_at_reset():
    enc = TinyConv()
    env = TransformedEnv(
        make_base_env(goal_image=False), LatentDistanceReward(enc, mode="distance")
    )
    assert "goal_pixels" in env.state_spec.keys()
    goal = uint8_images()
    reset_td = env.reset(TensorDict(goal_pixels=goal))
    torch.testing.assert_close(reset_td["goal_latent"], manual(enc, goal))
    check_env_specs(env, tensordict=reset_td)
    td = env.rollout(3, tensordict=reset_td, auto_reset=False)
    d_next = (manual(enc, td["next", "pixels"]) - manual(enc, goal)).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td["next", "latent_reward"], -d_next)
    # a goal given at reset stays the goal of later resets (issue 12); none ever given: error
    fresh = TransformedEnv(make_base_env(goal_image=False), LatentDistanceReward(enc))
    with pytest.raises(KeyError, match="goal_pixels"):
        fresh.reset()


def test_per_env_goals_and_partial_reset():
    enc = TinyConv()
    env = TransformedEnv(SerialEnv(2, make_base_env), LatentDistanceReward(enc))
    check_env_specs(env)
    env.set_seed(0)
    td = env.reset()
    assert not torch.allclose(td["goal_latent"][0], td["goal_latent"][1])
    td = step_mdp(env.rand_step(td))
    td["_reset"] = torch.tensor([[False], [True]])
    out = env.reset(td.clone())  # reset updates its input in place
    torch.testing.assert_close(out["goal_latent"][0], td["goal_latent"][0])
    torch.testing.assert_close(out["latent_distance"][0], td["latent_distance"][0])
    torch.testing.assert_close(out["goal_latent"][1], manual(enc, out["goal_pixels"][1]))
    assert not torch.allclose(out["goal_latent"][1], td["goal_latent"][1])


def test_reward_in_collector_across_automatic_resets():
    enc = TinyConv()
    env = TransformedEnv(
        make_base_env(max_steps=3), Compose(EncoderTransform(enc), LatentDistanceReward(enc))
    )
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=9, total_frames=9)
    try:
        (data,) = list(collector)
    finally:
        collector.shutdown()
    assert data["next", "done"].sum() >= 2
    z_goal = manual(enc, data["goal_pixels"])
    torch.testing.assert_close(data["goal_latent"], z_goal)
    d_t = (data["latent"] - z_goal).norm(dim=-1, keepdim=True)
    d_next = (data["next", "latent"] - z_goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(data["next", "latent_reward"], d_t - d_next)


def test_reward_relabels_replay_buffer_samples():
    enc = TinyConv()
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(50), transform=LatentDistanceReward(enc, replace_reward=True)
    )
    rb.extend(collect_rollout())
    sample = rb.sample(5)
    z_goal = manual(enc, sample["goal_pixels"])
    d_t = (manual(enc, sample["pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    d_next = (manual(enc, sample["next", "pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(sample["next", "reward"], d_t - d_next)


def test_reward_encoder_mode_and_flags_untouched():
    enc = TinyConv(batch_norm=True)
    enc.train()
    t = LatentDistanceReward(enc)
    td = TensorDict(
        pixels=uint8_images(3),
        goal_pixels=uint8_images(3),
        next=TensorDict(pixels=uint8_images(3), reward=torch.zeros(3, 1), batch_size=[3]),
        batch_size=[3],
    )
    t(td)
    assert enc.training and all(p.requires_grad for p in enc.parameters())
    assert int(enc.net[1].num_batches_tracked) == 0


def test_reward_in_env_leaves_each_encoder_submodule_mode_as_it_was():
    # Audit 21 D8: (a) TransformedEnv calls transform.eval(), which reached the caller's
    # (shared) encoder; (b) encode() restored with encoder.train(), which unfroze a batch
    # norm that a trainer had put in eval mode inside the training encoder.
    enc = TinyConv(batch_norm=True).train()
    env = TransformedEnv(make_base_env(), LatentDistanceReward(enc))
    assert all(m.training for m in enc.modules())
    enc.net[1].eval()  # frozen batch norm (freeze_batchnorm)
    env.rollout(2, break_when_any_done=False)
    assert [m.training for m in enc.modules()] == [True, True, True, False, True, True, True]
    assert int(enc.net[1].num_batches_tracked) == 0
    env.train()
    assert not enc.net[1].training


# --------------------------------------------------------------------------- Resize
def test_resize_keeps_layout_dtype_and_constant_images():
    t = Resize(8)
    img = torch.full((2, 3, SIZE, SIZE, 3), 77, dtype=torch.uint8)
    out = t(TensorDict(pixels=img, batch_size=[2, 3]))["pixels"]
    assert out.shape == (2, 3, 8, 8, 3) and out.dtype == torch.uint8 and (out == 77).all()
    f = torch.full((4, 3, SIZE, SIZE), 0.25)
    out_f = Resize(4, 6, in_keys=["x"])(TensorDict(x=f, batch_size=[4]))["x"]
    assert out_f.shape == (4, 3, 6, 4)
    torch.testing.assert_close(out_f, torch.full_like(out_f, 0.25))


def test_resize_in_env_specs():
    env = TransformedEnv(make_base_env(), Resize(8, in_keys=["pixels", "goal_pixels"]))
    check_env_specs(env)
    assert env.observation_spec["pixels"].shape == (8, 8, 3)
    assert env.rollout(2, break_when_any_done=False)["next", "goal_pixels"].shape == (2, 8, 8, 3)


def test_resize_takes_stacked_frames_of_any_channel_count():
    # Audit 20: Resize refused more than 4 channels (image_event_shape's single-frame
    # counts), so CatFrames-stacked RGB frames (6 channels) could not be resized, which
    # TorchRL's Resize does. The layout checks still refuse CHW uint8 and HWC float.
    from torchrl.envs import CatFrames

    hwc = Compose(CatFrames(2, dim=-1), Resize(8))
    chw = Compose(ToTensorImage(), CatFrames(2, dim=-3), Resize(8))
    for stack, shape in ((hwc, (8, 8, 6)), (chw, (6, 8, 8))):
        env = TransformedEnv(make_base_env(), stack)
        check_env_specs(env)
        assert env.observation_spec["pixels"].shape == shape
        assert env.rollout(2, break_when_any_done=False)["next", "pixels"].shape == (2, *shape)
    frames = torch.full((2, 3, SIZE, SIZE, 6), 77, dtype=torch.uint8)
    out = Resize(8)(TensorDict(pixels=frames, batch_size=[2, 3]))["pixels"]
    assert out.shape == (2, 3, 8, 8, 6) and out.dtype == torch.uint8 and (out == 77).all()
    floats = torch.full((2, 12, SIZE, SIZE), 0.25)  # four RGB frames, CHW
    out_f = Resize(4, 6)(TensorDict(pixels=floats, batch_size=[2]))["pixels"]
    assert out_f.shape == (2, 12, 6, 4)
    torch.testing.assert_close(out_f, torch.full_like(out_f, 0.25))
    with pytest.raises(ValueError, match=r"'pixels'.*stacked frames.*looks like CHW"):
        Resize(8)(TensorDict(pixels=frames.movedim(-1, -3), batch_size=[2, 3]))
    with pytest.raises(ValueError, match=r"'pixels'.*stacked frames.*looks like HWC"):
        Resize(8)(TensorDict(pixels=floats.movedim(-3, -1), batch_size=[2]))


def test_resize_bad_arguments():
    with pytest.raises(ValueError, match="interpolation"):
        Resize(8, interpolation="lanczos")
    with pytest.raises(ValueError, match="w must be"):
        Resize(0)
    with pytest.raises(ValueError, match="'pixels'"):
        Resize(8)(TensorDict(pixels=torch.zeros(SIZE, SIZE), batch_size=[]))


# --------------------------------------------------------------------------- project modules/envs
def test_state_encoder_and_from_checkpoint(tmp_path):
    from trl_staterep.modules.builder import build_encoder
    from trl_staterep.modules.checkpoint import save_encoder

    enc = build_encoder({"family": "conv", "latent_dim": 6, "image_size": SIZE, "stochastic": True})
    path = save_encoder(tmp_path / "enc.pt", enc, step=3)
    t = EncoderTransform.from_checkpoint(
        path, in_keys=["pixels", "goal_pixels"], out_keys=["z", "zg"]
    )
    assert t.latent_dim == 6 and not t.trainable
    env = TransformedEnv(make_base_env(), t)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    torch.testing.assert_close(td["z"], manual(enc.eval(), td["pixels"]))  # the mean
    torch.testing.assert_close(td["zg"], manual(enc, td["goal_pixels"]))
    with pytest.raises(ValueError, match="latent_dim"):
        EncoderTransform.from_checkpoint(path, expected_config={"latent_dim": 5})
    mlp = build_encoder({"family": "mlp", "latent_dim": 3, "input_dim": 4})
    vec = EncoderTransform(mlp, in_keys=["observation"], out_keys=["zs"])  # kind from input_spec
    assert vec.input_kind == "vector"
    env = TransformedEnv(make_base_env(), vec)
    check_env_specs(env)
    with torch.no_grad():
        obs = env.rollout(2, break_when_any_done=False)["observation"]
        torch.testing.assert_close(vec(TensorDict(observation=obs, batch_size=[2]))["zs"], mlp(obs))
    big = save_encoder(
        tmp_path / "big.pt", build_encoder({"family": "conv", "latent_dim": 6, "image_size": 32})
    )
    with pytest.raises(ValueError, match=r"\(3, 32, 32\)"):
        _ = TransformedEnv(make_base_env(), EncoderTransform.from_checkpoint(big)).observation_spec


def test_frozen_conv_encoder_runs_channels_last_with_the_same_latents():
    import copy
    import pickle

    from trl_staterep.modules.builder import build_encoder

    def conv_weights(module):
        return [p for p in module.parameters() if p.ndim == 4]

    enc = build_encoder({"family": "conv", "latent_dim": 6, "image_size": SIZE, "width": 4})
    reference = copy.deepcopy(enc).eval()
    assert enc.inference_memory_format == torch.channels_last
    t = EncoderTransform(enc)
    assert all(p.is_contiguous(memory_format=torch.channels_last) for p in conv_weights(t.encoder))
    assert not all(p.is_contiguous() for p in conv_weights(t.encoder))
    assert all(p.is_contiguous() for p in conv_weights(enc))  # the caller's module: untouched
    images = uint8_images(5)
    torch.testing.assert_close(t.encode(images), manual(reference, images))
    # The layout survives pickling (collector workers get the transform this way) and is
    # invisible in the state_dict: a contiguous encoder loads it unchanged.
    clone = pickle.loads(pickle.dumps(t))
    assert all(
        p.is_contiguous(memory_format=torch.channels_last) for p in conv_weights(clone.encoder)
    )
    fresh = copy.deepcopy(reference)
    fresh.load_state_dict(t.encoder.state_dict())
    assert all(p.is_contiguous() for p in conv_weights(fresh))
    torch.testing.assert_close(manual(fresh, images), manual(reference, images))
    # Trainable encoders keep their trainer's layout; ResNet-18 is faster contiguous.
    trainable = build_encoder({"family": "conv", "latent_dim": 6, "image_size": SIZE, "width": 4})
    EncoderTransform(trainable, trainable=True)
    assert all(p.is_contiguous() for p in conv_weights(trainable))
    with pytest.raises(ValueError, match="frozen"):
        EncoderTransform(trainable, trainable=True, memory_format=torch.channels_last)
    resnet = build_encoder({"family": "resnet18", "latent_dim": 6, "image_size": 32})
    assert all(p.is_contiguous() for p in conv_weights(EncoderTransform(resnet).encoder))
    plain = TinyConv()
    by_hand = EncoderTransform(plain, memory_format=torch.channels_last).encoder  # any module
    assert all(p.is_contiguous(memory_format=torch.channels_last) for p in conv_weights(by_hand))


def test_point_mass_push_goal_image_reward():
    from trl_staterep.envs import make_env
    from trl_staterep.modules.builder import build_encoder

    enc = build_encoder({"family": "conv", "latent_dim": 8, "image_size": 32, "stochastic": False})
    env = TransformedEnv(
        make_env("PointMassPush", image_size=32),
        Compose(EncoderTransform(enc), LatentDistanceReward(enc)),
    )
    push = env.base_env._env.unwrapped
    env.base_env.set_seed(0)
    env.base_env.reset()  # the goal image is known once the episode's goal is drawn
    goal = torch.from_numpy(push.render_goal())
    env.set_seed(0)
    td = env.reset(TensorDict(goal_pixels=goal))
    assert torch.equal(torch.from_numpy(push.render_goal()), goal)  # same episode, same goal
    torch.testing.assert_close(td["goal_latent"], manual(enc, goal))
    check_env_specs(env, tensordict=td.clone())
    out = env.rollout(5, tensordict=td, auto_reset=False)
    z_goal = manual(enc, goal)
    d_t = (out["latent"] - z_goal).norm(dim=-1, keepdim=True)
    d_next = (out["next", "latent"] - z_goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(out["next", "latent_reward"], d_t - d_next)


def test_reward_on_latents_encoded_once_upstream():
    enc = TinyConv()
    encode = EncoderTransform(
        enc, in_keys=["pixels", "goal_pixels"], out_keys=["latent", "goal_z"], keep_input=False
    )
    reward = LatentDistanceReward(
        nn.Identity(), in_key="latent", goal_key="goal_z", input_kind="vector"
    )
    env = TransformedEnv(make_base_env(), Compose(encode, reward))
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    assert "pixels" not in td.keys()
    d_t = (td["latent"] - td["goal_z"]).norm(dim=-1, keepdim=True)
    d_next = (td["next", "latent"] - td["goal_z"]).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td["next", "latent_reward"], d_t - d_next)


# ----------------------------------------------------------------------------- ownership, workers
def make_trainable_encoded_env(encoder: nn.Module):
    return TransformedEnv(make_base_env(), EncoderTransform(encoder, trainable=True))


def test_frozen_transform_leaves_the_callers_encoder_trainable():
    # Issue 12 item 13: freezing used to flip requires_grad, eval mode and the layout in place.
    enc = build_conv_encoder()
    enc.train()
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    t = EncoderTransform(enc)
    assert all(p.requires_grad for p in enc.parameters()) and enc.training
    assert all(p.is_contiguous() for p in enc.parameters())
    assert t.encoder is not enc and not any(p.requires_grad for p in t.encoder.parameters())
    opt = torch.optim.Adam(enc.parameters(), 1e-2)
    loc, scale = enc.encode(torch.rand(4, 3, SIZE, SIZE))
    (loc.square().sum() + scale.sum()).backward()
    opt.step()
    assert all(not torch.equal(before[k], v) for k, v in enc.state_dict().items())
    # A trainable transform on the same module still trains it.
    trainable = EncoderTransform(enc, trainable=True)
    assert trainable.encoder is enc
    trainable.encode(uint8_images(3)).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


def build_conv_encoder():
    from trl_staterep.modules.builder import build_encoder

    return build_encoder({"family": "conv", "latent_dim": 4, "image_size": SIZE, "width": 4})


def test_trainable_transform_in_a_worker_process_is_refused():
    # Issue 12 item 15: in a worker the encoder is a copy the trainer's updates never reach.
    # Session 17 audit: only TorchRL's env/collector workers are refused; a child process that
    # runs its own trainer (a sweep job, a Pool task) may hold a trainable transform.
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        message = pool.apply(_attach_trainable_in_torchrl_worker)
        assert "worker process" in message and "replay buffer" in message
        assert pool.apply(_attach_trainable_in_worker) == "no error"
    # In the trainer's process, on top of a ParallelEnv, it is allowed (and stays in sync).
    enc = TinyConv()
    env = TransformedEnv(ParallelEnv(2, make_base_env), EncoderTransform(enc, trainable=True))
    try:
        td = env.reset()
        torch.testing.assert_close(td["latent"], manual(enc, td["pixels"]))
    finally:
        env.close()


def _attach_trainable_in_worker() -> str:
    try:
        make_trainable_encoded_env(TinyConv())
    except RuntimeError as err:
        return str(err)
    return "no error"


def _attach_trainable_in_torchrl_worker() -> str:
    # The env is built inside a function that has the name and module of TorchRL's
    # ParallelEnv worker loop, as in a real worker (tested for real in the slow test below).
    scope = {"__name__": "torchrl.envs.batched_envs", "attach": _attach_trainable_in_worker}
    exec("def _run_worker_pipe_shared_mem():\n    return attach()", scope)
    return scope["_run_worker_pipe_shared_mem"]()


@pytest.mark.slow
def test_trainable_transform_inside_a_real_parallel_env_worker_is_refused(capfd):
    env = ParallelEnv(2, functools.partial(make_trainable_encoded_env, TinyConv()))
    with pytest.raises(Exception):  # noqa: B017 - the worker's error reaches us as a closed pipe
        env.reset()
    assert "EncoderTransform(trainable=True) is attached to an env in a worker" in (
        capfd.readouterr().err
    )


def test_ppo_env_factory_encodes_with_a_frozen_snapshot():
    # Issue 12 item 15: the same weights in this process and in collector workers, and the
    # caller's module is left trainable.
    import copy

    from trl_staterep.rl.envs import PPOEnvFactory

    enc = build_conv_encoder()
    reference = copy.deepcopy(enc).eval()
    factory = PPOEnvFactory("PointMassPush", image_size=SIZE, encoder=enc)

    def check(env):
        td = env.reset()
        torch.testing.assert_close(td["latent"], reference(td["pixels"]).detach())

    check(factory())
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(1.0)  # a trainer's update after the factory was built
    assert all(p.requires_grad for p in enc.parameters()) and enc.training
    check(factory())
    check(pickle.loads(pickle.dumps(factory))())  # what a worker process gets


def test_stacked_frames_reach_an_encoder_built_for_their_channels():
    # probe14: build_encoder(channels=6) made an encoder that refused every input ("C in
    # (1, 2, 3, 4)"), so CatFrames' stacked RGB frames could not be encoded or trained on.
    from torchrl.envs import CatFrames

    from trl_staterep.modules import build_decoder, build_encoder
    from trl_staterep.objectives import VAELoss

    cfg = {"family": "conv", "latent_dim": 4, "image_size": SIZE, "channels": 6}
    enc = build_encoder(cfg)
    for stack in (CatFrames(2, dim=-1), Compose(ToTensorImage(), CatFrames(2, dim=-3))):
        env = TransformedEnv(make_base_env(), Compose(stack, EncoderTransform(enc)))
        check_env_specs(env)
        td = env.rollout(3, break_when_any_done=False)
        with torch.no_grad():
            torch.testing.assert_close(td["next", "latent"], enc(td["next", "pixels"]))
    frames = td["next", "pixels"]  # float CHW [3, 6, 16, 16]
    hwc = (frames * 255).round().to(torch.uint8).movedim(-3, -1)
    out = VAELoss(enc, build_decoder(cfg))(TensorDict(pixels=hwc, batch_size=[3]))
    assert torch.isfinite(out["loss_reconstruction"])
    # the layout hints still name the mistake, with the encoder's own channel count
    with pytest.raises(ValueError, match=r"C = 6.*looks like CHW"):
        enc(hwc.movedim(-1, -3).contiguous())
    with pytest.raises(ValueError, match=r"C = 6.*looks like HWC"):
        enc(frames.movedim(-3, -1))


def _big_frame_transitions(n: int = 6, size: int = 2 * SIZE) -> TensorDict:
    g = torch.Generator().manual_seed(0)

    def frames():
        return torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g)

    return TensorDict(
        pixels=frames(), next=TensorDict(pixels=frames(), batch_size=[n]), batch_size=[n]
    )


def test_resize_then_encoder_on_replay_buffer_samples():
    # Audit 19a: Resize left ("next", "pixels") at the stored size, which the encoder
    # (encoding both) then refused.
    enc = TinyConv()
    data = _big_frame_transitions()
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(10),
        batch_size=3,
        transform=Compose(Resize(SIZE), EncoderTransform(enc)),
    )
    rb.extend(data)
    sample = rb.sample()
    for key in ("pixels", ("next", "pixels")):
        assert sample[key].shape == (3, SIZE, SIZE, 3)
    torch.testing.assert_close(sample["latent"], manual(enc, sample["pixels"]))
    torch.testing.assert_close(sample["next", "latent"], manual(enc, sample["next", "pixels"]))


def test_write_time_replay_buffer_transforms_handle_the_next_entries():
    # Audit 19a: rb.append_transform(t, invert=True) runs t._call at extend, which encoded
    # the root only and kept ("next", "pixels") raw, without a word.
    enc = TinyConv()
    data = _big_frame_transitions(size=SIZE)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    rb.append_transform(EncoderTransform(enc, keep_input=False), invert=True)
    rb.extend(data)
    stored = rb.storage[: len(rb)]
    assert {"latent", ("next", "latent")} <= set(stored.keys(True, True))
    assert "pixels" not in stored.keys() and "pixels" not in stored["next"].keys()
    torch.testing.assert_close(stored["latent"], manual(enc, data["pixels"]))
    torch.testing.assert_close(stored["next", "latent"], manual(enc, data["next", "pixels"]))
    assert "pixels" in data["next"].keys()  # the caller's data is left as it was
    # a Compose resizing then encoding at write time: both steps see "next"
    big = _big_frame_transitions()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    rb.append_transform(Compose(Resize(SIZE), EncoderTransform(enc)), invert=True)
    rb.extend(big)
    stored = rb.storage[: len(rb)]
    assert stored["next", "pixels"].shape == (6, SIZE, SIZE, 3)
    torch.testing.assert_close(stored["next", "latent"], manual(enc, stored["next", "pixels"]))
