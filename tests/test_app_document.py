"""The viewer's model without any window: quantities, accuracy and label matching as `sfcn eval` does it,
and the compute process's message format."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app import document as doc
from app.compute import pack, unpack
from sfcn_core.labels import read_labels
from sfcn_core.read_mesh import load_mesh


@pytest.fixture(scope="module")
def human(sample_mesh_path):
    mesh = load_mesh(sample_mesh_path)
    return mesh, read_labels(str(sample_mesh_path).replace(".off", "_labels.txt"), mesh)


def test_area_accuracy_and_per_label_figures(human):
    mesh, truth = human
    rng = np.random.default_rng(1)
    predicted = np.where(rng.random(mesh.n_faces) < 0.7, truth.labels, rng.integers(0, len(truth.names), mesh.n_faces))
    n = len(truth.names)
    comp = doc.compare(predicted, truth.labels, mesh, n)
    areas = mesh.face_areas
    assert comp.accuracy == pytest.approx(areas[predicted == truth.labels].sum() / areas.sum(), abs=1e-12)
    assert comp.face_accuracy == np.count_nonzero(predicted == truth.labels) / mesh.n_faces  # every face labelled
    a = mesh.face_areas
    for k in range(n):
        hit = a[(predicted == k) & (truth.labels == k)].sum()
        assert comp.precision[k] == pytest.approx(hit / a[predicted == k].sum())
        assert comp.recall[k] == pytest.approx(hit / a[truth.labels == k].sum())
        assert comp.truth_area[k] == pytest.approx(a[truth.labels == k].sum() / a.sum())
    # unlabelled faces count for nothing
    partial = truth.labels.copy()
    partial[: mesh.n_faces // 2] = -1
    keep = partial >= 0
    expected = a[keep & (predicted == partial)].sum() / a[keep].sum()
    assert doc.compare(predicted, partial, mesh, n).accuracy == pytest.approx(expected)
    assert np.isnan(doc.compare(predicted, np.full(mesh.n_faces, -1), mesh, n).accuracy)  # shown as "-"
    with pytest.raises(ValueError, match=r"\(F,\)"):
        doc.compare(predicted[:-1], truth.labels[:-1], mesh, n)


def test_labels_matched_by_name_like_sfcn_eval():
    truth = np.array([0, 1, 2, -1, 1])
    truth_names = ["head", "torso", "tail"]
    model_names = ["Human/torso", "Human/head", "Human/hand"]
    ids = doc.match_label_ids(truth, truth_names, model_names, "Human")
    np.testing.assert_array_equal(ids, [1, 0, 3, -1, 0])  # "tail" is unknown: id 3 never equals a prediction


def test_document_quantities_and_shape_errors(human):
    mesh, truth = human
    d = doc.Document()
    seen = []
    d.currentChanged.connect(seen.append)
    d.set_mesh(mesh)
    d.add_quantity("area", mesh.face_areas, doc.SCALAR)
    d.set_current("area")
    assert seen[-1] == "area" and d.quantities["area"].colour_range() == pytest.approx(
        (mesh.face_areas.min(), mesh.face_areas.max()), rel=1e-6)
    with pytest.raises(ValueError, match=rf"\({mesh.n_faces},\)"):
        d.add_quantity("bad", np.zeros(3), doc.SCALAR)
    with pytest.raises(ValueError, match="kind"):
        d.add_quantity("bad", mesh.face_areas, "colourful")
    d.set_ground_truth("gt.txt", truth.labels, truth.names)
    assert d.shown_labels()[1] == truth.names  # ground truth is what an export writes before any Segment
    d.set_mesh(mesh)
    assert d.quantities == {} and d.ground_truth is None and d.current == ""


def test_features_become_quantities_with_their_names(human):
    from sfcn_core.features import FeatureSettings, channel_names, mesh_features

    mesh, _ = human
    settings = FeatureSettings(extra=("sdf",))
    names = channel_names(settings)
    features = mesh_features(mesh, settings)
    d = doc.Document()
    d.set_mesh(mesh)
    d.set_features(features, names)
    assert d.names("features") == list(names)
    np.testing.assert_array_equal(d.quantities["sdf_log"].values, features[:, names.index("sdf_log")])
    # the 95 thesis channels must come first, and the names must match the columns
    with pytest.raises(ValueError, match="thesis channels first"):
        d.set_features(features, names[::-1])
    with pytest.raises(ValueError, match="thesis channels first"):
        d.set_features(features[:, :96], names)


def test_compute_messages_round_trip_without_pickle():
    arrays = {"a": np.arange(6, dtype=np.int64).reshape(2, 3), "b": np.linspace(0, 1, 5, dtype=np.float32),
              "mask": np.array([True, False, True]), "empty": np.zeros((0, 4), np.float64),
              "strided": np.arange(20, dtype=np.uint8)[::3], "scalar": np.array(7, dtype=np.int32)}
    message = pack({"op": "x", "n": [1, 2]}, arrays)
    meta, out = unpack(bytes(message))
    assert meta == {"op": "x", "n": [1, 2]}
    assert set(out) == set(arrays)
    for k in arrays:
        np.testing.assert_array_equal(out[k], arrays[k])
        assert out[k].dtype == arrays[k].dtype and out[k].shape == arrays[k].shape
        assert out[k].flags.writeable  # its own copy, not a view of the message
    out["a"][0, 0] = 99  # and writing it changes nothing else
    assert unpack(bytes(message))[1]["a"][0, 0] == 0
    with pytest.raises(ValueError, match="pickle"):
        pack({"op": "x"}, {"o": np.array([{"evil": 1}], dtype=object)})
    # a message crafted by hand that declares an object array, or an array longer than the message
    for spec in (["o", "|O", [1], 0], ["big", "<f8", [10 ** 6], 0]):
        head = json.dumps({"meta": {}, "arrays": [spec]}).encode()
        hostile = len(head).to_bytes(8, "little") + head + bytes(64)
        with pytest.raises(ValueError, match="pickle|does not fit"):
            unpack(hostile)
