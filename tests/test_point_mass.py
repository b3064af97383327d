"""PointMassPush-v0: spaces, physics semantics, rewards, rendering, TorchRL fit, expert, data."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import MemoryMappedTensor

import trl_staterep.envs  # noqa: F401  (registers the ids)
from trl_staterep.data.expert import (
    ScriptedPusher,
    collect_expert_trajectories,
    load_expert_trajectories,
    trajectory_frames,
)
from trl_staterep.envs.point_mass import (
    ARENA_HALF_EXTENT,
    BLOCK_COLOR,
    BLOCK_HALF_EXTENT,
    FLOOR_COLOR,
    MASS_COLOR,
    MASS_RADIUS,
    WALL_HALF_THICKNESS,
    PointMassPushEnv,
    render_state,
    world_to_pixel,
)

ENV_ID = "trl_staterep/PointMassPush-v0"
INNER = ARENA_HALF_EXTENT - WALL_HALF_THICKNESS  # inner wall faces


def _pixel(img: np.ndarray, xy) -> np.ndarray:
    row, col = np.floor(world_to_pixel(xy, img.shape[0])).astype(int)
    return img[row, col].astype(int)


def _snap(xy, size):
    """Nearest pixel centre (world coordinates) for an image of side ``size``."""
    px = 2 * ARENA_HALF_EXTENT / size
    return tuple(
        float((np.floor((v + ARENA_HALF_EXTENT) / px) + 0.5) * px - ARENA_HALF_EXTENT) for v in xy
    )


def _close_color(pixel, color, tol=12) -> bool:
    return bool(np.all(np.abs(np.asarray(pixel) - np.asarray(color)) <= tol))


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs["observation"]]
    images = [env.render()] if env.render_mode else []
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs["observation"])
        if env.render_mode:
            images.append(env.render())
    return np.stack(out), images


# --- spaces and gymnasium conformance ------------------------------------------------------
def test_spaces_and_dtypes():
    env = PointMassPushEnv()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    assert env.observation_space["observation"].shape == (8,)
    obs, info = env.reset(seed=0)
    for key, shape in (("observation", (8,)), ("achieved_goal", (2,)), ("desired_goal", (2,))):
        assert obs[key].dtype == np.float32 and obs[key].shape == shape
        assert env.observation_space[key].dtype == np.float32
    assert obs in env.observation_space
    np.testing.assert_array_equal(obs["achieved_goal"], obs["observation"][4:6])
    assert set(info) >= {"is_success"} and info["is_success"] is False
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        assert isinstance(reward, float) and terminated is False and truncated is False


def test_registered_env_has_time_limit():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated
        steps += 1
    assert steps == 200


def test_gymnasium_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(gym.make(ENV_ID, render_mode="rgb_array", image_size=32).unwrapped)
        check_env(PointMassPushEnv(reward_type="dense"))


# --- seeding and sampling ------------------------------------------------------------------
def test_same_seed_same_trajectory_and_images():
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 2)).astype(np.float32)
    a = PointMassPushEnv(render_mode="rgb_array", image_size=32)
    b = PointMassPushEnv(render_mode="rgb_array", image_size=32)
    obs_a, img_a = _rollout(a, 7, actions)
    b.reset(seed=3)  # a different history must not matter
    for act in actions[:10]:
        b.step(act)
    obs_b, img_b = _rollout(b, 7, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(np.stack(img_a), np.stack(img_b))
    obs_c, _ = _rollout(b, 8, actions)
    assert not np.allclose(obs_a[0], obs_c[0])


def test_start_sampling_constraints():
    env = PointMassPushEnv()
    for seed in range(300):
        obs, _ = env.reset(seed=seed)
        o, goal = obs["observation"], obs["desired_goal"]
        mass, block = o[0:2], o[4:6]
        assert np.all(np.abs(goal) <= 1.3) and np.all(np.abs(mass) <= 1.3)
        assert np.all(np.abs(goal) >= 0.1 - 1e-6) and np.all(np.abs(mass) >= 0.1 - 1e-6)
        assert np.all(np.abs(block) <= 2.0)
        assert np.abs(block - goal).sum() >= 1.0 - 1e-6
        assert np.abs(block - mass).sum() >= 1.0 - 1e-6
        np.testing.assert_array_equal(o[[2, 3, 6, 7]], 0.0)
        assert env.block_angle == 0.0


# --- physics -------------------------------------------------------------------------------
def test_action_moves_the_mass():
    env = PointMassPushEnv()
    opts = {"mass_pos": (0.0, 0.0), "block_pos": (-2.0, 2.0), "goal": (1.0, -1.0)}
    obs, _ = env.reset(seed=0, options=opts)
    obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    dx, dy = obs["observation"][0:2]
    assert 0.02 < dx <= 0.15 and abs(dy) < 1e-6
    assert obs["observation"][2] > 0  # moving +x
    obs, _ = env.reset(seed=0, options=opts)
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, -1.0], np.float32))
    x, y = obs["observation"][0:2]
    # The target leads the mass by 0.1 per step: about 0.1 per step once up to speed.
    assert abs(x) < 1e-6 and -1.3 < y < -0.7
    np.testing.assert_allclose(obs["achieved_goal"], (-2.0, 2.0), atol=1e-6)  # block untouched
    obs, _ = env.reset(seed=0, options=opts)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(obs["observation"][0:4], 0.0, atol=1e-6)  # zero action holds


def test_mass_pushes_block_and_walls_contain_both():
    env = PointMassPushEnv()
    obs, _ = env.reset(seed=0, options={"mass_pos": (0.0, 0.0), "block_pos": (1.0, 0.0)})
    for _ in range(80):
        obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    o = obs["observation"]
    # Block pressed against the +x wall, the mass against the block.
    assert o[4] == pytest.approx(INNER - BLOCK_HALF_EXTENT, abs=0.02)
    assert o[0] == pytest.approx(o[4] - BLOCK_HALF_EXTENT - MASS_RADIUS, abs=0.02)
    obs, _ = env.reset(seed=0, options={"mass_pos": (0.0, 0.0), "block_pos": (-2.0, -2.0)})
    for _ in range(60):
        obs, *_ = env.step(np.array([1.0, 1.0], np.float32))
    # The target is clipped at 2.6, the wall stops the mass before that.
    assert np.all(obs["observation"][0:2] <= INNER - MASS_RADIUS + 0.01)
    assert np.all(obs["observation"][0:2] >= 2.4)
    rng = np.random.default_rng(0)
    for seed in range(5):
        env.reset(seed=seed)
        for _ in range(200):
            obs, *_ = env.step(np.sign(rng.uniform(-1, 1, 2)).astype(np.float32))
            o = obs["observation"]
            assert np.all(np.abs(o[0:2]) <= INNER - MASS_RADIUS + 0.01)
            assert np.all(np.abs(o[4:6]) <= INNER - BLOCK_HALF_EXTENT + 0.01)


def test_block_slides_to_rest_with_floor_friction():
    env = PointMassPushEnv()
    obs, _ = env.reset(seed=0, options={"mass_pos": (-1.5, 0.0), "block_pos": (-0.8, 0.0)})
    for _ in range(12):
        obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    assert obs["observation"][6] > 0.5  # block moving
    for _ in range(6):
        obs, *_ = env.step(np.array([-1.0, 0.0], np.float32))  # back off, let it slide
    x_release = obs["observation"][4]
    for _ in range(20):
        obs, *_ = env.step(np.zeros(2, np.float32))
    assert abs(obs["observation"][6]) < 1e-3  # stopped by friction
    assert 0.0 < obs["observation"][4] - x_release < 1.0


# --- rewards -------------------------------------------------------------------------------
def test_sparse_reward_and_success():
    env = PointMassPushEnv()
    goal = (0.5, 0.5)
    obs, info = env.reset(
        seed=0, options={"goal": goal, "block_pos": (0.8, 0.6), "mass_pos": (-1, -1)}
    )
    assert info["is_success"]  # L1 0.4 < 0.5
    obs, r, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert r == 0.0 and info["is_success"] and not terminated
    obs, info = env.reset(
        seed=0, options={"goal": goal, "block_pos": (0.8, 0.75), "mass_pos": (-1, -1)}
    )
    obs, r, *_, info = env.step(np.zeros(2, np.float32))
    assert r == -1.0 and not info["is_success"]  # L1 0.55
    batch_ag = np.array([[0.8, 0.6], [0.8, 0.75], [0.5, 0.5]])
    np.testing.assert_array_equal(env.compute_reward(batch_ag, np.array(goal), None), [0, -1, 0])


def test_terminate_on_success():
    env = PointMassPushEnv(terminate_on_success=True)
    env.reset(seed=0, options={"goal": (0.5, 0.5), "block_pos": (0.8, 0.6), "mass_pos": (-1, -1)})
    _, r, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated and r == 0.0


def test_dense_reward_is_minus_change_of_distance():
    env = PointMassPushEnv(reward_type="dense")
    obs, _ = env.reset(
        seed=0, options={"goal": (1.0, 0.0), "block_pos": (-0.5, 0.0), "mass_pos": (-1.2, 0.0)}
    )
    d0 = np.abs(obs["achieved_goal"] - obs["desired_goal"]).sum()
    total, d_prev = 0.0, d0
    for _ in range(12):  # block from -0.5 to about 0.8: towards the goal at 1.0
        obs, r, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
        d = np.abs(obs["achieved_goal"] - obs["desired_goal"]).sum()
        assert r == pytest.approx(-(d - d_prev), abs=1e-5)
        assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == pytest.approx(
            r, abs=1e-5
        )
        total, d_prev = total + r, d
    assert total == pytest.approx(d0 - d_prev, abs=1e-4) and total > 1.0  # pushed towards goal
    scaled = PointMassPushEnv(reward_type="dense", dense_reward_scale=1000.0)
    scaled.reset(
        seed=0, options={"goal": (1.0, 0.0), "block_pos": (-0.5, 0.0), "mass_pos": (-1.2, 0.0)}
    )
    env.reset(
        seed=0, options={"goal": (1.0, 0.0), "block_pos": (-0.5, 0.0), "mass_pos": (-1.2, 0.0)}
    )
    for _ in range(12):
        _, r1, *_ = env.step(np.array([1.0, 0.0], np.float32))
        _, r2, *_ = scaled.step(np.array([1.0, 0.0], np.float32))
    assert r2 == pytest.approx(1000.0 * r1, rel=1e-6, abs=1e-9)


# --- rendering -----------------------------------------------------------------------------
@pytest.mark.parametrize("size", [32, 64, 128])
def test_render_shape_and_colours(size):
    env = PointMassPushEnv(render_mode="rgb_array", image_size=size)
    mass, block, goal = _snap((-1, -1), size), _snap((1, 1), size), _snap((-1, 1), size)
    obs, _ = env.reset(seed=0, options={"mass_pos": mass, "block_pos": block, "goal": goal})
    img = env.render()
    assert img.shape == (size, size, 3) and img.dtype == np.uint8
    assert _close_color(_pixel(img, mass), MASS_COLOR)  # gold at the mass
    assert _close_color(_pixel(img, block), BLOCK_COLOR)  # red at the block
    assert _close_color(_pixel(img, (1.0, -1.0)), FLOOR_COLOR)  # plain floor elsewhere
    g = _pixel(img, goal)  # goal marker: greenish, not floor
    assert g[1] > g[0] + 40 and g[1] > g[2] + 40
    goal_img = env.render_goal()
    assert goal_img.shape == img.shape and goal_img.dtype == np.uint8
    assert not np.array_equal(goal_img, img)
    assert _close_color(_pixel(goal_img, goal), BLOCK_COLOR)  # the block at the goal
    assert _close_color(_pixel(goal_img, block), FLOOR_COLOR)  # and not at its start
    assert _close_color(_pixel(goal_img, env.goal_mass_position), MASS_COLOR, tol=40)
    np.testing.assert_array_equal(env.render_goal(), goal_img)  # constant within the episode
    env.step(np.array([1.0, 0.0], np.float32))
    np.testing.assert_array_equal(env.render_goal(), goal_img)


def test_render_geometry():
    # Count red pixels: area of the block (0.7 x 0.7) over the pixel area.
    size = 128
    px = 2 * ARENA_HALF_EXTENT / size
    img = render_state((-2.0, -2.0), (0.3, 0.2), 0.0, (5.0, 5.0), size, show_goal=False)
    red = np.abs(img.astype(int) - BLOCK_COLOR).sum(-1) < 30
    assert red.sum() == pytest.approx((2 * BLOCK_HALF_EXTENT / px) ** 2, rel=0.15)
    # Rotation: at 45 degrees the square reaches 0.49 along x, at 0 degrees only 0.35.
    probe = (0.3 + 0.45, 0.2)
    rotated = render_state((-2.0, -2.0), (0.3, 0.2), math.pi / 4, (5.0, 5.0), size)
    assert _close_color(_pixel(rotated, probe), BLOCK_COLOR, tol=40)
    assert _close_color(_pixel(img, probe), FLOOR_COLOR)
    # image row 0 is the top: larger y renders higher.
    up = render_state((0.0, 2.0), (0.0, -2.0), 0.0, (5.0, 5.0), size)
    gold = np.abs(up.astype(int) - MASS_COLOR).sum(-1) < 30
    assert np.nonzero(gold)[0].mean() < size / 4


def test_render_state_matches_env_render():
    env = PointMassPushEnv(render_mode="rgb_array", image_size=48)
    obs, _ = env.reset(seed=5)
    for _ in range(15):
        obs, *_ = env.step(np.array([0.7, -0.4], np.float32))
    s = env.get_state()
    img = render_state(s["mass_pos"], s["block_pos"], s["block_angle"], s["goal"], 48)
    np.testing.assert_array_equal(img, env.render())


def test_render_without_mode_returns_none():
    env = PointMassPushEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.render() is None
    assert env.render_goal().shape == (64, 64, 3)  # the goal image needs no render mode


# --- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "action",
    [
        np.zeros(3, np.float32),
        np.zeros((1, 2), np.float32),
        np.array([np.nan, 0.0]),
        np.array([0.0, np.inf]),
        np.array([1.5, 0.0]),
        np.array([0.0, -1.01]),
    ],
)
def test_bad_actions_raise(action):
    env = PointMassPushEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action.*\(2,\)"):
        env.step(action)


def test_action_boundary_accepted():
    env = PointMassPushEnv()
    env.reset(seed=0)
    env.step(np.array([1.0 + 1e-7, -1.0 - 1e-7]))
    env.step([1.0, -1.0])  # lists are fine


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"render_mode": "video"}, ValueError, "render_mode"),
        ({"reward_type": "shaped"}, ValueError, "reward_type"),
        ({"image_size": 4}, ValueError, "image_size"),
        ({"image_size": 4096}, ValueError, "image_size"),
        ({"image_size": "64"}, ValueError, "image_size"),
        ({"terminate_on_success": "yes"}, ValueError, "terminate_on_success must be a bool"),
        ({"terminate_on_success": 1}, ValueError, "terminate_on_success must be a bool"),
        ({"goal_pixels": "no"}, ValueError, "goal_pixels must be a bool"),
        ({"dense_reward_scale": float("nan")}, ValueError, "dense_reward_scale"),
        ({"dense_reward_scale": True}, ValueError, "dense_reward_scale"),
    ],
)
def test_bad_constructor_args(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        PointMassPushEnv(**kwargs)


def test_bad_reset_options():
    env = PointMassPushEnv()
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(seed=0, options={"goal_pos": (0, 0)})
    with pytest.raises(ValueError, match="goal"):
        env.reset(seed=0, options={"goal": (0.0, 9.0)})
    with pytest.raises(ValueError, match="block_pos"):
        env.reset(seed=0, options={"block_pos": (0.0,)})
    with pytest.raises(ValueError, match="mass_pos"):
        env.reset(seed=0, options={"mass_pos": (2.7, 0.0)})  # inside the wall
    with pytest.raises(ValueError, match="overlap"):
        env.reset(seed=0, options={"mass_pos": (0.5, 0.0), "block_pos": (0.0, 0.0)})
    env.reset(seed=0, options={"mass_pos": (0.56, 0.0), "block_pos": (0.0, 0.0)})  # touching


# --- TorchRL -------------------------------------------------------------------------------
def test_torchrl_gymenv_check_env_specs():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(ENV_ID, from_pixels=True, pixels_only=False)
    check_env_specs(env)
    td = env.rollout(5, break_when_any_done=False)
    assert td["next", "pixels"].shape == (5, 64, 64, 3)
    assert td["next", "pixels"].dtype == torch.uint8
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "desired_goal"].shape == (5, 2)
    env.close()


def test_make_env_serial_two_workers():
    from torchrl.envs.utils import check_env_specs

    from trl_staterep.envs import make_env

    env = make_env("PointMassPush", image_size=32, num_workers=2, parallel=False)
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "pixels"].shape == (2, 4, 32, 32, 3)
    assert td["next", "observation"].shape == (2, 4, 8)
    env.close()


# --- scripted expert -----------------------------------------------------------------------
def _expert_episode(env, policy, seed, max_steps=200):
    obs, info = env.reset(seed=seed)
    policy.reset()
    actions = []
    while not info["is_success"] and len(actions) < max_steps:
        action = policy(obs)
        assert action.shape == (2,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        obs, _, _, _, info = env.step(action)
        actions.append(action)
    return bool(info["is_success"]), np.array(actions)


def test_scripted_expert_success_rate():
    # Requirement: >= 95 % within the 200-step limit over 100 seeded episodes (~1 s).
    env, policy = PointMassPushEnv(), ScriptedPusher()
    results = [_expert_episode(env, policy, seed) for seed in range(100)]
    success = np.mean([ok for ok, _ in results])
    lengths = np.array([len(a) for ok, a in results if ok])
    assert success >= 0.95
    assert 20 <= lengths.mean() <= 70  # the write-up's expert trajectories: ~23-70 frames


def test_scripted_expert_is_deterministic():
    env = PointMassPushEnv()
    ok1, a1 = _expert_episode(env, ScriptedPusher(), 11)
    ok2, a2 = _expert_episode(env, ScriptedPusher(), 11)
    assert ok1 and ok2
    np.testing.assert_array_equal(a1, a2)


def test_scripted_expert_bad_input():
    with pytest.raises(TypeError, match="observation"):
        ScriptedPusher()(np.zeros(8))
    with pytest.raises(ValueError, match=r"\(8,\)"):
        ScriptedPusher()({"observation": np.zeros(6), "desired_goal": np.zeros(2)})
    with pytest.raises(ValueError, match="clearance"):
        ScriptedPusher(clearance=-1.0)


# --- expert dataset ------------------------------------------------------------------------
def test_collect_expert_trajectories_memmap(tmp_path):
    path = tmp_path / "pm_expert"
    td = collect_expert_trajectories(3, seed=0, image_size=16, path=path, progress=False)
    assert td.is_memmap() and (path / "meta.json").exists()
    n, T = td["mask"].shape
    assert n == 3
    assert td["observation"].shape == (3, T, 8) and td["observation"].dtype == torch.float32
    assert td["pixels"].shape == (3, T, 16, 16, 3) and td["pixels"].dtype == torch.uint8
    assert td["action"].shape == (3, T, 2)
    assert td["achieved_goal"].shape == (3, T, 2)
    assert td["desired_goal"].shape == (3, 2)
    assert td["goal_pixels"].shape == (3, 16, 16, 3) and td["goal_pixels"].dtype == torch.uint8
    lengths = td["length"]
    assert int(lengths.max()) == T and bool(td["success"].all())
    torch.testing.assert_close(td["mask"].sum(1), lengths)
    torch.testing.assert_close(td["action_mask"].sum(1), lengths - 1)
    env = PointMassPushEnv(render_mode="rgb_array", image_size=16)
    for i in range(3):
        L = int(lengths[i])
        assert td["mask"][i, :L].all() and not td["mask"][i, L:].any()
        assert (td["pixels"][i, L:] == 0).all() and (td["observation"][i, L:] == 0).all()
        assert (td["action"][i, L - 1 :] == 0).all()
        obs = td["observation"][i, :L].numpy()
        goal = td["desired_goal"][i].numpy()
        dist = np.abs(obs[:, 4:6] - goal).sum(-1)
        assert dist[-1] < 0.5 and np.all(dist[:-1] >= 0.5)  # stops at the first success
        # Frame t is the observation before action t: replaying the actions reproduces it.
        o, _ = env.reset(seed=int(td["seed"][i]))
        np.testing.assert_array_equal(td["pixels"][i, 0].numpy(), env.render())
        np.testing.assert_array_equal(td["goal_pixels"][i].numpy(), env.render_goal())
        for t in range(L - 1):
            np.testing.assert_array_equal(o["observation"], obs[t])
            o, *_ = env.step(td["action"][i, t].numpy())
        np.testing.assert_array_equal(o["observation"], obs[L - 1])
        np.testing.assert_array_equal(td["pixels"][i, L - 1].numpy(), env.render())
    loaded = load_expert_trajectories(path)
    assert (loaded == td).all()
    frames = trajectory_frames(loaded)
    assert frames.batch_size == (3, T) and frames["pixels"].shape == (3, T, 16, 16, 3)
    assert isinstance(frames["pixels"], MemoryMappedTensor)  # a view, no copy
    with pytest.raises(ValueError, match="path"):
        collect_expert_trajectories(1, path=path, progress=False)


def test_collect_expert_in_memory_and_bad_args(tmp_path):
    td = collect_expert_trajectories(2, seed=4, image_size=8, progress=False)
    assert not td.is_memmap() and td.batch_size == (2,)
    with pytest.raises(ValueError, match="n must be"):
        collect_expert_trajectories(0, progress=False)
    with pytest.raises(ValueError, match="image_size"):
        collect_expert_trajectories(1, image_size=4, progress=False)
    with pytest.raises(ValueError, match="max_steps"):
        collect_expert_trajectories(1, max_steps=0, progress=False)
    with pytest.raises(RuntimeError, match="successful"):
        collect_expert_trajectories(2, max_steps=2, max_attempts=3, progress=False)
    with pytest.raises(FileNotFoundError):
        load_expert_trajectories(tmp_path / "missing")


def test_goal_pixels_observation_matches_render_goal_and_is_fixed_per_episode():
    from gymnasium.utils.env_checker import check_env

    from trl_staterep.envs.point_mass import PointMassPushEnv

    env = PointMassPushEnv(image_size=16, goal_pixels=True)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs["goal_pixels"].shape == (16, 16, 3) and obs["goal_pixels"].dtype == np.uint8
    np.testing.assert_array_equal(obs["goal_pixels"], env.render_goal())
    obs2, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(obs2["goal_pixels"], obs["goal_pixels"])
    obs3, _ = env.reset(seed=4)
    assert not np.array_equal(obs3["goal_pixels"], obs["goal_pixels"])


def test_goal_pixels_reach_torchrl_and_latent_distance_reward():
    import torch
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from trl_staterep.envs import make_env
    from trl_staterep.transforms import LatentDistanceReward

    class MeanColour(torch.nn.Module):
        latent_dim = 3

        def forward(self, x):
            return x.mean(dim=(-1, -2))

    env = TransformedEnv(
        make_env("PointMassPush", image_size=16, goal_pixels=True),
        LatentDistanceReward(MeanColour(), in_key="pixels", goal_key="goal_pixels"),
    )
    check_env_specs(env, seed=0)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "goal_pixels"].shape == (4, 16, 16, 3)
    assert torch.isfinite(td["next", "latent_reward"]).all()


def test_a_fixed_block_keeps_the_sampled_goal_and_mass_at_the_start_distance():
    # Audit 20: with only block_pos fixed, the mass and goal were drawn with no check against
    # it: ~1 seed in 5 raised "the mass ... would overlap the block" (blaming options the
    # caller never gave) and others started solved.
    from trl_staterep.envs.point_mass import MIN_START_DISTANCE

    env = gym.make("trl_staterep/PointMassPush-v0").unwrapped
    block = (0.5, 0.5)
    for seed in range(60):
        _, info = env.reset(seed=seed, options={"block_pos": block})
        state = env.get_state()
        assert state["block_pos"] == pytest.approx(block)
        for key in ("mass_pos", "goal"):
            xy = state[key]
            assert abs(xy[0] - block[0]) + abs(xy[1] - block[1]) >= MIN_START_DISTANCE, (seed, key)
        assert not info["is_success"], seed
    # A fixed goal and mass are taken as given; only the sampled one keeps its distance.
    env.reset(seed=3, options={"block_pos": block, "goal": (0.6, 0.5)})
    state = env.get_state()
    assert state["goal"] == pytest.approx((0.6, 0.5))
    m = state["mass_pos"]
    assert abs(m[0] - block[0]) + abs(m[1] - block[1]) >= MIN_START_DISTANCE


def test_a_fixed_block_leaves_the_default_sampling_unchanged():
    # The default reset draws the numbers it drew before the fixed-block rule (values of
    # main at 80959e0).
    env = gym.make("trl_staterep/PointMassPush-v0").unwrapped
    known = {
        0: ((0.3561003870357813, -0.5985545442139372), (1.2530809568010897, 1.6510223091108869)),
        2: ((-0.6198084509517774, -0.5239230271232794), (0.400402103862616, 0.9142421072471785)),
    }
    for seed, (goal, block) in known.items():
        env.reset(seed=seed)
        state = env.get_state()
        assert state["goal"] == pytest.approx(goal, abs=1e-12)
        assert state["block_pos"] == pytest.approx(block, abs=1e-9)
