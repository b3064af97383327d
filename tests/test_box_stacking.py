"""BoxStacking: rules and enumerations, the gymnasium env, its TorchRL fit, the renderer and
the weak-supervision pair datasets (write-up 002)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import networkx as nx
import numpy as np
import pytest
import torch

import trl_staterep  # noqa: F401  (registers the ids)
from trl_staterep.data.box_stacking import (
    INFO_FILE,
    box_stacking_dataset_info,
    default_n_action_pairs,
    load_box_stacking_dataset,
    main,
    make_box_stacking_dataset,
    make_box_stacking_holdout,
)
from trl_staterep.envs.box_render import BoxStackingRenderer
from trl_staterep.envs.box_stacking import (
    ACTIONS,
    STATES,
    BoxStackingEnv,
    apply_move,
    enumerate_directed_transitions,
    enumerate_states,
    enumerate_transitions,
    is_legal_move,
    is_one_move_apart,
    legal_moves,
    move_between,
    plan_to_actions,
    state_graph,
    state_index,
    validate_state,
)

# ---------------------------------------------------------------------------- rules


def test_twelve_states_by_brute_force():
    states = enumerate_states()
    assert len(states) == 12
    assert states == sorted(states)
    brute = [s for s in itertools.product(range(4), repeat=3) if sum(s) == 4]
    assert set(states) == set(brute)
    assert all(max(s) <= 3 and min(s) >= 0 for s in states)
    assert [state_index(s) for s in states] == list(range(12))


def test_twenty_four_transitions_each_one_legal_move():
    directed = enumerate_directed_transitions()
    edges = enumerate_transitions()
    assert len(directed) == 48
    assert len(edges) == 24
    assert len(set(edges)) == 24
    for a, b in edges:
        m = move_between(a, b)
        assert m is not None and apply_move(a, *m) == b
        # Exactly one box changed column.
        diff = np.subtract(b, a)
        assert sorted(diff.tolist()) == [-1, 0, 1]
        assert is_one_move_apart(b, a)
    # Every directed move is reversible, and its edge is listed.
    for s, (i, j), t in directed:
        assert apply_move(t, j, i) == s
        assert tuple(sorted((s, t))) in set(edges)
    # No other pair of states is one move apart.
    non_edges = [(a, b) for a, b in itertools.combinations(STATES, 2) if (a, b) not in set(edges)]
    assert len(non_edges) == 66 - 24
    assert not any(is_one_move_apart(a, b) for a, b in non_edges)


def test_state_graph():
    g = state_graph()
    assert g.number_of_nodes() == 12 and g.number_of_edges() == 24
    assert nx.is_connected(g)
    assert sum(dict(g.degree()).values()) == 48
    for a, b, data in g.edges(data=True):
        lo, hi = sorted((a, b))
        assert apply_move(lo, *data["move"]) == hi


def test_actions():
    assert len(ACTIONS) == 6 and len(set(ACTIONS)) == 6
    assert all(i != j and 0 <= i < 3 and 0 <= j < 3 for i, j in ACTIONS)


def test_legality_rules():
    # A full column accepts nothing; an empty column gives nothing; same column is no move.
    assert legal_moves((3, 1, 0)) == [(0, 1), (0, 2), (1, 2)]
    assert not is_legal_move((3, 1, 0), 1, 0)  # column 0 holds 3 boxes
    assert not is_legal_move((3, 1, 0), 2, 1)  # column 2 is empty
    assert not is_legal_move((2, 2, 0), 0, 0)
    assert is_legal_move((2, 2, 0), 0, 2)  # onto the ground of an empty column
    assert apply_move((2, 2, 0), 0, 2) == (1, 2, 1)
    assert apply_move((2, 1, 1), 1, 0) == (3, 0, 1)
    for s in STATES:
        for i, j in ACTIONS:
            assert is_legal_move(s, i, j) == (s[i] > 0 and s[j] < 3)
    with pytest.raises(ValueError, match="illegal"):
        apply_move((3, 1, 0), 2, 0)
    with pytest.raises(ValueError, match="from_col"):
        is_legal_move((3, 1, 0), 3, 0)


@pytest.mark.parametrize("bad", [(1, 1, 1), (4, 0, 0), (2, 2), (1.5, 1.5, 1), "abc", (-1, 2, 3)])
def test_invalid_states_rejected(bad):
    with pytest.raises(ValueError, match="state"):
        validate_state(bad)


def test_plan_to_actions_rejects_jumps():
    with pytest.raises(ValueError, match="not one legal"):
        plan_to_actions([(3, 1, 0), (1, 1, 2)])


# ---------------------------------------------------------------------------- env


def test_env_step_semantics():
    env = BoxStackingEnv()
    obs, info = env.reset(seed=0, options={"state": (3, 1, 0), "goal_state": (0, 1, 3)})
    assert obs["state"].dtype == np.int64 and obs["state"].tolist() == [3, 1, 0]
    assert obs["goal_state"].tolist() == [0, 1, 3]
    assert info["state"] == (3, 1, 0) and info["goal_state"] == (0, 1, 3)
    # Illegal: column 0 is full.
    obs, r, term, trunc, info = env.step(ACTIONS.index((1, 0)))
    assert info["legal"] is False and info["state"] == (3, 1, 0) and r == 0.0
    assert not term and not trunc and info["move"] == (1, 0)
    # Legal.
    obs, r, term, trunc, info = env.step(ACTIONS.index((0, 2)))
    assert info["legal"] is True and info["state"] == (2, 1, 1)
    assert obs["state"].tolist() == [2, 1, 1] and r == 0.0 and not term


def test_env_executes_shortest_plan_to_goal():
    g = state_graph()
    env = BoxStackingEnv()
    for start, goal in [((3, 1, 0), (0, 1, 3)), ((2, 2, 0), (0, 3, 1)), ((1, 0, 3), (3, 0, 1))]:
        env.reset(seed=1, options={"state": start, "goal_state": goal})
        path = nx.shortest_path(g, start, goal)
        actions = plan_to_actions(path)
        for k, a in enumerate(actions):
            _, r, term, _, info = env.step(a)
            assert info["legal"] and info["state"] == path[k + 1]
            assert term == (k == len(actions) - 1)
            assert r == (1.0 if term else 0.0)


def test_env_reset_sampling_and_truncation():
    env = BoxStackingEnv(max_steps=3)
    seen = set()
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        assert info["state"] != info["goal_state"]
        seen.add(info["state"])
    assert len(seen) > 6
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    assert a["state"].tolist() == b["state"].tolist()
    env.reset(seed=0, options={"state": (3, 1, 0), "goal_state": (0, 1, 3)})
    illegal = ACTIONS.index((2, 0))
    flags = [env.step(illegal)[3] for _ in range(3)]
    assert flags == [False, False, True]
    fixed = BoxStackingEnv(goal_state=(2, 1, 1), start_state=(3, 1, 0))
    _, info = fixed.reset(seed=3)
    assert info["state"] == (3, 1, 0) and info["goal_state"] == (2, 1, 1)


def test_max_steps_above_50_is_the_episode_length_everywhere():
    """The id used to register a 50-step TimeLimit, which cut max_steps=100 at 50 in gym.make
    and make_env; the env truncates by its own max_steps (default 50) now."""
    from trl_staterep.envs import make_env

    illegal = ACTIONS.index((2, 0))  # column 2 is empty in (3, 1, 0): the state never changes
    options = {"state": (3, 1, 0), "goal_state": (0, 1, 3)}
    for max_steps, length in ((None, 50), (100, 100), (10, 10)):
        kwargs = {} if max_steps is None else {"max_steps": max_steps}
        env = gym.make("trl_staterep/BoxStacking-v0", **kwargs)
        env.reset(seed=0, options=options)
        steps = 1
        while not env.step(illegal)[3]:
            steps += 1
        assert steps == length, (max_steps, steps)
        env.close()
    assert BoxStackingEnv().max_steps == 50 and BoxStackingEnv(max_steps=None).max_steps is None
    torchrl_env = make_env("BoxStacking", max_steps=100)
    td = torchrl_env.rollout(200, break_when_any_done=True)
    assert td.shape[-1] <= 100 and (td.shape[-1] == 100 or td["next", "terminated"].any())
    torchrl_env.close()


def test_rendering_draws_no_task_numbers_and_a_seed_gives_the_same_frames():
    """TorchRL's from_pixels renders every step: with the nuisance on the task's generator,
    a pixel run and a state run of one seed got different starts and goals from the second
    episode on."""

    def episodes(render: bool, obs_mode: str = "state"):
        env = BoxStackingEnv(render_mode="rgb_array", image_size=8, obs_mode=obs_mode)
        tasks, frames = [], []
        _, info = env.reset(seed=0)
        for _ in range(5):
            tasks.append((info["state"], info["goal_state"]))
            for _ in range(3):
                env.step(0)
                if render:
                    frames.append(env.render())
            _, info = env.reset()  # no seed: the episode stream goes on
        env.close()
        return tasks, frames

    plain, _ = episodes(False)
    rendered, frames = episodes(True)
    pixels, _ = episodes(False, obs_mode="pixels")
    assert plain == rendered == pixels
    _, again = episodes(True)
    assert all(np.array_equal(a, b) for a, b in zip(frames, again, strict=True))
    assert not all(np.array_equal(frames[0], f) for f in frames[1:])  # fresh nuisance


@pytest.mark.parametrize("bad", [6, -1, 1.0, np.nan, "0", [0, 1], True, np.array([0.5])])
def test_env_rejects_bad_actions(bad):
    env = BoxStackingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_env_accepts_numpy_actions():
    env = BoxStackingEnv()
    env.reset(seed=0, options={"state": (3, 1, 0)})
    for a in (np.int64(1), np.array(1), np.array([1])):
        env.reset(options={"state": (3, 1, 0)})
        assert env.step(a)[4]["state"] == (2, 1, 1)


def test_env_bad_options():
    with pytest.raises(ValueError, match="obs_mode"):
        BoxStackingEnv(obs_mode="rgb")
    with pytest.raises(ValueError, match="render_mode"):
        BoxStackingEnv(render_mode="video")
    # flags take bools: shadows="no" used to turn shadows on
    with pytest.raises(ValueError, match="shadows must be a bool"):
        BoxStackingEnv(shadows="no")
    with pytest.raises(ValueError, match="shadows must be a bool"):
        BoxStackingEnv(shadows=1)
    with pytest.raises(ValueError, match="max_steps"):
        BoxStackingEnv(max_steps=True)
    with pytest.raises(ValueError, match="max_steps"):
        BoxStackingEnv(max_steps=2.0)
    with pytest.raises(ValueError, match="image_size"):
        BoxStackingEnv(image_size=2048)
    with pytest.raises(ValueError, match="image_size"):
        BoxStackingEnv(image_size=4)
    with pytest.raises(ValueError, match="view"):
        BoxStackingEnv(view="top")
    with pytest.raises(ValueError, match="max_steps"):
        BoxStackingEnv(max_steps=0)
    with pytest.raises(ValueError, match="goal_state"):
        BoxStackingEnv(goal_state=(2, 2, 2))
    env = BoxStackingEnv()
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"goal": (3, 1, 0)})


def test_env_pixels_and_check_env():
    from gymnasium.utils.env_checker import check_env

    env = BoxStackingEnv(render_mode="rgb_array", image_size=32, view="left", obs_mode="pixels")
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (32, 32, 3) and obs["pixels"].dtype == np.uint8
    img = env.render()
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    # Every render draws new nuisance.
    assert not np.array_equal(img, env.render())
    assert env.render_goal().shape == (32, 32, 3)
    env.close()
    made = gym.make("trl_staterep/BoxStacking-v0", render_mode="rgb_array", image_size=32)
    check_env(made.unwrapped)
    made.close()


def test_torchrl_gymenv_and_make_env():
    from torchrl.envs import GymEnv, SerialEnv
    from torchrl.envs.utils import check_env_specs

    from trl_staterep.envs import make_env

    env = GymEnv("trl_staterep/BoxStacking-v0", from_pixels=True, pixels_only=False, image_size=32)
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "pixels"].shape == (4, 32, 32, 3)
    assert td["next", "pixels"].dtype == torch.uint8
    # TorchRL renames our "state" key to "observation".
    assert td["next", "observation"].shape == (4, 3)
    assert (td["next", "observation"].sum(-1) == 4).all()
    env.close()
    # vector=False: the SerialEnv form (the default SyncVectorGymEnv is checked against it in
    # tests/test_batched_env_threads.py)
    batched = make_env("BoxStacking", image_size=32, num_workers=2, parallel=False, vector=False)
    assert isinstance(batched, SerialEnv)
    check_env_specs(batched)
    batched.set_seed(0)
    td = batched.rollout(3, break_when_any_done=False)
    assert td["next", "pixels"].shape == (2, 3, 32, 32, 3)
    batched.close()


# ---------------------------------------------------------------------------- renderer


@pytest.fixture(scope="module")
def renderer():
    r = BoxStackingRenderer(image_size=32)
    yield r
    r.close()


@pytest.mark.parametrize("view", ["front", "left", "right", 0, 1, 2])
def test_render_shape_dtype(renderer, view):
    img = renderer.render((2, 1, 1), view, np.random.default_rng(0))
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame


def test_render_128():
    r = BoxStackingRenderer(image_size=128)
    img = r.render((0, 1, 3), "right", 0)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    r.close()


def test_render_nuisance_views_determinism(renderer):
    a = renderer.render((3, 1, 0), "front", np.random.default_rng(0))
    b = renderer.render((3, 1, 0), "front", np.random.default_rng(1))
    assert not np.array_equal(a, b)
    again = renderer.render((3, 1, 0), "front", np.random.default_rng(0))
    assert np.array_equal(a, again)
    nz = renderer.sample_nuisance(7)
    views = [
        renderer.render((3, 1, 0), v, nuisance=nz).astype(float) for v in ("front", "left", "right")
    ]
    for x, y in itertools.combinations(views, 2):
        assert np.abs(x - y).mean() > 5
    other = renderer.render((1, 3, 0), "front", nuisance=nz)
    assert not np.array_equal(a, other)


def test_nuisance_ranges(renderer):
    rng = np.random.default_rng(0)
    offs = np.stack([renderer.sample_nuisance(rng).offsets for _ in range(200)])
    assert offs.shape == (200, 4, 2)
    assert np.abs(offs).max() <= 0.17 and np.abs(offs).max() > 0.15
    nz = renderer.sample_nuisance(rng)
    assert np.isclose(np.linalg.norm(nz.light_direction), 1.0) and nz.light_direction[2] > 0


def test_render_geometry_mirror_symmetry():
    # With no position noise and a light in the symmetry plane, the front camera sees
    # (3, 1, 0) as the mirror image of (0, 1, 3), and the left view of a state mirrors the
    # right view of the reversed state: the columns are placed and ordered as documented.
    r = BoxStackingRenderer(image_size=48, position_noise=0.0)
    nz = r.sample_nuisance(0)
    nz.light_direction = np.array([0.0, -0.5, 0.8]) / np.linalg.norm([0.0, -0.5, 0.8])

    def img(s, v):
        return r.render(s, v, nuisance=nz).astype(float)

    mirror = np.abs(img((3, 1, 0), "front") - img((0, 1, 3), "front")[:, ::-1]).mean()
    plain = np.abs(img((3, 1, 0), "front") - img((0, 1, 3), "front")).mean()
    assert mirror < 0.4 * plain
    mirror = np.abs(img((3, 1, 0), "left") - img((0, 1, 3), "right")[:, ::-1]).mean()
    plain = np.abs(img((3, 1, 0), "left") - img((0, 1, 3), "right")).mean()
    assert mirror < 0.4 * plain
    r.close()


def test_render_batch_and_errors(renderer):
    states = [(3, 1, 0), (0, 1, 3), (2, 2, 0)]
    out = np.zeros((3, 32, 32, 3), np.uint8)
    got = renderer.render_batch(states, ["front", 1, "right"], rng=3, out=out)
    assert got is out and out.any()
    again = renderer.render_batch(np.asarray(states), ["front", 1, "right"], rng=3)
    assert np.array_equal(out, again)
    with pytest.raises(ValueError, match="views"):
        renderer.render_batch(states, ["front", "left"], rng=0)
    with pytest.raises(ValueError, match="view"):
        renderer.render((3, 1, 0), "top")
    with pytest.raises(ValueError, match="state"):
        renderer.render((3, 3, 0), "front")
    with pytest.raises(ValueError, match="rng"):
        renderer.render((3, 1, 0), "front", rng="seed")
    with pytest.raises(ValueError, match="image_size"):
        BoxStackingRenderer(image_size="64")
    with pytest.raises(ValueError, match="position_noise"):
        BoxStackingRenderer(image_size=32, position_noise=0.3)


# ---------------------------------------------------------------------------- datasets


def _check_pairs(td, variant):
    a = td["action"].bool()
    s1, s2 = td["state1"], td["state2"]
    assert ((s1.sum(-1) == 4) & (s2.sum(-1) == 4)).all()
    for x, y, flag, mv in zip(
        s1.tolist(), s2.tolist(), a.tolist(), td["move"].tolist(), strict=True
    ):
        if flag:
            assert move_between(x, y) == tuple(mv)
        else:
            assert x == y and mv == [-1, -1]
    v1, v2 = td["view1"], td["view2"]
    if variant == "D_m":
        assert (v1 != v2).all()
        assert set(v1.tolist()) == {0, 1, 2}
    else:
        want = {"D_f": 0, "D_l": 1, "D_r": 2}[variant]
        assert (v1 == want).all() and (v2 == want).all()
    # No two images of a pair are equal: nuisance differs even for the same state.
    diff = (td["image1"].float() - td["image2"].float()).abs().flatten(1).mean(1)
    assert (diff > 0).all()


@pytest.mark.parametrize("variant", ["D_f", "D_l", "D_r", "D_m"])
def test_dataset_in_memory(variant):
    td = make_box_stacking_dataset(variant, n_pairs=40, seed=0, image_size=16, progress=False)
    assert td.batch_size == (40,)
    assert td["image1"].shape == (40, 16, 16, 3) and td["image1"].dtype == torch.uint8
    for key in ("action", "state1", "state2", "view1", "view2", "move"):
        assert td[key].dtype == torch.int64
    assert int(td["action"].sum()) == default_n_action_pairs(40) == 26
    _check_pairs(td, variant)


def test_dataset_proportions_and_sizes():
    assert default_n_action_pairs(2500) == 1598
    td = make_box_stacking_dataset(
        "D_f", n_pairs=10, n_action_pairs=10, image_size=16, progress=False
    )
    assert int(td["action"].sum()) == 10
    td = make_box_stacking_dataset(
        "D_f", n_pairs=3, n_action_pairs=0, image_size=16, progress=False
    )
    assert int(td["action"].sum()) == 0


def test_dataset_action_pairs_cover_moves():
    # Pair structure does not depend on the image size: draw many pairs cheaply at 8 px.
    td = make_box_stacking_dataset("D_f", n_pairs=600, image_size=8, progress=False)
    a = td["action"].bool()
    starts = {tuple(s) for s in td["state1"][a].tolist()}
    edges = {
        tuple(sorted((tuple(x), tuple(y))))
        for x, y in zip(td["state1"][a].tolist(), td["state2"][a].tolist(), strict=True)
    }
    assert starts == set(STATES)
    assert edges == set(enumerate_transitions())


def test_dataset_determinism_holdout_and_chunking():
    kw = {"n_pairs": 12, "image_size": 16, "progress": False}
    a = make_box_stacking_dataset("D_m", seed=3, chunk_size=5, **kw)
    b = make_box_stacking_dataset("D_m", seed=3, chunk_size=128, **kw)
    assert (a == b).all()
    h = make_box_stacking_holdout("D_m", seed=3, **kw)
    assert not torch.equal(a["image1"], h["image1"])
    assert int(h["action"].sum()) == int(a["action"].sum())
    c = make_box_stacking_dataset("D_m", seed=4, **kw)
    assert not torch.equal(a["image1"], c["image1"])


def test_dataset_is_written_into_an_existing_empty_folder(tmp_path):
    # An empty folder (made by hand, or a tmp dir) is not "data in the way": no overwrite
    # needed, and the pairs are the in-memory dataset's.
    out = tmp_path / "empty"
    out.mkdir()
    td = make_box_stacking_dataset(
        "D_f", n_pairs=3, seed=2, image_size=16, path=out, progress=False
    )
    ref = make_box_stacking_dataset("D_f", n_pairs=3, seed=2, image_size=16, progress=False)
    assert (td == ref).all() and (load_box_stacking_dataset(out) == ref).all()


def test_dataset_memmap_roundtrip(tmp_path):
    out = tmp_path / "box_D_r"
    td = make_box_stacking_dataset(
        "D_r", n_pairs=9, seed=1, image_size=16, path=out, chunk_size=4, progress=False
    )
    on_disk = json.loads((out / INFO_FILE).read_text())  # the one dataset sidecar
    assert on_disk["format"] == "trl_staterep.dataset" and on_disk["complete"] is True
    info = on_disk["metadata"]
    assert info["kind"] == "box_stacking_pairs" and "complete" not in info
    assert info["variant"] == "D_r" and info["n_pairs"] == 9
    assert info["image_size"] == 16 and info["seed"] == 1 and info["views"]["right"] == 2
    assert box_stacking_dataset_info(out) == {**info, "complete": True}
    loaded = load_box_stacking_dataset(out)
    from tensordict import MemoryMappedTensor

    assert all(isinstance(v, MemoryMappedTensor) for v in loaded.values())
    assert (loaded == td).all()
    ref = make_box_stacking_dataset("D_r", n_pairs=9, seed=1, image_size=16, progress=False)
    assert (loaded == ref).all()
    _check_pairs(loaded, "D_r")
    with pytest.raises(FileExistsError, match="overwrite"):
        make_box_stacking_dataset("D_r", n_pairs=9, image_size=16, path=out, progress=False)
    again = make_box_stacking_dataset(
        "D_f", n_pairs=5, image_size=16, path=out, overwrite=True, progress=False
    )
    assert again.batch_size == (5,)
    # An interrupted generation is refused at load time.
    info = json.loads((out / INFO_FILE).read_text())
    info["complete"] = False
    (out / INFO_FILE).write_text(json.dumps(info))
    with pytest.raises(ValueError, match="incomplete"):
        load_box_stacking_dataset(out)
    # A non-empty folder that holds no dataset is never deleted.
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="refusing"):
        make_box_stacking_dataset(
            "D_f", n_pairs=2, image_size=16, path=foreign, overwrite=True, progress=False
        )
    assert (foreign / "notes.txt").exists()
    with pytest.raises(FileNotFoundError):
        load_box_stacking_dataset(tmp_path / "missing")


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"variant": "D_x"}, "variant"),
        ({"n_pairs": 0}, "n_pairs"),
        ({"n_pairs": 2.5}, "n_pairs"),
        ({"n_pairs": 5, "n_action_pairs": 6}, "n_action_pairs"),
        ({"n_action_pairs": -1}, "n_action_pairs"),
        ({"image_size": 4}, "image_size"),
        ({"image_size": 100000}, "image_size"),
        ({"seed": -1}, "seed"),
        ({"split": "test"}, "split"),
        ({"chunk_size": 0}, "chunk_size"),
    ],
)
def test_dataset_bad_input(kwargs, name):
    args = {"variant": "D_f", "n_pairs": 4, "image_size": 16, "progress": False, **kwargs}
    with pytest.raises(ValueError, match=name):
        make_box_stacking_dataset(**args)


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(
        [
            "--variant",
            "D_m",
            "--n-pairs",
            "6",
            "--image-size",
            "16",
            "--out",
            str(out),
            "--holdout",
            "--no-progress",
        ]
    )
    assert rc == 0 and "wrote 6 pairs" in capsys.readouterr().out
    info = box_stacking_dataset_info(out)
    assert info["split"] == "holdout" and info["variant"] == "D_m"
    rc = main(["--variant", "D_m", "--n-pairs", "0", "--out", str(tmp_path / "bad")])
    assert rc == 2 and "n_pairs" in capsys.readouterr().err


ROOT = str(Path(__file__).resolve().parents[1])


def test_python_dash_m(tmp_path):
    out = tmp_path / "m"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "trl_staterep.data.box_stacking",
            "--variant",
            "D_f",
            "--n-pairs",
            "3",
            "--image-size",
            "8",
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        # This checkout's trl_staterep, not whichever one is installed.
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])),
        },
    )
    assert proc.returncode == 0, proc.stderr
    assert load_box_stacking_dataset(out).batch_size == (3,)
