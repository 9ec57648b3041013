"""Which category a mesh belongs to and which model reads it: the one home of the category choice of
`pipeline.segment` (`model_for_category` when a category is given, `category_scores` when it is not) and of
the index `sfcn train` stores for it (`shape_descriptor`, `build_index`, `calibrate`, `judge`, `classify`).

Given a category and several models, the model trained on that category alone is preferred over a joint
one (`model_for_category`; names match case-insensitively, `find_category`).

Automatic category (no category given): every model that `admits` the mesh (not a model of meshes of few
triangles for a bigger one) scores the categories it has (`category_scores`, a
`CategoryChoice`: probabilities and whether the choice is confident) and `joint_choice` makes one choice
of them: where one model's index also holds the other models' shapes under their categories (its
``others``: the `arbiter`), its probabilities decide between its own categories and the rest, and the
other models' scores share out the rest; else the highest score over all models wins. `segment` reports
the scores over every model's categories (summing to 1) and the winner's confidence. A model with
several categories and a ``category_index`` scores by `judge` (below); without an index, by the
area-weighted share of probability mass its label group gets from the unrestricted softmax (unreliable
for a joint model, whose loss never made categories compete: never confident). A model of one category
scores the area-weighted mean of its top probability (confident alone; a choice between such models'
scores is not confident).

The shape descriptor and its index. A joint model is trained with its loss restricted to each shape's own
category, so its logits are never asked to compete across categories, and the probability mass they give a
category's labels says little about the category (on the bundled model it chose "Table" for a human).
Instead, each shape gets a global descriptor, the area-weighted mean of its per-face input channels on the
work mesh (a shape-level distribution of AGD, shape context and spin image values, and of any extra
channels the model reads: invariant like the features). The index (descriptors of the training shapes,
their categories and the standardisation) is stored in the model metadata as ``category_index``.

The classifier (`judge`) is fitted on the index alone, when it is first read (`calibrate`: deterministic,
nothing stored beside the model). Channels are standardised over the training shapes; a shrunk linear
discriminant projection (`discriminant_projection`) keeps the directions that tell the categories apart;
there each category's score is a softmax over minus the distance to its nearest training shape, at the
temperature that maximises the leave-one-out likelihood of the training shapes' own categories. The
choice is confident when the top probability is at least `MIN_PROBABILITY` and the mesh lies within the
training shapes' reach in the full standardised space: no farther from its nearest training shape than
`FIT_QUANTILE` of the training shapes are from their nearest other one. A mesh unlike every training shape
(a torus, a car) is far in that space whatever the projection makes of it. Measured on meshes from
elsewhere in BENCHMARKS.md, "Automatic category (issue #19)".
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.special

from .errors import SFCNError
from .models import LoadedModel, ModelError

FIT_QUANTILE = 0.9  # of the training shapes' leave-one-out nearest-shape distances ...
FIT_MARGIN = 1.0  # ... times this: the farthest a mesh that fits a category is from its nearest shape
MIN_PROBABILITY = 0.8  # the least top probability of a confident choice
SHRINKAGE = 0.2  # of the within-category scatter towards its mean variance (`discriminant_projection`)


class CategoryIndexError(SFCNError, ValueError):
    """A malformed ``category_index`` in a model's metadata."""


def shape_descriptor(features, areas) -> np.ndarray:
    """(C,) float64 area-weighted mean of per-face features (F, C) with face areas (F,)."""
    features = np.asarray(features, dtype=np.float64)
    areas = np.asarray(areas, dtype=np.float64)
    if features.ndim != 2 or areas.shape != (features.shape[0],):
        raise ValueError(f"expected features (F, C) and areas (F,), got {features.shape} and {areas.shape}")
    total = areas.sum()
    weights = areas / total if total > 0 else np.full(areas.shape, 1.0 / max(areas.size, 1))
    return weights @ features


