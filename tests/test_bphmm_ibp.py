"""The slot-labelled Indian buffet prior: enumeration of every binary matrix, ratio identities.

Statistical tests: each χ² test rejects at p < 1e-3 (false-alarm rate 1e-3 under a correct
sampler); there are two, so the file's false-alarm budget is 2e-3. Seeds are fixed and
were not tuned.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import pytest
from numpyro.infer.util import log_density
from scipy import stats
from scipy.special import logsumexp

from npbrs.bphmm import (
    IndianBuffet,
    birth_log_prior_ratio,
    ibp_harmonic_sum,
    ibp_log_prob,
    ibp_truncated_log_normalizer,
    shared_flip_log_prior_ratio,
    unique_feature_rate,
)
from npbrs.errors import InputError

P_VALUE_THRESHOLD = 1e-3


def all_binary_matrices(num_rows, max_features):
    """int[2^(N·K), N, K]: every binary N × K matrix."""
    flat = np.array(list(itertools.product([0, 1], repeat=num_rows * max_features)))
    return flat.reshape(-1, num_rows, max_features)


def num_active(features):
    return (features.sum(axis=-2) > 0).sum(axis=-1)


def harmonic(concentration, num_rows):
    return sum(concentration / (concentration + n - 1) for n in range(1, num_rows + 1))


def pooled_chi_square_p_value(observed, expected_probabilities, minimum_expected=5.0):
    """χ² goodness-of-fit p-value; cells with expected count < 5 are pooled into one cell."""
    observed = np.asarray(observed, float)
    expected = np.asarray(expected_probabilities, float) * observed.sum()
    small = expected < minimum_expected
    observed_cells = np.append(observed[~small], observed[small].sum())
    expected_cells = np.append(expected[~small], expected[small].sum())
    keep = expected_cells > 0
    assert observed_cells[~keep].sum() == 0  # nothing drawn where the density is zero
    expected_cells = expected_cells[keep] * observed_cells.sum() / expected_cells[keep].sum()
    return stats.chisquare(observed_cells[keep], expected_cells).pvalue


@pytest.mark.exact
def test_design_check_needs_non_empty_rows_and_truncation():
    """docs/design.md §7: N=2, γ=c=1, K_max=3 and both rows non-empty gives P(K⁺=1,2,3) =
    0.2637, 0.4615, 0.2747, the sequential IBP's numbers conditioned on both rows non-empty
    and on K⁺ ≤ 3 (the enumeration over K_max = 3 slots imposes the latter)."""
    features = all_binary_matrices(2, 3)
    with jax.enable_x64(True):
        probabilities = np.exp(np.asarray(ibp_log_prob(features, 1.0, 1.0)))
    non_empty = (features.sum(axis=-1) > 0).all(axis=-1)
    k_plus = num_active(features)
    mass = np.array([probabilities[non_empty & (k_plus == k)].sum() for k in range(4)])
    conditional = mass / mass.sum()
    np.testing.assert_allclose(conditional[1:], [0.2637, 0.4615, 0.2747], atol=5e-5)
    assert conditional[0] == 0.0

    # The sequential IBP directly: customer 1 takes a ~ Poisson(1) dishes, customer 2 takes
    # each w.p. 1/2 and b ~ Poisson(1/2) new ones; condition on both rows non-empty, a+b ≤ 3.
    sequential = np.zeros(4)
    for a, b in itertools.product(range(4), range(4)):
        if 1 <= a and a + b <= 3:
            probability = stats.poisson.pmf(a, 1.0) * stats.poisson.pmf(b, 0.5)
            sequential[a + b] += probability * (1 - 0.5**a * (b == 0))
    np.testing.assert_allclose(conditional, sequential / sequential.sum(), rtol=1e-12)
    np.testing.assert_allclose(conditional[1:], np.array([24, 42, 25]) / 91, rtol=1e-12)

    # Without the non-empty condition it is Poisson(γH = 1.5) truncated to K⁺ ≤ 3.
    unconditional = np.array([probabilities[k_plus == k].sum() for k in range(4)])
    poisson = stats.poisson.pmf(np.arange(4), 1.5)
    np.testing.assert_allclose(unconditional / unconditional.sum(), poisson / poisson.sum())


@pytest.mark.exact
@pytest.mark.parametrize(
    ("num_rows", "max_features"), [(1, 1), (1, 4), (2, 2), (2, 4), (3, 3), (3, 4)]
)
@pytest.mark.parametrize(("mass", "concentration"), [(0.7, 0.5), (2.5, 3.0)])
def test_enumerated_mass_is_truncated_poisson(num_rows, max_features, mass, concentration):
    """Σ_F exp(log_prob(F)) = P(K⁺ ≤ K_max), and the mass of each K⁺ = k is Poisson(k; γH)."""
    features = all_binary_matrices(num_rows, max_features)
    with jax.enable_x64(True):
        log_probabilities = np.asarray(ibp_log_prob(features, mass, concentration))
        log_normalizer = float(
            ibp_truncated_log_normalizer(mass, concentration, num_rows, max_features)
        )
        distribution = IndianBuffet(mass, concentration, num_rows, max_features)
        np.testing.assert_allclose(distribution.log_prob(features), log_probabilities)
        np.testing.assert_allclose(distribution.truncated_log_normalizer(), log_normalizer)
        np.testing.assert_allclose(
            ibp_harmonic_sum(concentration, num_rows), harmonic(concentration, num_rows)
        )
    rate = mass * harmonic(concentration, num_rows)
    np.testing.assert_allclose(logsumexp(log_probabilities), log_normalizer, rtol=1e-12)
    np.testing.assert_allclose(
        log_normalizer, stats.poisson.logcdf(max_features, rate), rtol=1e-12, atol=1e-14
    )
    k_plus = num_active(features)
    for k in range(max_features + 1):
        np.testing.assert_allclose(
            logsumexp(log_probabilities[k_plus == k]), stats.poisson.logpmf(k, rate), rtol=1e-12
        )


@pytest.mark.exact
def test_sampler_matches_truncated_density_over_all_matrices():
    """χ² over all 64 binary 2 × 3 matrices against exp(log_prob − log Z), with truncation
    that matters (P(K⁺ > 3) ≈ 0.17). Threshold 1e-3; seed 0 and 100_000 draws not tuned."""
    mass, concentration, num_rows, max_features = 1.5, 0.7, 2, 3
    features = all_binary_matrices(num_rows, max_features)
    with jax.enable_x64(True):
        exact = np.exp(
            np.asarray(ibp_log_prob(features, mass, concentration))
            - float(ibp_truncated_log_normalizer(mass, concentration, num_rows, max_features))
        )
    assert stats.poisson.sf(max_features, mass * harmonic(concentration, num_rows)) > 0.1
    distribution = IndianBuffet(mass, concentration, num_rows, max_features)
    draws = jax.jit(lambda key: distribution.sample(key, (100_000,)))(jax.random.key(0))
    assert draws.dtype == jnp.bool_ and draws.shape == (100_000, num_rows, max_features)
    index = np.asarray(draws).reshape(-1, num_rows * max_features) @ (
        2 ** np.arange(num_rows * max_features - 1, -1, -1)
    )
    observed = np.bincount(index, minlength=features.shape[0])
    p_value = pooled_chi_square_p_value(observed, exact)
    assert p_value > P_VALUE_THRESHOLD, p_value


@pytest.mark.exact
def test_sampler_number_of_features_is_poisson():
    """K⁺ of draws vs Poisson(γH) with K_max generous (P(K⁺ > K_max) < 1e-12); χ² with
    pooled tails, threshold 1e-3; seed 1 and 20_000 draws not tuned."""
    mass, concentration, num_rows, max_features = 2.0, 1.5, 10, 40
    rate = mass * harmonic(concentration, num_rows)
    assert stats.poisson.sf(max_features, rate) < 1e-12
    draws = IndianBuffet(mass, concentration, num_rows, max_features).sample(
        jax.random.key(1), (20_000,)
    )
    k_plus = num_active(np.asarray(draws))
    observed = np.bincount(k_plus, minlength=max_features + 1)
    expected = stats.poisson.pmf(np.arange(max_features + 1), rate)
    p_value = pooled_chi_square_p_value(observed, expected / expected.sum())
    assert p_value > P_VALUE_THRESHOLD, p_value


@pytest.mark.exact
def test_sample_shapes_with_batched_parameters():
    distribution = IndianBuffet(jnp.array([0.5, 3.0]), 1.0, 3, 5)
    assert distribution.batch_shape == (2,) and distribution.event_shape == (3, 5)
    draws = distribution.sample(jax.random.key(2), (4,))
    assert draws.shape == (4, 2, 3, 5)
    assert distribution.log_prob(draws).shape == (4, 2)
    np.testing.assert_allclose(
        distribution.log_prob(draws)[:, 1], ibp_log_prob(draws[:, 1], 3.0, 1.0), rtol=1e-6
    )
    np.testing.assert_array_equal(draws, distribution.sample(jax.random.key(2), (4,)))


def random_matrices(seed, num_rows=6, max_features=8, count=5):
    rng = np.random.default_rng(seed)
    matrices = (rng.random((count, num_rows, max_features)) < 0.35).astype(int)
    matrices[:, :, -2:] = 0  # keep some free slots
    return matrices


@pytest.mark.exact
@pytest.mark.parametrize(("mass", "concentration"), [(1.0, 1.0), (3.0, 0.4)])
def test_shared_flip_ratio_is_log_prob_difference(mass, concentration):
    checked = 0
    with jax.enable_x64(True):
        for features in random_matrices(seed=3):
            num_rows, max_features = features.shape
            for i, k in itertools.product(range(num_rows), range(max_features)):
                count_others = features[:, k].sum() - features[i, k]
                if count_others == 0:
                    continue
                on, off = features.copy(), features.copy()
                on[i, k], off[i, k] = 1, 0
                difference = ibp_log_prob(on, mass, concentration) - ibp_log_prob(
                    off, mass, concentration
                )
                ratio = shared_flip_log_prior_ratio(count_others, concentration, num_rows)
                expected = math.log(count_others / (num_rows - 1 + concentration - count_others))
                np.testing.assert_allclose(ratio, expected, rtol=1e-12)
                np.testing.assert_allclose(difference, ratio, rtol=1e-10, atol=1e-12)
                checked += 1
    assert checked > 50


@pytest.mark.exact
@pytest.mark.parametrize(("mass", "concentration"), [(1.0, 1.0), (3.0, 0.4)])
def test_birth_and_death_ratios_are_log_prob_differences(mass, concentration):
    """Δ log p(F) of a unique birth into a free slot is log λ − log(K_max − K⁺); with the
    uniform slot choice and the uniform choice of the dying feature among the u + 1 unique
    ones, the prior × proposal part of the MH ratio is log λ − log(u + 1)."""
    checked = 0
    with jax.enable_x64(True):
        rate = float(unique_feature_rate(mass, concentration, 6))
        assert rate == pytest.approx(mass * concentration / (concentration + 5))
        for features in random_matrices(seed=4):
            num_rows, max_features = features.shape
            counts = features.sum(axis=0)
            k_plus = int((counts > 0).sum())
            log_prob_before = float(ibp_log_prob(features, mass, concentration))
            for i in range(num_rows):
                num_unique = int(((features[i] == 1) & (counts == 1)).sum())
                for k in np.flatnonzero(counts == 0):  # birth into each free slot
                    born = features.copy()
                    born[i, k] = 1
                    difference = float(ibp_log_prob(born, mass, concentration)) - log_prob_before
                    ratio = birth_log_prior_ratio(
                        k_plus, mass, concentration, num_rows, max_features
                    )
                    np.testing.assert_allclose(
                        ratio, math.log(rate) - math.log(max_features - k_plus), rtol=1e-12
                    )
                    np.testing.assert_allclose(difference, ratio, rtol=1e-10, atol=1e-12)
                    forward_slot = -math.log(max_features - k_plus)
                    reverse_choice = -math.log(num_unique + 1)
                    np.testing.assert_allclose(
                        difference + reverse_choice - forward_slot,
                        math.log(rate) - math.log(num_unique + 1),
                        rtol=1e-10,
                        atol=1e-12,
                    )
                    checked += 1
                for k in np.flatnonzero((features[i] == 1) & (counts == 1)):  # death
                    died = features.copy()
                    died[i, k] = 0
                    difference = float(ibp_log_prob(died, mass, concentration)) - log_prob_before
                    np.testing.assert_allclose(
                        difference,
                        -birth_log_prior_ratio(
                            k_plus - 1, mass, concentration, num_rows, max_features
                        ),
                        rtol=1e-10,
                        atol=1e-12,
                    )
                    checked += 1
    assert checked > 50


@pytest.mark.exact
def test_number_of_unique_features_of_a_row_is_truncated_poisson():
    """Given the other rows and row i's shared entries, u_i ~ Poisson(λ) on u ≤ #free slots."""
    mass, concentration = 2.0, 0.8
    others = np.array([[1, 1, 0, 0, 0, 0], [0, 1, 1, 0, 0, 0]])  # K⁺₀ = 3, 3 free slots
    shared_part = np.array([1, 0, 1, 0, 0, 0])
    free_slots = [3, 4, 5]
    mass_by_count = np.zeros(len(free_slots) + 1)
    with jax.enable_x64(True):
        for subset in itertools.product([0, 1], repeat=len(free_slots)):
            row = shared_part.copy()
            row[free_slots] = subset
            features = np.vstack([others, row])
            mass_by_count[sum(subset)] += np.exp(float(ibp_log_prob(features, mass, concentration)))
        rate = float(unique_feature_rate(mass, concentration, 3))
    poisson = stats.poisson.pmf(np.arange(len(free_slots) + 1), rate)
    np.testing.assert_allclose(
        mass_by_count / mass_by_count.sum(), poisson / poisson.sum(), rtol=1e-12
    )


