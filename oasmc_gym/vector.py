"""Native vectorized environments: N sub-envs stepped in one Rust call.

``gymnasium.make_vec("OasmcCartPole-v0", num_envs=N)`` builds these (they are
the ids' ``vector_entry_point``). Sub-env ``i`` equals a single env made with
the same keyword arguments and seed ``seed + i``, step for step and bit for
bit, across autoresets; they follow :class:`gymnasium.vector.SyncVectorEnv`'s
conventions for seeding, autoreset and ``info``, with one difference: the
``_key`` masks of a step's ``info`` are one shared array (all true), so do not
modify them in place.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, cast

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from oasmc_gym import _core
from oasmc_gym.envs.base import MAX_STEPS, OasmcEnv, _check_seed
from oasmc_gym.envs.cartpole import OasmcCartPoleEnv
from oasmc_gym.envs.pendulum import OasmcPendulumEnv

__all__ = ["OasmcVectorEnv", "OasmcPendulumVectorEnv", "OasmcCartPoleVectorEnv", "rust_seed", "MAX_NUM_ENVS"]


#: The most sub-envs of one vector env (``num_envs``, SB3's ``n_envs``).
MAX_NUM_ENVS: int = _core.LIMITS["MAX_NUM_ENVS"]
#: The most worker threads of one vector env.
MAX_THREADS: int = _core.LIMITS["MAX_THREADS"]
#: The most one sub-env costs while a vector env is built (bytes): with ``per_env_kwargs``, a
#: single env (its Python object and its Rust core) per sub-env, about 4.5 KiB measured on
#: CPython 3.11 for both plants, with headroom. Sub-envs that share one configuration are
#: copies of one core, about 1 KiB each (``benchmarks/throughput.py`` measures it).
BYTES_PER_SUB_ENV = 8192


def _physical_memory() -> int | None:
    """The machine's physical memory in bytes, where the OS reports it."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return None


