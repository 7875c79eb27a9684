"""The paper's controllers as policies, and the Riccati solvers.

Every controller is written in Rust (``oasmc_gym._core.ControllerCore``) and
built from an environment's *nominal* model, control period, actuator limit
and reference. They follow the stable-baselines3 policy convention, so
``stable_baselines3.common.evaluation.evaluate_policy(controller, env)`` scores
them like any trained agent:

>>> import gymnasium, oasmc_gym
>>> from oasmc_gym.control import OASMC
>>> env = gymnasium.make("OasmcPendulum-v0")
>>> ctrl = OASMC.from_env(env)
>>> obs, _ = env.reset(seed=0)
>>> action, _ = ctrl.predict(obs)

=========  ===========================================  ==================
class      law                                          paper
=========  ===========================================  ==================
``LQR``    u = −K e                                     eqs. (19)–(21)
``SMC``    u = u_eq − k1·sw(s)/β                        eqs. (4)–(5), (33)–(34), (44)–(48) corrected
``OSMC``   u = u_LQR + u_SMC                            eq. (22)
``OASMC``  OSMC with k1, φ adapted by gradient descent  eqs. (25)–(26), (35)–(41), (49)–(50)
=========  ===========================================  ==================

:class:`LearnedPolicy` runs a learned agent (PPO, SAC, TD3) from its policy
file (:mod:`oasmc_gym.agents.policy_file`) through the same machinery, in Rust.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from oasmc_gym import _core
from oasmc_gym.envs.base import OasmcEnv

__all__ = [
    "Controller",
    "LQR",
    "SMC",
    "OSMC",
    "OASMC",
    "ZeroInput",
    "LearnedPolicy",
    "CONTROLLERS",
    "RiccatiSolution",
    "solve_care",
    "solve_dare",
    "lqr_gain",
    "dlqr_gain",
]


def _matrix(value: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an array of real numbers: {exc}") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        raise ValueError(f"{name} must be a 2-D array (or a scalar for 1x1), got shape {arr.shape}")
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _abqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    return _matrix(A, "A"), _matrix(B, "B"), _matrix(Q, "Q"), _matrix(R, "R")


class RiccatiSolution(NamedTuple):
    """A Riccati solution with its gain and accuracy (``solve_care(..., full=True)``)."""

    P: NDArray[np.float64]
    K: NDArray[np.float64]
    #: Relative Frobenius residual of the Riccati equation at P.
    residual: float
    #: Sign-function / doubling iterations plus Newton refinement steps.
    iterations: int


def solve_care(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, full: bool = False) -> Any:
    """Stabilizing solution P of A'P + PA − PBR⁻¹B'P + Q = 0 (eq. 21).

    Matrix sign function of the Hamiltonian refined by Newton–Kleinman, in Rust.
    With ``full=True`` returns a :class:`RiccatiSolution` (P, K, residual,
    iterations). Raises ValueError for wrong shapes, non-finite entries, R not
    positive definite, Q not positive semidefinite, or an unstabilizable (A, B).
    """
    sol = RiccatiSolution(*_core.solve_riccati(*_abqr(A, B, Q, R), False))
    return sol if full else sol.P


def solve_dare(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, full: bool = False) -> Any:
    """Stabilizing solution P of P = A'PA − A'PB(R + B'PB)⁻¹B'PA + Q (the sampled loop).

    Structure-preserving doubling refined by Hewer's Newton steps; ``full`` as for :func:`solve_care`.
    """
    sol = RiccatiSolution(*_core.solve_riccati(*_abqr(A, B, Q, R), True))
    return sol if full else sol.P


def lqr_gain(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Continuous LQR gain K = R⁻¹B'P (eq. 20), for u = −Kx; shape (m, n)."""
    return solve_care(A, B, Q, R, full=True).K


def dlqr_gain(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Discrete LQR gain K = (R + B'PB)⁻¹B'PA, for u[k] = −Kx[k]; shape (m, n)."""
    return solve_dare(A, B, Q, R, full=True).K


def _oasmc_env(env: Any) -> OasmcEnv:
    unwrapped = getattr(env, "unwrapped", None)
    if not isinstance(unwrapped, OasmcEnv):
        raise TypeError(
            f"expected an oasmc-gym environment (e.g. gymnasium.make('OasmcPendulum-v0')), got {type(env).__name__}"
        )
    return unwrapped


def _floats(value: ArrayLike, name: str) -> list[float]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or an array of numbers, got {type(value).__name__}") from None
    except OverflowError:  # an int beyond float64
        raise ValueError(f"{name} holds an integer too large for float64: values must be finite numbers") from None
    return [float(v) for v in arr.reshape(-1)]


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    try:
        return float(value)
    except OverflowError:  # an int beyond float64
        raise ValueError(f"{name} = {value} is invalid: must be a finite number") from None


#: The most adaptive states (envs) one controller holds.
MAX_CONTROLLER_ENVS: int = _core.LIMITS["MAX_CONTROLLER_ENVS"]
#: The dtype of native float32 arrays (a float32 array's `dtype` is this object; an identity test
#: is cheaper than `==`, and any other float32 array takes the float64 path, with the same result).
_FLOAT32 = np.dtype(np.float32)


def _count(value: Any, name: str, low: int, high: int) -> int:
    """An integer in [low, high] (a TypeError or ValueError naming ``name`` otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if not low <= value <= high:
        raise ValueError(f"{name} = {value} is invalid: must be an integer in [{low}, {high}]")
    return int(value)


class Controller:
    """A reference controller (Rust) acting as a policy.

    Args:
        env: an oasmc-gym env (wrapped or not); the controller uses its nominal
            model, ``dt``, actuator limit and reference.
        **params: see the subclasses.

    ``predict`` takes observations of shape (obs_dim,) or (n_envs, obs_dim) and
    keeps one adaptive state per env of the batch (a batch of another size
    starts fresh states); ``episode_start`` resets the states of the envs whose
    episode starts. The controller's clock is its own step count times ``dt``
    (observations carry no time), so call ``predict`` once per env step.
    """

    kind: ClassVar[str]

    def __init__(self, env: gym.Env | OasmcEnv, **params: Any) -> None:
        self._env = _oasmc_env(env)
        kwargs: dict[str, Any] = {}
        for key, value in params.items():
            if value is None:
                continue
            if key == "lam":
                kwargs["lam"] = _floats(value, "lam")
            elif key in ("Q", "gain"):
                kwargs[key.lower() if key == "Q" else key] = _floats(value, key)
            elif key == "R":
                r = _floats(value, "R")
                if len(r) != 1:
                    raise ValueError(f"R must be a number (one input), got {len(r)} values")
                kwargs["r"] = r[0]
            elif key in ("k1", "phi", "psi1", "psi2", "k1_min", "k1_max", "phi_min", "phi_max"):
                kwargs[key] = _number(value, key)
            elif key == "k1_bounds":
                lo, hi = (_number(v, "k1_bounds") for v in value)
                kwargs["k1_min"], kwargs["k1_max"] = lo, hi
            elif key in ("switching", "equivalent", "mode"):
                if not isinstance(value, str):
                    raise TypeError(f"{key} must be a string, got {type(value).__name__}")
                kwargs[key] = value
            elif key in ("known_disturbance", "discrete"):
                if not isinstance(value, (bool, np.bool_)):
                    raise TypeError(f"{key} must be True or False, got {value!r}")
                kwargs[key] = bool(value)
            else:
                raise TypeError(f"{type(self).__name__} got an unexpected parameter {key!r}")
        self._core = _core.ControllerCore(self._env._core, self.kind, **kwargs)

    @classmethod
    def from_env(cls, env: gym.Env | OasmcEnv, **params: Any) -> Controller:
        """Build the controller from an env's nominal model (same as the constructor)."""
        return cls(env, **params)

    # -- policy API (stable-baselines3 convention) ---------------------------
    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Actions in the env's normalized action space [-1, 1] (float32).

        Returns ``(actions, state)``: shape (1,) for one observation, (n, 1) for
        a batch; ``state`` is passed through (the adaptive state lives here).
        """
        if isinstance(observation, np.ndarray) and observation.dtype is _FLOAT32:
            # What the envs return: the core reads float32 as it is (converted exactly, as
            # astype(float64) would), without a float64 copy of the batch.
            obs = observation
        else:
            try:
                obs = np.asarray(observation, dtype=np.float64)
            except OverflowError:  # an int beyond float64
                raise ValueError("observation holds an integer too large for float64: values must be finite") from None
        single = obs.ndim == 1
        if single:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[1] != self._core.dim:
            raise ValueError(
                f"observation must have shape ({self._core.dim},) or (n_envs, {self._core.dim}), "
                f"got {np.shape(observation)}"
            )
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape[0] != obs.shape[0]:
                raise ValueError(
                    f"episode_start must have one flag per observation ({obs.shape[0]}), "
                    f"got shape {np.shape(episode_start)}"
                )
            if starts.shape[0] == self._core.n_states and starts.any():
                self._core.reset_mask([bool(s) for s in starts])
        actions = self._core.predict(obs)  # the core copies a non-contiguous array itself
        return (actions[0] if single else actions), state

    def reset(self, n_envs: int | None = None) -> None:
        """Fresh adaptive states (k1(0), φ(0), clock 0) for ``n_envs`` envs
        (1 to 10⁷; default: as many as now)."""
        self._core.reset(None if n_envs is None else _count(n_envs, "n_envs", 1, MAX_CONTROLLER_ENVS))

    def control(self, t: float, x: ArrayLike) -> float:
        """The raw law: command u in physical units (before saturation) at time t, state x.

        Advances env 0's adaptive state by one period.
        """
        return self._core.control(_number(t, "t"), _floats(x, "x"))

    def surface(self, t: float, x: ArrayLike) -> float:
        """The sliding variable s(t, x) of this controller's surface."""
        return self._core.surface(_number(t, "t"), _floats(x, "x"))

    @property
    def diagnostics(self) -> dict[str, float]:
        """The last step of env 0: s, u_eq, u_sw, u_lqr, u, k1, phi, phi_collapsed, t."""
        return self._core.diagnostics(0)

    def diagnostics_of(self, i: int) -> dict[str, float]:
        """The last step of env ``i`` of the batch."""
        return self._core.diagnostics(_count(i, "i", 0, MAX_CONTROLLER_ENVS))

    @property
    def adaptive_state(self) -> dict[str, NDArray[np.float64]]:
        """``k1`` and ``phi`` of every env of the batch."""
        return self._core.adaptive_state()

    @property
    def params(self) -> dict[str, Any]:
        """The resolved parameters, defaults filled in."""
        return self._core.params

    @property
    def gain(self) -> NDArray[np.float64]:
        """The LQR gain K, shape (N,), for u_LQR = −K e (zeros for pure SMC)."""
        return self._core.gain

    @property
    def dt(self) -> float:
        """The control period the controller was built for."""
        return self._core.dt

    def closed_loop_eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of A − BK of the nominal linearization at the origin."""
        return np.linalg.eigvals(self._core.closed_loop_matrix()).astype(np.complex128)

    def __repr__(self) -> str:
        core = getattr(self, "_core", None)
        if core is None:  # construction failed
            return f"<{type(self).__name__} (not built)>"
        return f"{type(self).__name__}({core.plant}, {self.params})"


#: An array of numbers, a scalar, or None (the default).
_Numbers = ArrayLike | None


class LQR(Controller):
    """Linear-quadratic regulator u = −K e (eq. 20).

    K solves the CARE (eq. 21) of the nominal model linearized at the origin,
    with the env's Q and R by default (the paper's: pendulum Q = 3I, cart-pole
    Q = I4, R = 1). It reproduces the paper's printed gains.

    Args:
        env: an oasmc-gym env (wrapped or not): nominal model, ``dt``, actuator
            limit and reference.
        Q: state weight of the design, (N, N) (default: the env's reward weight).
        R: input weight of the design, a number > 0 (default: the env's).
        gain: an explicit K (N numbers) instead of solving the CARE.
        discrete: design for the sampled loop (DARE on the zero-order-hold
            discretization at the env's ``dt``) instead of the CARE.
        lam: the sliding surface the diagnostics' ``s`` is measured on (as for
            :class:`SMC`; it does not change the law).

    A parameter of another controller (``k1``, ``mode``, ...) is a TypeError.
    """

    kind: ClassVar[str] = "lqr"

    def __init__(
        self,
        env: gym.Env | OasmcEnv,
        *,
        Q: _Numbers = None,
        R: _Numbers = None,
        gain: _Numbers = None,
        discrete: bool = False,
        lam: _Numbers = None,
    ) -> None:
        Controller.__init__(self, env, Q=Q, R=R, gain=gain, discrete=discrete, lam=lam)


class SMC(Controller):
    """Sliding mode control u = (−α − k1·sw(s))/β, so that ṡ = −k1·sw(s) + γ_d·d.

    Pendulum: s = e2 + λ e1 (eq. 30) and u_eq of eq. (33). Cart-pole: the
    normal-form surface s = λ1 z1 + λ2 z2 + λ3 z3 + z4 with the corrected
    equivalent control (see ``docs/theory.md``).

    Args:
        env: an oasmc-gym env (wrapped or not): nominal model, ``dt``, actuator
            limit, reference and (with ``known_disturbance``) disturbance.
        lam: λ (pendulum, default 2; λ = 1 gives s(0) = 0 at the paper's x(0))
            or (λ1, λ2, λ3) (cart-pole, default (3.375, 6.75, 4.5); needs λ2 λ3 > λ1).
        k1: sliding gain k1 >= 0 (default: the paper's, 2 and 0.2).
        phi: boundary layer φ > 0 for ``sat`` / ``tanh`` (default 0.5 and 1.0).
        switching: ``"sign"`` (default, eq. 5), ``"sat"`` (eq. 24) or ``"tanh"``.
        equivalent: cart-pole ``"nonlinear"`` (default) or ``"linear"`` (eq. 43) model.
        known_disturbance: cancel d(t) in u_eq (eq. 48's assumption; default
            False; deterministic disturbances only).

    A parameter of another controller (``Q``, ``mode``, ...) is a TypeError.
    """

    kind: ClassVar[str] = "smc"

    def __init__(
        self,
        env: gym.Env | OasmcEnv,
        *,
        lam: _Numbers = None,
        k1: float | None = None,
        phi: float | None = None,
        switching: str | None = None,
        equivalent: str | None = None,
        known_disturbance: bool = False,
    ) -> None:
        Controller.__init__(
            self,
            env,
            lam=lam,
            k1=k1,
            phi=phi,
            switching=switching,
            equivalent=equivalent,
            known_disturbance=known_disturbance,
        )


class OSMC(SMC):
    """LQR + SMC, u = u_LQR + u_SMC (eq. 22), with fixed k1 and φ.

    Args:
        env: an oasmc-gym env (wrapped or not).
        lam, k1, phi, switching, equivalent, known_disturbance: the SMC part
            (see :class:`SMC`).
        Q, R, gain, discrete: the LQR part (see :class:`LQR`).

    A parameter of another controller (``mode``, ``psi1``, ...) is a TypeError.
    """

    kind: ClassVar[str] = "osmc"

    def __init__(
        self,
        env: gym.Env | OasmcEnv,
        *,
        lam: _Numbers = None,
        k1: float | None = None,
        phi: float | None = None,
        switching: str | None = None,
        equivalent: str | None = None,
        known_disturbance: bool = False,
        Q: _Numbers = None,
        R: _Numbers = None,
        gain: _Numbers = None,
        discrete: bool = False,
    ) -> None:
        Controller.__init__(
            self,
            env,
            lam=lam,
            k1=k1,
            phi=phi,
            switching=switching,
            equivalent=equivalent,
            known_disturbance=known_disturbance,
            Q=Q,
            R=R,
            gain=gain,
            discrete=discrete,
        )


class OASMC(OSMC):
    """Optimal adaptive SMC: OSMC whose k1 and φ follow gradient descent on s·ṡ.

    Args:
        env: an oasmc-gym env (wrapped or not).
        mode: ``"corrected"`` (default): φ̇ = −ψ1 k1 s²/φ² inside the layer,
            k̇1 = ψ2 s sat(s/φ) (the true gradient; the printed eq. 41 drops the
            factor s), φ kept in [phi_min, phi_max] and k1 in [k1_min, k1_max]
            by projection. ``"paper"``: eqs. (38), (41) (pendulum) or (49), (50)
            (cart-pole) exactly as printed, no floor on φ (it may reach 0, where
            sat(s/φ) becomes sgn(s)) and no bounds on k1.
        psi1: learning rate ψ1 >= 0 of φ (eq. 25; default 0.5).
        psi2: learning rate ψ2 >= 0 of k1 (eq. 26; default 1.0).
        k1: k1(0) (default: the paper's, 2 and 0.2).
        phi: φ(0) (default 0.5 and 1.0).
        k1_min, k1_max: bounds of k1 in corrected mode (default 0 and
            max(10·k1(0), 1)); or ``k1_bounds=(lo, hi)``.
        phi_min: floor of φ (default k1_max·dt: keeps the sampled layer's loop
            gain ≤ 1); phi_max: ceiling (default φ(0)).
        lam, equivalent, known_disturbance: the SMC part (see :class:`SMC`);
            ``switching`` must be ``"sat"`` (the default here).
        Q, R, gain, discrete: the LQR part (see :class:`LQR`).

    A parameter of another controller is a TypeError.
    """

    kind: ClassVar[str] = "oasmc"

    def __init__(
        self,
        env: gym.Env | OasmcEnv,
        *,
        mode: str | None = None,
        psi1: float | None = None,
        psi2: float | None = None,
        k1: float | None = None,
        phi: float | None = None,
        k1_min: float | None = None,
        k1_max: float | None = None,
        k1_bounds: tuple[float, float] | None = None,
        phi_min: float | None = None,
        phi_max: float | None = None,
        lam: _Numbers = None,
        switching: str | None = None,
        equivalent: str | None = None,
        known_disturbance: bool = False,
        Q: _Numbers = None,
        R: _Numbers = None,
        gain: _Numbers = None,
        discrete: bool = False,
    ) -> None:
        Controller.__init__(
            self,
            env,
            mode=mode,
            psi1=psi1,
            psi2=psi2,
            k1=k1,
            phi=phi,
            k1_min=k1_min,
            k1_max=k1_max,
            k1_bounds=k1_bounds,
            phi_min=phi_min,
            phi_max=phi_max,
            lam=lam,
            switching=switching,
            equivalent=equivalent,
            known_disturbance=known_disturbance,
            Q=Q,
            R=R,
            gain=gain,
            discrete=discrete,
        )


class ZeroInput(Controller):
    """The zero-input baseline u = 0, reported beside every controller.

    The paper's pendulum is damped and stable at x = 0, so doing nothing already
    costs little; this baseline shows how much each controller actually adds.

    Args:
        env: an oasmc-gym env (wrapped or not).
        lam: the sliding surface the diagnostics' ``s`` is measured on
            (default: SMC's).

    Any other parameter is a TypeError.
    """

    kind: ClassVar[str] = "zero"

    def __init__(self, env: gym.Env | OasmcEnv, *, lam: _Numbers = None) -> None:
        Controller.__init__(self, env, lam=lam)


#: The env id each plant's policy files are made for.
_PLANT_ENV_IDS = {"pendulum": "OasmcPendulum-v0", "cartpole": "OasmcCartPole-v0"}


class LearnedPolicy(Controller):
    """A learned agent (SB3 PPO, SAC or TD3) run in Rust from its policy file, without torch.

    The network computes exactly SB3's deterministic ``predict`` (with the frozen
    ``VecNormalize`` observation statistics applied first): an MLP whose action
    ``a`` in [-1, 1] is the Gaussian mean clipped (PPO) or the tanh-squashed
    output (SAC, TD3). A file that says ``"odd": true`` (an odd policy or the odd
    projection of a network, :mod:`oasmc_gym.agents.symmetric`) applies the clip or
    the tanh to ``(z(o) − z(−o)) / 2``, ``z`` the network's last layer, so that its
    action is an odd function of the observation. The command is
    ``u = a · max_input``. Batched ``predict``
    evaluates the whole batch in one Rust call with the interpreter released;
    :func:`oasmc_gym.rollout` runs its episodes in Rust like every controller.

    Its :attr:`diagnostics` carry the sliding variable ``s`` of the plant's default
    SMC surface (the surface every controller is measured on), ``u_lqr = u_eq =
    u_sw = 0`` and ``k1 = phi = nan`` (a network has no such gains).

    Args:
        env: an oasmc-gym env (wrapped or not) of the plant the agent was trained on.
        path: the policy file (``.npz``, see :mod:`oasmc_gym.agents.policy_file`).

    Raises:
        ValueError: the file is missing or unreadable, or its network does not fit
            ``env`` (another plant, other observation or action widths).
    """

    kind: ClassVar[str] = "learned"

    def __init__(self, env: gym.Env | OasmcEnv, path: str | os.PathLike[str]) -> None:
        from oasmc_gym.agents.policy_file import load_policy_file

        self._env = _oasmc_env(env)
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be a path to a policy file, got {type(path).__name__}")
        pf = load_policy_file(path)
        plant = self._env.plant
        env_id = _PLANT_ENV_IDS.get(plant, plant)
        if pf.metadata["env_id"] != env_id:
            raise ValueError(f"policy file {path}: trained for {pf.metadata['env_id']!r}, but the env is {env_id!r}")
        kwargs: dict[str, Any] = {}
        if pf.obs_mean is not None:
            kwargs = {
                "obs_mean": [float(v) for v in pf.obs_mean],
                "obs_var": [float(v) for v in pf.obs_var] if pf.obs_var is not None else None,
                "epsilon": float(pf.metadata["epsilon"]),
                "clip_obs": float(pf.metadata["clip_obs"]),
            }
        kwargs["odd"] = bool(pf.metadata.get("odd", False))
        try:
            self._core = _core.ControllerCore.learned(
                self._env._core, pf.layers, pf.metadata["activation"], pf.metadata["output"], **kwargs
            )
        except ValueError as exc:
            raise ValueError(f"policy file {path} does not fit {env_id}: {exc}") from None
        self._path = Path(path)
        self._metadata = pf.metadata

    @classmethod
    def from_file(cls, env: gym.Env | OasmcEnv, path: str | os.PathLike[str]) -> LearnedPolicy:
        """The agent stored in ``path``, for ``env``."""
        return cls(env, path)

    @classmethod
    def from_env(  # type: ignore[override]
        cls,
        env: gym.Env | OasmcEnv,
        path: str | os.PathLike[str] | None = None,
        *,
        algorithm: str = "ppo",
        variant: str | None = None,
    ) -> LearnedPolicy:
        """The agent in ``path``; by default the shipped ``algorithm`` agent for ``env``'s plant.

        See :func:`oasmc_gym.agents.shipped_agent` for ``algorithm`` and ``variant``.
        """
        if path is None:
            from oasmc_gym.agents import shipped_agent

            plant = _oasmc_env(env).plant
            path = shipped_agent(algorithm, _PLANT_ENV_IDS.get(plant, plant), variant)
        return cls(env, path)

    @property
    def metadata(self) -> dict[str, Any]:
        """The policy file's metadata record (algorithm, env id, training record ...)."""
        return dict(self._metadata)

    @property
    def algorithm(self) -> str:
        """``"ppo"``, ``"sac"`` or ``"td3"`` (from the file)."""
        return str(self._metadata["algorithm"])

    @property
    def path(self) -> Path:
        """The policy file it was loaded from."""
        return self._path

    def __repr__(self) -> str:
        core = getattr(self, "_core", None)
        if core is None:
            return "<LearnedPolicy (not built)>"
        return f"LearnedPolicy({core.plant}, algorithm={self.algorithm!r}, path={str(self._path)!r})"


#: The controllers by name, as the benchmark and the CLI spell them.
CONTROLLERS: dict[str, type[Controller]] = {
    "zero": ZeroInput,
    "lqr": LQR,
    "smc": SMC,
    "osmc": OSMC,
    "oasmc": OASMC,
}
