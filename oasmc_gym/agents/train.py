"""Training PPO, SAC and TD3 (stable-baselines3) on the paper's plants, over seeds.

Every run trains on the native Rust batch (:func:`oasmc_gym.sb3.make_vec_env`)
under ``VecNormalize``, with the hyperparameters of
``oasmc_gym/agents/hyperparams/<algo>.toml`` (every value with its reason). The
learning curve scores the deterministic policy on held-out validation episodes
of the *benchmark* env (its own fall penalty) with the normalization statistics
frozen; the lowest-cost point is kept as ``best_model.zip`` +
``best_vecnormalize.pkl`` and, when the exporter is available, exported as a
torch-free policy file. Seeds never overlap: training sub-env ``i`` of run seed
``s`` is reset with ``100 000 + 1000·s + i``, validation episodes use
10 000..19 999 and the reported test episodes 20 000.. (:data:`TEST_SEEDS`).

Files of a run folder (``out_dir``):

* ``model.zip``, ``vecnormalize.pkl``: the final model and its statistics;
* ``best_model.zip``, ``best_vecnormalize.pkl``: the selected checkpoint;
* with ``eval.average_steps = n``, every validation point also scores the exponential
  average of the policy's parameters over about ``n`` env steps (its own columns
  ``averaged_*`` in the curve), a candidate beside the network itself; the training does
  not change (an off-policy actor's validation cost can swing several-fold between
  points 5 000 steps apart, and an average of the iterates is steadier);
* ``checkpoints/t<steps>[_averaged]_model.zip`` / ``_vecnormalize.pkl``: with ``selection.checkpoints = k``
  in the hyperparameter table, the ``k`` checkpoints of lowest validation cost. At the end of
  the run each is scored on the selection set (the validation set with ``selection.n_episodes``
  starts per box) and the cheapest there becomes the selected checkpoint: 25 validation
  episodes rank checkpoints whose costs differ by a few percent mostly by chance;
* ``learning_curve.csv`` / ``.json``: one row per validation point;
* ``train_info.json``: algorithm, env, variant, seed, the full configuration,
  budget, wall time, library versions, best point, the command that reproduces it;
* ``policy.*``: the exported selected checkpoint (if ``oasmc_gym.agents.export`` exists);
* ``train.log``: the learning curve as text.

Command line: ``oasmc-bench train ALGO ENV --seeds 0-2`` (see ``oasmc-bench train --help``).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import math
import os
import platform
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from oasmc_gym._compat import tomllib

try:
    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.noise import (
        NormalActionNoise,
        OrnsteinUhlenbeckActionNoise,
    )
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    from oasmc_gym.agents.symmetric import ODD_POLICIES, MirroredReplayBuffer, SymmetricRunningMeanStd
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("oasmc_gym.agents.train needs stable-baselines3 and torch: pip install 'oasmc-gym[rl]'") from exc

import oasmc_gym
from oasmc_gym.agents.evaluate import (
    ENV_IDS,
    TEST_SEEDS,
    ValidationSet,
    env_key,
    validation_episodes,
    validation_score,
)
from oasmc_gym.agents.ship import (  # torch-free; reproduce_command is re-exported here
    parse_selection,
    reproduce_command,
    selection_set,
    variant_table,
)
from oasmc_gym.sb3 import make_vec_env

__all__ = [
    "ALGOS",
    "ENV_IDS",
    "HYPERPARAMS_DIR",
    "TEST_SEEDS",
    "TRAIN_SEED_BASE",
    "VARIANTS",
    "SB3Policy",
    "SeedOutcome",
    "TrainResult",
    "default_run_dir",
    "hyperparams_text",
    "library_versions",
    "load_hyperparams",
    "load_sb3_policy",
    "make_training_env",
    "model_kwargs",
    "reproduce_command",
    "toml_value",
    "train",
    "train_seeds",
]

#: The algorithms and their stable-baselines3 classes.
ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
#: Training variants: ``default`` (nominal plant) and ``robust`` (domain randomization).
VARIANTS: tuple[str, ...] = ("default", "robust")
#: The hyperparameter files ``<algo>.toml``.
HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")
#: Offset of the training seeds (disjoint from validation 10 000.. and test 20 000.. seeds).
TRAIN_SEED_BASE = 100_000

_ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "elu": torch.nn.ELU,
    "leaky_relu": torch.nn.LeakyReLU,
}


def _algo(algo: str) -> str:
    if not isinstance(algo, str) or algo.lower() not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}: expected one of {sorted(ALGOS)}")
    return algo.lower()


def _variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}: expected one of {list(VARIANTS)}")
    return variant


# --------------------------------------------------------------------------
# Hyperparameters
# --------------------------------------------------------------------------
def hyperparams_text(algo: str) -> str:
    """The text of the shipped ``hyperparams/<algo>.toml``."""
    return (HYPERPARAMS_DIR / f"{_algo(algo)}.toml").read_text("utf-8")


def load_hyperparams(algo: str, env_id: str, variant: str = "default") -> dict[str, Any]:
    """The hyperparameters of ``algo`` on ``env_id`` from ``hyperparams/<algo>.toml``.

    Returns a fresh nested dict with the tables ``algo`` (keyword arguments of
    the SB3 class, plus ``lr_schedule`` and for TD3 ``action_noise``),
    ``policy`` (``net_arch``, ``activation_fn``, ...), ``vecnormalize``, ``env``
    (the training env's keyword arguments, ``max_episode_steps`` included),
    ``env_groups`` (sub-envs with other keyword arguments, e.g. another start
    box), ``randomize`` (per-sub-env disturbance draws), ``eval`` (the
    validation set and its period), ``reason`` and the top-level ``n_envs``,
    ``total_timesteps``, ``seeds``, ``torch_threads``. The ``robust`` variant is
    the table's ``variants.robust`` merged over it.
    """
    key = env_key(env_id)
    table = tomllib.loads(hyperparams_text(algo))
    if key not in table:
        raise KeyError(f"hyperparams/{_algo(algo)}.toml has no table [{key!r}]")
    if _variant(variant) != "default" and variant not in table[key].get("variants", {}):
        raise ValueError(f"hyperparams/{_algo(algo)}.toml has no variant {variant!r} for {key}")
    return variant_table(table[key], variant)


def _set_dotted(hp: dict[str, Any], dotted: str, value: Any) -> None:
    """``hp["a"]["b"] = value`` for ``dotted == "a.b"`` (creating tables as needed)."""
    parts = dotted.split(".")
    node = hp
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ValueError(f"cannot set {dotted!r}: {p!r} is not a table")  # a bad key, not a type
    node[parts[-1]] = value


def toml_value(value: Any) -> str:
    """``value`` as a TOML value (inline tables for dicts): the text ``--set KEY=VALUE`` parses back."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as a TOML value")


