"""How a labelling compares with ground truth: the one home of every score `sfcn eval`, the pipeline's
callers, the viewer and the benchmarks report.

All functions take per-face label ids ``predicted`` (F,) and ``truth`` (F,) int arrays over the same F faces
(triangles of a `Mesh`). A face with ``truth == -1`` is unlabelled and counts for nothing in any score: it
is neither right nor wrong, and it adds to no row or column of a confusion matrix. A ground-truth id that
the labelling can never produce (`sfcn_core.evaluate.truth_ids` gives a label the model does not know the
id L) is labelled and always wrong.

- `area_accuracy`: the area of correctly labelled faces over the area of the labelled faces (the SFCN
  authors' metric, and what `sfcn eval`'s ``accuracy`` has always been).
- `face_accuracy`: the share of labelled faces that are right, each face counting once (the metric
  PD-MeshNet and most peers report on COSEG; on their triangle meshes a face is a triangle).
- `meshcnn_edge_accuracy`: MeshCNN's own metric, on edges: the edge area of the edges whose label is one
  its soft labels accept (both sides of a ground-truth boundary), over the whole edge area.
- `confusion_matrix`, `precision_recall`: per label, by area or by face count.
- `boundary_scores`: precision and recall of the predicted part boundary, by edge length, within a
  tolerance (a length along the surface).

Scores are fractions in [0, 1]; an accuracy with no labelled face at all is nan (undefined, not 0).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph


def _pair(predicted, truth) -> tuple[np.ndarray, np.ndarray]:
    predicted, truth = np.asarray(predicted), np.asarray(truth)
    if predicted.ndim != 1 or predicted.shape != truth.shape:
        raise ValueError(f"predicted and truth must be (F,) label arrays of one length, got {predicted.shape} "
                         f"and {truth.shape}")
    return predicted, truth


def accuracy(predicted, truth, weights=None) -> float:
    """Weighted share of the labelled faces whose ``predicted`` (F,) label equals ``truth`` (F,), with face
    weights (F,) (None: each face counts once). nan when no face is labelled."""
    predicted, truth = _pair(predicted, truth)
    labelled = truth >= 0
    if not labelled.any():
        return float("nan")
    right = labelled & (predicted == truth)
    if weights is None:
        return float(np.count_nonzero(right) / np.count_nonzero(labelled))
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != truth.shape:
        raise ValueError(f"weights must be (F,) with F = {truth.size}, got {weights.shape}")
    weight = weights * labelled
    return float(weight[right].sum() / max(weight.sum(), 1e-300))


def area_accuracy(mesh, predicted, truth) -> float:
    """Area of the faces of ``mesh`` whose ``predicted`` (F,) label equals ``truth`` (F,), over the area of
    the labelled faces (truth >= 0); nan when none is labelled."""
    predicted, truth = _pair(predicted, truth)
    if truth.shape != (mesh.n_faces,):
        raise ValueError(f"predicted and truth must be (F,) with F = {mesh.n_faces}, got {truth.shape}")
    return accuracy(predicted, truth, mesh.face_areas)


def face_accuracy(predicted, truth) -> float:
    """Share of the labelled faces (truth >= 0) whose ``predicted`` (F,) label equals ``truth`` (F,), each face
    counting once; nan when none is labelled."""
    return accuracy(predicted, truth)


def confusion_matrix(predicted, truth, n_labels: int, weights=None) -> np.ndarray:
    """(L, L) float64 with L = ``n_labels``: entry [t, p] is the weight (F,) (None: the number) of the
    labelled faces of ground-truth label t predicted as p; rows are the truth, columns the prediction.
    Every labelled face is counted once, so the matrix sums to the labelled weight. Raises ValueError
    where a labelled face's truth or prediction is not in 0..L-1 (give L one more than a labelling's ids
    to keep a row for ground-truth labels it cannot produce)."""
    predicted, truth = _pair(predicted, truth)
    n = int(n_labels)
    labelled = truth >= 0
    t, p = truth[labelled].astype(np.int64), predicted[labelled].astype(np.int64)
    if t.size and (t.max() >= n or p.min() < 0 or p.max() >= n):
        raise ValueError(f"labels of labelled faces must be in 0..{n - 1}, got truth up to {t.max()} and "
                         f"predictions in {p.min()}..{p.max()}")
    w = None
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != truth.shape:
            raise ValueError(f"weights must be (F,) with F = {truth.size}, got {weights.shape}")
        w = weights[labelled]
    return np.bincount(t * n + p, weights=w, minlength=n * n).astype(np.float64).reshape(n, n)


def precision_recall(confusion) -> tuple[np.ndarray, np.ndarray]:
    """Per label (L,) float64 each, from a `confusion_matrix` (L, L) (by area or by count): precision = the
    weight predicted as k that is k in truth over all predicted as k (nan where k was never predicted);
    recall = the weight of truth k predicted as k over all of truth k (nan where k is absent)."""
    confusion = np.asarray(confusion, dtype=np.float64)
    if confusion.ndim != 2 or confusion.shape[0] != confusion.shape[1]:
        raise ValueError(f"confusion must be (L, L), got shape {confusion.shape}")
    hit = np.diag(confusion)
    predicted_k, truth_k = confusion.sum(axis=0), confusion.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(predicted_k > 0, hit / predicted_k, np.nan)
        recall = np.where(truth_k > 0, hit / truth_k, np.nan)
    return precision, recall


# -- boundaries ----------------------------------------------------------------------------------
def face_centroid_graph(mesh) -> scipy.sparse.csr_matrix:
    """(F, F) sparse graph of adjacent faces weighted by the distance between their centroids."""
    a, b = mesh.face_adjacency.T
    d = np.linalg.norm(mesh.face_centroids[a] - mesh.face_centroids[b], axis=1) + 1e-12
    n = mesh.n_faces
    return scipy.sparse.coo_matrix((np.r_[d, d], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()


def boundary_scores(mesh, predicted: np.ndarray, truth: np.ndarray, tolerance: float) -> tuple[float, float]:
    """(precision, recall) of the predicted boundary, by edge length, within ``tolerance`` (a length), for
    labels (F,) of the faces of ``mesh``.

    Precision: the fraction of the predicted boundary's length (edges between differently labelled faces)
    that lies within ``tolerance`` of the ground-truth boundary; recall: the same the other way round.
    Distances run along the face-centroid graph (`face_centroid_graph`). An edge beside an unlabelled
    face (truth -1) is not a ground-truth boundary and no predicted edge is scored there: where the
    truth says nothing, neither score can."""
    a, b = mesh.face_adjacency.T
    length = mesh.face_adjacency_edge_length
    graph = face_centroid_graph(mesh)

    def distance_to(boundary):
        faces = np.unique(np.r_[a[boundary], b[boundary]])
        if faces.size == 0:
            return np.full(mesh.n_faces, np.inf)
        return scipy.sparse.csgraph.dijkstra(graph, directed=False, indices=faces, min_only=True, limit=tolerance)

    truth = np.asarray(truth)
    known = (truth[a] >= 0) & (truth[b] >= 0)
    pred_edges, true_edges = (predicted[a] != predicted[b]) & known, (truth[a] != truth[b]) & known
    to_true, to_pred = distance_to(true_edges), distance_to(pred_edges)
    near_true = np.minimum(to_true[a], to_true[b]) <= tolerance
    near_pred = np.minimum(to_pred[a], to_pred[b]) <= tolerance
    precision = length[pred_edges & near_true].sum() / max(length[pred_edges].sum(), 1e-300)
    recall = length[true_edges & near_pred].sum() / max(length[true_edges].sum(), 1e-300)
    return float(precision), float(recall)


def meshcnn_edge_accuracy(edge_areas, edge_predicted, accepted) -> float:
    """MeshCNN's segmentation accuracy of one mesh: the sum of ``edge_areas`` (E,) (`edge_labels.MeshcnnEdges`
    areas, summing to 1) over the edges whose ``edge_predicted`` (E,) label is accepted by its row of
    ``accepted`` (E, C) bool (a `.seseg`); a label outside 0..C-1 is wrong. nan for a mesh without edges."""
    edge_areas = np.asarray(edge_areas, dtype=np.float64)
    edge_predicted = np.asarray(edge_predicted)
    accepted = np.asarray(accepted, dtype=bool)
    if edge_areas.ndim != 1 or edge_predicted.shape != edge_areas.shape or accepted.shape[:1] != edge_areas.shape:
        raise ValueError(f"edge_areas and edge_predicted must be (E,) and accepted (E, C), got {edge_areas.shape}, "
                         f"{edge_predicted.shape} and {accepted.shape}")
    if edge_areas.size == 0 or edge_areas.sum() <= 0:
        return float("nan")
    inside = (edge_predicted >= 0) & (edge_predicted < accepted.shape[1])
    right = np.zeros(edge_areas.shape, dtype=bool)
    rows = np.flatnonzero(inside)
    right[rows] = accepted[rows, edge_predicted[rows]]
    return float(edge_areas[right].sum() / edge_areas.sum())
