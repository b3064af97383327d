"""recipes/ppo_vae.py's structured configs (trl_staterep.configs), its early checks and resume."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from tests.helpers import load_script
from trl_staterep.configs import (
    FinetuneEncoder,
    FrozenEncoder,
    NoEncoder,
    PPONode,
    check_ppo_vae_config,
    ppo_config,
    register_configs,
)
from trl_staterep.rl.ppo import PPOConfig

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "recipes" / "configs" / "ppo_vae"
SIZE = 16


def _tiny(tmp_path: Path) -> list[str]:
    return [
        "env=point_mass",
        f"env.image_size={SIZE}",
        "logger=csv",
        "progress=false",
        "device=cpu",
        "ppo.total_frames=32",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "eval.episodes=1",
        f"frames.path={tmp_path}/frames",
        "frames.size=64",
        "vae.family=conv",
        "vae.width=4",
        "vae.epochs=1",
        "vae.batch_size=32",
        "vae.latent_dim=4",
    ]


def _compose(*overrides: str, hydra_node: bool = False):
    register_configs()
    with initialize_config_dir(str(CONFIGS), version_base=None):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra_node)


def _recipe():
    return load_script("recipes/ppo_vae.py", "ppo_vae_recipe")


# -------------------------------------------------------------------- one source of defaults
@pytest.mark.parametrize(
    ("mode", "schema", "keys"),
    [
        ("none", NoEncoder, {"mode", "pixel_policy", "scale_pixels", "critic_detach"}),
        ("frozen", FrozenEncoder, {"mode", "checkpoint", "keep_pixels"}),
        (
            "finetune",
            FinetuneEncoder,
            {
                "mode",
                "checkpoint",
                "critic_detach",
                "aux_weight",
                "lr",
                "freeze_batchnorm",
                "keep_pixels",
            },
        ),
    ],
)
def test_a_mode_yaml_holds_only_its_keys(mode, schema, keys):
    cfg = _compose(f"encoder={mode}")
    assert set(cfg.encoder) == keys and OmegaConf.get_type(cfg.encoder) is schema
    assert cfg.encoder.mode == mode
    # A key of another mode is refused by Hydra as it composes, naming the key.
    other = "checkpoint" if mode == "none" else "pixel_policy"
    with pytest.raises(ConfigCompositionException, match=other):
        _compose(f"encoder={mode}", f"encoder.{other}=x")


def test_the_ppo_node_is_a_ppo_config_with_its_defaults():
    cfg = _compose()
    assert OmegaConf.get_type(cfg.ppo) is PPONode and issubclass(PPONode, PPOConfig)
    ppo, default = ppo_config(cfg), PPOConfig()
    differs = {
        f.name
        for f in dataclasses.fields(PPOConfig)
        if getattr(ppo, f.name) != getattr(default, f.name)
    }
    # Only the recipe's own choices differ from PPOConfig's defaults: the checkpoint interval
    # (writeup001.yaml) and the values owned by other nodes.
    assert differs == {"checkpoint_every", "aux_loss_weight", "device"}
    assert (ppo.checkpoint_every, ppo.aux_loss_weight, ppo.device) == (5, 0.0, "auto")
    assert cfg.ppo.hidden_sizes == [64, 64] and cfg.ppo.activation == "tanh"
    # The PPO settings of other nodes reach it under their own keys.
    cfg = _compose(
        "encoder=finetune",
        "encoder.critic_detach=true",
        "encoder.lr=3e-4",
        "collector=multiprocess",
        "seed=7",
        "env=point_mass",
    )
    ppo = ppo_config(cfg)
    assert (ppo.critic_detach, ppo.aux_loss_weight, ppo.encoder_lr) == (True, 1e-3, 3e-4)
    assert (ppo.backend, ppo.num_collectors, ppo.seed, ppo.success_threshold) == (
        "process",
        2,
        7,
        None,
    )
    assert ppo_config(_compose("encoder=none", "encoder.critic_detach=true")).critic_detach


def test_types_are_checked_by_hydra_and_run_names_keep_their_form():
    with pytest.raises(ConfigCompositionException, match="total_frames"):
        _compose("ppo.total_frames=abc")
    with pytest.raises(ConfigCompositionException, match="scale_pixels"):
        _compose("encoder=none", "encoder.scale_pixels=maybe")
    # vae.beta=1 stays 1 in the run name (runs made before structured configs resume by name).
    assert _compose("vae.beta=1").run_name == "frozen-KukaGrasp-lat10-beta1-seed0"
    # On a checkpoint a frozen run's vae.beta trains nothing (no tag); a fine-tuned one's
    # auxiliary VAE loss runs at vae.beta, so a beta sweep gets one name per beta (audit 22).
    on = "encoder.checkpoint=runs/x/encoder.pt"
    assert _compose(on, "vae.beta=10").run_name == "frozen-KukaGrasp-lat10-seed0"
    assert (
        _compose("encoder=finetune", on, "vae.beta=10").run_name
        == "finetune-KukaGrasp-lat10-beta10-seed0"
    )


# ------------------------------------------------------------- every value checked up front
@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("ppo.total_frames=0", "ppo.total_frames"),
        ("ppo.total_frames=-5", "ppo.total_frames"),
        ("ppo.frames_per_batch=0", "ppo.frames_per_batch"),
        ("ppo.minibatch_size=64", "minibatch_size"),
        ("ppo.gamma=1.5", "ppo.gamma"),
        ("env.image_size=0", "env.image_size"),
        ("collector.num_envs=0", "collector.num_envs"),
        ("collector.num_collectors=2", "num_collectors"),
        ("eval.episodes=0", "eval.episodes"),
        ("frames.size=0", "frames.size"),
        ("frames.policy=human", "frames.policy"),
        ("vae.beta=-1", "vae.beta"),
        ("vae.epochs=0", "vae.epochs"),
        ("vae.latent_dim=0", "vae.latent_dim"),
        ("vae.lr=0", "vae.lr must be a finite number > 0"),  # passed, failed after stage 1
        ("encoder.aux_weight=-1", "encoder.aux_weight"),
        ("stop_after=ppo", "stop_after"),
        # audit 22: these failed after the run folder was written (gymnasium's seed check,
        # TorchRL's log1p(-eps) clip bound as a "non-finite loss" that blamed the lr)
        ("seed=-1", "seed must be an int >= 0"),
        ("frames.seed=-1", "frames.seed"),
        ("ppo.clip_epsilon=1.5", "ppo.clip_epsilon"),
        ("ppo.clip_epsilon=1.0", r"clip_epsilon must be a finite number in \[0.0, 1.0\)"),
    ],
)
def test_bad_values_are_refused_before_any_stage(tmp_path, override, key):
    mode = "encoder=finetune" if override.startswith("encoder.") else "encoder=frozen"
    cfg = _compose(*_tiny(tmp_path), mode, override)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        _recipe().run(cfg, tmp_path / "run")
    # Nothing ran: no frames collected, no run folder written.
    assert not (tmp_path / "frames").exists() and not (tmp_path / "run").exists()


def test_mode_must_match_its_group():
    with pytest.raises(ValueError, match="encoder=none"):
        check_ppo_vae_config(_compose("env=point_mass", "encoder.mode=none"))
    with pytest.raises(ValueError, match="encoder.mode must be one of"):
        check_ppo_vae_config(_compose("env=point_mass", "encoder.mode=partial"))


# ---------------------------------------------------------------------- resume under presets
def test_quick_preset_names_a_fresh_run_but_keeps_an_explicit_run_name():
    cfg = _compose("preset=quick", hydra_node=True)
    assert cfg.run_name.startswith("quick-frozen-KukaGrasp-")
    assert cfg.hydra.run.dir == f"runs/ppo_vae/{cfg.run_name}"
    cfg = _compose("preset=quick", "run_name=demo1", "resume=true", hydra_node=True)
    assert cfg.run_name == "demo1" and cfg.hydra.run.dir == "runs/ppo_vae/demo1"


def test_resume_under_preset_quick_continues_the_named_run(tmp_path):
    """Issue 12.1: ``preset=quick run_name=X resume=true`` resumes X; a missing run is an error."""
    recipe = _recipe()
    base = [
        *_tiny(tmp_path),
        "preset=quick",
        "encoder=none",
        "encoder.pixel_policy=mlp",
        "run_name=demo",
        "ppo.checkpoint_every=1",
    ]
    run_dir = tmp_path / _compose(*base, hydra_node=True).hydra.run.dir
    assert run_dir.name == "demo"
    first = recipe.run(_compose(*base), run_dir)
    assert first["ppo"]["frames"] == 32 and first["ppo"]["batches"] == 1
    more = recipe.run(_compose(*base, "resume=true", "ppo.total_frames=64"), run_dir)
    assert more["ppo"]["frames"] == 64 and more["ppo"]["batches"] == 2  # continued, not restarted
    assert json.loads((run_dir / "run.json").read_text())["resumes"] == 1
    with pytest.raises(FileNotFoundError, match="no run 'demo2' to resume"):
        recipe.run(_compose(*base, "run_name=demo2", "resume=true"), tmp_path / "runs" / "demo2")


def test_resume_under_other_ppo_settings_is_refused_before_anything_is_written(tmp_path):
    """An audit: resume=true with ppo.lr=1e-3 kept the checkpoint's optimiser lr (1e-4) while
    .hydra/config.yaml, run.json and checkpoints/config.yaml said 1e-3, and a changed
    ppo.clip_epsilon was taken midway. Both are refused now, naming the keys, before any
    record is rewritten; ppo.total_frames may grow (extending the run) unless a schedule is
    laid over it."""
    recipe = _recipe()
    base = [*_tiny(tmp_path), "encoder=none", "encoder.pixel_policy=mlp", "run_name=r"]
    run_dir = tmp_path / "run"
    recipe.run(_compose(*base), run_dir)
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    lr = _compose(*base).ppo.lr
    changed = _compose(
        *base, "resume=true", "ppo.total_frames=64", f"ppo.lr={lr * 10}", "ppo.clip_epsilon=0.1"
    )
    with pytest.raises(ValueError, match="does not match the requested run") as info:
        recipe.run(changed, run_dir)
    message = str(info.value)
    assert "ppo.clip_epsilon: stored 0.2, requested 0.1" in message
    assert f"ppo.lr: stored {lr!r}, requested {lr * 10!r}" in message
    assert "total_frames" not in message and "run.json" in message
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    annealed = _compose(*base, "resume=true", "ppo.anneal_lr=true")
    assert "ppo.total_frames" in recipe.resume_neutral_keys(_compose(*base))
    assert "ppo.total_frames" not in recipe.resume_neutral_keys(annealed)
    more = recipe.run(
        _compose(*base, "resume=true", "ppo.total_frames=64", "eval.episodes=2"), run_dir
    )
    assert more["ppo"]["frames"] == 64


def test_check_ppo_vae_config_refuses_a_logger_mode_typo():
    """An audit: logger.mode=ofline failed inside wandb after the frames were collected."""
    with pytest.raises(ValueError, match=r"logger\.mode: unknown wandb mode 'ofline'"):
        check_ppo_vae_config(_compose("encoder=none", "logger.mode=ofline"))


@pytest.mark.parametrize("recipe", ["ppo_vae", "train_encoder", "lsr_box_stacking"])
def test_sweep_points_get_their_own_folders(recipe):
    """Two points of a ``-m`` sweep over a key that is not in run_name (ppo.lr, latent_dim,
    ...) have the same run_name; their folders must still differ."""
    register_configs()
    with initialize_config_dir(str(ROOT / "recipes" / "configs" / recipe), version_base=None):
        cfg = compose("config", return_hydra_config=True)
    subdirs = set()
    for num in (0, 1):
        cfg.hydra.job.num = num
        subdirs.add(cfg.hydra.sweep.subdir)
    assert len(subdirs) == 2, subdirs


@pytest.mark.parametrize("recipe", ["ppo_vae", "train_encoder"])
def test_sweep_folders_are_dated(recipe):
    """train_encoder's sweep folder was ``multirun/train_encoder``, undated: a second ``-m``
    sweep landed in the first one's run folders (and was refused after overwriting their
    .hydra configs). Each sweep now has a folder of its own, as ppo_vae's."""
    register_configs()
    with initialize_config_dir(str(ROOT / "recipes" / "configs" / recipe), version_base=None):
        cfg = compose("config", return_hydra_config=True)
    assert OmegaConf.to_container(cfg.hydra.sweep)["dir"] == (
        f"multirun/{recipe}/${{now:%Y-%m-%d_%H-%M-%S}}"
    )


