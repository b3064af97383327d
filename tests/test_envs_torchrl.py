"""Every env through TorchRL: GymEnv with pixels, SerialEnv, ParallelEnv, check_env_specs."""

import gymnasium as gym
import pytest
import torch
from torchrl.envs.utils import check_env_specs

import trl_staterep  # noqa: F401
from trl_staterep.envs import make_env
from trl_staterep.envs.factory import resolve_env_id

# Tiny settings so the whole module stays fast.
SMALL = {
    "PointMassPush": {"image_size": 16},
    "KukaGrasp": {"image_size": 16, "num_objects": 1},
    "BoxStacking": {"image_size": 16},
}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_registered_and_gymnasium_check_env(name):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(resolve_env_id(name), render_mode="rgb_array", **SMALL[name])
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("name", sorted(SMALL))
def test_gymenv_with_pixels_passes_check_env_specs(name):
    kwargs = dict(SMALL[name])
    size = kwargs.pop("image_size")
    env = make_env(name, image_size=size, **kwargs)
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(3)
        pixels = td["next", "pixels"]
        assert pixels.dtype == torch.uint8
        assert pixels.shape[-3:] == (size, size, 3)
        assert pixels.float().std() > 0, "rendered frames are blank"
    finally:
        env.close()


@pytest.mark.parametrize("name", sorted(SMALL))
def test_serial_env_batches_two_copies(name):
    kwargs = dict(SMALL[name])
    size = kwargs.pop("image_size")
    env = make_env(name, image_size=size, num_workers=2, parallel=False, **kwargs)
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(2)
        assert td.batch_size[:2] == torch.Size([2, 2])
    finally:
        env.close()


def test_parallel_env_point_mass():
    env = make_env("PointMassPush", image_size=16, num_workers=2)
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(3, break_when_any_done=False)
        assert td["next", "pixels"].shape == (2, 3, 16, 16, 3)
        # Different seeds per worker: the two copies start in different places.
        assert not torch.equal(td["observation"][0, 0], td["observation"][1, 0])
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["KukaGrasp", "BoxStacking"])
def test_parallel_env_slow(name):
    kwargs = dict(SMALL[name])
    size = kwargs.pop("image_size")
    env = make_env(name, image_size=size, num_workers=2, **kwargs)
    try:
        check_env_specs(env, seed=0)
    finally:
        env.close()


def test_make_env_bad_input():
    with pytest.raises(ValueError, match="unknown env name"):
        make_env("Pong")
    with pytest.raises(ValueError, match="num_workers"):
        make_env("PointMassPush", num_workers=0)
    with pytest.raises(ValueError, match="image_size"):
        make_env("PointMassPush", image_size=3)
