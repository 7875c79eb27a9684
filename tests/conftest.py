"""Shared fixtures and constants of the oasmc-gym Python test suite."""

from __future__ import annotations

import os
import sys

# Headless test machines: SDL (pygame, used by render_mode="human" and by gymnasium's
# env checker, which tries every render mode) must not probe for a real display.
# Without this, SDL's display probing followed by torch importing triton segfaults
# the process (gymnasium's own CartPole-v1 does the same); see the project's notes.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import math

import gymnasium as gym
import numpy as np
import pytest

import oasmc_gym  # noqa: F401  (registers the ids)

PENDULUM = "OasmcPendulum-v0"
CARTPOLE = "OasmcCartPole-v0"
ENV_IDS = (PENDULUM, CARTPOLE)

#: State dimension of each env.
DIM = {PENDULUM: 2, CARTPOLE: 4}
#: The keyword of the actuator limit.
LIMIT_KW = {PENDULUM: "max_torque", CARTPOLE: "max_force"}
#: Documented defaults (the paper's values), from the env docstrings.
DEFAULT_PARAMS = {
    PENDULUM: {"g": 10.0, "l": 1.0, "m": 1.0, "b": 2.0},
    CARTPOLE: {"g": 9.8, "M": 1.0, "m": 0.1, "L": 0.5},
}
DEFAULT_LIMIT = {PENDULUM: 20.0, CARTPOLE: 50.0}
DEFAULT_Q = {PENDULUM: 3.0, CARTPOLE: 1.0}
DEFAULT_R = 1.0
DEFAULT_DT = 0.01
#: Registered time limits (steps).
TIME_LIMIT = {PENDULUM: 1000, CARTPOLE: 2000}
#: A state where a short run (a few steps, |u| <= limit) never terminates.
CALM_BOX = {
    PENDULUM: (np.array([-math.pi, -5.0]), np.array([math.pi, 5.0])),
    CARTPOLE: (np.array([-2.0, -2.0, -0.5, -2.0]), np.array([2.0, 2.0, 0.5, 2.0])),
}


@pytest.fixture(params=ENV_IDS)
def env_id(request: pytest.FixtureRequest) -> str:
    """Each registered env id."""
    return request.param


@pytest.fixture
def make():
    """`make(env_id, **kwargs)`: `gymnasium.make`, closing every env at teardown."""
    made: list[gym.Env] = []

    def _make(env_id: str, **kwargs):
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed numpy generator for test inputs."""
    return np.random.default_rng(20240601)


def calm_state(env_id: str, rng: np.random.Generator) -> np.ndarray:
    """A random state in :data:`CALM_BOX`."""
    lo, hi = CALM_BOX[env_id]
    x = rng.uniform(lo, hi)
    if env_id == PENDULUM:
        x[0] = min(x[0], math.pi - 1e-9)  # keep θ in [-π, π) so it is not re-wrapped
    return x


def wrap(a: float) -> float:
    """An angle wrapped into [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def bench_run_cmd(suite: object, *args: object, workers: object = 1) -> list[str]:
    """The command line of ``oasmc-bench run SUITE ARGS... --workers W --no-figures`` in a fresh
    interpreter (the tests that signal, kill or race a run need a process of its own)."""
    cmd = [sys.executable, "-m", "oasmc_gym.bench.cli", "run", str(suite), *map(str, args)]
    return [*cmd, "--workers", str(workers), "--no-figures"]
