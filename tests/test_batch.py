"""Batches of `sfcn segment` as a user runs them: folders mirrored into -o OUTDIR, local worker processes,
a real Dask cluster (`dask scheduler` and `dask worker` processes on localhost, plain and TLS), a worker
killed mid-batch, resuming, --overwrite, a broken mesh among good ones. Outputs are read back by trimesh and
by sfcn's own label reader."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _terminal import run_with_stderr_on_a_terminal
from _tiny_model import SAMPLES, tiny_dataset, tiny_model_path

from sfcn_core.cache import cache_dir
from sfcn_core.features import FeatureSettings, compute_features
from sfcn_core.labels import read_labels
from sfcn_core.read_mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).with_name("dask")
# six meshes, two of them in a nested folder, so the tree is mirrored
TREE = {"airplane_74.off": "a", "glasses_52.off": "a", "human_9.off": "b/c", "octopus_125.off": "b/c",
        "plier_214.off": "", "chair_114.off": ""}


def _env(**extra) -> dict:
    # the workers import this checkout's sfcn_core, as the command does
    return dict(os.environ, PYTHONPATH=str(ROOT), VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", **extra)


def sfcn(*args, env=None, timeout=240):
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env or _env(),
                          capture_output=True, text=True, timeout=timeout)


def _tree(root: Path, names=TREE) -> dict[Path, Path]:
    """The sample meshes copied into ``root`` as TREE lays them out: {mesh file: its relative path}."""
    out = {}
    for name, folder in names.items():
        (root / folder).mkdir(parents=True, exist_ok=True)
        shutil.copy(SAMPLES / name, root / folder / name)
        out[root / folder / name] = Path(folder) / name
    return out


def _check_outputs(meshes: dict[Path, Path], out: Path) -> None:
    """Every mesh has OUT/<relative path>.ply with its face count, read by trimesh and by read_labels."""
    import trimesh

    for mesh_path, rel in meshes.items():
        ply = out / rel.with_suffix(".ply")
        mesh = load_mesh(mesh_path)
        loaded = trimesh.load(str(ply), process=False)
        assert len(loaded.faces) == mesh.n_source_faces, ply
        labels = read_labels(ply, mesh)
        assert labels.labels.shape == (mesh.n_faces,) and labels.labels.min() >= 0
        assert len(labels.names) >= 2


def _report(path: Path) -> dict[str, dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    for row in rows:
        assert set(row) == {"path", "output", "category", "category_confident", "faces", "seconds", "error",
                            "skipped", "warnings"}
        # the automatic choice's confidence for what was segmented here; nothing is known of a skipped output
        if row["skipped"] or row["error"]:
            assert row["category_confident"] is None
        else:
            assert isinstance(row["category_confident"], bool)
    return {Path(r["path"]).name: r for r in rows}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A `dask scheduler` and ``n`` `dask worker` processes (no nanny: a killed worker stays dead) on
    localhost; ``tls``: (ca, cert, key) files for scheduler and workers."""

    def __init__(self, tmp: Path, n: int, tls=None):
        self.procs: list[subprocess.Popen] = []
        port = _free_port()
        protocol = "tls" if tls else "tcp"
        self.address = f"{protocol}://127.0.0.1:{port}"
        security = [] if tls is None else ["--tls-ca-file", tls[0], "--tls-cert", tls[1], "--tls-key", tls[2]]
        logs = tmp / "cluster_logs"
        logs.mkdir(exist_ok=True)
        self.scheduler = self._start(logs / "scheduler.log", "scheduler", "--host", "127.0.0.1", "--port", port,
                                     "--protocol", protocol, "--no-dashboard", *security)
        self.workers = [self._start(logs / f"worker{k}.log", "worker", self.address, "--nthreads", 1,
                                    "--nworkers", 1, "--no-nanny", "--memory-limit", "3GB", "--host", "127.0.0.1",
                                    "--no-dashboard", *security) for k in range(n)]
        self._wait_for_workers(n, logs, tls)

    def _start(self, log: Path, *args) -> subprocess.Popen:
        proc = subprocess.Popen([str(DASK), *map(str, args)], cwd=ROOT, env=_env(), stdout=open(log, "wb"),
                                stderr=subprocess.STDOUT)
        self.procs.append(proc)
        return proc

    def _wait_for_workers(self, n: int, logs: Path, tls) -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            registered = sum("Registered to:" in (logs / f"worker{k}.log").read_text() for k in range(n))
            if registered == n:
                return
            assert all(p.poll() is None for p in self.procs), [p.read_text() for p in logs.iterdir()]
            time.sleep(0.2)
        raise AssertionError("the Dask workers did not register in 60 s: " + (logs / "worker0.log").read_text())

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="module")
def model_path():
    return tiny_model_path()


