"""Shared machinery of the oasmc-gym environments (a thin layer over the Rust core)."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from oasmc_gym._core import LIMITS, EnvCore

__all__ = ["OasmcEnv", "DisturbanceArg"]

#: ``None``, one disturbance spec dict, or a list of them (summed).
DisturbanceArg = None | Mapping[str, Any] | Sequence[Mapping[str, Any]]


def _as_vector(value: ArrayLike, n: int, name: str) -> list[float]:
    """A scalar (broadcast) or an array of shape (n,), as a list of floats."""
    arr = np.asarray(value, dtype=np.float64) if _is_numeric(value) else None
    if arr is None:
        raise TypeError(f"{name} must be a number or an array of {n} numbers, got {type(value).__name__}")
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a number or have shape ({n},), got shape {arr.shape}")
    return [float(v) for v in arr]


def _is_numeric(value: Any) -> bool:
    try:
        arr = np.asarray(value)
    except Exception:  # ragged lists etc.
        return False
    return arr.dtype.kind in "iuf" and arr.dtype != np.bool_


def _weight_matrix(value: ArrayLike, n: int, name: str) -> list[float]:
    """Q as a scalar (times I), a diagonal of shape (n,), or a matrix (n, n); row-major list."""
    if not _is_numeric(value):
        raise TypeError(f"{name} must be a number or an array of numbers, got {type(value).__name__}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"{name} must be a number, shape ({n},) (diagonal) or ({n}, {n}), got shape {arr.shape}")
    return [float(v) for v in arr.ravel()]


def _scalar_weight(value: ArrayLike, name: str) -> float:
    if not _is_numeric(value):
        raise TypeError(f"{name} must be a positive number, got {type(value).__name__}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != 1:
        raise ValueError(f"{name} must be a number or shape (1, 1) (one input), got shape {arr.shape}")
    return float(arr.reshape(()))


class OasmcEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Base class: a Gymnasium env over one :class:`oasmc_gym._core.EnvCore`.

    Subclasses set :attr:`plant` and build the core; this class owns seeding,
    reset options, stepping, pickling and the nominal-model accessors that
    controllers use (``env.unwrapped.linearize(x, u)`` and friends).
    """

    # Gymnasium declares metadata an instance attribute: a ClassVar here would contradict it (mypy).
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}  # noqa: RUF012
    #: Frame size of ``render()`` (pixels), as Gymnasium's classic control.
    render_width: ClassVar[int] = 600
    render_height: ClassVar[int] = 400
    plant: ClassVar[str]
    #: The default time limit of the registered id (steps); also the horizon of
    #: the remaining-horizon fall penalty unless ``horizon_steps`` is given.
    default_max_episode_steps: ClassVar[int]

    _core: EnvCore

    def __init__(
        self,
        *,
        params: dict[str, float],
        model: str | None,
        dt: float,
        substeps: int,
        integrator: str,
        disturbance: DisturbanceArg,
        reference: DisturbanceArg,
        max_input: float,
        Q: ArrayLike,
        R: ArrayLike,
        param_ranges: Mapping[str, tuple[float, float]] | None,
        init_low: ArrayLike,
        init_high: ArrayLike,
        limits: ArrayLike,
        obs_high: ArrayLike,
        wrap_angle: int | None,
        fall_penalty: float | str,
        horizon_steps: int | None,
        obs_noise_std: ArrayLike,
        render_mode: str | None,
        input_name: str,
    ) -> None:
        n = len(self.state_names_default)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported: expected None or one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self._last_ud = (0.0, 0.0, 0.0)  # u, d, t of the last step, for frames
        self._window: Any = None
        self._clock: Any = None
        if isinstance(fall_penalty, str):
            if fall_penalty != "auto":
                raise ValueError(f"fall_penalty must be 'auto' or a number >= 0, got {fall_penalty!r}")
            penalty: float | None = None
        elif isinstance(fall_penalty, bool) or not isinstance(fall_penalty, (int, float, np.floating, np.integer)):
            raise TypeError(f"fall_penalty must be 'auto' or a number >= 0, got {type(fall_penalty).__name__}")
        else:
            penalty = _real("fall_penalty", fall_penalty, finite=False)  # its range: the core's
        if horizon_steps is None:
            horizon_steps = self.default_max_episode_steps
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)):
            raise TypeError(f"horizon_steps must be an integer in [0, {MAX_STEPS}], got {horizon_steps!r}")
        if not 0 <= horizon_steps <= MAX_STEPS:
            raise ValueError(f"horizon_steps = {horizon_steps} is invalid: must be an integer in [0, {MAX_STEPS}]")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)):
            raise TypeError(f"substeps must be an integer >= 1, got {substeps!r}")
        if not 1 <= substeps <= MAX_SUBSTEPS:
            raise ValueError(f"substeps = {substeps} is invalid: must be an integer in [1, {MAX_SUBSTEPS}]")
        dt = _real("dt", dt)  # its range is checked by the core
        if not isinstance(integrator, str):
            raise TypeError(f"integrator must be 'rk4' or 'euler', got {type(integrator).__name__}")
        if model is not None and not isinstance(model, str):
            raise TypeError(f"model must be 'rigid_rod' or 'point_mass', got {type(model).__name__}")
        if param_ranges is not None and not isinstance(param_ranges, Mapping):
            raise TypeError(f"param_ranges must be a dict {{name: (low, high)}}, got {type(param_ranges).__name__}")
        kwargs: dict[str, Any] = {}
        if model is not None:
            kwargs["model"] = model
        self._core = EnvCore(
            self.plant,
            params={k: _real(k, v, finite=False) for k, v in params.items()},  # ranges: the core's
            dt=dt,
            substeps=int(substeps),
            integrator=integrator,
            disturbance=disturbance,
            reference=reference,
            max_input=positive_limit(input_name, max_input),
            q=_weight_matrix(Q, n, "Q"),
            r=_scalar_weight(R, "R"),
            param_ranges=dict(param_ranges) if param_ranges is not None else None,
            init_low=_as_vector(init_low, n, "init_low"),
            init_high=_as_vector(init_high, n, "init_high"),
            limits=_as_vector(limits, n, "limits"),
            obs_high=_as_vector(obs_high, n, "obs_high"),
            wrap_angle=wrap_angle,
            obs_noise_std=_as_vector(obs_noise_std, n, "obs_noise_std"),
            fall_penalty=penalty,
            horizon_steps=int(horizon_steps),
            **kwargs,
        )
        high = np.asarray(_as_vector(obs_high, n, "obs_high"), dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.metadata = {**type(self).metadata, "render_fps": max(1, round(1.0 / self._core.dt))}
        self._core_seeded = False
        self._fall_penalty = penalty
        self._obs_high = _as_vector(obs_high, n, "obs_high")

    def _reward_bound(self, max_episode_steps: int | None) -> tuple[float, float]:
        """Bounds on ``|reward|`` of one step and on ``|return|`` of an episode
        of at most ``max_episode_steps`` steps (``None``: no limit, inf), for
        ``oasmc_gym.sb3``'s float32 check.

        The stage cost's error is clipped to the observation bounds ``h`` and
        the input to ``max_input``, so a step costs at most
        ``dt · (Σ|Q_ij| h_i h_j + R·max_input²)`` plus the fall penalty (the
        same rate held over the remaining horizon, or the constant penalty).
        Every term is below 1e300 (the core's limits on Q, R, the input and
        the observation bounds), so the bound itself is finite."""
        h = np.asarray(self._obs_high)
        rate = float(np.abs(self._core.Q) @ h @ h) + self._core.R * self._core.max_input**2
        step = rate * self._core.dt
        penalty = step * self._core.horizon_steps if self._fall_penalty is None else self._fall_penalty
        episode = math.inf if max_episode_steps is None else step * max_episode_steps + penalty
        return step + penalty, episode

    state_names_default: ClassVar[tuple[str, ...]]

    # -- the Gymnasium API --------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode.

        Args:
            seed: seeds the episode RNG (initial state, randomized parameters,
                random disturbances). Later ``reset()`` calls without a seed
                continue the same stream, so a run is reproducible from its
                first seed.
            options: ``{"state": x0}`` for an exact initial state (in this env's
                state order), or ``{"low": lo, "high": hi}`` to replace the
                uniform initial-state box (numbers or arrays).
        """
        _check_seed(seed)
        if seed is not None:
            seed = int(seed)  # numpy integers too (Gymnasium's own check wants a Python int)
        super().reset(seed=seed)
        if seed is not None or not self._core_seeded:
            # The core's RNG (ChaCha8) is seeded from the Gymnasium generator, so
            # any seed Gymnasium accepts works and `np_random` stays meaningful.
            self._core.seed(int(self.np_random.integers(0, 2**63, dtype=np.int64)))
            self._core_seeded = True
        state = low = high = None
        if options:
            if not isinstance(options, Mapping):
                raise TypeError(f"options must be a dict, got {type(options).__name__}")
            unknown = set(options) - {"state", "low", "high"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}: expected 'state', 'low', 'high'")
            n = self._core.dim
            if options.get("state") is not None:
                if "low" in options or "high" in options:
                    raise ValueError("reset options: give either 'state' or 'low'/'high', not both")
                state = _as_vector(options["state"], n, "options['state']")
                if len(np.shape(options["state"])) == 0:
                    raise ValueError(f"options['state'] must have shape ({n},)")
            if options.get("low") is not None:
                low = _as_vector(options["low"], n, "options['low']")
            if options.get("high") is not None:
                high = _as_vector(options["high"], n, "options['high']")
        obs, info = self._core.reset(state=state, low=low, high=high)
        if self.render_mode is not None:
            self._last_ud = (0.0, info["d"], 0.0)
            if self.render_mode == "human":
                self.render()
        return obs, info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (in [-1, 1], clipped; scaled by the actuator limit) for one control period."""
        obs, reward, terminated, info = self._core.step(action)
        if self.render_mode is not None:
            self._last_ud = (info["u"], info["d"], info["t"])
            if self.render_mode == "human":
                self.render()
        return obs, reward, terminated, False, info

    # -- the nominal model, for controllers ------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        """State names, in state (and observation) order."""
        return tuple(self._core.state_names)

    @property
    def nominal_params(self) -> dict[str, float]:
        """The nominal plant parameters: what a model-based controller is told."""
        return self._core.nominal_params

    @property
    def true_params(self) -> dict[str, float]:
        """The parameters of the current episode's true plant (differ under ``param_ranges``)."""
        return self._core.true_params

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return self._core.dt

    @property
    def max_input(self) -> float:
        """Actuator limit in physical units: action 1.0 applies this input."""
        return self._core.max_input

    @property
    def Q(self) -> NDArray[np.float64]:  # the paper's symbol
        """State weight of the reward (and of LQR)."""
        return self._core.Q

    @property
    def R(self) -> NDArray[np.float64]:
        """Input weight of the reward, as a (1, 1) array."""
        return np.array([[self._core.R]])

    @property
    def state(self) -> NDArray[np.float64]:
        """The current true state (float64, not clipped, without measurement noise)."""
        return self._core.state

    @property
    def obs_noise_std(self) -> NDArray[np.float64]:
        """Standard deviation of the measurement noise per observed coordinate (0: exact)."""
        return self._core.obs_noise_std

    @property
    def t(self) -> float:
        """Time of the current state (s): step count times ``dt``."""
        return self._core.time

    def f(self, x: ArrayLike) -> NDArray[np.float64]:
        """Nominal drift f(x) of ẋ = f(x) + g(x)u + e·d."""
        return self._core.drift(_as_vector(x, self._core.dim, "x"))

    def g(self, x: ArrayLike) -> NDArray[np.float64]:
        """Nominal input gain g(x)."""
        return self._core.input_gain(_as_vector(x, self._core.dim, "x"))

    def linearize(self, x: ArrayLike | None = None, u: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Analytic Jacobian linearization ``(A, B)`` of the nominal model at ``(x, u)``.

        ``x`` defaults to the origin (the paper's equilibrium); ``B`` has shape (N, 1).
        """
        n = self._core.dim
        xv = [0.0] * n if x is None else _as_vector(x, n, "x")
        return self._core.linearize(xv, _real("u", u))

    def disturbance_at(self, t: float) -> float:
        """The disturbance d(t) of the current episode."""
        return self._core.disturbance_at(_real("t", t))

    def reference_at(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The reference ``(x_d(t), ẋ_d(t))``."""
        return self._core.reference_at(_real("t", t))

    @property
    def disturbance(self) -> list[dict[str, Any]]:
        """The disturbance terms as spec dicts."""
        return self._core.disturbance

    def _frame(self) -> NDArray[np.uint8]:
        u, d, t = self._last_ud
        bound = self._core.disturbance_bound()
        d_scale = bound if bound is not None and bound > 0 else 1.0
        return self._core.render(self.render_width, self.render_height, u, d, d_scale, t, **self._render_kwargs())

    def _render_kwargs(self) -> dict[str, float]:
        return {}

    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: the current frame, (render_height, render_width, 3) uint8.
        ``human``: draws the frame in a pygame window at ``metadata["render_fps"]``."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{self.spec.id if self.spec else type(self).__name__}", render_mode="rgb_array")'
            )
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        try:
            import pygame
        except ImportError as exc:
            raise ImportError("render_mode='human' needs pygame: pip install 'oasmc-gym[render]'") from exc
        if self._window is None:
            pygame.display.init()  # the display only: no audio device needed
            self._window = pygame.display.set_mode((self.render_width, self.render_height))
            pygame.display.set_caption(type(self).__name__)
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])
        return None

    def close(self) -> None:
        """Closes the pygame window, if one is open."""
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = None


