"""Odd policies: the policy class that knows the plants' mirror symmetry (needs torch and SB3).

Both plants are symmetric under the mirror ``(x, u, d) → (−x, −u, −d)``: the
cart-pole's equations of motion (eq. 42) and the damped pendulum's (eq. 27)
are odd in the state and the input, the quadratic cost is even, and the
benchmark's sine disturbances have uniformly random phases, so a disturbance
and its mirror image are equally likely. The best memoryless law is then odd,
``π(−o) = −π(o)``, as LQR and the paper's sliding-mode laws are. A plain MLP
is not: its biases give it an offset at the origin, and on the cart-pole that
offset is costly, because the cart's position gain is small. A cart-pole
policy that pushes ``b`` at the upright with the cart at rest parks the cart
where the position term cancels it, about ``b / K_x`` off the centre, and
the learning signal that would remove ``b`` (a few thousandths of a cost unit
per step) is small next to everything else the policy learns.

An **odd policy** computes its network at the observation and at its mirror
image and keeps the odd part of the last layer's output::

    mean(o) = (a(o) − a(−o)) / 2

(then PPO's Gaussian around that mean, clipped to the action space, as
usual). It has the same parameters as the plain network, costs two forward
passes, and is exactly zero at the origin. The exported policy file records
``"odd": true`` and :class:`oasmc_gym.control.LearnedPolicy` evaluates it the
same way in Rust.

The mirror is taken of the *raw* observation. ``VecNormalize`` normalizes with
running statistics whose mean is generally not zero (a seed that parks its
cart on one side shifts it), so an odd policy trains under
:class:`SymmetricRunningMeanStd`: the statistics of the observations together
with their mirror images. Their mean is exactly zero, so the mirror of a
normalized observation is the normalized mirror, ``n(−o) = −n(o)``.

Select it with ``policy.odd = true`` in a hyperparameter table. The
classes, each SB3's MLP policy with an odd actor (the critics are unchanged):

=====  ========================  ===================================================
algo   policy                    the actor's mean, ``f`` the normalized observation
=====  ========================  ===================================================
PPO    ``OddActorCriticPolicy``  ``(action_net(h(f)) − action_net(h(−f))) / 2``
SAC    ``OddSACPolicy``          ``(mu(h(f)) − mu(h(−f))) / 2``; ``log_std`` even
TD3    ``OddTD3Policy``          ``tanh((a(f) − a(−f)) / 2)``, ``a`` the actor before its tanh
=====  ========================  ===================================================

The symmetry can also go into the data rather than the network:
:class:`MirroredReplayBuffer` (``algo.mirror_replay = true``, SAC and TD3) stores
every transition together with its mirror image.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import Actor as TD3Actor
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

__all__ = [
    "ODD_POLICIES",
    "EvenHead",
    "Mirrored",
    "MirroredReplayBuffer",
    "OddActorCriticPolicy",
    "OddHead",
    "OddSACPolicy",
    "OddSquashed",
    "OddTD3Policy",
    "SymmetricRunningMeanStd",
]


class SymmetricRunningMeanStd(RunningMeanStd):
    """Running statistics of a batch together with its mirror image ``−batch``.

    The mean stays exactly zero (it starts at zero and every batch adds a zero
    mean) and the variance is the running mean of ``x²``, so a ``VecNormalize``
    with these statistics maps ``−o`` to minus the image of ``o``.
    """

    def update(self, arr: np.ndarray) -> None:
        """Adds a batch (rows are observations) and, implicitly, its mirror image."""
        arr = np.asarray(arr, dtype=np.float64)
        self.update_from_moments(np.zeros_like(self.mean), np.mean(arr * arr, axis=0), 2 * arr.shape[0])


class OddHead(nn.Module):
    """The odd part of a linear head over :class:`Mirrored`'s doubled latent.

    ``forward([h(f), h(−f)]) = (linear(h(f)) − linear(h(−f))) / 2``; the bias cancels.
    """

    def __init__(self, linear: nn.Linear) -> None:
        super().__init__()
        self.linear = linear

    def forward(self, latent: th.Tensor) -> th.Tensor:
        plus, minus = latent.chunk(2, dim=-1)
        return (self.linear(plus) - self.linear(minus)) / 2


class EvenHead(nn.Module):
    """The even part of a linear head over a doubled latent: ``(linear(h(f)) + linear(h(−f))) / 2``."""

    def __init__(self, linear: nn.Linear) -> None:
        super().__init__()
        self.linear = linear

    def forward(self, latent: th.Tensor) -> th.Tensor:
        plus, minus = latent.chunk(2, dim=-1)
        return (self.linear(plus) + self.linear(minus)) / 2


class Mirrored(nn.Module):
    """A trunk evaluated at ``f`` and at ``−f``, the two outputs side by side."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.cat([self.net(features), self.net(-features)], dim=-1)


