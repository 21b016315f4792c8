"""A new user's first hour (issue 13): the design-card commands as typed in a demo work dir, progress off a
terminal, warnings once, per-episode failure rows, counts from verify, figures that show every source, help
texts as written, and the system-package script."""

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mov3d.cli import cli

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _mov3d(cwd, *args, env=None):
    e = {**os.environ, **(env or {})}
    e.pop("MOV3D_WORK", None)
    for k in ("MOV3D_SCANNET_ROOT", "MOV3D_TOSCENE_ROOT", "MOV3D_OBJAVERSE_ROOT"):
        e.pop(k, None)
    return subprocess.run([sys.executable, "-m", "mov3d", *args], cwd=cwd, capture_output=True, text=True, env=e,
                          timeout=600)


@pytest.fixture(scope="module")
def demo_build(tmp_path_factory):
    """A folder holding ./mov3d-work made by `mov3d build demo` (the default n: 29 train clouds)."""
    cwd = tmp_path_factory.mktemp("first-hour")
    r = _mov3d(cwd, "build", "demo")
    assert r.returncode == 0, r.stderr
    return cwd


@pytest.mark.slow
def test_design_card_commands_as_typed_in_a_demo_work_dir(demo_build):
    cwd, work = demo_build, demo_build / "mov3d-work"
    assert json.loads((work / "build.json").read_text())["recipe"] == "demo"
    shards_before = (work / "manifests" / "shards.parquet").read_bytes()

    r = _mov3d(cwd, "ingest", "scannet")  # the demo has no ScanNet root: one line naming what to pass
    assert r.returncode == 2 and "--root" in r.stderr and "MOV3D_SCANNET_ROOT" in r.stderr, r.stderr

    r = _mov3d(cwd, "render", "--views", "5")  # the finished build: a no-op, not a re-shard
    assert r.returncode == 0, r.stderr
    assert "0 clouds rendered into 0 shards (3 shards already done)" in r.stdout, r.stdout
    assert (work / "manifests" / "shards.parquet").read_bytes() == shards_before
    r = _mov3d(cwd, "render", "--shard-size", "1000")  # other parameters: refused, naming the flag
    assert r.returncode == 2 and "render.shard_size: 16 -> 1000" in r.stderr and "--rebuild" in r.stderr, r.stderr
    assert (work / "manifests" / "shards.parquet").read_bytes() == shards_before

    # the demo's pretraining recipe (pretrain_tiny), 4 epochs (12 steps, a few seconds: long enough for progress
    # lines, which come off a terminal without -v)
    r = _mov3d(cwd, "train", "pretrain", "--set", "pretrain.epochs=4")
    assert r.returncode == 0, r.stderr
    assert (work / "runs" / "pretrain-tiny" / "encoder.safetensors").exists()
    assert re.search(r"pretrain: step 12/12 \(100%\) loss=\d+\.\d+ \| [\d.]+ samples/s", r.stderr), r.stderr
    r = _mov3d(cwd, "train", "pretrain", "--set", "pretrain.epochs=4")  # rerun: nothing to do
    assert r.returncode == 0 and "the run is complete (12 steps); nothing to do" in r.stdout, r.stdout + r.stderr
    r = _mov3d(cwd, "train", "pretrain")  # as typed: the recorded run differs (20 epochs), refused
    assert r.returncode == 2 and "pretrain.epochs: 4 -> 20" in r.stderr and "--rebuild" in r.stderr, r.stderr

    r = _mov3d(cwd, "train", "finetune")  # no demos yet: names the command that makes them and --demos
    assert r.returncode == 2 and "mov3d demos generate" in r.stderr and "--demos" in r.stderr, r.stderr
    r = _mov3d(cwd, "eval")
    assert r.returncode == 2 and "--policy" in r.stderr, r.stderr

    r = _mov3d(cwd, "stats")  # piped: the table is not cut to 80 columns
    assert r.returncode == 0, r.stderr
    assert f"clouds in {work.resolve()}" in r.stdout and "…" not in r.stdout
    assert "180000" not in r.stdout  # compared with the demo recipe's (empty) targets, not 3D-MOV's
    assert re.search(r"scannet\s.*\s16\s", r.stdout), r.stdout


def test_finetune_defaults_to_the_work_dirs_demos_and_recipe(demo_build, monkeypatch):
    """In a demo work dir `train finetune` uses WORK/demos and finetune_tiny (not the GPU recipe)."""
    import mov3d.train.finetune as ft

    seen = {}

    def fake(demos, out, recipe, encoder, **kw):
        seen.update(demos=demos, recipe=recipe["recipe"]["name"])
        raise SystemExit(0)

    monkeypatch.setattr(ft, "run_finetune", fake)
    work = demo_build / "mov3d-work"
    (work / "demos").mkdir(exist_ok=True)
    runner.invoke(cli, ["train", "finetune", "--work", str(work), "--out", str(work / "runs" / "ft-probe")])
    assert seen == {"demos": work / "demos", "recipe": "finetune_tiny"}


