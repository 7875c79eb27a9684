"""Type stubs of the compiled core ``oasmc_gym._core`` (Rust, PyO3)."""

from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypedDict, final

import numpy as np
from numpy.typing import NDArray
from typing_extensions import Self

__all__ = [
    "EnvCore",
    "ControllerCore",
    "BatchCore",
    "solve_riccati",
    "gymnasium_core_seeds",
    "DISTURBANCE_KINDS",
    "__version__",
    "STATE_VERSION",
    "LIMITS",
    "PLANTS",
]

__version__: str
DISTURBANCE_KINDS: list[str]
STATE_VERSION: int

class _Limits(TypedDict):
    MAX_SUBSTEPS: int
    MAX_NUM_ENVS: int
    MAX_THREADS: int
    MAX_STEPS: int
    MAX_CONTROLLER_ENVS: int
    MAX_ROLLOUT_STEPS: int
    DT_MIN: float
    DT_MAX: float
    MAX_INPUT: float
    MAX_WEIGHT: float
    MAX_OBS_HIGH: float
    MAX_REFERENCE: float
    MAX_DISTURBANCE: float

#: The limits the core enforces: size limits (ints) and magnitude limits (floats).
LIMITS: _Limits
#: The core's plants by name: ``dim``, ``state_names``, ``param_names``, ``position_indices``,
#: ``param_bounds`` (parameter name -> ``(low, high, low_inclusive)``: finite values with
#: ``low < v <= high``, or ``low <= v <= high`` when ``low_inclusive``).
PLANTS: dict[str, dict[str, Any]]

_Spec = Mapping[str, Any]

