"""The cart-pole (inverted pendulum on a cart) of the OASMC paper, eq. (42) as corrected."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from oasmc_gym._core import PLANTS
from oasmc_gym.envs.base import DisturbanceArg, OasmcEnv, positive_limit

__all__ = ["OasmcCartPoleEnv", "PAPER_CARTPOLE_STATE", "paper_to_gym_order", "gym_to_paper_order"]

#: The paper's x(0) = [-π/3, 0, 5, 0] is printed in the order [θ, θ̇, x, ẋ]
#: (docs/errata.md, erratum 8); in this env's (Gymnasium's) order [x, ẋ, θ, θ̇] it is:
PAPER_CARTPOLE_STATE = (5.0, 0.0, -math.pi / 3.0, 0.0)

_DEFAULT_DISTURBANCE = {"kind": "sine", "amplitude": 0.2, "frequency": 1.0, "phase": 0.0}

# [θ, θ̇, x, ẋ] (the paper's printed gain and x(0)) <-> [x, ẋ, θ, θ̇] (this env).
_PAPER_TO_GYM = (2, 3, 0, 1)


def _four_numbers(v: ArrayLike) -> list[float]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(f"expected 4 numbers, got {a.size} (shape {a.shape})")
    return [float(x) for x in a]


def paper_to_gym_order(v: ArrayLike) -> tuple[float, ...]:
    """Reorder a 4-vector from the paper's printed order [θ, θ̇, x, ẋ] to [x, ẋ, θ, θ̇]."""
    seq = _four_numbers(v)
    return tuple(seq[i] for i in _PAPER_TO_GYM)


def gym_to_paper_order(v: ArrayLike) -> tuple[float, ...]:
    """Reorder a 4-vector from [x, ẋ, θ, θ̇] to the paper's printed order [θ, θ̇, x, ẋ]."""
    seq = _four_numbers(v)
    return tuple(seq[i] for i in _PAPER_TO_GYM)  # the permutation is its own inverse


