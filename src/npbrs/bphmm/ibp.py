"""The two-parameter Indian buffet process on a padded number of feature slots.

F is an N × K_max binary matrix (rows: trajectories, columns: skill slots); slot k is
*active* when m_k = Σ_i F_ik > 0, and K⁺ = #{k : m_k > 0}. The two-parameter IBP
(Ghahramani, Griffiths & Sollich 2007) with mass γ and concentration c gives a
left-ordered equivalence class [F] the probability

    P([F]) = (γc)^{K⁺} / ∏_h K_h! · exp(−γH) · ∏_{k active} Γ(m_k) Γ(N − m_k + c) / Γ(N + c),

H = Σ_{n=1..N} c / (c + n − 1), K_h the multiplicities of the distinct non-zero columns.
In the slot representation every injective placement of the K⁺ columns into the K_max slots
is equally likely; a class holds K_max! / ((K_max − K⁺)! ∏_h K_h!) slot-labelled matrices,
so (docs/design.md §7)

    log p(F) = K⁺ log(γc) − γH + Σ_{k active} [lgamma(m_k) + lgamma(N − m_k + c) − lgamma(N + c)]
               + lgamma(K_max − K⁺ + 1) − lgamma(K_max + 1).

**Truncation.** Summed over all 2^{N·K_max} matrices this gives P(K⁺ ≤ K_max) of the
untruncated IBP, not 1: K⁺ ~ Poisson(γH) (a sum of independent Poisson(γc/(c+n−1)) counts
of new dishes), so the exact normaliser of "the IBP restricted to K⁺ ≤ K_max" is

    Z(γ, c) = Σ_{k=0..K_max} Poisson(k; γH),     (``ibp_truncated_log_normalizer``)

and the exactly normalised truncated density is ``log_prob(F) − log Z``. ``log_prob`` and
``ibp_log_prob`` return the formula above *without* subtracting log Z, as docs/design.md §7 writes
it: log Z does not depend on F, so every ratio between matrices (all the sampler's moves for
fixed γ, c) is unaffected; it depends on γ and c, so a move on γ or c that uses
``log_prob`` targets the untruncated IBP, exact only while P(K⁺ > K_max) is negligible.
Verified by enumeration in ``tests/test_bphmm_ibp.py``: for (N, K_max) ∈ {1..3} × {1..4}
and several (γ, c), Σ_F exp(log_prob(F)) = Z, and moreover the mass of each K⁺ = k equals
Poisson(k; γH) exactly for every k ≤ K_max.

**The design check** (docs/design.md §7: N = 2, γ = c = 1, K_max = 3; P(K⁺ = 1, 2, 3) =
0.2637, 0.4615, 0.2747). Verified by enumerating all 64 binary 2 × 3 matrices: the numbers
are reproduced by ``log_prob`` when one conditions on *both rows being non-empty*; conditioning on
K⁺ ≤ K_max = 3 is implied by the enumeration (and needed: the numbers sum to 1 over
K⁺ ∈ {1, 2, 3}). They equal the sequential IBP's (customer 1 takes Poisson(1) dishes,
customer 2 each of them w.p. 1/2 and Poisson(1/2) new ones) P(K⁺ = k | both rows
non-empty, K⁺ ≤ 3) = (1/2, 7/8, 25/48) / (91/48) = 24/91, 42/91, 25/91. Without the
non-empty condition the same enumeration gives Poisson(γH = 1.5) truncated to K⁺ ≤ 3:
0.2388, 0.3582, 0.2687, 0.1343 for K⁺ = 0, 1, 2, 3.

**Prior ratios for the sampler's moves** (exact identities between ``log_prob`` values,
tested on random matrices; λ = γc / (c + N − 1) is ``unique_feature_rate``):

- *Shared flip.* For f_ik with m_{−i,k} = m ≥ 1 (the column is used by another row, so
  K⁺ does not change): log p(F with f_ik = 1) − log p(F with f_ik = 0)
  = log m − log(N − 1 + c − m)  (``shared_flip_log_prior_ratio``); the 1 → 0 flip is the
  negative.
- *Birth* of a feature unique to row i into a free slot k (m_k = 0 before, K⁺ active
  slots before): log p(F + e_ik) − log p(F) = log λ − log(K_max − K⁺)
  (``birth_log_prior_ratio``). *Death* of a unique feature (m_k = 1, K⁺ active before):
  the negative of ``birth_log_prior_ratio`` at K⁺ − 1, i.e. log(K_max − K⁺ + 1) − log λ.
- *Birth/death MH.* Choose birth w.p. p_birth(u) and one of the K_max − K⁺ free slots
  uniformly; the reverse death is chosen w.p. p_death(u + 1) and one of the u + 1 unique
  features of row i after the birth uniformly. The prior-and-slot part of the acceptance
  ratio is
      [log p(F') − log p(F)] + log(1/(u + 1)) − log(1/(K_max − K⁺))
      = log λ − log(u + 1)   (+ log p_death(u + 1) − log p_birth(u)):
  the free-slot count cancels exactly against the slot factor of log p(F); only
  1/(u + 1) remains. Note that Δ log p(F) itself is *not* log λ − log(u + 1).
- *Unique-feature count.* Given the other rows and row i's shared entries, with K⁺₀ active
  slots when row i has no unique feature, a particular set of u unique slots has prior mass
  ∝ λ^u (K_max − K⁺₀ − u)! / (K_max − K⁺₀)!, and the C(K_max − K⁺₀, u) sets together
  ∝ λ^u / u!: the number of unique features of a row is Poisson(λ) truncated to
  u ≤ K_max − K⁺₀ (tested by enumeration).

**Sampling.** ``IndianBuffet.sample`` draws *exactly* from the truncated IBP (the IBP
conditioned on K⁺ ≤ K_max — what rejection of K⁺ > K_max would give, without a rejection
loop): in the sequential two-parameter IBP, customer n's new-dish count is
Poisson(γc/(c + n − 1)), independent of everything else, so conditioning on K⁺ ≤ K_max only
changes those counts to K⁺ ~ Poisson(γH) truncated to {0, …, K_max} and the owners of the
K⁺ dishes i.i.d. Categorical(c/(c + n − 1) / H). Then customers n = 1..N take each existing
dish k w.p. m_k/(n − 1 + c), and the columns are placed in uniformly random slots. The
result is exchangeable over slots and has the IBP's class probabilities, hence the
slot-labelled density exp(log_prob(F) − log Z) (tested against enumeration by χ²). The
draws are driven by one block of uniforms in the parameters' float dtype, so they are exact
up to that resolution (2⁻²⁴ in float32).
"""

