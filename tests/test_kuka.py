"""KukaGrasp-v0: spaces, seeding, several instances, task semantics, errors, TorchRL fit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from trl_staterep.envs.kuka import KukaGraspEnv, object_files
from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(image_size=32, num_objects=1)


def _rollout(env: KukaGraspEnv, seed: int, n: int = 4) -> list[np.ndarray]:
    """Observations, object poses and rewards of a short scripted rollout."""
    policy = ScriptedGraspPolicy()
    obs, info = env.reset(seed=seed)
    out = [obs, info["object_positions"], info["object_orientations"]]
    for _ in range(n):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        out += [obs, info["object_positions"], np.array([reward])]
        if terminated or truncated:
            break
    return out


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def env():
    e = KukaGraspEnv(**SMALL)
    yield e
    e.close()


def test_default_spaces_are_the_writeup_configuration():
    e = KukaGraspEnv()
    try:
        assert e.action_space == spaces.Box(-1.0, 1.0, (4,), np.float32)
        assert e.observation_space.shape == (48, 48, 3)
        assert e.observation_space.dtype == np.uint8
        assert e._max_steps == 20 and e._num_objects == 5 and not e._is_test
    finally:
        e.close()


def test_reset_and_step_outputs(env):
    obs, info = env.reset(seed=0)
    assert (
        obs.shape == (32, 32, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    )
    assert obs.std() > 5  # a real image, not a blank buffer
    assert info["object_positions"].shape == (1, 3)
    assert info["object_orientations"].shape == (1, 4)
    assert info["ee_position"].shape == (3,) and info["ee_target"].shape == (3,)
    assert info["grasp_success"] is False and info["attempted_grasp"] is False
    assert -0.3 < info["object_positions"][0, 2] < 0.0  # resting in the tray
    obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert env.observation_space.contains(obs) and reward == 0.0
    assert not terminated and not truncated and info["step"] == 1


def test_height_hack_and_discrete_action_spaces():
    cases = [
        (dict(remove_height_hack=False), spaces.Box(-1.0, 1.0, (3,), np.float32)),
        (dict(is_discrete=True), spaces.Discrete(9)),
        (dict(is_discrete=True, remove_height_hack=False), spaces.Discrete(7)),
    ]
    for kwargs, expected in cases:
        e = KukaGraspEnv(**SMALL, **kwargs)
        try:
            assert e.action_space == expected
            e.reset(seed=1)
            z0 = e.unwrapped._arm.ee_target[2]
            _, _, _, _, info = e.step(e.action_space.sample())
            if not kwargs.get("remove_height_hack", True):
                # the height hack lowers the target by dv on every step
                assert info["ee_target"][2] == pytest.approx(z0 - 0.06)
        finally:
            e.close()


def test_gymnasium_check_env_both_obs_modes():
    for kwargs in (dict(render_mode="rgb_array"), dict(obs_mode="state", render_mode="rgb_array")):
        e = KukaGraspEnv(**SMALL, **kwargs)
        try:
            check_env(e, skip_render_check=False)
        finally:
            e.close()


def test_state_observation():
    e = KukaGraspEnv(**SMALL, obs_mode="state")
    try:
        obs, info = e.reset(seed=2)
        assert obs.shape == (6,) and obs.dtype == np.float32
        np.testing.assert_allclose(obs[:3], info["ee_position"], atol=1e-6)
        assert obs[5] == 1.0  # all steps left
        assert e.render() is None  # no render_mode: nothing is rendered
    finally:
        e.close()


def test_same_seed_same_episode_regardless_of_history(env):
    a = _rollout(env, 7)
    _rollout(env, 3)
    _rollout(env, 11)
    b = _rollout(env, 7)
    assert _same(a, b)
    c = _rollout(env, 8)
    assert not np.array_equal(a[0], c[0])


def test_two_instances_interleaved_match_running_alone(env):
    alone = _rollout(env, 5)
    e1, e2 = KukaGraspEnv(**SMALL), KukaGraspEnv(**SMALL)
    try:
        assert e1.client != e2.client
        p1, p2 = ScriptedGraspPolicy(), ScriptedGraspPolicy()
        o1, i1 = e1.reset(seed=5)
        o2, i2 = e2.reset(seed=9)
        seq = [o1, i1["object_positions"], i1["object_orientations"]]
        for _ in range(4):
            o1, r1, t1, u1, i1 = e1.step(p1(o1, i1))
            seq += [o1, i1["object_positions"], np.array([r1])]
            o2, _, t2, u2, i2 = e2.step(p2(o2, i2))
            if t2 or u2:
                o2, i2 = e2.reset(seed=10)
            if t1 or u1:
                break
        assert _same(alone, seq)
    finally:
        e1.close()
        e2.close()


def test_object_splits():
    train, test = object_files(is_test=False), object_files(is_test=True)
    assert len(train) == 900 and len(test) == 100
    assert all(Path(f).parent.name.endswith("0") for f in test)
    assert not any(Path(f).parent.name.endswith("0") for f in train)
    e = KukaGraspEnv(image_size=32, num_objects=3, is_test=True)
    try:
        e.reset(seed=0)
        assert len(e.scene_files) == 3 and set(e.scene_files) <= set(test)
    finally:
        e.close()


def test_scripted_grasp_lifts_an_object(env):
    successes = 0
    for seed in range(4):
        policy = ScriptedGraspPolicy()
        obs, info = env.reset(seed=seed)
        for _ in range(20):
            obs, reward, terminated, truncated, info = env.step(policy(obs, info))
            if terminated or truncated:
                break
        assert terminated and not truncated and info["attempted_grasp"]
        assert reward == float(info["grasp_success"])
        if reward == 1.0:
            assert info["object_positions"][:, 2].max() > 0.2
            successes += 1
            break
    assert successes >= 1


def test_max_steps_truncates_and_needs_reset():
    e = KukaGraspEnv(**SMALL, max_steps=3)
    try:
        e.reset(seed=0)
        up = np.array([0.0, 0.0, 1.0, 0.0], np.float32)  # away from the tray: no grasp
        flags = [e.step(up)[2:4] for _ in range(3)]
        assert flags == [(False, False), (False, False), (False, True)]
        with pytest.raises(RuntimeError, match="reset"):
            e.step(up)
    finally:
        e.close()


def test_bad_actions(env):
    env.reset(seed=0)
    for bad, pattern in [
        (np.zeros(3), "shape"),
        (np.zeros((2, 2)), "shape"),
        (np.array([0.0, np.nan, 0.0, 0.0]), "finite"),
        (np.array([0.0, 0.0, np.inf, 0.0]), "finite"),
        (np.array([0.0, 1.5, 0.0, 0.0]), r"\[-1, 1\]"),
        ("up", "action"),
    ]:
        with pytest.raises(ValueError, match=pattern) as err:
            env.step(bad)
        assert "action" in str(err.value)
    d = KukaGraspEnv(**SMALL, is_discrete=True)
    try:
        d.reset(seed=0)
        for bad in (9, -1, 1.5, np.array([1, 2])):
            with pytest.raises(ValueError, match=r"range\(9\)"):
                d.step(bad)
        d.step(np.int64(3))  # numpy ints are fine
    finally:
        d.close()


@pytest.mark.parametrize(
    "kwargs, exc, pattern",
    [
        (dict(frameskip=2), TypeError, "unexpected keyword argument 'frameskip'"),
        (dict(num_objects=0), ValueError, "num_objects"),
        (dict(image_size=4), ValueError, "image_size"),
        (dict(max_steps=1.5), ValueError, "max_steps"),
        (dict(block_random=2.0), ValueError, "block_random"),
        (dict(dv=0.0), ValueError, "dv"),
        (dict(render_mode="video"), ValueError, "render_mode"),
        (dict(obs_mode="depth"), ValueError, "obs_mode"),
        (dict(urdf_root="/nonexistent"), ValueError, "urdf_root"),
        # flags take bools: is_test="no" used to select the test split
        (dict(is_test="no"), ValueError, "is_test must be a bool"),
        (dict(isTest=1), ValueError, "is_test must be a bool"),
        (dict(is_discrete="False"), ValueError, "is_discrete must be a bool"),
        (dict(remove_height_hack=0), ValueError, "remove_height_hack must be a bool"),
        (dict(renders="yes"), ValueError, "renders must be a bool"),
        (dict(physics_shortcuts=None), ValueError, "physics_shortcuts must be a bool"),
        (dict(is_enable_self_collision="1"), ValueError, "is_enable_self_collision"),
        # ranges: num_objects=100 used to take > 90 s per reset
        (dict(num_objects=100), ValueError, r"num_objects must be an int in \[1, 20\]"),
        (dict(num_objects=True), ValueError, "num_objects"),
        (dict(action_repeat=0), ValueError, "action_repeat"),
        (dict(max_steps=0), ValueError, "max_steps"),
        (dict(camera_random=-0.1), ValueError, "camera_random"),
        (dict(block_random=float("nan")), ValueError, "block_random"),
        (dict(dv=1.5), ValueError, "dv"),
        (dict(dv="0.06"), ValueError, "dv"),
        (dict(width=4096), ValueError, "width"),
        (dict(height=7), ValueError, "height"),
        (dict(urdf_root=3), ValueError, "urdf_root"),
    ],
)
def test_bad_options(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        KukaGraspEnv(**kwargs)


def test_camelcase_aliases_of_the_original():
    e = KukaGraspEnv(image_size=32, numObjects=2, maxSteps=7, removeHeightHack=False)
    try:
        assert e._num_objects == 2 and e._max_steps == 7 and e.action_space.shape == (3,)
    finally:
        e.close()


def test_layered_render_equals_full_render():
    e = KukaGraspEnv(image_size=32, num_objects=3, render_mode="rgb_array")
    try:
        rng = np.random.default_rng(0)
        for seed in (0, 1):
            obs, info = e.reset(seed=seed)
            policy = ScriptedGraspPolicy()
            frames = 0
            done = False
            while not done:
                full = e._layers.full_render(e._view_matrix, e._proj_matrix)
                assert (obs != full).any(-1).sum() <= 1
                np.testing.assert_array_equal(e.render(), obs)
                action = policy(obs, info) if seed else rng.uniform(-1, 1, 4).astype(np.float32)
                obs, _, terminated, truncated, info = e.step(action)
                done = terminated or truncated
                frames += 1
            assert frames >= 3
    finally:
        e.close()


def test_original_physics_path_runs():
    e = KukaGraspEnv(**SMALL, physics_shortcuts=False)
    try:
        obs, info = e.reset(seed=0)
        assert obs.shape == (32, 32, 3) and -0.3 < info["object_positions"][0, 2] < 0.0
        e.step(np.zeros(4, np.float32))
    finally:
        e.close()


def test_close_disconnects():
    e = KukaGraspEnv(**SMALL)
    clients = [e.client, e._settle_client]
    assert all(p.isConnected(c) for c in clients)
    e.close()
    assert not any(p.isConnected(c) for c in clients)
    e.close()  # idempotent


def test_torchrl_gymenv_and_check_env_specs():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    import trl_staterep  # noqa: F401  (registers the ids)

    for kwargs, keys in ((dict(), {"pixels"}), (dict(obs_mode="state"), {"pixels", "observation"})):
        env = GymEnv(
            "trl_staterep/KukaGrasp-v0",
            from_pixels=True,
            pixels_only=False,
            render_mode="rgb_array",
            **SMALL,
            **kwargs,
        )
        try:
            check_env_specs(env, seed=0)
            td = env.rollout(3)
            assert keys <= set(td["next"].keys())
            assert td["next", "pixels"].shape[-3:] == (32, 32, 3)
        finally:
            env.close()


def test_make_env_serial_rollout():
    from trl_staterep.envs import make_env

    env = make_env("KukaGrasp", image_size=32, num_objects=1, num_workers=2, parallel=False)
    try:
        td = env.rollout(3, break_when_any_done=False)
        assert td["next", "pixels"].shape == (2, 3, 32, 32, 3)
        assert td["next", "reward"].shape == (2, 3, 1)
    finally:
        env.close()


def test_original_env_through_the_shim_in_a_fresh_process():
    # The original uses pybullet's client 0, so it gets a process of its own here.
    code = (
        "import numpy as np\n"
        "from benchmarks._original_kuka import OriginalKukaEnv\n"
        "from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy\n"
        "env = OriginalKukaEnv(numObjects=1, maxSteps=3)\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs.shape == (48, 48, 3) and obs.dtype == np.uint8\n"
        "assert info['object_positions'].shape == (1, 3)\n"
        "assert env.action_space.shape == (4,)\n"
        "out = env.step(ScriptedGraspPolicy()(obs, info))\n"
        "assert len(out) == 5 and out[4]['step'] == 1\n"
        "env.close()\n"
        "print('ok')\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().endswith("ok")


def test_numpy_flags_and_bounds_accepted():
    e = KukaGraspEnv(image_size=16, num_objects=20, is_test=np.bool_(True), dv=1)
    try:
        assert e._is_test is True and e._num_objects == 20 and e._dv == 1.0
        assert e._files == object_files(is_test=True)
    finally:
        e.close()


# --------------------------------------------------------------------------- memory (issue 12)
def _num_bodies(env: KukaGraspEnv) -> tuple[int, int]:
    return (
        p.getNumBodies(physicsClientId=env.client),
        p.getNumBodies(physicsClientId=env._settle_client),
    )


def test_worlds_are_rebuilt_before_removed_meshes_pile_up(monkeypatch):
    """pybullet keeps a removed body's collision meshes until resetSimulation: the env builds
    its worlds afresh every few loads, which changes no frame or statistic."""
    import trl_staterep.envs.kuka as kuka

    fresh = KukaGraspEnv(image_size=16, num_objects=2)
    try:
        expected = {s: _rollout(fresh, s, n=3) for s in (0, 1)}
    finally:
        fresh.close()
    monkeypatch.setattr(kuka, "_MAX_WORLD_LOADS", 5)
    env = KukaGraspEnv(image_size=16, num_objects=2)
    try:
        counts = set()
        for k in range(8):
            seed = k % 2
            assert _same(_rollout(env, seed, n=3), expected[seed]), f"reset {k} differs"
            counts.add(_num_bodies(env))
            assert env._arm_world_loads <= 5 + 2 and env._settle_world_loads <= 5 + 2
        assert env.world_rebuilds >= 4
        assert counts == {(4 + 2, 3 + 2)}  # plane, table, arm, tray (+ tray, no arm) + objects
    finally:
        env.close()


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads RSS from /proc")
def test_rss_flat_over_1000_resets():
    env = KukaGraspEnv()  # the default configuration, fast-reset path
    try:
        env.reset(seed=0)
        start = _rss_mb()
        peak = start
        for _ in range(1000):
            env.reset(seed=0)
            peak = max(peak, _rss_mb())
        # was +0.6 to 0.9 MB per reset (~600 MB over 1,000)
        assert peak - start < 20.0, f"RSS grew from {start:.0f} MB to {peak:.0f} MB"
    finally:
        env.close()


# --------------------------------------------------------------------------- human mode (issue 12)
def _run_headless(code: str, display: str | None = None, timeout: float = 120) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if display is not None:
        env["DISPLAY"] = display
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,  # before the fix the GUI client hung for ever
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


_HUMAN = """
import gymnasium as gym
import trl_staterep
from trl_staterep.envs._display import NoDisplayError
from trl_staterep.envs.kuka import KukaGraspEnv
for make in (lambda: KukaGraspEnv(render_mode="human"), lambda: KukaGraspEnv(renders=True),
             lambda: gym.make("trl_staterep/KukaGrasp-v0", render_mode="human")):
    try:
        make()
    except NoDisplayError as err:
        print("ERR", err)
    else:
        raise SystemExit("no error")
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display check is Linux-only")
@pytest.mark.parametrize("display", [None, ":987"])
def test_human_mode_without_display_is_a_clear_error(display):
    out = _run_headless(_HUMAN, display)
    lines = [line for line in out.splitlines() if line.startswith("ERR")]
    assert len(lines) == 3, out
    want = "DISPLAY (an X server) is not set" if display is None else "cannot open the X display"
    for line in lines:
        assert "render_mode='human'" in line and want in line, line


