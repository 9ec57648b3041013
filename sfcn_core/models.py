"""Model files: SFCN weights in safetensors with their JSON metadata in the same file.

One ``.safetensors`` file holds everything needed to use a model: the tensors (the network's state dict,
float32 or float16) and, in the safetensors header's ``__metadata__`` (a str -> str map), one JSON-encoded
value per metadata key (schema below). Nothing is ever unpickled: safetensors parses the header (its length,
JSON and tensor offsets, which must cover the file exactly) and reads the tensors; the metadata values are
parsed here as JSON and checked by type and range (the schema below) when a model is loaded or saved, so a
hostile or hand-edited file is refused with a `ModelError` naming the file and the field, never later.

Metadata (version `MODEL_VERSION`):
  format            "sfcn-model"
  version           int
  architecture      {in_channels, n_labels, n_neighbours, width, sort_neighbours, dropout}: SFCN(**...);
                    with ``members: N`` (N >= 2) and ``member_widths: [N]`` an `SFCNEnsemble` of N such SFCNs
                    of those widths (tensors "members.k.*"); optional head_categories [str] (`sfcn finetune`),
                    shared_labels (the labels the shared output layer gives, default n_labels) and
                    head_labels {category: [label ids]} (heads of categories with labels of their own: ids
                    shared_labels..n_labels-1, the category's own in ``categories``)
  label_names       [L] str, "Category/label" for joint models (index = label id)
  label_colours     [L] [r, g, b] in 0..255
  categories        {category: [label ids]}: the labels the model may give a mesh of that category
  label_adjacency   optional [[i, j]] label-id pairs (i < j) that meet on the training shapes
  input_channels    [C] feature channel names fed to the network, each one the preparation computes
                    (features.CHANNEL_NAMES by default)
  input_mean/std    [C] float, the training set's per-channel statistics (also the buffers input_mean/std)
  prep_settings     prepare.PrepSettings.to_dict(): work_faces (4..MAX_WORK_FACES or null), feature and
                    pyramid settings (levels: the network's, n_neighbours: the architecture's)
  feature_settings, pyramid_settings, work_faces: the same, split out for readers (read in place of
                    prep_settings by files without it)
  training          {dataset, train_shapes, val_shapes, test_shapes, epoch, epochs, seed, command, ...}
  validation        {accuracy, categories: {category: accuracy}, ...}
  graphcut          optional {smoothness, by_category: {category: smoothness}, unseen_pair_cost, method,
                    chosen_by}: smoothness in 0..MAX_SMOOTHNESS, unseen_pair_cost in [1, 2]
  inference         optional {variants: N}: preparations `pipeline.segment` averages by default (1..MAX_VARIANTS)
  category_index    optional `category.build_index`: {mean [C], std [C] > 0, descriptors [N][C], categories [N]},
                    others [str] (categories of other models' shapes in the index, optional), subdivided
                    (optional bool: the preparation subdivided every own shape, `category.admits`)
  ensemble          an ensemble's members: [{training, validation, input_mean, input_std}] of each
                    (`combine_models`; the top-level input_mean/std are member 0's)
  label_banks       optional [{category, rows, k}]: categories learnt from a folder of corrected shapes keep
                    those shapes' network inputs and labels (`label_bank`), the tensors label_bank.<i>.features
                    (rows, C) and label_bank.<i>.labels (rows,) (ids of the category, as floats); k nearest
                    rows vote (`LoadedModel.banks`)
  weights_dtype     "float32" or "float16"
  code_version      sfcn_core.__version__ (+ git commit where known)
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .architecture import N_STAGES, parameter_shapes
from .atomic import atomic_write_bytes
from .errors import SFCNError, require_torch
from .resources import resource_path

if TYPE_CHECKING:  # for the annotations only: torch is imported where a torch network is built or saved
    from .model import SFCN, SFCNEnsemble
    from .prepare import PrepSettings

MODEL_FORMAT = "sfcn-model"
MODEL_VERSION = 1
BANK_PREFIX = "label_bank."  # the tensors of `label_bank` banks: label_bank.<i>.features, label_bank.<i>.labels
REQUIRED_KEYS = ("format", "version", "architecture", "label_names", "label_colours", "categories")
ARCHITECTURE_KEYS = ("in_channels", "n_labels", "n_neighbours", "width", "sort_neighbours", "dropout")
MAX_MEMBERS = 16
MAX_VARIANTS = 8
MAX_WORK_FACES = 200_000  # the thesis's meshes reach 200k faces; more is a broken file, not a setting
MAX_SMOOTHNESS = 1e4  # the viewer's slider reaches 300
BUNDLED_DIR = resource_path("models")
MODELS_DIR_ENV = "SFCN_MODELS_DIR"  # a folder of models used in place of BUNDLED_DIR (a site's own set, a test's)


class ModelError(SFCNError, ValueError):
    """A model file that cannot be used; the message starts with the file path and says why."""


class LoadedModel:
    """A model ready for inference and the metadata it was saved with.

    ``weights`` {tensor name: float32 array}, the model file's tensors by their state-dict names, are what
    inference runs (`forward.mesh_logits`, no torch); ``net`` is the same network as a torch module (an
    `SFCN` or an `SFCNEnsemble`, eval mode) for training and fine-tuning, built on first use where the model
    was loaded from a file. Give one of the two; the other is a view of the same memory, so a change to
    one (``net.load_state_dict``, an optimizer step) is seen by the other."""

    def __init__(self, metadata: dict, path: str | None = None, *, net=None, weights: dict | None = None,
                 banks: dict | None = None):
        if (net is None) == (weights is None):
            raise ValueError("give a LoadedModel its net or its weights (one of the two)")
        self.metadata = metadata
        self.path = path
        self._net = net
        self._weights = weights
        self.label_names = list(metadata["label_names"])
        self.categories = {c: list(ids) for c, ids in metadata["categories"].items()}
        # {category: (network inputs (N, C) float32, label ids (N,) int64)}: `label_bank`, for new categories
        self.banks = dict(banks or {})

    @property
    def architecture(self) -> dict:
        """The metadata's architecture (`SFCN`'s constructor arguments; ``members`` for an ensemble)."""
        return self.metadata["architecture"]

    @property
    def head_categories(self) -> list[str]:
        return list(self.architecture.get("head_categories") or [])

    @property
    def weights(self) -> dict[str, np.ndarray]:
        if self._weights is not None:
            return self._weights
        return {name: t.detach().numpy() for name, t in self._net.state_dict().items()}

    @property
    def net(self) -> SFCN | SFCNEnsemble:
        if self._net is None:
            self._net = _build_net(self.architecture, self._weights)
            self._weights = None  # from now on the views of the net's tensors
        return self._net

    def category_label_ids(self, category: str) -> list[int]:
        """The label ids a mesh of ``category`` may take; KeyError names the model's categories."""
        if category not in self.categories:
            raise KeyError(f"category {category!r} is not in this model (it has {sorted(self.categories)})")
        return self.categories[category]


