"""Skills to options: one-class-SVM initiation and termination, the option library.

Modules: `representation` (what the SVMs see of a state), `segments` (a segmentation's
segments grouped by skill), `oneclass` (one-class SVM regions and graded membership),
`options_from_skills` (the build: settings, policies, the library), `competence` (where an
option works: initiation sets extended by exact success probabilities), `duplicates` (merging
options that behave the same from the same initiation set), `library` (`OptionLibrary`
and its JSON + npz file format), `execution` (exact outcomes of calling an option),
`figures` (options and segmented trajectories drawn on the map).
"""

from npbrs.skills.competence import extend_initiation, success_probability
from npbrs.skills.duplicates import duplicate_groups, merge_duplicates
from npbrs.skills.execution import (
    OptionOutcomes,
    initiation_starts,
    option_outcomes,
    state_starts,
)
from npbrs.skills.library import SCHEMA_VERSION, OptionLibrary
from npbrs.skills.oneclass import OneClassRegion, fit_region
from npbrs.skills.options_from_skills import (
    OptionBuild,
    OptionsConfig,
    build_options,
    greedy_policies,
)
from npbrs.skills.representation import DEFAULT_FLAG_SCALE, describe_inputs, svm_inputs
from npbrs.skills.segments import SkillSegments, skill_segments

__all__ = [
    "DEFAULT_FLAG_SCALE",
    "SCHEMA_VERSION",
    "OneClassRegion",
    "OptionBuild",
    "OptionLibrary",
    "OptionOutcomes",
    "OptionsConfig",
    "SkillSegments",
    "build_options",
    "describe_inputs",
    "duplicate_groups",
    "extend_initiation",
    "fit_region",
    "greedy_policies",
    "initiation_starts",
    "merge_duplicates",
    "option_outcomes",
    "skill_segments",
    "state_starts",
    "success_probability",
    "svm_inputs",
]
