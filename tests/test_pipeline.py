"""segment() end to end with a small real model trained in the session: shapes, carrying back, category
choice, graph cut, cancellation, model lookup."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny_model import PSB19, SAMPLES, TINY_WORK_FACES, tiny_model_path

from sfcn_core import graphcut, labels, models, pipeline
from sfcn_core.errors import Cancelled
from sfcn_core.features import N_CHANNELS
from sfcn_core.metrics import area_accuracy
from sfcn_core.model import SFCN, mesh_logits
from sfcn_core.pipeline import segment
from sfcn_core.prepare import PreparationWarning, PrepSettings, prepare_mesh
from sfcn_core.read_mesh import load_mesh


@pytest.fixture(scope="module")
def tiny():
    return pipeline.load_models([tiny_model_path()])[0]


@pytest.fixture(scope="module")
def plier():
    return load_mesh(SAMPLES / "plier_214.off")  # 7,604 faces: simplified to the model's 2,000


def test_variants_average_the_logits_of_other_preparations(tiny, plier):
    from sfcn_core.prepare import variant_settings

    ids = tiny.categories["Plier"]
    one = segment(plier, tiny, category="Plier", graphcut=False)
    two = segment(plier, tiny, category="Plier", graphcut=False, variants=2)
    settings = pipeline.prep_settings_for(tiny)
    other = prepare_mesh(plier, variant_settings(settings, 1))
    assert other.work_mesh.n_faces != one.prepared.work_mesh.n_faces  # another work mesh: a real second view
    carried = [mesh_logits(tiny.net, p.features, p.pyramid)[:, ids].astype(np.float64)[p.to_work]
               for p in (one.prepared, other)]
    mean = (carried[0] + carried[1]) / 2
    expected = np.exp(mean - mean.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(two.probabilities, expected, atol=1e-5)
    assert (two.predicted != one.predicted).any()  # the second view changes some faces
    assert two.prepared.work_mesh.n_faces == one.prepared.work_mesh.n_faces  # features shown: variant 0
    with pytest.raises(ValueError, match="variants must be an integer >= 1"):
        segment(plier, tiny, category="Plier", variants=0)
    assert one.variants == 1 and two.variants == 2
    # the model's metadata gives the default; an explicit argument wins
    stored = models.LoadedModel(net=tiny.net, metadata={**tiny.metadata, "inference": {"variants": 2}}, path="m")
    by_default = segment(plier, stored, category="Plier", graphcut=False)
    assert by_default.variants == 2
    np.testing.assert_array_equal(by_default.probabilities, two.probabilities)
    assert segment(plier, stored, category="Plier", graphcut=False, variants=1).variants == 1
    bad = models.LoadedModel(net=tiny.net, metadata={**tiny.metadata, "inference": {"variants": "2"}}, path="m")
    with pytest.raises(models.ModelError, match="m: bad inference variants '2'"):
        segment(plier, bad, category="Plier")


def _random_model(path, label_names, categories, seed=0):
    torch.manual_seed(seed)
    net = SFCN(N_CHANNELS, len(label_names), 8, width=0.0625)
    meta = {"label_names": label_names, "label_colours": labels.palette(len(label_names)).tolist(),
            "categories": categories, "prep_settings": PrepSettings(work_faces=1000).to_dict()}
    models.save_model(path, net, meta)
    return models.load_model(path)


def test_segment_shapes_and_carrying_back(tiny, plier):
    stages = []
    threads = torch.get_num_threads()
    seg = segment(plier, tiny, category="Plier", progress=lambda s, f: stages.append((s, f)))
    assert torch.get_num_threads() == threads  # the forward pass's own thread count is restored
    f, ids = plier.n_faces, tiny.categories["Plier"]
    assert seg.category == "Plier" and seg.category_scores == {"Plier": 1.0}
    assert seg.label_ids == ids and seg.label_names == [tiny.label_names[i] for i in ids]
    assert seg.probabilities.shape == (f, len(ids)) and seg.probabilities.dtype == np.float32
    np.testing.assert_allclose(seg.probabilities.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(seg.predicted, seg.probabilities.argmax(axis=1))
    assert seg.refined.shape == (f,) and seg.refined.min() >= 0 and seg.refined.max() < len(ids)
    np.testing.assert_array_equal(seg.labels, seg.refined)
    # the work mesh's results reach every triangle through to_work
    prepared = seg.prepared
    assert prepared.simplified and prepared.work_mesh.n_faces <= 1.1 * TINY_WORK_FACES
    assert seg.features.shape == (f, N_CHANNELS)
    np.testing.assert_array_equal(seg.features, prepared.features[prepared.to_work])
    # probabilities are the restricted softmax of the network's own logits, carried back
    logits = mesh_logits(tiny.net, prepared.features, prepared.pyramid)[:, ids].astype(np.float64)
    expected = np.exp(logits - logits.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(seg.probabilities, expected[prepared.to_work], atol=1e-5)
    # the graph cut is graphcut.Refiner's answer on the input mesh at the model's smoothness
    np.testing.assert_array_equal(seg.refined, graphcut.refine(plier, seg.probabilities, seg.smoothness))
    assert seg.smoothness == graphcut.DEFAULT_SMOOTHNESS
    assert set(seg.seconds) == {"features", "pyramid", "network", "graphcut", "total"}
    assert all(v >= 0 for v in seg.seconds.values())
    assert seg.seconds["total"] >= seg.seconds["network"] + seg.seconds["graphcut"]
    assert [s for s, _ in stages if _ == 1.0] == ["features", "pyramid", "network", "graphcut"]
    counts = seg.label_counts()
    assert list(counts) == seg.label_names and sum(counts.values()) == plier.n_source_faces


def test_no_graphcut_and_smoothness(tiny, plier):
    seg = segment(plier, tiny, category="plier", graphcut=False)  # category names are case-insensitive
    assert seg.category == "Plier" and seg.refined is None
    np.testing.assert_array_equal(seg.labels, seg.predicted)
    assert seg.seconds["graphcut"] == 0.0
    smooth = segment(plier, tiny, category="Plier", smoothness=50.0)
    assert smooth.smoothness == 50.0
    # a strong smoothness leaves fewer label boundaries than the arg-max
    a, b = plier.face_adjacency.T
    assert (smooth.refined[a] != smooth.refined[b]).sum() < (seg.predicted[a] != seg.predicted[b]).sum()
    # the lazy refiner of a run without graph cut gives the same cut
    np.testing.assert_array_equal(seg.refiner.refine(50.0), smooth.refined)


def test_windings_from_elsewhere_give_the_same_segmentation(tiny, plier):
    """An inside-out file, or one with mixed windings, is segmented as the file it came from: features
    and the graph cut's convex/concave test read the orientation (`repair.orient_faces`)."""
    from sfcn_core.mesh import from_arrays

    reference = segment(plier, tiny, category="Plier")
    mixed = plier.faces.copy()
    flip = np.random.default_rng(4).random(plier.n_faces) < 0.3
    mixed[flip] = plier.faces[flip][:, ::-1]
    for faces, n_reversed in ((plier.faces[:, ::-1], plier.n_faces), (mixed, int(flip.sum()))):
        other = from_arrays(plier.vertices, faces, path="reversed.ply")
        with pytest.warns(PreparationWarning, match=f"reversed.ply: reversed {n_reversed:,} of 7,604 triangles"):
            seg = segment(other, tiny, category="Plier")
        assert seg.mesh is other  # the result is about the user's mesh, their windings untouched
        assert "reversed" in seg.warning
        np.testing.assert_array_equal(seg.probabilities, reference.probabilities)
        np.testing.assert_array_equal(seg.refined, reference.refined)
        np.testing.assert_array_equal(seg.refiner.refine(8.0), reference.refiner.refine(8.0))
    convex = from_arrays(plier.vertices, plier.faces[:, ::-1]).face_adjacency_convex
    assert (convex != plier.face_adjacency_convex).mean() > 0.5  # what the cut would read unoriented


