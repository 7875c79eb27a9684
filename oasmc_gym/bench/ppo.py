"""The PPO baseline: training, shipped policies and evaluation on the paper's plants.

PPO (stable-baselines3) is trained on the native Rust batch
(:func:`oasmc_gym.sb3.make_vec_env`) with ``VecNormalize``; its hyperparameters,
with a reason for every non-default choice, live in ``ppo_hyperparams.toml``
next to this module (see ``../../shared/RL_NOTES.md`` for the pitfalls they
address). A trained policy is loaded with its *frozen* normalization
statistics and behaves like the controllers of :mod:`oasmc_gym.control`:

>>> import gymnasium as gym, oasmc_gym
>>> from oasmc_gym.bench.ppo import load_policy
>>> policy = load_policy("OasmcCartPole-v0")          # the shipped policy
>>> env = gym.make("OasmcCartPole-v0")
>>> obs, _ = env.reset(seed=0)
>>> action, _ = policy.predict(obs)                    # raw observation in, action in [-1, 1]

``stable_baselines3.common.evaluation.evaluate_policy(policy, env)`` works on a
plain Gymnasium env, and :func:`evaluate` scores any policy (PPO or a
controller) on seeded episodes in one native batch.

Command line (``python -m oasmc_gym.bench.ppo --help``)::

    python -m oasmc_gym.bench.ppo train OasmcCartPole-v0 --seed 0 --out runs/cp0
    python -m oasmc_gym.bench.ppo evaluate OasmcCartPole-v0 --seeds 20000:20020
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import gymnasium as gym
from gymnasium.vector import AutoresetMode

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    try:
        import tomli as tomllib
    except ImportError as exc:
        raise ImportError("oasmc_gym.bench.ppo on Python 3.10 needs tomli: pip install tomli") from exc

try:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("oasmc_gym.bench.ppo needs stable-baselines3 and torch: pip install 'oasmc-gym[rl]'") from exc

import oasmc_gym  # noqa: F401  (registers the ids)
from oasmc_gym.sb3 import make_vec_env
from oasmc_gym.vector import OasmcCartPoleVectorEnv, OasmcPendulumVectorEnv, OasmcVectorEnv

__all__ = [
    "ENV_IDS",
    "HYPERPARAMS_FILE",
    "PPOPolicy",
    "TrainResult",
    "EpisodeResult",
    "load_hyperparams",
    "train",
    "load_policy",
    "shipped_policy_paths",
    "evaluate",
    "summarize",
    "train_all",
    "compare",
    "ship",
    "TEST_SEEDS",
]

#: The env ids with a PPO baseline.
ENV_IDS: tuple[str, ...] = ("OasmcPendulum-v0", "OasmcCartPole-v0")
#: The hyperparameter file, shipped inside ``oasmc_gym.bench``.
HYPERPARAMS_FILE = "ppo_hyperparams.toml"
#: Where the shipped policies live, inside ``oasmc_gym.bench``.
POLICY_DIR = "policies"

_VECTOR: dict[str, type[OasmcVectorEnv]] = {
    "OasmcPendulum-v0": OasmcPendulumVectorEnv,
    "OasmcCartPole-v0": OasmcCartPoleVectorEnv,
}

#: ``policy.activation_fn`` names.
_ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "elu": torch.nn.ELU,
    "leaky_relu": torch.nn.LeakyReLU,
}


def _key(env_id: str) -> str:
    key = env_id.split(":", 1)[1] if env_id.startswith("oasmc_gym:") else env_id
    if key not in _VECTOR:
        raise ValueError(f"unknown env id {env_id!r}: expected one of {list(ENV_IDS)}")
    return key


# --------------------------------------------------------------------------
# Hyperparameters
# --------------------------------------------------------------------------
def load_hyperparams(env_id: str) -> dict[str, Any]:
    """The PPO hyperparameters of ``env_id`` from the shipped ``ppo_hyperparams.toml``.

    Returns a fresh nested dict (safe to modify) with the tables ``ppo``
    (``stable_baselines3.PPO`` keyword arguments), ``policy`` (``net_arch``,
    ``activation_fn``, ``log_std_init``...), ``vecnormalize``, ``env`` (the
    training env's keyword arguments, ``max_episode_steps`` included),
    ``env_groups`` (per-sub-env overrides), ``eval`` (the learning curve's
    held-out episodes), ``reason`` (why each non-default value was chosen) and
    the top-level ``n_envs``, ``total_timesteps``, ``seeds``, ``reward_scale``,
    ``checkpoint_every``.
    """
    key = _key(env_id)
    text = resources.files("oasmc_gym.bench").joinpath(HYPERPARAMS_FILE).read_text(encoding="utf-8")
    table = tomllib.loads(text)
    if key not in table:
        raise KeyError(f"{HYPERPARAMS_FILE} has no table [{key!r}]")
    return copy.deepcopy(table[key])


def _set_dotted(hp: dict[str, Any], dotted: str, value: Any) -> None:
    """``hp["a"]["b"] = value`` for ``dotted == "a.b"`` (creating tables as needed)."""
    parts = dotted.split(".")
    node = hp
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ValueError(f"cannot set {dotted!r}: {p!r} is not a table")
    node[parts[-1]] = value


# --------------------------------------------------------------------------
# Policies
# --------------------------------------------------------------------------
class PPOPolicy:
    """A trained PPO policy with frozen observation normalization.

    ``predict`` follows the stable-baselines3 convention and takes **raw** env
    observations (it applies the saved ``VecNormalize`` statistics itself), so
    the policy is used exactly like a controller of :mod:`oasmc_gym.control`.

    Args:
        model: the trained ``PPO`` model.
        obs_rms: the observation statistics (``VecNormalize.obs_rms``); ``None``
            for a model trained without observation normalization.
        clip_obs: ``VecNormalize.clip_obs``.
        epsilon: ``VecNormalize.epsilon``.
        env_id: the env the policy was trained on (informational).
    """

    def __init__(
        self,
        model: PPO,
        obs_rms: RunningMeanStd | None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        env_id: str | None = None,
    ) -> None:
        self.model = model
        self.obs_rms = copy.deepcopy(obs_rms)
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.env_id = env_id
        self.observation_space = model.observation_space
        self.action_space = model.action_space
        assert isinstance(self.action_space, gym.spaces.Box)
        self._low = self.action_space.low.astype(np.float32)
        self._high = self.action_space.high.astype(np.float32)

    @classmethod
    def from_vecnormalize(cls, model: PPO, venv: VecNormalize | None, env_id: str | None = None) -> PPOPolicy:
        """A policy from a model and its (training) ``VecNormalize``; the statistics are copied."""
        if venv is None or not venv.norm_obs:
            return cls(model, None, env_id=env_id)
        return cls(model, venv.obs_rms, venv.clip_obs, venv.epsilon, env_id=env_id)

    def normalize(self, observation: ArrayLike) -> NDArray[np.float32]:
        """Raw observations -> the network's input (frozen ``VecNormalize`` transform)."""
        obs = np.asarray(observation, dtype=np.float64)
        if self.obs_rms is None:
            return obs.astype(np.float32)
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Actions in [-1, 1] (float32) for raw observations, SB3 style.

        ``observation`` has shape (obs_dim,) (returns shape (1,)) or
        (n_envs, obs_dim) (returns (n_envs, 1)). ``state`` and
        ``episode_start`` are accepted for the SB3 convention and passed
        through (the MLP policy has no recurrent state). ``deterministic``
        defaults to True, the evaluation mode (SB3's own default is False).
        """
        obs = np.asarray(observation)
        dim = int(np.prod(self.observation_space.shape))  # type: ignore[arg-type]
        if obs.ndim not in (1, 2) or obs.shape[-1] != dim:
            raise ValueError(f"observation must have shape ({dim},) or (n_envs, {dim}), got {obs.shape}")
        single = obs.ndim == 1
        batch = self.normalize(obs[None, :] if single else obs)
        with torch.no_grad():
            actions, _ = self.model.policy.predict(batch, deterministic=deterministic)
        actions = np.clip(np.asarray(actions, dtype=np.float32).reshape(batch.shape[0], -1), self._low, self._high)
        return (actions[0] if single else actions), state

    def reset(self, n_envs: int | None = None) -> None:
        """No-op (no internal state); for symmetry with the controllers."""

    def __repr__(self) -> str:
        return f"PPOPolicy(env_id={self.env_id!r}, net_arch={self.model.policy.net_arch})"


def shipped_policy_paths(env_id: str) -> tuple[Path, Path]:
    """``(model.zip, vecnormalize.pkl)`` of the policy shipped for ``env_id`` (may not exist)."""
    key = _key(env_id)
    base = resources.files("oasmc_gym.bench").joinpath(POLICY_DIR)
    return Path(str(base.joinpath(f"{key}.zip"))), Path(str(base.joinpath(f"{key}_vecnormalize.pkl")))


def _policy_files(env_id: str, path: str | os.PathLike[str] | None) -> tuple[Path, Path]:
    if path is None:
        return shipped_policy_paths(env_id)
    p = Path(path)
    if p.is_dir():
        # A training output directory (model.zip + vecnormalize.pkl) or a policy folder.
        for model_name, stats_name in (
            ("model.zip", "vecnormalize.pkl"),
            (f"{_key(env_id)}.zip", f"{_key(env_id)}_vecnormalize.pkl"),
        ):
            if (p / model_name).exists():
                return p / model_name, p / stats_name
        raise FileNotFoundError(f"no model.zip or {_key(env_id)}.zip in directory {p}")
    if p.suffix != ".zip":
        p = p.with_name(p.name + ".zip")
    stem = p.name[: -len(".zip")]
    # <name>.zip pairs with <name>_vecnormalize.pkl; model.zip / best_model.zip with vecnormalize.pkl / best_vecnormalize.pkl.
    candidates = [p.with_name(f"{stem}_vecnormalize.pkl")]
    if stem.endswith("model"):
        candidates.append(p.with_name(f"{stem[: -len('model')]}vecnormalize.pkl"))
    stats = next((c for c in candidates if c.exists()), candidates[0])
    return p, stats


def load_policy(env_id: str, path: str | os.PathLike[str] | None = None, *, device: str = "cpu") -> PPOPolicy:
    """Load a PPO policy with its frozen ``VecNormalize`` statistics.

    Args:
        env_id: ``"OasmcPendulum-v0"`` or ``"OasmcCartPole-v0"``.
        path: ``None`` for the shipped policy (``oasmc_gym/bench/policies/<env_id>.zip``
            and ``<env_id>_vecnormalize.pkl``); a model ``.zip`` (its statistics
            are the sibling ``<name>_vecnormalize.pkl``, or ``vecnormalize.pkl``
            beside ``model.zip``); or a directory holding either pair (a
            :func:`train` output directory).
        device: torch device (default CPU).

    Raises:
        FileNotFoundError: the model or its statistics do not exist.
        ValueError: the model does not fit the env's spaces.
    """
    key = _key(env_id)
    model_path, stats_path = _policy_files(key, path)
    if not model_path.is_file():
        raise FileNotFoundError(f"PPO model not found: {model_path}")
    if not stats_path.is_file():
        raise FileNotFoundError(
            f"VecNormalize statistics not found: {stats_path} (a policy needs the statistics it was trained with)"
        )
    # The saved schedules are closures; replace them (they only matter for training).
    custom = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    model = PPO.load(str(model_path), device=device, custom_objects=custom)
    venv = make_vec_env(key, 1, monitor=False)
    try:
        if model.observation_space.shape != venv.observation_space.shape or model.action_space != venv.action_space:
            raise ValueError(
                f"{model_path} does not fit {key}: observation shape {model.observation_space.shape} "
                f"vs {venv.observation_space.shape}, action space {model.action_space} vs {venv.action_space}"
            )
        stats = VecNormalize.load(str(stats_path), venv)
    finally:
        venv.close()
    stats.training = False
    stats.norm_reward = False
    return PPOPolicy.from_vecnormalize(model, stats, env_id=key)


# --------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeResult:
    """One deterministic evaluation episode."""

    seed: int | None
    #: Sum of env rewards (fall penalty included).
    episode_return: float
    #: ``-episode_return``: Σ(eᵀQe + Ru²)·dt, plus the fall penalty if the episode terminated.
    cost: float
    steps: int
    terminated: bool
    truncated: bool
    #: Largest |u| applied (physical units).
    max_abs_u: float
    #: The final true state.
    final_state: tuple[float, ...]


def evaluate(
    policy: Any,
    env_id: str,
    seeds: Sequence[int | None],
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    states: ArrayLike | None = None,
    max_episode_steps: int | None = None,
    deterministic: bool = True,
) -> list[EpisodeResult]:
    """Run one episode per seed, all in one native batch, and return per-episode results.

    Sub-env ``i`` is ``gymnasium.make(env_id, **env_kwargs)`` reset with
    ``seed=seeds[i]`` (and ``options={"state": states[i]}`` if given), so the
    episodes equal ``oasmc_gym.rollout(env, ctrl, seed=s)`` for a controller.

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start,
            deterministic)`` on batches: a :class:`PPOPolicy`, a controller of
            :mod:`oasmc_gym.control` (reset here for the batch), an SB3 model
            trained on raw observations.
        seeds: one reset seed per episode.
        env_kwargs: the env's keyword arguments (default: the registered env).
        states: exact initial states, shape (len(seeds), obs_dim) or (obs_dim,) for all.
        max_episode_steps: the time limit (default: the id's).
    """
    key = _key(env_id)
    n = len(seeds)
    if n == 0:
        raise ValueError("seeds must not be empty")
    vec = _VECTOR[key](
        n, autoreset_mode=AutoresetMode.SAME_STEP, max_episode_steps=max_episode_steps, **dict(env_kwargs or {})
    )
    try:
        options = None
        if states is not None:
            st = np.asarray(states, dtype=np.float64)
            if st.ndim == 1:
                st = np.broadcast_to(st, (n, st.shape[0]))
            options = {"state": np.ascontiguousarray(st)}
        obs, _ = vec.reset(seed=[None if s is None else int(s) for s in seeds], options=options)
        if hasattr(policy, "reset"):
            try:
                policy.reset(n)
            except TypeError:
                policy.reset()
        returns = np.zeros(n)
        steps = np.zeros(n, dtype=np.int64)
        max_u = np.zeros(n)
        term = np.zeros(n, dtype=bool)
        trunc = np.zeros(n, dtype=bool)
        final = np.zeros((n, vec.single_observation_space.shape[0]))
        active = np.ones(n, dtype=bool)
        starts = np.ones(n, dtype=bool)
        pstate = None
        while active.any():
            actions, pstate = policy.predict(obs, state=pstate, episode_start=starts, deterministic=deterministic)
            starts[:] = False
            obs, rew, te, tr, info = vec.step(np.asarray(actions, dtype=np.float32).reshape(n, -1))
            returns[active] += rew[active]
            steps[active] += 1
            max_u[active] = np.maximum(max_u[active], np.abs(info["u"][active]))
            done = (te | tr) & active
            if done.any():
                term[done] = te[done]
                trunc[done] = tr[done] & ~te[done]
                src = info["final_obs"] if "final_obs" in info else obs
                for i in np.flatnonzero(done):
                    final[i] = np.asarray(src[i], dtype=np.float64)
                active &= ~done
        return [
            EpisodeResult(
                seed=None if seeds[i] is None else int(seeds[i]),  # type: ignore[arg-type]
                episode_return=float(returns[i]),
                cost=float(-returns[i]),
                steps=int(steps[i]),
                terminated=bool(term[i]),
                truncated=bool(trunc[i]),
                max_abs_u=float(max_u[i]),
                final_state=tuple(float(v) for v in final[i]),
            )
            for i in range(n)
        ]
    finally:
        vec.close()


def summarize(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Mean/std/max cost, number of falls (terminations) and episodes."""
    costs = np.array([r.cost for r in results])
    return {
        "mean_cost": float(costs.mean()),
        "std_cost": float(costs.std()),
        "max_cost": float(costs.max()),
        "median_cost": float(np.median(costs)),
        "falls": int(sum(r.terminated for r in results)),
        "n_episodes": len(results),
    }


# --------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train` produced (all paths inside ``out_dir``)."""

    env_id: str
    seed: int
    out_dir: Path
    #: The final model and its VecNormalize statistics.
    model_path: Path
    vecnormalize_path: Path
    #: The checkpoint with the lowest mean validation cost (``best_model.zip``).
    best_model_path: Path
    best_vecnormalize_path: Path
    #: The learning curve (deterministic validation episodes), CSV and JSON.
    learning_curve_csv: Path
    learning_curve_json: Path
    #: Periodic checkpoints ``(model.zip, vecnormalize.pkl)``.
    checkpoints: list[tuple[Path, Path]]
    total_timesteps: int
    wall_time_s: float
    hyperparams: dict[str, Any]
    #: Rows of the learning curve (timesteps, mean_cost, falls, ...).
    learning_curve: list[dict[str, Any]] = field(default_factory=list)
    best_timesteps: int = 0
    best_mean_cost: float = math.inf

    def to_json(self) -> dict[str, Any]:
        """A JSON-serializable summary."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, Path):
                d[k] = str(v)
        d["checkpoints"] = [[str(a), str(b)] for a, b in self.checkpoints]
        return d


class _ScaleReward(VecEnvWrapper):
    """Multiplies rewards by a constant (before ``VecNormalize``; the monitor below keeps raw returns)."""

    def __init__(self, venv: VecEnv, scale: float) -> None:
        super().__init__(venv)
        self.scale = float(scale)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rew, done, infos = self.venv.step_wait()
        return obs, rew * self.scale, done, infos


def _linear_schedule(start: float, end_fraction: float) -> Callable[[float], float]:
    """``progress_remaining`` (1 -> 0) to a learning rate decaying linearly to ``end_fraction * start``."""

    def schedule(progress_remaining: float) -> float:
        return start * (end_fraction + (1.0 - end_fraction) * progress_remaining)

    return schedule


def _ppo_kwargs(hp: Mapping[str, Any]) -> dict[str, Any]:
    ppo = dict(hp.get("ppo", {}))
    lr = float(ppo.pop("learning_rate", 3e-4))
    schedule = ppo.pop("lr_schedule", "constant")
    end_fraction = float(ppo.pop("lr_end_fraction", 0.0))
    if schedule == "linear":
        ppo["learning_rate"] = _linear_schedule(lr, end_fraction)
    elif schedule == "constant":
        ppo["learning_rate"] = lr
    else:
        raise ValueError(f"ppo.lr_schedule must be 'constant' or 'linear', got {schedule!r}")
    policy = dict(hp.get("policy", {}))
    act = policy.pop("activation_fn", "tanh")
    if act not in _ACTIVATIONS:
        raise ValueError(f"policy.activation_fn must be one of {sorted(_ACTIVATIONS)}, got {act!r}")
    policy["activation_fn"] = _ACTIVATIONS[act]
    if "net_arch" in policy and isinstance(policy["net_arch"], Mapping):
        policy["net_arch"] = {k: list(v) for k, v in policy["net_arch"].items()}
    ppo["policy_kwargs"] = policy
    return ppo


def _per_env_kwargs(hp: Mapping[str, Any], n_envs: int) -> list[dict[str, Any]] | None:
    groups = hp.get("env_groups") or []
    if not groups:
        return None
    per: list[dict[str, Any]] = [{} for _ in range(n_envs)]
    i = n_envs
    for g in groups:
        g = dict(g)
        k = int(g.pop("n_envs"))
        g.pop("reason", None)
        i -= k
        if i < 0:
            raise ValueError(f"env_groups ask for more sub-envs than n_envs = {n_envs}")
        for j in range(i, i + k):
            per[j] = dict(g)
    return per


def _make_training_env(hp: Mapping[str, Any], env_id: str, seed: int) -> VecNormalize:
    env_kwargs = dict(hp.get("env", {}))
    max_steps = env_kwargs.pop("max_episode_steps", None)
    n_envs = int(hp["n_envs"])
    venv: VecEnv = make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        env_kwargs=env_kwargs,
        per_env_kwargs=_per_env_kwargs(hp, n_envs),
        max_episode_steps=max_steps,
        monitor=True,
    )
    scale = float(hp.get("reward_scale", 1.0))
    if scale != 1.0:
        venv = _ScaleReward(venv, scale)
    vn = dict(hp.get("vecnormalize", {}))
    vn.setdefault("gamma", hp.get("ppo", {}).get("gamma", 0.99))
    return VecNormalize(venv, training=True, **vn)


class _CurveCallback(BaseCallback):
    """Every ``eval_every`` timesteps: deterministic validation episodes -> learning curve;
    every ``checkpoint_every`` timesteps: model + VecNormalize checkpoint; keeps the best."""

    def __init__(
        self,
        env_id: str,
        out_dir: Path,
        hp: Mapping[str, Any],
        checkpoint_every: int | None,
        t0: float,
    ) -> None:
        super().__init__()
        ev = dict(hp.get("eval", {}))
        self.env_id = env_id
        self.out_dir = out_dir
        self.eval_every = int(ev.get("every", 50_000))
        start = int(ev.get("seed_start", 10_000))
        self.seeds = list(range(start, start + int(ev.get("n_episodes", 10))))
        self.env_kwargs = dict(ev.get("env_kwargs", {}))
        self.extra_states: dict[str, list[float]] = {k: list(v) for k, v in dict(ev.get("states", {})).items()}
        self.checkpoint_every = checkpoint_every
        self.t0 = t0
        self.rows: list[dict[str, Any]] = []
        self.checkpoints: list[tuple[Path, Path]] = []
        self.best_cost = math.inf
        self.best_timesteps = 0
        self._next_eval = 0
        self._next_ckpt = checkpoint_every or 0

    def _venv(self) -> VecNormalize:
        venv = self.model.get_env()
        assert isinstance(venv, VecNormalize)
        return venv

    def _on_training_start(self) -> None:
        self._evaluate()  # the untrained policy: the curve's first point
        self._next_eval = self.eval_every

    def _on_step(self) -> bool:
        t = self.num_timesteps
        if self.checkpoint_every and t >= self._next_ckpt:
            self._checkpoint()
            while self._next_ckpt <= t:
                self._next_ckpt += self.checkpoint_every
        if t >= self._next_eval:
            self._evaluate()
            while self._next_eval <= t:
                self._next_eval += self.eval_every
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
            self._evaluate()

    def _checkpoint(self) -> None:
        d = self.out_dir / "checkpoints"
        d.mkdir(parents=True, exist_ok=True)
        m = d / f"model_{self.num_timesteps}_steps.zip"
        s = d / f"model_{self.num_timesteps}_steps_vecnormalize.pkl"
        self.model.save(m)
        self._venv().save(str(s))
        self.checkpoints.append((m, s))

    def _evaluate(self) -> None:
        policy = PPOPolicy.from_vecnormalize(self.model, self._venv(), env_id=self.env_id)  # type: ignore[arg-type]
        res = evaluate(policy, self.env_id, self.seeds, self.env_kwargs)
        row: dict[str, Any] = {"timesteps": int(self.num_timesteps), "wall_time_s": round(time.time() - self.t0, 2)}
        row.update(summarize(res))
        row["mean_return"] = -row["mean_cost"]
        for name, state in self.extra_states.items():
            r = evaluate(policy, self.env_id, [self.seeds[0]], self.env_kwargs, states=state)[0]
            row[f"{name}_cost"] = r.cost
            row[f"{name}_fell"] = int(r.terminated)
        buf = self.model.ep_info_buffer
        row["train_ep_return_mean"] = float(np.mean([e["r"] for e in buf])) if buf else float("nan")
        row["train_ep_len_mean"] = float(np.mean([e["l"] for e in buf])) if buf else float("nan")
        std = getattr(self.model.policy, "log_std", None)
        row["action_std"] = float(torch.exp(std.detach()).mean()) if std is not None else float("nan")
        self.rows.append(row)
        if row["mean_cost"] < self.best_cost:
            self.best_cost = row["mean_cost"]
            self.best_timesteps = row["timesteps"]
            self.model.save(self.out_dir / "best_model.zip")
            self._venv().save(str(self.out_dir / "best_vecnormalize.pkl"))
        self._write()
        if self.verbose or os.environ.get("OASMC_PPO_VERBOSE"):
            print(
                f"[{self.env_id}] t={row['timesteps']:>9d} {row['wall_time_s']:7.1f}s "
                f"val cost {row['mean_cost']:10.3f} falls {row['falls']} "
                + " ".join(f"{k}={row[f'{k}_cost']:.1f}" for k in self.extra_states)
                + f" std {row['action_std']:.3f} train_ret {row['train_ep_return_mean']:.2f}",
                flush=True,
            )

    def _write(self) -> None:
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        with open(self.out_dir / "learning_curve.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)
        with open(self.out_dir / "learning_curve.json", "w") as f:
            json.dump({"env_id": self.env_id, "validation_seeds": self.seeds, "rows": self.rows}, f, indent=1)


def train(
    env_id: str,
    seed: int,
    total_timesteps: int | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    progress_bar: bool = False,
    checkpoint_every: int | None = None,
    callback: BaseCallback | Sequence[BaseCallback] | None = None,
    *,
    hyperparams: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    verbose: int = 0,
) -> TrainResult:
    """Train PPO on ``env_id`` with the shipped hyperparameters.

    The training env is :func:`oasmc_gym.sb3.make_vec_env` (the native batch,
    sub-env ``i`` seeded ``seed + i``) under ``VecNormalize``. The learning
    curve evaluates the deterministic policy on held-out seeded episodes of
    the *benchmark* env (the ``eval`` table: the registered env, remaining-
    horizon fall penalty, seeds never used for training) every
    ``eval.every`` timesteps; the lowest-cost point is kept as ``best_model.zip``.

    Args:
        env_id: ``"OasmcPendulum-v0"`` or ``"OasmcCartPole-v0"``.
        seed: training seed (torch, PPO sampling and the env batch).
        total_timesteps: default: the hyperparameter file's.
        out_dir: where to write ``model.zip``, ``vecnormalize.pkl``,
            ``best_model.zip``, ``best_vecnormalize.pkl``, ``checkpoints/``,
            ``learning_curve.csv``/``.json`` and ``train_info.json``
            (default ``./ppo_runs/<env_id>_seed<seed>``).
        progress_bar: SB3's progress bar (needs tqdm and rich).
        checkpoint_every: timesteps between checkpoints (default: the file's
            ``checkpoint_every``; 0 disables them).
        callback: extra SB3 callback(s).
        hyperparams: a full hyperparameter dict replacing the file's table.
        overrides: dotted keys replacing single values, e.g. ``{"ppo.gamma": 0.995}``.
        verbose: SB3 verbosity; > 0 also prints the learning curve.
    """
    key = _key(env_id)
    hp = copy.deepcopy(dict(hyperparams)) if hyperparams is not None else load_hyperparams(key)
    for dotted, value in (overrides or {}).items():
        _set_dotted(hp, dotted, value)
    if total_timesteps is None:
        total_timesteps = int(hp["total_timesteps"])
    if checkpoint_every is None:
        checkpoint_every = int(hp.get("checkpoint_every", 0)) or None
    out = Path(out_dir) if out_dir is not None else Path("ppo_runs") / f"{key}_seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(hp.get("torch_threads", 1)))

    t0 = time.time()
    venv = _make_training_env(hp, key, seed)
    try:
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=verbose, **_ppo_kwargs(hp))
        curve = _CurveCallback(key, out, hp, checkpoint_every, t0)
        curve.verbose = verbose
        cbs: list[BaseCallback] = [curve]
        if callback is not None:
            cbs += [callback] if isinstance(callback, BaseCallback) else list(callback)
        model.learn(total_timesteps=int(total_timesteps), callback=CallbackList(cbs), progress_bar=progress_bar)
        model.save(out / "model.zip")
        venv.save(str(out / "vecnormalize.pkl"))
    finally:
        venv.close()
    wall = time.time() - t0
    result = TrainResult(
        env_id=key,
        seed=int(seed),
        out_dir=out,
        model_path=out / "model.zip",
        vecnormalize_path=out / "vecnormalize.pkl",
        best_model_path=out / "best_model.zip",
        best_vecnormalize_path=out / "best_vecnormalize.pkl",
        learning_curve_csv=out / "learning_curve.csv",
        learning_curve_json=out / "learning_curve.json",
        checkpoints=curve.checkpoints,
        total_timesteps=int(model.num_timesteps),
        wall_time_s=wall,
        hyperparams=hp,
        learning_curve=curve.rows,
        best_timesteps=curve.best_timesteps,
        best_mean_cost=curve.best_cost,
    )
    info = result.to_json()
    info["versions"] = {
        "oasmc_gym": oasmc_gym.__version__,
        "stable_baselines3": sys.modules["stable_baselines3"].__version__,
        "torch": torch.__version__,
    }
    with open(out / "train_info.json", "w") as f:
        json.dump(info, f, indent=1, default=str)
    return result


# --------------------------------------------------------------------------
# All seeds, selection and shipping
# --------------------------------------------------------------------------
#: The reported test episodes: disjoint from training (seeds 0..) and validation (10000..) seeds.
TEST_SEEDS: tuple[int, ...] = tuple(range(20_000, 20_020))


def _train_job(job: tuple[str, int, str, int | None]) -> dict[str, Any]:
    env_id, seed, out, timesteps = job
    res = train(env_id, seed, timesteps, out, verbose=1 if os.environ.get("OASMC_PPO_VERBOSE") else 0)
    return {k: v for k, v in res.to_json().items() if k != "hyperparams"}


def train_all(
    out_root: str | os.PathLike[str],
    env_ids: Sequence[str] = ENV_IDS,
    seeds: Sequence[int] | None = None,
    workers: int = 2,
    total_timesteps: int | None = None,
) -> list[dict[str, Any]]:
    """Train every (env, seed) of the hyperparameter file in ``workers`` processes (one torch thread each).

    Runs go to ``out_root/<env_id>_seed<seed>``; longest jobs start first. Returns the
    :class:`TrainResult` summaries.
    """
    import multiprocessing as mp

    root = Path(out_root)
    jobs: list[tuple[str, int, str, int | None]] = []
    for env_id in env_ids:
        hp = load_hyperparams(env_id)
        for seed in seeds if seeds is not None else hp["seeds"]:
            jobs.append((_key(env_id), int(seed), str(root / f"{_key(env_id)}_seed{seed}"), total_timesteps))
    jobs.sort(key=lambda j: -(j[3] or int(load_hyperparams(j[0])["total_timesteps"])))
    if workers <= 1:
        return [_train_job(j) for j in jobs]
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=1) as pool:
        return pool.map(_train_job, jobs, chunksize=1)


def compare(
    env_id: str,
    policies: Mapping[str, Any],
    seeds: Sequence[int] = TEST_SEEDS,
    paper_state: Sequence[float] | None = None,
) -> dict[str, dict[str, Any]]:
    """Mean cost etc. of each policy on ``seeds`` (plus the paper's start if given), LQR and zero input included."""
    from oasmc_gym.control import LQR, ZeroInput

    env = gym.make(_key(env_id))
    allp: dict[str, Any] = {"lqr": LQR.from_env(env), "zero": ZeroInput.from_env(env), **policies}
    out: dict[str, dict[str, Any]] = {}
    for name, pol in allp.items():
        row: dict[str, Any] = summarize(evaluate(pol, env_id, list(seeds)))
        if paper_state is not None:
            r = evaluate(pol, env_id, [seeds[0]], states=list(paper_state))[0]
            row.update(paper_cost=r.cost, paper_fell=r.terminated, paper_final_state=list(r.final_state))
        out[name] = row
    return out


def ship(out_root: str | os.PathLike[str], env_ids: Sequence[str] = ENV_IDS) -> dict[str, Any]:
    """Pick, per env, the run whose best checkpoint has the lowest *validation* cost, copy it to
    ``oasmc_gym/bench/policies/`` (``<env_id>.zip`` + ``<env_id>_vecnormalize.pkl``), score every
    seed's best and final model beside LQR and zero input on :data:`TEST_SEEDS`, and write
    ``policies/training_summary.json``."""
    import shutil

    root = Path(out_root)
    dest = Path(str(resources.files("oasmc_gym.bench").joinpath(POLICY_DIR)))
    dest.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"test_seeds": list(TEST_SEEDS)}
    for env_id in env_ids:
        key = _key(env_id)
        runs = []
        for d in sorted(root.glob(f"{key}_seed*")):
            info = json.loads((d / "train_info.json").read_text())
            runs.append((d, info))
        if not runs:
            raise FileNotFoundError(f"no finished runs of {key} in {root}")
        best_dir, best_info = min(runs, key=lambda r: r[1]["best_mean_cost"])
        shutil.copyfile(best_dir / "best_model.zip", dest / f"{key}.zip")
        shutil.copyfile(best_dir / "best_vecnormalize.pkl", dest / f"{key}_vecnormalize.pkl")
        for d, info in runs:
            shutil.copyfile(d / "learning_curve.csv", dest / f"{key}_seed{info['seed']}_learning_curve.csv")
        pols: dict[str, Any] = {}
        for d, info in runs:
            pols[f"ppo_seed{info['seed']}_best"] = load_policy(key, d / "best_model.zip")
            pols[f"ppo_seed{info['seed']}_final"] = load_policy(key, d / "model.zip")
        pols["ppo_shipped"] = load_policy(key)
        ev = load_hyperparams(key).get("eval", {})
        paper = dict(ev.get("states", {})).get("paper")
        summary[key] = {
            "shipped_from": {"run": best_dir.name, "timesteps": best_info["best_timesteps"],
                             "validation_cost": best_info["best_mean_cost"]},
            "runs": [
                {"seed": info["seed"], "wall_time_s": info["wall_time_s"], "total_timesteps": info["total_timesteps"],
                 "best_timesteps": info["best_timesteps"], "best_validation_cost": info["best_mean_cost"]}
                for _, info in runs
            ],
            "test": compare(key, pols, TEST_SEEDS, paper),
            "file_sizes": {p.name: p.stat().st_size for p in (dest / f"{key}.zip", dest / f"{key}_vecnormalize.pkl")},
        }
    (dest / "training_summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


# --------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------
def _parse_seeds(text: str) -> list[int]:
    if ":" in text:
        a, b = text.split(":", 1)
        return list(range(int(a), int(b)))
    return [int(s) for s in text.split(",") if s]


def _parse_override(text: str) -> tuple[str, Any]:
    k, _, v = text.partition("=")
    if not _:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    return k.strip(), tomllib.loads(f"v = {v}")["v"]


def main(argv: Sequence[str] | None = None) -> int:
    """``train`` / ``evaluate`` from the command line."""
    ap = argparse.ArgumentParser(prog="python -m oasmc_gym.bench.ppo", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train PPO")
    t.add_argument("env_id")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--timesteps", type=int, default=None)
    t.add_argument("--out", default=None)
    t.add_argument("--checkpoint-every", type=int, default=None)
    t.add_argument("--set", action="append", default=[], type=_parse_override, metavar="KEY=TOML_VALUE")
    a = sub.add_parser("train-all", help="train every env and seed of the hyperparameter file, then ship")
    a.add_argument("--out", default="ppo_runs")
    a.add_argument("--workers", type=int, default=2)
    a.add_argument("--env", action="append", default=None, help="env id (repeatable; default: both)")
    a.add_argument("--no-ship", action="store_true")
    sp = sub.add_parser("ship", help="copy the best runs of --out into oasmc_gym/bench/policies and score them")
    sp.add_argument("--out", default="ppo_runs")
    sp.add_argument("--env", action="append", default=None)
    e = sub.add_parser("evaluate", help="evaluate a policy beside LQR and zero input")
    e.add_argument("env_id")
    e.add_argument("--path", default=None, help="model .zip or training directory (default: the shipped policy)")
    e.add_argument("--seeds", default="20000:20020")
    e.add_argument("--state", default=None, help="comma-separated exact initial state")
    args = ap.parse_args(argv)
    if args.cmd == "train":
        res = train(
            args.env_id,
            args.seed,
            args.timesteps,
            args.out,
            checkpoint_every=args.checkpoint_every,
            overrides=dict(args.set),
            verbose=1 if os.environ.get("OASMC_PPO_VERBOSE") else 0,
        )
        print(json.dumps({k: v for k, v in res.to_json().items() if k not in ("learning_curve", "hyperparams")}, indent=1))
        return 0
    if args.cmd in ("train-all", "ship"):
        envs = args.env or list(ENV_IDS)
        if args.cmd == "train-all":
            t0 = time.time()
            train_all(args.out, envs, workers=args.workers)
            print(f"trained in {time.time() - t0:.1f} s wall", flush=True)
            if args.no_ship:
                return 0
        print(json.dumps(ship(args.out, envs), indent=1, default=str))
        return 0
    from oasmc_gym.control import LQR, ZeroInput

    seeds = _parse_seeds(args.seeds)
    state = [float(v) for v in args.state.split(",")] if args.state else None
    env = gym.make(args.env_id)
    rows = {
        "ppo": load_policy(args.env_id, args.path),
        "lqr": LQR.from_env(env),
        "zero": ZeroInput.from_env(env),
    }
    for name, pol in rows.items():
        s = summarize(evaluate(pol, args.env_id, seeds, states=state))
        print(f"{name:5s} mean cost {s['mean_cost']:12.4f}  std {s['std_cost']:10.4f}  max {s['max_cost']:12.4f}  falls {s['falls']}/{s['n_episodes']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
