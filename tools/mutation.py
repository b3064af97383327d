"""Mutation testing of trl_staterep's pure-computation packages with mutmut, one package at a time.

Each package is mutated against only the test files that cover it (the map below), so a run
stays minutes rather than hours. mutmut reads its settings from ``pyproject.toml``'s
``[tool.mutmut]``, which holds the settings shared by every package; this script stages a
copy of the checkout per package under ``build/mutation/<package>/`` with that table narrowed
to the package and its tests, runs ``mutmut run`` there, and prints the score and the
surviving mutants (their diffs with ``--show``). Not part of ``make test``: it is slow.

Usage (from the repository root; ``make mutation`` runs the four packages of ``DEFAULT``, each
in full; ``rl`` and ``data`` are mapped too but run only when named, usually with ``--sample``,
since their covering tests train PPO and write datasets)::

    python tools/mutation.py objectives eval      # selected packages
    python tools/mutation.py planning --show      # also print each survivor's diff
    python tools/mutation.py --list               # the package -> tests map
    python tools/mutation.py transforms --sample 40 --seed 0   # a random sample of mutants
    python tools/mutation.py rl data --sample 40 --seed 0      # the sampled packages

``--sample N`` runs N mutants drawn at random (``--seed``) instead of all: for a package
whose covering tests are too slow for a full run; the score printed is the sample's.
``--only NAME`` (repeatable; fnmatch patterns such as ``'trl_staterep.eval.linearised.*'``)
and ``--only-file FILE`` (one name or pattern a line) run just those mutants, e.g. the
survivors of a full run once new tests are written; the score printed is theirs.
``--deselect TEST`` (repeatable, pytest's node-id syntax) drops a test from every mutant's
run, e.g. multi-process tests whose workers mutmut cannot see anyway; a score measured so is
a lower bound. The tests in ``DESELECTED`` below are always left out of their package's run
(``--keep-deselected`` runs them too), so ``make mutation`` reproduces the recorded figures.

The results of a run stay in ``build/mutation/<package>/mutants/``; ``mutmut show NAME`` or
``mutmut browse`` in that folder inspects them. Equivalent mutants and the tests that kill
the others are recorded in ``results/mutation.md``.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent

# package -> the test files that exercise it (add a module's tests here when it lands).
PACKAGES: dict[str, list[str]] = {
    "objectives": [
        "tests/test_objectives.py",
        "tests/test_objectives_known_answers.py",
        "tests/test_encoder_screen.py",  # VAELoss free bits and weighted reconstruction
        "tests/test_lsr_contrastive.py",  # ContrastiveLoss(batch_negatives=)
        "tests/test_mutation_killers_s9.py",  # session 9's known answers for the survivors
        "tests/test_registry.py",  # objectives/registry.py (its import-time calls have no test)
    ],
    "eval": [
        "tests/test_eval_metrics.py",
        "tests/test_roadmap.py",  # eval/roadmap.py: the roadmap's metrics
        "tests/test_linearised_eval.py",  # eval/linearised.py: the linearised study's metrics
        "tests/test_linearised_eval_known_answers.py",
        "tests/test_roadmap_known_answers.py",
        "tests/test_encoder_screen.py",  # eval/representation.py: grasp_targets, episode splits
        "tests/test_mutation_killers_s9.py",  # eval/roadmap.py: session 9's known answers
    ],
    "transforms": [
        "tests/test_transforms.py",
        "tests/test_transforms_known_answers.py",
        "tests/test_mutation_killers_s9.py",  # session 9's known answers for the full run
    ],
    "planning": [
        "tests/test_planning.py",
        "tests/test_objectives.py",
        "tests/test_roadmap.py",  # planning/roadmap.py: LatentSpaceRoadmap
        "tests/test_roadmap_known_answers.py",
    ],
    # rl/ (the PPO loop): the known answers first; test_ppo.py trains tiny PPO runs (35 s in
    # all, its slow-marked end-to-end tests left out by "not slow"), test_lean_collector.py
    # checks the lean collection path against TorchRL's collector (16 s), and
    # test_ppo_update_speed.py checks update.py's flat replay buffer against TorchRL's (15 s).
    "rl": [
        "tests/test_ppo_known_answers.py",
        "tests/test_ppo.py",
        "tests/test_lean_collector.py",
        "tests/test_ppo_update_speed.py",
    ],
    # data/: MemmapDataset, the window sampler, the sidecars, the box-stacking pairs (20 s);
    # the scripted expert and its trajectories (test_point_mass.py, 7 s) and the box move
    # sequences (test_linearised_multitask.py, 17 s, most of it one recipe-preset test).
    "data": [
        "tests/test_datasets.py",
        "tests/test_dataset_sidecar.py",
        "tests/test_box_stacking.py",
        "tests/test_point_mass.py",
        "tests/test_linearised_multitask.py",
    ],
}

# The packages `make mutation` (no package named) runs, each in full; the rest are sampled.
DEFAULT: list[str] = ["objectives", "eval", "transforms", "planning"]


# package -> tests always left out of its run. transforms: they start worker processes (45-55 s
# each), and the workers' code is invisible to mutmut's coverage, so they only slow every
# mutant down.
DESELECTED: dict[str, list[str]] = {
    "transforms": [
        "tests/test_transforms.py::test_transforms_inside_parallel_env",
        "tests/test_transforms.py::test_multi_sync_collector_two_workers",
        "tests/test_transforms.py::test_parallel_env_outside_with_both_transforms",
        "tests/test_transforms.py::test_trainable_transform_in_a_worker_process_is_refused",
    ],
    # These two recipe runs assert the run summary's git commit, and the staged copy is no
    # git checkout; the recipe code they reach is recipes/, not rl/.
    "rl": [
        "tests/test_ppo.py::test_recipe_pixel_baseline_end_to_end",
        "tests/test_ppo.py::test_recipe_stop_after_encoder_then_reuse_it",
    ],
}


def _toml_value(value: object) -> str:
    # json's string/list/bool/number syntax is valid TOML for the flat values used here.
    return json.dumps(value)


def stage(package: str, build: Path, deselect: list[str] | None = None) -> Path:
    """Copy the checkout's package sources and tests into a fresh folder with narrowed config."""
    base = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"].get("mutmut", {})
    work = build / package
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "trl_staterep", work / "trl_staterep", ignore=ignore)
    shutil.copytree(ROOT / "tests", work / "tests", ignore=ignore)
    # Some covering tests load a recipe script (tests/helpers.load_script), so mutmut copies
    # recipes/ (and its configs) into its mutants folder too.
    shutil.copytree(ROOT / "recipes", work / "recipes", ignore=ignore)
    # ... and benchmarks/, whose synthetic envs tests/test_lean_collector.py imports (rl).
    shutil.copytree(ROOT / "benchmarks", work / "benchmarks", ignore=ignore)
    # ... and tools/ (the screen's config test reads the study queue tools/studies/...)
    shutil.copytree(ROOT / "tools", work / "tools", ignore=ignore)
    # ... and the encoder screen's candidates files, which its config tests read (the
    # session-13 one too: with it missing, every objectives mutant was "not checked").
    (work / "results").mkdir(parents=True, exist_ok=True)
    for candidates in sorted((ROOT / "results").glob("ppo_vae_encoders_candidates*.yaml")):
        shutil.copy2(candidates, work / "results" / candidates.name)
    config = {
        **base,
        "source_paths": ["trl_staterep"],
        "also_copy": ["recipes", "results", "benchmarks", "tools"],  # results/: candidates
        "only_mutate": [f"trl_staterep/{package}/*"],
        "pytest_add_cli_args_test_selection": PACKAGES[package],
    }
    if deselect:
        extra = [arg for test in deselect for arg in ("--deselect", test)]
        config["pytest_add_cli_args"] = [*base.get("pytest_add_cli_args", []), *extra]
    lines = ["[tool.mutmut]"] + [f"{k} = {_toml_value(v)}" for k, v in config.items()]
    # pytest's own settings (markers, warning filters) come along unchanged.
    pytest_ini = (ROOT / "pyproject.toml").read_text().split("[tool.pytest.ini_options]", 1)
    text = "\n".join(lines) + "\n"
    if len(pytest_ini) == 2:
        text += "\n[tool.pytest.ini_options]" + pytest_ini[1].split("\n[tool.", 1)[0]
    (work / "pyproject.toml").write_text(text)
    return work