def _build_net(arch: dict, weights: dict[str, np.ndarray]) -> SFCN | SFCNEnsemble:
    """The torch network of a checked architecture with ``weights`` loaded (eval mode)."""
    require_torch("the model's torch network (training, fine-tuning)")
    import torch

    from .model import SFCN, SFCNEnsemble

    members = [SFCN(**{**{k: arch[k] for k in ARCHITECTURE_KEYS}, "width": w,
                       "head_categories": arch.get("head_categories", []),
                       "shared_labels": arch.get("shared_labels"), "head_labels": arch.get("head_labels")})
               for w in _member_widths(arch)]
    net = members[0] if len(members) == 1 else SFCNEnsemble(members)
    net.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    return net.eval()


def bundled_dir() -> Path:
    """The folder of the bundled models: `BUNDLED_DIR`, or the folder ``$SFCN_MODELS_DIR`` names where it
    is set (read on every call, so a child process and a test see the same folder)."""
    value = os.environ.get(MODELS_DIR_ENV)
    return Path(value) if value else BUNDLED_DIR


def bundled_model_paths() -> list[Path]:
    """The bundled models (the ``*.safetensors`` of `bundled_dir`), sorted by name."""
    return sorted(bundled_dir().glob("*.safetensors"))


def encode_metadata(metadata: dict) -> dict[str, str]:
    """Metadata dict -> safetensors' str -> str map (each value JSON-encoded)."""
    return {str(k): json.dumps(v, sort_keys=True) for k, v in metadata.items()}


