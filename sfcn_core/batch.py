"""Batches of mesh files for the command line: which files, where their outputs go, which are already done,
and where the work runs (this process, local worker processes, or a Dask distributed cluster).

A batch is a list of calls of one top-level job function (`segment_file_job`, `prepare_file_job`,
`sfcn_core.features.features_file_job`) that each read a mesh file and write their own output atomically.
A job returns its outcome rather than raising, so one bad mesh never stops the others. `run_jobs` runs the
calls and yields each outcome as it arrives:

- ``workers == 1`` and no scheduler: in this process, one after the other;
- ``workers > 1``: a pool of local processes (spawn context: no copy of the caller's threads or torch
  state); each process keeps the models it loaded (`pipeline.load_models` caches per process); a process
  that dies (killed, out of memory) costs a new pool, not the batch (`POOL_ATTEMPTS`);
- ``scheduler``: a running Dask cluster (``dask scheduler`` / ``dask worker``), which the workers share the
  meshes' and outputs' paths with and have sfcn installed; each worker process keeps its models the same way.
  A cluster runs whatever code its clients send: point it only at a cluster you control. ``tls://``
  addresses use Dask's own security settings (``distributed.comm.tls.*`` in the Dask config, e.g. the
  environment variables ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``, ``..._CLIENT__CERT``, ``..._CLIENT__KEY``).

An output counts as done (skipped unless ``overwrite``) when `is_complete` says so: writes are atomic, so a
file that exists was written whole; the check only makes sure it is the labelled PLY the batch writes.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from .errors import SFCNError

__all__ = ["BatchError", "find_meshes", "mirror_outputs", "is_complete", "labelled_ply_header", "run_jobs",
           "segment_file_job", "segment_with_warnings", "prepare_file_job", "write_report", "CLUSTER_HINT"]

CLUSTER_HINT = "pip install 'sfcn-viewer[cluster]' (or pip install 'dask[distributed]')"
FLAT_DEPTH = 1e-6  # a mesh thinner than this share of its extent in every third direction has no depth


class BatchError(SFCNError, ValueError):
    """A batch that cannot start: no such input, no mesh in a folder, two inputs on one output, no cluster."""


# -- which files, which outputs --------------------------------------------------------------------
def find_meshes(paths: Sequence) -> list[tuple[Path, Path]]:
    """(mesh file, its path relative to the folder it was found in) for each file or folder of ``paths``:
    a folder gives its `sfcn_core.read_mesh.mesh_files` (recursive, hidden files and folders left out,
    sorted); a file given is itself, relative to its own folder. Raises `BatchError` for a path that does
    not exist or a folder without meshes."""
    from .mesh import MESH_SUFFIXES
    from .read_mesh import mesh_files

    found: list[tuple[Path, Path]] = []
    for given in map(Path, paths):
        if given.is_dir():
            files = mesh_files(given)
            if not files:
                raise BatchError(f"{given}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
            found += [(f, f.relative_to(given)) for f in files]
        elif given.exists():
            found.append((given, Path(given.name)))
        else:
            raise BatchError(f"{given}: no such file or folder")
    return found


def mirror_outputs(found: Sequence[tuple[Path, Path]], out_dir, suffix: str) -> list[Path]:
    """``out_dir/<relative path with its suffix replaced by suffix>`` for each of `find_meshes`' pairs;
    raises `BatchError` when two meshes would write the same file (a.off and a.ply in one folder, or two
    files of the same name given from two folders)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise BatchError(f"{out_dir}: exists and is not a folder (a batch writes into a folder)")
    outputs = [out_dir / rel.with_suffix(suffix) for _, rel in found]
    seen: dict[Path, Path] = {}
    for (mesh, _), out in zip(found, outputs):
        if out in seen:
            raise BatchError(f"{out}: both {seen[out]} and {mesh} would write this file; give their folders "
                             "instead, or segment them apart")
        seen[out] = mesh
    return outputs


def labelled_ply_header(path) -> tuple[int, str | None] | None:
    """(faces, category) of a labelled PLY as `sfcn_core.labels.write_labelled_ply` writes it, from its
    header and size alone (no body parse), or None when ``path`` is not one: missing, not binary
    little-endian, no per-face ``label``, or a size that does not fit the header's counts (each vertex 12
    bytes, each face 12 bytes and 4 per corner, at least 3 corners)."""
    from .mesh import MeshError
    from .read_ply import read_ply_header

    try:
        header = read_ply_header(path)
        size = Path(path).stat().st_size
    except (MeshError, OSError):
        return None
    vertex, face = header.element("vertex"), header.element("face")
    if header.format != "binary_little_endian" or vertex is None or face is None or not face[0]:
        return None
    if ("label", None, "i4") not in face[1]:
        return None
    n_vertices, n_faces = vertex[0], face[0]
    categories = [c.split(None, 1) for c in header.comments if c.split(None, 1)[:1] == ["category"]]
    category = categories[-1][1] if categories and len(categories[-1]) == 2 else None
    corner_bytes = size - header.body_start - 12 * n_vertices - 12 * n_faces
    if corner_bytes < 12 * n_faces or corner_bytes % 4:
        return None
    return n_faces, category


