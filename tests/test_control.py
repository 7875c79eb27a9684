"""The reference controllers of ``oasmc_gym.control`` (LQR, SMC, OSMC, OASMC).

What is checked: Theorem 2's reaching behaviour on the nominal pendulum (with the
corrected bound of docs/errata.md, erratum 12), bit-equality of the Rust rollout with a Python
loop over ``env.step``, the paper's scenarios (which controllers stabilize them,
and which of the paper's own settings do not), the adaptation laws (corrected and
as printed, docs/errata.md, errata 4–5), diagnostics, batching, SB3 compatibility, parameter
validation and pickling. Thresholds carry the measured values in comments.
"""

from __future__ import annotations

import copy
import math
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import oasmc_gym
from oasmc_gym import PAPER_CARTPOLE_STATE, PAPER_PENDULUM_STATE, rollout
from oasmc_gym.control import LQR, OASMC, OSMC, SMC, Controller

PENDULUM = "OasmcPendulum-v0"
CARTPOLE = "OasmcCartPole-v0"
ENV_IDS = (PENDULUM, CARTPOLE)
CLASSES = (LQR, SMC, OSMC, OASMC)
#: Every controller variant whose Rust rollout must equal the Python loop.
VARIANTS = {
    "LQR": (LQR, {}),
    "SMC": (SMC, {}),
    "OSMC": (OSMC, {}),
    "OASMC": (OASMC, {}),
    "OASMC-paper": (OASMC, {"mode": "paper"}),
}
OU = {"kind": "ou", "std": 0.3, "tau": 0.5}


def pendulum_scenario(**kw) -> gym.Env:
    """The paper's pendulum run: 1 kHz, no substeps, d = 2 sin t (the default), 20 s."""
    return gym.make(PENDULUM, dt=1e-3, substeps=1, max_episode_steps=20_000, **kw)


def cartpole_scenario(**kw) -> gym.Env:
    """The paper's cart-pole run: 1 kHz, no substeps, d = 0.2 sin t (the default), 30 s."""
    return gym.make(CARTPOLE, dt=1e-3, substeps=1, max_episode_steps=30_000, **kw)


def paper_state(env_id: str):
    return PAPER_PENDULUM_STATE if env_id == PENDULUM else PAPER_CARTPOLE_STATE


# --------------------------------------------------------------------------
# Sliding mode on the nominal pendulum (Theorem 2, docs/errata.md, errata 3 and 12)
# --------------------------------------------------------------------------
K1, LAM, GAMMA, DT_FINE = 3.0, 2.0, 1.0, 1e-4


@pytest.fixture(scope="module")
def smc_reaching():
    """SMC (sign) on the nominal pendulum, d = sin t (|d| <= γ = 1 < k1 = 3), from x0 = [-1, 1], 2 s at 10 kHz."""
    env = gym.make(PENDULUM, dt=DT_FINE, substeps=1, max_torque=1e6, disturbance={"kind": "sine", "amplitude": 1.0})
    ctrl = SMC.from_env(env, k1=K1, lam=LAM)
    assert ctrl.params["switching"] == "sign"
    tr = rollout(env, ctrl, steps=20_000, state=[-1.0, 1.0])
    assert not tr.terminated
    return tr


def test_smc_initial_surface_value(smc_reaching):
    """s(0) = x2 + λ x1 = 1 + 2·(−1) = −1 at x0 = [−1, 1] (eq. 30)."""
    assert smc_reaching.s[0] == -1.0


def test_smc_reaching_condition(smc_reaching):
    """s·ṡ < 0 (successive samples) wherever |s| > 0.01: the state always moves toward the surface (eq. 8)."""
    s = smc_reaching.s
    outside = np.abs(s[:-1]) > 0.01
    assert outside.sum() > 1000  # a real reaching phase (~3000 samples)
    prod = s[:-1][outside] * np.diff(s)[outside]
    assert np.all(prod < 0), prod.max()


def test_smc_finite_time_reaching_within_corrected_bound(smc_reaching):
    """First |s| < 1e-3 happens within |s(0)|/(k1 − γ) = 0.5 s (docs/errata.md, erratum 12), and not before |s(0)|/(k1
    + γ) = 0.25 s."""
    tr = smc_reaching
    i = int(np.argmax(np.abs(tr.s) < 1e-3))
    assert abs(tr.s[i]) < 1e-3
    t_reach = tr.t[i]  # measured 0.3165 s
    s0 = abs(tr.s[0])
    assert t_reach <= s0 / (K1 - GAMMA) + 5 * DT_FINE
    assert t_reach >= s0 / (K1 + GAMMA) - 5 * DT_FINE
    # With d = sin t the reaching phase follows ṡ = k1 + sin t exactly:
    # s(t) = −1 + 3t + 1 − cos t (measured deviation 1.2e-4, from sampling).
    t = tr.t[:i]
    np.testing.assert_allclose(tr.s[:i], -1.0 + K1 * t + (1.0 - np.cos(t)), rtol=0, atol=1e-3)


def test_smc_stays_in_the_sliding_band(smc_reaching):
    """After reaching, |s| stays below 5·(k1 + γ)·dt = 2e-3 (the sampled sign law chatters in a band of order
    (k1+γ)dt)."""
    tr = smc_reaching
    i = int(np.argmax(np.abs(tr.s) < 1e-3))
    band = np.abs(tr.s[i:]).max()  # measured 6.2e-4
    assert band < 5 * (K1 + GAMMA) * DT_FINE, band


