"""The Ray executor: the same bytes as the local one, and a killed worker loses nothing."""

import hashlib
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import trimesh

from mov3d.config import load_recipe
from mov3d.executor import LocalExecutor
from mov3d.ingest import ingest
from mov3d.ingest.procedural import ingest_procedural
from mov3d.render.stage import RenderSpec, run_render
from mov3d.store import WorkDir

ray = pytest.importorskip("ray", reason="the ray extra is part of the test install (pip install '.[test,ray]')")


@pytest.fixture(scope="module")
def ray_executor():
    from mov3d.executor import RayExecutor

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield RayExecutor()
    ray.shutdown()


def _digest(work: WorkDir, folders=("clouds", "manifests", "shards")) -> dict:
    out = {}
    for name in folders:
        for p in sorted((work.root / name).rglob("*")):
            if p.is_file():
                out[str(p.relative_to(work.root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.mark.slow
def test_ray_ingest_and_render_are_byte_identical_to_local(tmp_path, ray_executor):
    recipe = load_recipe("demo")
    local, remote = WorkDir(tmp_path / "local"), WorkDir(tmp_path / "ray")
    ingest_procedural(local, recipe, n=4, executor=LocalExecutor(1))
    ingest_procedural(remote, recipe, n=4, executor=ray_executor)
    run_render(local, RenderSpec(), n_val=2, shard_size=4, executor=LocalExecutor(1))
    run_render(remote, RenderSpec(), n_val=2, shard_size=4, executor=ray_executor)
    a, b = _digest(local), _digest(remote)
    assert a == b and sum(k.startswith("shards/") for k in a) >= 3


def _ray_task_pids() -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if cmd.startswith("ray::_ray_call"):
                pids.append(int(d.name))
    return pids


def test_a_killed_worker_is_retried_and_nothing_is_lost_or_duplicated(tmp_path, ray_executor):
    src = tmp_path / "src"
    src.mkdir()
    for i in range(24):
        m = trimesh.creation.icosphere(subdivisions=2, radius=1 + 0.01 * i)
        (src / f"obj_{i:03d}.stl").write_bytes(m.export(file_type="stl"))
    recipe = load_recipe("3dmov")
    recipe["sources"]["objaverse"]["points"] = 150_000
    ref = WorkDir(tmp_path / "ref")
    ingest("objaverse", ref, recipe, root=src, executor=LocalExecutor(1))
    killed = []

    def killer():
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            pids = _ray_task_pids()
            if pids and len(list((tmp_path / "w" / "clouds").rglob("*.npz"))) >= 3:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.05)

    t = threading.Thread(target=killer)
    t.start()
    w = WorkDir(tmp_path / "w")
    s = ingest("objaverse", w, recipe, root=src, executor=ray_executor)
    t.join()
    assert killed, "no Ray worker was caught mid-task"
    assert s.processed == 24 and s.n_failures == 0 and s.clouds == 24
    assert _digest(w, ("clouds", "manifests")) == _digest(ref, ("clouds", "manifests"))


def test_executor_flag_on_the_cli(tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli

    r = CliRunner().invoke(cli, ["ingest", "demo", "--work", str(tmp_path / "w"), "--n", "1"])
    assert r.exit_code == 0
    r = CliRunner().invoke(cli, ["render", "--work", str(tmp_path / "w"), "--executor", "spark"])
    assert r.exit_code == 2 and "local or ray" in r.output
