"""The disturbed damped pendulum of the OASMC paper, eq. (27)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

from numpy.typing import ArrayLike

from oasmc_gym._core import PLANTS
from oasmc_gym.envs.base import DisturbanceArg, OasmcEnv, positive_limit

__all__ = ["OasmcPendulumEnv", "PAPER_PENDULUM_STATE"]

#: The paper's initial state x(0) = [-1, 1] (section 3.1), in this env's order [θ, θ̇].
PAPER_PENDULUM_STATE = (-1.0, 1.0)

_DEFAULT_DISTURBANCE = {"kind": "sine", "amplitude": 2.0, "frequency": 1.0, "phase": 0.0}


class OasmcPendulumEnv(OasmcEnv):
    r"""
    ## Description

    The disturbed damped pendulum of *Optimal Adaptive Sliding Mode Control for a
    Class of Nonlinear Affine Systems*, eq. (27), simulated by a Rust core:

    $$\ddot\theta = -\frac{g}{l}\sin\theta - \frac{b}{m l^2}\dot\theta + \frac{u}{m l^2} + d(t)$$

    θ is measured from the **downward**, stable equilibrium: this is a regulation
    task around a stable point, not a swing-up. The damping term is the physical
    $b/(m l^2)$ (the paper prints $b/(l m^2)$ in eq. (27); docs/errata.md, erratum 1), and the
    torque enters as $u/(m l^2)$ (the paper's $g(x) = [0, 1]^T$ with its
    $m = l = 1$). The default disturbance is the paper's $d(t) = 2\sin t$.

    ## Action Space

    `Box(-1, 1, (1,), float32)`: the normalized torque. Values outside [-1, 1]
    are clipped (actuator saturation); `u = action · max_torque`.

    | Num | Action            | Min | Max | Unit (after scaling) |
    |-----|-------------------|-----|-----|----------------------|
    | 0   | normalized torque | -1  | 1   | N·m (× `max_torque`) |

    ## Observation Space

    `Box(-high, high, (2,), float32)`, the state itself:

    | Num | Observation | Min        | Max       | Unit  |
    |-----|-------------|------------|-----------|-------|
    | 0   | θ (wrapped) | -π         | π         | rad   |
    | 1   | θ̇           | -2·max_speed | 2·max_speed | rad/s |

    θ is kept in [-π, π) (the pendulum's configuration space is a circle).
    With `obs_noise_std > 0` the observation is the state plus Gaussian
    measurement noise (θ re-wrapped, then clipped to the bounds); the reward,
    termination and `env.unwrapped.state` use the true state.

    ## Rewards

    $r_k = -(e_k^T Q e_k + R u_k^2)\,dt$ with $e_k = x_k - x_{ref}(t_k)$ (angle
    wrapped): the sampled LQR cost, eq. (19), with the paper's $Q = 3I$, $R = 1$.
    A termination (below) adds the fall penalty (see `fall_penalty`).

    ## Starting State

    θ ~ U[-π, π], θ̇ ~ U[-2, 2] (change with `init_low` / `init_high` or
    `reset(options={"low": ..., "high": ...})`). The paper's start is
    `reset(options={"state": PAPER_PENDULUM_STATE})`.

    ## Episode End

    1. Termination: |θ̇| > `max_speed`, or the integration produced a non-finite
       state (`info["diverged"]`; the observation is then the last finite state).
    2. Truncation: 1000 steps (10 s at the default `dt`), set by the registration.

    ## Info

    `t` (time of the returned observation, s), `u` (the torque applied over the
    step, after saturation, N·m), `d` (the disturbance at the start of the step),
    `x_ref` (the reference at `t`), `diverged`.

    ## Arguments

    ```python
    gymnasium.make("OasmcPendulum-v0", g=10.0, l=1.0, m=1.0, b=2.0, dt=0.01, substeps=10,
                   integrator="rk4", disturbance={"kind": "sine", "amplitude": 2.0},
                   max_torque=20.0, Q=3.0, R=1.0)
    ```

    * `g`, `l`, `m`, `b`: gravity (m/s², ≥ 0), length (m, > 0), mass (kg, > 0),
      viscous friction (N·m·s/rad, ≥ 0); the paper's values are the defaults.
    * `dt`: control period (s, > 0); `substeps`: physics steps per control
      period (≥ 1), under a zero-order hold of `u`; `integrator`: `"rk4"` or `"euler"`.
    * `disturbance`: `None`, a spec dict or a list of them (summed). Kinds:
      `sine` (amplitude, frequency [rad/s], phase), `constant` (value),
      `step` (amplitude, time), `impulse` (amplitude, time, duration),
      `white_noise` (std), `ou` (std, tau), `random_sine` (`amplitude_low`,
      `amplitude_high`, `frequency_low` > 0 and `frequency_high`, default 1,
      `phase_low` and `phase_high`, default 0 and 2π: a sine whose amplitude,
      frequency (log-uniform) and phase every reset draws within these ranges).
      Random kinds draw from the seeded RNG.
      Each term's scale (amplitude, |value| or std) and their sum over the
      terms are at most 1e38, so that `d(t)` and its noise stay finite.
    * `reference`: `None` (regulation to 0), or spec dicts `constant` (value),
      `sine` (amplitude, frequency, phase, offset), `step` (amplitude, time)
      driving θ (its rate follows). The peaks of the reference and of its first
      two derivatives (`|offset| + |amplitude|`, `|amplitude·frequency|`,
      `|amplitude·frequency²|`), summed over the terms, are at most 1e38.
    * `param_ranges`: e.g. `{"m": (0.8, 1.2)}`: the true plant's parameters drawn
      uniformly per episode; `env.unwrapped.nominal_params` stays nominal.
    * `max_torque` (in (0, 1e38]), `Q` (number, diagonal or 2×2 PSD, |Q_ij| ≤ 1e100), `R` (in (0, 1e100]),
      `max_speed` (rad/s), `init_low` / `init_high`.
    * `fall_penalty`: `"auto"` (remaining-horizon penalty, see the README) or a number ≥ 0;
      `horizon_steps`: the horizon for `"auto"`, in [0, 10¹⁵] (default: the registered time limit).
    * `obs_noise_std`: measurement noise, a number or one standard deviation per
      observed coordinate (≥ 0, at most the observation bound; default 0, exact).
      Each reset and step draws a fresh, independent zero-mean Gaussian sample from
      a noise stream of the env's seed that is separate from the initial-state,
      parameter and disturbance draws: the same seed with and without noise gives
      the same initial states, plants and disturbances (common random numbers);
      the noise samples themselves scale with the std when the same coordinates
      are noisy.

    ## Version History

    * v0: initial version.
    """

    plant: ClassVar[str] = "pendulum"
    state_names_default: ClassVar[tuple[str, ...]] = tuple(PLANTS["pendulum"]["state_names"])
    default_max_episode_steps: ClassVar[int] = 1000

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        g: float = 10.0,
        l: float = 1.0,  # noqa: E741 (the paper's symbol)
        m: float = 1.0,
        b: float = 2.0,
        dt: float = 0.01,
        substeps: int = 10,
        integrator: str = "rk4",
        disturbance: DisturbanceArg = _DEFAULT_DISTURBANCE,
        reference: DisturbanceArg = None,
        max_torque: float = 20.0,
        Q: ArrayLike = 3.0,
        R: ArrayLike = 1.0,
        param_ranges: Mapping[str, tuple[float, float]] | None = None,
        max_speed: float = 50.0,
        init_low: ArrayLike = (-math.pi, -2.0),
        init_high: ArrayLike = (math.pi, 2.0),
        fall_penalty: float | str = "auto",
        horizon_steps: int | None = None,
        obs_noise_std: ArrayLike = 0.0,
    ) -> None:
        speed = positive_limit("max_speed", max_speed)
        super().__init__(
            params={"g": g, "l": l, "m": m, "b": b},
            model=None,
            dt=dt,
            substeps=substeps,
            integrator=integrator,
            disturbance=disturbance,
            reference=reference,
            max_input=max_torque,
            Q=Q,
            R=R,
            param_ranges=param_ranges,
            init_low=init_low,
            init_high=init_high,
            limits=(math.inf, speed),
            obs_high=(math.pi, 2.0 * speed),
            wrap_angle=0,
            fall_penalty=fall_penalty,
            horizon_steps=horizon_steps,
            obs_noise_std=obs_noise_std,
            render_mode=render_mode,
            input_name="max_torque",
        )

    @property
    def max_torque(self) -> float:
        """Actuator limit (N·m)."""
        return self.max_input

    def __repr__(self) -> str:
        return f"<OasmcPendulumEnv params={self.nominal_params} dt={self.dt}>"