def save_model(path, net: SFCN | SFCNEnsemble, metadata: dict, half: bool = False, banks: dict | None = None) -> None:
    """Write ``net``'s weights and ``metadata`` to ``path`` (safetensors), atomically.

    ``metadata`` needs at least label_names, label_colours and categories; format, version and
    architecture are filled in from ``net``; input_mean/std from its buffers. ``half=True`` stores the
    weights as float16 (half the size; loading turns them back into float32). ``banks``: {category:
    (network inputs (N, C), label ids (N,))} of new categories (`label_bank`), stored as the tensors
    `label_bank.<i>.features` and `label_bank.<i>.labels` with ``label_banks`` [{category, rows, k}] in the
    metadata."""
    import torch
    from safetensors.torch import save

    meta = dict(metadata)
    meta["format"] = MODEL_FORMAT
    meta["version"] = MODEL_VERSION
    meta["architecture"] = net.architecture()
    meta["input_mean"] = [float(v) for v in net.input_mean.tolist()]
    meta["input_std"] = [float(v) for v in net.input_std.tolist()]
    meta.setdefault("code_version", _code_version())
    meta["weights_dtype"] = "float16" if half else "float32"
    from .label_bank import K

    banks = dict(banks or {})
    meta.pop("label_banks", None)
    if banks:
        meta["label_banks"] = [{"category": c, "rows": int(len(labels)), "k": K} for c, (_, labels) in banks.items()]
    _check_metadata(meta, str(path))
    dtype = torch.float16 if half else torch.float32
    tensors = {}
    for name, tensor in net.state_dict().items():
        tensor = tensor.detach().cpu()
        if name.rsplit(".", 1)[-1] in ("input_mean", "input_std"):  # keep the standardisation exact
            tensors[name] = tensor.float().contiguous()
        else:
            tensors[name] = tensor.to(dtype).contiguous()
    for i, (features, labels) in enumerate(banks.values()):
        tensors[f"{BANK_PREFIX}{i}.features"] = torch.as_tensor(np.asarray(features, dtype=np.float32)).to(dtype)
        tensors[f"{BANK_PREFIX}{i}.labels"] = torch.as_tensor(np.asarray(labels, dtype=np.float32))  # exact ids
    atomic_write_bytes(path, save(tensors, metadata=encode_metadata(meta)))