class OddSquashed(nn.Module):
    """``tanh((net(f) − net(−f)) / 2)``: TD3's actor (``net`` is the actor without its final tanh) made odd."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.tanh((self.net(features) - self.net(-features)) / 2)


def _check(kwargs: dict[str, Any]) -> None:
    if kwargs.get("use_sde", False):
        raise ValueError("an odd policy does not support gSDE (use_sde=True)")
    extractor = kwargs.get("features_extractor_class", FlattenExtractor)
    if extractor is not FlattenExtractor:
        raise ValueError(f"an odd policy needs FlattenExtractor, got {extractor.__name__}")


class OddActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` for PPO with an odd mean action (module docs); the critic is unchanged.

    Needs a flat ``Box`` observation and SB3's ``FlattenExtractor``, and no gSDE.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _check(kwargs)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        super()._build_mlp_extractor()
        # The actor's latent becomes [h(f), h(−f)]; the critic's is unchanged.
        self.mlp_extractor.policy_net = Mirrored(self.mlp_extractor.policy_net)  # type: ignore[assignment]

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        # Wrapping keeps the same Linear (and the optimizer, built above, holds its parameters).
        assert isinstance(self.action_net, nn.Linear)
        self.action_net = OddHead(self.action_net)


class OddSACActor(SACActor):
    """SB3's SAC actor with an odd mean and an even ``log_std`` (the same parameters)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        assert isinstance(self.mu, nn.Linear) and isinstance(self.log_std, nn.Linear)
        self.latent_pi = Mirrored(self.latent_pi)
        self.mu = OddHead(self.mu)
        self.log_std = EvenHead(self.log_std)


class OddSACPolicy(SACPolicy):
    """SB3's SAC ``MlpPolicy`` with :class:`OddSACActor` (actor and nothing else changed)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _check(kwargs)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> SACActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return OddSACActor(**actor_kwargs).to(self.device)


class OddTD3Actor(TD3Actor):
    """SB3's TD3 actor made odd: its network before the final tanh, mirrored (:class:`OddSquashed`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        assert isinstance(self.mu, nn.Sequential) and isinstance(self.mu[-1], nn.Tanh)
        self.mu = OddSquashed(self.mu[:-1])  # type: ignore[assignment]


class OddTD3Policy(TD3Policy):
    """SB3's TD3 ``MlpPolicy`` with :class:`OddTD3Actor` (its target actor too)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _check(kwargs)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> TD3Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return OddTD3Actor(**actor_kwargs).to(self.device)


class MirroredReplayBuffer(ReplayBuffer):
    """SB3's replay buffer that stores every transition together with its mirror image.

    A step ``(o, a, r, o', done)`` is stored as itself and as ``(−o, −a, r, −o', done)``
    (same timeout flags). Under the plants' mirror symmetry (module docstring) the
    mirror image is a transition of the same training distribution: the mirrored
    state under the mirrored input and the mirrored disturbance (a sine whose phase
    is shifted by π, as likely as the original under the random phases), with the
    same cost and the same termination. The off-policy learner (SAC, TD3) then sees
    both halves of the state space equally often, and its critic and actor are
    pushed towards the odd law without being constrained to one.

    Each step fills two of the buffer's rows, so ``buffer_size`` counts the mirror
    images too (twice the env steps it holds). Select it with
    ``algo.mirror_replay = true`` in a SAC or TD3 hyperparameter table.

    Raises:
        ValueError: ``optimize_memory_usage`` (the buffer keeps a row's next observation
            in the next row, which the mirror image overwrites), or an action space that
            is not symmetric about zero (the negated action would not be the mirror).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.optimize_memory_usage:
            raise ValueError("MirroredReplayBuffer does not support optimize_memory_usage=True")
        space = self.action_space
        if not (isinstance(space, spaces.Box) and np.array_equal(space.low, -space.high)):
            raise ValueError(f"MirroredReplayBuffer needs a Box action space symmetric about 0, got {space}")

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Stores the transition of every sub-env, then its mirror image."""
        super().add(obs, next_obs, action, reward, done, infos)
        super().add(-np.asarray(obs), -np.asarray(next_obs), -np.asarray(action), reward, done, infos)


#: The odd policy class of each algorithm (``policy.odd = true``).
ODD_POLICIES: dict[str, type] = {"ppo": OddActorCriticPolicy, "sac": OddSACPolicy, "td3": OddTD3Policy}