def check_num_envs(value: Any, name: str) -> int:
    """``value`` as a sub-env count, checked before anything is allocated: an
    integer in [1, MAX_NUM_ENVS] whose estimated memory (``BYTES_PER_SUB_ENV``
    each) is at most half the machine's physical memory."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer in [1, {MAX_NUM_ENVS}], got {value!r}")
    if not 1 <= value <= MAX_NUM_ENVS:
        raise ValueError(f"{name} = {value} is invalid: must be an integer in [1, {MAX_NUM_ENVS}]")
    n = int(value)
    memory = _physical_memory()
    if memory is not None and n * BYTES_PER_SUB_ENV > memory // 2:
        raise ValueError(
            f"{name} = {n} is invalid: its sub-envs need about {n * BYTES_PER_SUB_ENV / 2**30:.1f} GiB, "
            f"more than half of this machine's {memory / 2**30:.1f} GiB of memory"
        )
    return n


def rust_seed(seed: int) -> int:
    """The core RNG seed a single env derives from ``reset(seed=seed)``: Gymnasium's
    ``np_random(seed)[0].integers(0, 2**63)``."""
    rng, _ = seeding.np_random(seed)
    return int(rng.integers(0, 2**63, dtype=np.int64))


def rust_seeds(seeds: Sequence[int]) -> NDArray[np.uint64]:
    """:func:`rust_seed` of every seed, computed by the core in one call (bit for bit the
    same numbers; a seed beyond 64 bits takes the Python path)."""
    if all(s < 2**64 for s in seeds):
        return _core.gymnasium_core_seeds(np.asarray(seeds, dtype=np.uint64))
    return np.array([rust_seed(s) for s in seeds], dtype=np.uint64)


class OasmcVectorEnv(VectorEnv):
    """A batch of oasmc-gym environments in one Rust object.

    Args:
        num_envs: number of sub-envs, in [1, 2²⁰]; checked before anything is
            allocated, together with an estimate of the memory they need
            (at most 8 KiB each while they are built), which must stay below
            half of the machine's physical memory.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or
            ``DISABLED`` (then reset finished sub-envs with
            ``reset(options={"reset_mask": mask})``).
        max_episode_steps: truncation limit in steps, at most 10¹⁵ (default: the id's);
            ``-1`` for none. Like ``gymnasium.make(..., max_episode_steps=...)``
            it does not change the fall penalty's horizon: pass
            ``horizon_steps`` too when you shorten episodes, so that sub-envs
            stay equal to single envs made with the same keyword arguments.
        num_threads: worker threads for ``step``, in [1, 1024] (default 1). Threads pay off
            only for large batches: see ``benchmarks/throughput.py``.
        per_env_kwargs: optional list of ``num_envs`` dicts overriding the
            keyword arguments per sub-env (a different mass, disturbance phase,
            ...). They must not change the observation bounds.
        **kwargs: the single env's keyword arguments, shared by every sub-env.
    """

    env_cls: ClassVar[type[OasmcEnv]]
    # Gymnasium declares metadata an instance attribute: a ClassVar here would contradict it (mypy).
    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        num_threads: int = 1,
        per_env_kwargs: Sequence[Mapping[str, Any]] | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        num_envs = check_num_envs(num_envs, "num_envs")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got {autoreset_mode!r}"
            ) from None
        if max_episode_steps is None:
            max_episode_steps = self.env_cls.default_max_episode_steps
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)):
            raise TypeError(f"max_episode_steps must be an integer >= 1 or -1, got {max_episode_steps!r}")
        if max_episode_steps == 0 or not -1 <= max_episode_steps <= MAX_STEPS:
            raise ValueError(
                f"max_episode_steps = {max_episode_steps} is invalid: must be in [1, {MAX_STEPS}] or -1 (no limit)"
            )
        limit = None if max_episode_steps == -1 else int(max_episode_steps)
        if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)):
            raise ValueError(f"num_threads must be an integer in [1, {MAX_THREADS}], got {num_threads!r}")
        if not 1 <= num_threads <= MAX_THREADS:
            raise ValueError(f"num_threads = {num_threads} is invalid: must be an integer in [1, {MAX_THREADS}]")
        if per_env_kwargs is not None and (
            isinstance(per_env_kwargs, Mapping)
            or not isinstance(per_env_kwargs, Sequence)
            or len(per_env_kwargs) != num_envs
        ):
            raise ValueError(f"per_env_kwargs must be a list of {num_envs} dicts (one per sub-env)")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode={render_mode!r} is not supported by the vector env: expected None or 'rgb_array'"
            )
        if per_env_kwargs is None:
            # One configuration: one env, whose core the batch copies num_envs times in Rust
            # (the copies share its configuration; each gets its own RNG when it is seeded).
            envs = [self.env_cls(render_mode=render_mode, **kwargs)]
            cores = [envs[0]._core] * num_envs
        else:
            envs = [self.env_cls(render_mode=render_mode, **{**kwargs, **dict(extra)}) for extra in per_env_kwargs]
            cores = [e._core for e in envs]
        first = envs[0]
        for i, e in enumerate(envs[1:], start=1):
            if e.observation_space != first.observation_space:
                raise ValueError(f"per_env_kwargs[{i}] changes the observation bounds; every sub-env must share them")
        self._batch = _core.BatchCore(
            cores,
            autoreset_mode=mode.value,
            max_episode_steps=limit,
            num_threads=int(num_threads),
            # Without a render mode nothing reads the last step's rows: not kept.
            render_rows=render_mode is not None,
        )
        del cores
        self._x_ref_zeros = self._zero_rows()
        self._template = first
        self._max_episode_steps = limit
        # Bounds on |reward| of a step and |return| of an episode over the
        # sub-envs (for the SB3 VecEnv, whose rewards are float32).
        bounds = [e._reward_bound(limit) for e in envs]
        self._reward_bounds = (max(b[0] for b in bounds), max(b[1] for b in bounds))
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = {
            **type(self).metadata,
            "autoreset_mode": mode,
            "render_fps": first.metadata["render_fps"],
        }
        self._seeded = np.zeros(num_envs, dtype=bool)

    # -- Gymnasium VectorEnv API ----------------------------------------------
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset all sub-envs (or those in ``options["reset_mask"]``).

        ``seed``: ``None``, an int (sub-env ``i`` gets ``seed + i``) or a list of
        ints/None. ``options``: ``reset_mask`` (bool array of shape (num_envs,)),
        ``state`` (initial states, shape (num_envs, obs_dim)).
        """
        seeds: int | list[int | None] | None
        if seed is None:
            seeds = None
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            _check_seed(seed)
            seeds = int(seed)
            super().reset(seed=int(seed))
        else:
            if not isinstance(seed, (list, tuple, np.ndarray)):
                raise TypeError(f"seed must be None, an integer >= 0 or a list of them, got {type(seed).__name__}")
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed lists must have num_envs={self.num_envs} entries, got {len(seeds)}")
            for s in seeds:
                _check_seed(s)
        mask = state = None
        if options:
            unknown = set(options) - {"reset_mask", "state"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}: expected 'reset_mask', 'state'")
            if "reset_mask" in options:
                mask = options["reset_mask"]
                if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                    raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
                if not mask.any():
                    raise ValueError("options['reset_mask'] must contain at least one True value")
            if options.get("state") is not None:
                try:
                    state = np.ascontiguousarray(options["state"], dtype=np.float64)
                except OverflowError:  # an int beyond float64
                    raise ValueError("options['state'] holds an integer too large for float64") from None
                if state.shape != (self.num_envs, self._batch.dim):
                    raise ValueError(
                        f"options['state'] must have shape ({self.num_envs}, {self._batch.dim}), got {state.shape}"
                    )
        self._seed_sub_envs(seeds, mask)
        return self._batch.reset(mask=mask, state=state)

    def _seed_sub_envs(self, seeds: int | list[int | None] | None, mask: NDArray[np.bool_] | None) -> None:
        """Seeds the sub-envs a reset touches (all, or those in ``mask``): sub-env ``i`` as a single
        env's ``reset(seed=s)`` would, with ``s = seeds + i`` (an int) or ``s = seeds[i]`` (a list),
        and where no seed is given (``None``) once from ``np_random`` if it never was seeded."""
        todo = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        if isinstance(seeds, int) and seeds + self.num_envs <= 2**64:
            idx = np.flatnonzero(todo).astype(np.uint64)
            self._batch.seed_many(idx, _core.gymnasium_core_seeds(idx + np.uint64(seeds)))
            todo = np.zeros(self.num_envs, dtype=bool)
        elif seeds is not None:
            given = [seeds + i for i in range(self.num_envs)] if isinstance(seeds, int) else seeds
            has = np.fromiter((s is not None for s in given), dtype=bool, count=self.num_envs) & todo
            if has.any():
                pos = np.flatnonzero(has)
                self._batch.seed_many(pos.astype(np.uint64), rust_seeds([cast(int, given[i]) for i in pos]))
            todo = todo & ~has
        else:
            todo = todo.copy()
        fresh = np.flatnonzero(todo & ~self._seeded)
        if fresh.size:
            # One draw per sub-env, in index order: the same numbers as one call per sub-env.
            draws = self.np_random.integers(0, 2**63, size=fresh.size, dtype=np.int64).astype(np.uint64)
            self._batch.seed_many(fresh.astype(np.uint64), draws)
        self._seeded |= np.ones(self.num_envs, dtype=bool) if mask is None else mask

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step every sub-env with ``actions`` of shape (num_envs, 1) or (num_envs,)."""
        if isinstance(actions, np.ndarray) and actions.dtype == np.bool_:
            raise TypeError("actions must be real numbers, got a bool array")
        if not (isinstance(actions, np.ndarray) and actions.dtype in (np.float32, np.float64)):
            try:
                actions = np.asarray(actions, dtype=np.float64)
            except (TypeError, ValueError):
                raise TypeError(f"actions must be an array of numbers, got {type(actions).__name__}") from None
            except OverflowError:  # an int beyond float64
                raise ValueError("actions hold an integer too large for float64: actions must be in [-1, 1]") from None
        obs, rew, term, trunc, info, extra = self._batch.step(actions, self._x_ref_zeros)
        if extra is not None:
            fmask = extra["final_mask"]
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(fmask):
                final_obs[i] = extra["final_obs"][i]
            info["final_obs"] = final_obs
            info["_final_obs"] = fmask
            info["final_info"] = extra["final_info"]
            info["_final_info"] = fmask
        return obs, rew, term, trunc, info

    def _zero_rows(self) -> NDArray[np.float64]:
        # info["x_ref"] of a step without a reference: one read-only view of a zero row (no
        # memory per sub-env), not fresh zeros every step.
        return np.broadcast_to(np.zeros(self._batch.dim), (self._batch.num_envs, self._batch.dim))

    def __getstate__(self) -> dict[str, Any]:
        # The shared zeros are rebuilt, not pickled (a broadcast view pickles as a full array).
        state = self.__dict__.copy()
        del state["_x_ref_zeros"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._x_ref_zeros = self._zero_rows()

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        """``rgb_array``: one frame per sub-env (as Gymnasium's vector envs return them)."""
        if self.render_mode is None:
            return None
        t = self._template
        bound = t._core.disturbance_bound()
        d_scale = bound if bound is not None and bound > 0 else 1.0
        return tuple(
            self._batch.render(i, t.render_width, t.render_height, d_scale, **t._render_kwargs())
            for i in range(self.num_envs)
        )

    # -- extras -------------------------------------------------------------
    @property
    def states(self) -> NDArray[np.float64]:
        """True states of every sub-env, (num_envs, obs_dim), float64."""
        return self._batch.states

    @property
    def num_threads(self) -> int:
        """Worker threads used by ``step``."""
        return self._batch.num_threads

    def true_params(self, i: int) -> dict[str, float]:
        """The true plant parameters of sub-env ``i``'s current episode."""
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"i must be an integer, got {type(i).__name__}")
        if not 0 <= i < self.num_envs:
            raise ValueError(f"i = {i} is invalid: must be a sub-env index in [0, {self.num_envs - 1}]")
        return self._batch.true_params(int(i))

    @property
    def single_env(self) -> OasmcEnv:
        """A single env with sub-env 0's configuration (for controllers' ``from_env``)."""
        return self._template


class OasmcPendulumVectorEnv(OasmcVectorEnv):
    """``OasmcPendulum-v0`` vectorized (see :class:`OasmcVectorEnv`)."""

    env_cls: ClassVar[type[OasmcEnv]] = OasmcPendulumEnv


class OasmcCartPoleVectorEnv(OasmcVectorEnv):
    """``OasmcCartPole-v0`` vectorized (see :class:`OasmcVectorEnv`)."""

    env_cls: ClassVar[type[OasmcEnv]] = OasmcCartPoleEnv
