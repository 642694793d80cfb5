# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Segmenting demonstrations into skills with NPBRS
#
# What this notebook shows: synthetic demonstrations with a known segmentation (the NPBRS
# paper's recovery protocol: three goal-directed skills in four-rooms), NPBRS on them with
# `npbrs.bphmm.segment.segment`, the chosen segmentation against the truth, and how to tell
# whether the MCMC run can be trusted: ArviZ trace and rank plots, the R-hat / ESS table,
# the acceptance rate of every move, and the Hamming distance to the truth.
#
# The default settings are the paper protocol (16 trajectories of 128 steps, 4 chains of
# 100 warmup + 200 kept sweeps): a few minutes on two CPU cores, about half of it compiling
# the sweep once. The small settings (`NPBRS_NOTEBOOK_SMALL=1`, for the test suite) run
# 2 short chains on less data; they show every step but are far from converged, so read
# their diagnostics as an example of what a failing check looks like.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # seeds the demonstrations (jax.random.key(SEED)) and NPBRS (RunSettings(seed=SEED))
SKILL_GOALS = [(1, 1), (11, 11), (1, 11)]  # one goal cell per true skill
GOAL_REWARD = 5.0
SWITCH_PROB = 0.02  # probability per step of switching to another skill
if SMALL:
    TRAJECTORIES, LENGTH = 8, 64
    CHAINS, WARMUP, SAMPLES = 2, 10, 10
else:
    TRAJECTORIES, LENGTH = 16, 128
    CHAINS, WARMUP, SAMPLES = 4, 100, 200

# %%
import warnings

import arviz as az
import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import display
from matplotlib import MatplotlibDeprecationWarning

from npbrs.bphmm import MOVES, NPBRSConfig
from npbrs.bphmm.segment import RunSettings, SegmentProblem, segment
from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.diagnostics import (
    ESS_MIN,
    RHAT_MAX,
    convergence_report,
    plot_traces,
    summary_table,
)
from npbrs.envs import free_running_mdp, make_four_rooms
from npbrs.plotting import draw_cell_values
from npbrs.skills.figures import draw_segmented_trajectory


# %% [markdown]
# ## Synthetic demonstrations
#
# Each skill is the Boltzmann policy (soft value iteration, discount 0.9, tau 1: the
# emission model NPBRS fits) of a reward of 5 on arriving at its goal cell. A trajectory
# starts in a random state with a random skill and switches to another skill with
# probability 0.02 per step. The skills run on `free_running_mdp(domain)`, the domain's
# dynamics without terminal states, so a skill keeps acting after reaching its goal.
# The command line does the same with goals drawn at random:
# `npbrs synth --env four-rooms --skills 3 --trajectories 16 --length 128 --out demos.json`.

# %%
domain = make_four_rooms()
skills_mdp = free_running_mdp(domain)
rewards = goal_rewards(domain.num_states, [domain.encode(c) for c in SKILL_GOALS], GOAL_REWARD)
synthetic = synthetic_demonstrations(
    jax.random.key(SEED), skills_mdp, rewards, TRAJECTORIES, LENGTH, SWITCH_PROB
)
demos, true_modes = synthetic.trajectories, np.asarray(synthetic.true_modes)
switches = int((np.diff(true_modes, axis=1) != 0).sum())
print(
    f"{demos.num_trajectories} trajectories x {demos.max_length} steps, "
    f"{switches} true skill switches"
)

# %% [markdown]
# ## NPBRS
#
# `segment` segments a `SegmentProblem` (demonstrations, the skills' MDP, reward features)
# and runs, as its `RunSettings` say, `num_chains` chains (vectorized with `jax.vmap`) from
# one starting state, a single skill fitted by MaxEnt IRL to all demonstrations, for
# `num_warmup` discarded and `num_samples` kept sweeps. A sweep updates the skill sets of the trajectories
# (shared-feature flips, then birth/death of skills used by one trajectory), the mode
# sequences (forward filtering, backward sampling), the skills' reward weights, the IBP
# mass, the transition hyperparameters alpha and kappa, and the transition weights.
# `reference_modes` (the truth here) only adds Hamming distances to the record.