# ---------------------------------------------------------------- extra cameras (views)
THREE = ["left_shoulder", "right_shoulder", "gripper"]


def _scripted(env: KukaGraspEnv, seed: int, n: int = 8) -> list:
    """Observations, rewards and info (without views) of a scripted episode, plus the views."""
    policy = ScriptedGraspPolicy()
    obs, info = env.reset(seed=seed)
    steps = [(obs, 0.0, info)]
    for _ in range(n):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        steps.append((obs, reward, info))
        if terminated or truncated:
            break
    return steps


def test_views_leave_the_default_episode_unchanged():
    # Same seeds, with and without the extra cameras: observations, rewards, info and the
    # next episode's random draws (objects, poses) are bit-identical.
    plain, viewed = KukaGraspEnv(**SMALL), KukaGraspEnv(**SMALL, views=THREE)
    try:
        for seed in (3, 4):
            a, b = _scripted(plain, seed), _scripted(viewed, seed)
            assert len(a) == len(b) > 2
            for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
                assert np.array_equal(oa, ob) and ra == rb
                assert "views" not in ia and set(ib) == set(ia) | {"views"}
                for k in ia:
                    assert np.array_equal(np.asarray(ia[k]), np.asarray(ib[k])), k
        assert plain.observation_space == viewed.observation_space
    finally:
        plain.close()
        viewed.close()


