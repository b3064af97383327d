"""recipes/linearised.py: config checks, the RL env of each reward, and the quick preset end to end."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "linearised.py"
CONFIG_DIR = ROOT / "recipes" / "configs" / "linearised"


def _recipe():
    if "linearised_recipe" in sys.modules:
        return sys.modules["linearised_recipe"]
    spec = importlib.util.spec_from_file_location("linearised_recipe", RECIPE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["linearised_recipe"] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return compose(config_name="config", overrides=overrides)


def test_configs_compose_and_bad_choices_are_refused():
    rec = _recipe()
    cfg = _compose([])
    rec.check_config(cfg)
    assert list(cfg.sweep.latent_dims) == [2, 4, 5, 6, 8, 12, 16] and len(cfg.sweep.seeds) >= 3
    assert list(cfg.rl.rewards) == list(rec.REWARDS) and len(cfg.rl.seeds) >= 3
    # The default run measures item 2 where its target is met: 64 px, image models 3000 steps.
    assert cfg.data.image_size == 64 and cfg.train.steps_pixels == 3000
    quick = _compose(["preset=quick"])
    rec.check_config(quick)
    assert quick.data.train_trajectories < cfg.data.train_trajectories
    # The quick preset keeps its own small sizes whatever the defaults are (<= 5 min).
    assert quick.data.image_size == 16 and quick.train.steps_pixels <= 100
    pm64 = _compose(["preset=pointmass64"])
    rec.check_config(pm64)
    assert pm64.data.image_size == 64 and pm64.train.steps_pixels == 3000
    assert list(pm64.stages) == ["data", "progress", "report"]
    with pytest.raises(ValueError, match="stages"):
        rec.check_config(_compose(["stages=[data,fly]"]))
    with pytest.raises(ValueError, match="rl.rewards"):
        rec.check_config(_compose(["rl.rewards=[sparse,shiny]"]))
    for bad in ("sparse+shiny", "latent_potential+sparse", "sparse+dense"):
        with pytest.raises(ValueError, match="rl.rewards: reward"):
            rec.check_config(_compose([f"rl.rewards=[{bad}]"]))
    with pytest.raises(ValueError, match="rl.policy_input"):
        rec.check_config(_compose(["rl.policy_input=pixels"]))
    with pytest.raises(ValueError, match="rl.num_envs"):
        rec.check_config(_compose(["rl.num_envs=0"]))
    with pytest.raises(ValueError, match="rl.push_target"):
        rec.check_config(_compose(["rl.push_target=side"]))
    rl = _compose(["preset=rl"])
    rec.check_config(rl)
    assert rl.rl.ppo.total_frames == 150000 and list(rl.rl.rewards) == list(rec.REWARDS)
    with pytest.raises(ValueError, match="plans.trajectories"):
        rec.check_config(_compose(["plans.trajectories=0"]))


def test_model_names_and_core_models():
    rec = _recipe()
    spec = rec.ModelSpec("pixels", "linearised", 64, "slerp", 2)
    assert spec.name == "pixels-lin-lat64-slerp-seed2" and spec.key == "pixels"
    core = rec.core_models(_compose([]))
    assert core["lin_pixels"].latent == 64 and core["vae_state"].loss == "vae"
    assert core["lin_state"].input == core["vae_state"].input == "state"


class _MeanColour(nn.Module):
    """A fixed 'encoder': the mean colour of an image (3-D latent)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean((-2, -1))


def test_parse_reward_and_labels():
    rec = _recipe()
    assert rec.parse_reward("push") == ("push", None)
    assert rec.parse_reward("sparse+latent_distance") == ("sparse", "latent_distance")
    assert rec.reward_label("sparse+latent_potential") == "sparse + latent, potential-based"
    for name in rec.REWARDS:
        rec.reward_label(name)
    with pytest.raises(ValueError, match="expected one of"):
        rec.parse_reward("latent_potential+latent_distance")