def test_lsr_sweep_folders_are_dated():
    """Audit 20: lsr_box_stacking's sweep folder was ``${out_dir}/sweep``: a second ``-m``
    sweep wrote its jobs' reports over the first's in ``sweep/<job.num>``."""
    with initialize_config_dir(
        str(ROOT / "recipes" / "configs" / "lsr_box_stacking"), version_base=None
    ):
        cfg = compose("config", return_hydra_config=True)
    sweep = OmegaConf.to_container(cfg.hydra.sweep)
    assert sweep["dir"] == "${out_dir}/sweep/${now:%Y-%m-%d_%H-%M-%S}"
    assert sweep["subdir"] == "${hydra.job.num}"


def test_lsr_sweep_over_a_setting_names_a_run_per_point():
    """Audit 20: ``-m model.pixels.pool=4,8`` put both points' cells in one cells/ folder and
    refused the second ("made with other settings"); the documented way gives each point a
    run_name, hence an out_dir of its own."""
    with initialize_config_dir(
        str(ROOT / "recipes" / "configs" / "lsr_box_stacking"), version_base=None
    ):
        outs = {
            compose(
                "config", overrides=[f"model.pixels.pool={p}", "run_name=pool${model.pixels.pool}"]
            ).out_dir
            for p in (4, 8)
        }
    assert outs == {"runs/lsr_box_stacking/pool4", "runs/lsr_box_stacking/pool8"}