def test_views_images_and_what_they_see():
    env = KukaGraspEnv(**SMALL, views=[*THREE, "default"])
    try:
        steps = _scripted(env, 3)
        first, last = steps[0][2]["views"], steps[-2][2]["views"]
        assert list(first) == [*THREE, "default"]
        for img in first.values():
            assert img.shape == (32, 32, 3) and img.dtype == np.uint8
        assert np.array_equal(first["default"], steps[0][0])  # the observation's camera
        # Three different cameras, not one image three times.
        assert not np.array_equal(first["left_shoulder"], first["right_shoulder"])
        assert not np.array_equal(first["left_shoulder"], first["gripper"])
        # The gripper camera moves with the arm; a fixed camera sees the same still scene
        # again after a reset with the same seed.
        assert np.abs(first["gripper"].astype(int) - last["gripper"].astype(int)).mean() > 5
        obs, info = env.reset(seed=3)
        assert np.array_equal(info["views"]["left_shoulder"], first["left_shoulder"])
        # render_views renders any subset on demand; after the extra renders the default
        # camera's layered frame still equals a full render.
        assert list(env.render_views(["gripper"])) == ["gripper"]
        obs = env.step(ScriptedGraspPolicy()(obs, info))[0]
        assert np.array_equal(obs, env._layers.full_render(env._view_matrix, env._proj_matrix))
    finally:
        env.close()