from __future__ import annotations

import functools
import math
import operator

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln, logsumexp
from jax.typing import ArrayLike
from numpyro.distributions import Distribution, constraints
from numpyro.distributions.util import validate_sample

from npbrs.errors import InputError

__all__ = [
    "IndianBuffet",
    "ibp_log_prob",
    "ibp_truncated_log_normalizer",
    "ibp_harmonic_sum",
    "unique_feature_rate",
    "shared_flip_log_prior_ratio",
    "birth_log_prior_ratio",
]


def _check_positive(name: str, value) -> None:
    """Raise ``InputError`` if a concrete ``value`` has a non-positive or non-finite entry.

    Traced values (inside ``jit``/``vmap``) cannot be inspected and are passed through.
    """
    try:
        array = np.asarray(value, dtype=float)
    except jax.errors.TracerArrayConversionError:
        return
    except (TypeError, ValueError) as error:
        raise InputError(f"{name} must be a positive number, got {value!r}") from error
    if not np.all(np.isfinite(array) & (array > 0)):
        raise InputError(f"{name} must be positive and finite, got {value!r}")


def _check_count(name: str, value, minimum: int) -> int:
    try:
        count = operator.index(value)
    except TypeError as error:
        raise InputError(f"{name} must be an integer ≥ {minimum}, got {value!r}") from error
    if count < minimum:
        raise InputError(f"{name} must be an integer ≥ {minimum}, got {count}")
    return count


def _float(*values):
    return jnp.result_type(*values, float)


def ibp_harmonic_sum(
    concentration: ArrayLike, num_rows: ArrayLike, max_rows: int | None = None
) -> jax.Array:
    """H = Σ_{n=1..N} c / (c + n − 1): E[K⁺] = γH; the rate term of γ's Gamma Gibbs update.

    Args:
        concentration: float[...] — c > 0.
        num_rows: N: a static int, or a traced one with ``max_rows`` (static) >= N.

    Returns:
        float[...].
    """
    concentration = jnp.asarray(concentration, _float(concentration))
    length = num_rows if max_rows is None else max_rows
    customers = jnp.arange(length, dtype=concentration.dtype)
    terms = concentration[..., None] / (concentration[..., None] + customers)
    if max_rows is not None:
        terms = jnp.where(jnp.arange(length) < num_rows, terms, 0.0)
    return jnp.sum(terms, axis=-1)


