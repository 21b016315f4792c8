"""`mov3d fetch objaverse` on local stand-ins for GitHub and a direct-URL host (tests/fetch_sources.py).

The objects go through objaverse.xl.download_objects' real code: `git clone` of https://github.com/... (rewritten
by insteadOf to local bare repositories), `git lfs pull`, and `requests.get` of Smithsonian-style URLs.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from fetch_sources import LoopbackServer, git_env, github_id, make_repo, sha256_bytes
from formats import binary_stl, two_colour_plane_glb
from typer.testing import CliRunner

from mov3d.cli import app
from mov3d.fetch import fetch_objaverse, select_objects
from mov3d.fetch.objaverse import read_ids
from mov3d.store import WorkDir

REPO = Path(__file__).resolve().parents[1]


def _glb(tmp: Path, name: str, left, right) -> bytes:
    return two_colour_plane_glb(tmp / name, left=left, right=right).read_bytes()


def _stl(tmp: Path, name: str, extents) -> bytes:
    return binary_stl(tmp / name, extents=extents).read_bytes()


@pytest.fixture
def sources(tmp_path, monkeypatch):
    """Repositories, an HTTP folder and the annotations that describe them (some wrongly, on purpose)."""
    base = tmp_path / "hosts"
    base.mkdir()
    for k, v in git_env(base).items():
        monkeypatch.setenv(k, v)
    made = tmp_path / "made"
    a = _glb(made, "a.glb", (255, 0, 0), (0, 0, 255))
    b = _stl(made, "b.stl", (1.0, 2.0, 4.0))
    c = _glb(made, "c.glb", (0, 255, 0), (255, 255, 0))
    d = _glb(made, "d.glb", (9, 9, 9), (200, 200, 200))
    extra = _glb(made, "e.glb", (1, 2, 3), (4, 5, 6))
    big = _glb(made, "lfs.glb", (10, 20, 30), (40, 50, 60))
    gone = _glb(made, "gone.glb", (7, 7, 7), (8, 8, 8))
    s1 = _glb(made, "s1.glb", (255, 128, 0), (0, 128, 255))
    s2 = _glb(made, "s2.glb", (128, 0, 255), (0, 255, 128))
    s404 = _glb(made, "s404.glb", (50, 60, 70), (80, 90, 100))

    shapes = make_repo(base, "acme", "shapes", {"a.glb": a, "models/b.stl": b, "c.glb": c, "new/d.glb": d,
                                                "unselected.glb": extra, "README.md": b"hello\n"})
    lfsok = make_repo(base, "acme", "lfsok", {"notes.txt": b"x\n"}, lfs={"big.glb": big})
    lfsbad = make_repo(base, "acme", "lfsbad", {"notes.txt": b"y\n"}, lfs={"big.glb": big}, lfs_pointer_only=True)
    http = tmp_path / "http"
    http.mkdir()
    (http / "s1.glb").write_bytes(s1)
    (http / "s2.glb").write_bytes(s2)
    (http / "sbad.glb").write_bytes(c)

    def gh(repo, commit, path):
        return github_id("acme", repo, commit, path)

    srv = LoopbackServer(http).__enter__()
    rows = [
        (gh("shapes", shapes, "a.glb"), "github", "CC-BY-4.0", "glb", sha256_bytes(a)),
        (gh("shapes", shapes, "copy-of-a.glb"), "github", "CC-BY-4.0", "glb", sha256_bytes(a)),  # a duplicate
        (gh("shapes", shapes, "models/b.stl"), "github", "MIT", "stl", sha256_bytes(b)),
        (gh("shapes", shapes, "c.glb"), "github", "MIT", "glb", sha256_bytes(b"not c")),  # modified
        (gh("shapes", shapes, "old/d.glb"), "github", "MIT", "glb", sha256_bytes(d)),  # moved within its repo
        (gh("shapes", shapes, "scene.fbx"), "github", "MIT", "fbx", sha256_bytes(b"fbx")),  # not a default type
        (gh("lfsok", lfsok, "big.glb"), "github", "CC0", "glb", sha256_bytes(big)),
        (gh("lfsbad", lfsbad, "big.glb"), "github", "CC0", "glb", sha256_bytes(big + b"!")),
        (gh("gone", "0" * 40, "gone.glb"), "github", "CC0", "glb", sha256_bytes(gone)),  # no such repository
        (srv.url("s1.glb"), "smithsonian", "CC0", "glb", sha256_bytes(s1)),
        (srv.url("s2.glb"), "smithsonian", "CC0", "glb", sha256_bytes(s2)),
        (srv.url("s404.glb"), "smithsonian", "CC0", "glb", sha256_bytes(s404)),  # 404
        (srv.url("sbad.glb"), "smithsonian", "CC0", "glb", sha256_bytes(s2 + b"!")),  # modified
    ]
    df = pd.DataFrame(rows, columns=["fileIdentifier", "source", "license", "fileType", "sha256"])
    df["metadata"] = "{}"
    ann = tmp_path / "annotations.parquet"
    df.to_parquet(ann)
    yield {"ann": ann, "df": df, "srv": srv, "http": http, "files": {f"{sha256_bytes(x)}.{ext}": x for x, ext in
                                                             ((a, "glb"), (b, "stl"), (d, "glb"), (big, "glb"),
                                                              (s1, "glb"), (s2, "glb"))},
           "big": big,
           "s404": s404, "gh": gh, "shapes": shapes, "lfsbad": lfsbad}
    srv.__exit__(None, None, None)


def _failures(work):
    return {r["path"]: r for r in pq.read_table(work.failures_manifest).to_pylist() if r["stage"] == "fetch"}


def test_fetch_keeps_found_files_and_records_missing_and_modified(tmp_path, sources):
    work = WorkDir(tmp_path / "work")
    s = fetch_objaverse(work, annotations=sources["ann"], processes=2)
    root = work.root / "sources" / "objaverse"
    assert s.root == root
    # every found object is its own file, named by its sha256, holding exactly the source bytes
    on_disk = {p.name: p.read_bytes() for p in (root / "objects").iterdir()}
    assert on_disk == sources["files"]  # including the LFS file's real content (git lfs pull ran), not its pointer
    assert f"{sha256_bytes(sources['big'])}.glb" in on_disk
    # no repository, clone or package copy is kept
    assert sorted(p.name for p in root.iterdir()) == [".fetch", "annotations.parquet", "objects"]
    assert not (root / ".fetch" / "tmp").exists()
    gh = sources["gh"]
    fails = {k: v["error_type"] for k, v in _failures(work).items()}
    assert fails == {
        gh("shapes", sources["shapes"], "c.glb"): "modified",
        gh("gone", "0" * 40, "gone.glb"): "missing",
        gh("lfsbad", sources["lfsbad"], "big.glb"): "lfs_failed",
        sources["srv"].url("s404.glb"): "missing",
        sources["srv"].url("sbad.glb"): "modified",
    }
    msgs = {k: v["message"] for k, v in _failures(work).items()}
    assert "acme/gone" in msgs[gh("gone", "0" * 40, "gone.glb")]
    assert "git lfs pull" in msgs[gh("lfsbad", sources["lfsbad"], "big.glb")]
    assert (s.selected, s.already, s.downloaded) == (11, 0, 6)
    assert s.selection.duplicates == 1 and s.selection.filtered == 1
    assert dict(s.failures) == {"modified": 2, "missing": 2, "lfs_failed": 1}
    assert s.bytes_downloaded == sum(len(x) for x in sources["files"].values())
    # the selection, written for ingest: one row per distinct sha256 with its licence and local path
    sel = pq.read_table(root / "annotations.parquet").to_pylist()
    assert len(sel) == 11 and len({r["sha256"] for r in sel}) == 11
    assert all(r["local_path"] == f"objects/{r['sha256']}.{r['fileType']}" for r in sel)

    # a rerun downloads nothing and does not retry the failures
    before = {p: p.stat().st_mtime_ns for p in (root / "objects").iterdir()}
    n_requests = len(sources["srv"].requests)
    again = fetch_objaverse(work, annotations=sources["ann"], processes=2)
    assert (again.already, again.downloaded, again.skipped_failed) == (6, 0, 5)
    assert len(sources["srv"].requests) == n_requests
    assert {p: p.stat().st_mtime_ns for p in (root / "objects").iterdir()} == before
    assert {k: v["error_type"] for k, v in _failures(work).items()} == fails

    # --retry-failed tries them again: the file now served arrives and its failure row goes
    (sources["http"] / "s404.glb").write_bytes(sources["s404"])
    third = fetch_objaverse(work, annotations=sources["ann"], processes=2, retry_failed=True)
    assert third.downloaded == 1 and (root / "objects" / f"{sha256_bytes(sources['s404'])}.glb").exists()
    assert sources["srv"].url("s404.glb") not in _failures(work)
    assert len(_failures(work)) == 4


def test_selection_is_deterministic_nested_and_order_free(tmp_path):
    rows = [{"fileIdentifier": f"https://x/{i}.glb", "source": "smithsonian", "license": "CC0" if i % 3 else "MIT",
             "fileType": "glb", "sha256": sha256_bytes(str(i).encode())} for i in range(200)]
    df = pd.DataFrame(rows)
    pick = lambda d, n, seed=0, **kw: [r["sha256"] for r in select_objects(d, n=n, seed=seed, **kw).rows]  # noqa: E731
    ten = pick(df, 10)
    assert len(ten) == 10 and ten == pick(df.iloc[::-1].reset_index(drop=True), 10)  # row order does not matter
    assert set(ten) < set(pick(df, 40))  # a larger draw keeps the smaller one
    assert set(ten) != set(pick(df, 10, seed=1))
    mit = select_objects(df, licenses=["mit"])
    assert len(mit.rows) == 67 and mit.filtered == 133 and {r["license"] for r in mit.rows} == {"MIT"}
    ids = {rows[5]["sha256"], rows[7]["fileIdentifier"], "f" * 64}
    got = select_objects(df, ids=ids)
    assert {r["fileIdentifier"] for r in got.rows} == {rows[5]["fileIdentifier"], rows[7]["fileIdentifier"]}
    assert got.ids_not_found == 1
    pd.DataFrame({"sha256": [rows[5]["sha256"], rows[9]["sha256"]]}).to_parquet(tmp_path / "other.parquet")
    assert {r["sha256"] for r in select_objects(df, ids=read_ids(tmp_path / "other.parquet")).rows} == \
        {rows[5]["sha256"], rows[9]["sha256"]}
    (tmp_path / "ids.txt").write_text(f"# ours\n{rows[5]['sha256'].upper()}\n\n{rows[7]['fileIdentifier']}\n")
    assert read_ids(tmp_path / "ids.txt") == {rows[5]["sha256"], rows[7]["fileIdentifier"]}
    holes = pd.DataFrame({"fileIdentifier": ["https://x/a.glb", "https://x/b.stl", None, "https://x/d.glb"],
                          "source": ["smithsonian"] * 4, "license": [None, float("nan"), "MIT", pd.NA],
                          "sha256": ["A" * 64, "b" * 64, "c" * 64, None]}).astype({"license": "object"})
    got = select_objects(holes)  # no fileType column: from the identifier's extension
    assert [(r["license"], r["fileType"], r["sha256"]) for r in got.rows] == [("unknown", "glb", "a" * 64),
                                                                              ("unknown", "stl", "b" * 64)]
    assert got.no_sha256 == 2
    from mov3d.ingest.objaverse import SUPPORTED

    from mov3d.config import base_default

    assert set(base_default("fetch.objaverse.file_types")) == set(SUPPORTED) - {"gltf"}  # what ingest reads from one file
    no_ext = df.assign(fileIdentifier=df["fileIdentifier"].str.removesuffix(".glb"), fileType="FBX")
    assert select_objects(no_ext).rows == [] and len(select_objects(no_ext, file_types=["fbx"]).rows) == 200
    dup = pd.concat([df, df.assign(fileIdentifier=df["fileIdentifier"] + "?copy")])
    assert select_objects(dup).duplicates == 200 and pick(dup, 10) == ten


def test_fetch_resumes_after_a_kill_without_partial_files(tmp_path):
    made, http = tmp_path / "made", tmp_path / "http"
    http.mkdir()
    blobs = [_glb(made, f"o{i}.glb", (i * 40, 0, 0), (0, 0, 255 - i * 40)) for i in range(6)]
    for i, blob in enumerate(blobs):
        (http / f"o{i}.glb").write_bytes(blob)
    env = {**os.environ, "PYTHONPATH": str(REPO), "NO_PROXY": "127.0.0.1", "no_proxy": "127.0.0.1"}
    with LoopbackServer(http, chunk_delay=0.15) as srv:
        pd.DataFrame({"fileIdentifier": [srv.url(f"o{i}.glb") for i in range(6)], "source": "smithsonian",
                      "license": "CC0", "fileType": "glb", "sha256": [sha256_bytes(b) for b in blobs]}
                     ).to_csv(tmp_path / "ann.csv", index=False)
        cmd = [sys.executable, "-m", "mov3d", "fetch", "objaverse", "--work", str(tmp_path / "work"),
               "--annotations", str(tmp_path / "ann.csv"), "-j", "1", "--batch-size", "1"]
        objects = tmp_path / "work" / "sources" / "objaverse" / "objects"
        proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.time() + 60
        while time.time() < deadline and not (objects.is_dir() and len(list(objects.iterdir())) >= 2):
            time.sleep(0.02)
        time.sleep(0.3)  # into the next object's transfer
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        kept = list(objects.iterdir())
        assert 2 <= len(kept) < 6
        assert all(sha256_bytes(p.read_bytes()) == p.name.split(".")[0] for p in kept)  # only whole files
        n_before = len(srv.requests)
        srv.chunk_delay = 0
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        assert f"{len(kept)} already on disk, {6 - len(kept)} downloaded" in out.stdout
        kept_names = {p.name for p in kept}
        assert sorted(srv.requests[n_before:]) == sorted(  # the rerun asks only for what the killed run lacked
            f"o{i}.glb" for i, b in enumerate(blobs) if f"{sha256_bytes(b)}.glb" not in kept_names)
    assert sorted(p.name for p in objects.iterdir()) == sorted(f"{sha256_bytes(b)}.glb" for b in blobs)
    assert not any(p.name.startswith(".tmp") for p in objects.iterdir())


def test_cli_fetch_then_ingest_reads_the_selection_with_its_licences(tmp_path, monkeypatch):
    made, http = tmp_path / "made", tmp_path / "http"
    http.mkdir()
    blobs = [_glb(made, f"o{i}.glb", (200, i * 20, 0), (0, i * 20, 200)) for i in range(5)]
    stl = _stl(made, "box.stl", (1.0, 1.0, 3.0))
    for i, blob in enumerate(blobs):
        (http / f"o{i}.glb").write_bytes(blob)
    (http / "box.stl").write_bytes(stl)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    monkeypatch.setenv("MOV3D_WORK", str(tmp_path / "work"))
    monkeypatch.delenv("MOV3D_OBJAVERSE_ROOT", raising=False)
    with LoopbackServer(http) as srv:
        ann = [{"fileIdentifier": srv.url(f"o{i}.glb"), "source": "smithsonian", "license": f"L{i}",
                "fileType": "glb", "sha256": sha256_bytes(b), "metadata": {"i": i}} for i, b in enumerate(blobs)]
        ann.append({"fileIdentifier": srv.url("box.stl"), "source": "smithsonian", "license": "L-stl",
                    "fileType": "stl", "sha256": sha256_bytes(stl), "metadata": None})
        (tmp_path / "ann.json").write_text(json.dumps(ann))
        runner = CliRunner()
        r = runner.invoke(app, ["fetch", "objaverse", "--annotations", str(tmp_path / "ann.json"), "--n", "4",
                                "--seed", "3", "-j", "2"])
        assert r.exit_code == 0, r.output
        assert "4 selected, 0 already on disk, 4 downloaded, 0 missing, 0 modified" in r.output
    r = runner.invoke(app, ["ingest", "objaverse", "--points", "500"])
    assert r.exit_code == 0, r.output
    clouds = pq.read_table(tmp_path / "work" / "manifests" / "clouds.parquet").to_pylist()
    sel = {x["sha256"]: x for x in pq.read_table(tmp_path / "work" / "sources" / "objaverse" / "annotations.parquet").to_pylist()}
    assert len(clouds) == 4 and {c["src_sha256"] for c in clouds} == set(sel)
    for c in clouds:
        assert c["license"] == sel[c["src_sha256"]]["license"] and c["file_identifier"] == sel[c["src_sha256"]]["fileIdentifier"]
        assert c["annotation_source"] == "smithsonian"


def test_a_second_fetch_on_the_same_root_is_refused(tmp_path):
    import fcntl

    from mov3d.errors import Mov3dError

    pd.DataFrame({"fileIdentifier": ["http://127.0.0.1:9/x.glb"], "source": ["smithsonian"], "license": ["CC0"],
                  "fileType": ["glb"], "sha256": ["a" * 64]}).to_csv(tmp_path / "ann.csv", index=False)
    work = WorkDir(tmp_path / "work")
    state = work.root / "sources" / "objaverse" / ".fetch"
    state.mkdir(parents=True)
    with open(state / "lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        with pytest.raises(Mov3dError, match="another `mov3d fetch objaverse` is running"):
            fetch_objaverse(work, annotations=tmp_path / "ann.csv")
    assert not (state.parent / "annotations.parquet").exists()


def test_download_env_appends_git_config_and_restores_the_process(tmp_path, monkeypatch):
    import tempfile

    from mov3d.fetch.objaverse import _download_env

    monkeypatch.setenv("GIT_CONFIG_COUNT", "1")
    monkeypatch.setenv("GIT_CONFIG_KEY_0", "url.file:///elsewhere/.insteadOf")
    monkeypatch.setenv("GIT_CONFIG_VALUE_0", "https://github.com/")
    monkeypatch.setenv("GIT_TERMINAL_PROMPT", "1")
    monkeypatch.setenv("GIT_CONFIG_NOSYSTEM", "1")
    monkeypatch.setenv("GIT_CONFIG_GLOBAL", str(tmp_path / "empty"))
    saved = dict(os.environ), tempfile.tempdir

    def get(key):
        return subprocess.run(["git", "config", "--get", key], capture_output=True, text=True).stdout.strip()

    with _download_env(tmp_path):
        assert os.environ["GIT_TERMINAL_PROMPT"] == "0" and os.environ["GIT_LFS_SKIP_SMUDGE"] == "1"
        assert get("url.file:///elsewhere/.insteadOf") == "https://github.com/"  # the caller's entry is kept
        assert get("filter.lfs.process") == "git-lfs filter-process" and get("filter.lfs.required") == "true"
        assert tempfile.gettempdir().startswith(str(tmp_path / ".fetch" / "tmp"))
    assert (dict(os.environ), tempfile.tempdir) == saved
    assert get("filter.lfs.process") == ""