def _report_mutant(state: str, name: str, show: bool, mutmut: list[str], work: Path, env) -> None:
    """Print a mutant that was not killed, with its diff when ``show``."""
    print(f"   {state}: {name}")
    if show:
        diff = subprocess.run(
            [*mutmut, "show", name], cwd=work, env=env, capture_output=True, text=True
        ).stdout
        print("      " + diff.replace("\n", "\n      "))


def _mutant_names(work: Path) -> list[str]:
    """Every generated mutant's name, from mutmut's per-file ``.meta`` records."""
    names: list[str] = []
    for meta in sorted((work / "mutants").rglob("*.py.meta")):
        names.extend(json.loads(meta.read_text()).get("exit_code_by_key", {}))
    return names


def run(
    package: str,
    build: Path,
    jobs: int,
    show: bool,
    sample: int | None = None,
    seed: int = 0,
    deselect: list[str] | None = None,
    only: list[str] | None = None,
) -> dict[str, int]:
    """Run mutmut for one package; returns its counts and prints the survivors."""
    work = stage(package, build, deselect)
    env = {**os.environ, "PYTHONPATH": str(work), "WANDB_MODE": "offline"}
    mutmut = [sys.executable, "-m", "mutmut"]
    selected: list[str] = []
    # mutmut's progress bar redraws in place; keep it in a log rather than on the terminal.
    with open(work / "mutmut-run.log", "w") as log:
        if sample is not None:
            # A name that matches nothing: mutmut generates the mutants and collects the
            # test stats (both cached for the next call), then stops without running any.
            subprocess.run(
                [*mutmut, "run", "--max-children", str(jobs), "no-such-mutant"],
                cwd=work,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                check=False,
            )
            names = _mutant_names(work)
            selected = sorted(random.Random(seed).sample(names, min(sample, len(names))))
        if only:
            selected = list(only)
        subprocess.run(
            [*mutmut, "run", "--max-children", str(jobs), *selected],
            cwd=work,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            check=False,
        )
    if only:
        names = _mutant_names(work)
        selected = sorted(n for n in names if any(fnmatch.fnmatchcase(n, pat) for pat in only))
    if selected:
        return _report_sample(package, work, env, mutmut, selected, show)
    subprocess.run([*mutmut, "export-cicd-stats"], cwd=work, env=env, check=True)
    stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
    listing = subprocess.run(
        [*mutmut, "results"], cwd=work, env=env, check=True, capture_output=True, text=True
    ).stdout
    survivors = [
        line.split(":")[0].strip() for line in listing.splitlines() if ": survived" in line
    ]
    tested = stats["total"] - stats["skipped"]
    killed = stats["killed"] + stats["timeout"]
    score = 100.0 * killed / tested if tested else float("nan")
    print(f"\n== {package}: {killed}/{tested} killed ({score:.1f} %), counts {stats}")
    for name in survivors:
        _report_mutant("survived", name, show, mutmut, work, env)
    return stats