# ------------------------------------------------------------------------- train_encoder
def _compose_te(*overrides: str):
    register_configs()
    with initialize_config_dir(
        str(ROOT / "recipes" / "configs" / "train_encoder"), version_base=None
    ):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize(
    ("model", "schema", "encoder"),
    [
        ("vae", "VAEModel", {"family": "auto", "latent_dim": 32, "stochastic": True}),
        ("ae", "VAEModel", {"family": "auto", "latent_dim": 32, "stochastic": False}),
        ("linearised", "LinearisedModel", {"family": "auto", "latent_dim": 8, "stochastic": False}),
        ("vae_a", "VAEAModel", {"family": "auto", "latent_dim": 12, "stochastic": True}),
        (
            "siamese",
            "ContrastiveModel",
            {"family": "siamese", "latent_dim": 12, "stochastic": False},
        ),
    ],
)
def test_train_encoder_model_yamls_extend_one_schema_per_loss(model, schema, encoder):
    cfg = _compose_te(f"model={model}")
    assert OmegaConf.get_type(cfg.model).__name__ == schema and cfg.model.name == model
    assert {k: cfg.model.encoder[k] for k in encoder} == encoder
    assert cfg.model.encoder.width is None and cfg.model.encoder.depth is None
    # Any EncoderConfig field can still be added to the encoder node.
    assert _compose_te(f"model={model}", "+model.encoder.norm=batch").model.encoder.norm == "batch"