def test_lambda_one_gives_no_reaching_phase():
    """With λ = 1 the paper's x(0) = [−1, 1] lies on the surface: s(0) = 0 (docs/errata.md, erratum 3)."""
    env = gym.make(PENDULUM)
    ctrl = SMC.from_env(env, lam=1.0)
    tr = rollout(env, ctrl, steps=5, state=PAPER_PENDULUM_STATE)
    assert tr.s[0] == 0.0
    assert ctrl.surface(0.0, PAPER_PENDULUM_STATE) == 0.0
    # The default λ = 2 keeps a reaching phase.
    assert SMC.from_env(env).surface(0.0, PAPER_PENDULUM_STATE) == -1.0


# --------------------------------------------------------------------------
# Rust rollout == Python loop
# --------------------------------------------------------------------------
def python_loop(env, ctrl, steps, state, seed):
    obs, _ = env.reset(seed=seed, options=None if state is None else {"state": state})
    ctrl.reset()
    rec = {k: [] for k in ("x", "reward", "u", "k1", "phi", "s", "action")}
    for _ in range(steps):
        a, _ = ctrl.predict(obs)
        obs, r, term, _trunc, info = env.step(a)
        d = ctrl.diagnostics
        for k, v in (
            ("x", env.unwrapped.state),
            ("reward", r),
            ("u", info["u"]),
            ("k1", d["k1"]),
            ("phi", d["phi"]),
            ("s", d["s"]),
            ("action", a[0]),
        ):
            rec[k].append(v)
        if term:
            break
    return {k: np.array(v) for k, v in rec.items()}, term


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("disturbance", ["default", "ou", "ou+noise"])
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("start", ["given-state-fresh-env", "random-state-same-env"])
def test_rust_rollout_equals_python_loop(env_id, disturbance, variant, start):
    """oasmc_gym.rollout gives bit-identical states, rewards, inputs, k1, φ and s to a Python predict/step loop
    (300 steps), with measurement noise too (the controller sees the same noisy observations in both)."""
    cls, kw = VARIANTS[variant]
    env_kw = {} if disturbance == "default" else {"disturbance": OU}
    if disturbance.endswith("noise"):
        env_kw["obs_noise_std"] = [0.01, 0.05] if env_id == PENDULUM else [0.01, 0.05, 0.005, 0.05]
    seed = 12345
    state = None if start.startswith("random") else ([-1.0, 1.0] if env_id == PENDULUM else [0.5, -0.2, 0.3, 0.1])
    env = gym.make(env_id, **env_kw)
    ctrl = cls.from_env(env, **kw)
    tr = rollout(env, ctrl, steps=300, state=state, seed=seed)
    if start.startswith("random"):
        env2, ctrl2 = env, ctrl  # the same objects, re-reset
    else:
        env2 = gym.make(env_id, **env_kw)
        ctrl2 = cls.from_env(env2, **kw)
    rec, term = python_loop(env2, ctrl2, 300, state, seed)
    assert not tr.terminated and not term and tr.steps == 300
    if state is not None:
        assert np.array_equal(tr.x[0], state)
    assert np.array_equal(rec["x"], tr.x[1:])
    assert np.array_equal(rec["reward"], tr.reward)
    assert np.array_equal(rec["u"], tr.u)
    assert np.array_equal(rec["k1"], tr.k1)
    assert np.array_equal(rec["phi"], tr.phi)
    assert np.array_equal(rec["s"], tr.s)
    assert np.array_equal(rec["action"], tr.action)


def test_rollout_with_random_disturbance_depends_on_seed():
    """The OU disturbance is drawn from the seed: the same seed repeats the rollout, another seed changes it."""
    env = gym.make(PENDULUM, disturbance=OU)
    ctrl = OASMC.from_env(env)
    a = rollout(env, ctrl, steps=200, state=[0.3, 0.0], seed=1)
    b = rollout(env, ctrl, steps=200, state=[0.3, 0.0], seed=1)
    c = rollout(env, ctrl, steps=200, state=[0.3, 0.0], seed=2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.d, b.d)
    assert not np.array_equal(a.d, c.d)


# --------------------------------------------------------------------------
# The paper's scenarios
# --------------------------------------------------------------------------
#: Largest |θ| over the last 5 s of the 20-s pendulum run. Measured: LQR 0.211
#: (the residual oscillation under d = 2 sin t), SMC 9.8e-4, OSMC 8.3e-4,
#: OASMC 7.3e-3, OASMC paper mode 5.9e-3.
PENDULUM_TAIL = {
    "LQR": 0.3,
    "SMC": 5e-3,
    "OSMC": 5e-3,
    "OASMC": 0.02,
    "OASMC-paper": 0.02,
}


@pytest.fixture(scope="module")
def pendulum_runs():
    env = pendulum_scenario()
    out = {}
    for name, (cls, kw) in VARIANTS.items():
        tr = rollout(env, cls.from_env(env, **kw), state=PAPER_PENDULUM_STATE)
        out[name] = tr
    return out


