"""The throughput benchmark runs and reports every target row; its paired timing
computes what it claims (checked with a fake clock, not with real timings)."""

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
    spec.loader.exec_module(mod)
    return mod


class FakeClock:
    """A perf_counter that only the timed functions move."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def cost(self, seconds: float):
        def fn() -> None:
            self.now += seconds

        return fn


def test_paired_reports_medians_and_the_median_ratio(monkeypatch: pytest.MonkeyPatch) -> None:
    mod = _load()
    clock = FakeClock()
    monkeypatch.setattr(mod.time, "perf_counter", clock)
    anchor, [(slow, r_slow), (fast, r_fast)] = mod.paired(
        clock.cost(2e-3), [clock.cost(4e-3), clock.cost(5e-4)], seconds=0.2
    )
    assert anchor == pytest.approx(2e-3)
    assert (slow, fast) == (pytest.approx(4e-3), pytest.approx(5e-4))
    assert (r_slow, r_fast) == (pytest.approx(0.5), pytest.approx(4.0))


def test_paired_alternates_so_drift_hits_both_alike(monkeypatch: pytest.MonkeyPatch) -> None:
    # The machine slows down tenfold halfway through: sequential timing would
    # give a ratio far from 2, alternating rounds keep it at 2.
    mod = _load()
    clock = FakeClock()
    monkeypatch.setattr(mod.time, "perf_counter", clock)
    calls = {"n": 0}

    def work(units: float):
        def fn() -> None:
            calls["n"] += 1
            clock.now += units * (10.0 if calls["n"] > 400 else 1.0) * 1e-3

        return fn

    _, [(_, ratio)] = mod.paired(work(2.0), [work(1.0)], seconds=0.4)
    assert ratio == pytest.approx(2.0)


@pytest.mark.slow
def test_quick_run_prints_every_target_row() -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--no-ppo"],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    ).stdout
    targets = [line for line in out.splitlines() if "target" in line]
    # raw single step, N = 16 (N = 4096 is not in the quick sizes), two controllers at 4096
    assert any("raw env.unwrapped.step (equal physics)" in t for t in targets), out
    assert any("N=16, 1 thread (equal physics)" in t for t in targets), out
    assert sum("predict on (4096, 4)" in t for t in targets) == 2, out
    for line in targets:
        numbers = re.findall(r"(\d+\.\d+)", line)
        assert numbers and all(float(v) > 0 for v in numbers), line
