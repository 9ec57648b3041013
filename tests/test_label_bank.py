"""`label_bank`: the label shares of the nearest bank faces against a hand count, the bank's rows, and the
geometric mean of two distributions."""
from __future__ import annotations

import numpy as np

from sfcn_core import label_bank


def test_votes_of_the_nearest_bank_faces_against_a_hand_count():
    # bank faces on a line, labels 7 7 7 9 9; standardised by mean 1 and std 2 (distances halve, order stays)
    bank = np.array([[0.0], [1.0], [2.0], [10.0], [11.0]])
    labels = np.array([7, 7, 7, 9, 9])
    query = np.array([[1.2], [10.4], [5.9]])
    p = label_bank.probabilities(bank, labels, [7, 9], query, np.array([1.0]), np.array([2.0]), k=3)
    # 1.2: nearest 1, 2, 0 -> 3 x label 7; 10.4: 10, 11, 2 -> 7 once, 9 twice; 5.9: 2, 10, 1 -> 7 twice, 9 once
    votes = np.array([[3, 0], [1, 2], [2, 1]]) + label_bank.PRIOR
    np.testing.assert_allclose(p, votes / votes.sum(axis=1, keepdims=True))
    # a label the category does not list gets no vote; k larger than the bank is the whole bank
    p = label_bank.probabilities(bank, np.array([7, 7, 8, 9, 9]), [7, 9], query[:1], np.zeros(1), np.ones(1), k=50)
    np.testing.assert_allclose(p, [[(2 + 0.5) / 5, (2 + 0.5) / 5]])


def test_a_bank_keeps_labelled_faces_and_at_most_max_rows():
    features, labels = label_bank.build([np.arange(6.0).reshape(3, 2), np.ones((2, 2))], [np.array([0, -1, 1]),
                                                                                        np.array([1, 1])])
    np.testing.assert_array_equal(labels, [0, 1, 1, 1])
    np.testing.assert_array_equal(features, [[0, 1], [4, 5], [1, 1], [1, 1]])
    n = label_bank.MAX_ROWS + 1000
    big, big_labels = label_bank.build([np.arange(n, dtype=np.float32)[:, None]], [np.arange(n) % 3])
    assert big.shape == (label_bank.MAX_ROWS, 1) and np.all(np.diff(big[:, 0]) > 0)  # a sample, in order
    np.testing.assert_array_equal(big_labels, big[:, 0].astype(np.int64) % 3)
    again, _ = label_bank.build([np.arange(n, dtype=np.float32)[:, None]], [np.arange(n) % 3])
    np.testing.assert_array_equal(again, big)  # seeded


def test_combine_is_the_normalised_geometric_mean():
    a = np.array([[0.8, 0.2], [0.5, 0.5]])
    b = np.array([[0.2, 0.8], [0.9, 0.1]])
    m = np.sqrt(a * b)
    np.testing.assert_allclose(label_bank.combine(a, b), m / m.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(label_bank.combine(a, b)[0], [0.5, 0.5])