@pytest.mark.parametrize("reward", ["latent_potential", "latent_distance", "sparse", "dense"])
def test_reward_env_factory_rewards(reward):
    rec = _recipe()
    env = rec.RewardEnvFactory(reward, _MeanColour(), image_size=16, max_steps=6)()
    td = env.rollout(6, break_when_any_done=False)
    assert td[rec.POLICY_KEY].shape == (6, 10)
    torch.testing.assert_close(td[rec.POLICY_KEY][:, 8:], td["desired_goal"])
    r = td["next", "reward"].squeeze(-1)
    if reward.startswith("latent"):
        d = td["next", "latent_distance"].squeeze(-1)
        if reward == "latent_potential":
            d_prev = torch.cat([td["latent_distance"][:1].squeeze(-1), d[:-1]])
            torch.testing.assert_close(r, d_prev - d)
        else:
            torch.testing.assert_close(r, -d)
    elif reward == "sparse":
        assert set(r.tolist()) <= {0.0, -1.0}
    with pytest.raises(ValueError, match="reward"):
        rec.RewardEnvFactory("shiny", _MeanColour(), 16, 6)


def test_rl_potential_gamma_reaches_the_shaping_and_is_checked():
    """rl.potential_gamma (default 1: d_t - d_{t+1}, the recorded rows) is the
    LatentDistanceReward's gamma: set it to PPO's discount for a policy-invariant shaping."""
    rec = _recipe()
    assert _compose([]).rl.potential_gamma == 1.0
    cfg = _compose(["rl.potential_gamma=${rl.ppo.gamma}", "rl.reward_model=state", "rl.num_envs=2"])
    rec.check_config(cfg)
    env = rec.reward_env_factory(cfg, "latent_potential", nn.Identity())()
    td = env.rollout(6, break_when_any_done=False)
    d_t, d_next = td["latent_distance"], td["next", "latent_distance"]
    assert td.shape == (2, 6) and not torch.allclose(d_next, torch.zeros_like(d_next))
    torch.testing.assert_close(td["next", "reward"], d_t - 0.99 * d_next)
    with pytest.raises(ValueError, match="rl.potential_gamma"):
        rec.check_config(_compose(["rl.potential_gamma=1.5"]))


@pytest.mark.parametrize("num_envs", [1, 3])
def test_added_latent_term_and_push_shaping(num_envs):
    rec = _recipe()
    kw = dict(image_size=16, max_steps=6, reward_input="state", pixels=False, num_envs=num_envs)
    env = rec.RewardEnvFactory(
        "sparse+latent_potential", nn.Identity(), added_scale=0.5, policy_input="relative", **kw
    )()
    td = env.rollout(6, break_when_any_done=False)
    assert td[rec.POLICY_KEY].shape[-1] == 14 and "pixels" not in td.keys()
    obs, goal = td["observation"], td["desired_goal"]
    torch.testing.assert_close(td["relative"][..., :2], obs[..., 4:6] - obs[..., :2])
    torch.testing.assert_close(td["relative"][..., 2:], goal - obs[..., 4:6])
    d = td["next", "latent_distance"].squeeze(-1)
    d_prev = td["latent_distance"].squeeze(-1)
    sparse = td["next", "reward"].squeeze(-1) - 0.5 * (d_prev - d)
    assert set(sparse.round(decimals=4).flatten().tolist()) <= {0.0, -1.0}
    torch.testing.assert_close(td["next", "latent_reward"].squeeze(-1), 0.5 * (d_prev - d))

    for target in ("block", "behind"):
        push = rec.RewardEnvFactory(
            "push", nn.Identity(), push_approach=2.0, push_bonus=0.0, push_target=target, **kw
        )()
        td = push.rollout(6, break_when_any_done=False)
        goal = td["desired_goal"]

        def gap(s, target=target, goal=goal):
            block, mass = s[..., 4:6], s[..., :2]
            if target == "block":
                return ((block - mass).norm(dim=-1) - 0.55).clamp_min(0.0)
            u = goal - block
            u = u / u.norm(dim=-1, keepdim=True)
            return (block - 0.55 * u - mass).norm(dim=-1)

        def dist(s, goal=goal):
            return (s[..., 4:6] - goal).abs().sum(-1)

        s0, s1 = td["observation"], td["next", "observation"]
        expect = (dist(s0) - dist(s1)) + 2.0 * (gap(s0) - gap(s1))
        torch.testing.assert_close(td["next", "reward"].squeeze(-1), expect, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="rl.push_target"):
        rec.RewardEnvFactory("push", nn.Identity(), 16, 6, push_target="side")


