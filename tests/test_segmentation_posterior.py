"""The segmentation posterior's summaries, on hand-made draws with known answers."""

import numpy as np
import pytest

from npbrs.bphmm.segmentation_posterior import (
    cosegmentation,
    cosegmentation_rows,
    switch_probabilities,
)
from npbrs.errors import InputError

# 4 draws of 2 trajectories (lengths 4 and 3, then padding -1)
DRAWS = np.array(
    [
        [[0, 0, 1, 1], [2, 2, 2, -1]],
        [[3, 3, 3, 1], [2, 0, 0, -1]],
        [[1, 1, 0, 0], [4, 4, 4, -1]],
        [[0, 1, 1, 1], [1, 1, 1, -1]],
    ]
)
LENGTHS = np.array([4, 3])


def test_switch_probabilities_count_label_changes():
    p = switch_probabilities(DRAWS, LENGTHS)
    np.testing.assert_array_equal(p[0], [1 / 4, 2 / 4, 1 / 4])
    np.testing.assert_array_equal(p[1, :2], [1 / 4, 0.0])
    assert np.isnan(p[1, 2])  # past the length


def test_cosegmentation_counts_shared_labels():
    c = cosegmentation(DRAWS, LENGTHS, [0, 1])
    assert c.shape == (2, 4, 4)
    np.testing.assert_array_equal(np.diag(c[0]), 1.0)
    np.testing.assert_array_equal(c[0], c[0].T)
    assert c[0, 0, 3] == 0.0 and c[0, 1, 3] == 1 / 4 and c[0, 0, 1] == 3 / 4
    # neighbouring steps: the complement of the switch probability
    np.testing.assert_array_equal(np.diagonal(c[0], 1), 1 - switch_probabilities(DRAWS, LENGTHS)[0])
    assert np.isnan(c[1, 3]).all() and np.isnan(c[1, :, 3]).all()


def test_summaries_do_not_depend_on_labels():
    rng = np.random.default_rng(0)
    relabelled = DRAWS.copy()
    for d in range(len(DRAWS)):  # a different permutation of the labels in every draw
        permutation = rng.permutation(5)
        relabelled[d] = np.where(DRAWS[d] >= 0, permutation[np.maximum(DRAWS[d], 0)], -1)
    np.testing.assert_array_equal(
        switch_probabilities(relabelled, LENGTHS), switch_probabilities(DRAWS, LENGTHS)
    )
    np.testing.assert_array_equal(
        cosegmentation(relabelled, LENGTHS, [0, 1]), cosegmentation(DRAWS, LENGTHS, [0, 1])
    )


def test_rows_and_bad_input():
    np.testing.assert_array_equal(cosegmentation_rows([True, False, False, True, False], 2), [1, 2])
    with pytest.raises(InputError, match="at least one draw"):
        switch_probabilities(DRAWS[:0], LENGTHS)
    with pytest.raises(InputError, match=r"int\[D, N, T\]"):
        switch_probabilities(DRAWS[0], LENGTHS)