#: The largest limit: the core's largest actuator limit (``MAX_INPUT``), also used for the state
#: limits, whose doubled observation bounds then fit in float32 (the core's ``MAX_OBS_HIGH``).
MAX_LIMIT: float = LIMITS["MAX_INPUT"]
#: Most physics steps per control period. The limits are the core's (``_core.LIMITS``); checking
#: here first turns a huge Python int into a ValueError instead of an OverflowError.
MAX_SUBSTEPS: int = LIMITS["MAX_SUBSTEPS"]
#: The largest step count of a horizon or time limit (``horizon_steps``,
#: ``max_episode_steps``, a rollout's ``steps``): 10¹⁵ < 2⁵³, so step counts
#: and times ``k·dt`` stay exact in float64.
MAX_STEPS: int = LIMITS["MAX_STEPS"]


def positive_limit(name: str, value: SupportsFloat) -> float:
    """A finite limit in (0, 1e38]: observation bounds are 2× limits in float32."""
    v = _real(name, value)
    if not (0.0 < v <= MAX_LIMIT):
        raise ValueError(f"{name} = {v} is invalid: must be > 0 and <= {MAX_LIMIT:g}")
    return v


def _check_seed(seed: Any) -> None:
    """Seeds are None or integers >= 0 (a ValueError/TypeError here, not gymnasium's generic Error)."""
    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be None or an integer >= 0, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed = {seed} is invalid: must be an integer >= 0")


def _real(name: str, value: SupportsFloat, *, finite: bool = True) -> float:
    """``value`` as a float: a TypeError for non-numbers, a ValueError for an
    int beyond float64 and (``finite``) for nan or ±inf."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond float64's range
        raise ValueError(
            f"{name} = an integer of {int(value).bit_length()} bits is invalid: must be a finite number "
            f"(at most {sys.float_info.max:.4g})"
        ) from None
    if finite and not math.isfinite(v):
        raise ValueError(f"{name} = {v} is invalid: must be a finite number")
    return v