def _report_sample(
    package: str,
    work: Path,
    env: dict[str, str],
    mutmut: list[str],
    selected: list[str],
    show: bool,
) -> dict[str, int]:
    listing = subprocess.run(
        [*mutmut, "results", "--all", "True"],
        cwd=work,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    status = dict(
        (part.strip() for part in line.rsplit(":", 1))
        for line in listing.splitlines()
        if ":" in line
    )
    counts: dict[str, int] = {}
    for name in selected:
        counts[status.get(name, "not checked")] = counts.get(status.get(name, "not checked"), 0) + 1
    killed = counts.get("killed", 0) + counts.get("timeout", 0)
    print(
        f"\n== {package} (sample of {len(selected)}): {killed}/{len(selected)} killed "
        f"({100.0 * killed / len(selected):.1f} %), counts {counts}"
    )
    for name in selected:
        if status.get(name) not in ("killed", "timeout"):
            _report_mutant(status.get(name, "not checked"), name, show, mutmut, work, env)
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "packages",
        nargs="*",
        help=f"default: {DEFAULT} (also mapped: the rest of {sorted(PACKAGES)})",
    )
    parser.add_argument("--jobs", type=int, default=1, help="parallel mutants (default 1)")
    parser.add_argument("--show", action="store_true", help="print each survivor's diff")
    parser.add_argument("--list", action="store_true", help="print the package -> tests map")
    parser.add_argument("--sample", type=int, default=None, help="run N random mutants only")
    parser.add_argument("--seed", type=int, default=0, help="seed of --sample (default 0)")
    parser.add_argument(
        "--deselect", action="append", default=[], help="a test to leave out (pytest node id)"
    )
    parser.add_argument(
        "--only", action="append", default=[], help="run this mutant (name or fnmatch pattern)"
    )
    parser.add_argument("--only-file", type=Path, help="run the mutants named in FILE (one a line)")
    parser.add_argument(
        "--keep-deselected",
        action="store_true",
        help="also run the tests DESELECTED leaves out (the multi-process transforms tests)",
    )
    parser.add_argument("--build", type=Path, default=ROOT / "build" / "mutation")
    args = parser.parse_args(argv)
    if args.list:
        for name, tests in PACKAGES.items():
            print(f"{name}: {' '.join(tests)}")
            if DESELECTED.get(name):
                print(f"  left out: {' '.join(DESELECTED[name])}")
        return 0
    unknown = [p for p in args.packages if p not in PACKAGES]
    if unknown:
        parser.error(f"unknown package(s) {unknown}; choose from {sorted(PACKAGES)}")
    only = list(args.only)
    if args.only_file:
        only += [line.strip() for line in args.only_file.read_text().splitlines() if line.strip()]
    if only and args.sample is not None:
        parser.error("--only/--only-file and --sample exclude each other")
    for package in args.packages or DEFAULT:
        run(
            package,
            args.build,
            args.jobs,
            args.show,
            args.sample,
            args.seed,
            [*args.deselect, *([] if args.keep_deselected else DESELECTED.get(package, []))],
            only or None,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