def _linear_schedule(start: float, end_fraction: float) -> Callable[[float], float]:
    def schedule(progress_remaining: float) -> float:
        return start * (end_fraction + (1.0 - end_fraction) * progress_remaining)

    return schedule


def model_kwargs(algo: str, hp: Mapping[str, Any], n_actions: int) -> dict[str, Any]:
    """The stable-baselines3 keyword arguments of ``algo`` for a hyperparameter table:
    ``policy`` (``"MlpPolicy"`` or the odd policy class), ``policy_kwargs`` and the
    ``algo`` table with its learning-rate schedule and action noise built, and
    ``replay_buffer_class`` when ``algo.mirror_replay`` is set (SAC and TD3 only)."""
    kw = copy.deepcopy(dict(hp.get("algo", {})))
    lr = float(kw.pop("learning_rate", 3e-4 if algo != "td3" else 1e-3))
    schedule = kw.pop("lr_schedule", "constant")
    end_fraction = float(kw.pop("lr_end_fraction", 0.0))
    if schedule == "linear":
        kw["learning_rate"] = _linear_schedule(lr, end_fraction)
    elif schedule == "constant":
        kw["learning_rate"] = lr
    else:
        raise ValueError(f"algo.lr_schedule must be 'constant' or 'linear', got {schedule!r}")
    noise = kw.pop("action_noise", None)
    if noise is not None:
        kind, sigma = noise.get("kind", "normal"), float(noise["sigma"])
        if kind == "normal":
            kw["action_noise"] = NormalActionNoise(np.zeros(n_actions), sigma * np.ones(n_actions))
        elif kind == "ornstein_uhlenbeck":
            kw["action_noise"] = OrnsteinUhlenbeckActionNoise(
                np.zeros(n_actions), sigma * np.ones(n_actions), theta=float(noise.get("theta", 0.15))
            )
        else:
            raise ValueError(f"algo.action_noise.kind must be 'normal' or 'ornstein_uhlenbeck', got {kind!r}")
    mirror = kw.pop("mirror_replay", False)
    if not isinstance(mirror, bool):
        raise ValueError(f"algo.mirror_replay must be true or false, got {mirror!r}")
    if mirror:
        if algo == "ppo":
            raise ValueError("algo.mirror_replay needs a replay buffer: it applies to sac and td3, not ppo")
        kw["replay_buffer_class"] = MirroredReplayBuffer
    if "train_freq" in kw and isinstance(kw["train_freq"], list):
        kw["train_freq"] = (int(kw["train_freq"][0]), str(kw["train_freq"][1]))
    policy = copy.deepcopy(dict(hp.get("policy", {})))
    act = policy.pop("activation_fn", None)
    if act is not None:
        if act not in _ACTIVATIONS:
            raise ValueError(f"policy.activation_fn must be one of {sorted(_ACTIVATIONS)}, got {act!r}")
        policy["activation_fn"] = _ACTIVATIONS[act]
    if isinstance(policy.get("net_arch"), Mapping):
        policy["net_arch"] = {k: list(v) for k, v in policy["net_arch"].items()}
    odd = policy.pop("odd", False)
    if not isinstance(odd, bool):
        raise ValueError(f"policy.odd must be true or false, got {odd!r}")
    kw["policy"] = ODD_POLICIES[algo] if odd else "MlpPolicy"
    kw["policy_kwargs"] = policy
    return kw