@pytest.mark.parametrize("name", list(PENDULUM_TAIL))
def test_pendulum_scenario_is_stabilized(pendulum_runs, name):
    """Each controller keeps the paper's pendulum (x0 = [−1, 1], d = 2 sin t, 20 s at 1 kHz) bounded and |θ| small at
    the end."""
    tr = pendulum_runs[name]
    assert tr.steps == 20_000 and not tr.terminated and tr.truncated
    theta = tr.x[:, 0]
    assert np.all(np.isfinite(tr.x))
    assert np.abs(theta).max() <= 1.0 + 1e-9  # never beyond the initial deflection (measured: exactly 1)
    tail = np.abs(theta[-5000:]).max()
    assert tail < PENDULUM_TAIL[name], tail


def test_pendulum_smc_family_rejects_the_disturbance_better_than_lqr(pendulum_runs):
    """LQR leaves a ~0.2 rad oscillation under d = 2 sin t; every SMC variant's is at least 10x smaller."""
    lqr_tail = np.abs(pendulum_runs["LQR"].x[-5000:, 0]).max()
    assert lqr_tail > 0.1, lqr_tail  # measured 0.211
    for name in ("SMC", "OSMC", "OASMC", "OASMC-paper"):
        tail = np.abs(pendulum_runs[name].x[-5000:, 0]).max()
        assert tail < lqr_tail / 10, (name, tail)


#: Measured over the last 1 s of the 30-s cart-pole run (|x|, |θ|): LQR (0.092,
#: 0.0057), OSMC (0.105, 0.0061), OASMC (0.086, 0.0049), OASMC paper (0.040,
#: 0.0076), SMC k1=5 sat (0.117, 0.0072).
CARTPOLE_STABLE = {
    "LQR": (LQR, {}),
    "OSMC": (OSMC, {}),
    "OASMC": (OASMC, {}),
    "OASMC-paper": (OASMC, {"mode": "paper"}),
    "SMC-k1=5-sat": (SMC, {"k1": 5.0, "switching": "sat"}),
}


@pytest.mark.parametrize("name", list(CARTPOLE_STABLE))
def test_cartpole_scenario_is_stabilized(name):
    """From the paper's x(0) (cart at 5 m, θ = −60°), d = 0.2 sin t, 30 s: the cart ends home (|x| < 0.2) and upright
    (|θ| < 0.05)."""
    cls, kw = CARTPOLE_STABLE[name]
    env = cartpole_scenario()
    tr = rollout(env, cls.from_env(env, **kw), state=PAPER_CARTPOLE_STATE)
    assert tr.steps == 30_000 and not tr.terminated, (tr.steps, tr.x[-1])
    tail = tr.x[-1000:]
    assert np.abs(tail[:, 0]).max() < 0.2, tail[:, 0]
    assert np.abs(tail[:, 2]).max() < 0.05, tail[:, 2]


def test_cartpole_disturbance_gain_in_sdot():
    """ctrl._core.disturbance_gain is the coefficient of d in ṡ: c − λ2·a4/a3 from linearize() (= 12.05), and ∂s/∂θ̇ of
    the surface."""
    env = cartpole_scenario()
    ctrl = SMC.from_env(env)
    A, B = env.unwrapped.linearize()
    a1, a2, a3, a4 = A[3, 2], A[1, 2], B[3, 0], B[1, 0]
    lam2 = ctrl.params["lam"][1]
    c = a2 - a1 * a4 / a3
    assert c == pytest.approx(9.8, rel=1e-12)  # docs/errata.md, erratum 9: c = g
    gamma = c - lam2 * a4 / a3
    assert ctrl._core.disturbance_gain == pytest.approx(gamma, rel=1e-12)
    # d enters θ̈ (e = [0, 0, 0, 1]), so its gain in ṡ is ∂s/∂θ̇.
    ds = ctrl.surface(0.0, [0, 0, 0, 1.0]) - ctrl.surface(0.0, [0, 0, 0, 0.0])
    assert ds == pytest.approx(gamma, rel=1e-12)
    assert gamma == pytest.approx(12.05, rel=1e-12)
    # End to end through the simulated plant: a constant d = 1 over one short step
    # changes s by γ_d·dt (measured 12.0523 at dt = 1e-4).
    dt, x0, s_after = 1e-4, [0.3, 0.1, 0.2, -0.1], []
    for dist in (None, {"kind": "constant", "value": 1.0}):
        e = gym.make(CARTPOLE, dt=dt, substeps=1, disturbance=dist)
        e.reset(options={"state": x0})
        e.step(np.array([0.1], dtype=np.float32))
        s_after.append(ctrl.surface(0.0, e.unwrapped.state))
    assert (s_after[1] - s_after[0]) / dt == pytest.approx(gamma, rel=1e-3)