def test_train_encoder_types_are_checked_by_hydra():
    with pytest.raises(ConfigCompositionException, match="variance"):
        _compose_te("model=vae", "model.variance=wide")
    with pytest.raises(ConfigCompositionException, match="epochs"):
        _compose_te("train.epochs=many")
    assert _compose_te("model=vae_a", "data=box_stacking").train.schedule_unit == "epoch"


# ------------------------------------------------------------------------ one vocabulary
@pytest.mark.parametrize(
    "overrides, policy",
    [
        (["encoder=none"], "cnn"),
        (["encoder=none", "encoder.pixel_policy=mlp"], "mlp"),
        (["encoder=frozen"], "frozen"),
        (["encoder=finetune"], "finetune"),
    ],
)
def test_encoder_modes_and_policy_architectures_share_one_vocabulary(overrides, policy):
    from trl_staterep.configs import ENCODER_MODES, PIXEL_POLICIES, policy_architecture
    from trl_staterep.rl.models import ARCHITECTURES

    cfg = _compose(*overrides)
    assert policy_architecture(cfg.encoder) == policy
    # The architecture word is the mode's own name, or (encoder=none) its pixel_policy.
    assert policy in (cfg.encoder.mode, cfg.encoder.get("pixel_policy"))
    assert set(ARCHITECTURES) == (set(ENCODER_MODES) - {"none"}) | set(PIXEL_POLICIES)


