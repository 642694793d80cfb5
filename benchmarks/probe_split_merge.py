"""What a data-driven split is made of, term by term (docs/results-log.md, "Split-merge").

On a problem of `bench_npbrs.py` (``curriculum``: code-game-world, N = 1000, d = 880;
``paper``: four-rooms, N = 16, d = 104), from the chains' starting state (one global
skill), ``--proposals`` splits of the global skill with random anchors, each built as the
move builds it (`npbrs.bphmm.moves.split_merge`): the launch's centre m, a draw
w_b ~ N(m, s^2 I), the allocation and restricted modes. Printed per proposal: the
allocation term sum_l [log sum_c L_l(c) - log J_l] with w_b the draw and with w_b = m
(what the draw's noise costs), the IBP term, the proposal term log p0(w_b) - log q(w_b),
their total (log R but the slot choice), and how the steps that went to b split over the
true skills. Then ``--sweeps`` sweeps of 4 chains with split-merge on: splits and merges
proposed and accepted.

    python benchmarks/probe_split_merge.py --problem curriculum
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_npbrs import _problem  # noqa: E402
from npbrs.bphmm import NPBRSConfig, initial_state, prepare_data, sweep  # noqa: E402
from npbrs.bphmm.likelihood import reward_weights_log_prior, skill_tables  # noqa: E402
from npbrs.bphmm.state import MOVES  # noqa: E402

split_merge = importlib.import_module("npbrs.bphmm.moves.split_merge")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", choices=("paper", "curriculum"), default="curriculum")
    parser.add_argument("--proposals", type=int, default=4)
    parser.add_argument("--sweeps", type=int, default=50)
    args = parser.parse_args()

    domain, mdp, demos = _problem(args.problem, 0)
    config = NPBRSConfig(split_merge_per_sweep=4)
    data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
    state = initial_state(jax.random.key(2), data, config)
    truth = np.asarray(demos.true_modes)
    num_true = int(truth.max()) + 1
    print(
        f"{args.problem}: N = {data.num_trajectories}, d = {data.reward_features.shape[1]}, "
        f"s = {config.data_proposal_std}"
    )

    @jax.jit
    def terms(key):
        key_anchor, key_launch, key_noise, key_split = jax.random.split(key, 4)
        positions, steps, _ = split_merge._anchors(key_anchor, data)
        a, b = state.modes[data.free_rows[positions[0]], steps[0]], jnp.int32(1)
        merged, modes = state.features, state.modes  # one skill: always a split
        centre, values = split_merge._launch_centre(
            key_launch, state, data, config, merged, modes, a, b, positions, steps
        )
        born = centre + config.data_proposal_std * jax.random.normal(key_noise, centre.shape)
        out = {}
        for name, weights in (("draw", born), ("centre", centre)):
            column, _ = skill_tables(data, weights[None], config, values[:, None])
            table = state.log_policies.at[..., b].set(column[..., 0])
            passes = split_merge._restricted_passes(
                state, data, table, merged, modes, a, b, positions, steps
            )
            features, split_modes = split_merge._draw_split(
                key_split, passes, merged, modes, data, a, b
            )
            log_l, log_j = passes[:2]
            out[name] = (
                jnp.sum(
                    jnp.where(merged[data.free_rows, a], logsumexp(log_l, axis=0) - log_j, 0.0)
                ),
                split_merge._ibp_difference(features, merged, state, data, config),
                split_modes,
            )
        log_prior = reward_weights_log_prior(born, config.reward_prior_std)
        proposal = log_prior - split_merge.proposal_log_density(born, centre, config)
        return out, proposal

    for p in range(args.proposals):
        out, proposal = terms(jax.random.key(10 + p))
        allocation, ibp, modes = out["draw"]
        to_b = np.asarray(modes) == 1
        by_skill = [int(np.sum(to_b & (truth == k))) for k in range(num_true)]
        print(
            f"split {p}: allocation {float(allocation):.1f} (with w_b = m: "
            f"{float(out['centre'][0]):.1f}), IBP {float(ibp):.1f}, proposal "
            f"{float(proposal):.1f}, total {float(allocation + ibp + proposal):.1f}; steps "
            f"to b by true skill {by_skill}"
        )

    chains = 4
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (chains, *x.shape)), state)

    @jax.jit
    def run(keys, states):
        def one(key, state):
            def body(state, key):
                state, info = sweep(key, state, data, config)
                return state, (info.proposed, info.accepted)

            return jax.lax.scan(body, state, jax.random.split(key, args.sweeps))

        return jax.vmap(one)(keys, states)

    states, (proposed, accepted) = run(jax.random.split(jax.random.key(3), chains), states)
    proposed, accepted = (np.asarray(x).sum(axis=(0, 1)) for x in (proposed, accepted))
    counts = {
        m: f"{proposed[i]}/{accepted[i]}"
        for i, m in enumerate(MOVES)
        if m in ("birth", "death", "split", "merge")
    }
    k_plus = np.asarray(jnp.sum(jnp.any(states.features, axis=1), axis=1))
    print(
        f"{args.sweeps} sweeps of {chains} chains, proposed/accepted: {counts}; "
        f"K+ at the end {k_plus.tolist()}"
    )


if __name__ == "__main__":
    main()
