# %% [markdown]
# # Lab 1: the two plants, the disturbance, and why the cart-pole's disturbance is unmatched
#
# **Recap.** oasmc-gym simulates plants of the class ẋ = f(x) + g(x)u + e·d(t): a drift f, an input
# direction g and a disturbance d(t) that enters the *last* state equation (e = [0, …, 0, 1]ᵀ).
#
# * The **pendulum** (state [θ, θ̇], θ from the downward equilibrium): θ̈ = −(g/l) sin θ − b/(m l²) θ̇
#   + u/(m l²) + d(t), with d = 2 sin t. The input and the disturbance act on the same equation:
#   the disturbance is **matched** (e lies in the span of g), so an input can cancel it exactly.
# * The **cart-pole** (state [x, ẋ, θ, θ̇], θ = 0 upright): the force u moves the cart *and* the pole,
#   g(x) = [0, g₂, 0, g₄]ᵀ, while d = 0.2 sin t acts on θ̈ alone. e is *not* a multiple of g: the
#   disturbance is **unmatched**, and no input can cancel it in every coordinate at once.
#
# In this lab you build both envs, look at f, g and the linearization, simulate the unforced plants
# and check the matching condition numerically.

# %%
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym
from oasmc_gym.control import ZeroInput

pend = gym.make("OasmcPendulum-v0")
cart = gym.make("OasmcCartPole-v0")
for env in (pend, cart):
    u = env.unwrapped
    print(env.spec.id, u.state_names, "nominal", u.nominal_params, "dt", u.dt, "s, max input", u.max_input)
    print("   disturbance:", u.disturbance)

# %% [markdown]
# ## f, g and the linearization at the origin
#
# `env.unwrapped.f(x)`, `g(x)` and `linearize(x, u)` expose the nominal model the controllers are designed on.

# %%
for env in (pend, cart):
    u = env.unwrapped
    x0 = np.zeros(len(u.state_names))
    A, B = u.linearize(x0, 0.0)
    print(env.spec.id, "g(0) =", u.g(x0))
    print("A =\n", np.round(A, 4), "\neig(A) =", np.round(np.linalg.eigvals(A), 4))

# %% [markdown]
# The pendulum's eigenvalues have negative real parts (the downward equilibrium is stable); the
# cart-pole has one positive eigenvalue (the upright pole falls without control).
#
# ## The unforced plants under the disturbance
#
# `oasmc_gym.rollout` runs one closed-loop episode in Rust; with `ZeroInput` the input is 0.

# %% tags=["figure"]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
tp = oasmc_gym.rollout(pend, ZeroInput.from_env(pend), state=oasmc_gym.PAPER_PENDULUM_STATE)
axes[0].plot(tp.t, tp.x[:, 0], label="θ (rad)")
axes[0].plot(tp.t[:-1], tp.d, "--", label="d(t)")
axes[0].set(title="pendulum, u = 0", xlabel="t (s)")
axes[0].legend()
tc = oasmc_gym.rollout(cart, ZeroInput.from_env(cart), state=[0.0, 0.0, 0.05, 0.0])
axes[1].plot(tc.t, tc.x[:, 2], label="θ (rad)")
axes[1].set(title=f"cart-pole, u = 0: terminated at t = {tc.t[-1]:.2f} s", xlabel="t (s)")
axes[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Matched or unmatched?
#
# The disturbance is matched when e = g(x)·γ for some number γ, i.e. when the matrix [g(x), e] has
# rank 1. The helper below computes that rank at a state.


# %%
def matching_rank(env, x):
    """Rank of [g(x), e]: 1 when the disturbance direction e is in the span of g (matched), else 2."""
    u = env.unwrapped
    e = np.zeros(len(u.state_names))
    e[-1] = 1.0
    return int(np.linalg.matrix_rank(np.column_stack([u.g(np.asarray(x, dtype=float)), e])))


print("pendulum at 0:", matching_rank(pend, [0.0, 0.0]))

# %% [markdown]
# **Exercise 1.** Compute the matching rank of the cart-pole at the origin and at 20 random states of
# the box |x| ≤ 1, |θ| ≤ 0.5 (other coordinates ≤ 1). Is the disturbance ever matched?

# %% tags=["solution"]
rng = np.random.default_rng(0)
states = [np.zeros(4)] + [rng.uniform([-1, -1, -0.5, -1], [1, 1, 0.5, 1]) for _ in range(20)]
ranks = [matching_rank(cart, x) for x in states]
print("cart-pole ranks:", set(ranks))
assert set(ranks) == {2}  # never matched: g has a non-zero cart component

# %% [markdown]
# **Exercise 2.** The cart-pole's g(x) has a cart component g₂ and a pole component g₄. An input that
# cancels d in θ̈ must satisfy g₄ u = −d. Compute the cart acceleration this input causes, g₂·u, for
# d = 0.2 at the origin, and explain in one sentence why the cart then drifts away.

# %% tags=["solution"]
g0 = cart.unwrapped.g(np.zeros(4))
u_cancel = -0.2 / g0[3]
print(f"u = {u_cancel:.4f} N cancels d in θ̈, but accelerates the cart by {g0[1] * u_cancel:.4f} m/s²")
# A constant acceleration of the cart integrates twice: x grows like t², so exact cancellation of an
# unmatched disturbance trades a pole error for an unbounded cart error.
