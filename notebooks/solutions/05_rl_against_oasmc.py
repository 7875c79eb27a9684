# %% [markdown]
# # Lab 5: reinforcement learning against OASMC
#
# **Recap.** The envs' reward is r = −(eᵀQe + Ru²)·dt, the sampled LQR cost (eq. 19): an RL agent and
# LQR optimize the same objective, and a fall costs the remaining-horizon penalty (the terminal stage
# cost at full effort until the time limit), so falling is never cheaper than staying up. The project
# ships learned agents (PPO, SAC, TD3, and a robust PPO trained under domain randomization) as policy
# files that run in Rust without torch, and the benchmark `oasmc-bench` checks the paper's claims on
# its own rows: each verdict counts in how many settings of the parameters the paper does not print
# a claim holds.
#
# In this lab you score the shipped agents against the reference controllers, compute the benchmark's
# verdicts for the pendulum, and train a small PPO agent yourself.

# %%
import tempfile

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import oasmc_gym  # noqa: F401  (registers the env ids)
from oasmc_gym.agents import shipped_agents
from oasmc_gym.agents.evaluate import evaluate
from oasmc_gym.agents.train import load_sb3_policy, train  # needs the [rl] extra
from oasmc_gym.bench.claims import evaluate_claims
from oasmc_gym.bench.runner import Cell, run_cell
from oasmc_gym.bench.scenarios import load_suite
from oasmc_gym.control import LQR, OASMC, LearnedPolicy, ZeroInput

ENV_ID = "OasmcPendulum-v0"
SEEDS = list(range(20_000, 20_010))  # evaluation seeds, disjoint from the agents' training seeds
env = gym.make(ENV_ID)  # 100 Hz, 10 s
print("shipped policy files:", [p.name for p in shipped_agents()])

# %% [markdown]
# ## The shipped agents against the controllers
#
# `evaluate` runs each policy on the same seeded initial states and returns one result per episode
# (its cost −Σr, fall penalty included, and whether it terminated).

# %% tags=["figure"]
policies = {"zero input": ZeroInput.from_env(env), "LQR": LQR.from_env(env), "OASMC": OASMC.from_env(env)}
for path in shipped_agents():
    if path.stem.split("-", 1)[1] in (ENV_ID, ENV_ID + "-robust"):
        policies[path.stem.replace(f"-{ENV_ID}", "")] = LearnedPolicy.from_file(env, path)
costs = {name: np.array([r.cost for r in evaluate(pol, ENV_ID, SEEDS)]) for name, pol in policies.items()}
fig, ax = plt.subplots(figsize=(9, 3.8))
ax.boxplot(list(costs.values()), showmeans=True)
ax.set_xticks(range(1, len(costs) + 1), list(costs))
ax.set_yscale("log")
ax.set(ylabel="episode cost Σ(eᵀQe + Ru²)dt", title=f"{ENV_ID}, {len(SEEDS)} seeded episodes")
plt.setp(ax.get_xticklabels(), rotation=20, ha="right")
fig.tight_layout()
plt.show()
for name, c in costs.items():
    print(f"{name:12s} mean cost {c.mean():8.3f}")

# %% [markdown]
# ## The benchmark's verdicts on the pendulum
#
# The `paper` suite's `pendulum-settings` scenario sweeps the parameters the paper leaves out. Each
# point of the sweep is one scenario; `run_cell` runs one (scenario, controller, seed) episode and
# `evaluate_claims` turns the rows into verdicts: nothing is written by hand.

# %%
settings = [s for s in load_suite("paper").scenarios if s.base_name == "pendulum-settings"]
rows = [run_cell(Cell(sc, entry, seed)).row for sc in settings for entry in sc.controllers for seed in sc.seeds]
verdicts = evaluate_claims(rows, {"pendulum-settings": dict(settings[0].claims)})
print(f"{len(settings)} settings, {len(rows)} episodes")
for v in verdicts:
    print(f"{v.status:14s} {v.holds:2d}/{v.total}  {v.law or '-':9s} {v.claim}")

# %% [markdown]
# **Exercise 1.** Which claims hold for the corrected laws and not for the printed ones? Print, for one
# such claim, the first setting where the printed laws fail and the reason the verdict gives.

# %% tags=["solution"]
by = {(v.claim, v.law): v for v in verdicts}
differ = [
    c for (c, law), v in by.items() if law == "corrected" and (c, "paper") in by and v.holds > by[(c, "paper")].holds
]
print("better with the corrected laws:", differ)
if differ:
    label, ok, why = next(s for s in by[(differ[0], "paper")].settings if not s[1])
    print(f"{differ[0]!r} with the printed laws fails at {label}: {why}")

# %% [markdown]
# ## Train a small agent
#
# `oasmc_gym.agents.train.train` trains with the project's hyperparameters (the same function as
# `oasmc-bench train`); a few thousand steps take seconds and give an agent that has barely started
# to learn. Training needs the `[rl]` extra (stable-baselines3 and torch).

# %%
STEPS = 4_096
with tempfile.TemporaryDirectory() as tmp:
    result = train("ppo", ENV_ID, seed=0, total_timesteps=STEPS, out_dir=tmp, overrides={"eval.every": STEPS})
    tiny = load_sb3_policy("ppo", ENV_ID, result.out_dir / "best_model.zip")
tiny_cost = np.array([r.cost for r in evaluate(tiny, ENV_ID, SEEDS)])
print(f"tiny PPO ({result.total_timesteps} steps): mean cost {tiny_cost.mean():.3f}")

# %% [markdown]
# **Exercise 2.** Plot the episode costs of the tiny agent next to LQR, OASMC and the shipped PPO
# agent. How many times more than LQR does the tiny agent pay on average? (To see learning, train
# again with more steps after class: the shipped agents' records give the full commands.)

# %% tags=["solution", "figure"]
compare = {"tiny PPO": tiny_cost, "LQR": costs["LQR"], "OASMC": costs["OASMC"]}
if "ppo" in costs:
    compare["shipped PPO"] = costs["ppo"]
fig, ax = plt.subplots(figsize=(7, 3.8))
for j, (name, c) in enumerate(compare.items()):
    ax.plot(np.full(c.size, j) + np.linspace(-0.15, 0.15, c.size), c, "o", label=f"{name}: mean {c.mean():.3g}")
ax.set_xticks(range(len(compare)), list(compare))
ax.set_yscale("log")
ax.set(ylabel="episode cost")
ax.legend(fontsize=8)
plt.show()
print(f"the tiny agent pays {tiny_cost.mean() / costs['LQR'].mean():.1f} times LQR's mean cost")
