"""A stable-baselines3 ``VecEnv`` over the native batch (SB3 does not accept
Gymnasium's ``VectorEnv``).

>>> from stable_baselines3 import PPO
>>> import oasmc_gym.sb3
>>> venv = oasmc_gym.sb3.make_vec_env("OasmcPendulum-v0", n_envs=8, seed=0)
>>> model = PPO("MlpPolicy", venv)

Finished sub-envs reset in the same step (SB3's convention); the terminal
observation is in ``infos[i]["terminal_observation"]`` and a time-limit
truncation is flagged by ``infos[i]["TimeLimit.truncated"]``.

``step`` builds no dict for a sub-env with nothing to report: every such entry
of ``infos`` is one shared, empty dict (SB3 reads those entries and writes only
into the entries of finished sub-envs, which are fresh dicts). Writing into a
shared entry would show in every other one, so the next ``step`` raises a
RuntimeError if the shared dict is no longer empty; copy an entry before
adding keys to it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("oasmc_gym.sb3 needs stable-baselines3: pip install 'oasmc-gym[rl]'") from exc

from oasmc_gym.vector import OasmcCartPoleVectorEnv, OasmcPendulumVectorEnv, OasmcVectorEnv, check_num_envs

__all__ = ["OasmcSB3VecEnv", "make_vec_env"]

_VECTOR = {
    "OasmcPendulum-v0": OasmcPendulumVectorEnv,
    "OasmcCartPole-v0": OasmcCartPoleVectorEnv,
}


#: The largest float32: SB3 stores rewards, episode returns (``VecMonitor``)
#: and advantages as float32.
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class OasmcSB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over an :class:`oasmc_gym.vector.OasmcVectorEnv` (SameStep autoreset).

    Rewards are float32, as SB3's buffers and ``VecMonitor`` store them. A
    configuration whose reward bound does not fit float32 is refused with a
    ValueError: the bound on one step's ``|reward|`` and, with a time limit,
    on an episode's ``|return|`` (see ``OasmcEnv`` for the bound: the stage
    cost with errors at the observation bounds and full input, plus the fall
    penalty) must be at most 3.4e38. Large ``Q``, ``R`` or actuator limits
    (``R = 1e100``, ``max_force = 1e38``) are therefore for the Gymnasium
    envs, whose rewards are float64.
    """

    def __init__(self, vec: OasmcVectorEnv) -> None:
        if not isinstance(vec, OasmcVectorEnv):
            raise TypeError(f"OasmcSB3VecEnv needs an oasmc_gym.vector.OasmcVectorEnv, got {type(vec).__name__}")
        if vec.metadata["autoreset_mode"] != gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError("OasmcSB3VecEnv needs a vector env with autoreset_mode=SAME_STEP")
        step_bound, episode_bound = vec._reward_bounds
        if step_bound > _FLOAT32_MAX:
            raise ValueError(
                f"the reward of one step can reach {step_bound:.3e}, beyond float32 (SB3's reward dtype, max "
                f"{_FLOAT32_MAX:.3e}): lower Q, R or the actuator limit, or use the Gymnasium env (float64 rewards)"
            )
        if vec._max_episode_steps is not None and episode_bound > _FLOAT32_MAX:
            raise ValueError(
                f"an episode's return can reach {episode_bound:.3e} over max_episode_steps = "
                f"{vec._max_episode_steps}, beyond float32 (VecMonitor's and SB3's dtype, max {_FLOAT32_MAX:.3e}): "
                "lower Q, R, the actuator limit or max_episode_steps"
            )
        self.vec = vec
        self._actions: np.ndarray | None = None
        #: The one empty info dict shared by the sub-envs with nothing to report in a step.
        self._no_info: dict[str, Any] = {}
        super().__init__(vec.num_envs, vec.single_observation_space, vec.single_action_space)

    def reset(self) -> VecEnvObs:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        if any(self._options):
            raise ValueError("per-env reset options are not supported by OasmcSB3VecEnv; use the Gymnasium vector env")
        obs, _ = self.vec.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Checks ``actions`` (what ``step(actions)`` passes): real numbers, one per sub-env."""
        n = self.num_envs
        if (isinstance(actions, np.ndarray) and actions.dtype == np.bool_) or not _is_real_array(actions):
            raise TypeError(
                f"OasmcSB3VecEnv.step(actions): actions must be an array of n_envs={n} real numbers "
                f"(shape ({n}, 1) or ({n},)), got {type(actions).__name__}"
            )
        arr = np.asarray(actions, dtype=np.float64)
        if arr.size != n or arr.ndim > 2 or (arr.ndim == 2 and arr.shape[1] != 1):
            raise ValueError(
                f"OasmcSB3VecEnv.step(actions): actions must have shape ({n}, 1) or ({n},), got {arr.shape}"
            )
        self._actions = arr.reshape(n, 1)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError(
                "OasmcSB3VecEnv.step_wait() needs actions: call venv.step(actions), or step_async(actions) first"
            )
        actions, self._actions = self._actions, None
        if self._no_info:
            keys = sorted(map(str, self._no_info))
            self._no_info = {}
            raise RuntimeError(
                f"an entry of the previous step's infos was written into (keys {keys}): the sub-envs with "
                "nothing to report share one empty dict (see oasmc_gym.sb3); copy an entry before adding keys"
            )
        obs, rew, term, trunc, info = self.vec.step(actions)
        dones = term | trunc
        infos: list[dict[str, Any]] = [self._no_info] * self.num_envs
        for i in np.flatnonzero(dones):
            entry: dict[str, Any] = {
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(trunc[i] and not term[i]),
            }
            if info["final_info"]["diverged"][i]:
                entry["diverged"] = True
            infos[i] = entry
        return obs, rew.astype(np.float32), dones, infos

    def close(self) -> None:
        self.vec.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attributes of the sub-envs' configuration (shared by all sub-envs)."""
        value = getattr(self.vec.single_env, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("the sub-envs live in Rust; build a new vec env with other keyword arguments")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        raise NotImplementedError(f"env_method({method_name!r}) is not available: the sub-envs live in Rust")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def _is_real_array(value: Any) -> bool:
    try:
        arr = np.asarray(value)
    except Exception:  # ragged lists etc.
        return False
    return arr.dtype.kind in "iuf"


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    per_env_kwargs: Sequence[Mapping[str, Any]] | None = None,
    max_episode_steps: int | None = None,
    num_threads: int = 1,
    monitor: bool = True,
) -> VecEnv:
    """The SB3 counterpart of ``stable_baselines3.common.env_util.make_vec_env`` on the native batch.

    ``env_id`` is ``"OasmcPendulum-v0"`` or ``"OasmcCartPole-v0"`` (optionally
    prefixed ``"oasmc_gym:"``); ``seed`` seeds sub-env ``i`` with ``seed + i``;
    ``monitor`` wraps the result in SB3's ``VecMonitor`` (episode returns and
    lengths for logging), as SB3's own helper wraps each env in ``Monitor``.
    """
    key = env_id.split(":", 1)[1] if env_id.startswith("oasmc_gym:") else env_id
    if key not in _VECTOR:
        raise ValueError(f"unknown env id {env_id!r}: expected one of {sorted(_VECTOR)}")
    n_envs = check_num_envs(n_envs, "n_envs")  # before anything is allocated
    vec = _VECTOR[key](
        n_envs,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        max_episode_steps=max_episode_steps,
        num_threads=num_threads,
        per_env_kwargs=per_env_kwargs,
        **dict(env_kwargs or {}),
    )
    venv: VecEnv = OasmcSB3VecEnv(vec)
    if seed is not None:
        venv.seed(seed)
    if monitor:
        venv = VecMonitor(venv)
    return venv
