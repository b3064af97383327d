"""Known answers for trl_staterep.transforms that the mutation run (tools/mutation.py) asked for.

Each test pins a message, an option's wiring or a fallback that a one-line change in the
library would alter; results/mutation.md names the mutants each one kills.
"""

from __future__ import annotations

import ast
import re

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from trl_staterep.transforms.encoder import EncoderTransform
from trl_staterep.transforms.latent_reward import LatentDistanceReward


def _nested_td() -> TensorDict:
    return TensorDict({"obs": {"a": torch.zeros(1, 3)}}, [1])


def test_encoder_transform_missing_key_messages_list_the_nested_leaves():
    t = EncoderTransform(nn.Identity(), in_keys=["pixels"], input_kind="vector")
    # forward (replay-buffer samples): neither at the root nor under "next".
    with pytest.raises(KeyError) as err:
        t(_nested_td())
    assert err.value.args[0] == (
        "EncoderTransform: key(s) 'pixels' not found in the tensordict, at the root or under 'next' "
        "(keys: [\"('obs', 'a')\"])"
    )
    # _call is what env.step / env.reset run on the new observation: strict, one key.
    with pytest.raises(KeyError) as err:
        t._call(_nested_td())
    assert err.value.args[0] == (
        "EncoderTransform: key 'pixels' not found in the tensordict (keys: [\"('obs', 'a')\"])"
    )


