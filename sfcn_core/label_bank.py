"""Label transfer for a category learnt from a few shapes: the per-face network inputs of its corrected
shapes with their labels (a "bank"), kept in the model file with the category's new head; a mesh of the
category takes, beside the head's probabilities, the label shares of each face's nearest faces in the bank,
and the two are combined.

Why: a head trained on five shapes is the PSB-trained trunk read out by a few layers, and it is least sure
where the trunk's features do not separate the new parts; the inputs themselves (geodesic distances, shape
context, spin images, shape diameter, curvature) often do. Combining the two as a product of experts (the
geometric mean of the two distributions, then the graph cut) was chosen before it was measured, as were
`K` and the half a vote every label gets; BENCHMARKS.md, "A category the model never saw", has the figures.
"""
from __future__ import annotations

import numpy as np

K = 20  # nearest bank faces that vote
PRIOR = 0.5  # votes every label gets, so a label no neighbour has keeps a little probability
MAX_ROWS = 5_000  # faces kept in a bank (a seeded sample of them beyond that): its query time is about
# linear in them (BENCHMARKS.md, "A category the model never saw")
_CHUNK = 2048  # query rows per distance block: (2048, N) float32 at a time


def build(features: list[np.ndarray], labels: list[np.ndarray], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bank from the corrected shapes' network inputs [(F_i, C)] and label ids [(F_i,)] (unlabelled
    faces, -1, left out): (features (N, C) float32, labels (N,) int64), at most `MAX_ROWS` rows (a seeded
    sample of the faces beyond that)."""
    x = np.concatenate([np.asarray(f, dtype=np.float32) for f in features])
    y = np.concatenate([np.asarray(lab, dtype=np.int64) for lab in labels])
    keep = y >= 0
    x, y = x[keep], y[keep]
    if y.size > MAX_ROWS:
        rows = np.sort(np.random.default_rng(seed).choice(y.size, MAX_ROWS, replace=False))
        x, y = x[rows], y[rows]
    return x, y


def probabilities(bank_features: np.ndarray, bank_labels: np.ndarray, label_ids, features: np.ndarray,
                  mean: np.ndarray, std: np.ndarray, k: int = K) -> np.ndarray:
    """(F, L) float64: for each of the faces' network inputs ``features`` (F, C), the shares of the labels
    ``label_ids`` [L] among its ``k`` nearest bank faces (Euclidean, on inputs standardised by ``mean`` and
    ``std`` (C,) as the network standardises them), each label with `PRIOR` votes more."""
    std = np.where(np.asarray(std) > 1e-8, std, 1.0).astype(np.float32)
    bank = (np.asarray(bank_features, dtype=np.float32) - mean) / std
    query = (np.asarray(features, dtype=np.float32) - mean) / std
    column = {int(label): j for j, label in enumerate(label_ids)}
    bank_columns = np.array([column.get(int(label), -1) for label in bank_labels], dtype=np.int64)
    k = max(1, min(int(k), bank.shape[0]))
    bank_sq = (bank**2).sum(axis=1)
    votes = np.full((query.shape[0], len(label_ids)), PRIOR, dtype=np.float64)
    for start in range(0, query.shape[0], _CHUNK):
        q = query[start:start + _CHUNK]
        distance = bank_sq[None, :] - 2.0 * (q @ bank.T)  # + |q|^2, the same for every bank face of a row
        nearest = np.argpartition(distance, k - 1, axis=1)[:, :k]
        picked = bank_columns[nearest]  # (rows, k)
        rows = np.repeat(np.arange(q.shape[0]), k)
        ok = picked.reshape(-1) >= 0
        np.add.at(votes[start:start + q.shape[0]], (rows[ok], picked.reshape(-1)[ok]), 1.0)
    return votes / votes.sum(axis=1, keepdims=True)


def combine(network: np.ndarray, transferred: np.ndarray) -> np.ndarray:
    """(F, L) the normalised geometric mean of two (F, L) distributions (a product of two experts)."""
    mixed = np.sqrt(np.asarray(network, dtype=np.float64) * np.asarray(transferred, dtype=np.float64))
    return mixed / np.maximum(mixed.sum(axis=1, keepdims=True), 1e-300)