def test_state_latent_reward_measures_the_distance_to_the_goal_state():
    rec = _recipe()
    env = rec.RewardEnvFactory(
        "latent_distance", nn.Identity(), image_size=16, max_steps=4, reward_input="state"
    )()
    td = env.rollout(4, break_when_any_done=False)
    goal = td["goal_state"][0]
    # Block on the goal, both at rest: the goal state agrees with the goal the env reports.
    torch.testing.assert_close(goal[4:6], td["desired_goal"][0])
    assert goal[[2, 3, 6, 7]].abs().sum() == 0
    d = (td["next", "observation"] - goal).norm(dim=-1)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), -d)
    res = rec.run_episodes(env, _ZeroPolicy(), nn.Identity(), 1, seed=0, reward_input="state")
    assert res["summary"]["episodes"] == 1


class _ZeroPolicy(nn.Module):
    def forward(self, td):
        td["action"] = torch.zeros(2)
        return td


def test_run_episodes_measures_true_and_latent_progress():
    from torchrl.envs.utils import RandomPolicy

    rec = _recipe()
    env = rec.RewardEnvFactory("sparse", _MeanColour(), image_size=16, max_steps=5)()
    res = rec.run_episodes(
        env, RandomPolicy(env.action_spec), _MeanColour(), 3, seed=0, keep_frames=1
    )
    s = res["summary"]
    assert s["episodes"] == 3 and s["length_mean"] == 5.0 and s["success_rate"] == 0.0
    # Sparse reward: -1 per step without success.
    assert s["return_mean"] == -5.0
    frames, goal, *_ = res["frames"][0]
    assert frames.shape == (6, 16, 16, 3) and goal.shape == (16, 16, 3)


def test_report_stage_alone_rerenders_the_stored_stages(tmp_path):
    """stages=[report] writes the report of the stages a run folder holds; with none it says so."""
    rec = _recipe()
    cfg = _compose(["stages=[report]", "logger.backends=[csv]"])
    with pytest.raises(ValueError, match=r"stages=\[report\] re-renders .* holds no stage results"):
        rec.run(cfg, tmp_path / "empty")
    assert not (tmp_path / "empty").exists()
    run_dir = tmp_path / "run"
    (run_dir / "stages").mkdir(parents=True)
    data = {"train": {"trajectories": 3, "frames": 30, "length_mean": 10.0, "seeds": [0, 2]}}
    (run_dir / "stages" / "data.json").write_text(json.dumps({"result": data, "time_s": 1.5}))
    summary = rec.run(cfg, run_dir)
    assert summary["results"] == {"data": data} and summary["stage_times"] == {"data": 1.5}
    assert "| train | 3 | 30 | 10.0 | 0-2 |" in (run_dir / "report.md").read_text()


def quick_preset_command(tmp_path, *overrides: str):
    """The recipe's ``preset=quick`` command line in ``tmp_path/run``, and that run dir."""
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(RECIPE),
        "preset=quick",
        f"data.root={tmp_path / 'datasets'}",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]
    return cmd, run_dir


def run_quick_preset(tmp_path, *overrides: str):
    """Run ``preset=quick`` with ``overrides`` (asserting it succeeds); return the run dir."""
    cmd, run_dir = quick_preset_command(tmp_path, *overrides)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    return run_dir