def is_complete(path) -> bool:
    """Whether the output ``path`` is done: a labelled PLY that `labelled_ply_header` reads (for a .ply),
    or any file that exists (another format: written atomically, so whole if it exists)."""
    path = Path(path)
    if path.suffix.lower() == ".ply":
        return labelled_ply_header(path) is not None
    return path.is_file()


# -- the jobs ----------------------------------------------------------------------------------------
def segment_with_warnings(mesh, models, **options):
    """(`pipeline.segment`'s result, the one-line warnings it raised, each once), with one more for a mesh
    with no depth (every vertex on one plane): no category's training shape is flat, so none reads it, and
    one when the automatic category is not confident (`category.doubt_message`)."""
    import warnings

    import numpy as np

    from .pipeline import segment

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        centred = np.asarray(mesh.vertices, dtype=np.float64) - mesh.vertices.mean(axis=0)
        spread = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred), 0.0))  # ascending
        if spread[0] <= FLAT_DEPTH * spread[-1]:
            warnings.warn(f"{mesh.path}: every vertex lies on one plane: no category can read a shape "
                          "without depth, the labels are a guess", stacklevel=2)
        seg = segment(mesh, models, **options)
    messages = [str(w.message) for w in caught]
    if not seg.category_confident:  # the automatic choice is a guess: say so, and what to do
        from .category import doubt_message

        messages.append(doubt_message(mesh.path or "<mesh>", seg.category_scores))
    return seg, list(dict.fromkeys(messages))


def _failure(exc: BaseException, mesh_path: str, out_path: str | None) -> str:
    """The one line of a job's error: SFCN's own messages name their file; anything else gets the mesh."""
    if isinstance(exc, SFCNError):
        return str(exc)
    if isinstance(exc, OSError):
        return f"{exc.filename or out_path or mesh_path}: {exc.strerror or exc}"
    return f"{mesh_path}: {type(exc).__name__}: {exc}"


def segment_file_job(mesh_path: str, out_path: str, model_paths: Sequence[str] | None, options: dict) -> dict:
    """Segment one mesh file and write its labels to ``out_path`` (format from the suffix, atomically).
    ``model_paths``: model files (None: the bundled ones), loaded once per process; ``options``: keyword
    arguments of `pipeline.segment` (category, graphcut, smoothness, variants).

    Returns the report row {"path", "output", "category", "category_confident", "faces", "seconds", "error",
    "skipped", "warnings"}; any error is in the row, not raised."""
    import warnings

    from .labels import write_labels
    from .pipeline import load_models
    from .read_mesh import load_mesh

    started = time.perf_counter()
    row = {"path": mesh_path, "output": out_path, "category": None, "category_confident": None, "faces": None,
           "seconds": None, "error": None, "skipped": False, "warnings": []}
    try:
        with warnings.catch_warnings(record=True) as caught:  # the reader's repairs, said once each
            warnings.simplefilter("always")
            mesh = load_mesh(mesh_path)
        seg, said = segment_with_warnings(mesh, load_models(model_paths), **options)
        row["warnings"] = list(dict.fromkeys([str(w.message) for w in caught] + said))
        write_labels(out_path, mesh, seg.labels, seg.label_names, seg.category, made_by=seg.made_by())
        row.update(category=seg.category, category_confident=bool(seg.category_confident),
                   faces=int(mesh.n_source_faces))
    except Exception as exc:  # noqa: BLE001 - one mesh's failure, whatever it is, is its row and not the batch's
        row["error"] = _failure(exc, mesh_path, out_path)
    row["seconds"] = round(time.perf_counter() - started, 4)
    return row


def prepare_file_job(mesh_path: str, work_faces: int, augment: int, extra: Sequence[str]) -> dict:
    """Prepare one training shape into the shared cache, as `sfcn train` prepares it (work mesh, features,
    pyramid) for augmentation variants 0..augment-1. Returns {"path", "faces", "seconds", "error"}."""
    from .prepare import prepare_mesh
    from .read_mesh import load_mesh
    from .train_config import TrainConfig

    started = time.perf_counter()
    row = {"path": mesh_path, "faces": None, "seconds": None, "error": None}
    try:
        config = TrainConfig(dataset="", out="", work_faces=work_faces, extra_features=list(extra))
        config.check()
        mesh = load_mesh(mesh_path)
        for k in range(augment):  # the settings train_data.prepare_samples uses for variant k
            prepare_mesh(mesh, config.prep_settings(k))
        row["faces"] = int(mesh.n_source_faces)
    except Exception as exc:  # noqa: BLE001 - as in segment_file_job
        row["error"] = _failure(exc, mesh_path, None)
    row["seconds"] = round(time.perf_counter() - started, 4)
    return row


