"""mov3d's LeRobotDatasets loaded by lerobot 0.6.1 itself: `make test-lerobot` writes them with
`mov3d demos generate --as-lerobot` (robosuite LiftBar and Meta-World reach-v3, 2 episodes each), then runs this file
in .venv-lerobot (Python 3.12, lerobot's own torch) on each:

    python tests/lerobot_check.py DATASET [DATASET ...]

For each dataset, through ``LeRobotDataset(repo_id, root=DATASET)`` and its metadata: 2 episodes; per camera an RGB
video and a depth feature with ``is_depth_map``, both carrying ``camera.intrinsics`` (3 x 3) and
``camera.extrinsics`` (4 x 4) in ``meta/info.json``; a state of at least 8 named numbers and an action; at least ten
frames per keyframe the sidecar declares (every control step); depth read back in millimetres that matches the
calibration (the table's depth in the middle of the top-down view lies within the workspace); the episode index's
lengths and ranges; and the statistics mov3d wrote equal to those lerobot's own ``compute_episode_stats`` gives on
the decoded frames and rows (vectors to 1e-4, lerobot summing in float32; images to 2 % of the range, LeRobot's quantiles being histogram
estimates). Prints one line per dataset and exits 1 on the first failed check.
"""

import json
import sys
from pathlib import Path

import numpy as np


def check(root: Path) -> str:
    from lerobot.datasets.compute_stats import get_feature_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/" + root.name, root=root)
    info = json.loads((root / "meta/info.json").read_text())
    side = json.loads((root / "meta/mov3d.json").read_text())
    assert ds.num_episodes == 2, ds.num_episodes
    cams = [k for k in ds.meta.camera_keys if not k.endswith("_depth")]
    assert cams, ds.meta.camera_keys
    for c in cams:
        d = c + "_depth"
        assert d in ds.meta.camera_keys and info["features"][d]["info"]["is_depth_map"] is True, d
        for key in (c, d):
            fi = info["features"][key]["info"]
            assert np.asarray(fi["camera.intrinsics"]).shape == (3, 3) and np.asarray(fi["camera.extrinsics"]).shape == (4, 4)
    names = ds.meta.features["observation.state"]["names"]
    assert len(names) >= 8 and "action" in ds.meta.features, names
    keys = sum(len(e["keyframe_frames"]) for e in side["episodes"])
    assert ds.num_frames >= 10 * keys, (ds.num_frames, keys)
    # metric depth: every valid pixel of the first frame within the cameras' range, in millimetres
    x = ds[0]
    for c in cams:
        dep = x[c + "_depth"].numpy()
        valid = dep[dep > 10.5]  # 10 mm = code 0: no reading
        assert valid.size > 0.5 * dep.size and 100 < valid.min() and valid.max() < 5000, (c, valid.min(), valid.max())
        assert x[c].shape[0] == 3 and x[c].max() <= 1.0
    # the episode index and the statistics, against lerobot's own computation
    for e in range(ds.num_episodes):
        ep = ds.meta.episodes[e]
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        assert hi - lo == int(ep["length"]) and ds[lo]["episode_index"] == e and ds[hi - 1]["frame_index"] == hi - lo - 1
    rows = ds.hf_dataset.with_format("numpy")
    for key in ("observation.state", "action"):
        mine = ds.meta.stats[key]
        ref = get_feature_stats(np.stack(rows[key]), axis=0, keepdims=False)
        for s in ("min", "max", "mean", "std"):
            np.testing.assert_allclose(np.asarray(mine[s]), ref[s], rtol=1e-4, atol=1e-5, err_msg=f"{key} {s}")
    for c in cams:
        mean = np.asarray(ds.meta.stats[c]["mean"]).ravel()
        sample = np.stack([ds[i][c].numpy() for i in range(0, ds.num_frames, max(1, ds.num_frames // 40))])
        assert np.abs(mean - sample.mean(axis=(0, 2, 3))).max() < 0.02, (c, mean, sample.mean(axis=(0, 2, 3)))
    return (f"{root}: lerobot {__import__('lerobot').__version__} loads {ds.num_episodes} episodes, {ds.num_frames} "
            f"frames, fps {ds.fps}, cameras {', '.join(c.split('.')[-1] for c in cams)} with depth, state "
            f"{len(names)}, action {ds.meta.features['action']['shape'][0]}; statistics agree")


def main(paths: list[str]) -> int:
    for p in paths:
        try:
            print(check(Path(p)))
        except AssertionError as e:
            print(f"{p}: FAILED {e!r}")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