def test_placement_and_scale_do_not_change_the_segmentation(tiny, plier):
    """The same shape moved far from the origin, or scaled by 1000 or 1/1000, gives the same segmentation
    (`repair.normalise_placement`: the decimator and the ray caster are not invariant themselves;
    BENCHMARKS.md, "Meshes from elsewhere")."""
    from sfcn_core.mesh import from_arrays

    reference = segment(plier, tiny, category="Plier")
    for vertices in (plier.vertices * 1000.0, plier.vertices * 1e-3, plier.vertices + 5000.0):
        seg = segment(from_arrays(vertices, plier.faces), tiny, category="Plier")
        np.testing.assert_allclose(seg.probabilities, reference.probabilities, atol=1e-5)
        np.testing.assert_array_equal(seg.refined, reference.refined)


def test_split_vertices_give_the_same_segmentation(tiny, plier):
    """A file whose vertices are split (seams, a triangle soup) is segmented as the joined surface
    (`repair.merge_coincident_vertices`): unjoined, its geodesics would stop at every seam."""
    from sfcn_core.mesh import from_arrays

    reference = segment(plier, tiny, category="Plier")
    soup = from_arrays(plier.vertices[plier.faces.reshape(-1)], np.arange(3 * plier.n_faces).reshape(-1, 3))
    n_duplicates = 3 * plier.n_faces - np.unique(plier.faces).size
    with pytest.warns(PreparationWarning, match=f"<array mesh>: joined {n_duplicates:,} duplicate vertices"):
        seg = segment(soup, tiny, category="Plier")
    agree = area_accuracy(plier, seg.labels, reference.labels)
    assert agree > 0.97, agree
    assert seg.mesh is soup and seg.prepared.mesh.n_components == plier.n_components


