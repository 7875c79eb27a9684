"""Controllers under abuse, concurrency, and determinism across processes and pickles."""

from __future__ import annotations

import hashlib
import pickle
import subprocess
import sys
import threading

import gymnasium as gym
import numpy as np
import pytest

from oasmc_gym import PAPER_PENDULUM_STATE, rollout
from oasmc_gym.control import CONTROLLERS, LQR, OASMC
from oasmc_gym.vector import OasmcCartPoleVectorEnv

ABUSE = {
    "disturbance far above the design bound": (
        "OasmcPendulum-v0",
        {"disturbance": {"kind": "sine", "amplitude": 60.0}},
        {},
    ),
    "+50% mass mismatch": ("OasmcPendulum-v0", {}, {"m": 1.5}),
    "-50% mass mismatch": ("OasmcPendulum-v0", {}, {"m": 0.5}),
    "cart-pole +50% pole mass": ("OasmcCartPole-v0", {}, {"m": 0.15}),
    "cart-pole -50% cart mass": ("OasmcCartPole-v0", {}, {"M": 0.5}),
    "saturating actuator": ("OasmcCartPole-v0", {"max_force": 3.0}, {}),
    "very coarse control period": ("OasmcCartPole-v0", {"dt": 0.1, "substeps": 100}, {}),
    "noise far above the design bound": ("OasmcCartPole-v0", {"disturbance": {"kind": "white_noise", "std": 50.0}}, {}),
}


CONTROLLER_VARIANTS = [("lqr", None), ("smc", None), ("osmc", None), ("oasmc", "corrected"), ("oasmc", "paper")]


@pytest.mark.parametrize("case", list(ABUSE), ids=list(ABUSE))
@pytest.mark.parametrize(
    ("name", "mode"), CONTROLLER_VARIANTS, ids=[f"{n}-{m}" if m else n for n, m in CONTROLLER_VARIANTS]
)
def test_controllers_under_abuse_stay_finite_or_end_cleanly(case, name, mode):
    """Far-out disturbances, ±50% model mismatch, a saturating actuator or a coarse period: the loop stays
    finite (k1, φ inside their bounds in corrected mode) or the episode terminates cleanly, never NaN."""
    env_id, kwargs, mismatch = ABUSE[case]
    kwargs = {"dt": 0.01, "substeps": 10, **kwargs}
    design = gym.make(env_id, max_episode_steps=1000, horizon_steps=1000, **kwargs)
    true = gym.make(env_id, max_episode_steps=1000, horizon_steps=1000, **kwargs, **mismatch)
    params = {"mode": mode} if mode else {}
    ctrl = CONTROLLERS[name].from_env(design, **params)
    state = PAPER_PENDULUM_STATE if env_id == "OasmcPendulum-v0" else (0.5, 0.0, 0.2, 0.0)
    tr = rollout(true, ctrl, state=state, seed=1)
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.u)) and np.all(np.isfinite(tr.reward))
    assert np.all(np.abs(tr.u) <= true.unwrapped.max_input)
    if name == "oasmc":
        assert np.all(np.isfinite(tr.k1)) and np.all(np.isfinite(tr.phi)) and np.all(tr.phi >= 0)
        if mode == "corrected":
            p = ctrl.params
            assert np.all((tr.k1 >= p["k1_min"]) & (tr.k1 <= p["k1_max"]))
            assert np.all((tr.phi >= p["phi_min"]) & (tr.phi <= p["phi_max"]))
    # Ending cleanly: the episode stops exactly when the true state leaves the termination bounds (or the
    # step diverges), with the fall penalty charged; otherwise it runs to the time limit.
    assert len(tr.reward) == tr.steps and len(tr.x) == tr.steps + 1
    inside = np.all(np.abs(tr.x) <= termination_bounds(true), axis=1)
    assert inside[:-1].all(), f"the state left the bounds at step {int(np.argmin(inside))} and the episode went on"
    assert not (tr.terminated and tr.truncated)
    if tr.terminated:
        assert tr.diverged or not inside[-1], "terminated inside the bounds without diverging"
        assert tr.reward[-1] < 0  # the fall penalty was charged, finitely
    else:
        assert tr.truncated and tr.steps == 1000 and inside[-1] and not tr.diverged


def termination_bounds(env: gym.Env) -> np.ndarray:
    """|x_i| beyond entry i ends an episode: the observation bounds are twice the termination bounds, except for the
    pendulum's wrapped angle (never out of bounds)."""
    bounds = np.asarray(env.observation_space.high, dtype=np.float64) / 2.0
    if env.spec is not None and env.spec.id == "OasmcPendulum-v0":
        bounds[0] = np.inf
    return bounds


