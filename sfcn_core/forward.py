"""The SFCN forward pass in numpy: inference without torch.

`sfcn segment`, the viewer's compute process and batch workers only run the trained network forward;
importing torch costs them seconds a process, more than the forward pass of a work mesh. This module runs
the same computation as `sfcn_core.model.SFCN` in eval mode (dropout off) on the tensors of a model file,
by their state-dict names (`architecture.parameter_shapes`); training, fine-tuning and anything that needs
gradients use the torch module. The two agree to float32 rounding, except where a rounding difference
flips the order of two neighbours at an equal distance from their source (tests/test_forward.py measures
both on the bundled models).

Layout: one mesh, channel-last, ``x (h, C)`` in the pyramid's permuted order; ``neighbours[s] (h / 4**s, n)``
int64 with -1 for padding; ``real (h,)`` bool, False at the pyramid's fake nodes.
"""
from __future__ import annotations

import numpy as np

from .architecture import HEAD_STAGES, N_STAGES, POOL


def _linear(weights: dict, name: str, x: np.ndarray) -> np.ndarray:
    out = x @ weights[f"{name}.weight"].T
    out += weights[f"{name}.bias"]
    return out


def _generating_conv(weights: dict, name: str, x: np.ndarray, neighbours: np.ndarray, real: np.ndarray,
                     sort_neighbours: bool) -> np.ndarray:
    """Generating layer + (1, n+1) convolution + ReLU of one stage: (h_s, C_in) -> (h_s, C_out), fake
    nodes zero. As `model.GeneratingConv`: padding and fake neighbours gather a zero row and sort last."""
    h, c = x.shape
    valid = (neighbours >= 0) & real[np.clip(neighbours, 0, None)]
    index = np.where(valid, neighbours, h)  # (h, n); h is the appended zero row
    padded = np.concatenate([x, np.zeros((1, c), dtype=x.dtype)])
    gathered = padded[index]  # (h, n, C)
    if sort_neighbours:
        # |x_j - x_i|^2 without its |x_i|^2, the same along a row: the order of the row is unchanged
        squares = np.einsum("ij,ij->i", padded, padded)
        key = squares[index] - 2.0 * np.einsum("hnc,hc->hn", gathered, x)
        key[~valid] = np.inf
        index = np.take_along_axis(index, np.argsort(key, axis=1, kind="stable"), axis=1)
        gathered = padded[index]  # a second gather of whole rows is faster than reordering the first
    weight = weights[f"{name}.weight"]
    y = x @ weight[:, :c].T
    y += gathered.reshape(h, -1) @ weight[:, c:].T
    y += weights[f"{name}.bias"]
    np.maximum(y, 0.0, out=y)
    y *= real[:, None]
    return y


def _up(weights: dict, name: str, y: np.ndarray) -> np.ndarray:
    """Transposed convolution (4, 1) stride 4 + ReLU: (h_s, C_in) -> (4 h_s, C_out)."""
    out = np.maximum(_linear(weights, f"{name}.deconv", y), 0.0)
    return out.reshape(y.shape[0] * POOL, -1)


def network_logits(weights: dict, arch: dict, x: np.ndarray, neighbours, real: np.ndarray,
                   category: str | None = None, prefix: str = "") -> np.ndarray:
    """One network's logits (h, n_labels) float32: ``weights`` {name: float32 array} with names as
    ``prefix`` + the state-dict names of `model.SFCN`, ``arch`` the model file's architecture. ``category``
    runs that category's head where the network has one, as `SFCN.forward` does."""
    x = (np.asarray(x, dtype=np.float32) - weights[f"{prefix}input_mean"]) / weights[f"{prefix}input_std"]
    x *= real[:, None]
    sort_neighbours = bool(arch.get("sort_neighbours", True))
    pools = []
    for s in range(N_STAGES):
        y = _generating_conv(weights, f"{prefix}down.{s}.conv", x, neighbours[s], real, sort_neighbours)
        x = y.reshape(y.shape[0] // POOL, POOL, -1).max(axis=1)
        real = real.reshape(-1, POOL).any(axis=1)
        pools.append(x)
    y = np.maximum(_linear(weights, f"{prefix}full1", x), 0.0)
    y = np.maximum(_linear(weights, f"{prefix}full2", y), 0.0)
    for k in range(N_STAGES - HEAD_STAGES):
        y = np.concatenate([_up(weights, f"{prefix}up.{k}", y), pools[N_STAGES - 2 - k]], axis=1)
    heads = list(arch.get("head_categories") or [])
    if category in heads:
        at = f"{prefix}heads.{heads.index(category)}."
        ups, out = [f"{at}up.{j}" for j in range(HEAD_STAGES)], f"{at}out"
    else:
        ups, out = [f"{prefix}up.{k}" for k in range(N_STAGES - HEAD_STAGES, N_STAGES)], f"{prefix}out"
    for j, name in enumerate(ups):
        y = _up(weights, name, y)
        if j < HEAD_STAGES - 1:
            y = np.concatenate([y, pools[HEAD_STAGES - 2 - j]], axis=1)
    logits = _linear(weights, out, y)
    n_labels = int(arch["n_labels"])
    if logits.shape[1] == n_labels:
        return logits
    own = (arch.get("head_labels") or {}).get(category) if category in heads else None
    columns = own if own is not None else range(int(arch.get("shared_labels") or n_labels))
    full = np.zeros((logits.shape[0], n_labels), dtype=logits.dtype)
    full[:, list(columns)] = logits
    return full


def mesh_logits(weights: dict, arch: dict, features: np.ndarray, pyramid, category: str | None = None) -> np.ndarray:
    """A model's logits for one prepared mesh: features (F, C) of the mesh the pyramid was built on ->
    (F, n_labels) float32 in the mesh's face order; an ensemble (``arch["members"]``) averages its members'
    logits, as `SFCNEnsemble` does. ``weights``: the model file's tensors as float32 arrays."""
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[0] != pyramid.n_faces:
        raise ValueError(f"features must be ({pyramid.n_faces}, C), got {features.shape}")
    if features.shape[1] != int(arch["in_channels"]):
        raise ValueError(f"the network takes {arch['in_channels']} channels, the features have {features.shape[1]}")
    x = pyramid.permute(features)
    neighbours = [np.asarray(nb, dtype=np.int64) for nb in pyramid.neighbours]
    real = np.asarray(pyramid.perm) >= 0
    members = int(arch.get("members", 1))
    prefixes = [f"members.{k}." for k in range(members)] if members > 1 else [""]
    logits = network_logits(weights, arch, x, neighbours, real, category, prefixes[0])
    for prefix in prefixes[1:]:
        logits += network_logits(weights, arch, x, neighbours, real, category, prefix)
    logits /= len(prefixes)
    return pyramid.unpermute(logits).astype(np.float32, copy=False)
