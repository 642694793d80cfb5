"""The moves of one NPBRS sweep, one module each.

Every move is ``move(key, state, data, config) -> (state, info)``.

``info`` is ``(proposed, accepted)``, int32 counts. Every move leaves the NPBRS posterior
invariant; the F moves sum the modes out with the forward algorithm, so they must be (and
in `npbrs.bphmm.sweep` are) followed by a draw of the modes.
"""

from npbrs.bphmm.moves.birth_death import birth_death
from npbrs.bphmm.moves.flips import shared_feature_flips
from npbrs.bphmm.moves.hyperparameters import update_alpha, update_kappa, update_mass
from npbrs.bphmm.moves.modes import sample_modes
from npbrs.bphmm.moves.reward_proposal import proposal_log_density
from npbrs.bphmm.moves.rewards import reward_counts, update_rewards
from npbrs.bphmm.moves.split_merge import split_merge
from npbrs.bphmm.moves.transitions import sample_transition_weights

__all__ = [
    "birth_death",
    "proposal_log_density",
    "reward_counts",
    "sample_modes",
    "sample_transition_weights",
    "shared_feature_flips",
    "split_merge",
    "update_alpha",
    "update_kappa",
    "update_mass",
    "update_rewards",
]
