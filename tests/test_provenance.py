"""What a run records about its inputs and its machine, so a retrained run can be checked against it."""

import shutil

import numpy as np

from mov3d.demos.format import Episode, Frame, demos_fingerprint, write_episode
from mov3d.train.provenance import machine


def _demos(root, tasks=("a", "b")):
    cam = {"c": {"rgb": np.full((4, 4, 3), 7, np.uint8), "depth": np.ones((4, 4), np.float32),
                 "intrinsics": np.eye(3), "extrinsics": np.eye(4), "near": 0.0, "far": 2.0}}
    for t in tasks:
        frames = [Frame(cam, np.r_[0.0, 0, 0, 0, 0, 0, 1], 1.0), Frame(cam, np.r_[0.1, 0, 0, 0, 0, 0, 1], 0.0, 3)]
        write_episode(root / t / "all_variations" / "episodes" / "episode0", Episode(t, frames, [1], t))


def test_the_demonstrations_fingerprint_follows_their_bytes_not_their_place(tmp_path):
    _demos(tmp_path / "x")
    shutil.copytree(tmp_path / "x", tmp_path / "y")
    fx = demos_fingerprint(tmp_path / "x")
    assert fx == demos_fingerprint(tmp_path / "y") and len(fx) == 64
    assert demos_fingerprint(tmp_path / "x", ["a"]) != fx  # the tasks trained on only
    png = tmp_path / "y" / "b" / "all_variations" / "episodes" / "episode0" / "c_rgb" / "1.png"
    png.write_bytes(png.read_bytes()[:-1] + b"\x00")  # one byte of one image
    assert demos_fingerprint(tmp_path / "y") != fx
    assert demos_fingerprint(tmp_path / "y", ["a"]) == demos_fingerprint(tmp_path / "x", ["a"])


def test_the_machine_record_names_the_cpu_and_the_kernels_instruction_set():
    import torch

    m = machine()
    assert m["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and m["cpu_capability"]
    assert m["cpu"] and m["torch_threads"] == torch.get_num_threads()


def test_an_evaluation_records_the_commit_it_started_on(tmp_path, monkeypatch):
    """results.json's ``git_commit`` is the code the evaluation ran: read when it starts, not when it writes (a
    commit landing while a long evaluation runs does not relabel it)."""
    import json

    import mov3d.analysis.evaluation as ev
    import mov3d.train.provenance as prov

    head = {"now": "a" * 40}
    monkeypatch.setattr(prov, "git_commit", lambda: head["now"])

    def evaluate_then_commit(*a, **k):  # a commit lands while the episodes run
        out = evaluate(*a, **k)
        head["now"] = "b" * 40
        return out

    evaluate = ev.evaluate
    monkeypatch.setattr(ev, "evaluate", evaluate_then_commit)
    run_evaluation = ev.run_evaluation
    run_evaluation(["noop"], tmp_path / "eval", tasks=["reach-v3"], episodes=1, seed=0, baselines=False)
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["provenance"]["git_commit"] == "a" * 40
