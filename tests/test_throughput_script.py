"""The throughput benchmark runs and prints every row, asserts the equal-physics
trajectory match before timing, and its interleaved timing computes what it
claims (checked with a fake clock: no test here asserts a speed)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "throughput.py"


def _load():
    spec = importlib.util.spec_from_file_location("throughput", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["throughput"] = mod  # dataclasses resolve the script's annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


class FakeClock:
    """A clock that only the timed functions move (stands in for both perf_counter and process_time)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def cost(self, seconds: float):
        def fn() -> None:
            self.now += seconds

        return fn


def _fake_clocks(monkeypatch: pytest.MonkeyPatch, mod) -> FakeClock:
    clock = FakeClock()
    monkeypatch.setattr(mod.time, "perf_counter", clock)
    monkeypatch.setattr(mod.time, "process_time", clock)
    return clock


def test_interleaved_reports_medians_and_the_median_ratio(monkeypatch: pytest.MonkeyPatch) -> None:
    mod = _load()
    clock = _fake_clocks(monkeypatch, mod)
    slow, fast = mod.interleaved(clock.cost(2e-3), [clock.cost(4e-3), clock.cost(5e-4)], seconds=0.2)
    for r, t, ratio in ((slow, 4e-3, 0.5), (fast, 5e-4, 4.0)):
        assert (r.anchor_cpu, r.anchor_wall) == (pytest.approx(2e-3), pytest.approx(2e-3))
        assert (r.cpu, r.wall) == (pytest.approx(t), pytest.approx(t))
        assert r.cpu_ratio == pytest.approx((ratio, ratio, ratio))
        assert r.wall_ratio == pytest.approx((ratio, ratio, ratio))


def test_interleaved_alternates_so_drift_hits_both_alike(monkeypatch: pytest.MonkeyPatch) -> None:
    # The machine slows down tenfold partway through: sequential timing would
    # give a ratio far from 2, alternating rounds keep the median at 2, and the
    # range shows the one round the change fell into.
    mod = _load()
    clock = _fake_clocks(monkeypatch, mod)
    calls = {"n": 0}

    def work(units: float):
        def fn() -> None:
            calls["n"] += 1
            clock.now += units * (10.0 if calls["n"] > 400 else 1.0) * 1e-3

        return fn

    [r] = mod.interleaved(work(2.0), [work(1.0)], seconds=0.4)
    assert r.wall_ratio[0] == pytest.approx(2.0)
    assert r.cpu_ratio[0] == pytest.approx(2.0)
    assert r.wall_ratio[1] <= 2.0 <= r.wall_ratio[2]


def test_both_sides_replay_the_same_action_sequence() -> None:
    mod = _load()
    a, b = mod.action_bits(32, 4), mod.action_bits(32, 4)
    assert (a == b).all() and set(a.ravel()) <= {0, 1}
    seen: list[object] = []

    class Env:
        num_envs = 4

        def reset(self, seed=None):
            return None, {}

        def step(self, action):
            seen.append(action)
            return None, None, a[0] < 0, a[0] < 0, {}

    step = mod.vector_stepper(Env(), list(a[:3]), mod.Episodes())
    for _ in range(4):
        step()
    assert [s.tolist() for s in seen] == [a[0].tolist(), a[1].tolist(), a[2].tolist(), a[0].tolist()]


def test_equal_physics_check_fails_on_gymnasiums_half_length(monkeypatch: pytest.MonkeyPatch) -> None:
    mod = _load()
    mod.check_equal_physics()  # passes as configured
    monkeypatch.setitem(mod.EQUAL_PHYSICS, "L", 0.5)
    with pytest.raises(AssertionError):
        mod.check_equal_physics()


@pytest.mark.slow
def test_quick_run_prints_every_row() -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick"],
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    ).stdout
    lines = out.splitlines()
    # The machine and its load are stated, at the start and at the end.
    assert "load average (" in lines[0] and any(line.startswith("load average at the end") for line in lines), out
    # The trajectory match ran (and passed: the script asserts it) before anything was timed.
    matches = [i for i, line in enumerate(lines) if "trajectory match asserted" in line]
    first_timed = next(i for i, line in enumerate(lines) if line.startswith("Single env"))
    assert len(matches) == 2 and max(matches) < first_timed, out

    def ratio_line(name: str) -> str:
        found = [line for line in lines if name in line]
        assert len(found) == 1, (name, out)
        line = found[0]
        # median [min-max] for CPU and for wall time
        assert re.search(r"cpu\s+\d+\.\d+x \[\d+\.\d+-\d+\.\d+\]", line), line
        assert re.search(r"wall\s+\d+\.\d+x \[\d+\.\d+-\d+\.\d+\]", line), line
        return line

    assert "target >= 5x" in ratio_line("CartPole raw env.unwrapped.step (equal physics)")
    ratio_line("CartPole via gymnasium.make (equal physics)")
    ratio_line("CartPole raw step, our defaults")
    ratio_line("Pendulum raw step (Euler, dt 0.05)")
    ratio_line("Pendulum raw step (defaults)")
    assert sum("mean episode length, ours / anchor" in line for line in lines) == 2, out
    # The scaling table: one row per quick size, each with step, ratios, build, reset and memory.
    for n in (1, 16, 256, 4096):
        rows = [line for line in lines if re.match(rf"\s+{n}\s+\d+\.\d+ns", line)]
        assert len(rows) == 1, (n, out)
        assert len(re.findall(r"\d+\.\d+x \[", rows[0])) == 2 and rows[0].count("ms") == 4, rows[0]
    assert sum("mean episode length ours / anchor" in line for line in lines) == 4, out
    for n in (16, 4096):
        ratio_line(f"N={n}, our defaults")
        ratio_line(f"N={n}, 2 threads (equal physics")
        ratio_line(f"N={n}, 2 threads vs our 1 thread")
    assert sum("predict on (4096, 4)" in line and "target <= 30 ns" in line for line in lines) == 3, out
    assert any("LQR.predict on (4096, 4)" in line and "as fast as numpy" in line for line in lines), out
    ratio_line("LQR.predict vs numpy clip(obs @ -K.T / u_max), N=4096")
    assert "target >= 8x" in ratio_line("rollout vs Python predict/step loop")
    ratio_line("PPO (SB3 defaults): oasmc_gym.sb3 OasmcPendulum-v0 vs DummyVecEnv(Pendulum-v1)")
    ratio_line("PPO (our training hyperparameters): oasmc_gym.sb3 OasmcPendulum-v0 vs DummyVecEnv(Pendulum-v1)")
    assert sum("env share of wall time" in line for line in lines) == 2, out
