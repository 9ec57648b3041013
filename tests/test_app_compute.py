"""app.compute's client and child process without the window: a request left before its answer, and one
cancelled before it starts (the window's jobs in `test_app_segment.py` and `test_app_cancel.py`)."""
from __future__ import annotations

import pytest

from app import compute
from sfcn_core.errors import Cancelled
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")


@pytest.fixture
def client():
    client = compute.ComputeClient()
    yield client
    client.close()


def test_a_request_left_before_its_answer_stops_the_child_and_the_next_gets_its_own_answer(client):
    """A job whose window was deleted raises when it reports progress: the child, still working on the
    request, is stopped, so its answer is not read by the next request (as the answer to a ping, say)."""
    client.warm_up()
    first = client.pid()
    mesh = load_mesh(SAMPLES / "glasses_52.off")

    def gone(_stage, _fraction):
        raise RuntimeError("Internal C++ object (Job) already deleted")

    with pytest.raises(RuntimeError, match="already deleted"):
        compute.segment(client, mesh, None, progress=gone)
    assert client.pid() is None and not client.is_alive()
    reply, arrays = client.request({"op": "ping"})
    assert reply == {"kind": "result"} and arrays == {}
    assert client.pid() not in (None, first)
    seg = compute.segment(client, mesh, None, graphcut=False)
    assert seg.probabilities.shape[0] == mesh.n_faces and seg.refined is None


def test_a_request_cancelled_before_it_starts_starts_no_process(client):
    with pytest.raises(Cancelled):
        client.request({"op": "ping"}, cancel=lambda: True)
    assert client.pid() is None and not client.is_alive()
    client.warm_up()
    assert client.is_alive()


def test_segment_again_reuses_the_held_mesh_and_says_what_was_repaired_each_time(client):
    """The child keeps the segmentations the viewer shows; `_held_mesh` finds the held mesh object that a
    second Segment's arrays are (and none for a moved vertex or another path), so its repairs are not done
    again (`prepare.repair_mesh`). Through the child, Segment again still says what was repaired and the
    same category gives the same labels as before."""
    import types

    import numpy as np

    from sfcn_core.mesh import from_arrays

    sample = load_mesh(SAMPLES / "human_9.off")
    flipped = from_arrays(sample.vertices, sample.faces[:, ::-1].copy(), path="flipped.off")
    held = types.SimpleNamespace(mesh=flipped)
    same = from_arrays(flipped.vertices.copy(), flipped.faces.copy(), path="flipped.off")
    assert compute._held_mesh({7: held}, same) is flipped
    moved = from_arrays(flipped.vertices + np.eye(1, flipped.vertices.size).reshape(-1, 3), flipped.faces,
                        path="flipped.off")
    for other in (moved, from_arrays(flipped.vertices, flipped.faces, path="other.off")):
        assert compute._held_mesh({7: held}, other) is other

    first = compute.segment(client, flipped, None, category="Human")
    ant = compute.segment(client, flipped, None, category="Ant")
    again = compute.segment(client, flipped, None, category="Human")
    for seg in (first, ant, again):
        assert seg.warning is not None and "reversed 5,274 of 5,274 triangles" in seg.warning
    assert ant.category == "Ant" and set(ant.label_names) != set(first.label_names)
    np.testing.assert_array_equal(again.refined, first.refined)
    np.testing.assert_array_equal(again.probabilities, first.probabilities)


@pytest.mark.parametrize("fork", [False, True])
def test_the_child_cuts_a_banded_segmentation_by_its_band_at_every_smoothness(client, monkeypatch, fork):
    """A segmentation the child cut by its band (asked for here on a sample; by itself from
    band.BAND_MIN_FACES faces) is cut by its band again at the slider's values, in the child and in its
    fork alike (from FORK_CUT_FACES faces): the labels `pipeline.Segmentation.cut` gives in this process."""
    import warnings

    import numpy as np

    from sfcn_core import pipeline

    if fork:
        monkeypatch.setattr(compute, "FORK_CUT_FACES", 1000)
    mesh = load_mesh(SAMPLES / "chair_114.off")
    remote = compute.segment(client, mesh, None, category="Chair", band=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        local = pipeline.segment(mesh, pipeline.load_models(None), category="Chair", band=True)
    assert local.band
    np.testing.assert_array_equal(remote.refined, local.refined)
    for smoothness in (1.0, 12.0):
        np.testing.assert_array_equal(remote.refiner.refine(smoothness), local.cut(smoothness))
    assert not np.array_equal(local.cut(12.0), local.refiner.refine(12.0))  # the band's labels, not the full cut's


def test_where_the_system_has_no_fork_or_nice_the_child_cuts_big_meshes_itself(monkeypatch):
    """As on Windows (no os.fork, no os.nice) and macOS (no fork: `compute.can_fork`): the child's loop
    (run here on a thread, with those two taken out of os) answers a Segment and the slider's cuts of a
    mesh past FORK_CUT_FACES with the cut run in the child itself, the labels `pipeline.Segmentation.cut`
    gives, and a cancel stops such a cut."""
    import multiprocessing as mp
    import os
    import threading
    import warnings

    import numpy as np

    from sfcn_core import pipeline

    monkeypatch.delattr(os, "fork")
    monkeypatch.delattr(os, "nice")
    monkeypatch.setattr(compute, "FORK_CUT_FACES", 1000)
    assert not compute.can_fork()
    ours, theirs = mp.Pipe()
    cancel = compute.CancelFlag(mp.get_context("spawn"))
    loop = threading.Thread(target=compute.serve, args=(theirs, cancel), daemon=True)
    loop.start()

    def ask(meta, arrays=None):
        ours.send_bytes(compute.pack(meta, arrays))
        while True:
            assert ours.poll(60), "the child's loop did not answer"
            reply, out = compute.unpack(ours.recv_bytes())
            if reply["kind"] != "progress":
                return reply, out

    mesh = load_mesh(SAMPLES / "chair_114.off")
    assert mesh.n_faces >= compute.FORK_CUT_FACES
    try:
        assert ask({"op": "ping"}) == ({"kind": "result"}, {})  # the loop started (a small request first: a
        # mesh's arrays fill the pipe, and with no loop reading them the test would wait for ever)
        reply, out = ask(*compute.segment_request(1, mesh, None, "Chair", True, None, True))
        assert reply["kind"] == "result", reply
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            local = pipeline.segment(mesh, pipeline.load_models(None), category="Chair", band=True)
        np.testing.assert_array_equal(out["refined"], local.refined)
        reply, out = ask({"op": "refine", "token": 1, "smoothness": 12.0, "fork": True})
        assert reply["kind"] == "result", reply
        np.testing.assert_array_equal(out["labels"], local.cut(12.0))
        cancel.set()  # as the client does when the slider moves on: the cut stops at its first check
        reply, _ = ask({"op": "refine", "token": 1, "smoothness": 30.0, "fork": True})
        assert reply["kind"] == "cancelled", reply
    finally:
        cancel.clear()
        ours.send_bytes(compute.pack({"op": "quit"}))
        loop.join(30)
    assert not loop.is_alive()