@jax.jit
def ibp_log_prob(
    features: ArrayLike,
    mass: ArrayLike,
    concentration: ArrayLike,
    num_rows: ArrayLike | None = None,
) -> jax.Array:
    """Slot-labelled two-parameter IBP log density (docs/design.md §7; unnormalised if truncated).

    log p(F) = K⁺ log(γc) − γH + Σ_{k: m_k>0} [lgamma(m_k) + lgamma(N − m_k + c) − lgamma(N + c)]
               + lgamma(K_max − K⁺ + 1) − lgamma(K_max + 1).

    Summed over all binary matrices this is P(K⁺ ≤ K_max) = exp(``ibp_truncated_log_normalizer``);
    subtract that for the exactly normalised truncated density. Jit-able; K_max is taken
    from the shape of ``features``, and so is N unless ``num_rows`` is given.

    Args:
        features: bool/int/float[..., N, K_max] — a binary matrix (entries 0/1).
        mass: float[...] — γ > 0, broadcast against the leading dimensions of ``features``.
        concentration: float[...] — c > 0, likewise.
        num_rows: N, if the matrix has more rows than that (padding rows, all 0, that are
            not customers of the buffet); int, possibly traced.

    Returns:
        float[...] — log p(F).
    """
    features = jnp.asarray(features)
    if features.ndim < 2:
        raise InputError(f"features must have shape [..., N, K_max], got {features.shape}")
    max_rows, max_features = features.shape[-2:]
    num_rows = max_rows if num_rows is None else num_rows
    dtype = _float(mass, concentration)
    mass = jnp.asarray(mass, dtype)
    concentration = jnp.asarray(concentration, dtype)
    counts = jnp.sum(features.astype(dtype), axis=-2)  # m_k, [..., K_max]
    is_active = counts > 0
    num_active = jnp.sum(is_active, axis=-1).astype(dtype)  # K⁺
    c = concentration[..., None]
    safe_counts = jnp.where(is_active, counts, 1.0)
    column_terms = (
        gammaln(safe_counts) + gammaln(num_rows - safe_counts + c) - gammaln(num_rows + c)
    )
    column_sum = jnp.sum(jnp.where(is_active, column_terms, 0.0), axis=-1)
    return (
        num_active * jnp.log(mass * concentration)
        - mass * ibp_harmonic_sum(concentration, num_rows, max_rows)
        + column_sum
        + gammaln(max_features - num_active + 1.0)
        - gammaln(jnp.asarray(max_features + 1.0, dtype))  # not float64 under x64
    )


@functools.partial(jax.jit, static_argnames=("num_rows", "max_features"))
def ibp_truncated_log_normalizer(
    mass: ArrayLike, concentration: ArrayLike, num_rows: int, max_features: int
) -> jax.Array:
    """log Z = log P(K⁺ ≤ K_max) = log Σ_{k=0..K_max} Poisson(k; γH): the total of ``ibp_log_prob``.

    Args:
        mass: float[...] — γ > 0.
        concentration: float[...] — c > 0.
        num_rows: N (static).
        max_features: K_max (static).

    Returns:
        float[...] — ≤ 0, and → 0 when the truncation is negligible.
    """
    dtype = _float(mass, concentration)
    rate = jnp.asarray(mass, dtype) * ibp_harmonic_sum(concentration, num_rows)
    k = jnp.arange(max_features + 1, dtype=dtype)
    log_pmf = k * jnp.log(rate)[..., None] - rate[..., None] - gammaln(k + 1.0)
    return logsumexp(log_pmf, axis=-1)


def unique_feature_rate(
    mass: ArrayLike, concentration: ArrayLike, num_rows: ArrayLike
) -> jax.Array:
    """λ = γc / (c + N − 1): the Poisson rate of the number of features unique to one row
    (``mass``, ``concentration`` float[...], broadcast together)."""
    dtype = _float(mass, concentration)
    concentration = jnp.asarray(concentration, dtype)
    return jnp.asarray(mass, dtype) * concentration / (concentration + num_rows - 1)


