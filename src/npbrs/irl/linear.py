"""Linear IRL (Ng & Russell 2000, section 3: finite state spaces) as one HiGHS linear program.

Given a deterministic policy pi on a `TabularMDP`, find a state reward R(s) under which pi
is optimal, choosing among all such rewards the one that makes pi's actions win by the
largest margins and is sparse:

    maximise   sum_{s live} min_{a != pi(s)} (P_pi(s) - P_a(s)) U  -  lambda ||R||_1
    subject to (P_pi(s) - P_a(s)) U >= 0    for every live s and a != pi(s),
               |R(s)| <= R_max,
    with       U = (I - gamma D P_pi)^{-1} R,

where "live" means non-terminal and D = diag(live). U(s) is the discounted return of
arriving in s and following pi from there; terminal states end the episode after their
reward. This is Ng & Russell's program with terminal rows removed from P_pi, and it uses the
same reward convention as `npbrs.irl.maxent` and value iteration on ``rewards[s, a, b] =
R(next_states[s, a, b])``: the greedy action in s maximises E[U(s') | s, a], so a reward
found here makes pi greedy-optimal for that value iteration with the same gamma.

Actions whose transition row equals pi(s)'s (e.g. two moves into the same corner walls)
are the same action for this purpose and are left out of the min, otherwise their zero
margin would make every such state's margin 0. The min is linearised with one variable per
state (u_s <= each margin), the L1 norm with one bound per state (|R_s| <= t_s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.optimize
import scipy.sparse
from numpy.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError

__all__ = [
    "LinearIRLConfig",
    "LinearIRLResult",
    "linear_irl",
    "l1_penalty_threshold",
    "dense_transitions",
]


@dataclass(frozen=True)
class LinearIRLConfig:
    """Settings of Linear IRL; defaults are the dissertation's (Appendix A).

    Attributes:
        discount: gamma in [0, 1).
        l1_penalty: lambda >= 0, the weight of ||R||_1.
        max_reward: R_max > 0, the bound on |R(s)|.
    """

    discount: float = 0.5
    l1_penalty: float = 10.0
    max_reward: float = 1.0

    def __post_init__(self):
        if not 0.0 <= float(self.discount) < 1.0:
            raise InputError(f"discount must lie in [0, 1), got {self.discount}")
        if not float(self.l1_penalty) >= 0.0 or not np.isfinite(self.l1_penalty):
            raise InputError(f"l1_penalty must be finite and >= 0, got {self.l1_penalty}")
        if not float(self.max_reward) > 0.0 or not np.isfinite(self.max_reward):
            raise InputError(f"max_reward must be positive and finite, got {self.max_reward}")


class LinearIRLResult(NamedTuple):
    """rewards: float[S]; margins: float[S] (u_s at the optimum, 0 at terminal states);
    objective: the maximised value; status: HiGHS's message."""

    rewards: np.ndarray
    margins: np.ndarray
    objective: float
    status: str


def dense_transitions(mdp: TabularMDP) -> np.ndarray:
    """float64[A, S, S]: P[a, s, s'] from the sparse branches of ``mdp``."""
    next_states = np.asarray(mdp.next_states)
    probs = np.asarray(mdp.next_probs, dtype=np.float64)
    num_states, num_actions, num_branches = next_states.shape
    dense = np.zeros((num_actions, num_states, num_states))
    rows = np.broadcast_to(np.arange(num_states)[:, None, None], next_states.shape)
    acts = np.broadcast_to(np.arange(num_actions)[None, :, None], next_states.shape)
    np.add.at(dense, (acts.ravel(), rows.ravel(), next_states.ravel()), probs.ravel())
    return dense


class _Program(NamedTuple):
    """The constraint rows shared by `linear_irl` and `l1_penalty_threshold`."""

    a_ub: scipy.sparse.csr_matrix  # rows over x = [R (S), u (S), t (S)]
    has_margin: np.ndarray  # bool[S]: u_s has at least one margin row
    num_states: int