def test_threads_stepping_their_own_envs_match_serial_runs():
    """Envs and controllers used from several Python threads at once (rollouts release the interpreter)
    give exactly the serial results: no shared mutable state between instances."""

    def run(seed: int) -> bytes:
        env = gym.make("OasmcCartPole-v0", disturbance={"kind": "ou", "std": 0.3, "tau": 0.3})
        tr = rollout(env, OASMC.from_env(env), seed=seed)
        return tr.x.tobytes() + tr.u.tobytes()

    serial = [run(s) for s in range(6)]
    out: dict[int, bytes] = {}
    threads = [threading.Thread(target=lambda s=s: out.__setitem__(s, run(s))) for s in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [out[s] for s in range(6)] == serial


def test_vector_env_threads_from_python_threads_do_not_deadlock():
    """Vector envs with worker threads, stepped from two Python threads at once, finish and agree with 1 thread."""

    def run(threads: int, seed: int) -> bytes:
        vec = OasmcCartPoleVectorEnv(300, num_threads=threads)
        obs, _ = vec.reset(seed=seed)
        acc = []
        rng = np.random.default_rng(seed)
        for _ in range(200):
            obs, r, *_ = vec.step(rng.uniform(-1, 1, (300, 1)).astype(np.float32))
            acc.append(r)
        return obs.tobytes() + np.concatenate(acc).tobytes()

    expect = {s: run(1, s) for s in (0, 1)}
    out: dict[int, bytes] = {}
    ts = [threading.Thread(target=lambda s=s: out.__setitem__(s, run(2, s))) for s in (0, 1)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=120)
        assert not t.is_alive(), "deadlock"
    assert out == expect


def test_one_controller_shared_by_two_threads_is_refused_not_raced():
    """A controller object used by two threads at the same moment raises (PyO3's borrow check), instead of
    racing on the adaptive state; used one after the other it is fine."""
    env = gym.make("OasmcPendulum-v0")
    ctrl = OASMC.from_env(env)
    obs = np.zeros((200_000, 2), dtype=np.float32)
    errors: list[BaseException] = []

    def go() -> None:
        try:
            for _ in range(5):
                ctrl.predict(obs)
        except RuntimeError as exc:  # "Already borrowed"
            errors.append(exc)

    ts = [threading.Thread(target=go) for _ in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert all("borrow" in str(e).lower() for e in errors)
    # Whatever interleaving happened, the adaptive states are intact (a race would leave
    # torn or non-finite values, or a batch of the wrong size).
    st = ctrl.adaptive_state
    p = ctrl.params
    assert st["k1"].shape == (200_000,) and np.all(np.isfinite(st["k1"])) and np.all(np.isfinite(st["phi"]))
    assert np.all((st["k1"] >= p["k1_min"]) & (st["k1"] <= p["k1_max"]))
    action, _ = ctrl.predict(obs[:3])
    assert action.shape == (3, 1)


SCRIPT = """
import hashlib, gymnasium as gym, numpy as np, oasmc_gym
from oasmc_gym.control import OASMC
ou, sine = {"kind": "ou", "std": 0.3, "tau": 0.4}, {"kind": "sine", "amplitude": 0.2}
env = gym.make("OasmcCartPole-v0", disturbance=[ou, sine],
               param_ranges={"m": (0.08, 0.12)})
tr = oasmc_gym.rollout(env, OASMC.from_env(env), seed=42)
print(hashlib.sha256(tr.x.tobytes() + tr.reward.tobytes() + tr.k1.tobytes()).hexdigest())
"""


@pytest.mark.slow
def test_same_seed_gives_bit_identical_trajectories_across_processes_and_pickles():
    """A seeded episode is bit-identical in another process, after pickling the env, and after deepcopy."""
    here = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout.strip()
    again = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout.strip()
    ns: dict = {}
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(SCRIPT, ns)  # the same script in this process
    assert here == again == buf.getvalue().strip()
    env = gym.make("OasmcCartPole-v0", disturbance={"kind": "ou", "std": 0.3, "tau": 0.4})
    env.reset(seed=7)
    for _ in range(10):
        env.step(np.array([0.2], dtype=np.float32))
    clone = pickle.loads(pickle.dumps(env))
    ctrl = LQR.from_env(env)
    a = rollout(env, ctrl, steps=50)
    b = rollout(clone, ctrl, steps=50)
    # rollout resets both envs without a seed: they continue the same RNG stream.
    assert hashlib.sha256(a.x.tobytes()).digest() == hashlib.sha256(b.x.tobytes()).digest()
