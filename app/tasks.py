"""The functions the viewer's jobs run on a worker thread: plain functions called as
``fn(*args, progress=, cancel=)`` (see `app.workers`), no widgets touched."""
from __future__ import annotations

import time

from sfcn_core.errors import SFCNError

BUNDLED = "<bundled>"  # the model picker's entry for all bundled models (the pipeline picks the category)


def load_mesh(path, labels_path, preview, progress, cancel):
    """(mesh, polydata, proxy, ground truth): the proxy (`app.proxy`) of a mesh of more than
    `proxy.PROXY_MIN_FACES` faces, else None, also handed to ``preview(proxy)`` (None: not) as soon as the
    file is read, before the mesh's derived quantities; the ground truth is ``labels_path`` or the label file
    found beside the mesh, read as (path, `Labels`), or (path, the reason it cannot be used), or None when
    there is none."""
    from sfcn_core.labels import find_labels_beside
    from sfcn_core.read_mesh import load_mesh as read_mesh

    from .proxy import PROXY_MIN_FACES, make_proxy

    progress("loading", 0.0)
    mesh = read_mesh(path)
    progress("loading", 0.5)
    proxy = make_proxy(mesh.vertices, mesh.faces) if mesh.n_faces > PROXY_MIN_FACES else None
    if proxy is not None and preview is not None:
        preview(proxy)
    progress("loading", 0.6)
    _ = mesh.n_components, mesh.face_areas  # derived here, not on the GUI thread
    from .viewport import make_polydata

    poly = make_polydata(mesh)
    progress("loading", 0.9)
    if labels_path is None:
        found = find_labels_beside(mesh.path)
        labels_path = str(found) if found else None
    truth = None if labels_path is None else read_ground_truth(labels_path, mesh)
    progress("loading", 1.0)
    return mesh, poly, proxy, truth


def read_ground_truth(path, mesh):
    """(path, `Labels`) or (path, the message saying why the file cannot be used for ``mesh``)."""
    from sfcn_core.labels import read_labels

    try:
        return str(path), read_labels(path, mesh)
    except (SFCNError, ValueError, OSError) as exc:
        return str(path), str(exc)


def ground_truth(path, mesh, progress, cancel):
    """`read_ground_truth` off the GUI thread (the job's tag says which mesh it was read for)."""
    progress("ground truth", 0.0)
    return read_ground_truth(path, mesh)


def load_models(path, progress, cancel):
    """A list of `LoadedModel`s: every bundled model for BUNDLED, else the one file."""
    from sfcn_core.pipeline import load_models as load

    progress("model", 0.0)
    return load(None if path == BUNDLED else [path])


def segment(mesh, model_paths, category, graphcut, smoothness, progress, cancel):
    """`sfcn_core.pipeline.segment` (as `sfcn segment` calls it), run in the compute process
    (`app.compute`); ``model_paths`` None = every bundled model."""
    from . import compute

    return compute.segment(compute.shared_client(), mesh, model_paths, category=category, graphcut=graphcut,
                           smoothness=smoothness, progress=progress, cancel=cancel)


def refine(refiner, smoothness, progress, cancel):
    """(labels (F,), smoothness, seconds): the graph cut alone, at ``smoothness`` (``cancel`` is checked
    before every move of the cut)."""
    progress("graph cut", 0.0)
    start = time.perf_counter()
    labels = refiner.refine(smoothness, cancel=cancel)
    return labels, smoothness, time.perf_counter() - start


def warm_up(client, progress, cancel):
    """Start the compute process and wait until it is ready (starting one costs a few hundred ms)."""
    return client.warm_up()


def correct(corrector, request, smoothness, progress, cancel):
    """(request, labels (F,), seconds): the constrained refinement of an edit session's scribbles
    (`app.editing.RefineRequest`) by ``corrector`` (`compute.RemoteCorrector`)."""
    start = time.perf_counter()
    labels = corrector.refine(request.faces, request.labels, smoothness, request.n_labels)
    return request, labels, time.perf_counter() - start


def prepare_edit(session, progress, cancel):
    """Build the edit session's brush search structures (`EditSession.prepare`) off the GUI thread."""
    session.prepare()