def test_cartpole_smc_with_the_papers_k1_does_not_bring_the_cart_home():
    """SMC with the paper's k1 = 0.2 keeps the pole up but leaves the cart far from home (|x| > 1 after 30 s).

    Two measured reasons, both against the paper's claim:
    * d = 0.2 sin t enters ṡ with gain γ_d = ctrl._core.disturbance_gain = 12.05,
      so |γ_d·d| reaches 2.41 ≫ k1 = 0.2: Theorem 2's k1 > γ fails and there is no
      reaching guarantee at all;
    * s(0) = −30.5 at the paper's x(0), so even with d = 0 the reaching time
      |s(0)|/k1 ≈ 152 s exceeds the 30-s horizon (measured with d = 0: x(30) = −7.3).
    Measured with d = 0.2 sin t: s stays in [−30.5, −19.8], x(30) = −6.17, min |x|
    over the last 10 s is 6.17, and the run is not terminated.
    """
    env = cartpole_scenario()
    ctrl = SMC.from_env(env)
    assert ctrl.params["k1"] == 0.2
    gamma_bound = ctrl._core.disturbance_gain * 0.2
    assert gamma_bound > 10 * ctrl.params["k1"]
    tr = rollout(env, ctrl, state=PAPER_CARTPOLE_STATE)
    assert tr.steps == 30_000 and not tr.terminated
    assert abs(tr.x[-1, 2]) < 0.1  # the pole is balanced ...
    assert np.abs(tr.x[-10_000:, 0]).min() > 1.0  # ... but the cart never comes back
    assert tr.s[0] < -25 and tr.s.max() < -10  # s never gets near the surface
    # Without the disturbance the slow reaching phase alone keeps the cart away.
    env0 = cartpole_scenario(disturbance=None)
    tr0 = rollout(env0, SMC.from_env(env0), state=PAPER_CARTPOLE_STATE)
    assert not tr0.terminated and abs(tr0.x[-1, 0]) > 1.0


def test_cartpole_smc_with_linear_equivalent_control_falls():
    """SMC whose u_eq uses the linearization (eq. 43) from θ0 = −60° lets the pole fall: the episode terminates
    (|θ| > π/2).

    Measured: terminates after 366 steps (0.37 s) with θ = −1.574; the nonlinear
    equivalent control (the default) survives the same start.
    """
    env = cartpole_scenario()
    tr = rollout(env, SMC.from_env(env, equivalent="linear"), state=PAPER_CARTPOLE_STATE)
    assert tr.terminated and tr.steps < 30_000
    assert abs(tr.x[-1, 2]) > math.pi / 2
    tr_nl = rollout(env, SMC.from_env(env), state=PAPER_CARTPOLE_STATE)
    assert not tr_nl.terminated


# --------------------------------------------------------------------------
# OASMC adaptation
# --------------------------------------------------------------------------
@pytest.mark.parametrize("psi", [None, 50.0])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_corrected_oasmc_adaptation_is_bounded_and_monotone(env_id, psi):
    """Corrected mode: k1 ∈ [k1_min, k1_max], φ ∈ [φ_min, φ_max] at every step; k1 never falls, φ never grows
    (s·sat(s/φ) ≥ 0)."""
    env = pendulum_scenario() if env_id == PENDULUM else cartpole_scenario()
    kw = {} if psi is None else {"psi1": psi, "psi2": psi}
    ctrl = OASMC.from_env(env, **kw)
    p = ctrl.params
    assert p["mode"] == "corrected" and p["switching"] == "sat"
    tr = rollout(env, ctrl, state=paper_state(env_id))
    assert not tr.terminated
    k1, phi = tr.k1, tr.phi
    assert np.all((k1 >= p["k1_min"]) & (k1 <= p["k1_max"])), (k1.min(), k1.max())
    assert np.all((phi >= p["phi_min"]) & (phi <= p["phi_max"])), (phi.min(), phi.max())
    assert np.all(np.diff(k1) >= 0) and np.all(np.diff(phi) <= 0)
    # It does adapt (measured pendulum default: k1 2 -> 2.46, φ 0.5 -> 0.02).
    assert k1[-1] > k1[0] and phi[-1] < phi[0]
    final = ctrl.adaptive_state
    assert p["k1_min"] <= final["k1"][0] <= p["k1_max"]
    assert p["phi_min"] <= final["phi"][0] <= p["phi_max"]


def test_paper_mode_drives_k1_negative():
    """As printed, eq. (41) k̇1 = ψ2 sat(s/φ) lowers k1 whenever s < 0: with ψ1 = ψ2 = 50 k1 goes below 0
    (docs/errata.md, erratum 4).

    Measured on the paper's pendulum run: k1 reaches −51.6.
    """
    env = pendulum_scenario()
    ctrl = OASMC.from_env(env, mode="paper", psi1=50.0, psi2=50.0)
    tr = rollout(env, ctrl, state=PAPER_PENDULUM_STATE)
    assert tr.k1.min() < 0, tr.k1.min()
    assert np.any(np.diff(tr.k1) < 0)


def test_paper_mode_collapses_phi_without_dividing_by_zero():
    """As printed, eq. (38) has no floor on φ: with ψ2 = 0, ψ1 = 5, φ reaches exactly 0 and the state stays finite
    (docs/errata.md, erratum 5).

    Measured: φ hits 0 at step 518 (0.52 s) and stays there.
    """
    env = pendulum_scenario()
    ctrl = OASMC.from_env(env, mode="paper", psi1=5.0, psi2=0.0)
    tr = rollout(env, ctrl, state=PAPER_PENDULUM_STATE)
    assert ctrl.diagnostics["phi_collapsed"] is True
    assert ctrl.adaptive_state["phi"][0] == 0.0
    i = int(np.argmax(tr.phi == 0.0))
    assert tr.phi[i] == 0.0 and np.all(tr.phi[i:] == 0.0)
    assert np.all(tr.k1 == 2.0)  # ψ2 = 0: k1 fixed
    assert np.all(np.isfinite(tr.x)) and not tr.diverged and not tr.terminated
    assert np.all(np.isfinite(tr.u_cmd))
    # Corrected mode with the same rates never collapses.
    ctrl_c = OASMC.from_env(env, psi1=5.0, psi2=0.0)
    rollout(env, ctrl_c, state=PAPER_PENDULUM_STATE)
    assert ctrl_c.diagnostics["phi_collapsed"] is False