# --------------------------------------------------------------------------
# The training env
# --------------------------------------------------------------------------
def _per_env_kwargs(hp: Mapping[str, Any], n_envs: int, rng: np.random.Generator) -> list[dict[str, Any]] | None:
    """Per-sub-env keyword arguments: the last sub-envs take the ``env_groups``
    overrides; ``randomize.disturbance`` draws each sub-env's sine amplitude,
    frequency and phase from the given ranges (one draw per sub-env for the
    whole run; ``false`` turns it off, e.g. in a variant whose env draws a
    ``random_sine`` per episode instead)."""
    groups = hp.get("env_groups") or []
    rand_table = hp.get("randomize", {}).get("disturbance", {})
    if rand_table is False:
        rand_table = {}
    if not isinstance(rand_table, Mapping):
        raise ValueError(f"randomize.disturbance must be a table or false, got {rand_table!r}")
    rand = dict(rand_table)
    if not groups and not rand:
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
    if rand:
        spec = hp.get("env", {}).get("disturbance") or {}
        base = dict(spec) if isinstance(spec, Mapping) else {}
        if base.get("kind") != "sine":
            raise ValueError("randomize.disturbance needs env.disturbance = a sine spec to start from")
        for j in range(n_envs):
            d = dict(base)
            for name in ("amplitude", "frequency", "phase"):
                if name in rand:
                    lo, hi = (float(v) for v in rand[name])
                    if rand.get(f"{name}_log", False):
                        d[name] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
                    else:
                        d[name] = float(rng.uniform(lo, hi))
            per[j]["disturbance"] = d
    return per


def _env_kwargs(table: Mapping[str, Any]) -> dict[str, Any]:
    """An ``env`` table as env keyword arguments (TOML arrays of ``param_ranges`` -> tuples)."""
    kw = copy.deepcopy(dict(table))
    if "param_ranges" in kw:
        kw["param_ranges"] = {k: tuple(v) for k, v in dict(kw["param_ranges"]).items()}
    return kw


def make_training_env(hp: Mapping[str, Any], env_id: str, seed: int) -> VecNormalize:
    """The training ``VecNormalize(VecMonitor(native batch))`` of a run seed."""
    env_kwargs = _env_kwargs(hp.get("env", {}))
    max_steps = env_kwargs.pop("max_episode_steps", None)
    n_envs = int(hp["n_envs"])
    train_seed = TRAIN_SEED_BASE + 1000 * int(seed)
    per = _per_env_kwargs(hp, n_envs, np.random.default_rng(train_seed))
    venv: VecEnv = make_vec_env(
        env_key(env_id),
        n_envs=n_envs,
        seed=train_seed,
        env_kwargs=env_kwargs,
        per_env_kwargs=per,
        max_episode_steps=max_steps,
        monitor=True,
    )
    vn = dict(hp.get("vecnormalize", {}))
    vn.setdefault("gamma", hp.get("algo", {}).get("gamma", 0.99))
    norm = VecNormalize(venv, training=True, **vn)
    if (hp.get("policy", {}).get("odd", False) or hp.get("algo", {}).get("mirror_replay", False)) and norm.norm_obs:
        # An odd policy mirrors the normalized observation, and a mirrored replay buffer holds
        # both halves: the statistics must have mean 0, so that n(-o) = -n(o).
        rms = norm.obs_rms
        assert isinstance(rms, RunningMeanStd)  # a flat Box observation, not a dict
        norm.obs_rms = SymmetricRunningMeanStd(shape=rms.mean.shape)
    return norm