@pytest.mark.slow
def test_quick_preset_end_to_end_and_resume(tmp_path):
    """The real entry point with preset=quick: every stage, figure and table; then a resume."""
    cmd, run_dir = quick_preset_command(tmp_path)
    # A kill after the sweep: only the first stages ran.
    first = subprocess.run(
        [*cmd, "stages=[data,sweep]"], capture_output=True, text=True, timeout=600, cwd=tmp_path
    )
    assert first.returncode == 0, first.stderr[-3000:]
    sweep_json = run_dir / "stages" / "sweep.json"
    stamp = sweep_json.stat().st_mtime_ns
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    print(f"quick preset after the sweep: {time.perf_counter() - t0:.0f} s")
    assert "[sweep] done before" in out.stdout and sweep_json.stat().st_mtime_ns == stamp
    summary = json.loads((run_dir / "summary.json").read_text())
    res = summary["results"]
    assert set(res) == {"data", "sweep", "models", "progress", "interpolation", "plans", "rl"}
    assert [r["latent"] for r in res["sweep"]["table"]] == [2, 5]
    assert all(r["seeds"] == 2 for r in res["sweep"]["table"])
    prog = res["progress"]["models"]
    assert {"pixel distance", "true positions"} <= set(prog)
    assert all(-1.0 <= v["spearman_mean"] <= 1.0 for v in prog.values())
    plans = {r["plan"]: r for r in res["plans"]["table"]}
    assert plans["expert (true states)"]["mass_error"] == 0.0
    # Each object is scored where it is found: on the quick preset's 16 px frames the block is
    # found in nearly every real frame and the sub-pixel mass in about half of them.
    located = plans["expert frames, objects located in the image"]
    assert located["block_found"] > 0.9 and 0.0 < located["mass_found"] <= 1.0
    assert 0.0 < located["contact_checked_fraction"] <= 1.0
    image_rows = [r for name, r in plans.items() if "decoded images" in name]
    assert len(image_rows) == 2
    assert all(0.0 <= r["mass_found"] <= 1.0 and 0.0 <= r["block_found"] <= 1.0 for r in image_rows)
    assert plans["lerp in state space"]["without_contact_fraction"] > 0.3
    rl = {r["reward"]: r for r in res["rl"]["table"]}
    assert set(rl) == set(_recipe().REWARDS)
    assert rl["sparse"]["return_mean"] < 0 and rl["sparse+latent_distance"]["return_mean"] < 0
    report = (run_dir / "report.md").read_text()
    assert "| mass found | block found |" in report
    for heading in ("Dimension sweep", "Progress", "lerp vs slerp", "Plan quality", "PPO"):
        assert heading in report
    media = {p.name for p in (run_dir / "media").glob("*.png")}
    for name in (
        "dimension_sweep",
        "progress_curves",
        "latent_norms",
        "plan_strip_0",
        "rl_curves",
        "rl_latent_vs_true",
        "rl_episode_sparse_seed0_0",
    ):
        assert f"linearised_{name}.png" in media
    assert list((run_dir / "wandb").glob("offline-run-*"))
    # Everything finished: a second run reads every stage back and trains nothing.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "[models] state" not in again.stdout and "[rl] sparse seed" not in again.stdout


def test_kuka_preset_model_names_and_view_checks():
    rec = _recipe()
    cfg = _compose(["preset=kuka"])
    rec.check_config(cfg)
    assert list(cfg.stages) == ["kuka", "report"]
    assert list(cfg.kuka.views) == ["left_shoulder", "right_shoulder", "gripper"]
    # Part 1's model names (and so its run folders) are unchanged; Kuka models are prefixed.
    assert rec.ModelSpec("pixels", "linearised", 64).name == "pixels-lin-lat64-lerp-seed0"
    specs = rec.kuka_models(cfg)
    assert specs["lin"].name == "kuka-pixels-lin-lat64-lerp-seed0"
    assert specs["vae"].loss == "vae" and specs["vae"].task == "kuka"
    for views in ("[left_shoulder,wrist]", "[gripper,gripper]", "[]"):
        with pytest.raises(ValueError, match="kuka.views"):
            rec.check_config(_compose(["preset=kuka", f"kuka.views={views}"]))


def test_padded_trajectories_mark_a_prefix():
    rec = _recipe()
    frames = [
        torch.full((3, 4, 4, 3), 7, dtype=torch.uint8),
        torch.ones(5, 4, 4, 3, dtype=torch.uint8),
    ]
    states = [torch.zeros(3, 3), torch.ones(5, 3)]
    td = rec.padded_trajectories(frames, states)
    assert td["pixels"].shape == (2, 5, 4, 4, 3) and td["length"].tolist() == [3, 5]
    assert td["mask"].tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert td["pixels"][0, :3].eq(7).all() and td["pixels"][0, 3:].eq(0).all()
    from trl_staterep.training import WindowData

    batch = next(
        WindowData(td, "pixels", batch_size=4, num_intermediate=1, endpoint_window=1).batches(0)
    )
    assert batch["intermediate"].shape == (4, 1, 3, 4, 4)


