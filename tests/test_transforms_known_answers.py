"""Known answers for trl_staterep.transforms that the mutation run (tools/mutation.py) asked for.

Each test pins a message, an option's wiring or a fallback that a one-line change in the
library would alter; results/mutation.md names the mutants each one kills.
"""

from __future__ import annotations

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
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector",
                             latent_dim=2)
    assert t.latent_dim == 2
    with pytest.raises(ValueError, match=r"goal_latent must be a float tensor \[\*batch, latent_dim\] "
                       r"with latent_dim=2, got torch\.float32 of shape \[3\]"):
        LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector",
                             latent_dim=2, goal_latent=torch.zeros(3))
    fixed = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector",
                                 mode="distance", goal_latent=np.array([0.0, 1.0]))
    td = TensorDict(
        obs=torch.tensor([[3.0, 1.0]]),
        next=TensorDict(obs=torch.tensor([[0.0, 5.0]]), reward=torch.zeros(1, 1), batch_size=[1]),
        batch_size=[1],
    )
    out = fixed(td)  # no goal in the tensordict: the fixed numpy goal latent (0, 1) is used
    assert out["next", "latent_reward"].item() == pytest.approx(-4.0)


def test_a_goal_given_at_reset_is_remembered_by_a_step_without_a_goal_latent():
    t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector",
                             mode="distance")
    reset = t._reset(TensorDict(goal=torch.tensor([[1.0, 1.0]]), batch_size=[1]),
                     TensorDict(obs=torch.tensor([[1.0, 4.0]]), batch_size=[1]))
    torch.testing.assert_close(reset["latent_distance"], torch.tensor([[3.0]]))
    # A step whose tensordict lost the goal latent (e.g. a hand-made one) falls back to it.
    nxt = t._step(TensorDict(obs=torch.tensor([[1.0, 4.0]]), batch_size=[1]),
                  TensorDict(obs=torch.tensor([[5.0, 4.0]]), reward=torch.zeros(1, 1), batch_size=[1]))
    torch.testing.assert_close(nxt["latent_reward"], torch.tensor([[-5.0]]))
    fresh = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal", input_kind="vector")
    with pytest.raises(KeyError, match="no goal found"):
        fresh._step(TensorDict(obs=torch.zeros(1, 2), batch_size=[1]),
                    TensorDict(obs=torch.zeros(1, 2), reward=torch.zeros(1, 1), batch_size=[1]))
