"""benchmarks/bench_ppo_floor.py: the floor loop steps every copy and encodes each step's
frames in one batch (no timing is asserted: speed lives in the benchmark's own output)."""

from __future__ import annotations

import math

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def floor():
    return load_script("benchmarks/bench_ppo_floor.py")


@pytest.mark.parametrize(("env", "n"), [("synthetic", 2), ("pointmass", 1)])
def test_floor_runs_every_copy_and_reports_seconds(floor, env, n, monkeypatch):
    calls = []
    if floor.b.has_encoder(env):
        real = floor.b.frozen_encoder

        def counted(*args, **kwargs):
            enc = real(*args, **kwargs)
            enc.register_forward_hook(lambda m, i, o: calls.append(tuple(i[0].shape)))
            return enc

        monkeypatch.setattr(floor.b, "frozen_encoder", counted)
    out = floor.run_floor(env, 12, n)
    assert set(out) == {"s", "cpu_s"}
    assert all(math.isfinite(v) and v >= 0 for v in out.values())
    if floor.b.has_encoder(env):
        # one call per step, on all n copies' frames at once, float CHW
        size = floor.b.image_size(env)
        assert calls == [(n, 3, size, size)] * (12 // n)


def test_the_ceiling_is_sb3_over_floor_plus_sb3_update(floor, monkeypatch):
    monkeypatch.setattr(floor, "run_sb3_split", lambda *a: {"s": 6.0, "train_s": 1.0})
    monkeypatch.setattr(floor.b, "run_ours", lambda env, frames, args, n: frames / 4.0)
    monkeypatch.setattr(floor, "run_floor", lambda *a: {"s": 2.0, "cpu_s": 2.0})
    monkeypatch.setattr(
        "sys.argv",
        ["bench_ppo_floor.py", "--envs", "synthetic", "--num-envs", "1", "--repeats", "1"],
    )
    printed = []
    monkeypatch.setattr("builtins.print", lambda *a, **k: printed.append(" ".join(map(str, a))))
    floor.main()
    # ours/sb3 = 6 / 4, ceiling = 6 / (2 + 1), ours outside the floor = (4 - 2) s / 4096 frames
    assert "ours/sb3 1.50x, ceiling 2.00x" in printed[-1]
    assert f"{1e3 * 2 / 4096:.3f} ms/frame" in printed[-1]
