"""`mov3d fetch objaverse` on local sources: objects/s and bytes/object, against a plain script in the same run.

Sources (tests/fetch_sources.py, no internet): GitHub = bare repositories reached through git's insteadOf
(each repository holds `--per-repo` selected GLBs and as many unselected files, as Objaverse-XL repositories
hold more than their selected objects); Smithsonian-style direct URLs = a loopback HTTP server. Objects are
textured GLB icospheres (5,120 faces, 256² texture) like benchmarks/ingest.py's, each distinct.

The network is loopback, so this measures what mov3d + objaverse.xl cost per object on top of the transfer
(clone, sha256 of every 3D file of a repository, pool start-up, atomic copy, bookkeeping): an upper bound on
the rate, and the bytes per object of these test objects. The real bytes per object are the ones
`mov3d fetch objaverse` prints at the end of a run on the real sources.

Baselines, same objects, same process count: `git clone --depth 1` + sha256 + copy of the selected files per
repository; `requests.get` + sha256 + write per URL.

Usage: python benchmarks/fetch.py [--repos 8] [--per-repo 8] [--urls 32] [--processes 2]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import trimesh
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fetch_sources import LoopbackServer, git_env, github_id, make_repo, sha256_bytes  # noqa: E402

from mov3d.fetch import fetch_objaverse  # noqa: E402
from mov3d.store import WorkDir  # noqa: E402


def glb(i: int) -> bytes:
    rng = np.random.default_rng(i)
    m = trimesh.creation.icosphere(subdivisions=4, radius=1 + 0.001 * i)
    uv = np.column_stack([np.arctan2(m.vertices[:, 1], m.vertices[:, 0]) / (2 * np.pi) + 0.5, m.vertices[:, 2] * 0.5 + 0.5])
    tex = Image.fromarray(rng.integers(0, 256, (256, 256, 3)).astype(np.uint8))
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.PBRMaterial(baseColorTexture=tex))
    return m.export(file_type="glb")


def baseline_github(repos: list[tuple[str, str, dict]], out: Path, processes: int) -> None:
    def one(item):
        name, commit, files = item
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run(["git", "clone", "-q", "--depth", "1", f"https://github.com/acme/{name}.git", tmp + "/r"],
                           check=True, env={**os.environ, "GIT_TERMINAL_PROMPT": "0"})
            for rel, sha in files.items():
                data = Path(tmp, "r", rel).read_bytes()
                if hashlib.sha256(data).hexdigest() == sha:
                    Path(out, f"{sha}.glb").write_bytes(data)

    with ThreadPoolExecutor(processes) as ex:
        list(ex.map(one, repos))


def baseline_http(urls: list[tuple[str, str]], out: Path, processes: int) -> None:
    import requests

    def one(item):
        url, sha = item
        data = requests.get(url).content
        if hashlib.sha256(data).hexdigest() == sha:
            Path(out, f"{sha}.glb").write_bytes(data)

    with ThreadPoolExecutor(processes) as ex:
        list(ex.map(one, urls))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repos", type=int, default=8)
    ap.add_argument("--per-repo", type=int, default=8)
    ap.add_argument("--urls", type=int, default=32)
    ap.add_argument("--processes", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "hosts"
        base.mkdir()
        os.environ.update(git_env(base))
        k = 0
        rows, repos = [], []
        for r in range(args.repos):
            files, wanted = {}, {}
            for j in range(2 * args.per_repo):
                data = glb(k)
                k += 1
                files[f"models/m{j}.glb"] = data
                if j < args.per_repo:
                    wanted[f"models/m{j}.glb"] = sha256_bytes(data)
            commit = make_repo(base, "acme", f"r{r}", files)
            repos.append((f"r{r}", commit, wanted))
            rows += [(github_id("acme", f"r{r}", commit, rel), "github", sha) for rel, sha in wanted.items()]
        http = tmp / "http"
        http.mkdir()
        urls = []
        for i in range(args.urls):
            data = glb(k)
            k += 1
            (http / f"u{i}.glb").write_bytes(data)
            urls.append((f"u{i}.glb", sha256_bytes(data)))
        with LoopbackServer(http) as srv:
            rows += [(srv.url(name), "smithsonian", sha) for name, sha in urls]
            ann = pd.DataFrame(rows, columns=["fileIdentifier", "source", "sha256"]).assign(license="CC0", fileType="glb")
            ann.to_parquet(tmp / "ann.parquet")
            print(f"{len(rows)} objects: {args.repos} repositories x {args.per_repo} selected "
                  f"(+{args.per_repo} unselected each), {args.urls} URLs; processes={args.processes}")
            for source in ("github", "smithsonian"):
                n = sum(r[1] == source for r in rows)
                work = WorkDir(tmp / f"work-{source}")
                t0 = time.perf_counter()
                s = fetch_objaverse(work, annotations=tmp / "ann.parquet", sources=[source], processes=args.processes)
                t_fetch = time.perf_counter() - t0
                assert s.downloaded == n, (s.downloaded, n, dict(s.failures))
                t0 = time.perf_counter()
                again = fetch_objaverse(work, annotations=tmp / "ann.parquet", sources=[source], processes=args.processes)
                t_again = time.perf_counter() - t0
                assert again.downloaded == 0
                out = tmp / f"baseline-{source}"
                out.mkdir()
                t0 = time.perf_counter()
                if source == "github":
                    baseline_github(repos, out, args.processes)
                else:
                    baseline_http([(srv.url(name), sha) for name, sha in urls], out, args.processes)
                t_base = time.perf_counter() - t0
                assert len(list(out.iterdir())) == n
                print(f"{source:12s} fetch {n / t_fetch:6.1f} objects/s ({t_fetch:.2f} s, download part {s.seconds:.2f} s), "
                      f"{s.bytes_downloaded / n / 1e3:.0f} KB/object; plain script {n / t_base:6.1f} objects/s "
                      f"-> fetch/plain time {t_fetch / t_base:.2f}x; rerun with all on disk {t_again:.2f} s")
                shutil.rmtree(out)


if __name__ == "__main__":
    main()