def shared_flip_log_prior_ratio(
    count_others: ArrayLike, concentration: ArrayLike, num_rows: ArrayLike
) -> jax.Array:
    """log p(f_ik = 1 | F_{−i,k}) − log p(f_ik = 0 | F_{−i,k}) = log(m / (N − 1 + c − m)).

    Exactly ``ibp_log_prob`` after minus before the 0 → 1 flip of a *shared* feature; the
    1 → 0 flip is the negative. Only valid for m = m_{−i,k} ≥ 1 (for m = 0 the flip is a
    birth/death, see ``birth_log_prior_ratio``); m = 0 returns −inf.

    Args:
        count_others: int/float[...] — m_{−i,k}, the number of *other* rows using slot k.
        concentration: float[...] — c > 0.
        num_rows: N.

    Returns:
        float[...].
    """
    dtype = _float(concentration)
    count_others = jnp.asarray(count_others, dtype)
    return jnp.log(count_others) - jnp.log(
        num_rows - 1 + jnp.asarray(concentration, dtype) - count_others
    )


def birth_log_prior_ratio(
    num_active: ArrayLike,
    mass: ArrayLike,
    concentration: ArrayLike,
    num_rows: ArrayLike,
    max_features: int,
) -> jax.Array:
    """Δ log p(F) for a new feature unique to one row placed in one free slot.

    log p(F + e_ik) − log p(F) = log λ − log(K_max − K⁺), K⁺ the active slots of F *before*
    the birth (so K_max − K⁺ ≥ 1 free slots). The death of a unique feature from a matrix
    with K⁺ active slots has Δ log p(F) = −birth_log_prior_ratio(K⁺ − 1, …). With a uniform
    choice of the free slot and of the dying feature, the birth's prior × proposal factor is
    this + log(K_max − K⁺) − log(u + 1) = log λ − log(u + 1), u the row's unique features
    before the birth.

    Args:
        num_active: int/float[...] — K⁺ before the birth, 0 ≤ K⁺ < K_max.
        mass: float[...] — γ > 0.
        concentration: float[...] — c > 0.
        num_rows: N.
        max_features: K_max.

    Returns:
        float[...].
    """
    dtype = _float(mass, concentration)
    num_free = max_features - jnp.asarray(num_active, dtype)
    return jnp.log(unique_feature_rate(mass, concentration, num_rows)) - jnp.log(num_free)


def _inverse_cdf(probabilities, uniforms):
    """Categorical draws by inversion: #{j < J−1 : P(X ≤ j) ≤ u} for probabilities [J]."""
    cumulative = jnp.cumsum(probabilities)[:-1]
    return jnp.sum(cumulative <= uniforms[..., None], axis=-1)


def _uniform_permutation(uniforms):
    """Fisher–Yates shuffle of range(K) driven by uniforms [K]: int32[K]."""
    size = uniforms.shape[0]

    def swap(permutation, j):
        other = jnp.minimum(jnp.floor(uniforms[j] * (j + 1)).astype(jnp.int32), j)
        value_j, value_other = permutation[j], permutation[other]
        return permutation.at[j].set(value_other).at[other].set(value_j), None

    permutation, _ = jax.lax.scan(swap, jnp.arange(size), jnp.arange(size - 1, 0, -1))
    return permutation


def _sample_one(key, mass, concentration, num_rows: int, max_features: int):
    """One exact draw of the truncated slot-labelled IBP for scalar γ, c: bool[N, K_max].

    All randomness comes from one block of uniforms (one PRNG call compiles much faster
    than several on CPU); categorical draws are by inversion, the slot placement is a
    Fisher–Yates shuffle.
    """
    dtype = _float(mass, concentration)
    uniforms = jax.random.uniform(key, (max_features * (num_rows + 2) + 1,), dtype)
    uniform_count = uniforms[0]
    uniform_owners = uniforms[1 : 1 + max_features]
    uniform_slots = uniforms[1 + max_features : 1 + 2 * max_features]
    uniform_takes = uniforms[1 + 2 * max_features :].reshape(num_rows, max_features)
    customers = jnp.arange(num_rows, dtype=dtype)  # n − 1 for customers n = 1..N
    new_dish_rates = mass * concentration / (concentration + customers)
    total_rate = jnp.sum(new_dish_rates)
    # K⁺ ~ Poisson(γH) truncated to {0, ..., K_max}.
    k = jnp.arange(max_features + 1, dtype=dtype)
    count_probabilities = jax.nn.softmax(k * jnp.log(total_rate) - gammaln(k + 1.0))
    num_features = _inverse_cdf(count_probabilities, uniform_count)
    # Given K⁺, the new-dish counts are Multinomial(K⁺, rates / total): i.i.d. owners.
    owners = _inverse_cdf(new_dish_rates / total_rate, uniform_owners)
    is_dish = jnp.arange(max_features) < num_features

    def customer(counts, inputs):
        row, uniform_row = inputs
        takes_existing = (owners < row) & (uniform_row * (row + concentration) < counts)
        entries = is_dish & ((owners == row) | takes_existing)
        return counts + entries, entries

    rows = (jnp.arange(num_rows), uniform_takes)
    _, features = jax.lax.scan(customer, jnp.zeros(max_features, dtype), rows)
    return features[:, _uniform_permutation(uniform_slots)]