@pytest.mark.slow
def test_kuka_stage_end_to_end(tmp_path):
    """preset=kuka at toy sizes: scripted grasps from three cameras, both models, per-view tables."""
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(RECIPE),
        "preset=kuka",
        f"kuka.root={tmp_path / 'data'}",
        f"hydra.run.dir={run_dir}",
        "kuka.train_episodes=3",
        "kuka.test_episodes=2",
        "kuka.steps=4",
        "kuka.image_size=16",
        "kuka.num_objects=1",
        "kuka.strips=1",
        "logger.backends=[csv]",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads((run_dir / "summary.json").read_text())["results"]["kuka"]
    assert [r["view"] for r in res["table"]] == ["left_shoulder", "right_shoulder", "gripper"]
    for row in res["table"]:
        assert row["episodes"] == 2
        for name in ("lin", "vae", "pixel distance"):
            assert -1.0 <= row[f"{name}_spearman"] <= 1.0
        assert row["lin_plan_mse"] > 0 and row["vae_plan_mse"] > 0
    assert res["data"]["train"]["episodes"] == 3 and res["data"]["test"]["episodes"] == 2
    media = {p.name for p in (run_dir / "media").glob("*.png")}
    assert {"linearised_kuka_progress_curves.png", "linearised_kuka_plan_strip_0.png"} <= media
    assert "KukaGrasp from three cameras" in (run_dir / "report.md").read_text()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0 and "[kuka] done before" in again.stdout


def _tiny(tmp_path, *overrides: str):
    """The smallest run of the data and sweep stages (``preset=quick``, one 2-step model)."""
    return _compose(
        [
            "preset=quick",
            "logger=none",
            f"data.root={tmp_path / 'datasets'}",
            "stages=[data,sweep,report]",
            "sweep.latent_dims=[2]",
            "sweep.seeds=[0]",
            "train.steps_state=2",
            *overrides,
        ]
    )


def test_rerun_with_other_settings_is_refused_and_the_same_settings_reuse(tmp_path, capsys):
    """A run folder holds one study: stages, models and cells record their settings; a rerun
    with other values is refused before any stage runs, naming them; the same values reuse."""
    rec = _recipe()
    run_dir = tmp_path / "run"
    hydra_cfg = run_dir / ".hydra" / "config.yaml"  # as Hydra writes it before run()
    hydra_cfg.parent.mkdir(parents=True)
    hydra_cfg.write_text("train:\n  steps_state: 2\n")
    first = rec.run(_tiny(tmp_path), run_dir)
    stored = json.loads((run_dir / "stages" / "sweep.json").read_text())
    assert stored["settings"]["train.steps_state"] == 2
    assert "data.root" not in stored["settings"]  # where the data lives changes no number
    model = json.loads(
        (run_dir / "models" / "state-lin-lat2-lerp-seed0" / "model.json").read_text()
    )
    assert model["settings"]["train.steps_state"] == 2
    stamp = (run_dir / "stages" / "sweep.json").stat().st_mtime_ns
    capsys.readouterr()
    hydra_cfg.write_text("train:\n  steps_state: 3\n")  # Hydra's rewrite for the refused call
    with pytest.raises(rec.SettingsMismatch, match=r"train\.steps_state: stored 2, requested 3"):
        rec.run(_tiny(tmp_path, "train.steps_state=3"), run_dir)
    assert hydra_cfg.read_text() == "train:\n  steps_state: 2\n"  # put back
    with pytest.raises(ValueError, match=r"stage data .*data\.train_trajectories: stored 24"):
        rec.run(_tiny(tmp_path, "data.train_trajectories=25"), run_dir)
    assert "[data]" not in capsys.readouterr().out  # refused before any stage
    assert (run_dir / "stages" / "sweep.json").stat().st_mtime_ns == stamp
    # A stage not run yet: its model, stored with other settings, is refused at the stage.
    (run_dir / "stages" / "sweep.json").unlink()
    with pytest.raises(rec.SettingsMismatch, match=r"sweep cell .*sweep\.eval_windows: stored 32"):
        rec.run(_tiny(tmp_path, "sweep.eval_windows=16"), run_dir)
    (run_dir / "stages" / "sweep_cells.json").unlink()
    with pytest.raises(rec.SettingsMismatch, match=r"model state-lin-lat2.*train\.lr: stored"):
        rec.run(_tiny(tmp_path, "train.lr=0.002"), run_dir)
    # The same settings: everything is reused (a resume), with the same numbers.
    again = rec.run(_tiny(tmp_path), run_dir)
    assert "[data] done before" in capsys.readouterr().out
    assert again["results"]["sweep"]["table"] == first["results"]["sweep"]["table"]
    # A stage file from before settings were recorded: reused, with a warning.
    data_json = run_dir / "stages" / "data.json"
    data_json.write_text(
        json.dumps({k: v for k, v in json.loads(data_json.read_text()).items() if k != "settings"})
    )
    with pytest.warns(UserWarning, match=r"stage data .* records no settings"):
        rec.run(_tiny(tmp_path), run_dir)


