"""Mutation testing of trl_staterep's pure-computation packages with mutmut, one package at a time.

Each package is mutated against only the test files that cover it (the map below), so a run
stays minutes rather than hours. mutmut reads its settings from ``pyproject.toml``'s
``[tool.mutmut]``, which holds the settings shared by every package; this script stages a
copy of the checkout per package under ``build/mutation/<package>/`` with that table narrowed
to the package and its tests, runs ``mutmut run`` there, and prints the score and the
surviving mutants (their diffs with ``--show``). Not part of ``make test``: it is slow.

Usage (from the repository root; ``make mutation`` runs all four packages)::

    python tools/mutation.py objectives eval      # selected packages
    python tools/mutation.py planning --show      # also print each survivor's diff
    python tools/mutation.py --list               # the package -> tests map

The results of a run stay in ``build/mutation/<package>/mutants/``; ``mutmut show NAME`` or
``mutmut browse`` in that folder inspects them. Equivalent mutants and the tests that kill
the others are recorded in ``results/mutation.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent

# package -> the test files that exercise it (add a module's tests here when it lands).
PACKAGES: dict[str, list[str]] = {
    "objectives": ["tests/test_objectives.py", "tests/test_objectives_known_answers.py"],
    "eval": ["tests/test_eval_metrics.py"],
    "transforms": ["tests/test_transforms.py"],
    "planning": ["tests/test_planning.py", "tests/test_objectives.py"],
}


def _toml_value(value: object) -> str:
    # json's string/list/bool/number syntax is valid TOML for the flat values used here.
    return json.dumps(value)


def stage(package: str, build: Path) -> Path:
    """Copy the checkout's package sources and tests into a fresh folder with narrowed config."""
    base = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"].get("mutmut", {})
    work = build / package
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "trl_staterep", work / "trl_staterep", ignore=ignore)
    shutil.copytree(ROOT / "tests", work / "tests", ignore=ignore)
    config = {
        **base,
        "source_paths": ["trl_staterep"],
        "only_mutate": [f"trl_staterep/{package}/*"],
        "pytest_add_cli_args_test_selection": PACKAGES[package],
    }
    lines = ["[tool.mutmut]"] + [f"{k} = {_toml_value(v)}" for k, v in config.items()]
    # pytest's own settings (markers, warning filters) come along unchanged.
    pytest_ini = (ROOT / "pyproject.toml").read_text().split("[tool.pytest.ini_options]", 1)
    text = "\n".join(lines) + "\n"
    if len(pytest_ini) == 2:
        text += "\n[tool.pytest.ini_options]" + pytest_ini[1].split("\n[tool.", 1)[0]
    (work / "pyproject.toml").write_text(text)
    return work


def run(package: str, build: Path, jobs: int, show: bool) -> dict[str, int]:
    """Run mutmut for one package; returns its counts and prints the survivors."""
    work = stage(package, build)
    env = {**os.environ, "PYTHONPATH": str(work), "WANDB_MODE": "offline"}
    mutmut = [sys.executable, "-m", "mutmut"]
    # mutmut's progress bar redraws in place; keep it in a log rather than on the terminal.
    with open(work / "mutmut-run.log", "w") as log:
        subprocess.run(
            [*mutmut, "run", "--max-children", str(jobs)],
            cwd=work,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            check=False,
        )
    subprocess.run([*mutmut, "export-cicd-stats"], cwd=work, env=env, check=True)
    stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
    listing = subprocess.run(
        [*mutmut, "results"], cwd=work, env=env, check=True, capture_output=True, text=True
    ).stdout
    survivors = [line.split(":")[0].strip() for line in listing.splitlines() if ": survived" in line]
    tested = stats["total"] - stats["skipped"]
    killed = stats["killed"] + stats["timeout"]
    score = 100.0 * killed / tested if tested else float("nan")
    print(f"\n== {package}: {killed}/{tested} killed ({score:.1f} %), counts {stats}")
    for name in survivors:
        print(f"   survived: {name}")
        if show:
            diff = subprocess.run(
                [*mutmut, "show", name], cwd=work, env=env, capture_output=True, text=True
            ).stdout
            print("      " + diff.replace("\n", "\n      "))
    return stats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("packages", nargs="*", help=f"default: all of {sorted(PACKAGES)}")
    parser.add_argument("--jobs", type=int, default=1, help="parallel mutants (default 1)")
    parser.add_argument("--show", action="store_true", help="print each survivor's diff")
    parser.add_argument("--list", action="store_true", help="print the package -> tests map")
    parser.add_argument("--build", type=Path, default=ROOT / "build" / "mutation")
    args = parser.parse_args(argv)
    if args.list:
        for name, tests in PACKAGES.items():
            print(f"{name}: {' '.join(tests)}")
        return 0
    unknown = [p for p in args.packages if p not in PACKAGES]
    if unknown:
        parser.error(f"unknown package(s) {unknown}; choose from {sorted(PACKAGES)}")
    for package in args.packages or list(PACKAGES):
        run(package, args.build, args.jobs, args.show)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