# --------------------------------------------------------------------------
# Diagnostics
# --------------------------------------------------------------------------
@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_diagnostics_decompose_the_command(env_id, cls):
    """u_cmd = u_lqr + u_eq + u_sw (1e-12 rel.); LQR has u_eq = u_sw = 0, SMC u_lqr = 0; action = clip(u_cmd/limit) as
    float32."""
    env = gym.make(env_id, dt=1e-3, substeps=1)
    tr = rollout(env, cls.from_env(env), steps=3000, state=paper_state(env_id))
    total = tr.u_lqr + tr.u_eq + tr.u_sw
    scale = np.abs(tr.u_lqr) + np.abs(tr.u_eq) + np.abs(tr.u_sw) + 1e-300
    assert np.all(np.abs(tr.u_cmd - total) <= 1e-12 * scale)
    if cls is LQR:
        assert np.all(tr.u_eq == 0) and np.all(tr.u_sw == 0) and np.any(tr.u_lqr != 0)
    elif cls is SMC:
        assert np.all(tr.u_lqr == 0) and np.any(tr.u_sw != 0)
    else:
        assert np.any(tr.u_lqr != 0) and np.any(tr.u_sw != 0)
    limit = env.unwrapped.max_input
    assert np.array_equal(tr.action, np.clip(tr.u_cmd / limit, -1, 1).astype(np.float32))
    assert np.array_equal(tr.u, tr.action.astype(np.float64) * limit)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_pendulum_law_matches_the_papers_equations(cls):
    """On the pendulum (m = l = 1): s = θ̇ + λθ, u_eq = 10 sin θ + 2θ̇ − λθ̇ (eq. 33), u_sw = −k1 sgn s, u_lqr = −K x,
    on the f32 observations."""
    env = gym.make(PENDULUM, dt=1e-3, substeps=1)
    ctrl = cls.from_env(env)
    tr = rollout(env, ctrl, steps=2000, state=PAPER_PENDULUM_STATE)
    x = tr.x[:-1].astype(np.float32).astype(np.float64)  # what the controller observes
    th, om = x[:, 0], x[:, 1]
    lam = ctrl.params["lam"][0]
    np.testing.assert_allclose(tr.s, om + lam * th, rtol=1e-12, atol=1e-12)
    if cls is not LQR:
        np.testing.assert_allclose(tr.u_eq, 10 * np.sin(th) + 2 * om - lam * om, rtol=1e-12, atol=1e-12)
    if cls in (SMC, OSMC):
        np.testing.assert_array_equal(tr.u_sw, -ctrl.params["k1"] * np.sign(tr.s))
    if cls is OASMC:
        np.testing.assert_allclose(tr.u_sw, -tr.k1 * np.clip(tr.s / tr.phi, -1, 1), rtol=1e-12, atol=1e-12)
    if cls is not SMC:
        np.testing.assert_allclose(tr.u_lqr, -(x @ ctrl.gain), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------
# Batched predict
# --------------------------------------------------------------------------
@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_batch_predict_equals_separate_controllers(env_id, cls):
    """A batch of 3 observation sequences gives the same actions (and OASMC the same per-row k1, φ) as 3 separate
    controllers."""
    n = 3
    envs = [gym.make(env_id) for _ in range(n)]
    obs = np.stack([e.reset(seed=10 + i)[0] for i, e in enumerate(envs)])
    batch = cls.from_env(envs[0])
    singles = [cls.from_env(envs[0]) for _ in range(n)]
    for _ in range(100):
        actions, _ = batch.predict(obs)
        assert actions.shape == (n, 1) and actions.dtype == np.float32
        for i in range(n):
            a_i, _ = singles[i].predict(obs[i])
            assert np.array_equal(actions[i], a_i)
        obs = np.stack([e.step(actions[i])[0] for i, e in enumerate(envs)])
    state = batch.adaptive_state
    for i in range(n):
        assert state["k1"][i] == singles[i].adaptive_state["k1"][0]
        assert state["phi"][i] == singles[i].adaptive_state["phi"][0]
        assert batch.diagnostics_of(i) == singles[i].diagnostics
    if cls is OASMC:
        # the rows really adapted differently (k1 may hit k1_max in several rows)
        assert len(set(zip(state["k1"], state["phi"], strict=True))) == n, state


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_float32_and_float64_batches_agree_and_diagnostics_are_the_single_rows(env_id, cls):
    """A float32 batch (what the envs return, read without a float64 copy) gives the bits of the same batch as
    float64 and of one controller per row, with the same diagnostics, adaptive state and stored bytes; rows far out
    (saturation, angles beyond the polynomial's range) and a reset row included."""
    env = gym.make(env_id)
    space = env.observation_space
    rng = np.random.default_rng(7)
    n = 70  # more than one block of rows
    b32, b64 = cls.from_env(env), cls.from_env(env)
    singles = [cls.from_env(env) for _ in range(n)]
    for k in range(12):
        obs = rng.uniform(-1, 1, size=(n, space.shape[0])) * np.where(rng.random((n, 1)) < 0.2, 1e3, 0.3)
        obs[0, -2] = 3e5  # an angle (cart-pole) / rate beyond the polynomial's range
        obs = obs.astype(np.float32)
        start = np.zeros(n, dtype=bool)
        start[5] = k == 6
        a32, _ = b32.predict(obs, episode_start=start)
        a64, _ = b64.predict(obs.astype(np.float64), episode_start=start)
        assert a32.dtype == np.float32 and np.array_equal(a32.view(np.uint32), a64.view(np.uint32))
        for i in range(n):
            if start[i]:
                singles[i].reset()
            a_i, _ = singles[i].predict(obs[i])
            assert a_i.view(np.uint32)[0] == a32.view(np.uint32)[i, 0], (k, i)
    for i in range(n):
        assert b32.diagnostics_of(i) == b64.diagnostics_of(i) == singles[i].diagnostics
    for key in ("k1", "phi"):
        assert np.array_equal(b32.adaptive_state[key], b64.adaptive_state[key])
    assert pickle.dumps(b32) == pickle.dumps(b64)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_episode_start_resets_only_flagged_rows(env_id):
    """episode_start = [F, T, F] resets row 1's adaptive state (k1(0), φ(0), clock 0) and leaves rows 0 and 2 alone."""
    n = 3
    envs = [gym.make(env_id) for _ in range(n)]
    obs = np.stack([e.reset(seed=20 + i)[0] for i, e in enumerate(envs)])
    batch = OASMC.from_env(envs[0])
    singles = [OASMC.from_env(envs[0]) for _ in range(n)]
    for k in range(60):
        start = np.array([False, k == 40, False])
        actions, _ = batch.predict(obs, episode_start=start)
        if k == 40:
            singles[1].reset()
        for i in range(n):
            assert np.array_equal(actions[i], singles[i].predict(obs[i])[0]), (k, i)
        if k == 40:
            st = batch.adaptive_state
            assert batch.diagnostics_of(1)["k1"] == batch.params["k1"]
            assert batch.diagnostics_of(1)["t"] == 0.0
            assert batch.diagnostics_of(0)["t"] == pytest.approx(40 * envs[0].unwrapped.dt)
            assert st["k1"][0] != batch.params["k1"] and st["k1"][2] != batch.params["k1"]  # rows 0, 2 adapted
        obs = np.stack([e.step(actions[i])[0] for i, e in enumerate(envs)])
    st = batch.adaptive_state
    for i in range(n):
        assert st["k1"][i] == singles[i].adaptive_state["k1"][0]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_predict_shapes_dtype_and_range(env_id, cls):
    """predict(obs) returns shape (1,) float32 in [−1, 1] (also for far-off states that saturate); a batch gives (n,
    1)."""
    env = gym.make(env_id)
    ctrl = cls.from_env(env)
    space = env.observation_space
    rng = np.random.default_rng(3)
    for scale in (0.01, 1.0):
        for _ in range(20):
            obs = (rng.uniform(space.low, space.high) * scale).astype(np.float32)
            a, state = ctrl.predict(obs)
            assert state is None
            assert a.shape == (1,) and a.dtype == np.float32
            assert -1.0 <= a[0] <= 1.0
            assert env.action_space.contains(a)
    far = space.high * 0.9
    assert abs(LQR.from_env(env).predict(far)[0][0]) == 1.0  # |K x| far beyond the limit: clipped
    batch = rng.uniform(space.low, space.high, size=(5, space.shape[0])).astype(np.float32)
    a, _ = ctrl.predict(batch)
    assert a.shape == (5, 1) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)