# --------------------------------------------------------------------------
# A trained policy with frozen normalization
# --------------------------------------------------------------------------
class SB3Policy:
    """A trained SB3 model (PPO, SAC, TD3) with frozen observation normalization.

    ``predict`` takes **raw** env observations (it applies the saved
    ``VecNormalize`` statistics itself) and returns deterministic actions in
    [-1, 1], like the controllers of :mod:`oasmc_gym.control`.
    """

    def __init__(
        self,
        model: BaseAlgorithm,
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
    def from_vecnormalize(cls, model: BaseAlgorithm, venv: VecNormalize | None, env_id: str | None = None) -> SB3Policy:
        """A policy from a model and its (training) ``VecNormalize``; the statistics are copied."""
        if venv is None or not venv.norm_obs:
            return cls(model, None, env_id=env_id)
        obs_rms = venv.obs_rms
        assert isinstance(obs_rms, RunningMeanStd)  # a flat Box observation, not a dict
        return cls(model, obs_rms, venv.clip_obs, venv.epsilon, env_id=env_id)

    def normalize(self, observation: ArrayLike) -> NDArray[np.float32]:
        """Raw observations -> the network's input (the frozen ``VecNormalize`` transform)."""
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
        """Actions in [-1, 1] (float32) for raw observations of shape (obs_dim,) or (n_envs, obs_dim)."""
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
        return f"SB3Policy({type(self.model).__name__}, env_id={self.env_id!r})"


def load_sb3_policy(
    algo: str, env_id: str, model_path: str | os.PathLike[str], stats_path: str | os.PathLike[str] | None = None
) -> SB3Policy:
    """Load a saved model (``.zip``) with its frozen ``VecNormalize`` statistics.

    ``stats_path`` defaults to the file next to the model: ``best_vecnormalize.pkl``
    for ``best_model.zip``, ``vecnormalize.pkl`` for ``model.zip``.
    """
    cls = ALGOS[_algo(algo)]
    key = env_key(env_id)
    mp = Path(model_path)
    if stats_path is None:
        stats_path = mp.with_name(mp.name.replace("model.zip", "vecnormalize.pkl"))
    sp = Path(stats_path)
    for p, what in ((mp, "model"), (sp, "VecNormalize statistics")):
        if not p.is_file():
            raise FileNotFoundError(f"{what} not found: {p}")
    custom = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    model = cls.load(str(mp), device="cpu", custom_objects=custom)
    venv = make_vec_env(key, 1, monitor=False)
    try:
        if model.observation_space.shape != venv.observation_space.shape or model.action_space != venv.action_space:
            raise ValueError(
                f"{mp} does not fit {key}: observation shape {model.observation_space.shape} "
                f"vs {venv.observation_space.shape}, action space {model.action_space} vs {venv.action_space}"
            )
        stats = VecNormalize.load(str(sp), venv)
    finally:
        venv.close()
    stats.training = False
    stats.norm_reward = False
    return SB3Policy.from_vecnormalize(model, stats, env_id=key)


# --------------------------------------------------------------------------
# Learning curve and checkpoint selection
# --------------------------------------------------------------------------
class _CurveCallback(BaseCallback):
    """Every ``eval.every`` timesteps: the validation row (frozen statistics) -> learning curve;
    the lowest validation cost after the first step is saved as the best checkpoint (the
    untrained network at t = 0 is scored for the curve but never selected: on the damped
    pendulum a random initial network, or its odd part, can cost little without having
    learned anything). With ``eval.average_steps = n`` the running average of the policy's
    parameters is a second candidate at every point. With ``selection.checkpoints = k > 1``
    it also keeps the ``k`` candidates of lowest validation cost in ``checkpoints/``
    (:func:`_reselect_checkpoint` chooses among them after training). Stops training
    (recording it) once ``max_wall_time_s`` has passed, if set."""

    def __init__(
        self,
        env_id: str,
        out_dir: Path,
        hp: Mapping[str, Any],
        t0: float,
        log: Callable[[str], None],
        progress: Any = None,
    ) -> None:
        super().__init__()
        ev = dict(hp.get("eval", {}))
        self.env_id = env_id
        self.out_dir = out_dir
        self.eval_every = int(ev.get("every", 50_000))
        self.vset = ValidationSet.from_table(ev)
        self.episodes = validation_episodes(env_id, self.vset)
        self.max_wall = float(hp.get("max_wall_time_s", 0) or 0)
        self.t0 = t0
        self.log = log
        self.progress = progress
        self.rows: list[dict[str, Any]] = []
        self.best_cost = math.inf
        self.best_timesteps = -1
        self.best_averaged = False
        self.keep = parse_selection(hp["selection"], "selection")[1] if "selection" in hp else 1
        # (timesteps, averaged) -> validation cost of the kept checkpoints
        self.kept: dict[tuple[int, bool], float] = {}
        self.average_steps = _average_steps(ev)
        self._average: list[torch.Tensor] | None = None
        self.stopped_by_wall_time = False
        self._next_eval = 0
        self._last_t = 0

    def _venv(self) -> VecNormalize:
        venv = self.model.get_env()
        assert isinstance(venv, VecNormalize)
        return venv

    def _on_training_start(self) -> None:
        if self.average_steps:
            self._average = [p.detach().clone() for p in self.model.policy.parameters()]
        self._evaluate()
        self._next_eval = self.eval_every

    def _on_step(self) -> bool:
        t = self.num_timesteps
        if self._average is not None:
            # An exponential average over about `average_steps` env steps (a vector step is n_envs).
            w = min(1.0, (t - self._last_t) / self.average_steps)
            with torch.no_grad():
                for a, p in zip(self._average, self.model.policy.parameters(), strict=True):
                    a.lerp_(p.detach(), w)
        if self.progress is not None:
            self.progress.update(t - self._last_t)
        self._last_t = t
        if t >= self._next_eval:
            self._evaluate()
            while self._next_eval <= t:
                self._next_eval += self.eval_every
        if self.max_wall and time.time() - self.t0 > self.max_wall:
            self.stopped_by_wall_time = True
            self.log(f"stopping at t={t}: max_wall_time_s = {self.max_wall:g} reached")
            return False
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        policy = SB3Policy.from_vecnormalize(self.model, self._venv(), env_id=self.env_id)
        row: dict[str, Any] = {"timesteps": int(self.num_timesteps), "wall_time_s": round(time.time() - self.t0, 2)}
        row.update(validation_score(policy, self.env_id, self.vset, self.episodes))
        buf = self.model.ep_info_buffer
        row["train_ep_return_mean"] = float(np.mean([e["r"] for e in buf])) if buf else float("nan")
        row["train_ep_len_mean"] = float(np.mean([e["l"] for e in buf])) if buf else float("nan")
        candidates = [(False, row["mean_cost"])]
        if self._average is not None:
            with self._averaged():
                averaged = validation_score(policy, self.env_id, self.vset, self.episodes)
            row.update({f"averaged_{k}": v for k, v in averaged.items() if k.endswith(("cost", "falls"))})
            candidates.append((True, averaged["mean_cost"]))
        self.rows.append(row)
        for is_averaged, cost in candidates if row["timesteps"] > 0 else ():
            if cost < self.best_cost:
                self.best_cost, self.best_timesteps, self.best_averaged = cost, row["timesteps"], is_averaged
                self._save(self.out_dir / "best_model.zip", self.out_dir / "best_vecnormalize.pkl", is_averaged)
            if self.keep > 1:
                self._keep(row["timesteps"], is_averaged, cost)
        self._write()
        extra = " ".join(
            f"{k[:-5]}={v:.4g}"
            for k, v in row.items()
            if k.endswith("_cost") and k != "mean_cost" and not k.startswith("averaged_")
        )
        if "averaged_mean_cost" in row:
            extra += f" averaged={row['averaged_mean_cost']:.4g}"
        self.log(
            f"t={row['timesteps']:>9d} {row['wall_time_s']:8.1f}s val cost {row['mean_cost']:10.4g} "
            f"falls {row['falls']}/{row['n_episodes']} {extra} train_ret {row['train_ep_return_mean']:.4g}"
        )

    @contextlib.contextmanager
    def _averaged(self) -> Iterator[None]:
        """The policy's parameters replaced by their running average, and restored after."""
        assert self._average is not None
        params = list(self.model.policy.parameters())
        saved = [p.detach().clone() for p in params]
        with torch.no_grad():
            for p, a in zip(params, self._average, strict=True):
                p.copy_(a)
        try:
            yield
        finally:
            with torch.no_grad():
                for p, v in zip(params, saved, strict=True):
                    p.copy_(v)

    def _save(self, model: Path, stats: Path, averaged: bool) -> None:
        """The model (its averaged parameters if ``averaged``) and the statistics."""
        with self._averaged() if averaged else contextlib.nullcontext():
            self.model.save(model)
        self._venv().save(str(stats))

    def _keep(self, t: int, averaged: bool, cost: float) -> None:
        """Keeps this checkpoint in ``checkpoints/`` if it is among the ``keep`` lowest
        validation costs so far (a non-finite cost never is), dropping the one it displaces."""
        if not math.isfinite(cost):
            return
        if len(self.kept) >= self.keep:
            worst = max(self.kept, key=lambda k: (self.kept[k], k))
            if cost >= self.kept[worst]:
                return
            del self.kept[worst]
            for f in checkpoint_files(self.out_dir, *worst):
                f.unlink(missing_ok=True)
        model, stats = checkpoint_files(self.out_dir, t, averaged)
        model.parent.mkdir(exist_ok=True)
        self._save(model, stats, averaged)
        self.kept[(t, averaged)] = cost

    def _write(self) -> None:
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        with open(self.out_dir / "learning_curve.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)
        with open(self.out_dir / "learning_curve.json", "w") as f:
            json.dump(
                {"env_id": self.env_id, "validation": _jsonable(self.vset.__dict__), "rows": self.rows}, f, indent=1
            )


def checkpoint_files(out_dir: Path, timesteps: int, averaged: bool = False) -> tuple[Path, Path]:
    """The model and statistics files of a kept checkpoint: ``checkpoints/t<steps>_model.zip``
    and ``checkpoints/t<steps>_vecnormalize.pkl`` (``t<steps>_averaged_...`` for the averaged
    policy of that step)."""
    base = Path(out_dir) / "checkpoints" / (f"t{int(timesteps)}" + ("_averaged" if averaged else ""))
    return base.with_name(base.name + "_model.zip"), base.with_name(base.name + "_vecnormalize.pkl")


def _average_steps(ev: Mapping[str, Any]) -> int:
    """``eval.average_steps``: 0 (no averaged policy) or the average's span in env steps."""
    n = ev.get("average_steps", 0)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"eval.average_steps = {n!r} is invalid: must be an integer >= 0 (0: off)")
    return n


def _reselect_checkpoint(
    algo: str, env_id: str, hp: Mapping[str, Any], out: Path, curve: _CurveCallback, log: Callable[[str], None]
) -> dict[str, Any] | None:
    """Scores the kept checkpoints on the selection set and makes the cheapest the run's
    selected checkpoint (``best_model.zip`` / ``best_vecnormalize.pkl``, ``curve.best_*``).

    The record it returns (``train_info.json``'s ``checkpoint_selection``): the selection
    set, and per kept checkpoint its step, validation cost, selection cost and falls. None
    when fewer than two checkpoints were kept (the lowest validation cost then decides).
    Ties and non-finite costs go to the lower validation cost."""
    if len(curve.kept) < 2:
        return None
    counts, _ = parse_selection(hp["selection"], "selection")  # (the count kept: curve.keep)
    vset = selection_set(hp.get("eval", {}), counts)
    episodes = validation_episodes(env_id, vset)
    rows = []
    for t, averaged in sorted(curve.kept, key=lambda k: (curve.kept[k], k)):
        model, stats = checkpoint_files(out, t, averaged)
        score = validation_score(load_sb3_policy(algo, env_id, model, stats), env_id, vset, episodes)
        rows.append(
            {
                "timesteps": t,
                "averaged": averaged,
                "validation_cost": curve.kept[(t, averaged)],
                "selection_cost": score["mean_cost"],
                "selection_falls": score["falls"],
            }
        )
        cost, falls = score["mean_cost"], score["falls"]
        what = f"t={t}" + (" (averaged)" if averaged else "")
        log(f"checkpoint {what}: validation {curve.kept[(t, averaged)]:.4g}, selection {cost:.4g}, {falls} falls")
    finite = [r for r in rows if math.isfinite(r["selection_cost"])] or rows[:1]
    best = min(finite, key=lambda r: (r["selection_cost"], r["validation_cost"]))
    model, stats = checkpoint_files(out, best["timesteps"], best["averaged"])
    shutil.copyfile(model, out / "best_model.zip")
    shutil.copyfile(stats, out / "best_vecnormalize.pkl")
    curve.best_timesteps, curve.best_cost = int(best["timesteps"]), float(best["validation_cost"])
    curve.best_averaged = bool(best["averaged"])
    log(f"selected checkpoint t={best['timesteps']} on the selection set ({len(episodes[0])} episodes)")
    return {
        "kept": curve.keep,
        "selection_set": {"n_episodes": counts, "seed_start": vset.seed_start, "episodes": len(episodes[0])},
        "rule": "the kept checkpoints (lowest validation costs) scored on the selection set; the cheapest is selected",
        "selected_timesteps": int(best["timesteps"]),
        "selected_averaged": bool(best["averaged"]),
        "checkpoints": rows,
    }


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


# --------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train` produced (all paths inside ``out_dir``)."""

    algo: str
    env_id: str
    variant: str
    seed: int
    out_dir: Path
    total_timesteps: int
    wall_time_s: float
    best_timesteps: int
    best_validation_cost: float
    final_validation_cost: float
    stopped_by_wall_time: bool
    exported: str | None
    learning_curve: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """A JSON-serializable summary without the learning curve."""
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items() if k != "learning_curve"}