def test_dask_batch_survives_a_killed_worker_then_resumes_and_overwrites(tmp_path, model_path):
    meshes = _tree(tmp_path / "data")
    out, report = tmp_path / "out", tmp_path / "report.jsonl"
    cluster = Cluster(tmp_path, 2)
    try:
        args = [sys.executable, "-m", "sfcn_core.cli", "segment", tmp_path / "data", "-o", out, "--model",
                model_path, "--scheduler", cluster.address, "--report", report]
        proc = subprocess.Popen(list(map(str, args)), cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while not list(out.rglob("*.ply")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        written_before_kill = len(list(out.rglob("*.ply")))
        cluster.workers[0].send_signal(signal.SIGKILL)  # mid-batch: the first output is there, not the last
        cluster.workers[0].wait(timeout=10)
        stdout, stderr = proc.communicate(timeout=180)
        assert 1 <= written_before_kill < len(meshes), "the kill did not land mid-batch"
        assert proc.returncode == 0, stderr
        assert stdout.startswith(f"{len(meshes)} meshes segmented")
        _check_outputs(meshes, out)
        rows = _report(report)
        assert sorted(rows) == sorted(m.name for m in meshes)
        for mesh_path, rel in meshes.items():
            row = rows[mesh_path.name]
            assert row["error"] is None and row["skipped"] is False and row["seconds"] > 0
            assert row["faces"] == load_mesh(mesh_path).n_source_faces
            assert row["output"] == str(out / rel.with_suffix(".ply")) and row["category"] in ("Human", "Plier")
        stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.ply")}

        again = sfcn("segment", tmp_path / "data", "-o", out, "--model", model_path, "--scheduler",
                     cluster.address, "--report", report)
        assert again.returncode == 0, again.stderr
        assert all(r["skipped"] and r["error"] is None for r in _report(report).values())
        assert {p: p.stat().st_mtime_ns for p in out.rglob("*.ply")} == stamps  # nothing rewritten
        assert [r["faces"] for r in _report(report).values()] == [rows[n]["faces"] for n in _report(report)]

        redo = sfcn("segment", tmp_path / "data", "-o", out, "--model", model_path, "--scheduler",
                    cluster.address, "--report", report, "--overwrite")
        assert redo.returncode == 0, redo.stderr
        assert not any(r["skipped"] for r in _report(report).values())
        assert all(p.stat().st_mtime_ns > stamps[p] for p in stamps)
        _check_outputs(meshes, out)

        # sfcn features and sfcn prepare go through the same machinery (the one worker left)
        feats = sfcn("features", tmp_path / "data" / "a", "-o", tmp_path / "feats", "--targets", 64,
                     "--scheduler", cluster.address)
        assert feats.returncode == 0, feats.stderr
        for name in ("airplane_74", "glasses_52"):
            with np.load(tmp_path / "feats" / f"{name}.npz", allow_pickle=False) as got:
                expected = compute_features(load_mesh(tmp_path / "data" / "a" / f"{name}.off"),
                                            FeatureSettings(n_targets=64))
                np.testing.assert_array_equal(got["features"], expected)
        before = {p.relative_to(cache_dir()) for p in cache_dir().rglob("*.npz")}
        # a work size no other test prepares these shapes at: every cache entry is new, whatever ran before
        prep = sfcn("prepare", tiny_dataset(tmp_path / "dataset"), "--work-faces", 1437, "--scheduler",
                    cluster.address)
        assert prep.returncode == 0, prep.stderr
        assert prep.stdout.startswith("prepared 2 of 2 shapes x 1 variants")
        new = {p.relative_to(cache_dir()) for p in cache_dir().rglob("*.npz")} - before
        assert sorted(str(p.parent) for p in new) == ["features"] * 2 + ["pyramid"] * 2 + ["work_mesh"] * 2
    finally:
        cluster.close()


def test_local_workers_report_a_broken_mesh_and_write_the_others(tmp_path, model_path):
    import trimesh

    meshes = _tree(tmp_path / "data", {"glasses_52.off": "x", "octopus_125.off": "x/y", "plier_214.off": ""})
    broken = tmp_path / "data" / "x" / "broken.off"
    broken.write_text("OFF\n3 1 0\n0 0 0\n1 0 zero\n")
    out, report = tmp_path / "out", tmp_path / "report.jsonl"
    out.mkdir()
    # a PLY that is not a complete labelled one where an output goes is done again, not skipped
    plier = load_mesh(SAMPLES / "plier_214.off")
    trimesh.Trimesh(plier.vertices, plier.faces, process=False).export(out / "plier_214.ply")
    done = sfcn("segment", tmp_path / "data", "-o", out, "--model", model_path, "--workers", "2",
                "--report", report)
    assert done.returncode == 2
    errors = [line for line in done.stderr.splitlines() if line.startswith("sfcn: error: ")]
    assert errors[0].startswith(f"sfcn: error: {broken}: ") and len(errors) == 2, done.stderr
    assert "1 of 4 meshes failed" in errors[1] and "Traceback" not in done.stderr
    # off a terminal: no progress bar (the warnings are the meshes' own: glasses and octopus are neither of
    # the tiny model's categories, so its automatic choice may say it is a guess)
    assert [line for line in done.stderr.splitlines() if not line.startswith("sfcn: warning: ")] == errors
    _check_outputs(meshes, out)
    assert not (out / "x" / "broken.ply").exists() and not list(out.rglob("*.part"))
    rows = _report(report)
    assert str(broken) in rows["broken.off"]["error"] and rows["broken.off"]["faces"] is None
    assert all(rows[m.name]["error"] is None and not rows[m.name]["skipped"] for m in meshes)
    # the same labels as one mesh at a time in one process
    one = sfcn("segment", tmp_path / "data" / "plier_214.off", "--model", model_path, "-o", tmp_path / "one.ply")
    assert one.returncode == 0, one.stderr
    mesh = load_mesh(tmp_path / "data" / "plier_214.off")
    np.testing.assert_array_equal(read_labels(out / "plier_214.ply", mesh).labels,
                                  read_labels(tmp_path / "one.ply", mesh).labels)


def test_local_batch_survives_a_killed_worker_process(tmp_path, model_path):
    """--workers 2, one of its worker processes killed after the first output: a new pool runs what the
    broken one still held, the killed process's mesh included, and the batch completes."""
    import psutil

    meshes = _tree(tmp_path / "data")
    out, report = tmp_path / "out", tmp_path / "report.jsonl"
    args = [sys.executable, "-m", "sfcn_core.cli", "segment", tmp_path / "data", "-o", out, "--model", model_path,
            "--workers", "2", "--report", report]
    proc = subprocess.Popen(list(map(str, args)), cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.rglob("*.ply")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    workers = [c for c in psutil.Process(proc.pid).children()
               if any("spawn_main" in part for part in c.cmdline())]
    written_before_kill = len(list(out.rglob("*.ply")))
    assert len(workers) == 2
    workers[0].send_signal(signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=180)
    assert 1 <= written_before_kill < len(meshes), "the kill did not land mid-batch"
    assert proc.returncode == 0, stderr
    assert stdout.startswith(f"{len(meshes)} meshes segmented")
    _check_outputs(meshes, out)
    assert all(r["error"] is None and not r["skipped"] for r in _report(report).values())


def test_batch_arguments_are_checked_before_the_work(tmp_path, model_path):
    _tree(tmp_path / "data", {"glasses_52.off": "", "octopus_125.off": "sub"})
    shutil.copy(SAMPLES / "glasses_52.off", tmp_path / "data" / "sub" / "glasses_52.off")
    clash = sfcn("segment", tmp_path / "data" / "glasses_52.off", tmp_path / "data" / "sub" / "glasses_52.off",
                 "-o", tmp_path / "out", "--model", model_path)
    assert clash.returncode == 2 and clash.stderr.startswith(f"sfcn: error: {tmp_path / 'out' / 'glasses_52.ply'}")
    missing = sfcn("segment", tmp_path / "data", tmp_path / "nothing", "-o", tmp_path / "out")
    assert missing.returncode == 2
    assert missing.stderr == f"sfcn: error: {tmp_path / 'nothing'}: no such file or folder\n"
    no_tls = sfcn("segment", tmp_path / "data", "-o", tmp_path / "out", "--scheduler", "tls://127.0.0.1:1")
    assert no_tls.returncode == 2 and "DASK_DISTRIBUTED__COMM__TLS__CA_FILE" in no_tls.stderr
    assert len(no_tls.stderr.splitlines()) == 1 and not (tmp_path / "out").exists()


def test_an_output_is_complete_only_as_the_batch_writes_it(tmp_path, model_path):
    import trimesh

    from sfcn_core.batch import is_complete, labelled_ply_header

    out = tmp_path / "plier.ply"
    done = sfcn("segment", SAMPLES / "plier_214.off", "--model", model_path, "--category", "Plier", "-o", out)
    assert done.returncode == 0, done.stderr
    assert labelled_ply_header(out) == (7604, "Plier") and is_complete(out)
    data = out.read_bytes()
    cut = tmp_path / "cut.ply"
    for size in (len(data) - 1, len(data) - 24, len(data) // 2):  # a copy cut short, by a byte or a face
        cut.write_bytes(data[:size])
        assert not is_complete(cut), size
    cut.write_bytes(data + b"\0" * 3)
    assert not is_complete(cut)
    plain = tmp_path / "plain.ply"  # a PLY without labels (trimesh's own export of the mesh)
    mesh = load_mesh(SAMPLES / "plier_214.off")
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(plain)
    assert not is_complete(plain) and not is_complete(tmp_path / "missing.ply")


def test_progress_bar_on_a_terminal(tmp_path, model_path):
    """stderr on a real pseudo-terminal: the batch draws one bar over the meshes (skipped ones counted)."""
    _tree(tmp_path / "data", {"glasses_52.off": "", "octopus_125.off": "sub"})
    (tmp_path / "out").mkdir()
    shutil.copy(tmp_path / "data" / "glasses_52.off", tmp_path / "glasses_52.off")
    first = sfcn("segment", tmp_path / "glasses_52.off", "--model", model_path, "-o", tmp_path / "out")
    # off a terminal no bar; the one line is the glasses' own: it is neither of the tiny model's categories
    assert first.returncode == 0, first.stderr
    assert all("the automatic choice is a guess" in line for line in first.stderr.splitlines()), first.stderr
    rc, stdout, terminal = run_with_stderr_on_a_terminal("segment", tmp_path / "data", "-o", tmp_path / "out",
                                                         "--model", model_path, env=_env(), timeout=120)
    assert rc == 0, terminal
    assert "segment:  50%" in terminal and "1/2" in terminal  # the complete one, before any work
    assert "segment: 100%" in terminal and "2/2" in terminal
    assert stdout.startswith("1 meshes segmented") and ", 1 skipped (complete)," in stdout


def _self_signed(folder: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 and its key, made with the openssl command line."""
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
                    "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", key, "-out", cert],
                   check=True, capture_output=True)
    return cert, key


def test_tls_cluster_with_a_self_signed_certificate(tmp_path, model_path):
    meshes = _tree(tmp_path / "data", {"glasses_52.off": "", "octopus_125.off": "deep/er"})
    cert, key = _self_signed(tmp_path)
    cluster = Cluster(tmp_path, 1, tls=(cert, cert, key))
    try:
        tls = {"DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(cert),
               "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": str(cert),
               "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": str(key)}
        done = sfcn("segment", tmp_path / "data", "-o", tmp_path / "out", "--model", model_path,
                    "--scheduler", cluster.address, env=_env(**tls))
        assert done.returncode == 0, done.stderr
        _check_outputs(meshes, tmp_path / "out")
        # the scheduler speaks TLS only: without the certificate the command cannot connect, in one line
        plain = sfcn("segment", tmp_path / "data", "-o", tmp_path / "out2", "--scheduler",
                     cluster.address.replace("tls://", "tcp://"),
                     env=_env(DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="3s"))
        assert plain.returncode == 2 and plain.stderr.startswith("sfcn: error: --scheduler tcp://"), plain.stderr
        assert len(plain.stderr.splitlines()) == 1 and not (tmp_path / "out2").exists()
    finally:
        cluster.close()