@pytest.mark.exact
def test_numpyro_model_log_density_and_jit():
    features = all_binary_matrices(2, 3)[37]

    def model(mass):
        numpyro.sample("features", IndianBuffet(mass, 0.9, 2, 3), obs=features)

    log_joint, _ = log_density(model, (1.3,), {}, {})
    np.testing.assert_allclose(log_joint, ibp_log_prob(features, 1.3, 0.9), rtol=1e-6)
    traced = jax.jit(lambda mass: IndianBuffet(mass, 0.9, 2, 3).log_prob(features))(1.3)
    np.testing.assert_allclose(traced, log_joint, rtol=1e-6)
    with numpyro.handlers.seed(rng_seed=0):
        draw = numpyro.sample("features", IndianBuffet(1.3, 0.9, 2, 3))
    assert draw.shape == (2, 3) and draw.dtype == jnp.bool_
    flat, tree = jax.tree_util.tree_flatten(IndianBuffet(1.3, 0.9, 2, 3))
    rebuilt = jax.tree_util.tree_unflatten(tree, flat)
    assert rebuilt.event_shape == (2, 3) and rebuilt.num_rows == 2


@pytest.mark.exact
def test_bad_parameters_raise_input_error():
    with pytest.raises(InputError, match="mass must be positive"):
        IndianBuffet(-1.0, 1.0, 2, 3)
    with pytest.raises(InputError, match="concentration must be positive"):
        IndianBuffet(1.0, jnp.array([1.0, 0.0]), 2, 3)
    with pytest.raises(InputError, match="mass must be positive"):
        IndianBuffet(float("nan"), 1.0, 2, 3)
    with pytest.raises(InputError, match="num_rows must be an integer ≥ 1"):
        IndianBuffet(1.0, 1.0, 0, 3)
    with pytest.raises(InputError, match="max_features must be an integer ≥ 1"):
        IndianBuffet(1.0, 1.0, 2, 2.5)
    with pytest.raises(InputError, match="trailing shape"):
        IndianBuffet(1.0, 1.0, 2, 3).log_prob(np.zeros((3, 2)))
    with pytest.raises(InputError, match="features must have shape"):
        ibp_log_prob(np.zeros(3), 1.0, 1.0)