def test_policy_architecture_rejects_an_unknown_pixel_policy():
    from trl_staterep.configs import policy_architecture

    with pytest.raises(ValueError, match=r"encoder.pixel_policy must be one of \('cnn', 'mlp'\)"):
        policy_architecture(OmegaConf.structured(NoEncoder(pixel_policy="frozen")))


@pytest.mark.parametrize("recipe", ["ppo_vae", "train_encoder", "lsr_box_stacking", "linearised"])
def test_every_recipe_takes_the_same_logger_choices(recipe):
    """`logger=csv` means the same in every recipe (linearised once had no logger group, so
    `logger=csv` there died with an AttributeError deep in the run)."""
    register_configs()  # the structured schemas ppo_vae and train_encoder extend
    configs = ROOT / "recipes" / "configs" / recipe
    choices = sorted(p.stem for p in (configs / "logger").glob("*.yaml"))
    assert {"default", "csv", "none"} <= set(choices)  # ppo_vae had no logger=none
    with initialize_config_dir(str(configs), version_base=None):
        assert list(compose("config", overrides=["logger=csv"]).logger.backends) == ["csv"]
        assert "csv" in compose("config").logger.backends
        assert list(compose("config", overrides=["logger=none"]).logger.backends) == []


# The function each recipe's first stage (data, frames) starts with.
FIRST_STAGE = {
    "ppo_vae": "stage_frames",
    "train_encoder": "make_training_data",
    "lsr_box_stacking": "stage_data",
    "linearised": "Study",
}


def _recipe_without_its_first_stage(recipe: str, monkeypatch):
    """The recipe module, its first stage replaced by one that fails if reached."""
    module = load_script(f"recipes/{recipe}.py", f"{recipe}_checked")

    def first_stage(*args, **kwargs):
        raise RuntimeError("the data stage started")

    monkeypatch.setattr(module, FIRST_STAGE[recipe], first_stage)
    return module


@pytest.mark.parametrize("recipe", sorted(FIRST_STAGE))
@pytest.mark.parametrize(
    ("backends", "error"),
    [("[cvs]", "unknown backend 'cvs'"), ("[csv,tensorboard]", "needs the tensorboard package")],
)
def test_every_recipe_checks_its_logger_backends_before_any_stage(
    recipe, backends, error, tmp_path, monkeypatch
):
    """A typo'd or uninstalled backend stops the run before its data stage, naming the key
    (it used to surface when the first logger was built: after the frame collection, the
    dataset generation, or, in lsr_box_stacking, the pair datasets)."""
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # not installed, here or anywhere
    monkeypatch.chdir(tmp_path)
    register_configs()
    with initialize_config_dir(str(ROOT / "recipes" / "configs" / recipe), version_base=None):
        overrides = [f"logger.backends={backends}"]
        if recipe in ("lsr_box_stacking", "linearised"):
            overrides.append("preset=quick")
        if recipe == "lsr_box_stacking":
            overrides.append(f"out_dir={tmp_path / 'out'}")
        cfg = compose("config", overrides=overrides)
    module = _recipe_without_its_first_stage(recipe, monkeypatch)
    with pytest.raises((ValueError, ModuleNotFoundError), match=f"logger.backends: .*{error}"):
        module.run(cfg, tmp_path / "run")


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("train.optimizer.lr=-1", r"^train_encoder: train\.optimizer\.lr must be a finite"),
        ("train.optimizer.name=foo", r"^train_encoder: train\.optimizer\.name must be one of"),
        ("+train.optimizer.momentumm=0.9", r"^train_encoder: train\.optimizer\.momentumm: "),
    ],
)
def test_train_encoder_refuses_its_optimizer_before_the_data(
    override, match, tmp_path, monkeypatch
):
    """An optimiser the training would refuse failed after the dataset was generated, naming
    ``optimizer lr``, not the config key."""
    monkeypatch.chdir(tmp_path)
    register_configs()
    with initialize_config_dir(
        str(ROOT / "recipes" / "configs" / "train_encoder"), version_base=None
    ):
        cfg = compose("config", overrides=["logger.backends=[csv]", override])
    module = _recipe_without_its_first_stage("train_encoder", monkeypatch)
    with pytest.raises(ValueError, match=match):
        module.run(cfg, tmp_path / "run")


