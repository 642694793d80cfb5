"""R-hat and ESS of the run-until-converged rule (`npbrs.bphmm.convergence`)."""

import arviz as az
import numpy as np
import pytest

from npbrs.bphmm.convergence import (
    Convergence,
    bulk_ess,
    check_convergence_settings,
    convergence,
    rhat,
)
from npbrs.errors import InputError


def test_rhat_and_ess_are_arviz_where_it_defines_them():
    draws = np.random.default_rng(0).normal(size=(4, 200))
    assert rhat(draws) == pytest.approx(float(az.rhat(draws)))
    assert bulk_ess(draws) == pytest.approx(float(az.ess(draws, method="bulk")))


def test_a_value_constant_in_every_chain_agrees_and_constant_chains_apart_do_not():
    same = np.full((4, 50), 3.0)
    assert rhat(same) == 1.0 and bulk_ess(same) == 200
    apart = np.repeat(np.arange(4.0)[:, None], 50, axis=1)
    assert rhat(apart) == np.inf
    stuck = np.random.default_rng(1).normal(size=(4, 100))
    stuck[0] += 10.0  # one chain far from the others
    assert rhat(stuck) > 1.5


def test_passes_needs_both_r_hats_and_both_ess():
    rng = np.random.default_rng(2)
    good = convergence(
        {"log_joint": rng.normal(size=(4, 300)), "num_skills": rng.integers(2, 5, size=(4, 300))}
    )
    assert good.passes(1.05, 100)
    assert not good.passes(1.05, 10_000)  # ESS short
    bad = Convergence(good, rhat_num_skills=1.2)
    assert not bad.passes(1.05, 100)
    assert "R-hat log joint" in good.line()


@pytest.mark.parametrize(
    "until_rhat, max_sweeps, message",
    [
        (1.0, 100, r"until_rhat must be in \(1, 2\]"),
        (2.5, 100, r"until_rhat must be in \(1, 2\]"),
        (1.05, None, "needs max_sweeps"),
        (1.05, 0, "max_sweeps must be a positive integer"),
        (1.05, 20, "at least warmup \\+ samples"),
        (None, 100, "give until_rhat"),
    ],
)
def test_bad_convergence_settings_name_the_problem(until_rhat, max_sweeps, message):
    with pytest.raises(InputError, match=message):
        check_convergence_settings(until_rhat, max_sweeps, 100, 10, 20)
