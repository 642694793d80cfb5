"""What a data-driven birth costs, and how often births are accepted (docs/results-log.md,
"What a data-driven birth costs").

On a problem of `bench_npbrs.py` (``curriculum``: code-game-world, N = 1000, d = 880;
``paper``: four-rooms, N = 16, d = 104), from the chains' starting state:

- the proposal term log p0(w*) - log q_i(w*) of 16 data-driven proposals, beside its
  mean under the data component, -KL(N(mu, s^2 I) || N(0, sigma^2 I)) without the |mu|^2
  term;
- the same term under a diagonal proposal (s_j = sigma on the features the window never
  visits), with each window's gain on its own trajectory and the IBP term of a birth;
- births and deaths proposed and accepted in ``--sweeps`` sweeps of 2 chains.

    python benchmarks/probe_births.py --problem curriculum
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_npbrs import _problem  # noqa: E402
from npbrs.bphmm import NPBRSConfig, NPBRSKernel, initial_state, prepare_data  # noqa: E402
from npbrs.bphmm.chains import init_chains, run_chains  # noqa: E402
from npbrs.bphmm.likelihood import reward_weights_log_prior, skill_tables  # noqa: E402
from npbrs.bphmm.state import MOVES  # noqa: E402

birth_death = importlib.import_module("npbrs.bphmm.moves.birth_death")
reward_proposal = importlib.import_module("npbrs.bphmm.moves.reward_proposal")
setup = importlib.import_module("npbrs.bphmm.data")

PROPOSALS = 16


def _rounded(values) -> str:
    return " ".join(f"{v:.1f}" for v in np.asarray(values))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", choices=("paper", "curriculum"), default="curriculum")
    parser.add_argument("--sweeps", type=int, default=40)
    args = parser.parse_args()

    domain, mdp, demos = _problem(args.problem, 0)
    config = NPBRSConfig()
    data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
    state = initial_state(jax.random.key(2), data, config)
    n, d = demos.trajectories.num_trajectories, data.reward_features.shape[1]
    s, sigma = config.data_proposal_std, config.reward_prior_std
    kl = 0.5 * d * (s**2 / sigma**2 - 1 + math.log(sigma**2 / s**2))
    ibp = float(
        birth_death.move_prior_terms(
            True, 1, 0, 1, state.mass, config.concentration, n, config.max_skills
        )
    )
    print(
        f"{args.problem}: N = {n}, d = {d}; -KL of the data component {-kl:.1f} nats; "
        f"IBP and move terms of a birth {ibp:.1f}"
    )

    # The sampler's own proposal, for the first proposers.
    proposers = data.free_rows[:PROPOSALS]
    sets = data.birth_sets[proposers]
    born, row = reward_proposal.draw_proposals(jax.random.key(5), data.birth_pool, sets, config)
    log_prior = jax.vmap(reward_weights_log_prior, in_axes=(0, None))
    terms = log_prior(born, sigma) - reward_proposal.pool_log_densities(
        born, data.birth_pool, sets, config
    )
    from_data = np.asarray(row) >= 0
    print(f"proposal terms, data component: {_rounded(terms[from_data])}")
    print(f"proposal terms, prior component: {_rounded(terms[~from_data])}")

    # A diagonal proposal around the same windows, proposed on each window's own trajectory.
    owners, starts, _ = setup._window_owners(
        jax.random.key(1), demos.trajectories, config, np.zeros(n, bool)
    )
    states = np.asarray(demos.trajectories.states)
    visited = np.zeros((len(owners), d), bool)
    for m, (owner, start) in enumerate(zip(owners, starts, strict=True)):
        visited[m, states[owner, start : start + config.data_window + 1]] = True
    stds = jnp.where(jnp.asarray(visited), s, sigma)
    key_window, key_noise = jax.random.split(jax.random.key(6))
    windows = jax.random.randint(key_window, (PROPOSALS,), 0, len(owners))
    diagonal = data.birth_pool[windows] + stds[windows] * jax.random.normal(
        key_noise, (PROPOSALS, d)
    )

    def log_q(w):
        gauss = jnp.sum(
            -0.5 * ((w[None] - data.birth_pool) / stds) ** 2
            - jnp.log(stds)
            - 0.5 * jnp.log(2 * jnp.pi),
            axis=1,
        )
        return jnp.logaddexp(
            reward_weights_log_prior(w, sigma), logsumexp(gauss) - jnp.log(len(owners))
        ) - jnp.log(2.0)

    diagonal_terms = log_prior(diagonal, sigma) - jax.vmap(log_q)(diagonal)
    columns, _ = skill_tables(data, diagonal, config)
    own = jnp.asarray(owners)[windows]
    current, births, _ = birth_death._candidate_marginals(
        state, data, own, columns, jnp.zeros(PROPOSALS, jnp.int32)
    )
    gains = births[:, 1] - current
    print(f"diagonal proposal: terms {_rounded(diagonal_terms)}")
    print(f"diagonal proposal: gain on the window's own trajectory {_rounded(gains)}")
    print(f"diagonal proposal: log ratios {_rounded(gains + diagonal_terms + ibp)}")

    # How often the sampler's births are accepted.
    kernel = NPBRSKernel(data, config, init_state=state, record_latents=False)
    run = run_chains(
        kernel, init_chains(kernel, jax.random.key(0), 2, 0), args.sweeps, block_size=args.sweeps
    )
    proposed, accepted = np.asarray(run.info.proposed), np.asarray(run.info.accepted)
    b, k = MOVES.index("birth"), MOVES.index("death")
    print(
        f"{args.sweeps} sweeps of 2 chains: births accepted {accepted[..., b].sum()} of "
        f"{proposed[..., b].sum()}, deaths {accepted[..., k].sum()} of "
        f"{proposed[..., k].sum()}; K+ at the end {run.draws['num_skills'][:, -1].tolist()}"
    )


if __name__ == "__main__":
    main()
