"""NPBRS: the beta-process HMM with MaxEnt-IRL emissions (docs/design.md §7).

Modules: `hmm` (forward filtering, backward sampling, segment counts over padded
trajectories), `ibp` (the Indian-buffet feature prior on K_max slots and the prior ratios
of the feature moves), `state` (data, settings, chain state), `likelihood` (the terms of the
log joint, the per-trajectory log-likelihood), `model` (the NumPyro model in its observed
and predictive orders, simulation), `moves` (one module
per move), `sweep` (one sweep), `data` (inputs and the starting state), `kernel` (the
`numpyro.infer.MCMC` adapter), `chains` (vectorized chains in compiled blocks), `slots`
(growing K_max), `segment` (the user-facing run), `run` (its settings, warmup and sampling
phase), `result` (the `SegmentationResult` and its files), `segmentation_posterior` (switch
probabilities and co-segmentation from draws of z), `synthetic` (goal-skill
demonstrations).
"""

from npbrs.bphmm.data import initial_state, prepare_data
from npbrs.bphmm.hmm import (
    PADDING_STATE,
    FilterResult,
    PosteriorSample,
    SegmentCounts,
    backward_sample,
    ffbs,
    ffbs_batch,
    forward_filter,
    forward_filter_batch,
    segment_counts,
)
from npbrs.bphmm.ibp import (
    IndianBuffet,
    birth_log_prior_ratio,
    ibp_harmonic_sum,
    ibp_log_prob,
    ibp_truncated_log_normalizer,
    shared_flip_log_prior_ratio,
    unique_feature_rate,
)
from npbrs.bphmm.kernel import KernelState, NPBRSKernel, draw_fields, segments_per_trajectory
from npbrs.bphmm.likelihood import log_joint
from npbrs.bphmm.model import (
    Demonstrations,
    ModePosterior,
    ModeSequences,
    model_log_joint,
    npbrs_model,
    simulate,
)
from npbrs.bphmm.state import (
    MOVES,
    GammaPrior,
    MoveInfo,
    NPBRSConfig,
    NPBRSData,
    NPBRSState,
    SweepInfo,
)
from npbrs.bphmm.sweep import sweep

__all__ = [
    "MOVES",
    "GammaPrior",
    "KernelState",
    "MoveInfo",
    "Demonstrations",
    "ModePosterior",
    "ModeSequences",
    "NPBRSConfig",
    "NPBRSData",
    "NPBRSKernel",
    "NPBRSState",
    "SweepInfo",
    "draw_fields",
    "initial_state",
    "log_joint",
    "model_log_joint",
    "npbrs_model",
    "prepare_data",
    "segments_per_trajectory",
    "simulate",
    "sweep",
    "PADDING_STATE",
    "FilterResult",
    "PosteriorSample",
    "SegmentCounts",
    "backward_sample",
    "ffbs",
    "ffbs_batch",
    "forward_filter",
    "forward_filter_batch",
    "segment_counts",
    "IndianBuffet",
    "birth_log_prior_ratio",
    "ibp_harmonic_sum",
    "ibp_log_prob",
    "ibp_truncated_log_normalizer",
    "shared_flip_log_prior_ratio",
    "unique_feature_rate",
]