@pytest.mark.parametrize(
    ("recipe", "override", "key"),
    [
        ("linearised", "seed=abc", "seed must be a number"),
        ("linearised", "train.steps_state=abc", "train.steps_state must be a number"),
        ("linearised", "sweep.latent_dims=[2,x]", r"sweep.latent_dims\[1\]"),
        ("linearised", "num_threads=true", "num_threads must be a number"),
        ("linearised", "progress=maybe", "progress must be a bool"),
        ("lsr_box_stacking", "roadmap.min_cluster_size=abc", "roadmap.min_cluster_size"),
        ("lsr_box_stacking", "roadmap.min_cluster_size=1", "roadmap.min_cluster_size"),
        ("lsr_box_stacking", "roadmap.min_samples=0", "roadmap.min_samples"),
        ("lsr_box_stacking", "resume=yes", "resume must be a bool"),
        ("lsr_box_stacking", "eval.n_pairs=0", "eval.n_pairs"),
        ("lsr_box_stacking", "eval.tsne_iter=100", "eval.tsne_iter"),
        ("lsr_box_stacking", "data.size=1.5", "data.size"),
        ("lsr_box_stacking", "model.vae.epochs=abc", "model.vae.epochs"),
        ("lsr_box_stacking", "train.optimizer.lr=fast", "train.optimizer.lr"),
        # audit 20: values of the right kind but out of range passed, and failed after the
        # datasets were rendered, naming no key; now the objects the stages build say so
        ("lsr_box_stacking", "train.optimizer.lr=-1", r"train\.optimizer\.lr must be a finite"),
        ("lsr_box_stacking", "train.optimizer.name=foo", r"train\.optimizer\.name must be one"),
        ("lsr_box_stacking", "+train.optimizer.betas=[2,0]", r"train\.optimizer: .*beta"),
        (
            "lsr_box_stacking",
            "model.vae.objective.encoder.latent_dim=0",
            r"model\.vae\.objective\.encoder\.latent_dim must be an int >= 1, got 0",
        ),
        (
            "lsr_box_stacking",
            "model.siamese.objective.encoder.family=foo",
            r"model\.siamese\.objective\.encoder\.family must be one of",
        ),
    ],
)
def test_yaml_recipes_refuse_wrong_kinds_and_ranges_before_any_stage(
    recipe, override, key, tmp_path, monkeypatch
):
    """The recipes without a structured schema check each value against their YAML defaults'
    kind up front: `seed=abc` and `roadmap.min_cluster_size=abc` used to fail only after the
    data and training stages, and `resume=yes` was read as true."""
    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(str(ROOT / "recipes" / "configs" / recipe), version_base=None):
        overrides = ["preset=quick", "logger=csv", override]
        if recipe == "lsr_box_stacking":
            overrides.append(f"out_dir={tmp_path / 'out'}")
        cfg = compose("config", overrides=overrides)
    module = _recipe_without_its_first_stage(recipe, monkeypatch)
    with pytest.raises(ValueError, match=key):
        module.run(cfg, tmp_path / "run")


