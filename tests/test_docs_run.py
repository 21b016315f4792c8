"""The docs run as written: every command block of README.md and docs/*.md (tests/docs_blocks.py says what a block
is and how it runs at test sizes) is run — or carries a not-run marker with its reason, counted — against data this
test makes: a tiny trained policy (``runs/bear``, its tasks the page's), a tiny encoder, Meta-World demonstrations
recorded as bags, the embedded procedural data in the real source formats."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from docs_blocks import ROOT, blocks, stable, substitute


def test_every_command_block_runs_or_says_why_not():
    """Fast: the blocks are found and classified; every command block a test cannot run carries its reason."""
    bs = blocks()
    kinds = {b.kind for b in bs}
    assert {"shell", "python", "json"} <= kinds and len(bs) >= 20
    for b in bs:
        if b.not_run is not None:
            assert len(b.not_run) > 10, (b.where, b.not_run)
    runnable = [b for b in bs if b.kind in ("shell", "python", "json") and b.not_run is None]
    assert len(runnable) >= 10, [b.where for b in runnable]


@pytest.fixture(scope="module")
def page_world(tmp_path_factory):
    """The files the pages' commands name: built once."""
    import torch

    from mov3d.config import load_recipe
    from mov3d.ingest.procedural import write_procedural_sources
    from mov3d.models.geolink import geolink_tiny
    from mov3d.models.io import save_encoder
    from mov3d.policy.io import save_policy
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig
    from mov3d.sim.generate import generate_demos

    tmp = tmp_path_factory.mktemp("docs")
    torch.manual_seed(0)
    encoder = save_encoder(geolink_tiny(), tmp / "enc" / "encoder.safetensors")
    generate_demos(["reach-v3"], 2, tmp / "native", seed=0, size=64, as_bags=tmp / "bags")
    torch.manual_seed(0)
    cfg = PolicyConfig(img_size=64, dim=32, heads=2, per_view_depth=1, joint_depth=1, heatmap_size=16,
                       tasks=("pick-bear", "plug-cable"))
    save_policy(tmp / "runs" / "bear", MultiviewPolicy(cfg), {"kind": "none"}, load_recipe("finetune_tiny"))
    write_procedural_sources(tmp / "sources", n=4)
    from mov3d.demos.ros import import_recordings
    from mov3d.ingest.procedural import ingest_procedural
    from mov3d.render.stage import RenderSpec, run_render
    from mov3d.store import WorkDir

    import_recordings(sorted((tmp / "bags" / "reach-v3").glob("episode*")), tmp / "demos", "pick-bear")  # policy.md's
    demo = WorkDir(tmp / "demo-work")  # data-formats.md's shards
    ingest_procedural(demo, load_recipe("demo"), n=4)
    run_render(demo, RenderSpec(), n_val=2, shard_size=8)
    shards = sorted(p.name for p in demo.shards.glob("train-*.tar"))
    pattern = str(demo.shards / (shards[0] if len(shards) == 1 else
                                 f"train-{{{shards[0][6:12]}..{shards[-1][6:12]}}}.tar"))
    return {"tmp": tmp, "encoder": str(encoder), "bags": str(tmp / "bags"), "sources": str(tmp / "sources"),
            "work": str(tmp / "work"), "repo": str(ROOT), "demo_shards": pattern}


def camera_arrays():
    """What a driver gives: a ray-cast table and box (tests/test_deploy.py's scene)."""
    from test_deploy import CAM, K, scene_frame

    rgb, depth, _ = scene_frame(K, CAM)
    return {"rgb": rgb, "depth": depth, "K": K, "T_base_optical": CAM}


def run_shell(cmd: str, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_the_pages_commands_run(page_world):
    from mov3d.policy import load
    from mov3d.policy.serve import PolicyServer, policy_metadata

    tmp = page_world["tmp"]
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "OMP_NUM_THREADS": "1",
           "MOV3D_WORK": page_world["work"]}
    policy = load(tmp / "runs" / "bear")
    server = PolicyServer(policy, policy_metadata(tmp / "runs" / "bear", policy), port=0).start()
    values = {**page_world, "server_url": server.url}
    ran, not_run, failures = [], [], []
    import shutil

    try:
        for b in blocks():
            cwd = tmp / "pages" / b.page.stem  # a reader follows one page: each page's commands in a folder of its own
            if not cwd.exists():
                cwd.mkdir(parents=True)
                shutil.copytree(tmp / "runs", cwd / "runs")
                shutil.copytree(tmp / "demos", cwd / "demos")
            if b.not_run is not None:
                not_run.append((b.where, b.not_run))
                continue
            if b.kind == "json":
                json.loads(b.text)
                ran.append(b.where)
            elif b.kind == "python":
                code = "\n".join(substitute(ln, values) for ln in b.text.splitlines())
                prev = os.getcwd()
                os.chdir(cwd)
                try:
                    exec(compile(code, b.where, "exec"), {**camera_arrays()})
                except Exception as e:  # noqa: BLE001 - every block's failure is reported
                    failures.append(f"{b.where}: {type(e).__name__}: {e}")
                finally:
                    os.chdir(prev)
                ran.append(b.where)
            elif b.kind == "shell":
                shown = [ln for ln in b.text.splitlines() if ln.strip() and not ln.startswith("$")]
                for cmd in b.commands():
                    if cmd.startswith("$ "):
                        out = run_output(substitute(cmd[2:].split(" [")[0], values), cwd, env)
                        for want in [stable(ln) for ln in shown if ln.split()[0] in ("serving", "stopped")]:
                            if not any(ln.startswith(want) for ln in out.splitlines()):
                                failures.append(f"{b.where}: no output line starting {want!r} in {out[-500:]!r}")
                        continue
                    line = substitute(cmd, values)
                    r = run_shell(line, cwd, env)
                    if r.returncode != 0:
                        failures.append(f"{b.where}: `{line}` exited {r.returncode}: {(r.stderr or r.stdout)[-800:]}")
                ran.append(b.where)
    finally:
        server.stop()
    print(f"docs blocks: {len(ran)} run, {len(not_run)} not run: " + "; ".join(f"{w} ({why})" for w, why in not_run))
    assert not failures, "\n".join(failures)
    assert len(ran) >= 10


def run_output(cmd: str, cwd: Path, env: dict) -> str:
    """A server command shown with its output: started on a free port, stopped by SIGTERM once it is serving;
    its output."""
    import signal
    import time

    cmd = re.sub(r"--port \S+", "", cmd) + " --port 0"
    p = subprocess.Popen(["bash", "-c", f"exec {cmd}"], cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    lines = []
    t0 = time.time()
    while time.time() - t0 < 120:
        ln = p.stdout.readline()
        if not ln:
            break
        lines.append(ln.rstrip())
        if ln.startswith("serving"):
            p.send_signal(signal.SIGTERM)
    rest, _ = p.communicate(timeout=60)
    return "\n".join(lines + rest.splitlines())
