# %% [markdown]
# # Lab 4: boundary layers and OASMC, the adaptation laws as printed and as corrected
#
# **Recap.** Replacing sgn(s) by sat(s/φ) (eq. 24) makes the law linear inside a *boundary layer*
# |s| ≤ φ: no switching, but s is only kept inside the layer. OASMC adapts k1 and φ by gradient descent
# on s·ṡ (eqs. 25–26): for the pendulum, ṡ = −k1·sat(s/φ) + d, so inside the layer
#
# * ∂(s·ṡ)/∂φ = k1 s²/φ², and the paper's φ̇ = −ψ1·k1·s²/φ² (eq. 38) has no lower bound: under a
#   persistent disturbance s stays inside the layer, φ̇ stays away from 0 and **φ collapses to 0** in
#   finite time, after which sat(s/φ) is sgn(s) again (erratum 5);
# * ∂(s·ṡ)/∂k1 = −s·sat(s/φ), so gradient descent is k̇1 = ψ2·s·sat(s/φ). The printed eq. (41)
#   k̇1 = ψ2·sat(s/φ) **drops the factor s**: k1 falls whenever s < 0 and may turn negative (erratum 4).
#
# `OASMC(mode="paper")` runs the laws as printed; `mode="corrected"` (the default) uses the true
# gradient, a floor φ_min = k1_max·dt and k1 ∈ [k1_min, k1_max].

# %% tags=["figure"]
import gymnasium as gym
import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym
from oasmc_gym.control import OASMC

env = gym.make("OasmcPendulum-v0", dt=0.001, substeps=1, max_episode_steps=20_000)


def run(mode, **params):
    """One 20 s pendulum episode of OASMC in ``mode`` from the paper's x(0)."""
    return oasmc_gym.rollout(env, OASMC.from_env(env, mode=mode, **params), state=oasmc_gym.PAPER_PENDULUM_STATE)


def compare(k1=2.0, phi=0.5, psi1=0.5, psi2=1.0, lam=2.0):
    """Plot θ, φ and k1 of the printed and the corrected laws with the same parameters."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for mode, color in (("paper", "tab:red"), ("corrected", "tab:blue")):
        tr = run(mode, k1=k1, phi=phi, psi1=psi1, psi2=psi2, lam=lam)
        late = np.abs(tr.x[-len(tr.x) // 4 :, 0]).max()
        axes[0].plot(tr.t, tr.x[:, 0], color=color, label=f"{mode}: max|θ| over the last 5 s = {late:.3g}")
        axes[1].plot(tr.t[:-1], tr.phi, color=color, label=mode)
        axes[2].plot(tr.t[:-1], tr.k1, color=color, label=mode)
    axes[0].set(xlabel="t (s)", ylabel="θ (rad)", title="angle")
    axes[1].set(xlabel="t (s)", ylabel="φ", title="boundary layer φ")
    axes[2].set(xlabel="t (s)", ylabel="k1", title="sliding gain k1")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.tight_layout()
    plt.show()


compare()

# %% [markdown]
# ## Try it: sliders
#
# Move the sliders (in a running notebook) to see how k1(0), φ(0), ψ1, ψ2 and λ change both laws.

# %%
widgets.interact(
    compare,
    k1=widgets.FloatSlider(value=2.0, min=0.0, max=10.0, step=0.5, description="k1(0)"),
    phi=widgets.FloatLogSlider(value=0.5, base=10, min=-2, max=0.5, description="φ(0)"),
    psi1=widgets.FloatLogSlider(value=0.5, base=10, min=-2, max=1, description="ψ1"),
    psi2=widgets.FloatLogSlider(value=1.0, base=10, min=-2, max=1, description="ψ2"),
    lam=widgets.FloatSlider(value=2.0, min=0.5, max=5.0, step=0.5, description="λ"),
)

# %% [markdown]
# **Exercise 1.** With the printed laws, find the time at which φ reaches 0 (the first t with φ ≤ 1e-9)
# for ψ1 ∈ {0.1, 0.5, 2}. Does the corrected law's φ ever go below its floor k1_max·dt? Plot φ(t) of
# both on a log scale.

# %% tags=["exercise"]
# Your code here (the solution is in notebooks/solutions/04_boundary_layer_and_oasmc.py).

# %% [markdown]
# **Exercise 2.** Start from s(0) < 0 (the paper's x(0) with λ = 2 gives s(0) = −1) and compare k1(t)
# of the printed law k̇1 = ψ2·sat(s/φ) with the corrected one k̇1 = ψ2·s·sat(s/φ). Which one decreases
# during the reaching phase, and does the printed one go negative for ψ2 = 5?

# %% tags=["exercise"]
# Your code here (the solution is in notebooks/solutions/04_boundary_layer_and_oasmc.py).