@pytest.mark.parametrize("recipe", ["linearised", "lsr_box_stacking"])
def test_every_shipped_choice_of_the_yaml_recipes_passes_their_checks(recipe):
    """The kind check must not refuse what the recipes ship: every preset, logger and model
    option (a schedule in place of a number, a single name for a list)."""
    configs = ROOT / "recipes" / "configs" / recipe
    module = load_script(f"recipes/{recipe}.py", f"{recipe}_shipped")
    choices = [[]] + [
        [f"{group}={p.stem}"]
        for group in ("preset", "logger")
        for p in sorted((configs / group).glob("*.yaml"))
    ]
    if recipe == "lsr_box_stacking":
        choices += [
            ["model@model.siamese=siamese_writeup"],
            ["models=vae", "datasets=D_f", "seeds=1"],
            ["model.vae.objective.beta=1.0"],
        ]
    else:
        choices += [["train.interpolation_weight={kind: linear, start: 0.0, end: 1.0, steps: 5}"]]
    with initialize_config_dir(str(configs), version_base=None):
        for overrides in choices:
            module.check_config(compose("config", overrides=overrides))


def test_vae_loss_options_reach_the_loss_from_the_command_line():
    from trl_staterep.modules import build_decoder, build_encoder
    from trl_staterep.training import make_loss

    cfg = _compose_te(
        "model=vae", "model.free_bits=0.5", "model.recon_weighting=edges", "model.recon_weight=5"
    )
    model = OmegaConf.to_container(cfg.model, resolve=True)
    enc = {"family": "mlp", "latent_dim": 2, "input_dim": 4}
    loss = make_loss(model, build_encoder(enc), build_decoder(enc), frame_key="state")
    assert (loss.free_bits, loss.recon_weighting, loss.recon_weight) == (0.5, "edges", 5.0)
    # The other VAE-family schemas inherit the fields unset: their losses never see them ...
    lin = OmegaConf.to_container(_compose_te("model=linearised").model, resolve=True)
    assert lin["free_bits"] is None
    # ... and a value set there is refused by name.
    lin["free_bits"] = 1.0
    with pytest.raises(ValueError, match="free_bits"):
        make_loss(lin, build_encoder(enc), build_decoder(enc), frame_key="state")


def test_a_run_with_several_envs_is_evaluated_on_one(tmp_path):
    """collector.num_envs=2 used to crash at the evaluation stage, after all of PPO: the
    evaluation env came from the training factory, batched, which evaluate_policy refuses.
    During-training evaluation and the final one both step a single env now."""
    cfg = _compose(
        *_tiny(tmp_path),
        "encoder=none",
        "encoder.pixel_policy=mlp",
        "collector.num_envs=2",
        "ppo.total_frames=64",
        "eval.episodes=2",
        "eval.during_training_every=1",
        "eval.during_training_episodes=1",
    )
    summary = _recipe().run(cfg, tmp_path / "run")
    assert summary["ppo"]["frames"] == 64
    assert summary["eval"]["train"]["num_episodes"] == 2
    assert any((tmp_path / "run").rglob("eval/during"))  # the during-training evaluations ran