def library_versions() -> dict[str, str]:
    """Versions of the libraries a run depends on."""
    import gymnasium
    import stable_baselines3

    return {
        "oasmc_gym": oasmc_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _export(model: BaseAlgorithm, venv: VecNormalize, out: Path, env_id: str, training: dict[str, Any]) -> str | None:
    """Export through ``oasmc_gym.agents.export.export_sb3`` if that module exists; its path or None."""
    try:
        from oasmc_gym.agents.export import export_sb3  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        return None
    path = export_sb3(model, out / "policy.npz", vecnormalize=venv, env_id=env_id, training=training)
    return str(path)


def train(
    algo: str,
    env_id: str,
    seed: int,
    total_timesteps: int | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    variant: str = "default",
    hyperparams: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    progress_bar: bool = False,
    verbose: bool = False,
) -> TrainResult:
    """Train one seed of ``algo`` on ``env_id`` with the shipped hyperparameters.

    Args:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        env_id: ``"OasmcPendulum-v0"`` or ``"OasmcCartPole-v0"``.
        seed: run seed >= 0 (torch, the algorithm's sampling, the env batch).
        total_timesteps: env steps (default: the hyperparameter file's).
        out_dir: the run folder (default ``runs/train/<algo>-<env_id>-<variant>/seed<seed>``).
        variant: ``"default"`` or ``"robust"`` (domain randomization).
        hyperparams: a full hyperparameter dict replacing the file's table.
        overrides: dotted keys replacing single values, e.g. ``{"algo.gamma": 0.995}``.
        progress_bar: a tqdm progress bar on stderr.
        verbose: print the learning curve rows (they are always written to ``train.log``).
    """
    algo = _algo(algo)
    key = env_key(env_id)
    variant = _variant(variant)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r} is invalid: must be an integer >= 0")
    hp = copy.deepcopy(dict(hyperparams)) if hyperparams is not None else load_hyperparams(algo, key, variant)
    for dotted, value in (overrides or {}).items():
        _set_dotted(hp, dotted, value)
    if total_timesteps is None:
        total_timesteps = int(hp["total_timesteps"])
    if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, (int, np.integer)) or total_timesteps < 1:
        raise ValueError(f"total_timesteps = {total_timesteps!r} is invalid: must be an integer >= 1")
    hp["total_timesteps"] = int(total_timesteps)
    out = Path(out_dir) if out_dir is not None else default_run_dir(algo, key, variant, "runs/train") / f"seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(hp.get("torch_threads", 1)))
    logf = open(out / "train.log", "w", buffering=1)  # noqa: SIM115 - closed below

    def log(msg: str) -> None:
        line = f"[{algo} {key} {variant} seed {seed}] {msg}"
        logf.write(line + "\n")
        if verbose:
            print(line, file=sys.stderr, flush=True)

    progress = None
    if progress_bar:
        from tqdm import tqdm  # type: ignore[import-untyped,unused-ignore]

        progress = tqdm(
            total=int(total_timesteps), desc=f"{algo} {key} seed {seed}", unit="step", unit_scale=True, file=sys.stderr
        )
    t0 = time.time()
    venv = make_training_env(hp, key, int(seed))
    try:
        cls = ALGOS[algo]
        kwargs = model_kwargs(algo, hp, int(np.prod(venv.action_space.shape)))  # type: ignore[arg-type]
        model = cls(env=venv, seed=int(seed), device="cpu", verbose=0, **kwargs)
        curve = _CurveCallback(key, out, hp, t0, log, progress)
        log(f"training {total_timesteps} steps, {hp['n_envs']} sub-envs")
        model.learn(total_timesteps=int(total_timesteps), callback=CallbackList([curve]))
        model.save(out / "model.zip")
        venv.save(str(out / "vecnormalize.pkl"))
    finally:
        venv.close()
        if progress is not None:
            progress.close()
    lowest_validation = {"timesteps": curve.best_timesteps, "cost": curve.best_cost, "averaged": curve.best_averaged}
    checkpoint_selection = _reselect_checkpoint(algo, key, hp, out, curve, log)
    wall = time.time() - t0
    training = {
        "algo": algo,
        "env_id": key,
        "variant": variant,
        "seed": int(seed),
        "total_timesteps": int(model.num_timesteps),
        "requested_timesteps": int(total_timesteps),
        "wall_time_s": round(wall, 2),
        "stopped_by_wall_time": curve.stopped_by_wall_time,
        "best_timesteps": curve.best_timesteps,
        "best_validation_cost": curve.best_cost,
        "final_validation_cost": curve.rows[-1]["mean_cost"],
        "best_averaged": curve.best_averaged,
        "lowest_validation": lowest_validation,
        "checkpoint_selection": checkpoint_selection,
        "hyperparams": hp,
        "versions": library_versions(),
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "torch_threads": torch.get_num_threads(),
        },
        "overrides": dict(overrides or {}),
        "command": (
            f"oasmc-bench train {algo} {key} --seeds {seed} --timesteps {int(total_timesteps)} --variant {variant}"
        )
        + "".join(f" --set '{k}={toml_value(v)}'" for k, v in (overrides or {}).items()),
    }
    exported = None
    try:
        best = load_sb3_policy(algo, key, out / "best_model.zip")
        stats = VecNormalize.load(str(out / "best_vecnormalize.pkl"), make_vec_env(key, 1, monitor=False))
        exported = _export(best.model, stats, out, key, training)
    except Exception as exc:  # the SB3 files are kept; ship.py exports again
        log(f"export failed: {type(exc).__name__}: {exc}")
    training["exported"] = exported
    (out / "train_info.json").write_text(json.dumps(_jsonable(training), indent=1))
    log(f"done in {wall:.1f} s: best val cost {curve.best_cost:.4g} at t={curve.best_timesteps}")
    logf.close()
    return TrainResult(
        algo=algo,
        env_id=key,
        variant=variant,
        seed=int(seed),
        out_dir=out,
        total_timesteps=int(model.num_timesteps),
        wall_time_s=wall,
        best_timesteps=curve.best_timesteps,
        best_validation_cost=curve.best_cost,
        final_validation_cost=float(curve.rows[-1]["mean_cost"]),
        stopped_by_wall_time=curve.stopped_by_wall_time,
        exported=exported,
        learning_curve=curve.rows,
    )


