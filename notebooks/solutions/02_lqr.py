# %% [markdown]
# # Lab 2: LQR, its printed gains, and why it stays bounded under d(t)
#
# **Recap.** For the linearization ẋ = Ax + Bu and the cost J = ∫(xᵀQx + uᵀRu)dt, the optimal
# feedback is u = −Kx with K = R⁻¹BᵀP and P the stabilizing solution of the continuous algebraic
# Riccati equation PA + AᵀP − PBR⁻¹BᵀP + Q = 0 (the paper's eqs. 18–21). The closed loop
# ẋ = (A − BK)x + e·d(t) is linear and Hurwitz, so a bounded d gives a bounded x: for d = a sin ωt the
# linear theory predicts a sinusoid of amplitude a·|(jωI − A + BK)⁻¹ e| in each coordinate.
#
# The paper prints the pendulum gain k = [0.1489, 0.7014] and the cart-pole gain
# [−28.6767, −5.2444, −1.0000, −2.1569] (the latter in the order [θ, θ̇, x, ẋ]; see the errata page,
# errata 2 and 8).

# %%
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym
from oasmc_gym.control import LQR, solve_care

pend = gym.make("OasmcPendulum-v0", dt=0.001, substeps=1, max_episode_steps=30_000)
cart = gym.make("OasmcCartPole-v0", dt=0.001, substeps=1, max_episode_steps=30_000)
for env in (pend, cart):
    print(env.spec.id, "K =", np.round(LQR.from_env(env).gain, 4))

# %% [markdown]
# The Riccati solver is exposed too: `solve_care(A, B, Q, R, full=True)` returns P, K and the residual.

# %%
A, B = pend.unwrapped.linearize(np.zeros(2), 0.0)
sol = solve_care(A, B, pend.unwrapped.Q, pend.unwrapped.R, full=True)
print("P =", sol.P, "K =", sol.K)
residual = sol.P @ A + A.T @ sol.P - sol.P @ B @ np.linalg.solve(pend.unwrapped.R, B.T) @ sol.P + pend.unwrapped.Q
print("CARE residual:", np.abs(residual).max())

# %% [markdown]
# ## Linear theory against simulation
#
# The function below predicts the steady amplitude of every coordinate under d = a sin(ωt).


# %%
def predicted_amplitude(env, a=None, w=None):
    """a·|(jωI − (A − BK))⁻¹ e| per coordinate, from the env's linearization and its LQR gain."""
    u = env.unwrapped
    dist = u.disturbance[0]
    a = dist["amplitude"] if a is None else a
    w = dist["frequency"] if w is None else w
    n = len(u.state_names)
    A, B = u.linearize(np.zeros(n), 0.0)
    K = LQR.from_env(env).gain.reshape(1, n)
    e = np.zeros(n)
    e[-1] = 1.0
    return a * np.abs(np.linalg.solve(1j * w * np.eye(n) - (A - B @ K), e))


traj = oasmc_gym.rollout(pend, LQR.from_env(pend), state=oasmc_gym.PAPER_PENDULUM_STATE)
late = traj.t[:-1] > 20.0
print(
    "pendulum predicted",
    np.round(predicted_amplitude(pend), 4),
    "simulated",
    np.round(np.abs(traj.x[:-1][late]).max(axis=0), 4),
)

# %% tags=["figure"]
amp = predicted_amplitude(pend)
fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(traj.t, traj.x[:, 0], label="θ, simulated (1 kHz)")
ax.axhline(amp[0], color="k", ls="--", lw=1, label="± linear-theory amplitude")
ax.axhline(-amp[0], color="k", ls="--", lw=1)
ax.set(xlabel="t (s)", ylabel="θ (rad)", title="pendulum under LQR, d = 2 sin t")
ax.legend()
plt.show()

# %% [markdown]
# **Exercise 1.** Do the same for the cart-pole from the paper's initial state
# `oasmc_gym.PAPER_CARTPOLE_STATE`: simulate 30 s, and compare the simulated amplitude of x and θ over
# the last 10 s with `predicted_amplitude(cart)`. Plot x(t) with the predicted band.

# %% tags=["solution", "figure"]
tc = oasmc_gym.rollout(cart, LQR.from_env(cart), state=oasmc_gym.PAPER_CARTPOLE_STATE)
late = tc.t[:-1] > 20.0
sim = np.abs(tc.x[:-1][late]).max(axis=0)
pred = predicted_amplitude(cart)
print("cart-pole predicted", np.round(pred, 4), "simulated", np.round(sim, 4))
fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(tc.t, tc.x[:, 0], label="x, simulated")
ax.axhline(pred[0], color="k", ls="--", lw=1, label="± predicted")
ax.axhline(-pred[0], color="k", ls="--", lw=1)
ax.set(xlabel="t (s)", ylabel="x (m)", title="cart-pole under LQR, d = 0.2 sin t")
ax.legend()
plt.show()
assert np.allclose(sim[[0, 2]], pred[[0, 2]], rtol=0.05)

# %% [markdown]
# **Exercise 2.** The bound grows linearly with the amplitude a of d. Predict and simulate the
# pendulum's θ amplitude for a ∈ {1, 2, 4, 8} (pass `disturbance={"kind": "sine", "amplitude": a}` to
# `gym.make`) and plot both against a.

# %% tags=["solution", "figure"]
amps = [1.0, 2.0, 4.0, 8.0]
pred, sim = [], []
for a in amps:
    env = gym.make(
        "OasmcPendulum-v0", dt=0.001, substeps=1, max_episode_steps=30_000, disturbance={"kind": "sine", "amplitude": a}
    )
    t = oasmc_gym.rollout(env, LQR.from_env(env), state=oasmc_gym.PAPER_PENDULUM_STATE)
    pred.append(predicted_amplitude(env)[0])
    sim.append(np.abs(t.x[:-1][t.t[:-1] > 20.0, 0]).max())
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.plot(amps, pred, "k--", label="linear theory")
ax.plot(amps, sim, "o", label="simulation")
ax.set(xlabel="disturbance amplitude a", ylabel="θ amplitude (rad)")
ax.legend()
plt.show()
# The nonlinearity sin θ makes the simulated amplitude depart from the line as θ grows.
