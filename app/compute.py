"""Segment and the graph-cut slider in a separate, persistent process.

Why: the pipeline's C extensions (PyMaxflow's cuts, the simplifier) hold the GIL for 100-200 ms at a time
on a 50,000-face mesh, so a worker *thread* would freeze the GUI thread that long. In a child process the
GUI's Python never waits for them; the thread that talks to the child only blocks in OS reads.

Messages are one JSON header plus the arrays' raw bytes (`pack`; their dtypes are plain numbers, never
objects): nothing is pickled but the child's start-up. The child keeps the last few segmentations, so the
slider's `refine` re-runs only the cut where the probabilities already are, and the edit mode's `correct` the
constrained refinement of the user's strokes (one `Corrector` kept per segmentation); one the viewer stops
showing is released (`RemoteRefiner.release`) and forgotten at the next request. If the child dies, the
request in flight fails with a message and the next request starts a new one. A request ends with the child's
answer read or with the child stopped: an unread answer never waits in the pipe for the next request (which
would take it for its own, or block writing its request while the child blocks writing that answer). The
cancel flag is a byte of shared memory (`CancelFlag`), not a `multiprocessing.Event`, whose lock a child
killed inside ``is_set`` would keep for ever. Errors keep the library's rule (`sfcn_core.errors`): the child
sends an `SFCNError`'s or OSError's message as it is and anything else with its type (a bug, whose traceback
goes to the child's stderr); the GUI side raises it as a `ComputeError`, itself an SFCNError, so the job shows
the text unchanged. A cancelled run comes back as `sfcn_core.errors.Cancelled`.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from sfcn_core.errors import Cancelled, SFCNError

KEEP_SEGMENTATIONS = 4
FORK_CUT_FACES = 200_000  # from this many faces a cut runs in a fork of the child, killed on cancel (`can_fork`)
POLL_S = 0.02  # how often a waiting request looks at its cancel(): part of the delay of a cancel


class ComputeError(SFCNError):
    """The compute process reported an error (the message is the pipeline's, as the user sees it) or stopped."""


class CancelFlag:
    """The GUI side's "cancel" for the request in flight, read by the child as often as the pipeline checks:
    one shared byte, no lock (a `multiprocessing.Event` takes a lock in ``is_set``, which a child killed
    there would keep locked, so the next ``clear`` or ``set`` would wait for ever). Made before the child
    starts and passed to it."""

    def __init__(self, ctx):
        self._value = ctx.RawValue("b", 0)

    def set(self) -> None:
        self._value.value = 1

    def clear(self) -> None:
        self._value.value = 0

    def is_set(self) -> bool:
        return self._value.value != 0


ALIGN = 64  # each array's bytes start at a multiple of this in a message's body


def _aligned(n: int) -> int:
    """``n`` rounded up to a multiple of `ALIGN`."""
    return -(-n // ALIGN) * ALIGN


def _body_start(header_bytes: int) -> int:
    """Where a message's arrays begin: after the length and the header, aligned."""
    return _aligned(8 + header_bytes)


def pack(meta: dict, arrays: dict | None = None) -> bytearray:
    """One message: an 8-byte header length, a JSON header (``meta`` and each array's name, dtype and shape),
    then each array's bytes as they lie in memory. The arrays are copied in by numpy, which lets other threads
    run meanwhile (an .npz of a big result held the GIL long enough to freeze the viewer: BENCHMARKS.md,
    "Viewer stalls: progress repaints and messages"). Raises ValueError for an array of Python objects."""
    arrays = {k: np.asarray(v) for k, v in (arrays or {}).items()}
    specs, offset = [], 0
    for name, array in arrays.items():
        if array.dtype.hasobject:
            raise ValueError(f"array {name!r} holds Python objects: sending it would need pickle")
        specs.append([name, array.dtype.str, list(array.shape), offset])
        offset += _aligned(array.nbytes)
    head = json.dumps({"meta": meta, "arrays": specs}).encode()
    body = _body_start(len(head))
    message = bytearray(body + offset)
    message[:8] = len(head).to_bytes(8, "little")
    message[8:8 + len(head)] = head
    for (_, _, _, at), array in zip(specs, arrays.values()):
        begin = body + at
        np.copyto(np.frombuffer(message, dtype=array.dtype, count=array.size, offset=begin).reshape(array.shape),
                  array)
    return message


def unpack(data) -> tuple[dict, dict]:
    """(meta, {name: array}) of a `pack` message (bytes-like); each array is its own writable copy. Raises
    ValueError for a header or array that does not fit the message, or a dtype of Python objects (nothing
    sent is ever unpickled)."""
    view = memoryview(data).cast("B")
    n = int.from_bytes(view[:8], "little")
    try:
        head = json.loads(bytes(view[8:8 + n]))
        meta, specs = head["meta"], head["arrays"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"malformed message header ({exc})") from None
    start = _body_start(n)
    arrays = {}
    for name, dtype, shape, at in specs:
        dtype = np.dtype(dtype)
        if dtype.hasobject or dtype.kind == "V":
            raise ValueError(f"array {name!r} has dtype {dtype}: reading it would need pickle")
        count = int(np.prod(shape, dtype=np.int64))
        begin = start + int(at)
        if count < 0 or begin < start or begin + count * dtype.itemsize > len(view):
            raise ValueError(f"array {name!r} of shape {shape} does not fit the message")
        arrays[name] = np.frombuffer(view, dtype=dtype, count=count, offset=begin).reshape(shape).copy()
    return meta, arrays


# -- the child ---------------------------------------------------------------------------------------
def _error_text(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if not isinstance(exc, (SFCNError, OSError)):
        traceback.print_exc(file=sys.stderr)
        text = f"{type(exc).__name__}: {text}"
    return text


def can_fork() -> bool:
    """Whether this process may cut in a fork (`_cut_in_fork`): on Linux. Windows has no fork, and on macOS
    a fork that does not exec is unsafe once system libraries have started threads (why Python's
    multiprocessing spawns there); there a cut runs in the child itself and a cancel waits for its next move."""
    import os

    return sys.platform.startswith("linux") and hasattr(os, "fork")


def _cut(seg, smoothness: float, cancel_event, fork: bool) -> np.ndarray:
    """``seg.cut(smoothness)`` (`pipeline.Segmentation.cut`), in a fork killed on cancel where ``fork`` is
    asked for and `can_fork`, else here with ``cancel_event`` checked before every move."""
    if fork and can_fork():
        return _cut_in_fork(seg.cut, smoothness, cancel_event)
    return seg.cut(smoothness, cancel=cancel_event.is_set)


def _cut_in_fork(cut, smoothness: float, cancel_event) -> np.ndarray:
    """``cut(smoothness)`` (a segmentation's `pipeline.Segmentation.cut`) in a forked process that is killed
    when ``cancel_event`` is set: on a mesh of millions of faces one move of the cut (one max-flow, in C) can
    last a minute, so a cancel checked between moves would come that late. The fork shares the
    segmentation's arrays (copy on write) and runs only numpy and PyMaxflow; it answers with `pack` on a
    pipe."""
    import os
    import select
    import signal

    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the fork: never returns
        code = 0
        try:
            os.close(read_end)
            try:
                data = pack({"kind": "result"}, {"labels": cut(smoothness)})
            except Exception as exc:  # noqa: BLE001 - sent to the parent as the message it raises
                data, code = pack({"kind": "error", "message": _error_text(exc)}), 1
            view = memoryview(data)
            while view:
                view = view[os.write(write_end, view):]
        finally:
            os._exit(code)
    os.close(write_end)
    chunks = []
    try:
        while True:
            if cancel_event.is_set():
                os.kill(pid, signal.SIGKILL)
                raise Cancelled("cancelled")
            ready, _, _ = select.select([read_end], [], [], POLL_S)
            if ready:
                chunk = os.read(read_end, 1 << 20)
                if not chunk:
                    break
                chunks.append(chunk)
    finally:
        os.close(read_end)
        _, status = os.waitpid(pid, 0)
    if not chunks:
        raise ComputeError(f"the graph cut's process stopped (status {status}) before it answered")
    meta, arrays = unpack(b"".join(chunks))
    if meta["kind"] == "error":
        raise ComputeError(meta["message"])
    return arrays["labels"]


def _held_mesh(kept: dict, mesh):
    """The mesh object of a kept segmentation that is the same mesh as ``mesh`` (path, triangles, vertices
    and source faces equal), else ``mesh``: Segment again on the same mesh (another category or model)
    then reuses that object's repairs and geometry (`prepare.repair_mesh` keeps them per object), seconds
    on a mesh of millions of triangles."""
    for seg in kept.values():
        held = seg.mesh
        if (held.path == mesh.path and held.n_source_faces == mesh.n_source_faces
                and np.array_equal(held.faces, mesh.faces) and np.array_equal(held.vertices, mesh.vertices)
                and np.array_equal(held.source_face, mesh.source_face)):
            return held
    return mesh


def serve(conn, cancel_event: CancelFlag) -> None:
    """The child's loop: one request at a time, answers and progress on ``conn``."""
    import os

    try:  # the GUI process comes first when the cores are busy
        os.nice(5)
    except (OSError, AttributeError):  # Windows has no os.nice
        pass
    from sfcn_core.mesh import from_arrays
    from sfcn_core.pipeline import load_models, segment
    from sfcn_core.provenance import model_identity

    kept: dict[int, object] = {}
    correctors: dict[int, tuple[int, object]] = {}  # token -> (n_labels, Corrector) of a kept segmentation
    while True:
        try:
            meta, arrays = unpack(conn.recv_bytes())
        except (EOFError, OSError):
            return
        op = meta.get("op")
        for token in meta.get("release", ()):  # segmentations the viewer no longer shows
            kept.pop(token, None)
            correctors.pop(token, None)
        try:
            if op == "quit":
                return
            if op == "ping":  # answered once the imports above are done: the child is ready
                conn.send_bytes(pack({"kind": "result"}))
                continue
            if op == "segment":
                mesh = _held_mesh(kept, from_arrays(arrays["vertices"], arrays["faces"], path=meta["path"],
                                                    source_face=arrays["source_face"],
                                                    n_source_faces=meta["n_source_faces"]))
                models = load_models(meta["models"])  # None: the bundled ones

                def progress(stage, fraction):
                    conn.send_bytes(pack({"kind": "progress", "stage": stage, "fraction": fraction}))

                fork_cut = meta["graphcut"] and mesh.n_faces >= meta.get("fork_faces", FORK_CUT_FACES)
                seg = segment(mesh, models, category=meta["category"], graphcut=meta["graphcut"] and not fork_cut,
                              smoothness=meta["smoothness"], progress=progress, cancel=cancel_event.is_set,
                              band=meta.get("band"))
                if fork_cut:  # a big mesh's cut in a fork killed on cancel where `can_fork`; same labels
                    progress("graphcut", 0.0)
                    started = time.perf_counter()
                    seg.refined = _cut(seg, float(seg.smoothness), cancel_event, fork=True)
                    seg.seconds["graphcut"] = time.perf_counter() - started
                    seg.seconds["total"] += seg.seconds["graphcut"]
                    progress("graphcut", 1.0)
                token = meta["token"]
                kept[token] = seg
                for old in sorted(kept)[:-KEEP_SEGMENTATIONS]:
                    del kept[old]
                    correctors.pop(old, None)
                # the work mesh's features and the map to it, not (F, C): on a mesh of millions of faces that is
                # a GB through the pipe, and copying it into one bytes object holds the viewer's GIL for seconds
                out = {"probabilities": seg.probabilities, "predicted": seg.predicted,
                       "work_features": seg.prepared.features, "to_work": seg.prepared.to_work}
                if seg.refined is not None:
                    out["refined"] = seg.refined
                conn.send_bytes(pack({
                    "kind": "result", "token": token, "label_names": list(seg.label_names),
                    "label_ids": [int(i) for i in seg.label_ids], "category": seg.category,
                    "category_scores": {k: float(v) for k, v in seg.category_scores.items()},
                    "category_confident": bool(seg.category_confident),
                    "seconds": {k: float(v) for k, v in seg.seconds.items()}, "smoothness": float(seg.smoothness),
                    "warning": seg.warning, "model": seg.model.path, "feature_names": list(seg.feature_names),
                    "model_identity": model_identity(seg.model.path),  # hashed here, never in the viewer
                }, out))
            elif op == "refine":
                seg = kept.get(meta["token"])
                if seg is None:
                    raise ComputeError("this segmentation is no longer held by the compute process: run Segment again")
                started = time.perf_counter()
                labels = _cut(seg, float(meta["smoothness"]), cancel_event, fork=bool(meta.get("fork")))
                conn.send_bytes(pack({"kind": "result", "seconds": time.perf_counter() - started},
                                     {"labels": labels}))
            elif op == "correct":
                started = time.perf_counter()
                labels = _correct(kept, correctors, meta, arrays)
                conn.send_bytes(pack({"kind": "result", "seconds": time.perf_counter() - started},
                                     {"labels": labels}))
            else:
                raise ComputeError(f"unknown request {op!r}")
        except Cancelled:
            conn.send_bytes(pack({"kind": "cancelled"}))
        except Exception as exc:  # noqa: BLE001 - reported to the GUI, the child lives on
            try:
                conn.send_bytes(pack({"kind": "error", "message": _error_text(exc)}))
            except (OSError, ValueError):
                return


def _correct(kept: dict, correctors: dict, meta: dict, arrays: dict) -> np.ndarray:
    """The "correct" request: the constrained refinement of a kept segmentation with the user's scribbles
    (faces (S,), labels (S,) in 0..n_labels-1), one `Corrector` kept per segmentation and label count."""
    from sfcn_core.corrections import Corrector

    token, n_labels = meta["token"], int(meta["n_labels"])
    seg = kept.get(token)
    if seg is None:
        raise ComputeError("this segmentation is no longer held by the compute process: run Segment again")
    held = correctors.get(token)
    if held is None or held[0] != n_labels:
        held = correctors[token] = (n_labels, Corrector.from_segmentation(seg, n_labels=n_labels))
    return held[1].refine(arrays["faces"].astype(np.int64), arrays["labels"].astype(np.int64),
                          float(meta["smoothness"]))


# -- the GUI side ------------------------------------------------------------------------------------
class ComputeClient:
    """Talks to one child process; `request` may be called from any thread (one request at a time)."""

    def __init__(self):
        self._ctx = mp.get_context("spawn")  # no fork of a process that holds Qt, VTK and OpenGL
        self._lock = threading.Lock()
        self._proc = None
        self._conn = None
        self._cancel = None
        self._token = 0
        self._released: set[int] = set()  # tokens to forget, sent with the next request
        self.cancel_seconds: list[float] = []  # per cancelled request: from the cancel seen to the child's answer

    def next_token(self) -> int:
        self._token += 1
        return self._token

    def release(self, token: int) -> None:
        """The segmentation ``token`` will not be cut again: the child forgets it at the next request (never
        waits, so the GUI thread may call it while a request runs)."""
        self._released.add(int(token))

    def start(self) -> None:
        """Start the child now (importing the libraries and reading the models takes a second or two), so
        Segment does not wait later."""
        with self._lock:
            self._ensure()

    def warm_up(self, progress=None, cancel=None) -> None:
        """Start the child if needed and wait until it is ready (for a worker thread)."""
        self.request({"op": "ping"})

    def is_alive(self) -> bool:
        return _alive(self._proc)

    def _ensure(self) -> None:
        if _alive(self._proc):
            return
        self._forget()  # a child that died between requests
        parent, child = self._ctx.Pipe()
        self._cancel = CancelFlag(self._ctx)
        self._proc = self._ctx.Process(target=serve, args=(child, self._cancel), daemon=True, name="sfcn-compute")
        self._proc.start()
        child.close()
        self._conn = parent

    def _forget(self, kill: bool = False):
        """Let go of the child (killed first when ``kill``) and close our end of its pipe, so nothing it
        wrote is read by a later request; its exit code, or None."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            conn.close()
        if proc is None:
            return None
        if kill and _alive(proc):
            proc.kill()
        proc.join(1.0)
        return proc.exitcode

    def _stopped(self) -> ComputeError:
        code = self._forget()
        return ComputeError(f"the compute process stopped (exit code {code}); the next run starts a new one")

    def request(self, meta: dict, arrays: dict | None = None, progress=None, cancel=None) -> tuple[dict, dict]:
        with self._lock:
            if cancel is not None and cancel():  # e.g. a closing window's job that waited for the lock
                raise Cancelled("cancelled")
            self._ensure()
            self._cancel.clear()
            released = sorted(self._released)
            self._released.difference_update(released)
            meta = {**meta, "release": released} if released else meta
            answered = False
            try:
                try:
                    self._conn.send_bytes(pack(meta, arrays))
                except (OSError, ValueError):
                    raise self._stopped() from None
                asked = None  # when the cancel was passed to the child
                while True:
                    if not self._conn.poll(POLL_S):
                        if cancel is not None and asked is None and cancel():
                            self._cancel.set()
                            asked = time.perf_counter()
                        if not _alive(self._proc):
                            raise self._stopped()
                        continue
                    try:
                        reply, out = unpack(self._conn.recv_bytes())
                    except (EOFError, OSError):
                        raise self._stopped() from None
                    kind = reply.get("kind")
                    if kind == "progress":
                        if progress is not None:
                            progress(reply["stage"], reply["fraction"])
                        continue
                    answered = True
                    if kind == "cancelled":
                        if asked is not None:
                            self.cancel_seconds.append(time.perf_counter() - asked)
                        raise Cancelled("cancelled")
                    if kind == "error":
                        raise ComputeError(reply["message"])
                    return reply, out
            finally:
                if not answered and self._proc is not None:
                    # left before the answer (a progress callback raised, an interrupt): the child still
                    # works on it and will write its answer, so it goes, and the next request starts anew
                    self._forget(kill=True)

    def close(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = None
        if proc is None:
            return
        try:
            if conn is not None:  # None: closed while the child was still starting
                conn.send_bytes(pack({"op": "quit"}))
        except (OSError, ValueError):
            pass
        proc.join(2.0)
        if _alive(proc):
            proc.terminate()
            proc.join(2.0)

    def terminate(self) -> None:
        """Stop the child now, without waiting (the window closes and the child did not answer a cancel
        promptly); the request in flight fails and the next request starts a new child."""
        proc = self._proc
        if _alive(proc):
            proc.terminate()

    def pid(self) -> int | None:
        proc = self._proc  # read once: the worker thread may let go of it meanwhile
        return proc.pid if _alive(proc) else None


def _alive(proc) -> bool:
    """Whether the child ``proc`` (or None) runs, from its sentinel (readable once it has ended): unlike
    `Process.is_alive` this never reaps it, so the GUI thread and a worker may ask at once (two `waitpid`
    calls racing make one of them see a dead child as alive)."""
    from multiprocessing.connection import wait

    return proc is not None and proc.sentinel is not None and not wait([proc.sentinel], 0)


@dataclass(eq=False)
class RemoteRefiner:
    """The cut at another smoothness (`pipeline.Segmentation.cut`: the band cut of a big mesh, else
    `graphcut.Refiner.refine`) run where the segmentation lives."""

    client: ComputeClient
    token: int
    n_faces: int

    def refine(self, smoothness: float, cancel=None) -> np.ndarray:
        """The cut at ``smoothness``; ``cancel()`` true stops it in the child (`Cancelled`): at its next move,
        or at once from `FORK_CUT_FACES` faces, where the cut runs in a fork of the child that is killed (on
        Linux: `can_fork`)."""
        _, out = self.client.request({"op": "refine", "token": self.token, "smoothness": float(smoothness),
                                      "fork": self.n_faces >= FORK_CUT_FACES}, cancel=cancel)
        return out["labels"]

    def release(self) -> None:
        """No more cuts of this segmentation: the compute process may forget it (`ComputeClient.release`)."""
        self.client.release(self.token)


@dataclass(eq=False)
class RemoteCorrector:
    """`sfcn_core.corrections.Corrector.refine` of a segmentation held in the compute process: the labels
    (F,) of the constrained refinement that keeps every scribbled face's label."""

    client: ComputeClient
    token: int

    def refine(self, faces, labels, smoothness: float, n_labels: int) -> np.ndarray:
        meta = {"op": "correct", "token": self.token, "smoothness": float(smoothness), "n_labels": int(n_labels)}
        _, out = self.client.request(meta, {"faces": np.asarray(faces, np.int64),
                                            "labels": np.asarray(labels, np.int64)})
        return out["labels"]


@dataclass(eq=False)
class RemoteSegmentation:
    """What the viewer needs of a `pipeline.Segmentation` (same attribute names)."""

    probabilities: np.ndarray
    predicted: np.ndarray
    refined: np.ndarray | None
    label_names: list[str]
    label_ids: list[int]
    category: str
    category_scores: dict[str, float]
    features: np.ndarray
    feature_names: list[str]
    seconds: dict[str, float]
    smoothness: float
    warning: str | None
    model_path: str | None
    refiner: RemoteRefiner = field(repr=False, default=None)
    corrector: RemoteCorrector = field(repr=False, default=None)
    summaries: dict | None = field(repr=False, default=None)  # `document.summaries`, made on the job's thread
    category_confident: bool = True
    model_identity: str | None = None  # `provenance.model_identity` of the model file

    def made_by(self, graphcut: bool, smoothness: float | None = None) -> list[str]:
        """`pipeline.Segmentation.made_by` for the viewer's quantities: the refined labels at ``smoothness``
        (None: this segmentation's) where ``graphcut``, else the network's."""
        from sfcn_core.provenance import made_by

        return made_by(self.model_identity or "a model of the compute process", self.category, self.category_scores,
                       self.category_confident, (self.smoothness if smoothness is None else smoothness)
                       if graphcut else None)


def segment_request(token: int, mesh, model_paths, category, graphcut, smoothness, band) -> tuple[dict, dict]:
    """The "segment" request's header and arrays (`segment`'s arguments; ``token`` names the result)."""
    meta = {"op": "segment", "token": token, "path": mesh.path, "n_source_faces": int(mesh.n_source_faces),
            "models": None if model_paths is None else [str(p) for p in model_paths], "category": category,
            "graphcut": bool(graphcut), "smoothness": None if smoothness is None else float(smoothness),
            "fork_faces": FORK_CUT_FACES, "band": band}
    return meta, {"vertices": mesh.vertices, "faces": mesh.faces, "source_face": mesh.source_face}


def segment(client: ComputeClient, mesh, model_paths, category=None, graphcut=True, smoothness=None,
            progress=None, cancel=None, band=None) -> RemoteSegmentation:
    """`sfcn_core.pipeline.segment` in the compute process; ``model_paths`` None = the bundled models;
    ``band`` as there (None: the band cut from `band.BAND_MIN_FACES` faces), for the segmentation's cut and
    every later one (its ``refiner``)."""
    token = client.next_token()
    meta, arrays = segment_request(token, mesh, model_paths, category, graphcut, smoothness, band)
    reply, out = client.request(meta, arrays, progress=progress, cancel=cancel)
    from .document import summaries

    features = out["work_features"][out["to_work"]]  # (F, C) here, on the job's thread (numpy lets the GUI run)
    return RemoteSegmentation(
        probabilities=out["probabilities"], predicted=out["predicted"], refined=out.get("refined"),
        label_names=reply["label_names"], label_ids=reply["label_ids"], category=reply["category"],
        category_scores=reply["category_scores"], features=features,
        feature_names=reply["feature_names"], seconds=reply["seconds"],
        smoothness=reply["smoothness"], warning=reply["warning"], model_path=reply["model"],
        refiner=RemoteRefiner(client, token, int(mesh.n_faces)), corrector=RemoteCorrector(client, token),
        summaries=summaries(out["probabilities"], features),
        category_confident=reply["category_confident"], model_identity=reply.get("model_identity"),
    )


_SHARED: ComputeClient | None = None


def shared_client() -> ComputeClient:
    """The one compute process of this application (all windows share it)."""
    global _SHARED
    if _SHARED is None:
        import atexit

        _SHARED = ComputeClient()
        atexit.register(_SHARED.close)  # a clean quit for the child, before multiprocessing's own clean-up
    return _SHARED