@final
class EnvCore:
    """The simulation core of one environment. Errors raise ``ValueError`` (bad
    values) or ``TypeError`` (bad types); nothing panics."""

    def __new__(
        cls,
        plant: str,  # "pendulum" or "cartpole" (ValueError otherwise)
        *,
        params: Mapping[str, float] | None = None,
        model: Literal["rigid_rod", "point_mass"] = "rigid_rod",
        dt: float = 0.01,
        substeps: int = 10,
        integrator: str = "rk4",  # "rk4" or "euler" (ValueError otherwise)
        disturbance: _Spec | Sequence[_Spec] | None = None,
        reference: _Spec | Sequence[_Spec] | None = None,
        max_input: float = 1.0,
        q: Sequence[float] | None = None,
        r: float = 1.0,
        param_ranges: Mapping[str, tuple[float, float]] | None = None,
        init_low: Sequence[float] | None = None,
        init_high: Sequence[float] | None = None,
        limits: Sequence[float] | None = None,
        obs_high: Sequence[float] | None = None,
        wrap_angle: int | None = None,
        obs_noise_std: Sequence[float] | None = None,
        fall_penalty: float | None = None,
        horizon_steps: int = 0,
        seed: int = 0,
    ) -> Self: ...
    @property
    def plant(self) -> Literal["pendulum", "cartpole"]: ...
    @property
    def dim(self) -> int: ...
    @property
    def state_names(self) -> list[str]: ...
    @property
    def dt(self) -> float: ...
    @property
    def max_input(self) -> float: ...
    @property
    def Q(self) -> NDArray[np.float64]: ...
    @property
    def R(self) -> float: ...
    @property
    def model(self) -> str | None: ...
    @property
    def nominal_params(self) -> dict[str, float]: ...
    @property
    def true_params(self) -> dict[str, float]: ...
    @property
    def state(self) -> NDArray[np.float64]: ...
    @property
    def obs_noise_std(self) -> NDArray[np.float64]: ...
    @property
    def noise(self) -> NDArray[np.float64]: ...
    @property
    def time(self) -> float: ...
    @property
    def steps(self) -> int: ...
    horizon_steps: int
    @property
    def disturbance(self) -> list[dict[str, Any]]: ...
    @property
    def reference(self) -> list[dict[str, Any]]: ...
    def seed(self, seed: int) -> None: ...
    def reset(
        self,
        state: Sequence[float] | None = None,
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
    ) -> tuple[NDArray[np.float32], dict[str, Any]]: ...
    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, dict[str, Any]]: ...
    def step_input(self, u: float) -> tuple[NDArray[np.float32], float, bool, dict[str, Any]]: ...
    def drift(self, x: Sequence[float]) -> NDArray[np.float64]: ...
    def input_gain(self, x: Sequence[float]) -> NDArray[np.float64]: ...
    def linearize(self, x: Sequence[float], u: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def disturbance_at(self, t: float) -> float: ...
    def disturbance_bound(self) -> float | None: ...
    def reference_at(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def render(
        self, width: int, height: int, u: float, d: float, d_scale: float, t: float, x_threshold: float = 10.0
    ) -> NDArray[np.uint8]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(plant: str, data: bytes) -> EnvCore: ...
    def __copy__(self) -> EnvCore: ...
    def __deepcopy__(self, memo: Any) -> EnvCore: ...

def gymnasium_core_seeds(seeds: NDArray[np.uint64]) -> NDArray[np.uint64]: ...
def solve_riccati(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    q: NDArray[np.float64],
    r: NDArray[np.float64],
    discrete: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, int]: ...

@final
class ControllerCore:
    """The paper's controllers for one plant, one adaptive state per env of a batch."""

    def __new__(
        cls,
        env: EnvCore,
        kind: str,  # "lqr", "smc", "osmc", "oasmc" or "zero" (ValueError otherwise)
        *,
        lam: Sequence[float] | None = None,
        switching: Literal["sign", "sat", "tanh"] | None = None,
        equivalent: Literal["nonlinear", "linear"] = "nonlinear",
        k1: float | None = None,
        phi: float | None = None,
        psi1: float | None = None,
        psi2: float | None = None,
        mode: Literal["corrected", "paper"] = "corrected",
        k1_min: float | None = None,
        k1_max: float | None = None,
        phi_min: float | None = None,
        phi_max: float | None = None,
        known_disturbance: bool = False,
        q: Sequence[float] | None = None,
        r: float | None = None,
        gain: Sequence[float] | None = None,
        discrete: bool = False,
    ) -> Self: ...
    @staticmethod
    def learned(
        env: EnvCore,
        layers: Sequence[tuple[NDArray[np.float32], NDArray[np.float32]]],
        activation: Literal["tanh", "relu"],
        output: Literal["clip", "tanh"],
        *,
        obs_mean: Sequence[float] | None = None,
        obs_var: Sequence[float] | None = None,
        epsilon: float = 1e-8,
        clip_obs: float = 10.0,
        odd: bool = False,
    ) -> ControllerCore: ...
    def network(self) -> dict[str, Any] | None: ...
    @property
    def kind(self) -> str: ...
    @property
    def plant(self) -> str: ...
    @property
    def dim(self) -> int: ...
    @property
    def dt(self) -> float: ...
    @property
    def max_input(self) -> float: ...
    @property
    def disturbance_gain(self) -> float: ...
    @property
    def params(self) -> dict[str, Any]: ...
    @property
    def gain(self) -> NDArray[np.float64]: ...
    @property
    def n_states(self) -> int: ...
    def closed_loop_matrix(self) -> NDArray[np.float64]: ...
    def reset(self, n: int | None = None) -> None: ...
    def reset_mask(self, mask: Sequence[bool]) -> None: ...
    def predict(self, obs: NDArray[np.float32] | NDArray[np.float64]) -> NDArray[np.float32]: ...
    def control(self, t: float, x: Sequence[float]) -> float: ...
    def surface(self, t: float, x: Sequence[float]) -> float: ...
    def diagnostics(self, i: int = 0) -> dict[str, Any]: ...
    def adaptive_state(self) -> dict[str, NDArray[np.float64]]: ...
    def rollout(self, env: EnvCore, max_steps: int) -> dict[str, Any]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(data: bytes) -> ControllerCore: ...
    def __copy__(self) -> ControllerCore: ...
    def __deepcopy__(self, memo: Any) -> ControllerCore: ...

@final
class BatchCore:
    """N environments of one plant with Gymnasium's vector semantics."""

    def __new__(
        cls,
        envs: Sequence[EnvCore],
        autoreset_mode: Literal["NextStep", "SameStep", "Disabled"] = "NextStep",
        max_episode_steps: int | None = None,
        num_threads: int = 1,
        render_rows: bool = True,
    ) -> Self: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def autoreset_mode(self) -> str: ...
    @property
    def max_episode_steps(self) -> int | None: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def render_rows(self) -> bool: ...
    @property
    def done(self) -> NDArray[np.bool_]: ...
    @property
    def states(self) -> NDArray[np.float64]: ...
    def true_params(self, i: int) -> dict[str, float]: ...
    def seed(self, i: int, seed: int) -> None: ...
    def seed_many(self, indices: NDArray[np.uint64], seeds: NDArray[np.uint64]) -> None: ...
    def reset(
        self, mask: NDArray[np.bool_] | None = None, state: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]: ...
    def step(
        self, actions: NDArray[np.float32] | NDArray[np.float64], x_ref_zeros: NDArray[np.float64] | None = None
    ) -> tuple[
        NDArray[np.float32],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        dict[str, Any],
        dict[str, Any] | None,
    ]: ...
    def render(
        self, i: int, width: int, height: int, d_scale: float, x_threshold: float = 10.0
    ) -> NDArray[np.uint8]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(data: bytes, render_rows: bool = True) -> BatchCore: ...
