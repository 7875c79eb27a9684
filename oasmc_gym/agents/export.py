"""Export a stable-baselines3 agent to a portable policy file (needs torch and SB3).

:func:`export_sb3` writes the deterministic actor of a PPO, SAC or TD3 model
(and its ``VecNormalize`` observation statistics) as a policy file
(:mod:`oasmc_gym.agents.policy_file`), which :class:`oasmc_gym.control.LearnedPolicy`
runs in Rust without torch. The actors it understands are SB3's MLP policies
on a flat observation (``FlattenExtractor``):

=====  ================================================  ===============  ==========
algo   actor                                             activation       output
=====  ================================================  ===============  ==========
PPO    ``mlp_extractor.policy_net`` then ``action_net``  the policy's     ``clip``
SAC    ``actor.latent_pi`` then ``actor.mu``             the policy's     ``tanh``
TD3    ``actor.mu`` (ends in ``nn.Tanh``)                the policy's     ``tanh``
=====  ================================================  ===============  ==========

An odd policy (:mod:`oasmc_gym.agents.symmetric`) is exported from the same
layers inside its wrappers (PPO ``mlp_extractor.policy_net.net`` and
``action_net.linear``; SAC ``latent_pi.net``
and ``mu.linear``; TD3 ``mu.net``, the actor before its tanh) with
``"odd": true``.

Anything else (gSDE, image or dict observations, other feature extractors,
mixed activations, layers without bias) is refused with a ValueError rather
than exported wrongly.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from oasmc_gym.agents.policy_file import save_policy_file

__all__ = ["export_sb3", "library_versions"]


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shape a trained agent (for the training record)."""
    import gymnasium
    import stable_baselines3
    import torch

    import oasmc_gym

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "oasmc_gym": getattr(oasmc_gym, "__version__", "unknown"),
    }


def _sequential_layers(modules: list[Any], what: str) -> tuple[list[tuple[Any, Any]], list[type], list[type]]:
    """Linear layers of a flat module list, the activation types between them, and the trailing ones."""
    from torch import nn

    layers: list[tuple[Any, Any]] = []
    between: list[type] = []
    pending: list[type] = []
    for m in modules:
        if isinstance(m, nn.Linear):
            if m.bias is None:
                raise ValueError(f"{what}: a linear layer without bias is not supported")
            if layers:
                if len(pending) != 1:
                    raise ValueError(f"{what}: expected exactly one activation between linear layers, got {pending}")
                between.append(pending[0])
            elif pending:
                raise ValueError(f"{what}: modules before the first linear layer are not supported: {pending}")
            pending = []
            w = m.weight.detach().cpu().numpy().astype(np.float32)
            b = m.bias.detach().cpu().numpy().astype(np.float32)
            layers.append((w, b))
        elif isinstance(m, (nn.Tanh, nn.ReLU)):
            pending.append(type(m))
        elif isinstance(m, (nn.Identity, nn.Flatten)):
            continue
        else:
            raise ValueError(f"{what}: module {type(m).__name__} is not supported (only Linear, Tanh, ReLU)")
    return layers, between, pending


def _activation_name(types: list[type], what: str) -> str:
    from torch import nn

    names = {nn.Tanh: "tanh", nn.ReLU: "relu"}
    found = {names[t] for t in types}
    if len(found) > 1:
        raise ValueError(f"{what}: mixed hidden activations {sorted(found)} are not supported")
    return found.pop() if found else "tanh"


def _check_extractor(extractor: Any, what: str) -> None:
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(extractor, FlattenExtractor):
        raise ValueError(
            f"{what}: feature extractor {type(extractor).__name__} is not supported (only FlattenExtractor)"
        )