def test_eval_reference_policies_refuses_repeats_and_a_folder_before_any_episode(tmp_path):
    """An audit: --seeds 0 1 0 gave seed 0's rows twice, and a folder as --out failed only
    after the first evaluation."""
    module = load_script("recipes/eval_reference_policies.py", "eval_reference_policies")
    out = str(tmp_path / "o.json")
    with pytest.raises(SystemExit):
        module.main(["--seeds", "0", "1", "0", "--out", out])
    with pytest.raises(SystemExit):
        module.main(["--policies", "random", "random", "--out", out])
    with pytest.raises(SystemExit):
        module.main(["--out", str(tmp_path)])
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("device=cuda", "device='cuda', but this torch has no usable CUDA"),
        ("vae.family=resnet", r"vae.family must be one of \["),
        ("vae.norm=btch", r"vae.norm must be one of \["),
        ("vae.width=0", "vae.width must be an int >= 1"),
    ],
)
def test_ppo_vae_checks_device_and_vae_encoder_before_the_frames(
    override, message, tmp_path, monkeypatch
):
    """ppo_vae promised every value checked before stage 1, but device and the VAE encoder's
    settings failed only after the frames were collected, naming ``EncoderConfig.family``
    rather than the user's key. The encoder's own validation now runs in the config check."""
    if override == "device=cuda" and torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    monkeypatch.chdir(tmp_path)
    cfg = _compose(override, f"frames.path={tmp_path}/frames")
    module = _recipe_without_its_first_stage("ppo_vae", monkeypatch)
    with pytest.raises(ValueError, match=message) as err:
        module.run(cfg, tmp_path / "run")
    assert "EncoderConfig" not in str(err.value) and err.value.__cause__ is None
    assert not (tmp_path / "frames").exists() and not (tmp_path / "run" / "run.json").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env.name=BoxStacking"], r"env.name must be one of \['PointMassPush', 'KukaGrasp'\]"),
        (
            ["encoder=none", "env.image_size=32"],
            r"encoder.pixel_policy=cnn needs env.image_size >= 36.*encoder.pixel_policy=mlp",
        ),
        (["frames.policy=ppo", "env.image_size=32"], r"frames.policy=ppo .* >= 36, got 32"),
    ],
)
def test_ppo_vae_names_its_keys_for_an_unsupported_env_or_too_small_cnn_image(
    overrides, message, tmp_path, monkeypatch
):
    """env.name=BoxStacking passed the config check and failed in gym with a TypeError; a
    pixel CNN on images under 36 px failed at the models, suggesting a ``cnn:`` key the
    recipe does not have. Both are config-check errors in the recipe's own keys."""
    monkeypatch.chdir(tmp_path)
    cfg = _compose(*overrides, f"frames.path={tmp_path}/frames")
    module = _recipe_without_its_first_stage("ppo_vae", monkeypatch)
    with pytest.raises(ValueError, match=message):
        module.run(cfg, tmp_path / "run")
    assert configs_accept(_compose("encoder=none", "env.image_size=36"))


def configs_accept(cfg) -> bool:
    from trl_staterep.configs import check_ppo_vae_config

    check_ppo_vae_config(cfg)
    return True


def test_resume_without_a_run_says_how_to_resume_a_sweep(tmp_path):
    """A -m sweep's folder is dated, so "the same command plus resume=true" finds no run; the
    error (and the docs) say to point hydra.sweep.dir at the killed sweep's folder."""
    from trl_staterep import report

    with pytest.raises(FileNotFoundError, match=r"hydra.sweep.dir=multirun/ppo_vae/<date>"):
        report.open_run(tmp_path, "x", resume=True)
    assert "hydra.sweep.dir=multirun/ppo_vae/<date> resume=true" in _recipe().__doc__
    assert "hydra.sweep.dir=multirun/ppo_vae/<date> resume=true" in (ROOT / "README.md").read_text()


def test_the_summary_records_the_beta_and_critic_detach_the_run_trained_with():
    # Audit 22: a fine-tuned checkpoint's summary said the checkpoint's beta while the
    # auxiliary VAE loss ran at vae.beta (a vae.beta sweep was one setting twice), and the
    # CNN baseline's critic_detach was recorded as None although it took effect.
    from types import SimpleNamespace

    from trl_staterep.report import ppo_vae_summary

    ppo = SimpleNamespace(
        frames=0, batches=0, updates=0, checkpoint=None, frames_per_second=0.0, last_metrics={}
    )

    def config(*overrides, encoder):
        cfg = _compose(*overrides)
        out = ppo_vae_summary(cfg, Path("r"), {}, encoder, ppo, {}, 0.0, {}, None)
        return out["config"]

    ckpt = {"source": "checkpoint", "beta": 1.0}
    on = "encoder.checkpoint=runs/x/encoder.pt"
    assert config("encoder=finetune", on, "vae.beta=10", encoder=ckpt)["beta"] == 10.0
    assert config("encoder=frozen", on, "vae.beta=10", encoder=ckpt)["beta"] == 1.0
    trained = {"source": "trained"}
    assert config("vae.beta=0.5", encoder=trained)["beta"] == 0.5
    cnn = config("encoder=none", "encoder.critic_detach=true", encoder=trained)
    assert cnn["critic_detach"] is True and cnn["pixel_policy"] == "cnn"
    assert (
        config("encoder=none", "encoder.pixel_policy=mlp", encoder=trained)["critic_detach"] is None
    )
    assert config("encoder=frozen", encoder=trained)["critic_detach"] is None