def test_latent_reward_missing_observation_message_lists_the_keys():
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    td = TensorDict(
        goal=torch.zeros(1, 2),
        obs=torch.zeros(1, 2),
        next=TensorDict(other=torch.zeros(1, 2), batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(KeyError) as err:
        t(td)
    assert err.value.args[0] == (
        "LatentDistanceReward: observation 'obs' not found in the tensordict (keys: ['other'])"
    )


def test_latent_reward_latent_dim_and_a_numpy_goal_latent_are_used():
    t = LatentDistanceReward(
        nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", latent_dim=2
    )
    assert t.latent_dim == 2
    with pytest.raises(
        ValueError,
        match=r"goal_latent must be a float tensor \[\*batch, latent_dim\] "
        r"with latent_dim=2, got torch\.float32 of shape \[3\]",
    ):
        LatentDistanceReward(
            nn.Identity(),
            in_key="obs",
            goal_key="goal",
            input_kind="vector",
            latent_dim=2,
            goal_latent=torch.zeros(3),
        )
    fixed = LatentDistanceReward(
        nn.Identity(),
        in_key="obs",
        goal_key="goal",
        input_kind="vector",
        mode="distance",
        goal_latent=np.array([0.0, 1.0]),
    )
    td = TensorDict(
        obs=torch.tensor([[3.0, 1.0]]),
        next=TensorDict(obs=torch.tensor([[0.0, 5.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    out = fixed(td)  # no goal in the tensordict: the fixed numpy goal latent (0, 1) is used
    assert out["next", "latent_reward"].item() == pytest.approx(-4.0)


def test_a_goal_given_at_reset_is_remembered_by_a_step_without_a_goal_latent():
    t = LatentDistanceReward(
        nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", mode="distance"
    )
    reset = t._reset(
        TensorDict(goal=torch.tensor([[1.0, 1.0]]), batch_size=[1]),
        TensorDict(obs=torch.tensor([[1.0, 4.0]]), batch_size=[1]),
    )
    torch.testing.assert_close(reset["latent_distance"], torch.tensor([[3.0]]))
    # A step whose tensordict lost the goal latent (e.g. a hand-made one) falls back to it.
    nxt = t._step(
        TensorDict(obs=torch.tensor([[1.0, 4.0]]), batch_size=[1]),
        TensorDict(obs=torch.tensor([[5.0, 4.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
    )
    torch.testing.assert_close(nxt["latent_reward"], torch.tensor([[-5.0]]))
    fresh = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    with pytest.raises(KeyError, match="no goal found"):
        fresh._step(
            TensorDict(obs=torch.zeros(1, 2), batch_size=[1]),
            TensorDict(obs=torch.zeros(1, 2), reward=torch.zeros(1, 1), batch_size=[1]),
        )


def _transition(obs, nxt, reward: torch.Tensor) -> TensorDict:
    return TensorDict(
        obs=torch.tensor([obs]),
        next=TensorDict(obs=torch.tensor([nxt]), reward=reward, batch_size=[1]),
        batch_size=[1],
    )


def test_latent_reward_shapes_follow_the_env_reward_and_l1_keeps_its_last_dim():
    t = LatentDistanceReward(
        nn.Identity(),
        in_key="obs",
        goal_key="goal",
        input_kind="vector",
        distance="l1",
        goal_latent=torch.zeros(2),
    )
    assert t.latent_distance(torch.tensor([[3.0, -1.0]]), torch.zeros(1, 2)).shape == (1, 1)
    # A flat float64 reward [1]: the shaping term is reshaped and cast to it.
    td = t(_transition([3.0, 1.0], [1.0, 0.0], torch.tensor([0.5], dtype=torch.float64)))
    reward = td["next", "reward"]
    assert reward.shape == (1,) and reward.dtype == torch.float64
    assert reward.item() == pytest.approx(0.5 + (4.0 - 1.0))
    assert td["next", "latent_reward"].shape == (1,)
    assert td["next", "latent_reward"].dtype == torch.float64


def test_a_step_without_the_previous_distance_encodes_the_previous_observation():
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    nxt = t._step(
        TensorDict(obs=torch.tensor([[3.0, 4.0]]), goal_latent=torch.zeros(1, 2), batch_size=[1]),
        TensorDict(obs=torch.tensor([[0.0, 1.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
    )
    torch.testing.assert_close(nxt["latent_reward"], torch.tensor([[5.0 - 1.0]]))


def test_latent_reward_missing_key_message_lists_only_leaves():
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    td = TensorDict(
        goal=torch.zeros(1, 2),
        obs=torch.zeros(1, 2),
        next=TensorDict(inner={"x": torch.zeros(1, 2)}, batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(KeyError) as err:
        t(td)
    assert err.value.args[0].endswith("(keys: [\"('inner', 'x')\"])")


def test_constructor_messages_name_the_transform_and_the_argument():
    with pytest.raises(
        TypeError,
        match=r"^EncoderTransform: trainable and keep_input must be bools, "
        r"got trainable=False, keep_input='yes'$",
    ):
        EncoderTransform(nn.Identity(), keep_input="yes", input_kind="vector")
    with pytest.raises(
        TypeError,
        match=r"^EncoderTransform: encoder must be a torch\.nn\.Module mapping "
        r"a float tensor .* got str$",
    ):
        EncoderTransform("abc")
    with pytest.raises(TypeError, match=r"^LatentDistanceReward: image 'goal': expected uint8"):
        LatentDistanceReward(
            nn.Identity(), input_kind="image", goal=torch.zeros(2, 3, dtype=torch.long)
        )
    from trl_staterep.transforms.image import Resize

    for bad in (2.5, True, 0):
        with pytest.raises(ValueError, match=rf"^Resize: w must be a positive int, got {bad!r}$"):
            Resize(bad, 4)


def test_resized_bounded_spec_keeps_uniform_bounds_and_the_new_shape():
    from torchrl.data import Bounded, Unbounded

    from trl_staterep.transforms.image import Resize

    r = Resize(4, 2)
    spec = Bounded(low=0, high=255, shape=(8, 8, 3), dtype=torch.uint8)
    out = r._resized_spec(spec, "pixels")
    assert isinstance(out, Bounded) and out.shape == (2, 4, 3)
    assert int(out.space.low.min()) == 0 and int(out.space.high.max()) == 255
    low = torch.zeros(3, 8, 8)
    low[0, 0, 0] = 0.5  # non-uniform low, uniform high: no single bound survives resizing
    ragged = Bounded(low=low, high=torch.ones(3, 8, 8), shape=(3, 8, 8), dtype=torch.float32)
    assert isinstance(r._resized_spec(ragged, "pixels"), Unbounded)


def test_spec_errors_name_the_missing_key_and_list_the_spec_keys():
    from torchrl.envs import TransformedEnv

    from tests.test_transforms import ChannelMean, make_base_env
    from trl_staterep.transforms.image import Resize

    keys = ["goal_pixels", "observation", "pixels"]
    for transform, start in (
        (
            EncoderTransform(ChannelMean(), in_keys=["nope"]),
            "EncoderTransform: key 'nope' is not in",
        ),
        (
            LatentDistanceReward(ChannelMean(), in_key="nope"),
            "LatentDistanceReward: key 'nope' is not in",
        ),
        (Resize(8, in_keys=["nope"]), "Resize: key 'nope' is not in the observation spec"),
    ):
        with pytest.raises(KeyError) as err:
            TransformedEnv(make_base_env(), transform).observation_spec  # noqa: B018
        message = err.value.args[0]
        assert message.startswith(start), message
        listed = ast.literal_eval(message.rsplit("(keys: ", 1)[1].rstrip(")"))
        assert sorted(listed) == keys, message


def test_latent_reward_keeps_the_parent_state_spec_and_declares_the_reset_goal():
    from torchrl.envs import Compose, StepCounter, TransformedEnv

    from tests.test_transforms import ChannelMean, make_base_env

    env = TransformedEnv(
        make_base_env(goal_image=False), Compose(StepCounter(), LatentDistanceReward(ChannelMean()))
    )
    state = set(env.state_spec.keys())
    assert {"step_count", "goal_pixels", "goal_latent", "latent_distance"} <= state


def test_transform_hooks_train_mode_and_the_native_autoreset_path():
    t = EncoderTransform(nn.Identity(), input_kind="vector")
    t.eval()
    assert t.train() is t and t.training  # train() with no argument means train mode
    r = LatentDistanceReward(
        nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", mode="distance"
    )
    with pytest.raises(
        RuntimeError, match=r"^LatentDistanceReward needs the tensordicts at t and t\+1"
    ):
        r._call(TensorDict(obs=torch.zeros(1, 2), batch_size=[1]))
    out = r._reset_on_native_autoreset(
        TensorDict(goal=torch.tensor([[0.0, 0.0]]), batch_size=[1]),
        TensorDict(obs=torch.tensor([[3.0, 4.0]]), batch_size=[1]),
    )
    torch.testing.assert_close(out["latent_distance"], torch.tensor([[5.0]]))


def test_resize_keeps_float64_and_clamps_bicubic_overshoot():
    import torch.nn.functional as F

    from trl_staterep.transforms.image import Resize

    x = torch.rand(1, 1, 3, 3, dtype=torch.float64)
    out = Resize(5, interpolation="bilinear")._resize(x, "pixels")
    expected = F.interpolate(x, size=(5, 5), mode="bilinear", align_corners=False, antialias=True)
    assert out.dtype == torch.float64 and torch.equal(out, expected)  # no float32 round trip
    # A 0/1 step overshoots under bicubic interpolation: the result is clamped to [0, 1] ...
    step = torch.zeros(1, 1, 4, 4)
    step[..., 2:] = 1.0
    raw = F.interpolate(step, size=(4, 9), mode="bicubic", align_corners=False, antialias=True)
    assert raw.max() > 1.0  # the premise: bicubic overshoots here
    out = Resize(9, 4, interpolation="bicubic")._resize(step, "pixels")
    torch.testing.assert_close(out, raw.clamp(0, 1))
    # ... and a uint8 HWC step to [0, 255], not wrapped around past 255.
    frames = (step * 255).to(torch.uint8).movedim(-3, -1)
    out8 = Resize(9, 4, interpolation="bicubic")._resize(frames, "pixels")
    torch.testing.assert_close(
        out8, (raw * 255).round().clamp(0, 255).to(torch.uint8).movedim(-3, -1)
    )


def test_encoder_transform_spec_check_without_a_parent_lists_the_spec_keys():
    from torchrl.data import Composite, Unbounded

    t = EncoderTransform(nn.Identity(), in_keys=["nope"], input_kind="vector")
    spec = Composite(obs=Composite(a=Unbounded(shape=(3,))))
    with pytest.raises(KeyError) as err:
        t.transform_observation_spec(spec)
    assert err.value.args[0] == (
        "EncoderTransform: key 'nope' is not in the env's observation spec (keys: [\"('obs', 'a')\"])"
    )


def test_resize_spec_check_takes_nested_leaves_only():
    from torchrl.data import Bounded, Composite

    from trl_staterep.transforms.image import Resize

    def spec():
        return Composite(
            obs=Composite(px=Bounded(low=0, high=255, shape=(8, 8, 3), dtype=torch.uint8))
        )

    out = Resize(4, in_keys=[("obs", "px")]).transform_observation_spec(spec())
    assert out["obs", "px"].shape == (4, 4, 3)
    for in_key, name in ((["obs"], "'obs'"), (["nope"], "'nope'")):  # a sub-spec is no image key
        with pytest.raises(KeyError) as err:
            Resize(4, in_keys=in_key).transform_observation_spec(spec())
        assert err.value.args[0] == (
            f"Resize: key {name} is not in the observation spec (keys: [('obs', 'px')])"
        )


class _VecEncoder(nn.Module):
    """Identity on 2-D vectors that declares its input (so a wrongly shaped input is refused)."""

    latent_dim = 2
    input_spec = {"kind": "vector", "shape": [2]}

    def forward(self, x):
        return x


def _nested_vector_env(x_dim: int = 2, goal_dim: int = 2, goal_dtype=torch.float32):
    """A torchrl env whose observation and goal are nested: ("nest", "x") and ("nest", "goal").

    ``x`` moves by the action; the goal stays where it is. No renderer, no gymnasium.
    """
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import EnvBase

    class NestedVectorEnv(EnvBase):
        def __init__(self):
            super().__init__(batch_size=[])
            self.observation_spec = Composite(
                nest=Composite(
                    x=Unbounded(shape=(x_dim,)), goal=Unbounded(shape=(goal_dim,), dtype=goal_dtype)
                )
            )
            self.action_spec = Unbounded(shape=(x_dim,))
            self.reward_spec = Unbounded(shape=(1,))

        def _obs(self):
            return TensorDict(
                nest=TensorDict(
                    x=self.x.clone(),
                    goal=torch.full((goal_dim,), 3.0).to(goal_dtype),
                    batch_size=[],
                ),
                batch_size=[],
            )

        def _reset(self, tensordict):
            self.x = torch.zeros(x_dim)
            return self._obs()

        def _step(self, tensordict):
            self.x = self.x + tensordict["action"]
            out = self._obs()
            out.set("reward", torch.zeros(1))
            out.set("done", torch.zeros(1, dtype=torch.bool))
            out.set("terminated", torch.zeros(1, dtype=torch.bool))
            return out

        def _set_seed(self, seed):
            return seed

    return NestedVectorEnv()


def test_latent_reward_with_nested_observation_and_goal_keys():
    from torchrl.envs import TransformedEnv, check_env_specs

    env = TransformedEnv(
        _nested_vector_env(),
        LatentDistanceReward(
            nn.Identity(),
            in_key=("nest", "x"),
            goal_key=("nest", "goal"),
            input_kind="vector",
            mode="distance",
        ),
    )
    check_env_specs(env)
    # The env produces the nested goal: the transform must not declare it as state to carry.
    assert ("nest", "goal") not in env.state_spec.keys(True, True)
    assert {"goal_latent", "latent_distance"} <= set(env.state_spec.keys())
    td = env.reset()
    torch.testing.assert_close(td["latent_distance"], torch.tensor([3.0 * 2**0.5]))
    td["action"] = torch.tensor([3.0, -1.0])
    nxt = env.step(td)["next"]
    torch.testing.assert_close(nxt["latent_reward"], torch.tensor([-4.0]))  # -|(3,-1) - (3,3)|


def test_latent_reward_keys_must_name_leaves_of_the_observation_spec():
    from torchrl.envs import TransformedEnv

    leaves = "[\"('nest', 'goal')\", \"('nest', 'x')\"]"
    bad_in = LatentDistanceReward(
        nn.Identity(), in_key="nest", goal_key="goal", input_kind="vector"
    )
    with pytest.raises(KeyError) as err:
        TransformedEnv(_nested_vector_env(), bad_in).observation_spec  # noqa: B018
    assert err.value.args[0] == (
        f"LatentDistanceReward: key 'nest' is not in the env's observation spec (keys: {leaves})"
    )
    # A goal_key naming a sub-spec is no goal observation: refused rather than shadowed by a
    # goal of the observation's form in the state spec.
    bad_goal = LatentDistanceReward(
        nn.Identity(), in_key=("nest", "x"), goal_key="nest", input_kind="vector"
    )
    for spec in ("observation_spec", "state_spec"):
        with pytest.raises(KeyError) as err:
            getattr(TransformedEnv(_nested_vector_env(), bad_goal), spec)
        assert err.value.args[0] == (
            "LatentDistanceReward: goal_key 'nest' names a sub-spec of the env's observation "
            f"spec, not an observation (leaf keys: {leaves})"
        )


def test_latent_reward_spec_errors_name_the_observation_or_the_goal_key():
    from torchrl.envs import TransformedEnv

    for env, key in (
        (_nested_vector_env(x_dim=3, goal_dim=3), "('nest', 'x')"),
        (_nested_vector_env(goal_dim=3), "('nest', 'goal')"),
    ):
        t = LatentDistanceReward(_VecEncoder(), in_key=("nest", "x"), goal_key=("nest", "goal"))
        with pytest.raises(ValueError) as err:
            TransformedEnv(env, t).observation_spec  # noqa: B018
        assert err.value.args[0] == (
            "LatentDistanceReward: the encoder expects vector input (D,) = (2,) (its input_spec), "
            f"but {key} has (D,) = (3,) (a torch.float32 tensor/spec of shape [3])"
        )
    t = LatentDistanceReward(
        nn.Identity(), in_key=("nest", "x"), goal_key=("nest", "goal"), input_kind="vector"
    )
    with pytest.raises(
        TypeError,
        match=r"^LatentDistanceReward: vector input \('nest', 'goal'\) "
        r"must be a floating tensor",
    ):
        TransformedEnv(_nested_vector_env(goal_dtype=torch.long), t).observation_spec  # noqa: B018


def test_latent_reward_forward_errors_name_the_observation_key():
    t = LatentDistanceReward(
        _VecEncoder(), in_key="obs", goal_key="goal", goal_latent=torch.zeros(2)
    )
    td = TensorDict(
        obs=torch.zeros(1, 2),
        next=TensorDict(obs=torch.zeros(1, 3), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(ValueError, match=r"but 'obs' has \(D,\) = \(3,\)"):
        t(td)  # the next observation is encoded first, and named
    td["next", "obs"] = torch.zeros(1, 2)
    td["obs"] = torch.zeros(1, 3)
    with pytest.raises(ValueError, match=r"but 'obs' has \(D,\) = \(3,\)"):
        t(td)


def test_partial_reset_with_two_batch_dims_keeps_the_goals_of_the_others():
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    old_goal = torch.full((2, 2, 2), 7.0)
    old_d = torch.full((2, 2, 1), -1.0)
    reset = torch.tensor([[True, False], [False, True]]).unsqueeze(-1)
    given = TensorDict(
        goal=torch.zeros(2, 2, 2),
        goal_latent=old_goal,
        latent_distance=old_d,
        _reset=reset,
        batch_size=[2, 2],
    )
    obs = torch.tensor([3.0, 4.0]).expand(2, 2, 2).clone()
    out = t._reset(given, TensorDict(obs=obs, batch_size=[2, 2]))
    mask = reset.expand(2, 2, 2)
    torch.testing.assert_close(out["goal_latent"], torch.where(mask, 0.0, 7.0))
    torch.testing.assert_close(out["latent_distance"], torch.where(reset, 5.0, -1.0))


# --------------------------------------------------------------------------- Resize
def test_resize_sizes_keys_and_constructor_messages():
    from trl_staterep.transforms.image import Resize

    r = Resize((8, 4))  # (w, h) as one tuple
    assert (r.w, r.h) == (8, 4)
    frames = torch.zeros(2, 6, 6, 3, dtype=torch.uint8)
    assert r(TensorDict(pixels=frames, batch_size=[2]))["pixels"].shape == (2, 4, 8, 3)
    one = Resize(1)(TensorDict(pixels=frames, batch_size=[2]))["pixels"]  # 1x1 is allowed
    assert one.shape == (2, 1, 1, 3)
    # out_keys given: the resized image goes there, the input stays.
    td = Resize(3, in_keys=["a"], out_keys=["b"])(TensorDict(a=frames, batch_size=[2]))
    assert td["a"].shape == (2, 6, 6, 3) and td["b"].shape == (2, 3, 3, 3)
    with pytest.raises(ValueError) as err:
        Resize(3, in_keys=["a", "b"], out_keys=["c"])
    assert err.value.args[0] == (
        "Resize: in_keys and out_keys must have the same length, got ['a', 'b'] and ['c']"
    )


def test_resize_area_and_nearest_on_uint8_frames():
    from trl_staterep.transforms.image import Resize

    x = torch.arange(16, dtype=torch.uint8).reshape(4, 4)
    frames = torch.stack([x * 10, x * 5, x], -1)[None]  # [1, 4, 4, 3]
    area = Resize(2, interpolation="area")(TensorDict(pixels=frames, batch_size=[1]))["pixels"]
    # Each output pixel is the mean of a 2x2 block, rounded half to even: e.g. (0+1+4+5)/4.
    block = torch.tensor([[2.5, 4.5], [10.5, 12.5]])
    want = torch.stack([block * 10, block * 5, block], -1).round().to(torch.uint8)[None]
    assert area.dtype == torch.uint8 and torch.equal(area, want)
    near = Resize(2, interpolation="nearest")(TensorDict(pixels=frames, batch_size=[1]))["pixels"]
    assert torch.equal(near, frames[:, ::2, ::2])


def test_resize_leaves_frames_of_the_target_size_untouched():
    from trl_staterep.transforms.image import Resize

    frames = torch.randint(0, 256, (2, 5, 7, 3), dtype=torch.uint8)
    out = Resize(7, 5, interpolation="bicubic")._resize(frames, "pixels")
    assert torch.equal(out, frames) and out.data_ptr() == frames.data_ptr()  # no interpolation
    img = torch.rand(3, 5, 7, dtype=torch.float64)
    out = Resize(7, 5)._resize(img, "pixels")
    assert out.data_ptr() == img.data_ptr()


def test_resize_skips_a_missing_key_only_with_missing_tolerance_and_names_the_leaves():
    from trl_staterep.transforms.image import Resize

    frames = torch.zeros(1, 6, 6, 3, dtype=torch.uint8)
    t = Resize(3, in_keys=["a", "b"])
    t.set_missing_tolerance(True)
    out = t(TensorDict(b=frames, batch_size=[1]))  # "a" missing: skipped, "b" still resized
    assert out["b"].shape == (1, 3, 3, 3) and "a" not in out.keys()
    td = TensorDict({"x": {"y": frames}, "z": frames}, batch_size=[1])
    with pytest.raises(KeyError) as err:
        Resize(3, in_keys=["a"])(td)
    assert err.value.args[0] == (
        "Resize: key 'a' not found in the tensordict (keys: [('x', 'y'), 'z'])"
    )


def test_resize_errors_name_the_image_key():
    from torchrl.data import Bounded, Composite

    from trl_staterep.transforms.image import Resize

    # 7 channels on a 6x6 image: not a frame stack (5 channels would be one, audit 20)
    bad = torch.zeros(1, 6, 6, 7, dtype=torch.uint8)
    with pytest.raises(ValueError, match=r"^image 'obs': expected uint8"):
        Resize(3, in_keys=["obs"])(TensorDict(obs=bad, batch_size=[1]))
    spec = Composite(obs=Bounded(low=0, high=255, shape=(6, 6, 7), dtype=torch.uint8))
    with pytest.raises(ValueError, match=r"^image 'obs': expected uint8"):
        Resize(3, in_keys=["obs"]).transform_observation_spec(spec)
    with pytest.raises(ValueError, match=r"^image 'obs': expected uint8"):
        Resize(3)._resized_spec(spec["obs"], "obs")


def test_resized_spec_keeps_dtype_and_batch_dims():
    from torchrl.data import Bounded, Unbounded

    from trl_staterep.transforms.image import Resize

    r = Resize(4, 2)
    u8 = r._resized_spec(Bounded(low=0, high=255, shape=(5, 8, 8, 3), dtype=torch.uint8), "p")
    assert isinstance(u8, Bounded) and u8.shape == (5, 2, 4, 3) and u8.dtype == torch.uint8
    f64 = r._resized_spec(Unbounded(shape=(5, 3, 8, 8), dtype=torch.float64), "p")
    assert isinstance(f64, Unbounded) and f64.shape == (5, 3, 2, 4) and f64.dtype == torch.float64
    bf = r._resized_spec(Bounded(low=0.0, high=1.0, shape=(3, 8, 8), dtype=torch.float64), "p")
    assert bf.dtype == torch.float64 and float(bf.space.high.max()) == 1.0


# --------------------------------------------------------------------------- LatentDistanceReward
def _vec_reward(**kwargs) -> LatentDistanceReward:
    return LatentDistanceReward(_VecEncoder(), in_key="obs", goal_key="goal", **kwargs)


def _step_pair(**root):
    td = TensorDict({k: torch.tensor([v]) for k, v in root.items()}, batch_size=[1])
    nxt = TensorDict(obs=torch.tensor([[0.0, 1.0]]), reward=torch.zeros(1, 1), batch_size=[1])
    return td, nxt


def test_a_fixed_goal_observation_is_encoded_when_the_tensordict_has_none():
    calls = []

    class Recording(_VecEncoder):
        def forward(self, x):
            calls.append(x.clone())
            return x

    t = LatentDistanceReward(
        Recording(), in_key="obs", goal_key="goal", mode="distance", goal=torch.tensor([3.0, 5.0])
    )
    td = TensorDict(
        obs=torch.zeros(1, 2),
        next=TensorDict(obs=torch.tensor([[0.0, 1.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    out = t(td)
    torch.testing.assert_close(out["next", "latent_reward"], torch.tensor([[-5.0]]))  # |(3, 4)|
    assert any(torch.equal(c.reshape(-1), torch.tensor([3.0, 5.0])) for c in calls)


def test_relabelling_uses_a_goal_latent_and_writes_the_distance():
    t = _vec_reward()
    td = TensorDict(
        obs=torch.tensor([[3.0, 4.0]]),
        goal_latent=torch.zeros(1, 2),
        next=TensorDict(obs=torch.tensor([[0.0, 1.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    out = t(td)
    torch.testing.assert_close(out["next", "latent_reward"], torch.tensor([[5.0 - 1.0]]))
    torch.testing.assert_close(out["next", "latent_distance"], torch.tensor([[1.0]]))


def test_step_uses_the_goal_latent_and_distance_carried_from_reset():
    t = _vec_reward()
    # The carried goal latent (0, 0) wins over re-encoding the goal image (9, 9), and the
    # carried distance 10 over re-encoding the previous observation (|(3, 4)| = 5).
    td, nxt = _step_pair(
        obs=[3.0, 4.0], goal=[9.0, 9.0], goal_latent=[0.0, 0.0], latent_distance=[10.0]
    )
    out = t._step(td, nxt)
    torch.testing.assert_close(out["latent_reward"], torch.tensor([[10.0 - 1.0]]))
    torch.testing.assert_close(out["goal_latent"], torch.zeros(1, 2))


def test_step_without_a_goal_latent_encodes_the_goal_in_the_tensordict():
    t = _vec_reward(mode="distance")
    td, nxt = _step_pair(goal=[0.0, 4.0])  # distance mode: no previous observation needed
    out = t._step(td, nxt)
    torch.testing.assert_close(out["latent_reward"], torch.tensor([[-3.0]]))
    torch.testing.assert_close(out["goal_latent"], torch.tensor([[0.0, 4.0]]))


def test_missing_keys_are_named_with_what_they_are():
    t = _vec_reward()
    with pytest.raises(KeyError) as err:
        t(TensorDict(obs=torch.zeros(1, 2), goal=torch.zeros(1, 2), batch_size=[1]))
    assert err.value.args[0].startswith("LatentDistanceReward: sub-tensordict 'next' not found")
    td = TensorDict(
        goal=torch.zeros(1, 2),
        next=TensorDict(obs=torch.zeros(1, 2), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(KeyError) as err:
        t(td)  # potential mode reads the previous observation at the root
    assert err.value.args[0].startswith("LatentDistanceReward: observation 'obs' not found")
    for root, nxt in (
        ({"goal_latent": [0.0, 0.0]}, {"obs": [0.0, 1.0]}),
        ({"goal_latent": [0.0, 0.0], "latent_distance": [1.0]}, {}),
    ):
        td = TensorDict({k: torch.tensor([v]) for k, v in root.items()}, batch_size=[1])
        nd = TensorDict({k: torch.tensor([v]) for k, v in nxt.items()}, batch_size=[1])
        nd["reward"] = torch.zeros(1, 1)
        with pytest.raises(KeyError) as err:
            t._step(td, nd)
        assert err.value.args[0].startswith("LatentDistanceReward: observation 'obs' not found")


def test_wrongly_shaped_goals_and_observations_are_named():
    wrong = "has (D,) = (3,)"
    t = _vec_reward()
    td = TensorDict(
        obs=torch.zeros(1, 2),
        goal=torch.zeros(1, 3),
        next=TensorDict(obs=torch.zeros(1, 2), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(ValueError, match=rf"but 'goal' {re.escape(wrong)}"):
        t(td)
    with pytest.raises(ValueError, match=rf"but 'goal' {re.escape(wrong)}"):
        t._reset(
            TensorDict(goal=torch.zeros(1, 3), batch_size=[1]),
            TensorDict(obs=torch.zeros(1, 2), batch_size=[1]),
        )
    td, nxt = _step_pair(obs=[0.0, 0.0, 0.0], goal_latent=[0.0, 0.0])  # previous obs, 3 values
    with pytest.raises(ValueError, match=rf"but 'obs' {re.escape(wrong)}"):
        t._step(td, nxt)
    td, _ = _step_pair(goal_latent=[0.0, 0.0], latent_distance=[1.0])
    nxt = TensorDict(obs=torch.zeros(1, 3), reward=torch.zeros(1, 1), batch_size=[1])
    with pytest.raises(ValueError, match=rf"but 'obs' {re.escape(wrong)}"):
        t._step(td, nxt)


def test_reprs_name_the_class_and_settings():
    assert repr(_vec_reward(scale=2)) == (
        "LatentDistanceReward(in_key='obs', goal_key='goal', mode='potential', scale=2.0, "
        "gamma=1.0, distance='l2', replace_reward=False, out_key='latent_reward')"
    )
    assert repr(EncoderTransform(_VecEncoder(), in_keys=["obs"])) == (
        "EncoderTransform(in_keys=['obs'], out_keys=['latent'], latent_dim=2, trainable=False, "
        "keep_input=True, input_kind='vector')"
    )


def test_from_checkpoint_forwards_map_location_and_expected_config(tmp_path, monkeypatch):
    # On a CPU-only machine every location gives the same weights: check the call itself.
    from trl_staterep.modules import checkpoint
    from trl_staterep.modules.builder import build_encoder

    enc = build_encoder({"family": "mlp", "latent_dim": 3, "input_dim": 4})
    path = checkpoint.save_encoder(tmp_path / "e.pt", enc)
    real, seen = checkpoint.load_encoder, []

    def spy(*args, **kwargs):
        seen.append((args, kwargs))
        return real(*args, **kwargs)

    monkeypatch.setattr(checkpoint, "load_encoder", spy)
    t = EncoderTransform.from_checkpoint(
        path,
        in_keys=["observation"],
        map_location=torch.device("cpu"),
        expected_config={"latent_dim": 3},
    )
    assert seen == [
        ((path,), {"expected_config": {"latent_dim": 3}, "map_location": torch.device("cpu")})
    ]
    assert t.latent_dim == 3


# --------------------------------------------------------------------------- reset paths
def _td(batch=(1,), **values):
    return TensorDict(
        {k: torch.as_tensor(v, dtype=torch.float32) for k, v in values.items()},
        batch_size=list(batch),
    )


def test_a_goal_latent_given_at_reset_is_used_and_remembered():
    t = _vec_reward(mode="distance", reset_goal="latent")
    out = t._reset(_td(goal_latent=[[1.0, 1.0]]), _td(obs=[[4.0, 5.0]]))
    torch.testing.assert_close(out["goal_latent"], torch.tensor([[1.0, 1.0]]))
    torch.testing.assert_close(out["latent_distance"], torch.tensor([[5.0]]))
    assert "goal" not in out.keys()  # no goal observation to write
    # A later reset that gives nothing (TorchRL's automatic resets) keeps that goal.
    again = t._reset(_td(), _td(obs=[[1.0, 1.0]]))
    torch.testing.assert_close(again["goal_latent"], torch.tensor([[1.0, 1.0]]))


def test_a_goal_image_given_at_reset_is_carried_to_later_resets():
    t = _vec_reward()
    out = t._reset(_td(goal=[[0.0, 3.0]]), _td(obs=[[4.0, 0.0]]))
    torch.testing.assert_close(out["goal"], torch.tensor([[0.0, 3.0]]))
    again = t._reset(_td(), _td(obs=[[0.0, 0.0]]))
    torch.testing.assert_close(again["goal"], torch.tensor([[0.0, 3.0]]))
    torch.testing.assert_close(again["latent_distance"], torch.tensor([[3.0]]))


def test_a_goal_given_at_reset_does_not_overwrite_the_envs_goal_output():
    t = _vec_reward()
    out = t._reset(_td(goal=[[1.0, 1.0]]), _td(obs=[[1.0, 4.0]], goal=[[5.0, 5.0]]))
    torch.testing.assert_close(out["goal"], torch.tensor([[5.0, 5.0]]))  # the env's own
    torch.testing.assert_close(out["goal_latent"], torch.tensor([[1.0, 1.0]]))  # the given one
    nested = LatentDistanceReward(_VecEncoder(), in_key="obs", goal_key=("g", "x"))
    reset = TensorDict(
        {"obs": torch.tensor([[1.0, 4.0]]), "g": {"x": torch.tensor([[5.0, 5.0]])}}, [1]
    )
    given = TensorDict({"g": {"x": torch.tensor([[1.0, 1.0]])}}, [1])
    out = nested._reset(given, reset)
    torch.testing.assert_close(out["g", "x"], torch.tensor([[5.0, 5.0]]))
    torch.testing.assert_close(out["latent_distance"], torch.tensor([[3.0]]))


def test_a_fixed_goal_image_is_encoded_anew_at_every_reset():
    class Scale(nn.Module):
        latent_dim = 2
        input_spec = {"kind": "vector", "shape": [2]}

        def __init__(self):
            super().__init__()
            self.s = nn.Parameter(torch.ones(()))

        def forward(self, x):
            return self.s * x

    enc = Scale()
    t = LatentDistanceReward(enc, in_key="obs", goal_key="goal", goal=torch.tensor([1.0, 2.0]))
    first = t._reset(_td(), _td(obs=[[0.0, 0.0]]))
    torch.testing.assert_close(first["goal_latent"], torch.tensor([[1.0, 2.0]]))
    torch.testing.assert_close(first["goal"], torch.tensor([[1.0, 2.0]]))  # written: env has none
    with torch.no_grad():
        enc.s.fill_(3.0)  # the encoder trained on meanwhile
    second = t._reset(_td(), _td(obs=[[0.0, 0.0]]))
    torch.testing.assert_close(second["goal_latent"], torch.tensor([[3.0, 6.0]]))
    fixed = LatentDistanceReward(enc, in_key="obs", goal_key="goal", goal_latent=torch.ones(2))
    out = fixed._reset(_td(), _td(obs=[[0.0, 0.0]]))
    torch.testing.assert_close(out["goal_latent"], torch.ones(1, 2))


def test_reset_messages_name_the_key_and_what_does_not_fit():
    t = _vec_reward()
    with pytest.raises(ValueError, match=r"but 'obs' has \(D,\) = \(3,\)"):
        t._reset(_td(goal=[[0.0, 0.0]]), _td(obs=[[0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"but 'goal' has \(D,\) = \(3,\)"):
        t._reset(_td(), _td(obs=[[0.0, 0.0]], goal=[[0.0, 0.0, 0.0]]))  # the env's goal
    with pytest.raises(KeyError) as err:
        t._reset(_td(goal=[[0.0, 0.0]]), _td(other=[[0.0]]))
    assert err.value.args[0] == (
        "LatentDistanceReward: observation 'obs' not found in the tensordict (keys: ['other'])"
    )
    wide = _vec_reward(goal_latent=torch.zeros(3, 2))
    with pytest.raises(ValueError) as err:
        wide._reset(_td((2,)), _td((2,), obs=torch.zeros(2, 2)))
    assert err.value.args[0] == (
        "LatentDistanceReward: the goal latent of shape [3, 2] does not fit the env's batch "
        "(needs [2, 2])"
    )
    goals = _vec_reward(goal=torch.zeros(3, 2))
    with pytest.raises(ValueError) as err:
        goals._reset(_td((2,)), _td((2,), obs=torch.zeros(2, 2)))
    assert err.value.args[0].startswith("LatentDistanceReward: the goal")
    assert "of shape [3, 2] does not fit the env's batch (needs [2, 2])" in err.value.args[0]


def test_a_reset_mask_with_trailing_dims_is_reduced_per_env():
    t = _vec_reward()
    reset = torch.tensor([[[False], [False]], [[True], [False]]])  # [2, 2, 1]: env 1 resets
    given = TensorDict(
        goal=torch.zeros(2, 2),
        goal_latent=torch.full((2, 2), 7.0),
        latent_distance=torch.full((2, 1), -1.0),
        _reset=reset,
        batch_size=[2],
    )
    out = t._reset(given, _td((2,), obs=torch.tensor([[3.0, 4.0], [3.0, 4.0]])))
    torch.testing.assert_close(out["goal_latent"], torch.tensor([[7.0, 7.0], [0.0, 0.0]]))
    torch.testing.assert_close(out["latent_distance"], torch.tensor([[-1.0], [5.0]]))


def test_encoder_transform_native_autoreset_encodes_the_reset_output():
    t = EncoderTransform(_VecEncoder(), in_keys=["obs"])
    out = t._reset_on_native_autoreset(_td(), _td(obs=[[1.0, 2.0]]))
    torch.testing.assert_close(out["latent"], torch.tensor([[1.0, 2.0]]))


def test_resize_repr():
    from trl_staterep.transforms.image import Resize

    assert repr(Resize(8, 4, interpolation="area", in_keys=["a"])) == (
        "Resize(w=8, h=4, interpolation='area', in_keys=['a'])"
    )


# --------------------------------------------------------------------------- third round
def test_latent_distances_over_the_last_dim_of_batched_codes():
    z = torch.tensor([[[1.0, 2.0], [0.3, 0.4]], [[-1.0, 0.0], [0.0, 0.1]]])  # [2, 2, 2]
    g = torch.tensor([[[0.0, 1.0], [0.1, 0.1]], [[1.0, 1.0], [0.0, 0.2]]])
    l1 = _vec_reward(distance="l1").latent_distance(z, g)
    torch.testing.assert_close(l1, (z - g).abs().sum(-1, keepdim=True))
    torch.testing.assert_close(l1[0, 0], torch.tensor([2.0]))
    cos = _vec_reward(distance="cosine").latent_distance(z, g)
    assert cos.shape == (2, 2, 1)
    # Small codes (norms < 1): 1 - z.g / (|z| |g|), no eps in play.
    want = 1.0 - (z * g).sum(-1) / (z.norm(dim=-1) * g.norm(dim=-1))
    torch.testing.assert_close(cos[..., 0], want)
    flat = _vec_reward(distance="cosine").latent_distance(z[0], g[0])
    assert flat.shape == (2, 1)


def test_reward_encoding_is_frozen_and_scale_must_be_a_number():
    enc = nn.Linear(2, 2)
    t = LatentDistanceReward(enc, in_key="obs", goal_key="goal", input_kind="vector")
    assert not t.encode(torch.ones(1, 2), "obs").requires_grad
    for bad in (True, "x", float("nan")):
        with pytest.raises(ValueError) as err:
            _vec_reward(scale=bad)
        assert (
            err.value.args[0] == f"LatentDistanceReward: scale must be a finite number, got {bad!r}"
        )


def test_rewards_with_replace_reward_or_several_heads():
    td = TensorDict(
        obs=torch.tensor([[3.0, 4.0]]),
        goal_latent=torch.zeros(1, 2),
        next=TensorDict(obs=torch.tensor([[0.0, 1.0]]), batch_size=[1]),
        batch_size=[1],
    )
    out = _vec_reward(replace_reward=True)(td.clone())
    torch.testing.assert_close(out["next", "reward"], torch.tensor([[4.0]]))  # 5 - 1
    with pytest.raises(KeyError) as err:
        _vec_reward()(td.clone())
    assert err.value.args[0] == (
        "LatentDistanceReward: reward 'reward' not found in the tensordict "
        "(set replace_reward=True to write the shaping term alone)"
    )
    two = td.clone()
    two["next", "reward"] = torch.tensor([[1.0, 2.0]])  # two reward heads: shaping added to both
    out = _vec_reward()(two)
    torch.testing.assert_close(out["next", "reward"], torch.tensor([[5.0, 6.0]]))
    torch.testing.assert_close(out["next", "latent_reward"], torch.tensor([[4.0]]))


def test_encoder_transform_messages_name_it_and_need_leaf_keys():
    from torchrl.envs import TransformedEnv

    t = EncoderTransform(_VecEncoder(), in_keys=["obs"])
    with pytest.raises(ValueError, match=r"^EncoderTransform: the encoder expects vector input"):
        t(TensorDict(obs=torch.zeros(1, 3), batch_size=[1]))
    sub = EncoderTransform(nn.Identity(), in_keys=["nest"], input_kind="vector")
    with pytest.raises(KeyError) as err:
        TransformedEnv(_nested_vector_env(), sub).observation_spec  # noqa: B018
    assert err.value.args[0] == (
        "EncoderTransform: key 'nest' is not in the env's observation spec "
        "(keys: [\"('nest', 'goal')\", \"('nest', 'x')\"])"
    )


def test_relabelling_never_falls_back_to_a_goal_remembered_from_a_reset():
    t = _vec_reward()
    t._reset(_td(goal=[[0.0, 3.0]]), _td(obs=[[4.0, 0.0]]))  # remembered for later resets
    td = TensorDict(
        obs=torch.zeros(1, 2),
        next=TensorDict(obs=torch.zeros(1, 2), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    with pytest.raises(KeyError, match="no goal found"):
        t(td)  # a replay-buffer sample must carry its own goal


def test_a_frame_size_mismatch_names_the_resize_that_fixes_it():
    # A user's env renders 96 px, the encoder was trained on 64 px. The error says which
    # torchvision-free Resize to put first, and doing what it says gives the latents of the
    # resized frames.
    from torchrl.envs import Compose, GymEnv, TransformedEnv

    import trl_staterep  # noqa: F401
    from trl_staterep.modules import build_encoder
    from trl_staterep.transforms import Resize

    torch.manual_seed(0)
    enc = build_encoder({"family": "conv", "latent_dim": 3, "image_size": 64})

    def env_fn():
        return GymEnv(
            "trl_staterep/PointMassPush-v0", from_pixels=True, pixels_only=False, image_size=96
        )

    with pytest.raises(ValueError, match=re.escape("trl_staterep.transforms.Resize(64, 64)")):
        TransformedEnv(env_fn(), EncoderTransform(enc))
    env = TransformedEnv(env_fn(), Compose(Resize(64, 64), EncoderTransform(enc, keep_input=True)))
    env.set_seed(0)
    td = env.rollout(3)
    assert td["next", "latent"].shape == (3, 3)
    assert td["pixels"].shape == (3, 64, 64, 3) and td["pixels"].dtype == torch.uint8
    # frame by frame, as the env step encoded them (a batch of 3 may differ in the last bit)
    frozen = EncoderTransform(enc)
    direct = torch.cat([frozen.encode(td["next", "pixels"][i : i + 1]) for i in range(3)])
    assert torch.equal(td["next", "latent"], direct)
    # a channel mismatch is another mistake: no resize hint there
    gray = build_encoder({"family": "conv", "latent_dim": 3, "image_size": 96, "channels": 1})
    with pytest.raises(ValueError, match="with C = 1") as err:
        TransformedEnv(env_fn(), EncoderTransform(gray))
    assert "Resize" not in str(err.value)


@pytest.mark.parametrize("gamma", [0.5, 0.9, 1.0])
def test_potential_shaping_at_the_agents_discount_changes_returns_by_the_endpoints_only(gamma):
    """Ng et al.'s invariance: with gamma the agent's discount, the discounted return of the
    shaping telescopes to scale * (d_0 - gamma^T d_T) on every trajectory, so it cannot
    reorder trajectories that share their ends. Without gamma (the d_t - d_{t+1} form) it
    does not telescope under a discount below 1: an audit found it reorder two trajectories."""
    torch.manual_seed(0)
    steps, scale = 6, 0.7
    path = torch.randn(steps + 1, 3)
    goal = torch.randn(3)
    td = TensorDict(
        obs=path[:-1],
        goal=goal.expand(steps, 3),
        next=TensorDict(obs=path[1:], reward=torch.zeros(steps, 1), batch_size=[steps]),
        batch_size=[steps],
    )
    d = (path - goal).norm(dim=-1)
    discount = gamma ** torch.arange(steps, dtype=torch.float32)
    for t_gamma, telescopes in ((gamma, True), (1.0, gamma == 1.0)):
        t = LatentDistanceReward(
            nn.Identity(),
            in_key="obs",
            goal_key="goal",
            input_kind="vector",
            scale=scale,
            gamma=t_gamma,
        )
        shaped = t(td.clone())["next", "reward"].squeeze(-1)
        ret = (discount * shaped).sum()
        endpoints = scale * (d[0] - gamma**steps * d[-1])
        assert bool(torch.isclose(ret, endpoints, atol=1e-5)) == telescopes
        torch.testing.assert_close(shaped, scale * (d[:-1] - t_gamma * d[1:]))


@pytest.mark.parametrize("gamma", [0.0, -0.5, 1.5, float("nan"), True, "0.9"])
def test_potential_gamma_outside_0_1_is_refused(gamma):
    with pytest.raises(ValueError, match=r"^LatentDistanceReward: gamma must be a number in"):
        LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", gamma=gamma)


# --------------------------------------------------------------------------- session 19a audit
def _flat_reward_vector_env(reward_shape: tuple = ()):
    """A batch-2 vector env without a goal; its reward spec is ``[2, *reward_shape]``."""
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import EnvBase

    class FlatRewardEnv(EnvBase):
        def __init__(self):
            super().__init__(batch_size=[2])
            self.observation_spec = Composite(obs=Unbounded(shape=(2, 2)), shape=(2,))
            self.action_spec = Unbounded(shape=(2, 2))
            self.reward_spec = Unbounded(shape=(2, *reward_shape))

        def _reset(self, tensordict):
            self.x = torch.zeros(2, 2)
            return TensorDict(obs=self.x.clone(), batch_size=[2])

        def _step(self, tensordict):
            self.x = self.x + tensordict["action"]
            return TensorDict(
                obs=self.x.clone(),
                reward=torch.ones(2, *reward_shape),
                done=torch.zeros(2, 1, dtype=torch.bool),
                terminated=torch.zeros(2, 1, dtype=torch.bool),
                batch_size=[2],
            )

        def _set_seed(self, seed):
            return seed

    return FlatRewardEnv()


def _vector_reward_env(reward_shape: tuple = (), **kwargs):
    from torchrl.envs import TransformedEnv

    return TransformedEnv(
        _flat_reward_vector_env(reward_shape),
        LatentDistanceReward(
            nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", **kwargs
        ),
    )


def test_the_reset_shaping_term_has_the_shape_of_a_reward_without_a_trailing_one():
    # Audit 19a: reset wrote latent_reward as [*batch, 1] zeros (the distance's shape) while
    # the steps and the spec use the reward's [*batch]: env.rollout failed to stack them.
    from torchrl.envs import check_env_specs

    env = _vector_reward_env((), goal_latent=torch.zeros(2))
    spec = env.observation_spec["latent_reward"]
    assert spec.shape == (2,)
    reset = env.reset()
    assert reset["latent_reward"].shape == (2,) and spec.is_in(reset["latent_reward"])
    torch.testing.assert_close(reset["latent_reward"], torch.zeros(2))
    td = env.rollout(3, break_when_any_done=False)
    assert td["latent_reward"].shape == td["next", "latent_reward"].shape == (2, 3)
    check_env_specs(env)
    # the usual [*batch, 1] reward is unchanged
    assert _vector_reward_env((1,), goal_latent=torch.zeros(2)).reset()["latent_reward"].shape == (
        2,
        1,
    )


def test_a_goal_latent_given_at_reset_matches_the_specs():
    # Audit 19a: a latent given at reset left the declared goal observation unwritten
    # (check_env_specs failed) and stayed float64 against a float32 spec.
    from torchrl.envs import check_env_specs

    with pytest.raises(ValueError, match=r"^LatentDistanceReward: reset_goal must be one of"):
        _vector_reward_env(reset_goal="image")
    by_observation = _vector_reward_env()
    assert "goal" in by_observation.state_spec.keys()
    with pytest.raises(ValueError) as err:
        by_observation.reset(TensorDict(goal_latent=torch.zeros(2, 2), batch_size=[2]))
    assert err.value.args[0] == (
        "LatentDistanceReward: reset was given a goal latent under 'goal_latent' but no goal "
        "observation under 'goal', which this transform declares in the env's state spec "
        "(reset_goal='observation'): give the goal observation, or build the transform with "
        "reset_goal='latent' to give goals as latents"
    )

    env = _vector_reward_env(reset_goal="latent", mode="distance")
    assert "goal" not in env.state_spec.keys() and "goal" not in env.observation_spec.keys()
    z = torch.tensor([[3.0, 4.0], [0.0, 1.0]], dtype=torch.float64)
    td = env.reset(TensorDict(goal_latent=z, batch_size=[2]))
    assert "goal" not in td.keys()
    for key in ("goal_latent", "latent_distance"):
        assert td[key].dtype == torch.float32 and env.observation_spec[key].is_in(td[key])
    torch.testing.assert_close(td["goal_latent"], z.float())
    torch.testing.assert_close(td["latent_distance"], torch.tensor([[5.0], [1.0]]))
    check_env_specs(env)  # its own resets give nothing: the remembered latent is the goal
    # a goal observation reaching such a reset is encoded and used, but not written
    t = LatentDistanceReward(
        nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector", reset_goal="latent"
    )
    out = t._reset(_td(goal=[[2.0, 2.0]]), _td(obs=[[2.0, 5.0]]))
    assert "goal" not in out.keys()
    torch.testing.assert_close(out["latent_distance"], torch.tensor([[3.0]]))
    with pytest.raises(ValueError) as err:
        env.reset(TensorDict(goal_latent=torch.zeros(2, 2, dtype=torch.long), batch_size=[2]))
    assert err.value.args[0] == (
        "LatentDistanceReward: the goal latent given to reset under 'goal_latent' must be a "
        "float tensor [*batch, latent_dim], got torch.int64"
    )


def test_errors_on_next_entries_name_the_nested_key():
    # Audit 19a: the next sub-tensordict was encoded under its root key, so a bad
    # ("next", "pixels") was reported as 'pixels'.
    from tests.test_transforms import ChannelMean
    from trl_staterep.transforms.image import Resize

    td = TensorDict(
        pixels=torch.zeros(2, 8, 8, 3, dtype=torch.uint8),
        next=TensorDict(pixels=torch.zeros(2, 8, 8, 3), batch_size=[2]),  # float HWC: bad
        batch_size=[2],
    )
    for transform, owner in (
        (EncoderTransform(ChannelMean()), "EncoderTransform: "),
        (Resize(4), ""),
    ):
        with pytest.raises(
            ValueError, match=rf"^{owner}image \('next', 'pixels'\): expected float"
        ):
            transform(td.clone())
    nested = TensorDict(
        next=TensorDict({"obs": {"px": torch.zeros(2, 8, 8, 3)}}, batch_size=[2]), batch_size=[2]
    )
    with pytest.raises(
        ValueError, match=r"^EncoderTransform: image \('next', 'obs', 'px'\): expected float"
    ):
        EncoderTransform(ChannelMean(), in_keys=[("obs", "px")])(nested)


def test_resize_on_a_transition_resizes_the_next_frames_too():
    # Audit 19a: Resize.forward was its env-side _call, which resizes the root entries only,
    # so Compose(Resize, EncoderTransform) failed on replay-buffer samples.
    from trl_staterep.transforms.image import Resize

    frames = torch.arange(2 * 8 * 8 * 3, dtype=torch.uint8).reshape(2, 8, 8, 3)
    td = TensorDict(pixels=frames, next=TensorDict(pixels=frames, batch_size=[2]), batch_size=[2])
    out = Resize(4, 2)(td.clone())
    expected = Resize(4, 2)._resize(frames, "pixels")
    assert expected.shape == (2, 2, 4, 3)
    torch.testing.assert_close(out["pixels"], expected)
    torch.testing.assert_close(out["next", "pixels"], expected)
    only_next = TensorDict(next=TensorDict(pixels=frames, batch_size=[2]), batch_size=[2])
    assert Resize(4)(only_next)["next", "pixels"].shape == (2, 4, 4, 3)
    with pytest.raises(KeyError) as err:
        Resize(4, in_keys=["a"])(td.clone())
    assert err.value.args[0] == (
        "Resize: key(s) 'a' not found in the tensordict, at the root or under 'next' "
        "(keys: [\"('next', 'pixels')\", 'pixels'])"
    )
    # the write-time replay-buffer path (_InvertTransform._inv_call) reaches _call
    torch.testing.assert_close(Resize(4, 2)._call(td.clone())["next", "pixels"], expected)


def test_resize_docs_say_how_torchrl_resize_differs_for_non_square_sizes():
    # Audit 19a: the docs called Resize(w, h) a drop-in for torchrl.envs.Resize(w, h), whose
    # output has w rows (it hands [w, h] to torchvision's [height, width]); ours has h rows.
    import inspect
    from pathlib import Path

    from torchrl.envs.transforms import Resize as TorchRLResize

    from trl_staterep.transforms.image import Resize

    assert "[self.w, self.h]" in inspect.getsource(TorchRLResize._apply_transform)
    out = Resize(8, 4)(TensorDict(pixels=torch.zeros(1, 3, 6, 6), batch_size=[1]))["pixels"]
    assert out.shape == (1, 3, 4, 8)  # h rows, w columns
    doc = " ".join(Resize.__doc__.split())
    assert "drop-in" not in doc
    assert "to reproduce TorchRL's ``Resize(a, b)`` with ``a != b``, write ``Resize(b, a)``" in doc
    readme = " ".join((Path(__file__).parents[1] / "README.md").read_text().split())
    assert "drop-in for TorchRL's `Resize`" not in readme
    assert "its `Resize(a, b)` is `Resize(b, a)` here" in readme