def test_pretrain_shard_count_error_names_the_cpu_recipe(demo_build):
    r = _mov3d(demo_build, "train", "pretrain", "--config", "pretrain_geolink", "--out", "runs-x",
               env={"CUDA_VISIBLE_DEVICES": ""})  # as on a machine without CUDA
    assert r.returncode == 2, r.stderr
    assert "too few" in r.stderr and "--config pretrain_tiny" in r.stderr, r.stderr


# ------------------------------------------------------------------------------------------ progress


def test_step_progress_logs_every_n_steps_with_loss_rate_and_eta(caplog):
    from mov3d.progress import StepProgress

    t = [0.0]
    p = StepProgress("pretrain", "step", batch=8, every=2, tty=False, clock=lambda: t[0])
    with caplog.at_level(logging.INFO, logger="mov3d.progress"):
        p.set_total(6)
        for step in range(1, 7):
            t[0] += 0.5  # 2 steps/s = 16 samples/s
            p.update(1)
            p.set_postfix_str(f"loss={10 - step:.1f}")
        p.close()
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["pretrain: step 2/6 (33%) loss=8.0 | 16.0 samples/s | ETA 2s",
                     "pretrain: step 4/6 (67%) loss=6.0 | 16.0 samples/s | ETA 1s",
                     "pretrain: step 6/6 (100%) loss=4.0 | 16.0 samples/s"]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="mov3d.progress"):
        quick = StepProgress("verify", "shard", tty=False, clock=lambda: t[0], total=3)
        for _ in range(3):
            t[0] += 0.1  # done within a second: no lines at all
            quick.update(1)
        quick.close()
    assert caplog.records == []


def test_step_progress_resume_offset_is_not_in_the_rate_and_episodes_log_without_postfix(caplog):
    from mov3d.progress import StepProgress

    t = [0.0]
    p = StepProgress("finetune", "step", batch=4, every=5, tty=False, clock=lambda: t[0])
    e = StepProgress("eval", "episode", tty=False, clock=lambda: t[0])  # every = total / 10 -> 1
    with caplog.at_level(logging.INFO, logger="mov3d.progress"):
        p.set_total(20)
        p.update(10)  # a resumed run reports the steps already done
        for _ in range(5):
            t[0] += 1.0
            p.update(1)
        p.close()
        e.set_total(2)
        for _ in range(2):
            t[0] += 4.0
            e.update(1)
        e.close()
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["finetune: step 15/20 (75%) | 4.0 samples/s | ETA 5s",
                     "eval: episode 1/2 (50%) | 0.25 episodes/s | ETA 4s",
                     "eval: episode 2/2 (100%) | 0.25 episodes/s"]


