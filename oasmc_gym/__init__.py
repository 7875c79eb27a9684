"""oasmc-gym: the plants and controllers of the OASMC paper as Gymnasium environments.

Importing the package registers ``OasmcPendulum-v0`` and ``OasmcCartPole-v0``;
``gymnasium.make("oasmc_gym:OasmcCartPole-v0")`` imports it for you.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

try:
    from oasmc_gym._core import __version__
except ImportError as _exc:  # pragma: no cover - exercised by a test in a subprocess
    if getattr(_exc, "name", None) != "oasmc_gym._core":
        raise
    raise ImportError(
        "oasmc_gym._core, the compiled Rust core, is not built next to this source tree "
        f"({__path__[0]}). Build and install the package first: `pip install .` (or "
        "`maturin develop --release` in a virtualenv); if it is installed, run Python from "
        "another folder than the repository root, whose oasmc_gym/ folder shadows the "
        "installed package."
    ) from None
from oasmc_gym import control
from oasmc_gym.envs import (
    PAPER_CARTPOLE_STATE,
    PAPER_PENDULUM_STATE,
    OasmcCartPoleEnv,
    OasmcEnv,
    OasmcPendulumEnv,
    gym_to_paper_order,
    paper_to_gym_order,
)
from oasmc_gym.rollout import Trajectory, rollout

__all__ = [
    "__version__",
    "control",
    "rollout",
    "Trajectory",
    "OasmcEnv",
    "OasmcPendulumEnv",
    "OasmcCartPoleEnv",
    "PAPER_PENDULUM_STATE",
    "PAPER_CARTPOLE_STATE",
    "paper_to_gym_order",
    "gym_to_paper_order",
]

_ENVS: dict[str, tuple[str, str, type[OasmcEnv]]] = {
    "OasmcPendulum-v0": ("pendulum:OasmcPendulumEnv", "OasmcPendulumVectorEnv", OasmcPendulumEnv),
    "OasmcCartPole-v0": ("cartpole:OasmcCartPoleEnv", "OasmcCartPoleVectorEnv", OasmcCartPoleEnv),
}

for _id, (_entry, _vector, _cls) in _ENVS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"oasmc_gym.envs.{_entry}",
            vector_entry_point=f"oasmc_gym.vector:{_vector}",
            max_episode_steps=_cls.default_max_episode_steps,
        )