# --------------------------------------------------------------------------
# Stable-Baselines3
# --------------------------------------------------------------------------
class ZeroPolicy:
    """The do-nothing policy (action 0), as an SB3-style predict."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 1), dtype=np.float32), state


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_evaluate_policy_runs_every_controller(env_id, cls):
    """stable_baselines3's evaluate_policy(ctrl, env, n_eval_episodes=2) scores every controller on both envs (200-step
    limit)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make(env_id, max_episode_steps=200)
    rewards, lengths = evaluate_policy(cls.from_env(env), env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(np.isfinite(rewards)) and all(r <= 0 for r in rewards)
    assert all(1 <= n <= 200 for n in lengths)
    mean, std = evaluate_policy(cls.from_env(env), env, n_eval_episodes=2)
    assert np.isfinite(mean) and np.isfinite(std)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lqr_beats_zero_action_on_the_pendulum(seed):
    """On the same seeded episodes (10 x 200 steps) LQR's mean reward beats the zero-action policy's.

    Measured (seeds 0, 1, 2): LQR −13.2, −29.3, −20.8 vs zero −14.8, −31.5, −22.8.
    The margin is small because the pendulum is damped and stable at 0.
    """
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    means = {}
    for name in ("lqr", "zero"):
        venv = DummyVecEnv([lambda: gym.make(PENDULUM, max_episode_steps=200)])
        venv.seed(seed)
        policy = LQR.from_env(venv.envs[0]) if name == "lqr" else ZeroPolicy()
        means[name], _ = evaluate_policy(policy, venv, n_eval_episodes=10)
        venv.close()
    assert means["lqr"] > means["zero"], means


# --------------------------------------------------------------------------
# Bad parameters
# --------------------------------------------------------------------------
WHITE = {"kind": "white_noise", "std": 1.0}
BAD_PARAMS = [
    (SMC, PENDULUM, {"lam": 0}, "lam"),
    (SMC, PENDULUM, {"lam": -1}, "lam"),
    (SMC, PENDULUM, {"lam": [1, 2]}, "lam"),
    (SMC, CARTPOLE, {"lam": (1, 1, 0.5)}, "lam"),
    (OASMC, PENDULUM, {"psi1": -1}, "psi1"),
    (OASMC, PENDULUM, {"psi2": -1}, "psi2"),
    (SMC, PENDULUM, {"phi": 0}, "phi"),
    (SMC, PENDULUM, {"phi": -0.1}, "phi"),
    (SMC, PENDULUM, {"k1": float("nan")}, "k1"),
    (SMC, PENDULUM, {"k1": -1}, "k1"),
    (LQR, PENDULUM, {"gain": [1.0]}, "gain"),
    (LQR, CARTPOLE, {"gain": [1.0, 2.0, 3.0]}, "gain"),
    (LQR, PENDULUM, {"Q": np.eye(3)}, "Q"),
    (LQR, PENDULUM, {"R": 0}, "R"),
    (OASMC, PENDULUM, {"switching": "sign"}, "switching"),
    (OASMC, PENDULUM, {"mode": "foo"}, "mode"),
    (SMC, PENDULUM, {"switching": "sgn"}, "switching"),
    (SMC, CARTPOLE, {"equivalent": "lin"}, "equivalent"),
    ("white", PENDULUM, {"known_disturbance": True}, "known_disturbance"),
]


def _twin_check(ctrl: Controller, twin: Controller, obs) -> None:
    """ctrl and twin (same history) give the same next action."""
    assert np.array_equal(ctrl.predict(obs)[0], twin.predict(obs)[0])


@pytest.mark.parametrize(
    "cls,env_id,kw,name",
    BAD_PARAMS,
    ids=[f"{c if isinstance(c, str) else c.__name__}-{k}" for c, _, k, _ in BAD_PARAMS],
)
def test_bad_parameter_raises_value_error_naming_it(cls, env_id, kw, name):
    """A bad controller parameter raises ValueError whose message names it; the env and an existing controller stay
    usable."""
    env_kw = {"disturbance": WHITE} if cls == "white" else {}
    cls = SMC if cls == "white" else cls
    env = gym.make(env_id, **env_kw)
    obs, _ = env.reset(seed=0)
    ctrl, twin = OASMC.from_env(env), OASMC.from_env(env)
    _twin_check(ctrl, twin, obs)
    with pytest.raises(ValueError) as info:
        cls.from_env(env, **kw)
    assert name in str(info.value), str(info.value)
    _twin_check(ctrl, twin, obs)
    obs, *_ = env.step(ctrl.predict(obs)[0])
    assert np.all(np.isfinite(obs))
    cls.from_env(env)  # a good controller can still be built from the env


def test_unknown_keyword_raises_type_error():
    """An unknown keyword argument is a TypeError (like a Python function's), for every class."""
    env = gym.make(PENDULUM)
    for cls in CLASSES:
        with pytest.raises(TypeError, match="lamda"):
            cls.from_env(env, lamda=2.0)
        with pytest.raises(TypeError):
            cls(env, foo=1)


def test_from_env_on_a_foreign_env_raises_type_error():
    """from_env on a non-oasmc env (Gymnasium's CartPole-v1) is a TypeError."""
    env = gym.make("CartPole-v1")
    for cls in CLASSES:
        with pytest.raises(TypeError):
            cls.from_env(env)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_observations_and_states_raise_value_error(env_id):
    """predict with a wrong obs shape or NaN/inf, and control(t, x) with the wrong length, raise ValueError and leave
    the state untouched."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=5)
    ctrl, twin = OASMC.from_env(env), OASMC.from_env(env)
    for _ in range(10):
        a = ctrl.predict(obs)[0]
        twin.predict(obs)
        obs, *_ = env.step(a)
    dim = obs.shape[0]
    bad_obs = [
        np.zeros(dim + 1),
        np.zeros(dim - 1),
        np.zeros((1, dim + 1)),
        np.zeros((1, 1, dim)),
        np.full(dim, np.nan),
        np.r_[np.zeros(dim - 1), np.inf],
    ]
    for bad in bad_obs:
        with pytest.raises(ValueError):
            ctrl.predict(bad)
        _twin_check(ctrl, twin, obs)
    for bad_x in ([0.0] * (dim - 1), [0.0] * (dim + 1)):
        with pytest.raises(ValueError):
            ctrl.control(0.0, bad_x)
    _twin_check(ctrl, twin, obs)
    assert np.isfinite(ctrl.control(0.0, np.zeros(dim)))


# --------------------------------------------------------------------------
# Pickle / deepcopy
# --------------------------------------------------------------------------
@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_pickle_and_deepcopy_mid_episode_continue_identically(env_id, variant):
    """A controller pickled or deep-copied after 50 steps continues with the same actions, diagnostics and adaptive
    state."""
    cls, kw = VARIANTS[variant]
    env = gym.make(env_id)
    obs, _ = env.reset(seed=8)
    ctrl = cls.from_env(env, **kw)
    for _ in range(50):
        obs, *_ = env.step(ctrl.predict(obs)[0])
    clones = [pickle.loads(pickle.dumps(ctrl)), copy.deepcopy(ctrl)]
    for c in clones:
        assert type(c) is cls and c.params == ctrl.params
        assert np.array_equal(c.gain, ctrl.gain)
        assert np.array_equal(c.adaptive_state["k1"], ctrl.adaptive_state["k1"])
        assert c.diagnostics == ctrl.diagnostics
    for _ in range(50):
        a = ctrl.predict(obs)[0]
        for c in clones:
            assert np.array_equal(c.predict(obs)[0], a)
            assert c.diagnostics == ctrl.diagnostics
        obs, *_ = env.step(a)
    # The copies are independent: advancing one leaves the original alone.
    before = ctrl.diagnostics
    clones[1].predict(obs)
    assert ctrl.diagnostics == before
    # A pickled controller still runs rollouts identical to the original's.
    tr_a = rollout(env, ctrl, steps=100, state=paper_state(env_id))
    tr_b = rollout(env, clones[0], steps=100, state=paper_state(env_id))
    assert np.array_equal(tr_a.x, tr_b.x) and np.array_equal(tr_a.k1, tr_b.k1)


def test_controllers_module_exports():
    """The package exposes the controllers and rollout named in the docs."""
    assert oasmc_gym.rollout is rollout
    for cls in CLASSES:
        assert issubclass(cls, Controller)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert repr(LQR.from_env(gym.make(PENDULUM))).startswith("LQR(")


def test_rollout_refuses_an_env_with_another_control_period():
    """A controller integrates its adaptation over its own dt and scales by its own limit:
    rolling it out on an env with another dt or actuator limit is a ValueError, not a silent error."""
    ctrl = OASMC.from_env(gym.make("OasmcPendulum-v0", dt=0.01))
    for other in (gym.make("OasmcPendulum-v0", dt=0.001), gym.make("OasmcPendulum-v0", max_torque=5.0)):
        with pytest.raises(ValueError, match="dt"):
            rollout(other, ctrl, steps=10)
    # A mismatched plant (robustness studies) with the same dt and limit is allowed.
    tr = rollout(gym.make("OasmcPendulum-v0", m=1.3, dt=0.01), ctrl, steps=10)
    assert tr.steps == 10


def test_rollout_refuses_a_law_that_is_not_finite_at_its_step():
    """A law that overflows mid-episode (K = [−1e308, 0]: u = 1e308·θ is +inf once θ > 1.8) is a ValueError
    naming the step, the observation and u, at the step where a Python predict/step loop raises, never action 0;
    the env is left where that loop leaves it (not stepped with the bad command, as env.step refuses NaN)."""
    env = gym.make(PENDULUM)
    ctrl = LQR.from_env(env, gain=[-1e308, 0.0])
    pattern = r"the observation at rollout step (\d+) = \[.*\] at t = .* non-finite control law \(u = inf\)"
    with pytest.raises(ValueError, match=pattern) as info:
        rollout(env, ctrl, steps=500, state=[0.1, 0.0])
    k = int(re.search(pattern, str(info.value)).group(1))
    env2 = gym.make(PENDULUM)
    obs, _ = env2.reset(options={"state": [0.1, 0.0]})
    ctrl2 = LQR.from_env(env2, gain=[-1e308, 0.0])
    ctrl2.reset(1)
    step = 0
    while True:
        try:
            action, _ = ctrl2.predict(obs)
        except ValueError as exc:
            assert "non-finite control law (u = inf)" in str(exc), str(exc)
            break
        obs, _, terminated, _, _ = env2.step(action)
        assert not terminated and step < 500
        step += 1
    assert step == k > 0
    assert np.array_equal(env.unwrapped.state, env2.unwrapped.state)
    with pytest.raises(ValueError, match="action"):
        env2.step(np.array([np.nan], dtype=np.float32))


def test_episode_start_must_match_the_batch():
    """episode_start with a length other than the batch's raises instead of being ignored."""
    ctrl = OASMC.from_env(gym.make("OasmcPendulum-v0"))
    obs = np.zeros((3, 2), dtype=np.float32)
    ctrl.predict(obs)
    with pytest.raises(ValueError, match="episode_start"):
        ctrl.predict(obs, episode_start=np.ones(2, dtype=bool))
    actions, _ = ctrl.predict(obs, episode_start=np.ones(3, dtype=bool))
    assert actions.shape == (3, 1)


def test_failed_lqr_design_names_the_cause():
    """An LQR design that cannot be solved says so and names Q; the message has no empty value slot."""
    env = gym.make("OasmcCartPole-v0")
    with pytest.raises(ValueError, match="LQR design") as err:
        LQR(env, Q=-np.eye(4))
    assert "=  is" not in str(err.value) and "Q" in str(err.value)
