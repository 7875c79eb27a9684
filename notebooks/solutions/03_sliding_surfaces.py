# %% [markdown]
# # Lab 3: sliding surfaces, the reaching law, and chattering against the control period
#
# **Recap.** Sliding mode control picks a surface s(x) = 0 on which the motion is what we want, and a
# law that drives s to 0. For the pendulum, s = θ̇ + λθ (eq. 30): on s = 0, θ̇ = −λθ and θ decays like
# e^{−λt}. The law u = u_eq − k1·sgn(s)/β (eqs. 4–5, 33–34) makes
#
#   ṡ = −k1·sgn(s) + d(t),
#
# so while k1 > max|d| the distance |s| falls at a rate of at least k1 − max|d| (the **reaching law**),
# and s reaches 0 in finite time, at most |s(0)|/(k1 − max|d|). In continuous time s then stays at 0.
# A digital controller holds u for a period dt, so sgn(s) flips about once per period: s **chatters**
# in a band of width of order (k1 + max|d|)·dt, and u switches between two far-apart values.

# %%
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym
from oasmc_gym.control import SMC


def pendulum(dt=0.001, seconds=10.0, **kwargs):
    """The pendulum with physics at 1 kHz and control every ``dt`` seconds."""
    sub = max(1, round(dt / 0.001))
    return gym.make("OasmcPendulum-v0", dt=dt, substeps=sub, max_episode_steps=round(seconds / dt), **kwargs)


def chattering(traj, dt):
    """∫u̇²dt of a trajectory, as Σ(Δu)²/dt (the benchmark's chattering energy)."""
    return float(np.sum(np.diff(traj.u) ** 2) / dt)


env = pendulum()
traj = oasmc_gym.rollout(env, SMC.from_env(env, k1=5.0), state=oasmc_gym.PAPER_PENDULUM_STATE)
print("s(0) =", traj.s_true[0])

# %% tags=["figure"]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
axes[0].plot(traj.t[:-1], traj.s_true)
axes[0].set(xlabel="t (s)", ylabel="s", title="s(t) under SMC, k1 = 5, λ = 2")
axes[1].plot(traj.x[:, 0], traj.x[:, 1], label="trajectory")
th = np.linspace(-1.2, 0.4, 10)
axes[1].plot(th, -2.0 * th, "k--", label="sliding line θ̇ = −λθ")
axes[1].plot(*traj.x[0], "o", color="tab:red", label="x(0)")
axes[1].set(xlabel="θ (rad)", ylabel="θ̇ (rad/s)", title="phase plane")
axes[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# **Exercise 1.** Measure the reaching time (the first t with |s| ≤ 0.01) for k1 ∈ {3, 5, 10, 20} and
# compare it with the bound |s(0)|/(k1 − 2) of the reaching law. Plot both against k1.

# %% tags=["solution", "figure"]
gains = [3.0, 5.0, 10.0, 20.0]
measured = []
for k1 in gains:
    tr = oasmc_gym.rollout(env, SMC.from_env(env, k1=k1), state=oasmc_gym.PAPER_PENDULUM_STATE)
    measured.append(tr.t[np.flatnonzero(np.abs(tr.s_true) <= 0.01)[0]])
bound = [abs(traj.s_true[0]) / (k1 - 2.0) for k1 in gains]
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.plot(gains, bound, "k--", label="|s(0)|/(k1 − max|d|)")
ax.plot(gains, measured, "o", label="measured")
ax.set(xlabel="k1", ylabel="reaching time (s)")
ax.legend()
plt.show()
assert all(m <= b + 0.01 for m, b in zip(measured, bound, strict=True))

# %% [markdown]
# ## Chattering against the control period
#
# The same law at a slower control rate: the band of s and the switching of u widen with dt.

# %% tags=["figure"]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
for dt in (0.001, 0.01):
    e = pendulum(dt=dt)
    tr = oasmc_gym.rollout(e, SMC.from_env(e, k1=5.0), state=oasmc_gym.PAPER_PENDULUM_STATE)
    keep = tr.t[:-1] > 8.0
    axes[0].plot(tr.t[:-1][keep], tr.s_true[keep], label=f"dt = {dt:g} s")
    axes[1].plot(tr.t[:-1][keep], tr.u[keep], label=f"dt = {dt:g} s, ∫u̇²dt = {chattering(tr, dt):.3g}")
axes[0].set(xlabel="t (s)", ylabel="s", title="s near the surface")
axes[1].set(xlabel="t (s)", ylabel="u (N·m)", title="the input switches")
for ax in axes:
    ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# **Exercise 2.** For dt ∈ {0.001, 0.002, 0.005, 0.01, 0.02} measure the band max|s| over the last
# 2 s, and compare it with (k1 + max|d|)·dt. Then repeat with `switching="sat", phi=0.1`: what happens
# to the band and to the chattering energy?

# %% tags=["solution", "figure"]
periods = [0.001, 0.002, 0.005, 0.01, 0.02]
fig, ax = plt.subplots(figsize=(6, 3.8))
for switching, kw in (("sign", {}), ("sat", {"phi": 0.1})):
    bands = []
    for dt in periods:
        e = pendulum(dt=dt)
        tr = oasmc_gym.rollout(
            e, SMC.from_env(e, k1=5.0, switching=switching, **kw), state=oasmc_gym.PAPER_PENDULUM_STATE
        )
        bands.append(np.abs(tr.s_true[tr.t[:-1] > 8.0]).max())
    ax.loglog(periods, bands, "o-", label=f"{switching}: max|s| over the last 2 s")
ax.loglog(periods, [(5.0 + 2.0) * dt for dt in periods], "k--", label="(k1 + max|d|)·dt")
ax.set(xlabel="control period dt (s)", ylabel="band of s")
ax.legend(fontsize=8)
plt.show()
# sign: the band grows in proportion to dt. sat: inside the layer the law is linear, s settles where
# k1·s/φ balances d, a band of about φ·max|d|/k1 that does not depend on dt, and u no longer switches.