def read_header(path) -> tuple[dict, dict]:
    """A safetensors file's tensor table and decoded metadata, with no tensor read:
    ({name: {"dtype": "F32" | "F16" | ..., "shape": [int]}}, metadata dict). safetensors checks the header;
    the metadata is only decoded here, not checked (`load_model` does that). Raises ModelError."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    where = str(path)
    if not path.exists():
        raise ModelError(f"{where}: no such model file")
    if path.is_dir():
        raise ModelError(f"{where}: is a folder, not a model file")
    try:
        with safe_open(where, framework="numpy") as f:
            raw_meta = f.metadata()
            header = {}
            for name in f.keys():  # noqa: SIM118 - a safe_open handle is no dict: keys() is its table
                tensor = f.get_slice(name)
                header[name] = {"dtype": tensor.get_dtype(), "shape": list(tensor.get_shape())}
    except SafetensorError as exc:
        raise ModelError(f"{where}: {_header_problem(str(exc), path.stat().st_size)}") from None
    except OSError as exc:
        raise ModelError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    if raw_meta is None:
        raise ModelError(f"{where}: safetensors file without SFCN metadata (not an SFCN model)")
    meta = {}
    for key, value in raw_meta.items():  # safetensors guarantees str -> str
        try:
            meta[key] = json.loads(value)
        except (json.JSONDecodeError, RecursionError):  # RecursionError: nested deeper than Python's stack
            raise ModelError(f"{where}: metadata {key!r} is not valid JSON") from None
    return header, meta


def _header_problem(message: str, size: int) -> str:
    """safetensors' reason for refusing a header, in this module's words (it names no file)."""
    reason = message.removeprefix("Error while deserializing header: ")
    if reason == "header too small":
        return f"not a safetensors model file (only {size} bytes)"
    if "JSON" in reason or "UTF-8" in reason:
        return f"not a safetensors model file (header is not JSON of the safetensors layout: {reason})"
    if reason in ("invalid header length", "incomplete metadata, file not fully covered"):
        return f"truncated model file, or not a safetensors one ({size} bytes; safetensors: {reason})"
    return f"not a safetensors model file ({reason})"


def _member_widths(arch: dict) -> list:
    """The width of each member: ``member_widths``, else ``width`` for each of ``members`` (default 1)."""
    return arch.get("member_widths", [arch["width"]] * arch.get("members", 1))


def _check_metadata(meta: dict, where: str) -> None:
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise ModelError(f"{where}: model metadata lacks {', '.join(missing)}")
    if meta["format"] != MODEL_FORMAT:
        raise ModelError(f"{where}: not an SFCN model (format {meta['format']!r}, expected {MODEL_FORMAT!r})")
    if not isinstance(meta["version"], int) or meta["version"] > MODEL_VERSION or meta["version"] < 1:
        raise ModelError(
            f"{where}: model format version {meta['version']!r} is not supported "
            f"(this program reads 1..{MODEL_VERSION})"
        )
    arch = meta["architecture"]
    if not isinstance(arch, dict) or any(k not in arch for k in ARCHITECTURE_KEYS):
        raise ModelError(f"{where}: architecture must give {', '.join(ARCHITECTURE_KEYS)}, got {arch!r}")
    for k in ("in_channels", "n_labels", "n_neighbours"):
        if not isinstance(arch[k], int) or isinstance(arch[k], bool) or not 1 <= arch[k] <= 100_000:
            raise ModelError(f"{where}: architecture {k} must be a positive integer, got {arch[k]!r}")
    if not isinstance(arch["width"], (int, float)) or not 0 < arch["width"] <= 16:
        raise ModelError(f"{where}: architecture width must be in (0, 16], got {arch['width']!r}")
    if not isinstance(arch["dropout"], (int, float)) or not 0 <= arch["dropout"] < 1:
        raise ModelError(f"{where}: architecture dropout must be in [0, 1), got {arch['dropout']!r}")
    members = arch.get("members", 1)
    if not isinstance(members, int) or isinstance(members, bool) or not 1 <= members <= MAX_MEMBERS:
        raise ModelError(f"{where}: architecture members must be an integer in 1..{MAX_MEMBERS}, got {members!r}")
    widths = _member_widths(arch)
    if not isinstance(widths, list) or len(widths) != members or not all(
            isinstance(w, (int, float)) and not isinstance(w, bool) and 0 < w <= 16 for w in widths):
        raise ModelError(f"{where}: architecture member_widths must be {members} widths in (0, 16], "
                         f"got {widths!r:.200}")
    n_labels = arch["n_labels"]
    names = meta["label_names"]
    if not isinstance(names, list) or len(names) != n_labels or not all(isinstance(s, str) and s for s in names):
        raise ModelError(f"{where}: label_names must be {n_labels} non-empty strings, got {names!r:.200}")
    if len(set(names)) != len(names):
        raise ModelError(f"{where}: label_names has duplicates")
    colours = meta["label_colours"]
    ok = isinstance(colours, list) and len(colours) == n_labels
    ok = ok and all(
        isinstance(c, list) and len(c) == 3 and all(isinstance(v, int) and 0 <= v <= 255 for v in c) for c in colours
    )
    if not ok:
        raise ModelError(f"{where}: label_colours must be {n_labels} [r, g, b] triples in 0..255")
    cats = meta["categories"]
    if not isinstance(cats, dict) or not cats:
        raise ModelError(f"{where}: categories must be a non-empty {{category: [label ids]}} map")
    for cat, ids in cats.items():
        if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and 0 <= i < n_labels for i in ids):
            raise ModelError(f"{where}: categories[{cat!r}] must be a non-empty list of label ids in 0..{n_labels - 1}")
    adjacency = meta.get("label_adjacency", [])
    if not isinstance(adjacency, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(i, int) and not isinstance(i, bool) for i in p)
            and 0 <= p[0] < p[1] < n_labels for p in adjacency):
        raise ModelError(f"{where}: label_adjacency must be [i, j] label-id pairs with 0 <= i < j < {n_labels}")
    heads = arch.get("head_categories", [])
    if not isinstance(heads, list) or len(set(map(str, heads))) != len(heads) or not all(
            isinstance(h, str) and h in cats for h in heads):
        raise ModelError(f"{where}: architecture head_categories must be distinct categories of the model, "
                         f"got {heads!r:.200}")
    shared = arch.get("shared_labels", n_labels)
    if not _is_int(shared) or not 1 <= shared <= n_labels:
        raise ModelError(f"{where}: architecture shared_labels must be an integer in 1..{n_labels}, "
                         f"got {shared!r:.100}")
    own = arch.get("head_labels", {})
    if not isinstance(own, dict) or not all(c in heads and cats.get(c) == ids for c, ids in own.items()):
        raise ModelError(f"{where}: architecture head_labels must give heads of the model their category's "
                         f"label ids, got {own!r:.200}")
    for cat, ids in cats.items():
        if cat not in own and max(ids) >= shared:
            raise ModelError(f"{where}: categories[{cat!r}] has labels the shared output layer does not give "
                             f"(ids {shared}..) and no head_labels of its own")
        if cat in own and min(ids) < shared:
            raise ModelError(f"{where}: head_labels[{cat!r}] must be labels of its own (ids {shared}..), "
                             f"got {ids!r:.100}")
    if not isinstance(arch["sort_neighbours"], bool):
        raise ModelError(f"{where}: architecture sort_neighbours must be true or false, "
                         f"got {arch['sort_neighbours']!r}")
    c = arch["in_channels"]
    for key in ("input_mean", "input_std", "input_channels"):
        if key in meta and (not isinstance(meta[key], list) or len(meta[key]) != c):
            raise ModelError(f"{where}: {key} must have {c} entries (in_channels)")
    banks = meta.get("label_banks", [])
    if not isinstance(banks, list) or not all(
            isinstance(b, dict) and b.get("category") in cats and _is_int(b.get("rows")) and 1 <= b["rows"] <= 10**7
            and _is_int(b.get("k")) and 1 <= b["k"] <= 1000 for b in banks) or len(
            {b["category"] for b in banks}) != len(banks):
        raise ModelError(f"{where}: label_banks must be [{{category, rows, k}}] of distinct categories of the "
                         f"model, got {banks!r:.200}")
    _check_settings(meta, where)


# -- the settings the pipeline, evaluation and fine-tuning read later: checked here, so a file that loads works
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(v, n: int | None = None) -> bool:
    """``v`` is a JSON list of (``n``) finite numbers."""
    if not isinstance(v, list) or (n is not None and len(v) != n):
        return False
    try:
        a = np.asarray(v)
    except ValueError:  # ragged
        return False
    return a.ndim == 1 and (a.size == 0 or a.dtype.kind in "iuf") and bool(np.isfinite(a).all())


def _strings(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _check_settings(meta: dict, where: str) -> None:
    """The optional fields, once the required ones are known to be right."""
    arch = meta["architecture"]
    c, cats = arch["in_channels"], meta["categories"]
    for key in ("input_mean", "input_std"):
        if key in meta and not _numbers(meta[key]):
            raise ModelError(f"{where}: {key} must be {c} finite numbers")
    _check_preparation(meta, where)
    if "weights_dtype" in meta and meta["weights_dtype"] not in ("float32", "float16"):
        raise ModelError(f"{where}: weights_dtype must be \"float32\" or \"float16\", "
                         f"got {meta['weights_dtype']!r:.100}")

    settings = meta.get("graphcut", {})
    if not isinstance(settings, dict):
        raise ModelError(f"{where}: graphcut must be a JSON object {{smoothness, by_category, ...}}, "
                         f"got {settings!r:.100}")
    by_category = settings.get("by_category", {})
    if not isinstance(by_category, dict) or not all(cat in cats for cat in by_category):
        raise ModelError(f"{where}: graphcut.by_category must map categories of the model to smoothness values, "
                         f"got {by_category!r:.100}")
    values = [("graphcut.smoothness", "all categories", settings["smoothness"])] if "smoothness" in settings else []
    values += [("graphcut.by_category", cat, value) for cat, value in by_category.items()]
    for key, cat, value in values:
        if not (_is_number(value) and 0 <= value <= MAX_SMOOTHNESS):
            raise ModelError(f"{where}: bad graph-cut smoothness {value!r:.100} for {cat} in the metadata "
                             f"({key}: expected a number in 0..{MAX_SMOOTHNESS:g})")
    if "unseen_pair_cost" in settings:
        from .graphcut import GraphCutError, label_costs_from_adjacency

        cost = settings["unseen_pair_cost"]
        problem = None if _is_number(cost) else "expected a number"
        if problem is None:
            try:
                label_costs_from_adjacency(np.eye(2, dtype=bool), cost)  # the graph cut's own rule
            except GraphCutError as exc:
                problem = str(exc)
        if problem is not None:
            raise ModelError(f"{where}: bad graph-cut unseen_pair_cost {cost!r:.100} in the metadata ({problem})")

    inference = meta.get("inference", {})
    if not isinstance(inference, dict):
        raise ModelError(f"{where}: inference must be a JSON object {{variants, ...}}, got {inference!r:.100}")
    variants = inference.get("variants", 1)
    if not (_is_int(variants) and 1 <= variants <= MAX_VARIANTS):
        raise ModelError(f"{where}: bad inference variants {variants!r:.100} in the metadata "
                         f"(expected 1..{MAX_VARIANTS})")

    if "category_index" in meta:
        _check_category_index(meta["category_index"], c, cats, where)

    members = arch.get("members", 1)
    ensemble = meta.get("ensemble")
    if ensemble is not None:
        if not isinstance(ensemble, list) or not all(isinstance(m, dict) for m in ensemble) or (
                members > 1 and len(ensemble) != members):
            raise ModelError(f"{where}: ensemble must list {members} members' {{training, input_mean, ...}}")
        for k, member in enumerate(ensemble):
            for key in ("input_mean", "input_std"):
                if key in member and not _numbers(member[key], c):
                    raise ModelError(f"{where}: ensemble[{k}].{key} must be {c} finite numbers")
    trainings = [("training", meta.get("training", {}))]
    trainings += [(f"ensemble[{k}].training", m.get("training") or {}) for k, m in enumerate(ensemble or [])]
    for name, training in trainings:
        _check_training(training, name, where)


def preparation_metadata(meta: dict, where: str) -> tuple[object, str]:
    """The preparation a model's metadata asks for, as `prepare.PrepSettings.from_dict` reads it: its
    ``prep_settings``, else (older files) a dict of the split-out ``work_faces``, ``feature_settings`` and
    ``pyramid_settings``' levels, n_neighbours and seed; and the names of those keys, for messages. Not
    checked beyond ``pyramid_settings`` being an object (`load_model` checks the rest)."""
    if "prep_settings" in meta:
        return meta["prep_settings"], "prep_settings"
    data = {}
    pyramid = meta.get("pyramid_settings", {})
    if not isinstance(pyramid, dict):
        raise ModelError(f"{where}: pyramid_settings must be a JSON object, got {pyramid!r:.100}")
    if "work_faces" in meta:
        data["work_faces"] = meta["work_faces"]
    if "feature_settings" in meta:
        data["features"] = meta["feature_settings"]
    data.update({k: pyramid[k] for k in ("levels", "n_neighbours", "seed") if k in pyramid})
    return data, "feature_settings, pyramid_settings or work_faces"


def prep_settings_for(model: LoadedModel) -> PrepSettings:
    """The `prepare.PrepSettings` the model was trained with (`preparation_metadata`)."""
    from .prepare import PrepSettings

    where = model.path or "<model>"
    data, _ = preparation_metadata(model.metadata, where)
    try:
        return PrepSettings.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: bad preparation settings in the metadata ({exc})") from None


def _check_preparation(meta: dict, where: str) -> None:
    """The preparation `prep_settings_for` reads (`preparation_metadata`) must parse, fit the network (its
    pyramid levels and neighbours, its input channels) and stay in range."""
    from .features import channel_names
    from .prepare import PrepSettings

    arch = meta["architecture"]
    data, name = preparation_metadata(meta, where)
    features = data.get("features", {}) if isinstance(data, dict) else {}
    problem = None
    if not isinstance(data, dict):
        problem = f"not a JSON object: {data!r:.100}"
    elif not isinstance(features, dict):
        problem = f"features must be a JSON object, got {features!r:.100}"
    elif not all(_is_int(data[k]) for k in ("levels", "n_neighbours", "seed") if k in data):
        problem = "levels, n_neighbours and seed must be integers"
    elif data.get("work_faces") is not None and not (_is_int(data["work_faces"])
                                                      and 4 <= data["work_faces"] <= MAX_WORK_FACES):
        problem = f"work_faces must be null or an integer in 4..{MAX_WORK_FACES}, got {data['work_faces']!r:.100}"
    elif features.get("n_targets") is not None and not (_is_int(features["n_targets"]) and features["n_targets"] >= 1):
        problem = f"features.n_targets must be null or an integer >= 1, got {features['n_targets']!r:.100}"
    elif not (_is_int(features.get("seed", 0)) and _is_int(data.get("seed", 0))
              and 0 <= features.get("seed", 0) < 2**63 and 0 <= data.get("seed", 0) < 2**63):
        problem = "seeds must be integers in 0..2^63-1"
    elif not _strings(features.get("extra", [])):
        problem = "features.extra must be a list of feature group names"
    if problem is None:
        try:
            settings = PrepSettings.from_dict(data)
        except (TypeError, ValueError) as exc:
            problem = str(exc)
    if problem is None and settings.levels != 2 * N_STAGES:
        problem = f"levels {settings.levels}, the network pools {N_STAGES} times (levels {2 * N_STAGES})"
    if problem is None and settings.n_neighbours != arch["n_neighbours"]:
        problem = f"n_neighbours {settings.n_neighbours}, the architecture's is {arch['n_neighbours']}"
    if problem is not None:
        raise ModelError(f"{where}: bad preparation settings in the metadata ({name}: {problem})")
    computed = channel_names(settings.features)
    channels = meta.get("input_channels", list(computed))
    unknown = [ch for ch in channels if ch not in computed]
    if not _strings(channels) or unknown:
        raise ModelError(f"{where}: input_channels {unknown[:3] or channels[:3]!r:.200} are not channels the "
                         f"preparation computes ({', '.join(settings.features.extra) or 'no'} extra groups)")
    if len(channels) != arch["in_channels"]:
        raise ModelError(f"{where}: the network takes {arch['in_channels']} channels, the preparation gives "
                         f"{len(channels)}")


def _check_category_index(index, c: int, cats: dict, where: str) -> None:
    from .category import CategoryIndexError, classify

    problem = None
    if not isinstance(index, dict):
        problem = "not a JSON object"
    elif not (_numbers(index.get("mean"), c) and _numbers(index.get("std"), c) and all(v > 0 for v in index["std"])):
        problem = f"mean and std must be {c} finite numbers (std > 0)"
    elif not (isinstance(index.get("descriptors"), list) and index["descriptors"]
              and all(_numbers(d, c) for d in index["descriptors"])):
        problem = f"descriptors must be one or more lists of {c} finite numbers"
    elif "others" in index and not _strings(index["others"]):
        problem = "others must be a list of category names"
    elif "subdivided" in index and not isinstance(index["subdivided"], bool):
        problem = "subdivided must be true or false"
    elif not (_strings(index.get("categories")) and len(index["categories"]) == len(index["descriptors"])
              and all(cat in cats or cat in index.get("others", ()) for cat in index["categories"])):
        problem = "categories must name a category of the model (or of its others) for each descriptor"
    else:
        try:
            classify(index, np.zeros(c))  # the automatic choice's own reading
        except CategoryIndexError as exc:
            problem = str(exc)
    if problem is not None:
        raise ModelError(f"{where}: bad category_index in the metadata ({problem})")


def _check_training(training, name: str, where: str) -> None:
    """What `sfcn eval` (seen shapes), `sfcn finetune` (shapes, dataset, preparation) and resuming read."""
    def bad(key, expected):
        raise ModelError(f"{where}: {name}.{key} must be {expected}, got {training[key]!r:.100}")

    if not isinstance(training, dict):
        raise ModelError(f"{where}: {name} must be a JSON object, got {training!r:.100}")
    for key in ("train_shapes", "val_shapes", "test_shapes", "extra_features"):
        if training.get(key) is not None and not _strings(training[key]):
            bad(key, "a list of strings")
    if training.get("dataset") is not None and not isinstance(training["dataset"], str):
        bad("dataset", "a folder name")
    for key in ("epoch", "augment", "levels", "n_neighbours"):
        if key in training and not (_is_int(training[key]) and training[key] >= (1 if key == "augment" else 0)):
            bad(key, "a non-negative integer" if key != "augment" else "a positive integer")
    if training.get("work_faces") is not None and not _is_int(training["work_faces"]):
        bad("work_faces", "null or an integer")


def load_model(path) -> LoadedModel:
    """Read a model file, check it in full and return its weights (float32) and metadata; torch is not
    imported (`LoadedModel.net` builds the torch network when something asks for it).

    Refuses with ModelError naming the file and the problem: missing, not safetensors, truncated, metadata
    missing or of another version, tensors missing, extra or of the wrong shape for the architecture,
    non-finite weights, labels or colours absent."""
    from safetensors import SafetensorError

    where = str(path)
    header, meta = read_header(path)
    _check_metadata(meta, where)
    arch = meta["architecture"]
    try:
        expected = parameter_shapes(arch, _member_widths(arch))
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: cannot build the architecture {meta['architecture']!r} ({exc})") from None
    for i, bank in enumerate(meta.get("label_banks", [])):
        expected[f"{BANK_PREFIX}{i}.features"] = (bank["rows"], arch["in_channels"])
        expected[f"{BANK_PREFIX}{i}.labels"] = (bank["rows"],)
    names = set(header)
    missing = sorted(set(expected) - names)
    extra = sorted(names - set(expected))
    if missing or extra:
        raise ModelError(
            f"{where}: tensors do not match the architecture (missing {missing[:4]}, unexpected {extra[:4]})"
        )
    for name, shape in expected.items():
        stored = tuple(header[name].get("shape", ()))
        if stored != shape:
            raise ModelError(f"{where}: tensor {name} has shape {stored}, the architecture needs {shape}")
        if header[name].get("dtype") not in ("F32", "F16", "BF16"):
            raise ModelError(f"{where}: tensor {name} has dtype {header[name].get('dtype')}, expected a float type")
    try:
        bfloat16 = any(h.get("dtype") == "BF16" for h in header.values())
        if bfloat16:
            require_torch(f"{where}: reading its bfloat16 tensors")
        tensors = _read_tensors(Path(path).read_bytes(), bfloat16)
    except (SafetensorError, ValueError, RuntimeError, OSError) as exc:
        raise ModelError(f"{where}: cannot read the tensors ({exc})") from None
    for name, tensor in tensors.items():
        if not np.isfinite(tensor).all():
            raise ModelError(f"{where}: tensor {name} has NaN or infinite values")
    for name, tensor in tensors.items():
        if name.rsplit(".", 1)[-1] == "input_std" and (tensor <= 0).any():
            raise ModelError(f"{where}: {name} has non-positive values")
    for name, tensor in tensors.items():
        key = name.rsplit(".", 1)[-1]
        if key not in ("input_mean", "input_std"):
            continue
        stated = meta.get(key)  # a single network's, or an ensemble's member 0's
        if name.startswith("members.") and isinstance(meta.get("ensemble"), list):
            k = int(name.split(".")[1])
            member = meta["ensemble"][k] if k < len(meta["ensemble"]) else {}
            stated = member.get(key, stated) if isinstance(member, dict) else stated  # older files: one for all
        if stated is not None and not np.allclose(stated, tensor, rtol=1e-5, atol=1e-7):
            raise ModelError(f"{where}: metadata {key} disagrees with the tensor {name}")
    banks = {}
    for i, bank in enumerate(meta.get("label_banks", [])):
        features, labels = tensors.pop(f"{BANK_PREFIX}{i}.features"), tensors.pop(f"{BANK_PREFIX}{i}.labels")
        ids = meta["categories"][bank["category"]]
        if np.any(labels != np.round(labels)) or not np.isin(labels, ids).all():
            raise ModelError(f"{where}: {BANK_PREFIX}{i}.labels holds ids that are not labels of "
                             f"{bank['category']} ({ids})")
        banks[bank["category"]] = (features, labels.astype(np.int64))
    return LoadedModel(meta, where, weights=tensors, banks=banks)


def _read_tensors(data: bytes, bfloat16: bool) -> dict[str, np.ndarray]:
    """A safetensors file's tensors as writable float32 arrays; numpy has no bfloat16, so a file with
    such tensors is read through torch (where it is installed: `load_model` checks)."""
    if bfloat16:
        from safetensors.torch import load

        return {k: v.float().numpy() for k, v in load(data).items()}
    from safetensors.numpy import load

    return {k: np.array(v, dtype=np.float32) for k, v in load(data).items()}


# metadata that must agree for models to be members of one ensemble (the architecture apart from members)
ENSEMBLE_KEYS = ("label_names", "categories", "input_channels", "prep_settings")
# not the standardisation: each member standardises its input with its own training set's statistics
# (members trained on two preparations of the same shapes differ in them), kept per member in ``ensemble``


def combine_models(models: list[LoadedModel]) -> tuple[SFCNEnsemble, dict]:
    """An ensemble of ``models`` (2 or more single networks of one architecture apart from the width, and
    of the same labels, categories, input channels, preparation and standardisation: runs on the same data
    that differ in their seed, or also in width) and its metadata for
    `save_model`: the first model's, with ``ensemble`` listing each member's training and validation
    (their ``validation`` is no figure of the ensemble, so the top-level one is dropped), and its
    ``finetune`` report where it has heads. Raises
    ModelError naming the model that does not fit."""
    from .model import SFCNEnsemble

    if len(models) < 2:
        raise ModelError(f"an ensemble needs at least 2 models, got {len(models)}")
    first = models[0]
    for m in models:
        if isinstance(m.net, SFCNEnsemble):
            raise ModelError(f"{m.path or '<model>'}: is an ensemble already; combine its members' files instead")
        if m.banks:
            raise ModelError(f"{m.path or '<model>'}: has the label banks of new categories "
                             f"({', '.join(m.banks)}); combine the models before fine-tuning them on new shapes")
    for m in models[1:]:
        where = m.path or "<model>"
        try:
            SFCNEnsemble([first.net, m.net])  # the architecture check, with this file named
        except ValueError as exc:
            raise ModelError(f"{where}: {exc}") from None
        for key in ENSEMBLE_KEYS:
            if m.metadata.get(key) != first.metadata.get(key):
                raise ModelError(f"{where}: its {key} differs from {first.path}'s "
                                 "(members must be runs on the same data)")
    meta = {k: v for k, v in first.metadata.items() if k not in ("validation", "ensemble", "code_version", "finetune")}
    meta["ensemble"] = [{"path": Path(m.path).name if m.path else None, "training": m.metadata.get("training"),
                         "validation": m.metadata.get("validation"),
                         **({"finetune": m.metadata["finetune"]} if "finetune" in m.metadata else {}),
                         "input_mean": [float(v) for v in m.net.input_mean.tolist()],
                         "input_std": [float(v) for v in m.net.input_std.tolist()]} for m in models]
    return SFCNEnsemble([m.net for m in models]), meta


def _code_version() -> str:
    from . import __version__

    version = __version__
    try:
        import subprocess

        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parents[1],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        if commit:
            version += f"+g{commit}"
    except (OSError, subprocess.SubprocessError):
        pass
    return version