def test_report_states_the_rl_settings_the_stored_result_was_made_with():
    """The PPO line of report.md is the stored stage's, not this call's config."""
    rec = _recipe()
    cfg = _compose(["rl.ppo.total_frames=123"])
    results = {"rl": {"reward_model": "m", "table": [], "figures": {}, "strips": []}}
    meta = {"code": {}, "started": "-", "stage_times": {"rl": 1.0}}
    made = rec.select_settings(_compose(["rl.ppo.total_frames=800", "rl.num_envs=3"]), ("rl",))
    report = rec.report_markdown(cfg, results, {**meta, "stage_settings": {"rl": made}})
    assert "800 frames per run, 3 env copies" in report and "123" not in report
    # A result from before settings were stored: the config's, said to be so.
    old = rec.report_markdown(cfg, results, meta)
    assert "from this call's config" in old and "123 frames per run" in old


@pytest.mark.parametrize(
    "override, key",
    [
        ("rl.ppo.total_frames=0", "rl.ppo.total_frames"),
        ("latent.state=0", "latent.state"),
        ("train.lr=-1", "train.lr"),
        ("train.steps_state=-5", "train.steps_state"),
        ("sweep.latent_dims=[0]", "sweep.latent_dims"),
        ("rl.ppo.minibatch_size=500", "rl.ppo.minibatch_size"),
    ],
)
def test_sizes_the_stages_refuse_are_refused_before_the_data_stage(tmp_path, override, key):
    """check_config builds the stages' own PPOConfig, EncoderConfig and optimiser: what they
    refuse is refused before anything runs, with the config key named."""
    rec = _recipe()
    cfg = _compose(["preset=quick", "logger=none", f"data.root={tmp_path / 'datasets'}", override])
    with pytest.raises(ValueError, match=re.escape(key)):
        rec.run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists() and not (tmp_path / "datasets").exists()


@pytest.mark.parametrize(
    "override, key, value",
    [
        ("rl.seeds=0", "rl.seeds", [0]),
        ("sweep.seeds=0", "sweep.seeds", [0]),
        ("sweep.latent_dims=5", "sweep.latent_dims", [5]),
        ("stages=data", "stages", ["data"]),
        ("rl.rewards=sparse", "rl.rewards", ["sparse"]),
        ("multitask.seeds=1", "multitask.seeds", [1]),
        ("kuka.views=gripper", "kuka.views", ["gripper"]),
        ("train.frame_decoder_models=vae_pixels", "train.frame_decoder_models", ["vae_pixels"]),
    ],
)
def test_a_list_setting_given_one_value_is_a_one_element_list(override, key, value):
    """check_like_defaults lets a single value stand for a list: check_config reads it as one
    (not letter by letter, not a crash on iterating an int), and so do the stages after it."""
    from omegaconf import OmegaConf

    rec = _recipe()
    cfg = _compose([override])
    rec.check_config(cfg)
    assert list(OmegaConf.select(cfg, key)) == value