def build_index(descriptors: Sequence[np.ndarray], categories: Sequence[str], others: Sequence[str] = (),
                subdivided: bool = False) -> dict:
    """The JSON-able ``category_index`` from training descriptors (N, C) and their categories (N,);
    ``others``: those of the categories that are other models' (shapes the model was not trained on, there
    so that a mesh like them scores low on the model's own categories); ``subdivided``: whether the
    preparation subdivided every one of the model's own shapes (`PreparedMesh.subdivided`), stored only
    when true (`admits`)."""
    d = np.asarray(descriptors, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != len(categories) or d.shape[0] == 0:
        raise ValueError(f"expected N descriptors (N, C) for N categories, got {d.shape} and {len(categories)}")
    mean, std = d.mean(axis=0), d.std(axis=0) + 1e-9
    return {
        "rule": "the area-weighted mean of the work-mesh features, standardised (read by category.judge)",
        "mean": [float(v) for v in mean],
        "std": [float(v) for v in std],
        "descriptors": [[round(float(v), 6) for v in row] for row in d],
        "categories": [str(c) for c in categories],
        **({"others": sorted({str(c) for c in others})} if len(others) else {}),
        **({"subdivided": True} if subdivided else {}),
    }


def with_others(index: dict, other: dict, own: Sequence[str]) -> dict:
    """``index`` (of a model whose categories are ``own``) with the training shapes of another model's
    index ``other`` (its own, not its others) added under their categories, as others (`build_index`).
    The two must be descriptors of the same input channels and preparation. Raises `CategoryIndexError`
    where a category of ``other``'s shapes is one of ``own``, or the channels differ."""
    _, _, train, cats = _parse(index)
    _, _, other_train, other_cats = _parse(other)
    theirs = [k for k, c in enumerate(other_cats) if c not in other.get("others", ())]
    clash = sorted({other_cats[k] for k in theirs} & set(own))
    if clash:
        raise CategoryIndexError(f"the other index's categories {clash} are this model's own")
    if other_train.shape[1:] != train.shape[1:]:
        raise CategoryIndexError(f"the other index's descriptors have {other_train.shape[1]} channels, "
                                 f"this one's {train.shape[1]}")
    added = [other_cats[k] for k in theirs]
    return build_index(np.concatenate([train, other_train[theirs]]), cats + added,
                       sorted(set(index.get("others", ())) | set(added)), bool(index.get("subdivided")))


@dataclass(frozen=True)
class Calibration:
    """What `calibrate` fits on an index. ``projection`` (C, D): the standardised descriptors to the
    discriminant space the categories are told apart in (`discriminant_projection`); ``temperature`` of
    the softmax over minus each category's nearest-shape distance there; ``max_distance``: in the
    standardised space, a mesh that fits a category has a training shape no farther than this (`FIT_QUANTILE`
    of the training shapes have another this near, times `FIT_MARGIN`); ``min_probability``: the least top
    probability of a confident choice."""

    projection: np.ndarray = field(repr=False, compare=False)
    temperature: float
    max_distance: float
    min_probability: float = MIN_PROBABILITY


def _parse(index: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    try:
        mean = np.asarray(index["mean"], dtype=np.float64)
        std = np.asarray(index["std"], dtype=np.float64)
        train = np.asarray(index["descriptors"], dtype=np.float64)
        cats = [str(c) for c in index["categories"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise CategoryIndexError(f"category_index is malformed ({exc})") from None
    if train.ndim != 2 or train.shape[0] != len(cats) or train.shape[1:] != mean.shape or mean.shape != std.shape:
        raise CategoryIndexError(f"category_index does not fit: descriptors {train.shape}, mean {mean.shape}, "
                                 f"std {std.shape}, {len(cats)} categories")
    return mean, std, train, cats


def _category_distances(z: np.ndarray, z_train: np.ndarray, cats: list[str], exclude_self: bool = False):
    """(names [K], (M, K) the distance from each of z (M, C) to each category's nearest training shape)."""
    names = list(dict.fromkeys(cats))
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: one matrix product, several times faster than cdist on the
    # index's thousand shapes (its leave-one-out runs at every model load); rounding can make a zero
    # distance slightly negative
    squared = (z * z).sum(axis=1)[:, None] + (z_train * z_train).sum(axis=1)[None, :] - 2.0 * (z @ z_train.T)
    distance = np.sqrt(np.maximum(squared, 0.0))  # (M, N)
    if exclude_self:
        np.fill_diagonal(distance, np.inf)
    of = np.array([names.index(c) for c in cats])
    # the columns grouped by category (each of names has a shape), then one least value a group
    order = np.argsort(of, kind="stable")
    starts = np.flatnonzero(np.r_[True, of[order][1:] != of[order][:-1]])
    return names, np.minimum.reduceat(distance[:, order], starts, axis=1)


def _softmax_rows(distances: np.ndarray, temperature: float) -> np.ndarray:
    finite = np.where(np.isfinite(distances), distances, np.nanmax(np.where(np.isfinite(distances), distances,
                                                                              np.nan)) * 10 + 1)
    return scipy.special.softmax(-finite / temperature, axis=1)


def discriminant_projection(z: np.ndarray, cats: Sequence[str], shrinkage: float = SHRINKAGE) -> np.ndarray:
    """(C, D) the linear discriminant directions of standardised descriptors z (N, C) with categories (N,):
    the D = (categories - 1) generalised eigenvectors of the between-category scatter against the
    within-category scatter (shrunk towards its mean variance by ``shrinkage``, so a few shapes per
    category in many channels stay well posed), scaled so the within-category scatter is the identity.
    Identity (C, C) when there are fewer than two categories."""
    names = list(dict.fromkeys(cats))
    if len(names) < 2:
        return np.eye(z.shape[1])
    of = np.array([names.index(c) for c in cats])
    centres = np.stack([z[of == k].mean(axis=0) for k in range(len(names))])
    within = z - centres[of]
    s_within = within.T @ within / len(z)
    spread = np.trace(s_within) / len(s_within) or 1.0
    s_within = (1 - shrinkage) * s_within + shrinkage * spread * np.eye(len(s_within))
    counts = np.bincount(of).astype(np.float64)
    between = (centres - z.mean(axis=0)) * np.sqrt(counts / len(z))[:, None]
    # the generalised eigenproblem (between^T between) v = l S_w v through S_w = L L^T: the right singular
    # vectors of between L^-T, carried back by L^-T (unit S_w-norm), largest first
    lower = scipy.linalg.cholesky(s_within, lower=True)
    whitened = scipy.linalg.solve_triangular(lower, between.T, lower=True).T  # (K, C)
    _, _, vt = np.linalg.svd(whitened, full_matrices=False)
    vectors = scipy.linalg.solve_triangular(lower.T, vt[:len(names) - 1].T, lower=False)
    return np.ascontiguousarray(vectors)


def _grid_minimum(loss, low: float, high: float, points: int = 17, rounds: int = 5) -> float:
    """The x in [low, high] where ``loss(x)`` is least, by nested grids: ``points`` values, then the same
    number between the best one's neighbours, ``rounds`` times (the interval shrinks 8-fold a round at 17
    points). For the one temperature of a calibration: scipy.optimize would cost the command line's every
    process its import."""
    for _ in range(rounds):
        grid = np.linspace(low, high, points)
        best = int(np.argmin([loss(x) for x in grid]))
        low, high = grid[max(best - 1, 0)], grid[min(best + 1, points - 1)]
    return float((low + high) / 2)


_CALIBRATIONS: dict[int, tuple[dict, Calibration]] = {}  # id(index) -> (index, its calibration), the latest few
MAX_CALIBRATIONS = 8


def calibrate(index: dict) -> Calibration:
    """The `Calibration` of an index, fitted on its own descriptors (deterministic, no data beyond the
    index; cached per index object): the discriminant projection, the temperature that maximises the
    leave-one-out likelihood (each training shape scored by the others) of each shape's own category, and
    the distance limit from the leave-one-out nearest-shape distances. Raises `CategoryIndexError` for a
    malformed index."""
    cached = _CALIBRATIONS.get(id(index))
    if cached is not None and cached[0] is index:
        return cached[1]
    mean, std, train, cats = _parse(index)
    z = (train - mean) / std
    projection = discriminant_projection(z, cats)
    names, nearest = _category_distances(z @ projection, z @ projection, cats, exclude_self=True)
    _, nearest_z = _category_distances(z, z, cats, exclude_self=True)
    own = np.array([names.index(c) for c in cats])
    nearest_any = nearest_z.min(axis=1)
    usable = np.isfinite(nearest[np.arange(len(cats)), own])  # a category of one shape cannot be left out
    if len(cats) < 2 or not np.isfinite(nearest_any).any():
        calibration = Calibration(projection, temperature=1.0, max_distance=np.inf)
    else:
        scale = float(np.median(nearest.min(axis=1)[np.isfinite(nearest_any)])) or 1.0
        if usable.sum() >= 2 and len(names) >= 2:
            rows = np.arange(len(cats))[usable]

            def loss(log_t: float) -> float:
                p = _softmax_rows(nearest[rows], scale * np.exp(log_t))
                return -float(np.log(p[np.arange(len(rows)), own[rows]] + 1e-12).mean())

            temperature = scale * float(np.exp(_grid_minimum(loss, np.log(0.01), np.log(100.0))))
        else:  # nothing to leave out (one shape per category): a shape itself scores e^4 times the typical next
            temperature = scale / 4
        limit = FIT_MARGIN * float(np.quantile(nearest_any[np.isfinite(nearest_any)], FIT_QUANTILE))
        calibration = Calibration(projection, temperature=temperature, max_distance=limit)
    _CALIBRATIONS[id(index)] = (index, calibration)
    while len(_CALIBRATIONS) > MAX_CALIBRATIONS:  # dicts keep insertion order: the oldest first
        del _CALIBRATIONS[next(iter(_CALIBRATIONS))]
    return calibration


@dataclass(frozen=True)
class CategoryChoice:
    """An automatic choice: ``scores`` {category: probability} summing to 1; ``confident`` False when no
    category fits well (the nearest training shape is farther than any training shape's usually is from
    another, or the top probability is low); ``distance`` to the nearest training shape and the
    calibration's ``max_distance`` (inf where the choice reads no index); ``index_scores``: a model's
    choice from its index, the probabilities over every category of the index, its others included."""

    scores: dict[str, float]
    confident: bool
    distance: float = float("nan")
    max_distance: float = float("inf")
    index_scores: dict[str, float] | None = field(default=None, compare=False)  # over the index's others too

    @property
    def category(self) -> str:
        return max(self.scores, key=self.scores.get)


def judge(index: dict, descriptor) -> CategoryChoice:
    """The `CategoryChoice` for one descriptor (C,) over the index's categories (its others included):
    probabilities from a softmax over minus the distance to each category's nearest training shape in the
    calibration's discriminant projection of the standardised channels, at the temperature `calibrate`
    fitted; confident when the nearest training shape in the standardised space is within the
    calibration's distance and the top probability at least its minimum. Raises `CategoryIndexError`."""
    mean, std, train, cats = _parse(index)
    descriptor = np.asarray(descriptor, dtype=np.float64)
    if descriptor.shape != mean.shape:
        raise CategoryIndexError(f"category_index does not fit a descriptor of shape {descriptor.shape}")
    calibration = calibrate(index)
    z, z_train = ((descriptor - mean) / std)[None], (train - mean) / std
    w = calibration.projection
    names, nearest = _category_distances(z @ w, z_train @ w, cats)
    p = _softmax_rows(nearest, calibration.temperature)[0]
    scores = {c: float(v) for c, v in zip(names, p)}
    distance = float(_category_distances(z, z_train, cats)[1].min())
    confident = bool(distance <= calibration.max_distance and p.max() >= calibration.min_probability)
    return CategoryChoice(scores, confident, distance, calibration.max_distance)


def classify(index: dict, descriptor) -> dict[str, float]:
    """{category: probability} for one descriptor (C,), summing to 1 over the index's categories (`judge`);
    the highest is the category of the nearest training shape."""
    return judge(index, descriptor).scores


# -- the choice ------------------------------------------------------------------------------------
def find_category(model: LoadedModel, category: str) -> str | None:
    """The model's spelling of ``category`` (matched case-insensitively), or None where it has none."""
    if category in model.categories:
        return category
    folded = {c.casefold(): c for c in model.categories}
    return folded.get(category.casefold())


def model_for_category(models: Sequence[LoadedModel], category: str) -> tuple[LoadedModel, str]:
    """The model to use for ``category`` (case-insensitive) and the category's exact spelling: a model of
    that category alone first, else the first model that has it. Raises `ModelError` listing what exists."""
    found = [(m, c) for m in models if (c := find_category(m, category)) is not None]
    if not found:
        have = sorted({c for m in models for c in m.categories})
        where = (models[0].path or "<model>") if len(models) == 1 else f"{len(models)} models"
        raise ModelError(f"{where}: no category {category!r} (categories: {', '.join(have)})")
    found.sort(key=lambda mc: len(mc[0].categories) > 1)  # stable: specialists first
    return found[0]


def scores_need_logits(model: LoadedModel) -> bool:
    """Whether `category_scores` reads the model's logits: unless it scores by its category index."""
    return not ("category_index" in model.metadata and len(model.categories) > 1)


def category_scores(model: LoadedModel, features: np.ndarray, work_areas: np.ndarray, logits: np.ndarray | None,
                    weight: np.ndarray) -> CategoryChoice:
    """The `CategoryChoice` of one model for one work mesh (see the module doc): from its
    ``category_index`` (`judge` on the `shape_descriptor` of the network's input ``features`` (F_work, C)
    with the work mesh's face areas ``work_areas`` (F_work,)) where it has one and several categories, else
    from its work-mesh logits (F_work, L_model) with weights (F_work,) = the input area each work triangle
    stands for (a choice between several categories that way is never confident: nothing calibrates it).
    The scores are the model's own categories', summing to 1. Raises `ModelError` for a malformed index."""
    index = model.metadata.get("category_index")
    if not scores_need_logits(model):
        try:
            choice = judge(index, shape_descriptor(features, work_areas))
        except CategoryIndexError as exc:
            raise ModelError(f"{model.path or '<model>'}: {exc}") from None
        own = {c: v for c, v in choice.scores.items() if c in model.categories}
        # a mesh nearest to another model's shapes (the index's others) fits none of this model's
        confident = choice.confident and choice.category in model.categories
        return CategoryChoice(own, confident, choice.distance, choice.max_distance, choice.scores)
    total = max(float(weight.sum()), 1e-300)
    if len(model.categories) == 1:
        (category, ids), = model.categories.items()
        top = scipy.special.softmax(logits[:, ids].astype(np.float64), axis=1).max(axis=1)
        return CategoryChoice({category: float((top * weight).sum() / total)}, True)
    p = scipy.special.softmax(logits.astype(np.float64), axis=1)
    return CategoryChoice({c: float((p[:, ids].sum(axis=1) * weight).sum() / total)
                           for c, ids in model.categories.items()}, False)


def arbiter(models: Sequence[LoadedModel]) -> int | None:
    """Of several models, the one whose ``category_index`` holds every category of all the others (as
    its others: `build_index`), so that its choice between its own categories and theirs was fitted on
    their shapes too; None where there is none (or several)."""
    if len(models) < 2:
        return None
    found = []
    for k, m in enumerate(models):
        others = set((m.metadata.get("category_index") or {}).get("others", ()))
        rest = {c for j, n in enumerate(models) if j != k for c in n.categories}
        if not scores_need_logits(m) and rest <= others:
            found.append(k)
    return found[0] if len(found) == 1 else None


def admits(model: LoadedModel, subdivided: bool) -> bool:
    """Whether the automatic choice may give a mesh one of ``model``'s categories, where the preparation did
    or did not subdivide the mesh (``subdivided``, `PreparedMesh.subdivided`): not where every shape the
    model's index was built from was subdivided (its ``subdivided``: a model of meshes of few triangles,
    COSEG's) and the mesh was not. Such an index has never held a mesh of as many triangles, so the model
    side of its judgement is read off resolution cues it never saw vary, and it claimed bigger meshes of
    the other models' categories (BENCHMARKS.md, "Automatic category: meshes of many triangles"). The
    other way round is left open: the models of bigger meshes are measured on meshes of few triangles."""
    return subdivided or not for_few_triangles(model.metadata)


def for_few_triangles(metadata: dict) -> bool:
    """Whether a model's ``metadata`` (a file's header is enough) says that the preparation subdivided
    every own shape of its index: a model `admits` leaves out for meshes that are not subdivided."""
    return bool((metadata.get("category_index") or {}).get("subdivided", False))


def joint_choice(models: Sequence[LoadedModel], choices: Sequence[CategoryChoice]) -> tuple[int, CategoryChoice]:
    """The automatic choice over several models from each one's `category_scores`: (the chosen model's
    position, the choice over every model's categories, its scores summing to 1).

    Where one model is the `arbiter`, its own categories get the probabilities its index gives them, and
    what its index gives the other models' categories is shared out over those in proportion to the
    other models' scores (their best per category); the most likely category wins, with the confidence of
    the choice of the model it belongs to. Else each model's best score per category, divided by their
    sum, and the highest wins (a choice between models that score by their logits is never confident:
    nothing makes their scores comparable)."""
    if len(models) != len(choices) or not models:
        raise ValueError(f"expected one choice per model, got {len(choices)} for {len(models)}")
    judge_k = arbiter(models)
    own_k = judge_k if judge_k is not None and choices[judge_k].index_scores is not None else None
    best: dict[str, float] = {}  # the other models' best score per category
    owner: dict[str, int] = {}
    for k, choice in enumerate(choices):
        if k == own_k:
            continue
        for c, v in choice.scores.items():
            if c not in best or v > best[c]:
                best[c], owner[c] = v, k
    if own_k is None:
        scores = normalised_scores(best)
    else:
        mine = {c: v for c, v in choices[own_k].index_scores.items() if c in models[own_k].categories}
        shared = normalised_scores(best)
        rest = max(0.0, 1.0 - sum(mine.values()))
        scores = normalised_scores({**{c: rest * v for c, v in shared.items()}, **mine})
        owner.update(dict.fromkeys(mine, own_k))
    category = max(scores, key=scores.get)
    k = owner[category]
    confident = choices[k].confident and not (len(models) > 1 and scores_need_logits(models[k]))
    return k, CategoryChoice(scores, confident, choices[k].distance, choices[k].max_distance)


def normalised_scores(scores: dict[str, float]) -> dict[str, float]:
    """``scores`` divided by their sum (the several models' best scores per category, as probabilities)."""
    total = sum(scores.values())
    return {c: v / total for c, v in scores.items()} if total > 0 else dict(scores)


def doubt_message(where: str, scores: dict[str, float], n: int = 3) -> str:
    """The one line that says an automatic category is a guess: the top ``n`` and what to do."""
    top = ", ".join(f"{c} {v:.2f}" for c, v in sorted(scores.items(), key=lambda cv: (-cv[1], cv[0]))[:n])
    return f"{where}: no category fits this mesh well, the automatic choice is a guess ({top}); " \
           "give --category C if it is wrong"