def test_automatic_category_is_the_nearest_training_shape(tiny):
    """With a category index (sfcn train writes one for a joint model), the category is that of the
    nearest training shape's descriptor: each training shape gets its own category, with scores from
    sfcn_core.category.classify."""
    from sfcn_core.category import classify, shape_descriptor

    assert "category_index" in tiny.metadata
    for stem, truth in (("human_9", "Human"), ("plier_214", "Plier")):
        seg = segment(load_mesh(SAMPLES / f"{stem}.off"), tiny, graphcut=False)
        prepared = seg.prepared
        expected = classify(tiny.metadata["category_index"],
                            shape_descriptor(prepared.features, prepared.work_mesh.face_areas))
        assert seg.category_scores == pytest.approx(expected, abs=1e-9)
        assert seg.category == truth == max(expected, key=expected.get)


def test_automatic_category_across_models_with_other_shapes_in_an_index(tiny, tmp_path):
    """Two models, each scoring by its category index: the second's index holds the first's Human shapes
    under a category of its own "others" (as the COSEG model's index holds the PSB shapes), so a human
    scores low on the second model's categories and goes to the first model, whose network alone gives
    its probabilities."""
    from sfcn_core.category import classify, scores_need_logits, shape_descriptor

    index = tiny.metadata["category_index"]
    renamed = ["PSB/Human" if c == "Human" else c for c in index["categories"]]
    meta = {**tiny.metadata, "category_index": {**index, "categories": renamed, "others": ["PSB/Human"]}}
    models.save_model(tmp_path / "other.safetensors", tiny.net, meta)
    other = models.load_model(tmp_path / "other.safetensors")  # "others" passes the metadata check
    assert not scores_need_logits(other) and not scores_need_logits(tiny)
    human = load_mesh(SAMPLES / "human_9.off")
    alone = segment(human, other, graphcut=False)
    assert "PSB/Human" not in alone.category_scores and alone.category != "Human"  # its nearest is an other
    both = segment(human, [other, tiny], graphcut=False)
    assert both.model is tiny and both.category == "Human"
    alone = segment(human, tiny, category="Human", graphcut=False)
    np.testing.assert_array_equal(both.probabilities, alone.probabilities)
    prepared = both.prepared
    expected = classify(index, shape_descriptor(prepared.features, prepared.work_mesh.face_areas))
    assert both.category_scores["Human"] == pytest.approx(expected["Human"], abs=1e-9)
    # a category of the index that is neither the model's nor listed in "others" is refused at writing
    bad = {**meta, "category_index": {**index, "categories": renamed}}
    with pytest.raises(models.ModelError, match="bad category_index"):
        models.save_model(tmp_path / "bad.safetensors", tiny.net, bad)