def test_a_repeating_third_party_warning_shows_once():
    code = ("import warnings\nfrom mov3d.progress import show_warnings_once\nshow_warnings_once()\n"
            "for i in range(3):\n"
            "    warnings.warn('Constant(s) may be too high', UserWarning)\n"
            "    with warnings.catch_warnings():\n"  # what torch / the simulators do between two warnings
            "        warnings.simplefilter('ignore', DeprecationWarning)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("Constant(s) may be too high") == 1, r.stderr


# ------------------------------------------------------------------------------------------ per-item rows


def _episode(task: str, frames: int = 3):
    from mov3d.demos.format import Episode, Frame

    cam = {"rgb": np.zeros((8, 8, 3), np.uint8), "depth": np.ones((8, 8), np.float32), "intrinsics": np.eye(3),
           "extrinsics": np.eye(4), "near": 0.1, "far": 2.0}
    fr = [Frame({"front": cam}, np.array([0, 0, 0.1 * i, 0, 0, 0, 1.0]), 1.0, i) for i in range(frames)]
    return Episode(task, fr, list(range(1, frames)))


def test_demos_info_rows_for_bad_episodes_and_task_or_episode_folders(tmp_path):
    from mov3d.demos.format import write_episode

    demos = tmp_path / "demos"
    for task, n in (("reach-v3", 2), ("button-press-v3", 1)):
        for i in range(n):
            write_episode(demos / task / "all_variations" / "episodes" / f"episode{i}", _episode(task))
    bad = demos / "reach-v3" / "all_variations" / "episodes" / "episode1"
    (bad / "low_dim_obs.pkl").write_bytes((bad / "low_dim_obs.pkl").read_bytes()[:40])  # truncated pickle

    r = runner.invoke(cli, ["demos", "info", str(demos)])
    assert r.exit_code == 1, r.output
    assert "button-press-v3: 1 episodes, 2.0 keyframes each" in r.output and "reach-v3: 1 episodes" in r.output
    assert str(bad) in r.output and "UnpicklingError" in r.output and "truncated" in r.output, r.output

    r = runner.invoke(cli, ["demos", "info", str(demos / "button-press-v3")])  # one task's folder
    assert r.exit_code == 0 and "button-press-v3: 1 episodes" in r.output, r.output
    ep = demos / "button-press-v3" / "all_variations" / "episodes" / "episode0"
    r = runner.invoke(cli, ["demos", "info", str(ep)])  # one episode folder
    assert r.exit_code == 0 and "button-press-v3: 1 episodes, 2.0 keyframes each" in r.output, r.output
    (tmp_path / "nothing").mkdir()
    r = runner.invoke(cli, ["demos", "info", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "all_variations/episodes/episodeN" in r.output and "one episode folder" in r.output


def test_iter_episodes_skips_a_bad_episode_with_a_row(tmp_path):
    from mov3d.demos.format import iter_episodes, write_episode

    for i in range(3):
        write_episode(tmp_path / "t" / "all_variations" / "episodes" / f"episode{i}", _episode("t"))
    (tmp_path / "t" / "all_variations" / "episodes" / "episode0" / "front_rgb" / "1.png").write_bytes(b"not a png")
    failures = []
    eps = list(iter_episodes(tmp_path, failures=failures))
    assert len(eps) == 2 and len(failures) == 1
    assert failures[0]["path"].endswith("episode0") and failures[0]["stage"] == "demos"


def test_verify_prints_counts(demo_shards):
    import pyarrow.parquet as pq

    r = runner.invoke(cli, ["verify", "--work", str(demo_shards.root)])
    assert r.exit_code == 0, r.output
    rows = pq.read_table(demo_shards.manifests / "shards.parquet").to_pylist()
    n, samples, size = len(rows), sum(x["samples"] for x in rows), sum(x["bytes"] for x in rows)
    assert f"every shard verified: {n} shards, {samples} samples, {size:,} bytes" in r.output, r.output


# ------------------------------------------------------------------------------------------ figures, help


def test_histograms_give_a_single_valued_source_a_bar(tmp_path):
    from mov3d.stats.report import _histogram, histogram_bins

    rng = np.random.default_rng(0)
    values = {"objaverse": list(rng.integers(1000, 200000, 300)), "scannet": [100000] * 16}
    bins = histogram_bins(values, log=True)
    counts, _ = np.histogram(values["scannet"], bins)
    assert counts.sum() == 16 and counts.max() == 16  # one bin, of the shared width, holds the source
    k = int(np.argmax(counts))
    assert bins[k + 1] / bins[k] > 1.1
    assert np.ptp(histogram_bins({"a": [5.0] * 3}, log=False)) > 0  # every value the same: still a range
    import matplotlib.image

    img = matplotlib.image.imread(_histogram(values, "points", tmp_path / "h.png", log=True))
    assert img.shape[0] > 200  # one panel per source


def _help(path):
    r = runner.invoke(cli, [*path, "--help"], terminal_width=100)
    assert r.exit_code == 0, r.output
    return r.output


def test_help_texts_keep_brackets_and_have_no_stray_full_stops():
    from test_cli import _commands

    for path in _commands(cli):
        text = _help(path)
        assert not re.search(r"\s\.(\s|$)", text), (path, text)
    assert "[build] table" in _help(("build",))
    assert "[default: $MOV3D_WORK, else" in _help(("stats",))


# ------------------------------------------------------------------------------------------ system packages


def _stub(bin_dir: Path, name: str, script: str) -> None:
    p = bin_dir / name
    p.write_text("#!/bin/sh\n" + script + "\n")
    p.chmod(0o755)


@pytest.mark.parametrize("uid", ["0", "1000"])
def test_system_package_script_installs_as_root_else_prints_the_command(tmp_path, uid):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "apt.log"
    _stub(bin_dir, "ldconfig", "echo 'libc.so.6 (libc6,x86-64) => /lib/libc.so.6'")  # no libEGL_mesa
    _stub(bin_dir, "id", f"echo {uid}")
    _stub(bin_dir, "apt-get", f'echo "apt-get $*" >> {log}')
    _stub(bin_dir, "python3", "exit 0")  # ensurepip is there
    for tool in ("grep", "sh"):  # what the script itself runs
        os.symlink(subprocess.check_output(["bash", "-c", f"command -v {tool}"], text=True).strip(), bin_dir / tool)
    bash = subprocess.check_output(["bash", "-c", "command -v bash"], text=True).strip()
    r = subprocess.run([bash, str(ROOT / ".ci" / "system-packages")], capture_output=True, text=True,
                       env={"PATH": str(bin_dir)})
    want = "libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 chromium git git-lfs"
    if uid == "0":
        assert r.returncode == 0, r.stderr
        assert f"install -y -qq --no-install-recommends {want}" in log.read_text()
    else:  # no root, no sudo: stop first, with the exact command
        assert r.returncode == 1 and not log.exists()
        assert f"sudo apt-get update && sudo apt-get install -y --no-install-recommends {want}" in r.stderr, r.stderr