# %%
config = NPBRSConfig()  # K_max = 10 skill slots, the model's priors, "map" reward steps
problem = SegmentProblem(demos, skills_mdp, domain.features, reference_modes=true_modes)
result = segment(
    problem,
    config,
    RunSettings(num_chains=CHAINS, num_samples=SAMPLES, num_warmup=WARMUP, seed=SEED),
)
print(
    f"{result.run['num_chains']} chains x ({result.run['num_warmup']} + "
    f"{result.run['num_samples']}) sweeps in {result.run['wall_seconds']:.1f} s "
    "(compilation included)"
)
print(
    f"chosen state: {result.num_skills} skills in slots {result.active_skills.tolist()}, "
    f"log joint {result.log_joint:.1f}, Hamming distance to the truth {result.hamming():.3f}"
)

# %% [markdown]
# ## The chosen segmentation
#
# NPBRS reports one state: of all kept draws of all chains, the one with the highest log
# joint (`result.features`, `result.modes`, `result.reward_weights`). Its labels are slot
# numbers, which have no relation to the true skill numbers; the Hamming distance aligns
# them first (the best one-to-one relabelling). `result.segments(i)` lists a trajectory's
# maximal runs as (skill slot, first step, last step + 1).


# %%
def runs(z):
    """(label, first, last + 1) of each maximal run of a mode sequence."""
    edges = np.flatnonzero(np.diff(z)) + 1
    starts, ends = np.r_[0, edges], np.r_[edges, len(z)]
    return [(int(z[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


for i in range(2):
    print(f"trajectory {i}\n  truth  {runs(true_modes[i])}\n  NPBRS  {result.segments(i)}")

shown = [0, 1, 2] if TRAJECTORIES >= 3 else list(range(TRAJECTORIES))
palette = plt.get_cmap("tab10")
fig, axes = plt.subplots(2, len(shown), figsize=(3.6 * len(shown), 7.2), squeeze=False)
for col, i in enumerate(shown):
    states = np.asarray(demos.states[i, : LENGTH + 1])
    draw_segmented_trajectory(
        axes[0, col],
        domain,
        states,
        true_modes[i],
        {k: palette(k) for k in range(len(SKILL_GOALS))},
        f"trajectory {i}: true skills",
    )
    draw_segmented_trajectory(
        axes[1, col],
        domain,
        states,
        result.modes[i, :LENGTH],
        {int(k): palette(3 + j) for j, k in enumerate(result.active_skills)},
        f"trajectory {i}: NPBRS slots",
    )
fig.tight_layout()
plt.show()

# %% [markdown]
# Each skill's reward weights (one per state with these one-hot features). With the
# default settings the three slots of the chosen state peak exactly at the three true goal
# cells (Hamming distance 0.05); the small run keeps a slot that rewards two goals at once
# and one that peaks elsewhere, which is what 20 sweeps can do.

# %%
active = result.active_skills
fig, axes = plt.subplots(1, len(active), figsize=(4.2 * len(active), 3.8), squeeze=False)
for ax, k in zip(axes[0], active, strict=True):
    weights = result.reward_weights[k]
    draw_cell_values(
        ax,
        domain,
        weights,
        cmap="viridis",
        title=f"slot {k}: max at {domain.decode(int(np.argmax(weights)))}",
    )
fig.tight_layout()
plt.show()
print("true goal cells:", SKILL_GOALS)

# %% [markdown]
# ## Is the run trustworthy? ArviZ diagnostics
#
# `result.to_inference_data()` is an `arviz.InferenceData` with one value per chain and
# kept sweep. Its posterior holds only **label-invariant** quantities: the log joint, K+
# (`num_skills`, the number of skills in use), skills and segments per trajectory, the
# Hamming distance to the reference, and the hyperparameters (IBP mass, alpha, kappa).
# Per-skill quantities such as "the reward of skill 2" are not traced on purpose: skill
# labels are exchangeable, so two chains (or one chain at two times) can hold the same
# skill under different slot numbers, and R-hat of a per-slot quantity would flag
# label switching, not a lack of convergence. The log joint recorded per draw is the
# collapsed score (transition weights integrated out, unused slots left out), the same
# score that picks the chosen state (see docs/decisions.md).

# %%
idata = result.to_inference_data()
print(idata.posterior)

# %% [markdown]
# **Trace plots.** Left, the distribution of each quantity per chain; right, its value
# along the sweeps. Converged chains overlap and wander over the same range ("hairy
# caterpillars"); a chain still climbing in log joint, or chains sitting at different
# levels, means the warmup was too short. `plot_traces` is the package's helper (it writes
# the `traces.png` of `npbrs segment`); `az.plot_trace` draws the same for any variables.

# %%
plot_traces(idata)  # with a path it writes the file instead, as `npbrs segment` does
plt.show()

with warnings.catch_warnings():
    # arviz 0.23 calls a matplotlib helper that matplotlib 3.11 deprecates; harmless.
    warnings.simplefilter("ignore", MatplotlibDeprecationWarning)
    az.plot_trace(idata, var_names=["hamming", "mass", "alpha", "kappa"], compact=False)
plt.gcf().tight_layout()
plt.show()

# %% [markdown]
# **Rank plots.** All draws of all chains are ranked together, and each chain's ranks are
# shown as a histogram. If the chains sample the same distribution every histogram is
# roughly uniform; a chain whose ranks pile up at one end sits higher or lower than the
# others. Rank plots stay readable for discrete quantities like K+, where trace plots are
# hard to judge.

# %%
az.plot_rank(idata, var_names=["log_joint", "num_skills", "alpha", "kappa"])
plt.gcf().tight_layout()
plt.show()

# %% [markdown]
# **The summary table** (`summary_table`, `arviz.summary` of the label-invariant scalars).
# `r_hat` compares the spread between chains with the spread within them (rank-normalised,
# split R-hat): near 1.00 the chains agree; above **1.05** they have not yet mixed into
# the same distribution, and means and intervals are not to be trusted. `ess_bulk` and
# `ess_tail` estimate how many independent draws the autocorrelated draws are worth, for
# the centre and for the tails; below **100** the Monte Carlo error of the mean
# (`mcse_mean`) and the 94% interval (`hdi_3%`, `hdi_97%`) are too noisy. R-hat is
# undefined (NaN) when a quantity never changed within the chains, e.g. K+ in a short run.
# `convergence_report` turns the table into the warnings `npbrs diagnose DIR` prints.

# %%
table = summary_table(idata)
display(table)
messages, numbers = convergence_report(idata)
print(f"checks: R-hat <= {RHAT_MAX}, bulk ESS >= {ESS_MIN}")
print("\n".join(f"- {m}" for m in messages) or "all checks pass")

# %% [markdown]
# What the default run (seed 0) gives: the log joint and K+ pass (R-hat 1.01 and 1.005,
# bulk ESS above 250), so the chains agree on how well the data are explained and on how
# many skills explain them. The Hamming distance does not (R-hat 1.23, ESS 13): each chain
# settles on its own placement of a few switch points and rarely moves them, a
# slow-mixing but small difference (0.04 to 0.07 between chains). alpha and kappa have
# ESS below 100, so their posterior means are rough. The small settings fail most checks.

# %% [markdown]
# **Acceptance rates per move** (`result.acceptance_rates()`; per draw in
# `idata.sample_stats` as `accept_rate_<move>`). The mode draw (`modes`), the transition
# weights (`transitions`) and the `"map"` reward steps (`rewards`) are always accepted:
# they are Gibbs draws or deterministic steps. The informative ones are Metropolis-Hastings
# moves:
#
# - `flip` (adding or removing a shared skill in a trajectory's skill set) and `birth` /
#   `death`: these change which skills exist. Low rates are normal once the skill sets
#   fit the data, since most proposals then make the fit worse; a rate of exactly 0 over a
#   long run means the skill sets never change, and K+ is then not being explored at all.
#   A death is proposed only for a skill that one trajectory alone uses, which is mostly a
#   skill just born there; in these runs every proposed death was accepted, so the rare
#   accepted births are taken back unless flips share the new skill with other
#   trajectories.
# - `alpha`, `kappa`: log-scale random walks; rates far below 0.1 or above 0.8 mean the
#   step size (`NPBRSConfig.hyper_step_size`) is too large or too small for this data.

# %%
rates = result.acceptance_rates()
proposed = result.proposed.sum(axis=(0, 1))
for k, move in enumerate(MOVES):
    per_chain = idata.sample_stats[f"accept_rate_{move}"].mean("draw").values
    print(
        f"{move:12s} rate {rates[move]:.3f} over {int(proposed[k]):6d} proposals; "
        f"per chain {np.round(per_chain, 3).tolist()}"
    )

# %% [markdown]
# **Hamming distance to the truth**, per kept draw: the fraction of steps whose skill
# differs from the true one after the best relabelling (`result.hamming_draws()`, also
# the `hamming` variable above). Only synthetic data has a truth; on real demonstrations
# the log joint and K+ are what one can check.

# %%
hamming = result.hamming_draws()
fig, ax = plt.subplots(figsize=(7, 3))
for c in range(hamming.shape[0]):
    ax.plot(hamming[c], label=f"chain {c}")
ax.axhline(result.hamming(), color="k", linestyle="--", label="chosen state")
ax.set_xlabel("kept sweep")
ax.set_ylabel("Hamming distance")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()
print(
    f"chosen state {result.hamming():.3f}; last kept draw per chain "
    f"{np.round(hamming[:, -1], 3).tolist()}"
)

# %% [markdown]
# ## The posterior over segmentations
#
# The chosen state is one segmentation; the kept draws hold many. Two summaries of them
# do not depend on the skill labels (`npbrs.bphmm.segmentation_posterior`):
#
# - `result.switch_probabilities[i, t]`: the posterior probability that trajectory i
#   switches skill between steps t and t + 1;
# - `result.cosegmentation[r]`: for a few trajectories (`result.cosegmentation_rows`), the
#   matrix P(z_t = z_u) that steps t and u belong to one skill.
#
# Both are also in `idata.segmentation` (and `posterior.nc`). `plot_change_points` draws
# the switch probabilities with the chosen state's switches (red) and the truth (dotted):
# where the actions near a boundary fit both skills, the posterior spreads the switch over
# neighbouring steps instead of committing to one. `result.switches(i)` lists the chosen
# state's switches with their probabilities, as `segments.json` does.

# %%
from npbrs.diagnostics import plot_change_points

plot_change_points(result, rows=shown)
plt.show()
print(result.switches(0))

truth = np.diff(true_modes, axis=1) != 0
p = result.switch_probabilities
print(
    f"true switches with P(switch) >= 0.5 at that step: {np.mean(p[truth] >= 0.5):.2f}; "
    f"non-switch steps with P(switch) < 0.1: {np.mean(p[~truth] < 0.1):.3f}"
)

fig, axes = plt.subplots(1, len(shown), figsize=(3.6 * len(shown), 3.4), squeeze=False)
for ax, i in zip(axes[0], shown, strict=True):
    row = int(np.flatnonzero(result.cosegmentation_rows == i)[0])
    ax.imshow(result.cosegmentation[row], vmin=0, vmax=1, cmap="Greys", origin="upper")
    ax.set_title(f"trajectory {i}: P(z_t = z_u)", fontsize=9)
    ax.set_xlabel("u")
    ax.set_ylabel("t")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Predictive fit: PSIS-LOO over trajectories
#
# Every draw also records each trajectory's log-likelihood log p(a_i | s_i, f_i, eta_i, w),
# its actions given its states with the modes summed out by the forward filter. It is the
# `log_likelihood` group of the InferenceData, so ArviZ's `loo`, `waic` and `compare` work
# on it (`npbrs compare` ranks inference settings by it). Leaving one trajectory out keeps
# its own skill set and switching weights as drawn with it (a conditional predictive; see
# `npbrs.diagnostics.predictive_fit`), and one trajectory carries 128 actions, so its
# removal moves the posterior far: expect Pareto k above 0.7 for many trajectories, which
# says the PSIS estimate of elpd is rough, not that the model is wrong.

# %%
with warnings.catch_warnings():
    warnings.simplefilter("ignore", UserWarning)  # ArviZ's Pareto k warning: shown below
    loo = az.loo(idata, pointwise=True)
print(loo)