# -- where the work runs -----------------------------------------------------------------------------
def run_jobs(func: Callable, calls: Sequence[tuple], workers: int = 1,
             scheduler: str | None = None) -> Iterator[tuple[int, object]]:
    """Run ``func(*calls[i])`` for every i and yield (i, its result) as each ends, in the order they end;
    where the call itself could not run (a worker process died, the cluster gave up on it) the result is
    the exception. Here when ``workers`` is 1 and there is no ``scheduler``; else on ``workers`` local
    processes, or on the Dask cluster at ``scheduler`` (see the module doc). The arguments are checked
    here, before the first call (`BatchError`); the cluster is connected to on the first next()."""
    if workers < 1:
        raise BatchError(f"--workers must be at least 1, got {workers}")
    if scheduler and workers > 1:
        raise BatchError(f"--workers {workers} and --scheduler {scheduler}: give one (the cluster has its own workers)")
    if not calls:  # everything skipped: no pool to start, no cluster to connect to
        return iter(())
    if scheduler:
        return _run_dask(func, calls, scheduler)
    if workers == 1 or len(calls) == 1:
        return ((i, func(*call)) for i, call in enumerate(calls))
    return _run_pool(func, calls, workers)


POOL_ATTEMPTS = 3  # a call whose worker process died under it this many times is reported, not run again
# (killed, out of memory, a crash in a C extension; Dask's allowed-failures is 3 too)

_started = None  # in a pool's worker process: the queue on which it says which call it starts


def _pool_worker_init(started, ray_threads: int) -> None:
    global _started
    _started = started
    from . import shape_features

    shape_features.RAY_THREADS = ray_threads  # the pool's processes share the cores


def _pool_call(i: int, func, args):
    _started.put(i)  # a SimpleQueue writes at once: the parent knows it even if this process dies next
    return func(*args)


def _run_pool(func, calls, workers):
    """Local spawn processes. A dead worker process breaks a concurrent.futures pool and fails every call it
    still held: the calls it had not started run again in a new pool, and so do the ones it was running,
    until they have been under POOL_ATTEMPTS deaths (then each is reported, and the batch goes on)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")
    deaths = [0] * len(calls)
    todo = list(range(len(calls)))
    while todo:
        started_queue = context.SimpleQueue()
        n_processes = min(workers, len(todo))
        ray_threads = max(1, (os.cpu_count() or 1) // n_processes)
        pool = ProcessPoolExecutor(max_workers=n_processes, mp_context=context,
                                   initializer=_pool_worker_init, initargs=(started_queue, ray_threads))
        started, broken = set(), []
        try:
            futures = {pool.submit(_pool_call, i, func, calls[i]): i for i in todo}
            for future in as_completed(futures):
                while not started_queue.empty():  # drained as it goes: a full pipe would block the workers
                    started.add(started_queue.get())
                i = futures[future]
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken.append(i)
                    continue
                except Exception as exc:  # noqa: BLE001 - the call itself failed in a way the job could not catch
                    result = exc
                yield i, result
        finally:
            pool.shutdown(cancel_futures=True)
        while not started_queue.empty():
            started.add(started_queue.get())
        todo = []
        for i in broken:
            if i in started:
                deaths[i] += 1
            if deaths[i] >= POOL_ATTEMPTS:
                yield i, RuntimeError(f"the process died {deaths[i]} times while running it (killed, out of "
                                      "memory or a crash)")
            else:
                todo.append(i)


def _dask_client(address: str):
    """A `distributed.Client` connected to ``address`` with the Dask config's security settings."""
    try:
        from distributed import Client
        from distributed.security import Security
    except ImportError:
        raise BatchError(f"--scheduler {address}: needs Dask distributed, which is not installed: "
                         f"{CLUSTER_HINT}") from None
    security = Security()  # distributed.comm.tls.* of the Dask config (files, environment variables)
    if address.startswith("tls://") and not (security.tls_ca_file and security.tls_client_cert):
        raise BatchError(f"--scheduler {address}: a tls:// scheduler needs a CA file and a client certificate "
                         "in the Dask config (DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                         "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT, ..._CLIENT__KEY)")
    try:
        # the connect timeout: distributed.comm.timeouts.connect of the Dask config (30 s by default)
        return Client(address, security=security, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, TLS and handshake errors alike
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BatchError(f"--scheduler {address}: cannot connect to the Dask scheduler ({message})") from None


def _run_dask(func, calls, address):
    from distributed import as_completed

    client = _dask_client(address)
    try:
        # pure=False: every call is its own task, even where two look alike (the same file twice with
        # --overwrite runs twice)
        futures = {client.submit(func, *call, pure=False): i for i, call in enumerate(calls)}
        for future in as_completed(futures, loop=client.loop):
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker (it took workers down with it) and the like
                result = exc
            yield futures[future], result
    finally:
        client.close()


def write_report(path, rows: Sequence[dict]) -> None:
    """``rows`` as JSON lines (one object per mesh), atomically."""
    from .atomic import atomic_write

    with atomic_write(path, "w") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
