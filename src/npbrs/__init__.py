"""npbrs: progressive skill extraction with a curriculum of tasks.

Subpackages, in dependency order: `npbrs.envs` (tabular environments and tasks),
`npbrs.rl` (planning, Q-learning, SMDP Q-learning over options), `npbrs.irl` (MaxEnt and
Linear IRL), `npbrs.bphmm` (NPBRS), `npbrs.skills` (options from skills),
`npbrs.curriculum` (Algorithm 4 and transfer metrics), `npbrs.experiments` (chapter 4).
"""

from npbrs.io import package_version

__version__ = package_version()
__all__ = ["__version__"]
