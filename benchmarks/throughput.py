"""Throughput of oasmc-gym against Gymnasium's classic control (and EnvPool where installed).

Every number is a ratio against an anchor measured in the same process, on the same
machine, a moment apart (the vector envs and the anchor in alternating batches, the
ratio being the median over those rounds): single-env steps against Gymnasium's ``CartPoleEnv.step`` /
``PendulumEnv.step``, vector steps against ``CartPoleVectorEnv``, PPO against the same
PPO on SB3's ``DummyVecEnv`` over ``Pendulum-v1``. "Equal physics" runs our cart-pole
with explicit Euler, one substep and Gymnasium's step (0.02 s), as Gymnasium does;
"defaults" uses ours (RK4, 10 substeps, 0.01 s).

Run: ``python benchmarks/throughput.py`` (``--quick`` for a short smoke run,
``--no-ppo`` to skip the PPO part). Targets (issue: vector envs and throughput):
single raw step >= 5x Gymnasium's; vector env >= 10x at N = 16 and >= 2x at N = 4096
(one thread); controllers < 100 ns per sub-env per step in batch.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

import oasmc_gym
from oasmc_gym.control import LQR, OASMC
from oasmc_gym.vector import OasmcCartPoleVectorEnv

EQUAL_PHYSICS = {"integrator": "euler", "substeps": 1, "dt": 0.02, "max_force": 10.0, "disturbance": None}


def _batch_size(fn: Callable[[], object]) -> int:
    """Calls of ``fn`` that take about 20 ms (after one warm-up call)."""
    fn()
    n, t = 1, 0.0
    while t < 0.02:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        t = time.perf_counter() - t0
        n *= 2
    return max(1, n // 2)


def _timed(fn: Callable[[], object], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def per_call(fn: Callable[[], object], seconds: float) -> float:
    """Median seconds per call of ``fn`` over repeated timed batches (at least ``seconds`` in all)."""
    n = _batch_size(fn)
    reps = max(3, int(seconds / 0.02))
    return float(np.median([_timed(fn, n) for _ in range(reps)]))


def paired(
    anchor: Callable[[], object], others: list[Callable[[], object]], seconds: float
) -> tuple[float, list[tuple[float, float]]]:
    """Times ``anchor`` and each of ``others`` in alternating batches, so that the
    machine's drift (other tenants, clock changes) hits all of them alike.

    Returns the anchor's median seconds per call and, for each other function,
    its median seconds per call and the median over rounds of the ratio
    anchor time / its time (the figure a ratio row prints).
    """
    fns = [anchor, *others]
    sizes = [_batch_size(f) for f in fns]
    rounds = max(5, int(seconds / 0.02))
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(rounds):
        for k, f in enumerate(fns):
            times[k].append(_timed(f, sizes[k]))
    base = np.asarray(times[0])
    out = [(float(np.median(t)), float(np.median(base / np.asarray(t)))) for t in times[1:]]
    return float(np.median(base)), out


def single_stepper(env: gym.Env, action: object) -> Callable[[], object]:
    env.reset(seed=0)

    def step() -> object:
        out = env.step(action)
        if out[2] or out[3]:
            env.reset()
        return out

    return step


def vector_stepper(env: gym.vector.VectorEnv, actions: np.ndarray) -> Callable[[], object]:
    env.reset(seed=0)
    return lambda: env.step(actions)


def row(name: str, value: float, unit: str, ratio: float | None = None, target: str = "") -> str:
    r = "" if ratio is None else f"{ratio:8.1f}x"
    return f"  {name:<58} {value:12.3f} {unit:<9} {r:>9}  {target}"


def section(title: str) -> None:
    print(f"\n{title}")


def bench_single(seconds: float) -> None:
    section("Single env, one step (µs per step; ratio = anchor time / our time)")
    a0 = np.zeros(1, dtype=np.float32)
    anchor_cp = per_call(single_stepper(CartPoleEnv(), 1), seconds)
    anchor_cp_make = per_call(single_stepper(gym.make("CartPole-v1"), 1), seconds)
    anchor_pe = per_call(single_stepper(PendulumEnv(), a0), seconds)
    anchor_pe_make = per_call(single_stepper(gym.make("Pendulum-v1"), a0), seconds)
    print(row("anchor: Gymnasium CartPoleEnv.step", anchor_cp * 1e6, "µs"))
    print(row("anchor: Gymnasium gymnasium.make('CartPole-v1').step", anchor_cp_make * 1e6, "µs"))
    print(row("anchor: Gymnasium PendulumEnv.step", anchor_pe * 1e6, "µs"))
    print(row("anchor: Gymnasium gymnasium.make('Pendulum-v1').step", anchor_pe_make * 1e6, "µs"))
    for label, kw in (("equal physics", EQUAL_PHYSICS), ("defaults", {})):
        raw = per_call(single_stepper(oasmc_gym.OasmcCartPoleEnv(**kw), a0), seconds)
        made = per_call(single_stepper(gym.make("OasmcCartPole-v0", **kw), a0), seconds)
        print(
            row(
                f"OasmcCartPole raw env.unwrapped.step ({label})",
                raw * 1e6,
                "µs",
                anchor_cp / raw,
                "target >= 5x" if label == "equal physics" else "",
            )
        )
        print(row(f"OasmcCartPole via gymnasium.make ({label})", made * 1e6, "µs", anchor_cp_make / made))
    pkw = {"integrator": "euler", "substeps": 1, "dt": 0.05, "disturbance": None}
    for label, kw in (("equal physics", pkw), ("defaults", {})):
        raw = per_call(single_stepper(oasmc_gym.OasmcPendulumEnv(**kw), a0), seconds)
        made = per_call(single_stepper(gym.make("OasmcPendulum-v0", **kw), a0), seconds)
        print(row(f"OasmcPendulum raw env.unwrapped.step ({label})", raw * 1e6, "µs", anchor_pe / raw))
        print(row(f"OasmcPendulum via gymnasium.make ({label})", made * 1e6, "µs", anchor_pe_make / made))


def bench_vector(sizes: list[int], seconds: float) -> None:
    section("Vector env, steps of all sub-envs (sub-env steps per second; ratio = ours / anchor)")
    try:
        import envpool  # type: ignore[import-not-found]
    except ImportError:
        envpool = None
        print("  (EnvPool is not installed: pip install envpool to include it)")
    for n in sizes:
        acts_int = np.ones(n, dtype=np.int64)
        acts = np.zeros((n, 1), dtype=np.float32)
        variants = [("1 thread (equal physics)", dict(EQUAL_PHYSICS)), ("1 thread (defaults)", {})]
        anchor, ours = paired(
            vector_stepper(CartPoleVectorEnv(num_envs=n), acts_int),
            [vector_stepper(OasmcCartPoleVectorEnv(n, **kw), acts) for _, kw in variants],
            seconds * len(variants),
        )
        print(row(f"anchor: Gymnasium CartPoleVectorEnv N={n}", n / anchor / 1e6, "M steps/s"))
        for (label, _), (t, ratio) in zip(variants, ours, strict=True):
            target = ""
            if label == "1 thread (equal physics)" and n == 16:
                target = "target >= 10x"
            elif label == "1 thread (equal physics)" and n == 4096:
                target = "target >= 2x"
            print(row(f"OasmcCartPoleVectorEnv N={n}, {label}", n / t / 1e6, "M steps/s", ratio, target))
        if os.cpu_count() and os.cpu_count() > 1:
            # Timed on its own: idle pool workers spin for a moment, which
            # would disturb whatever ran next in an alternation.
            ours2 = per_call(vector_stepper(OasmcCartPoleVectorEnv(n, num_threads=2, **EQUAL_PHYSICS), acts), seconds)
            print(
                row(
                    f"OasmcCartPoleVectorEnv N={n}, 2 threads (equal physics)",
                    n / ours2 / 1e6,
                    "M steps/s",
                    anchor / ours2,
                )
            )
        if envpool is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ep = envpool.make("CartPole-v1", env_type="gymnasium", num_envs=n)
            ep.reset()
            ep_t = per_call(lambda ep=ep, a=acts_int: ep.step(a.astype(np.int32)), seconds)
            print(row(f"EnvPool CartPole-v1 N={n} (its default threads)", n / ep_t / 1e6, "M steps/s", anchor / ep_t))


def bench_controllers(seconds: float) -> None:
    section("Controllers in batch (ns per sub-env per step)")
    for n in (16, 4096):
        vec = OasmcCartPoleVectorEnv(n)
        obs, _ = vec.reset(seed=0)
        for cls in (LQR, OASMC):
            ctrl = cls.from_env(vec.single_env)
            ctrl.predict(obs)
            t = per_call(lambda ctrl=ctrl, obs=obs: ctrl.predict(obs), seconds)
            print(
                row(
                    f"{cls.__name__}.predict on ({n}, 4)",
                    t / n * 1e9,
                    "ns",
                    None,
                    "target < 100 ns" if n == 4096 else "",
                )
            )
    env = gym.make("OasmcCartPole-v0", dt=0.001, substeps=1, max_episode_steps=20_000)
    ctrl = OASMC.from_env(env)
    t0 = time.perf_counter()
    tr = oasmc_gym.rollout(env, ctrl, state=oasmc_gym.PAPER_CARTPOLE_STATE)
    dt = time.perf_counter() - t0
    print(row(f"oasmc_gym.rollout: OASMC, 20 s at 1 kHz ({tr.steps} steps)", dt * 1e3, "ms"))


def bench_ppo(timesteps: int) -> None:
    section(f"PPO training ({timesteps} timesteps, 8 envs; ratio = ours / anchor)")
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    except ImportError:
        print("  (stable-baselines3 is not installed: pip install 'oasmc-gym[rl]')")
        return
    import oasmc_gym.sb3

    def train(venv: object) -> tuple[float, float]:
        env_time = [0.0]
        inner = venv
        while hasattr(inner, "venv"):
            inner = inner.venv
        original = inner.step_wait

        def timed() -> object:
            t0 = time.perf_counter()
            out = original()
            env_time[0] += time.perf_counter() - t0
            return out

        inner.step_wait = timed  # type: ignore[method-assign]
        model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=2, seed=0, device="cpu", verbose=0)
        t0 = time.perf_counter()
        model.learn(timesteps)
        wall = time.perf_counter() - t0
        return timesteps / wall, env_time[0] / wall

    anchor_sps, anchor_share = train(sb3_make_vec_env("Pendulum-v1", n_envs=8, seed=0))
    ours_sps, ours_share = train(oasmc_gym.sb3.make_vec_env("OasmcPendulum-v0", n_envs=8, seed=0))
    print(row("anchor: PPO on SB3 DummyVecEnv(Pendulum-v1)", anchor_sps, "steps/s"))
    print(row("  share of wall time in the env", anchor_share * 100, "%"))
    print(row("PPO on oasmc_gym.sb3.make_vec_env('OasmcPendulum-v0')", ours_sps, "steps/s", ours_sps / anchor_sps))
    print(row("  share of wall time in the env", ours_share * 100, "%"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short timings (smoke test)")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO comparison")
    args = parser.parse_args()
    seconds = 0.05 if args.quick else 0.5
    print(
        f"oasmc-gym {oasmc_gym.__version__}, gymnasium {gym.__version__}, numpy {np.__version__}, {os.cpu_count()} CPUs"
    )
    bench_single(seconds)
    bench_vector([1, 16, 256] if args.quick else [1, 16, 256, 4096], seconds)
    bench_controllers(seconds)
    if not args.no_ppo:
        bench_ppo(2048 if args.quick else 16384)


if __name__ == "__main__":
    main()