def _actor(model: Any) -> tuple[str, list[tuple[Any, Any]], str, str, bool]:
    """``(algorithm, layers, activation, output, odd)`` of an SB3 model's deterministic actor."""
    from stable_baselines3 import PPO, SAC, TD3
    from torch import nn

    from oasmc_gym.agents.symmetric import OddActorCriticPolicy, OddSACActor, OddTD3Actor

    def trunk_and_head(algo: str, trunk: Any, trunk_name: str, head: Any, head_name: str) -> tuple[list, str]:
        """PPO's and SAC's actor: a Linear/activation trunk, then one Linear head."""
        hidden, acts, tail = _sequential_layers(list(trunk), f"{algo} {trunk_name}")
        if hidden and len(tail) != 1:
            raise ValueError(f"{algo} {trunk_name}: expected one activation after the last hidden layer, got {tail}")
        if not isinstance(head, nn.Linear):
            raise ValueError(f"{algo} {head_name} {type(head).__name__} is not a Linear layer")
        out, _, _ = _sequential_layers([head], f"{algo} {head_name}")
        return hidden + out, _activation_name(acts + tail, algo)

    if isinstance(model, PPO):
        pol = model.policy
        if getattr(pol, "use_sde", False) or pol.squash_output:
            raise ValueError("PPO with gSDE (use_sde=True) is not supported")
        _check_extractor(pol.pi_features_extractor, "PPO")
        odd = isinstance(pol, OddActorCriticPolicy)
        trunk, head = (
            (pol.mlp_extractor.policy_net.net, pol.action_net.linear)
            if odd
            else (pol.mlp_extractor.policy_net, pol.action_net)
        )
        layers, act = trunk_and_head("PPO", trunk, "policy_net", head, "action_net")
        return "ppo", layers, act, "clip", odd
    if isinstance(model, SAC):
        actor = model.policy.actor
        if actor.use_sde:
            raise ValueError("SAC with gSDE (use_sde=True) is not supported")
        _check_extractor(actor.features_extractor, "SAC")
        odd = isinstance(actor, OddSACActor)
        trunk, head = (actor.latent_pi.net, actor.mu.linear) if odd else (actor.latent_pi, actor.mu)
        layers, act = trunk_and_head("SAC", trunk, "latent_pi", head, "mu")
        return "sac", layers, act, "tanh", odd
    if isinstance(model, TD3):
        td3_actor: Any = model.policy.actor
        _check_extractor(td3_actor.features_extractor, "TD3")
        if isinstance(td3_actor, OddTD3Actor):
            odd_net: Any = td3_actor.mu.net
            layers, acts, tail = _sequential_layers(list(odd_net), "TD3 mu")
            if tail:
                raise ValueError(f"TD3 mu: expected the odd actor's network to end in a Linear layer, got {tail}")
            return "td3", layers, _activation_name(acts, "TD3"), "tanh", True
        layers, acts, tail = _sequential_layers(list(td3_actor.mu), "TD3 mu")
        if tail != [nn.Tanh]:
            raise ValueError(f"TD3 mu: expected the actor to end in Tanh, got {tail}")
        return "td3", layers, _activation_name(acts, "TD3"), "tanh", False
    raise TypeError(f"model must be a stable-baselines3 PPO, SAC or TD3 model, got {type(model).__name__}")


def export_sb3(
    model: Any,
    path: str | os.PathLike[str],
    *,
    vecnormalize: Any = None,
    env_id: str,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write ``model``'s deterministic policy as a policy file; returns its path.

    Args:
        model: a trained stable-baselines3 ``PPO``, ``SAC`` or ``TD3`` model with an
            MLP policy on a flat ``Box`` observation and a ``Box(-1, 1)`` action.
        path: the ``.npz`` file to write (parent folders are created).
        vecnormalize: the ``VecNormalize`` the model was trained under (its
            ``obs_rms``, ``epsilon`` and ``clip_obs`` are frozen into the file), or
            None for a model that sees raw observations. One with
            ``norm_obs=False`` is the same as None.
        env_id: the env the agent acts in (``"OasmcPendulum-v0"`` or
            ``"OasmcCartPole-v0"``).
        training: a JSON-serializable record of how the agent was made (seed,
            config, budget, ...); the library versions are added under
            ``"versions"`` unless given.

    Raises:
        TypeError: ``model`` is not a PPO, SAC or TD3 model.
        ValueError: the policy has a structure the format cannot express, its
            spaces do not fit, or ``training`` is not plain JSON.
    """
    import gymnasium as gym

    if not isinstance(env_id, str) or not env_id:
        raise TypeError(f"env_id must be a non-empty string, got {env_id!r}")
    if training is not None and not isinstance(training, dict):
        raise TypeError(f"training must be a dict or None, got {type(training).__name__}")
    algo, layers, activation, output, odd = _actor(model)
    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"the observation space must be a flat Box, got {obs_space}")
    if (
        not isinstance(act_space, gym.spaces.Box)
        or act_space.shape != (1,)
        or not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0))
    ):
        raise ValueError(f"the action space must be Box(-1, 1, (1,)), got {act_space}")
    if layers[0][0].shape[1] != obs_space.shape[0]:
        raise ValueError(
            f"the actor takes {layers[0][0].shape[1]} inputs, the observation space has {obs_space.shape[0]}"
        )
    record = dict(training or {})
    record.setdefault("versions", library_versions())
    meta: dict[str, Any] = {
        "algorithm": algo,
        "env_id": env_id,
        "activation": activation,
        "output": output,
        "odd": odd,
        "normalize_obs": False,
        "training": record,
    }
    mean = var = None
    if vecnormalize is not None and getattr(vecnormalize, "norm_obs", False):
        rms = vecnormalize.obs_rms
        if isinstance(rms, dict):
            raise ValueError("VecNormalize over a dict observation space is not supported")
        mean, var = np.asarray(rms.mean, dtype=np.float64), np.asarray(rms.var, dtype=np.float64)
        meta.update(normalize_obs=True, clip_obs=float(vecnormalize.clip_obs), epsilon=float(vecnormalize.epsilon))
    return save_policy_file(path, layers, meta, obs_mean=mean, obs_var=var)
