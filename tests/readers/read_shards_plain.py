"""Read mov3d shards with webdataset, numpy and PIL only (run as a script; must not import mov3d).

Usage: python read_shards_plain.py SHARD_GLOB CLOUDS_DIR OUT.npz
Writes every sample's depth maps (for a bit-exact comparison) and checks, from the JSON alone, that
unprojected depth pixels lie near the source cloud.
"""

import glob
import io
import json
import sys

import numpy as np
import webdataset as wds
from PIL import Image


def decode_depth(data):
    return np.asarray(Image.open(io.BytesIO(data)))


def unproject(depth, cam):
    S = cam["size"]
    w2v = np.asarray(cam["world_to_view"])
    R, c, h = w2v[:3, :3], np.asarray(cam["cube_center"]), cam["cube_half_extent"]
    rows, cols = np.nonzero(depth)
    d = (depth[rows, cols].astype(np.float64) - 1) / 65534
    q = np.stack([(cols + 0.5) / S * 2 - 1, 1 - (rows + 0.5) / S * 2, 1 - 2 * d], 1)
    return c + h * q @ R


def main():
    pattern, clouds_dir, out = sys.argv[1:4]
    urls = sorted(glob.glob(pattern))
    ds = wds.WebDataset(urls, shardshuffle=False).decode(wds.handle_extension("depth.png", decode_depth), "rgb8")
    saved, worst, worst_bound, n = {}, 0.0, 0.0, 0
    for s in ds:
        meta = s["json"]
        for cam in meta["views"]:
            v = cam["name"]
            rgb = s[f"{v}.png"]
            assert rgb.shape == (224, 224, 3) and rgb.dtype == np.uint8, rgb.shape
            dep = s[f"{v}.depth.png"]
            assert dep.shape == (224, 224) and dep.dtype == np.uint16
            saved[f"{s['__key__']}.{v}"] = dep
        cloud = np.load(f"{clouds_dir}/{meta['manifest']['cloud_path']}")["xyz"].astype(np.float64)
        for cam in meta["views"]:
            pts = unproject(saved[f"{s['__key__']}.{cam['name']}"], cam)
            pixel = 2 * cam["cube_half_extent"] / cam["size"]
            sub = pts[:: max(1, len(pts) // 40)]  # 40 pixels per view keeps the brute-force search quick
            for k in range(0, len(sub), 32):  # nearest source point, in chunks to bound memory
                d = np.sqrt(((sub[k:k + 32, None, :] - cloud[None, :, :]) ** 2).sum(-1)).min(1)
                worst = max(worst, float(d.max() / pixel))
                # a flat splat of radius r: within (r + 1/2) * sqrt(2) pixels of a real point (r per view)
                worst_bound = max(worst_bound, float(d.max() / (pixel * (cam["radius"] + 0.5) * np.sqrt(2))))
        n += 1
    assert "mov3d" not in sys.modules
    np.savez(out, **saved)
    print(json.dumps({"samples": n, "worst_pixels": worst, "worst_of_bound": worst_bound}))


if __name__ == "__main__":
    main()
