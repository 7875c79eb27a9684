"""Learned agents: their portable weights files, the shipped agents, and the exporter.

Importing this package needs only numpy. A learned agent is stored as a policy
file (:mod:`oasmc_gym.agents.policy_file`: an ``.npz`` with the network's
weights, its observation-normalization statistics and a JSON metadata record)
and runs in Rust as :class:`oasmc_gym.control.LearnedPolicy`, without torch.
Training and exporting from stable-baselines3 (:mod:`oasmc_gym.agents.export`)
need the ``[rl]`` extra.

>>> import gymnasium, oasmc_gym
>>> from oasmc_gym.agents import shipped_agent
>>> from oasmc_gym.control import LearnedPolicy
>>> env = gymnasium.make("OasmcCartPole-v0")
>>> policy = LearnedPolicy.from_file(env, shipped_agent("ppo", "OasmcCartPole-v0"))
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["ALGORITHMS", "agent_variant", "seed_label", "shipped_agent", "shipped_agents", "shipped_seeds"]

#: The algorithms whose agents the benchmark runs (controller kinds of the same names).
ALGORITHMS = ("ppo", "sac", "td3")


def _shipped_dir() -> Path:
    return Path(str(resources.files("oasmc_gym.agents").joinpath("shipped")))


def _check_name(value: object, name: str) -> str:
    if not isinstance(value, str) or not value or "/" in value or "\\" in value:
        raise TypeError(f"{name} must be a non-empty name without path separators, got {value!r}")
    return value


def shipped_agent(algo: str, env_id: str, variant: str | None = None) -> Path:
    """The policy file shipped for ``algo`` on ``env_id`` (``variant``: e.g. ``"robust"``).

    Files are named ``<algo>-<env_id>[-<variant>].npz`` in ``oasmc_gym/agents/shipped/``.

    Raises:
        ValueError: ``algo`` is not one of :data:`ALGORITHMS`, or no such agent is
            shipped (the message lists the shipped ones).
    """
    _check_name(algo, "algo")
    _check_name(env_id, "env_id")
    if variant is not None:
        _check_name(variant, "variant")
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}: expected one of {', '.join(ALGORITHMS)}")
    name = f"{algo}-{env_id}" + (f"-{variant}" if variant else "") + ".npz"
    path = _shipped_dir() / name
    if not path.is_file():
        have = ", ".join(p.stem for p in shipped_agents()) or "none"
        what = f"{algo} agent" + (f" (variant {variant!r})" if variant else "")
        raise ValueError(f"no shipped {what} for {env_id}: {path} does not exist (shipped: {have})")
    return path


def agent_variant(algo: str, env_id: str, label: str | None) -> str | None:
    """The shipped variant a benchmark entry ``algo:label`` names: ``label`` when a file
    ``<algo>-<env_id>-<label>.npz`` ships (e.g. ``ppo:robust``), else None (the default agent;
    the label then only tells two entries apart)."""
    if not label:
        return None
    try:
        shipped_agent(algo, env_id, label)
    except (ValueError, TypeError):
        return None
    return label


def seed_label(variant: str | None, seed: int) -> str:
    """The variant label of one training seed's agent: ``seed1``, or ``robust-seed1`` for the
    robust variant. Every training seed of a shipped agent ships as
    ``<algo>-<env_id>[-<variant>]-seed<k>.npz``, so ``ppo:seed1`` in a benchmark names it."""
    return f"{variant}-seed{seed}" if variant else f"seed{seed}"


def shipped_seeds(algo: str, env_id: str, variant: str | None = None) -> list[int]:
    """The training seeds shipped for ``algo`` on ``env_id`` (``variant``: e.g. ``"robust"``),
    sorted; empty when only the selected agent ships."""
    _check_name(algo, "algo")
    _check_name(env_id, "env_id")
    prefix = f"{algo}-{env_id}" + (f"-{variant}" if variant else "") + "-seed"
    seeds = []
    for path in shipped_agents():
        tail = path.stem[len(prefix) :] if path.stem.startswith(prefix) else ""
        if tail.isdigit():
            seeds.append(int(tail))
    return sorted(seeds)


def shipped_agents() -> list[Path]:
    """Every shipped policy file, sorted by name."""
    d = _shipped_dir()
    return sorted(d.glob("*.npz")) if d.is_dir() else []
