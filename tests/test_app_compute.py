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