class OasmcCartPoleEnv(OasmcEnv):
    r"""
    ## Description

    The cart-pole of *Optimal Adaptive Sliding Mode Control for a Class of
    Nonlinear Affine Systems*, section 3.2, simulated by a Rust core. A pole of
    mass `m` and length `L` is hinged on a cart of mass `M`; a horizontal force
    `u` drives the cart. The default is the **rigid-rod** model (inertia
    $mL^2/12$ about the rod's centre, $l = L/2$), whose linearization at the
    upright equilibrium is exactly the paper's eq. (43), the model its printed
    LQR gain needs (docs/errata.md, erratum 6). `model="point_mass"` gives eq. (42). The input
    sign of θ̈ is corrected (docs/errata.md, erratum 7): pushing the cart toward +x tips the
    pole toward -x. The default disturbance is the paper's $d(t) = 0.2\sin t$, an
    angular acceleration on θ̈ (eq. 42's $e = [0, 0, 0, 1]^T$).

    ## Action Space

    `Box(-1, 1, (1,), float32)`: the normalized force, clipped to [-1, 1];
    `u = action · max_force` (N), positive toward +x.

    | Num | Action           | Min | Max | Unit (after scaling) |
    |-----|------------------|-----|-----|----------------------|
    | 0   | normalized force | -1  | 1   | N (× `max_force`)    |

    ## Observation Space

    `Box(-high, high, (4,), float32)`, the state in Gymnasium's order
    (the paper prints its gain and x(0) as [θ, θ̇, x, ẋ]: docs/errata.md, erratum 8; see
    `paper_to_gym_order`):

    | Num | Observation | Min                | Max               | Unit  |
    |-----|-------------|--------------------|-------------------|-------|
    | 0   | x           | -2·x_threshold     | 2·x_threshold     | m     |
    | 1   | ẋ           | -2·max_speed       | 2·max_speed       | m/s   |
    | 2   | θ           | -2·theta_threshold | 2·theta_threshold | rad   |
    | 3   | θ̇           | -2·max_speed       | 2·max_speed       | rad/s |

    θ = 0 is upright, θ > 0 leans toward +x. With `obs_noise_std > 0` the
    observation is the state plus Gaussian measurement noise (clipped to the
    bounds); the reward, termination and `env.unwrapped.state` use the true state.

    ## Rewards

    $r_k = -(e_k^T Q e_k + R u_k^2)\,dt$, $e_k = x_k - x_{ref}(t_k)$: the sampled LQR
    cost (eq. 19) with the paper's $Q = I_4$, $R = 1$. A negative per-step
    reward plus termination would teach an agent to fall early; so a termination
    costs the **remaining-horizon fall penalty**: the stage cost of the terminal
    state at full force, held until the time limit,
    $(e_T^T Q e_T + R\,u_{max}^2)(T - t)$. Ending early is then never cheaper than
    staying up, and the penalty scales with the task's own cost. Set
    `fall_penalty` to a number for a fixed penalty (0 disables it).

    ## Starting State

    Uniform on x ∈ [-1, 1], ẋ ∈ [-0.5, 0.5], θ ∈ [-0.2, 0.2], θ̇ ∈ [-0.5, 0.5]
    (`init_low` / `init_high`, or `reset(options={"low": ..., "high": ...})`).
    The paper's start: `reset(options={"state": PAPER_CARTPOLE_STATE})`
    (cart at 5 m, θ = -π/3).

    ## Episode End

    1. Termination: the pole falls (|θ| > `theta_threshold`, default π/2), the
       cart leaves the track (|x| > `x_threshold`, default 10 m: the paper's
       start is at 5 m), a speed exceeds `max_speed`, or the state became
       non-finite (`info["diverged"]`).
    2. Truncation: 2000 steps (20 s at the default `dt`), set by the registration.

    ## Info

    `t`, `u` (force applied after saturation, N), `d` (disturbance at the start of
    the step), `x_ref`, `diverged`.

    ## Arguments

    ```python
    gymnasium.make("OasmcCartPole-v0", g=9.8, M=1.0, m=0.1, L=0.5, model="rigid_rod",
                   dt=0.01, substeps=10, integrator="rk4", max_force=50.0, Q=1.0, R=1.0)
    ```

    * `g` (≥ 0), `M`, `m`, `L` (> 0): gravity, cart mass, pole mass, pole length;
      the paper's values are the defaults. `model`: `"rigid_rod"` | `"point_mass"`.
    * `dt`, `substeps`, `integrator`, `disturbance`, `reference` (on `x`,
      coordinate 0, or on θ, coordinate 2), `param_ranges`, `Q` (number, diagonal
      or 4×4 PSD), `R`, `init_low`, `init_high`, `fall_penalty`, `horizon_steps`,
      `obs_noise_std` (measurement noise, a number or 4 standard deviations in
      [x, ẋ, θ, θ̇] order): as for `OasmcPendulum-v0`.
    * `max_force` (N, in (0, 1e38]), `x_threshold` (m), `theta_threshold` (rad),
      `max_speed` (limit on |ẋ| and |θ̇|).

    ## Version History

    * v0: initial version.
    """

    plant: ClassVar[str] = "cartpole"
    state_names_default: ClassVar[tuple[str, ...]] = tuple(PLANTS["cartpole"]["state_names"])
    default_max_episode_steps: ClassVar[int] = 2000

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        g: float = 9.8,
        M: float = 1.0,  # the paper's symbol
        m: float = 0.1,
        L: float = 0.5,
        model: str = "rigid_rod",
        dt: float = 0.01,
        substeps: int = 10,
        integrator: str = "rk4",
        disturbance: DisturbanceArg = _DEFAULT_DISTURBANCE,
        reference: DisturbanceArg = None,
        max_force: float = 50.0,
        Q: ArrayLike = 1.0,
        R: ArrayLike = 1.0,
        param_ranges: Mapping[str, tuple[float, float]] | None = None,
        x_threshold: float = 10.0,
        theta_threshold: float = math.pi / 2.0,
        max_speed: float = 50.0,
        init_low: ArrayLike = (-1.0, -0.5, -0.2, -0.5),
        init_high: ArrayLike = (1.0, 0.5, 0.2, 0.5),
        fall_penalty: float | str = "auto",
        horizon_steps: int | None = None,
        obs_noise_std: ArrayLike = 0.0,
    ) -> None:
        if not isinstance(model, str):
            raise TypeError(f"model must be 'rigid_rod' or 'point_mass', got {type(model).__name__}")
        speed = positive_limit("max_speed", max_speed)
        self._x_threshold = positive_limit("x_threshold", x_threshold)
        lim = [
            positive_limit("x_threshold", x_threshold),
            speed,
            positive_limit("theta_threshold", theta_threshold),
            speed,
        ]
        super().__init__(
            params={"g": g, "M": M, "m": m, "L": L},
            model=model,
            dt=dt,
            substeps=substeps,
            integrator=integrator,
            disturbance=disturbance,
            reference=reference,
            max_input=max_force,
            Q=Q,
            R=R,
            param_ranges=param_ranges,
            init_low=init_low,
            init_high=init_high,
            limits=[float(v) for v in lim],
            obs_high=[2.0 * float(v) for v in lim],
            wrap_angle=None,
            fall_penalty=fall_penalty,
            horizon_steps=horizon_steps,
            obs_noise_std=obs_noise_std,
            render_mode=render_mode,
            input_name="max_force",
        )

    def _render_kwargs(self) -> dict[str, float]:
        return {"x_threshold": self._x_threshold}

    @property
    def max_force(self) -> float:
        """Actuator limit (N)."""
        return self.max_input

    @property
    def model(self) -> str:
        """`"rigid_rod"` or `"point_mass"`."""
        return str(self._core.model)

    def __repr__(self) -> str:
        return f"<OasmcCartPoleEnv params={self.nominal_params} model={self.model!r} dt={self.dt}>"