@functools.partial(jax.jit, static_argnames=("num_rows", "max_features"))
def _sample_many(keys, mass, concentration, num_rows: int, max_features: int):
    """``_sample_one`` over keys [S], mass [S], concentration [S]: bool[S, N, K_max]."""

    def one(key, mass_one, concentration_one):
        return _sample_one(key, mass_one, concentration_one, num_rows, max_features)

    return jax.vmap(one)(keys, mass, concentration)


class IndianBuffet(Distribution):
    """Two-parameter IBP over binary matrices F [N, K_max], restricted to K⁺ ≤ K_max.

    ``log_prob`` is docs/design.md §7's slot-labelled density (``ibp_log_prob``), unnormalised under
    the truncation: subtract ``truncated_log_normalizer()`` for the exactly normalised
    truncated density (see the module docstring). ``sample`` draws exactly from the
    normalised truncated density (no rejection). Parameters may carry a batch shape;
    concrete parameters are validated (``InputError``), traced ones cannot be.

    Args:
        mass: float[...] — γ > 0.
        concentration: float[...] — c > 0.
        num_rows: N ≥ 1 (static).
        max_features: K_max ≥ 1 (static).
        validate_args: NumPyro's argument/support validation.

    Shapes: batch_shape = broadcast(mass, concentration); event_shape = (N, K_max); samples
    are bool.
    """

    arg_constraints = {"mass": constraints.positive, "concentration": constraints.positive}
    support = constraints.independent(constraints.boolean, 2)
    pytree_data_fields = ("mass", "concentration")
    pytree_aux_fields = ("num_rows", "max_features")

    def __init__(
        self,
        mass: ArrayLike,
        concentration: ArrayLike,
        num_rows: int,
        max_features: int,
        *,
        validate_args: bool | None = None,
    ):
        _check_positive("mass", mass)
        _check_positive("concentration", concentration)
        self.num_rows = _check_count("num_rows", num_rows, 1)
        self.max_features = _check_count("max_features", max_features, 1)
        dtype = _float(mass, concentration)
        self.mass = jnp.asarray(mass, dtype)
        self.concentration = jnp.asarray(concentration, dtype)
        batch_shape = jax.lax.broadcast_shapes(jnp.shape(mass), jnp.shape(concentration))
        super().__init__(
            batch_shape=batch_shape,
            event_shape=(self.num_rows, self.max_features),
            validate_args=validate_args,
        )

    @validate_sample
    def log_prob(self, value: ArrayLike) -> jax.Array:
        """Unnormalised (under truncation) log p(F); float[sample_shape + batch_shape] of
        ``value`` bool[sample_shape + batch_shape + (N, K_max)]."""
        value = jnp.asarray(value)
        if value.shape[-2:] != self.event_shape:
            raise InputError(
                f"value must have trailing shape {self.event_shape} (num_rows, max_features), "
                f"got {value.shape}"
            )
        return ibp_log_prob(value, self.mass, self.concentration)

    def truncated_log_normalizer(self):
        """log P(K⁺ ≤ K_max) under the untruncated IBP; float[batch_shape]."""
        return ibp_truncated_log_normalizer(
            self.mass, self.concentration, self.num_rows, self.max_features
        )

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """Exact draws of the truncated IBP: bool[sample_shape + batch_shape + (N, K_max)]."""
        shape = tuple(sample_shape) + self.batch_shape
        size = math.prod(shape)
        mass = jnp.broadcast_to(self.mass, shape).reshape(size)
        concentration = jnp.broadcast_to(self.concentration, shape).reshape(size)
        keys = jax.random.split(key, size)
        draws = _sample_many(keys, mass, concentration, self.num_rows, self.max_features)
        return draws.reshape(shape + self.event_shape)
