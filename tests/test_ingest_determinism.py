"""Same inputs -> byte-identical store and manifests, whatever the workers, order, or interruptions."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh

from mov3d.ingest import ingest
from mov3d.ingest.procedural import ingest_procedural, write_procedural_sources
from mov3d.store import WorkDir


def _digest(work: WorkDir) -> dict[str, str]:
    out = {}
    for folder in (work.clouds, work.manifests):
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                out[str(p.relative_to(work.root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _stat(work: WorkDir) -> dict[str, tuple]:
    out = {}
    for folder in (work.clouds, work.manifests):
        for p in folder.rglob("*"):
            st = p.stat()
            out[str(p)] = (st.st_mtime_ns, st.st_ino, st.st_size)
    return out


@pytest.mark.slow
def test_workers_and_order_do_not_change_bytes_and_rerun_writes_nothing(tmp_path, monkeypatch):
    from mov3d.config import load_recipe

    recipe = load_recipe("demo")
    a = WorkDir(tmp_path / "a")
    ingest_procedural(a, recipe, n=6, workers=1)
    b = WorkDir(tmp_path / "b")
    ingest_procedural(b, recipe, n=6, workers=2)
    assert _digest(a) == _digest(b) and len(_digest(a)) > 20

    # reversed listing and processing order
    import mov3d.ingest.objaverse as obj
    import mov3d.ingest.scannet as sc
    import mov3d.ingest.toscene as ts

    for mod in (obj, sc, ts):
        orig = mod.discover
        monkeypatch.setattr(mod, "discover", lambda root, params, _o=orig: reversed(list(_o(root, params))))
    c = WorkDir(tmp_path / "c")
    ingest_procedural(c, recipe, n=6, workers=1)
    assert _digest(c) == _digest(a)

    before = _stat(a)
    summaries = ingest_procedural(a, recipe, n=6, workers=2)
    assert all(s.processed == 0 and s.skipped == s.discovered for s in summaries)
    assert _stat(a) == before  # not a single file rewritten


def test_changing_a_parameter_reingests_only_what_it_affects(tmp_path):
    from mov3d.config import load_recipe

    recipe = load_recipe("demo")
    w = WorkDir(tmp_path / "w")
    ingest_procedural(w, recipe, n=4)
    recipe["sources"]["objaverse"]["points"] = 1234
    summaries = {s.source: s for s in ingest_procedural(w, recipe, n=4)}
    assert summaries["objaverse"].processed == 4
    assert summaries["toscene"].processed == 0 and summaries["scannet"].processed == 0


def _objects(root: Path, n: int) -> None:
    root.mkdir(parents=True)
    for i in range(n):
        m = trimesh.creation.icosphere(subdivisions=2, radius=1 + 0.01 * i)
        (root / f"obj_{i:03d}.stl").write_bytes(m.export(file_type="stl"))


@pytest.mark.slow
def test_kill_minus_nine_then_rerun_is_byte_identical(tmp_path):
    from mov3d.config import load_recipe

    src = tmp_path / "src"
    _objects(src, 40)
    recipe = load_recipe("3dmov")
    recipe["sources"]["objaverse"]["points"] = 150_000
    ref = WorkDir(tmp_path / "ref")
    ingest("objaverse", ref, recipe, root=src)

    killed = WorkDir(tmp_path / "killed")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    cmd = [sys.executable, "-m", "mov3d", "ingest", "objaverse", "--root", str(src), "--work", str(killed.root),
           "--points", "150000"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        n = len(list(killed.clouds.rglob("*.npz"))) if killed.clouds.exists() else 0
        if n >= 8:
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = len(list(killed.clouds.rglob("*.npz")))
    assert 8 <= partial < 40, partial  # really stopped part-way
    s = ingest("objaverse", killed, recipe, root=src)
    assert s.skipped >= 1 and s.processed + s.skipped == 40
    assert not list(killed.root.rglob(".tmp-*"))
    assert _digest(killed) == _digest(ref)


def test_demo_sources_are_deterministic(tmp_path):
    write_procedural_sources(tmp_path / "x", n=5, seed=3)
    write_procedural_sources(tmp_path / "y", n=5, seed=3)
    files = sorted(p.relative_to(tmp_path / "x") for p in (tmp_path / "x").rglob("*") if p.is_file())
    assert len(files) > 10
    for f in files:
        assert (tmp_path / "x" / f).read_bytes() == (tmp_path / "y" / f).read_bytes(), f
    write_procedural_sources(tmp_path / "z", n=5, seed=4)
    assert any((tmp_path / "z" / f).read_bytes() != (tmp_path / "x" / f).read_bytes() for f in files)