def test_automatic_category_by_the_index_runs_only_the_chosen_head(monkeypatch):
    """The bundled model chooses by its category index (no logits read) and has a head per category: the
    automatic run does one forward pass, the chosen category's head, and gives what the run given that
    category gives."""
    from sfcn_core.category import scores_need_logits

    model = pipeline.load_models([PSB19])[0]
    assert not scores_need_logits(model) and "Human" in model.head_categories
    mesh = load_mesh(SAMPLES / "human_9.off")
    passes = []
    run = pipeline.mesh_logits

    def counted(*args, category=None):  # the real forward pass, each call recorded
        passes.append(category)
        return run(*args, category=category)

    monkeypatch.setattr(pipeline, "mesh_logits", counted)
    auto = segment(mesh, model, graphcut=False, variants=1)
    auto_passes = list(passes)
    given = segment(mesh, model, category=auto.category, graphcut=False, variants=1)
    assert auto.category == "Human" and auto_passes == ["Human"] and passes == ["Human", "Human"]
    np.testing.assert_array_equal(auto.probabilities, given.probabilities)
    np.testing.assert_array_equal(auto.predicted, given.predicted)


def test_automatic_category_without_an_index_is_the_largest_label_group(tiny):
    tiny = models.LoadedModel({k: v for k, v in tiny.metadata.items() if k != "category_index"}, tiny.path,
                              weights=tiny.weights)
    for stem in ("human_9", "plier_214"):
        mesh = load_mesh(SAMPLES / f"{stem}.off")
        seg = segment(mesh, tiny, graphcut=False)
        prepared = seg.prepared
        logits = mesh_logits(tiny.net, prepared.features, prepared.pyramid).astype(np.float64)
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        area = np.zeros(prepared.work_mesh.n_faces)
        np.add.at(area, prepared.to_work, mesh.face_areas)
        expected = {c: float((p[:, ids].sum(axis=1) * area).sum() / area.sum()) for c, ids in tiny.categories.items()}
        assert seg.category_scores == pytest.approx(expected, abs=1e-6)
        assert sum(seg.category_scores.values()) == pytest.approx(1.0)
        assert seg.category == max(expected, key=expected.get)
        assert seg.label_names == [tiny.label_names[i] for i in tiny.categories[seg.category]]


def test_several_models_prefer_the_specialist(tmp_path, tiny):
    joint = _random_model(tmp_path / "joint.safetensors", ["Cup/body", "Cup/handle", "Vase/body"],
                          {"Cup": [0, 1], "Vase": [2]})
    cup = _random_model(tmp_path / "cup.safetensors", ["Cup/body", "Cup/handle"], {"Cup": [0, 1]}, seed=1)
    chosen, category = pipeline.model_for_category([joint, cup], "cup")
    assert chosen is cup and category == "Cup"
    assert pipeline.model_for_category([joint, cup], "Vase")[0] is joint
    with pytest.raises(models.ModelError, match="no category 'Chair'.*Cup, Vase"):
        pipeline.model_for_category([joint, cup], "Chair")
    mesh = load_mesh(SAMPLES / "glasses_52.off")
    seg = segment(mesh, [joint, cup, tiny], graphcut=False)
    assert set(seg.category_scores) == {"Cup", "Vase", "Human", "Plier"}
    assert seg.category == max(seg.category_scores, key=seg.category_scores.get)
    assert seg.probabilities.shape == (mesh.n_faces, len(seg.label_names))
    with pytest.raises(models.ModelError, match="no category"):
        segment(mesh, tiny, category="Chair")


