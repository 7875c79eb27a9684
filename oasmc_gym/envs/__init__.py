"""The oasmc-gym environments."""

from oasmc_gym.envs.base import OasmcEnv
from oasmc_gym.envs.cartpole import (
    PAPER_CARTPOLE_STATE,
    OasmcCartPoleEnv,
    gym_to_paper_order,
    paper_to_gym_order,
)
from oasmc_gym.envs.pendulum import PAPER_PENDULUM_STATE, OasmcPendulumEnv

__all__ = [
    "OasmcEnv",
    "OasmcPendulumEnv",
    "OasmcCartPoleEnv",
    "PAPER_PENDULUM_STATE",
    "PAPER_CARTPOLE_STATE",
    "paper_to_gym_order",
    "gym_to_paper_order",
]