@pytest.mark.parametrize(
    "override, key",
    [
        ("plans.strips=-1", "plans.strips"),
        ("progress_eval.curves=-2", "progress_eval.curves"),
        ("plans.strip_frames=-1", "plans.strip_frames"),
        ("rl.strip_episodes=-1", "rl.strip_episodes"),
        ("train.pixel_batch_size=0", "train.pixel_batch_size"),
        ("sweep.eval_windows=-3", "sweep.eval_windows"),
        ("kuka.curves=-1", "kuka.curves"),
        ("seed=-1", "seed"),
        ("data.test_seed=-5", "data.test_seed"),
        ("rl.seeds=[0,-1]", "rl.seeds"),
        ("sweep.seeds=-1", "sweep.seeds"),
    ],
)
def test_negative_counts_and_seeds_are_refused_naming_the_key(tmp_path, override, key):
    """A negative count would be a Python slice (``zs[:-2]``) and a negative seed is refused by
    gymnasium only inside a stage: check_config refuses them before anything runs."""
    rec = _recipe()
    cfg = _compose(["preset=quick", "logger=none", f"data.root={tmp_path / 'datasets'}", override])
    with pytest.raises(ValueError, match=re.escape(key)):
        rec.run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists() and not (tmp_path / "datasets").exists()


def test_report_rerun_checks_every_stored_stage_it_reports(tmp_path):
    """stages=[report] reports every stage the folder holds: a setting of one of them asked
    for other than stored is refused (naming it, .hydra put back), not saved as accepted."""
    rec = _recipe()
    run_dir = tmp_path / "run"
    hydra_cfg = run_dir / ".hydra" / "config.yaml"
    hydra_cfg.parent.mkdir(parents=True)
    hydra_cfg.write_text("train:\n  steps_state: 2\n")
    rec.run(_tiny(tmp_path), run_dir)
    accepted = run_dir / ".hydra" / "accepted" / "config.yaml"
    assert accepted.read_text() == "train:\n  steps_state: 2\n"
    hydra_cfg.write_text("train:\n  steps_state: 999\n")  # Hydra's rewrite for the call
    with pytest.raises(rec.SettingsMismatch, match=r"stage sweep .*train\.steps_state: stored 2"):
        rec.run(_tiny(tmp_path, "stages=[report]", "train.steps_state=999"), run_dir)
    assert hydra_cfg.read_text() == "train:\n  steps_state: 2\n"
    assert accepted.read_text() == "train:\n  steps_state: 2\n"
    # A partial rerun is kept as the folder's accepted config too: a stored stage it does
    # not run is checked all the same.
    hydra_cfg.write_text("train:\n  steps_state: 999\n")
    with pytest.raises(rec.SettingsMismatch, match=r"stage sweep .*train\.steps_state: stored 2"):
        rec.run(_tiny(tmp_path, "stages=[data]", "train.steps_state=999"), run_dir)
    assert accepted.read_text() == hydra_cfg.read_text() == "train:\n  steps_state: 2\n"
    # The same settings: the report is re-rendered.
    summary = rec.run(_tiny(tmp_path, "stages=[report]"), run_dir)
    assert set(summary["results"]) == {"data", "sweep"}


def test_a_half_trained_model_resumes_only_under_its_own_training_settings(tmp_path):
    """A kill mid-training leaves a checkpoint and no model.json: the rerun resumes it only with
    the settings it was trained with (batch size, windows, data...), refusing another value by
    name; a longer run (more steps) may still resume it."""
    rec = _recipe()
    run_dir = tmp_path / "run"
    rec.run(_tiny(tmp_path), run_dir)
    folder = run_dir / "models" / "state-lin-lat2-lerp-seed0"
    assert list((folder / "checkpoints").glob("epoch_*.pt"))

    def kill():  # as a kill during training leaves the folder: no model, no stage result
        for p in (folder / "model.json", *(run_dir / "stages").glob("sweep*.json")):
            p.unlink(missing_ok=True)

    kill()
    for override, key in [
        ("train.batch_size=16", "train.batch_size"),  # quick: 8
        ("train.num_intermediate=3", "train.num_intermediate"),
        ("train.endpoint_window=2", "train.endpoint_window"),
    ]:
        with pytest.raises(ValueError, match=re.escape(key)):
            rec.run(_tiny(tmp_path, override), run_dir)
        assert not (folder / "model.json").exists()
    rec.run(_tiny(tmp_path, "train.steps_state=3"), run_dir)
    info = json.loads((folder / "model.json").read_text())
    assert info["resumed_from"] and info["settings"]["train.steps_state"] == 3