@pytest.mark.parametrize("views", ["gripper", ["wrist"], ["gripper", "gripper"], [3], None])
def test_bad_views_name_the_option(views):
    with pytest.raises(ValueError, match="views"):
        KukaGraspEnv(**SMALL, views=views)


# --------------------------------------------------------------------------- object_mask
def test_object_mask_leaves_the_default_episode_unchanged():
    # Same seeds with and without the option: observations, rewards, every info entry and
    # the next episode's draws are bit-identical; only info["object_ids"] is added.
    plain, masked = KukaGraspEnv(**SMALL), KukaGraspEnv(**SMALL, object_mask=True)
    try:
        for seed in (3, 4):
            a, b = _scripted(plain, seed), _scripted(masked, seed)
            assert len(a) == len(b) > 2
            for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
                assert np.array_equal(oa, ob) and ra == rb
                assert "object_ids" not in ia and set(ib) == set(ia) | {"object_ids"}
                for k in ia:
                    assert np.array_equal(np.asarray(ia[k]), np.asarray(ib[k])), k
        assert plain.observation_space == masked.observation_space
    finally:
        plain.close()
        masked.close()


def test_object_ids_mark_the_objects_pixels():
    env = KukaGraspEnv(image_size=32, num_objects=3, object_mask=True)
    bare = KukaGraspEnv(image_size=32, num_objects=3)
    try:
        obs, info = env.reset(seed=1)
        ids = info["object_ids"]
        assert ids.shape == (32, 32) and ids.dtype == np.uint8
        assert set(np.unique(ids).tolist()) <= {0, 1, 2, 3} and (ids > 0).any()
        assert np.array_equal(env.object_id_map(), ids)  # cached for the step, a copy each
        # The marked pixels are the ones the objects change: with the objects moved out of
        # the camera's view, the image differs where (and only where) ids > 0.
        bare.reset(seed=1)
        for uid in bare._object_uids:
            p.resetBasePositionAndOrientation(
                uid, [5, 5, -0.9], [0, 0, 0, 1], physicsClientId=bare.client
            )
        bare._layers._layer = None  # the still layer held the objects
        bare._image = None
        empty = bare.render() if bare.render_mode else bare._camera_image()
        changed = (obs.astype(int) != empty.astype(int)).any(-1)
        assert changed[ids > 0].mean() > 0.95 and not changed[ids == 0].any()
        # The map follows the step: with the arm moved, it is rendered again.
        obs, *_, info = env.step(np.array([0.0, 0.0, -1.0, 0.0]))
        assert info["object_ids"].shape == (32, 32)
    finally:
        env.close()
        bare.close()


def test_object_mask_must_be_a_bool():
    with pytest.raises(ValueError, match="object_mask"):
        KukaGraspEnv(**SMALL, object_mask="yes")


@pytest.mark.parametrize("how", ["copy", "deepcopy", "pickle"])
def test_an_env_refuses_to_be_copied_and_stays_usable(how):
    # Audit 20: a copy shared the original's pybullet client (stepping the copy moved the
    # original's arm) and the copy's __del__ disconnected it.
    import copy
    import gc
    import pickle

    import gymnasium as gym

    env = gym.make("trl_staterep/KukaGrasp-v0", image_size=32, num_objects=1).unwrapped
    env.reset(seed=0)
    op = {
        "copy": copy.copy,
        "deepcopy": copy.deepcopy,
        "pickle": lambda e: pickle.loads(pickle.dumps(e)),
    }[how]
    with pytest.raises(TypeError, match="cannot be copied or pickled"):
        op(env)
    gc.collect()
    env.step(env.action_space.sample())  # its client is still connected
    env.close()