def default_run_dir(algo: str, env_id: str, variant: str, root: str | os.PathLike[str]) -> Path:
    """``root/<algo>-<env_id>-<variant>``: the parent of a multi-seed run's ``seed<k>`` folders."""
    return Path(root) / f"{_algo(algo)}-{env_key(env_id)}-{_variant(variant)}"


# --------------------------------------------------------------------------
# Many seeds: local processes or Ray tasks
# --------------------------------------------------------------------------
@dataclass
class SeedOutcome:
    """The outcome of one seed of :func:`train_seeds`: a summary or an error."""

    seed: int
    out_dir: Path
    summary: dict[str, Any] | None = None
    error: str | None = None


def _train_one(job: tuple[str, str, int, int | None, str, str, dict[str, Any], bool]) -> dict[str, Any]:
    algo, env_id, seed, steps, out, variant, overrides, verbose = job
    res = train(algo, env_id, seed, steps, out, variant=variant, overrides=overrides, verbose=verbose)
    return res.summary()


def train_seeds(
    algo: str,
    env_id: str,
    seeds: Sequence[int],
    out_root: str | os.PathLike[str],
    *,
    total_timesteps: int | None = None,
    variant: str = "default",
    overrides: Mapping[str, Any] | None = None,
    ray_address: str | None = None,
    ray_timeout: float = 30.0,
    progress_bar: bool = False,
    verbose: bool = False,
) -> list[SeedOutcome]:
    """Train every seed into ``out_root/seed<k>``: one after another here, or one Ray
    task per seed (``ray_address``: ``"local"`` for a Ray instance on this
    machine, or a cluster's ``HOST:PORT``; a connection check fails after
    ``ray_timeout`` seconds). A seed that fails is reported in its
    :class:`SeedOutcome` and does not stop the others."""
    algo = _algo(algo)
    key = env_key(env_id)
    variant = _variant(variant)
    root = Path(out_root)
    jobs = [
        (algo, key, int(s), total_timesteps, str(root / f"seed{s}"), variant, dict(overrides or {}), verbose)
        for s in seeds
    ]
    outcomes: list[SeedOutcome] = []
    if ray_address is None:
        for job in jobs:
            oc = SeedOutcome(job[2], Path(job[4]))
            try:
                oc.summary = train(
                    algo,
                    key,
                    job[2],
                    total_timesteps,
                    job[4],
                    variant=variant,
                    overrides=overrides,
                    progress_bar=progress_bar,
                    verbose=verbose,
                ).summary()
            except Exception as exc:  # one failed seed must not lose the others
                oc.error = f"{type(exc).__name__}: {exc}"
                Path(job[4]).mkdir(parents=True, exist_ok=True)
                (Path(job[4]) / "error.txt").write_text(traceback.format_exc())
            outcomes.append(oc)
        return outcomes
    from oasmc_gym._ray import ray_tasks

    for job, summary, err in ray_tasks(_train_one, jobs, ray_address, timeout=ray_timeout, max_retries=0):
        oc = SeedOutcome(job[2], Path(job[4]))
        if err is None:
            oc.summary = summary
        else:
            oc.error = err
            Path(job[4]).mkdir(parents=True, exist_ok=True)
            (Path(job[4]) / "error.txt").write_text(err)
        outcomes.append(oc)
    return sorted(outcomes, key=lambda o: o.seed)