def _program(mdp, policy, discount: float, equivalent_actions) -> _Program:
    if not isinstance(mdp, TabularMDP):
        raise InputError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    policy = np.asarray(policy)
    num_states, num_actions = mdp.num_states, mdp.num_actions
    if policy.shape != (num_states,) or not np.issubdtype(policy.dtype, np.integer):
        raise InputError(
            f"policy must be int[num_states={num_states}], got {policy.dtype}{list(policy.shape)}"
        )
    live = ~np.asarray(mdp.terminal)
    if policy[live].size and (policy[live].min() < 0 or policy[live].max() >= num_actions):
        raise InputError(f"policy actions must lie in [0, {num_actions})")
    if equivalent_actions is not None:
        equivalent_actions = np.asarray(equivalent_actions)
        if equivalent_actions.shape != (num_states, num_actions):
            raise InputError(
                f"equivalent_actions must be bool[{num_states}, {num_actions}], "
                f"got shape {equivalent_actions.shape}"
            )
        equivalent_actions = equivalent_actions.astype(bool)
    policy = np.where(live, policy, 0)
    transitions = dense_transitions(mdp)  # [A, S, S]
    policy_rows = transitions[policy, np.arange(num_states)]  # P_pi, [S, S]
    # U = M R with M = (I - gamma D P_pi)^{-1}.
    value_map = np.linalg.solve(
        np.eye(num_states) - discount * live[:, None] * policy_rows, np.eye(num_states)
    )
    # One row (P_pi(s) - P_a(s)) M per live state and alternative with a different row.
    differences = policy_rows[None, :, :] - transitions  # [A, S, S]
    distinct = np.any(np.abs(differences) > 1e-12, axis=2)  # [A, S]
    alt_action, alt_state = np.nonzero(distinct & live[None, :])
    margin_rows = scipy.sparse.csr_matrix(differences[alt_action, alt_state] @ value_map)
    num_rows = margin_rows.shape[0]
    if equivalent_actions is None:
        in_margin = np.ones(num_rows, bool)
    else:
        in_margin = ~equivalent_actions[alt_state, alt_action]
    pick_u = scipy.sparse.csr_matrix(
        (np.ones(int(in_margin.sum())), (np.flatnonzero(in_margin), alt_state[in_margin])),
        shape=(num_rows, num_states),
    )
    zeros_rows = scipy.sparse.csr_matrix((num_rows, num_states))
    identity = scipy.sparse.identity(num_states, format="csr")
    zeros_states = scipy.sparse.csr_matrix((num_states, num_states))
    a_ub = scipy.sparse.vstack(
        [
            scipy.sparse.hstack([-margin_rows, pick_u, zeros_rows]),  # u_s <= margin
            scipy.sparse.hstack([-margin_rows, zeros_rows, zeros_rows]),  # margin >= 0
            scipy.sparse.hstack([identity, zeros_states, -identity]),  # R <= t
            scipy.sparse.hstack([-identity, zeros_states, -identity]),  # -R <= t
        ],
        format="csr",
    )
    has_margin = np.zeros(num_states, bool)
    has_margin[alt_state[in_margin]] = True
    return _Program(a_ub, has_margin, num_states)


def _margin_bounds(program: _Program) -> list:
    # A state with no margin row (every other action equivalent) has margin 0.
    return [(None, None) if free else (0.0, 0.0) for free in program.has_margin]


def linear_irl(
    mdp: TabularMDP,
    policy: ArrayLike,
    config: LinearIRLConfig = LinearIRLConfig(),
    equivalent_actions: ArrayLike | None = None,
) -> LinearIRLResult:
    """Recover a state reward that makes the deterministic ``policy`` optimal.

    Args:
        mdp: dynamics and terminal set (its own rewards are not used).
        policy: int[S], the action pi(s) in every state (ignored at terminal states).
        config: gamma, lambda and R_max.
        equivalent_actions: optional bool[S, A], actions known to be as good as pi(s) (e.g.
            every action value iteration finds optimal, when pi broke a tie). pi(s) must
            still be at least as good as them, but they are left out of the margin, so the
            program does not invent a preference among equally good actions. ``None`` is
            Ng & Russell's program exactly.

    Returns:
        `LinearIRLResult` with rewards float[S]. For lambda at or above
        `l1_penalty_threshold` the unique optimum is R = 0.
    """
    program = _program(mdp, policy, config.discount, equivalent_actions)
    num_states = program.num_states
    # Variables x = [R (S), u (S), t (S)]; minimise -sum u + lambda sum t.
    cost = np.concatenate(
        [np.zeros(num_states), -np.ones(num_states), np.full(num_states, config.l1_penalty)]
    )
    r_max = config.max_reward
    bounds = [(-r_max, r_max)] * num_states + _margin_bounds(program) + [(0.0, None)] * num_states
    solution = scipy.optimize.linprog(
        cost, A_ub=program.a_ub, b_ub=np.zeros(program.a_ub.shape[0]), bounds=bounds,
        method="highs",
    )  # fmt: skip
    if solution.status != 0:
        raise InputError(f"the Linear IRL program could not be solved: {solution.message}")
    x = solution.x
    return LinearIRLResult(
        rewards=x[:num_states].copy(),
        margins=x[num_states : 2 * num_states].copy(),
        objective=float(-solution.fun),
        status=str(solution.message),
    )


def l1_penalty_threshold(
    mdp: TabularMDP,
    policy: ArrayLike,
    discount: float = 0.5,
    equivalent_actions: ArrayLike | None = None,
) -> float:
    """lambda*: the L1 penalty at and above which Linear IRL returns R = 0.

    Both terms of the objective are positively homogeneous in R, so a non-zero optimum
    exists exactly when some R has sum of margins > lambda ||R||_1, i.e. lambda < lambda* =
    max { sum_s u_s : ||R||_1 <= 1 } (the box |R| <= R_max plays no part). Just below
    lambda* the program returns its sparsest non-zero reward. ``policy`` int[S] and
    ``equivalent_actions`` bool[S, A] as in `linear_irl`.
    """
    LinearIRLConfig(discount=discount)  # validates the discount
    program = _program(mdp, policy, discount, equivalent_actions)
    num_states = program.num_states
    cost = np.concatenate([np.zeros(num_states), -np.ones(num_states), np.zeros(num_states)])
    budget = scipy.sparse.csr_matrix(
        np.concatenate([np.zeros(2 * num_states), np.ones(num_states)])[None, :]
    )
    a_ub = scipy.sparse.vstack([program.a_ub, budget], format="csr")
    b_ub = np.concatenate([np.zeros(program.a_ub.shape[0]), [1.0]])
    bounds = [(None, None)] * num_states + _margin_bounds(program) + [(0.0, None)] * num_states
    solution = scipy.optimize.linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if solution.status != 0:
        raise InputError(f"the L1-threshold program could not be solved: {solution.message}")
    return float(-solution.fun)