@pytest.mark.parametrize("stop_after", ["features", "pyramid", "network", "graphcut"])
def test_cancel_between_stages(tiny, stop_after):
    mesh = load_mesh(SAMPLES / "human_9.off")
    reached = []
    flag = {"stop": False}

    def progress(stage, fraction):
        reached.append(stage)
        if stage == stop_after and fraction == 1.0:
            flag["stop"] = True

    with pytest.raises(Cancelled):
        segment(mesh, tiny, category="Human", progress=progress, cancel=lambda: flag["stop"])
    later = pipeline.STAGES[pipeline.STAGES.index(stop_after) + 1:]
    assert stop_after in reached and not set(later) & set(reached)


def test_model_lookup_and_prep_settings(tmp_path, tiny):
    path = tiny_model_path()
    again = pipeline.load_models([path])[0]
    assert again is tiny  # loaded once per process while the file is unchanged
    settings = pipeline.prep_settings_for(tiny)
    assert settings.work_faces == TINY_WORK_FACES
    assert settings == PrepSettings.from_dict(tiny.metadata["prep_settings"])
    # an unsimplified preparation has the same pipeline path: identity map
    mesh = load_mesh(SAMPLES / "octopus_125.off")  # 2,682 faces > 2,000: simplified
    assert prepare_mesh(mesh, settings).simplified
    assert pipeline.strip_category("Human/head", "Human") == "head"
    assert pipeline.strip_category("Human/head", "Plier") == "Human/head"
    assert pipeline.strip_category("head") == "head"
    if not models.bundled_model_paths():
        with pytest.raises(models.ModelError, match="no bundled model"):
            pipeline.load_default_models()
    with pytest.raises(models.ModelError, match="no such model file"):
        pipeline.load_models([tmp_path / "missing.safetensors"])


def test_smoothness_per_category_from_the_metadata(tmp_path, plier):
    model = _random_model(tmp_path / "m.safetensors", ["Cup/body", "Cup/handle", "Plier/a", "Plier/b"],
                          {"Cup": [0, 1], "Plier": [2, 3]})
    meta = dict(model.metadata, graphcut={"smoothness": 2.0, "by_category": {"Plier": 7.5}})
    models.save_model(tmp_path / "m2.safetensors", model.net, meta)
    model = models.load_model(tmp_path / "m2.safetensors")
    assert pipeline.model_smoothness(model, "Plier") == 7.5
    assert pipeline.model_smoothness(model, "Cup") == 2.0
    seg = segment(plier, model, category="Plier")
    assert seg.smoothness == 7.5
    np.testing.assert_array_equal(seg.refined, graphcut.refine(plier, seg.probabilities, 7.5))
    bad = dict(meta, graphcut={"smoothness": 2.0, "by_category": {"Plier": "lots"}})
    with pytest.raises(models.ModelError, match="bad graph-cut smoothness .* Plier"):  # refused when written
        models.save_model(tmp_path / "bad.safetensors", model.net, bad)


def test_model_with_extra_channels_gets_them_at_inference(tmp_path, plier):
    from sfcn_core.features import FeatureSettings, channel_names

    settings = PrepSettings(work_faces=1000, features=FeatureSettings(extra=("sdf", "curvature")))
    names = channel_names(settings.features)
    torch.manual_seed(0)
    net = SFCN(len(names), 2, 8, width=0.0625)
    meta = {"label_names": ["Plier/a", "Plier/b"], "label_colours": labels.palette(2).tolist(),
            "categories": {"Plier": [0, 1]}, "prep_settings": settings.to_dict(), "input_channels": list(names)}
    models.save_model(tmp_path / "extra.safetensors", net, meta)
    model = models.load_model(tmp_path / "extra.safetensors")
    seg = segment(plier, model, category="Plier", graphcut=False)
    assert seg.feature_names == names and seg.features.shape == (plier.n_faces, N_CHANNELS + 6)
    prepared = prepare_mesh(plier, settings)
    np.testing.assert_array_equal(seg.prepared.features, prepared.features)
    # the same network on the same input gives the same probabilities
    logits = mesh_logits(model.net, prepared.features, prepared.pyramid)
    expected = torch.softmax(torch.as_tensor(logits, dtype=torch.float64), dim=1).numpy()[prepared.to_work]
    np.testing.assert_allclose(seg.probabilities, expected, atol=1e-5)


