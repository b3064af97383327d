"""tools/mutation.py's package map and staging (the mutation run itself is slow: not here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent


def _tool():
    spec = importlib.util.spec_from_file_location("mutation_tool", ROOT / "tools" / "mutation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_mapped_test_file_exists_and_the_left_out_tests_are_mapped():
    tool = _tool()
    for package, tests in tool.PACKAGES.items():
        assert (ROOT / "trl_staterep" / package).is_dir(), package
        for test in tests:
            assert (ROOT / test).is_file(), test
    for package, tests in tool.DESELECTED.items():
        for test in tests:
            path, name = test.split("::")
            assert path in tool.PACKAGES[package]
            assert f"def {name}(" in (ROOT / path).read_text(), test


def test_stage_narrows_the_config_to_one_package_and_writes_the_deselects(tmp_path):
    tool = _tool()
    work = tool.stage("transforms", tmp_path, tool.DESELECTED["transforms"])
    config = tomllib.loads((work / "pyproject.toml").read_text())
    mutmut = config["tool"]["mutmut"]
    assert mutmut["only_mutate"] == ["trl_staterep/transforms/*"]
    assert mutmut["pytest_add_cli_args_test_selection"] == tool.PACKAGES["transforms"]
    args = mutmut["pytest_add_cli_args"]
    assert args[: args.index("--deselect")] == ["-p", "no:cacheprovider", "-m", "not slow"]
    assert args[args.index("--deselect") :: 2] == ["--deselect"] * 4
    assert args[args.index("--deselect") + 1 :: 2] == tool.DESELECTED["transforms"]
    assert "markers" in config["tool"]["pytest"]["ini_options"]  # pytest's settings came along
    assert (work / "trl_staterep" / "transforms" / "encoder.py").is_file()


def test_list_prints_the_map_and_what_is_left_out(capsys):
    assert _tool().main(["--list"]) == 0
    out = capsys.readouterr().out
    assert "objectives: tests/test_objectives.py" in out
    assert "  left out: tests/test_transforms.py::test_transforms_inside_parallel_env" in out


def test_rl_and_data_are_mapped_but_sampled_not_in_the_default_run(tmp_path):
    tool = _tool()
    assert tool.DEFAULT == ["objectives", "eval", "transforms", "planning"]
    assert {"rl", "data"} <= set(tool.PACKAGES) and not {"rl", "data"} & set(tool.DEFAULT)
    work = tool.stage("rl", tmp_path, tool.DESELECTED["rl"])
    mutmut = tomllib.loads((work / "pyproject.toml").read_text())["tool"]["mutmut"]
    assert mutmut["only_mutate"] == ["trl_staterep/rl/*"] and "benchmarks" in mutmut["also_copy"]
    # test_lean_collector.py imports the benchmark's synthetic env from benchmarks/
    assert (work / "benchmarks" / "bench_ppo_sb3.py").is_file()
    args = mutmut["pytest_add_cli_args"]
    assert args[args.index("--deselect") + 1 :: 2] == tool.DESELECTED["rl"]
