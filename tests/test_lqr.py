"""The Riccati solvers and the LQR designs of ``oasmc_gym.control``.

Reference values come from SciPy (``solve_continuous_are`` / ``solve_discrete_are``,
``expm``) and from the paper's printed gains (section 3.1: k = [0.1489 0.7014];
section 3.2: k = [−28.6767 −5.2444 −1.0000 −2.1569] in the order [θ, θ̇, x, ẋ],
docs/errata.md, errata 2 and 8), never from the package's own output.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.signal import cont2discrete

import oasmc_gym
from oasmc_gym.control import LQR, dlqr_gain, lqr_gain, solve_care, solve_dare

PENDULUM = "OasmcPendulum-v0"
CARTPOLE = "OasmcCartPole-v0"
ENV_IDS = (PENDULUM, CARTPOLE)
N_RANDOM = 100

#: The paper's printed gains (section 3.1; section 3.2 in the order [θ, θ̇, x, ẋ]).
PAPER_PENDULUM_GAIN = np.array([0.1489, 0.7014])
PAPER_CARTPOLE_GAIN = np.array([-28.6767, -5.2444, -1.0000, -2.1569])
#: The pendulum linearized at the downward equilibrium (docs/errata.md, erratum 2).
A_PEND = np.array([[0.0, 1.0], [-10.0, -2.0]])
B_PEND = np.array([[0.0], [1.0]])


# --------------------------------------------------------------------------
# Random systems
# --------------------------------------------------------------------------
def random_system(rng: np.random.Generator):
    """A random (A, B, Q, R): n in 1..8, m in 1..3; (A, B) controllable a.s., Q ⪰ 0, R ≻ 0."""
    n = int(rng.integers(1, 9))
    m = int(rng.integers(1, 4))
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    M = rng.standard_normal((n, n))
    Q = M @ M.T + 1e-3 * np.eye(n)
    N = rng.standard_normal((m, m))
    R = N @ N.T + np.eye(m)
    # Random pairs are controllable almost surely; make sure of it.
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    assert np.linalg.matrix_rank(ctrb) == n
    return A, B, Q, R


def systems(seed: int):
    rng = np.random.default_rng(seed)
    return [random_system(rng) for _ in range(N_RANDOM)]


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def care_residual(A, B, Q, R, P) -> float:
    """‖A'P + PA − PBR⁻¹B'P + Q‖ relative to the sizes of its terms."""
    G = P @ B @ np.linalg.solve(R, B.T @ P)
    res = A.T @ P + P @ A - G + Q
    scale = 2 * np.linalg.norm(A.T @ P) + np.linalg.norm(G) + np.linalg.norm(Q)
    return float(np.linalg.norm(res) / scale)


def dare_residual(A, B, Q, R, P) -> float:
    """‖A'PA − P − A'PB(R + B'PB)⁻¹B'PA + Q‖ relative to the sizes of its terms."""
    G = A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    res = A.T @ P @ A - P - G + Q
    scale = np.linalg.norm(A.T @ P @ A) + np.linalg.norm(P) + np.linalg.norm(G) + np.linalg.norm(Q)
    return float(np.linalg.norm(res) / scale)


# --------------------------------------------------------------------------
# Solvers vs SciPy
# --------------------------------------------------------------------------
@pytest.mark.slow
def test_solve_care_matches_scipy_on_random_systems():
    """solve_care on 100 seeded random stabilizable systems: residual < 1e-8, P within 1e-6 of SciPy, P = P' ⪰ 0, A −
    BK Hurwitz."""
    failures = []
    worst = [0.0, 0.0]
    for i, (A, B, Q, R) in enumerate(systems(1)):
        P = solve_care(A, B, Q, R)
        ref = sla.solve_continuous_are(A, B, Q, R)
        assert P.shape == A.shape and P.dtype == np.float64
        res, err = care_residual(A, B, Q, R, P), rel(P, ref)
        worst = [max(worst[0], res), max(worst[1], err)]
        K = np.linalg.solve(R, B.T @ P)
        if not (
            res < 1e-8
            and err < 1e-6
            and np.allclose(P, P.T, rtol=0, atol=1e-10 * np.linalg.norm(P))
            and np.linalg.eigvalsh((P + P.T) / 2).min() > -1e-9 * np.linalg.norm(P)
            and np.linalg.eigvals(A - B @ K).real.max() < 0
        ):
            failures.append((i, A.shape[0], B.shape[1], res, err))
    assert not failures, f"{len(failures)} bad CARE solutions (i, n, m, residual, error): {failures[:5]}"
    # Measured (n up to 8): residual ~2e-14, error vs SciPy ~5e-11 at worst.
    assert worst[0] < 1e-8 and worst[1] < 1e-6


@pytest.mark.slow
def test_solve_dare_matches_scipy_on_random_systems():
    """solve_dare on 100 seeded random stabilizable systems: residual < 1e-8, P within 1e-6 of SciPy, A − BK Schur."""
    failures = []
    for i, (A, B, Q, R) in enumerate(systems(2)):
        P = solve_dare(A, B, Q, R)
        ref = sla.solve_discrete_are(A, B, Q, R)
        res, err = dare_residual(A, B, Q, R, P), rel(P, ref)
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        if not (
            res < 1e-8
            and err < 1e-6
            and np.allclose(P, P.T, rtol=0, atol=1e-10 * np.linalg.norm(P))
            and np.abs(np.linalg.eigvals(A - B @ K)).max() < 1
        ):
            failures.append((i, A.shape[0], B.shape[1], res, err))
    assert not failures, f"{len(failures)} bad DARE solutions (i, n, m, residual, error): {failures[:5]}"


def test_lqr_gain_matches_scipy_on_random_systems():
    """lqr_gain = R⁻¹B'P with SciPy's P (relative error < 1e-6), shape (m, n), on 100 random systems."""
    for i, (A, B, Q, R) in enumerate(systems(3)):
        K = lqr_gain(A, B, Q, R)
        ref = np.linalg.solve(R, B.T @ sla.solve_continuous_are(A, B, Q, R))
        assert K.shape == (B.shape[1], A.shape[0])
        assert rel(K, ref) < 1e-6, (i, rel(K, ref))


def test_dlqr_gain_matches_scipy_on_random_systems():
    """dlqr_gain = (R + B'PB)⁻¹B'PA with SciPy's P (relative error < 1e-6), shape (m, n), on 100 random systems."""
    for i, (A, B, Q, R) in enumerate(systems(4)):
        K = dlqr_gain(A, B, Q, R)
        P = sla.solve_discrete_are(A, B, Q, R)
        ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        assert K.shape == (B.shape[1], A.shape[0])
        assert rel(K, ref) < 1e-6, (i, rel(K, ref))


def test_solvers_accept_lists_and_scalars():
    """Plain lists and scalar R / 1x1 matrices are accepted (numpy in, numpy out) and agree with SciPy."""
    K = lqr_gain(A_PEND.tolist(), B_PEND.tolist(), (3 * np.eye(2)).tolist(), 1.0)
    assert isinstance(K, np.ndarray) and K.shape == (1, 2)
    P = sla.solve_continuous_are(A_PEND, B_PEND, 3 * np.eye(2), np.eye(1))
    np.testing.assert_allclose(K, B_PEND.T @ P, rtol=1e-10)
    # A scalar system: a = 1, b = 1, q = 1, r = 1 -> p = 1 + sqrt(2).
    np.testing.assert_allclose(solve_care(1.0, 1.0, 1.0, 1.0), [[1 + np.sqrt(2)]], rtol=1e-12)


# --------------------------------------------------------------------------
# The paper's gains
# --------------------------------------------------------------------------
def test_paper_pendulum_gain():
    """lqr_gain of A = [[0,1],[-10,-2]], B = [0,1]', Q = 3I, R = 1 is the paper's k = [0.1489 0.7014] (docs/errata.md,
    erratum 2)."""
    K = lqr_gain(A_PEND, B_PEND, 3 * np.eye(2), np.eye(1))
    assert K.shape == (1, 2)
    np.testing.assert_allclose(K[0], PAPER_PENDULUM_GAIN, rtol=0, atol=5e-5)


def test_pendulum_linearization_is_the_papers():
    """The pendulum env's linearization at the origin is docs/errata.md, erratum 2's A, B (so the gain test above is
    about the env)."""
    A, B = gym.make(PENDULUM).unwrapped.linearize()
    np.testing.assert_allclose(A, A_PEND, atol=1e-12)
    np.testing.assert_allclose(B, B_PEND, atol=1e-12)


def test_paper_cartpole_gain_in_paper_order():
    """lqr_gain of the cart-pole's linearization (Q = I4, R = 1), permuted to [θ, θ̇, x, ẋ], is the paper's printed k
    (4 decimals)."""
    A, B = gym.make(CARTPOLE).unwrapped.linearize()
    assert A.shape == (4, 4) and B.shape == (4, 1)
    K = lqr_gain(A, B, np.eye(4), np.eye(1))[0]
    np.testing.assert_allclose(oasmc_gym.gym_to_paper_order(K), PAPER_CARTPOLE_GAIN, rtol=0, atol=5e-5)
    # The same through an explicit permutation T of the states (x_paper = T x_gym),
    # solved by SciPy in the paper's order: the conversion is not a tautology.
    T = np.zeros((4, 4))
    for paper_i, gym_i in enumerate((2, 3, 0, 1)):
        T[paper_i, gym_i] = 1.0
    Ap, Bp = T @ A @ T.T, T @ B
    Kp = (Bp.T @ sla.solve_continuous_are(Ap, Bp, np.eye(4), np.eye(1)))[0]
    np.testing.assert_allclose(Kp, PAPER_CARTPOLE_GAIN, rtol=0, atol=5e-5)
    np.testing.assert_allclose(oasmc_gym.gym_to_paper_order(K), Kp, rtol=1e-8)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_lqr_from_env_gain_is_the_papers(env_id):
    """LQR.from_env(env).gain (shape (N,)) reproduces the paper's printed gain in the env's order."""
    env = gym.make(env_id)
    gain = LQR.from_env(env).gain
    if env_id == PENDULUM:
        np.testing.assert_allclose(gain, PAPER_PENDULUM_GAIN, rtol=0, atol=5e-5)
    else:
        assert gain.shape == (4,)
        np.testing.assert_allclose(gain, oasmc_gym.paper_to_gym_order(PAPER_CARTPOLE_GAIN), rtol=0, atol=5e-5)
    A, B = env.unwrapped.linearize()
    ref = np.linalg.solve(env.unwrapped.R, B.T @ sla.solve_continuous_are(A, B, env.unwrapped.Q, env.unwrapped.R))
    np.testing.assert_allclose(gain, ref[0], rtol=1e-8)


# --------------------------------------------------------------------------
# Closed loop and the sampled design
# --------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_closed_loop_eigenvalues(env_id):
    """closed_loop_eigenvalues() lie in the open left half-plane and equal eig(A − BK) computed from linearize() and
    .gain."""
    env = gym.make(env_id)
    ctrl = LQR.from_env(env)
    eig = np.sort_complex(ctrl.closed_loop_eigenvalues())
    A, B = env.unwrapped.linearize()
    ref = np.sort_complex(np.linalg.eigvals(A - B @ ctrl.gain[None, :]))
    assert eig.shape == (A.shape[0],)
    assert np.all(eig.real < 0), eig
    np.testing.assert_allclose(eig, ref, rtol=1e-10, atol=1e-12)


def zoh(A, B, dt):
    """Zero-order-hold discretization from the exponential of the augmented matrix."""
    n, m = B.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = A * dt, B * dt
    E = sla.expm(big)
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_discrete_lqr_is_dlqr_of_the_zoh_system(env_id):
    """LQR(env, discrete=True) equals SciPy's DARE gain on the ZOH discretization at env dt = 1e-3 (to 1e-8)."""
    env = gym.make(env_id, dt=1e-3)
    A, B = env.unwrapped.linearize()
    Ad, Bd = zoh(A, B, 1e-3)
    Ad2, Bd2, *_ = cont2discrete((A, B, np.eye(len(A)), np.zeros_like(B)), 1e-3, method="zoh")
    np.testing.assert_allclose(Ad, Ad2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, Bd2, rtol=1e-12, atol=1e-14)
    Q, R = env.unwrapped.Q, env.unwrapped.R
    P = sla.solve_discrete_are(Ad, Bd, Q, R)
    ref = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)[0]
    gain = LQR(env, discrete=True).gain
    assert rel(gain, ref) < 1e-8, (gain, ref)
    # The Python solver gives the same gain.
    assert rel(dlqr_gain(Ad, Bd, Q, R)[0], ref) < 1e-8


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_discrete_lqr_approaches_continuous_as_dt_shrinks(env_id):
    """The sampled design differs from the CARE gain by O(dt): < 1% at dt = 1e-3 (measured 0.5%, 0.4%), ~10x less at
    1e-4."""
    diffs = []
    for dt in (1e-3, 1e-4):
        env = gym.make(env_id, dt=dt)
        cont = LQR(env).gain
        diffs.append(rel(LQR(env, discrete=True).gain, cont))
    assert diffs[0] < 1e-2, diffs
    assert 5 < diffs[0] / diffs[1] < 20, diffs


# --------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------
I2 = np.eye(2)
A2 = np.array([[0.0, 1.0], [2.0, -1.0]])
B2 = np.array([[0.0], [1.0]])
BAD_VALUES = {
    "unstabilizable": (np.diag([1.0, 2.0]), np.array([[1.0], [0.0]]), I2, 1.0),
    "R=0": (A2, B2, I2, 0.0),
    "R=-1": (A2, B2, I2, -1.0),
    "R indefinite 2x2": (A2, np.eye(2), I2, np.diag([1.0, -1.0])),
    "Q indefinite": (A2, B2, np.diag([1.0, -1.0]), 1.0),
    "NaN in A": (np.array([[np.nan, 1.0], [0.0, 1.0]]), B2, I2, 1.0),
    "NaN in B": (A2, np.array([[0.0], [np.nan]]), I2, 1.0),
    "inf in Q": (A2, B2, np.array([[np.inf, 0.0], [0.0, 1.0]]), 1.0),
    "B wrong rows": (A2, np.ones((3, 1)), I2, 1.0),
    "A not square": (np.ones((2, 3)), B2, I2, 1.0),
    "Q wrong shape": (A2, B2, np.eye(3), 1.0),
    "R wrong shape": (A2, B2, I2, np.eye(2)),
    "A 1-D": (np.ones(2), B2, I2, 1.0),
    "A 3-D": (np.ones((2, 2, 2)), B2, I2, 1.0),
}
SOLVERS = (solve_care, solve_dare, lqr_gain, dlqr_gain)


@pytest.mark.parametrize("solver", SOLVERS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("case", list(BAD_VALUES), ids=str)
def test_bad_inputs_raise_value_error(solver, case):
    """Unstabilizable pairs, R not ≻ 0, Q indefinite, non-finite entries and wrong shapes raise ValueError; the solver
    then still works."""
    with pytest.raises(ValueError):
        solver(*BAD_VALUES[case])
    good = solver(A2, B2, I2, 1.0)
    assert np.all(np.isfinite(good))


@pytest.mark.parametrize("solver", SOLVERS, ids=lambda f: f.__name__)
def test_string_input_raises_type_error(solver):
    """A string where a matrix belongs raises TypeError (not a crash, not ValueError)."""
    with pytest.raises(TypeError):
        solver("abc", B2, I2, 1.0)
    with pytest.raises(TypeError):
        solver(A2, B2, I2, "R")


def test_error_messages_name_the_problem():
    """The ValueErrors say what is wrong: stabilizability, R, Q, the non-finite matrix, the misshapen matrix."""
    for case, words in {
        "unstabilizable": ("stabilizable",),
        "R=0": ("R",),
        "Q indefinite": ("Q",),
        "NaN in A": ("A",),
        "B wrong rows": ("B",),
        "A not square": ("A",),
    }.items():
        with pytest.raises(ValueError) as info:
            solve_care(*BAD_VALUES[case])
        for w in words:
            assert w in str(info.value), (case, str(info.value))


def test_full_solution_reports_gain_and_residual():
    """solve_care/solve_dare(full=True) return P, K, the relative residual and iterations, consistent with scipy."""
    a = np.array([[0.0, 1.0], [-10.0, -2.0]])
    b = np.array([[0.0], [1.0]])
    q, r = 3.0 * np.eye(2), np.array([[1.0]])
    sol = solve_care(a, b, q, r, full=True)
    p = sla.solve_continuous_are(a, b, q, r)
    assert np.allclose(sol.P, p, rtol=1e-10)
    assert np.allclose(sol.K, np.linalg.solve(r, b.T @ p), rtol=1e-10)
    resid = a.T @ sol.P + sol.P @ a - sol.P @ b @ np.linalg.solve(r, b.T) @ sol.P + q
    assert 0.0 <= sol.residual < 1e-12 and np.linalg.norm(resid) < 1e-10
    assert sol.iterations >= 1
    dsol = solve_dare(a * 0.01 + np.eye(2), b * 0.01, q, r, full=True)
    assert np.allclose(dsol.P, sla.solve_discrete_are(a * 0.01 + np.eye(2), b * 0.01, q, r), rtol=1e-8)