@pytest.mark.parametrize("name", ["human_9", "chair_114", "plier_214"])
def test_noisy_scan_is_smoothed_and_segmented_like_the_clean_file(name, monkeypatch):
    """Vertex noise of 0.3% of the diagonal (a raw scan) with the bundled model and the automatic category:
    the preparation smooths it (`prepare.denoise`) and says so; the category is the clean file's and the
    accuracy within 7 points of it. Unsmoothed, the same file gets another category (Chair, Plier) or loses
    accuracy (Human: 3.5 points with the Human heads of 2026-12-25, which hold better under noise; 7 with
    those before them)."""
    from sfcn_core.evaluate import truth_ids
    from sfcn_core.mesh import from_arrays

    bundled = pipeline.load_default_models()
    path = SAMPLES / f"{name}.off"
    clean = load_mesh(path)
    truth = labels.read_labels(labels.find_labels_beside(path), clean)
    diagonal = np.linalg.norm(np.ptp(clean.vertices, axis=0))
    noise = np.random.default_rng(0).normal(0, 3e-3 * diagonal, clean.vertices.shape)
    noisy = from_arrays(clean.vertices + noise, clean.faces, path="scan.ply")

    def accuracy(seg, mesh):
        return area_accuracy(mesh, seg.labels, truth_ids(truth.labels, truth.names, seg.label_names,
                                                                 seg.category))

    reference = segment(clean, bundled)
    assert reference.warning is None
    with pytest.warns(PreparationWarning, match=r"scan.ply: smoothed vertex noise with \d+ Taubin steps"):
        seg = segment(noisy, bundled)
    assert seg.category == reference.category
    assert accuracy(seg, noisy) > accuracy(reference, clean) - 0.07
    assert np.array_equal(seg.prepared.mesh.faces, noisy.faces)  # only the vertices moved

    monkeypatch.setattr("sfcn_core.prepare.denoise", lambda mesh: (mesh, None))
    # a new mesh object: the repairs of ``noisy`` are kept (prepare.repair_mesh)
    unsmoothed = segment(from_arrays(noisy.vertices, noisy.faces, path="scan.ply"), bundled)
    assert unsmoothed.category != reference.category or accuracy(unsmoothed, noisy) < accuracy(seg, noisy) - 0.025


def test_label_costs_from_the_metadata_reach_the_graph_cut(tmp_path, plier):
    model = _random_model(tmp_path / "m.safetensors", ["Cup/body", "Plier/a", "Plier/b", "Plier/c"],
                          {"Cup": [0], "Plier": [1, 2, 3]})
    seg = segment(plier, model, category="Plier")
    assert seg.label_costs is None  # no label_adjacency: Potts
    meta = dict(model.metadata, label_adjacency=[[1, 2], [2, 3]],
                graphcut={"smoothness": 2.0, "unseen_pair_cost": 1.5})
    models.save_model(tmp_path / "m2.safetensors", model.net, meta)
    model = models.load_model(tmp_path / "m2.safetensors")
    costs = pipeline.model_label_costs(model, "Plier", model.categories["Plier"])
    np.testing.assert_array_equal(costs, [[0, 1, 1.5], [1, 0, 1], [1.5, 1, 0]])  # a and c never met
    seg = segment(plier, model, category="Plier")
    np.testing.assert_array_equal(seg.label_costs, costs)
    expected = graphcut.Refiner(seg.prepared.mesh, seg.probabilities, label_costs=costs).refine(2.0)
    np.testing.assert_array_equal(seg.refined, expected)
    np.testing.assert_array_equal(seg.refiner.refine(2.0), expected)  # the viewer's slider cuts the same way
    bad = dict(meta, graphcut={"smoothness": 2.0, "unseen_pair_cost": 3.0})
    with pytest.raises(models.ModelError, match=r"bad.safetensors: bad graph-cut unseen_pair_cost 3.0 .*\[1, 2\]"):
        models.save_model(tmp_path / "bad.safetensors", model.net, bad)  # refused when written (and loaded)
