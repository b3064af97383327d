"""Every env through TorchRL: GymEnv with pixels, SerialEnv, ParallelEnv, check_env_specs."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from torchrl.envs.utils import check_env_specs

import trl_staterep  # noqa: F401
from trl_staterep.envs import make_env
from trl_staterep.envs._display import NoDisplayError
from trl_staterep.envs.factory import resolve_env_id

ROOT = Path(__file__).resolve().parents[1]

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


# --------------------------------------------------------------------------- headless (issue 12)
_CHECK_ENV = """
import warnings
import gymnasium as gym
from gymnasium.utils.env_checker import check_env
import trl_staterep
SMALL = {small!r}
for name, kwargs in sorted(SMALL.items()):
    env = gym.make("trl_staterep/%s-v0" % name, render_mode="rgb_array", **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # with its render check: makes the env once per listed mode
    env.close()
    print("OK", name, env.unwrapped.metadata["render_modes"], len(caught))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display check is Linux-only")
def test_gymnasium_check_env_with_render_check_passes_headless():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", _CHECK_ENV.format(small=SMALL)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,  # KukaGrasp's GUI client used to hang here
    )
    assert out.returncode == 0, out.stdout + out.stderr
    oks = [line for line in out.stdout.splitlines() if line.startswith("OK")]
    assert len(oks) == 3 and all("['rgb_array']" in line for line in oks), out.stdout


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display check is Linux-only")
@pytest.mark.parametrize("name", ["PointMassPush", "BoxStacking"])
def test_human_mode_without_display_names_the_display(name, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env_id = resolve_env_id(name)
    # gym.make reaches the env (no HumanRendering wrapper asking for pygame)
    with pytest.raises(NoDisplayError, match="DISPLAY or WAYLAND_DISPLAY is not set"):
        gym.make(env_id, render_mode="human")
    cls = gym.spec(env_id).entry_point.split(":")
    module = __import__(cls[0], fromlist=[cls[1]])
    assert "human" in getattr(module, cls[1]).metadata["render_modes"]
    env = gym.make(env_id, render_mode="rgb_array", image_size=16)
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array"]
    env.close()
    if importlib.util.find_spec("pygame") is None:
        monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-0")  # pygame may draw on Wayland
        with pytest.raises(ImportError, match="pip install pygame"):
            gym.make(env_id, render_mode="human")


# --------------------------------------------------------------------------- goals (issue 12)
def _goal_env(max_steps: int = 2, **kwargs):
    from torchrl.envs import TransformedEnv

    from tests.test_transforms import TinyConv, make_base_env
    from trl_staterep.transforms import LatentDistanceReward

    enc = kwargs.pop("encoder", None) or TinyConv()
    base = make_base_env(goal_image=False, max_steps=max_steps)
    return TransformedEnv(base, LatentDistanceReward(enc, **kwargs)), enc


def _goal_images(n: int | None = None, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    shape = (16, 16, 3) if n is None else (n, 16, 16, 3)
    return torch.randint(0, 256, shape, dtype=torch.uint8, generator=g)


def _check_rewards(data, enc, goal):
    """Every step, across the automatic resets, is rewarded against ``goal``."""
    from tests.test_transforms import manual

    z_goal = manual(enc, goal).expand_as(data["goal_latent"])
    torch.testing.assert_close(data["goal_latent"], z_goal)
    d_t = (manual(enc, data["pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    d_next = (manual(enc, data["next", "pixels"]) - z_goal).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(data["next", "latent_reward"], d_t - d_next)


def test_goal_given_at_reset_survives_automatic_resets():
    from tensordict import TensorDict

    env, enc = _goal_env()
    goal = _goal_images()
    td = env.reset(TensorDict(goal_pixels=goal))
    data = env.rollout(9, tensordict=td, auto_reset=False, break_when_any_done=False)
    assert data["next", "done"].sum() >= 4  # max_steps=2: several automatic resets
    _check_rewards(data, enc, goal)
    assert (data["goal_pixels"] == goal).all()
    check_env_specs(env, tensordict=td, break_when_any_done="both")
    check_env_specs(env)  # reset() without a goal keeps the one given before
    td = env.reset(TensorDict(goal_pixels=_goal_images(seed=1)))  # a new goal replaces it
    data = env.rollout(5, tensordict=td, auto_reset=False, break_when_any_done=False)
    _check_rewards(data, enc, _goal_images(seed=1))


def test_goal_given_at_reset_in_collector():
    from tensordict import TensorDict
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    env, enc = _goal_env()
    goal = _goal_images()
    env.reset(TensorDict(goal_pixels=goal))
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=6, total_frames=12)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    data = torch.cat(batches)
    assert data["next", "done"].sum() >= 5
    _check_rewards(data, enc, goal)


@pytest.mark.parametrize("kind", ["goal", "goal_latent"])
def test_fixed_goal_option_in_collector_and_check_env_specs(kind):
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    from tests.test_transforms import TinyConv, manual

    enc, goal = TinyConv(), _goal_images()
    fixed = {"goal": goal.numpy()} if kind == "goal" else {"goal_latent": manual(enc, goal)}
    env, _ = _goal_env(encoder=enc, **fixed)
    check_env_specs(env, break_when_any_done="both")
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=8, total_frames=8)
    try:
        (data,) = list(collector)
    finally:
        collector.shutdown()
    assert data["next", "done"].sum() >= 3
    _check_rewards(data, enc, goal)


def test_goals_given_at_reset_in_serial_envs():
    from tensordict import TensorDict
    from torchrl.envs import SerialEnv, TransformedEnv

    from tests.test_transforms import TinyConv, make_base_env
    from trl_staterep.transforms import LatentDistanceReward

    enc, goals = TinyConv(), _goal_images(2)
    # the transform over a SerialEnv: one goal per env, kept across partial automatic resets
    env = TransformedEnv(
        SerialEnv(2, lambda: make_base_env(goal_image=False, max_steps=2)),
        LatentDistanceReward(enc),
    )
    td = env.reset(TensorDict(goal_pixels=goals, batch_size=[2]))
    data = env.rollout(7, tensordict=td, auto_reset=False, break_when_any_done=False)
    assert data["next", "done"].sum() >= 6
    for i in range(2):
        _check_rewards(data[i], enc, goals[i])
    check_env_specs(env, tensordict=td)

    # a SerialEnv of transformed envs: each worker keeps its own goal
    def worker():
        return TransformedEnv(
            make_base_env(goal_image=False, max_steps=2), LatentDistanceReward(enc)
        )

    env = SerialEnv(2, worker)
    td = env.reset(TensorDict(goal_pixels=goals, batch_size=[2]))
    data = env.rollout(7, tensordict=td, auto_reset=False, break_when_any_done=False)
    for i in range(2):
        _check_rewards(data[i], enc, goals[i])
    check_env_specs(env, tensordict=td)


def test_fixed_goal_bad_input():
    from tests.test_transforms import TinyConv
    from trl_staterep.transforms import LatentDistanceReward

    enc = TinyConv()
    with pytest.raises(ValueError, match="not both"):
        LatentDistanceReward(enc, goal=_goal_images(), goal_latent=torch.zeros(4))
    with pytest.raises(ValueError, match="goal_latent must be a float tensor"):
        LatentDistanceReward(enc, goal_latent=torch.zeros(5))
    with pytest.raises(TypeError, match="goal must be a torch.Tensor"):
        LatentDistanceReward(enc, goal=[[0, 1]])
    with pytest.raises(ValueError, match="goal"):
        LatentDistanceReward(enc, goal=torch.zeros(16, 16, 5, dtype=torch.uint8))
    with pytest.raises(ValueError, match="goal_latent contains NaN or inf"):
        LatentDistanceReward(enc, goal_latent=torch.tensor([0.0, float("nan"), 0.0, 0.0]))


def test_a_nan_goal_latent_given_at_reset_is_named():
    from tensordict import TensorDict

    env, _ = _goal_env()
    with pytest.raises(ValueError, match="goal latent at reset contains NaN or inf"):
        env.reset(TensorDict(goal_latent=torch.full((4,), float("nan"))))


def test_torch_stack_versions_are_bounded_to_tested_releases():
    """torchrl / tensordict / torch ranges have upper bounds and hold what is installed."""
    tomllib = pytest.importorskip("tomllib")
    from importlib.metadata import version

    from packaging.requirements import Requirement

    with open(ROOT / "pyproject.toml", "rb") as f:
        deps = {r.name: r for r in map(Requirement, tomllib.load(f)["project"]["dependencies"])}
    for name in ("torch", "torchrl", "tensordict"):
        spec = deps[name].specifier
        assert any(s.operator == "<" for s in spec), f"{name} has no upper bound: {spec}"
        assert spec.contains(version(name), prereleases=True), (name, version(name), spec)
