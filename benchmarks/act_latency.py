"""Deployment latency: ``Policy.act`` (mov3d.policy.deploy) in ms per call on one synthetic 640 x 480 RGB-D frame,
with one thread and with every core, against the training step of the same policy measured in the same run.

1. ``act``: the whole call (camera conversion, back-projection and crop, rendering the five policy views, the
   network, the 3D point search, the rotation classes), median over ``--iters`` calls after one warm-up, and its
   parts timed alone: ``cloud`` (Policy.cloud), ``render`` (render_policy_views), ``network`` (forward under
   no_grad + predict_point).
2. Training: forward + backward (heatmap + gripper + rotation cross-entropy, no optimiser step) of one batch of
   ``finetune.batch_size`` rendered samples of the same policy, median over ``--iters``; reported per sample.
3. The ratio act / training-per-sample at each thread count (the baseline measured here, in this process).

Policy: ``finetune_metaworld_cpu``'s size (5 views at 224 px, width 128, 1 + 2 blocks, 56 px heatmaps, batch 8)
with ``rot_bins = 72`` (finetune_real's) and, with ``--encoder tiny`` (default), the experiment's GeoLink
branch (pretrain_tiny's width at 224 px, finetuned jointly: as benchmarks/finetune_budget.py); ``--encoder
none``: RVT alone. Random weights: the cost does not depend on them. Frame: a D435-like colour camera
(fx = fy = 615 px, 640 x 480) 0.7 m above Meta-World's table top, looking across the workspace: a ray-cast
checkered table and a box, depth in metres (a tenth of the pixels without a reading).

Usage: OMP_NUM_THREADS=1 python benchmarks/act_latency.py [--quick] [--iters 10] [--encoder tiny|none]
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch
import torch.nn.functional as F

from mov3d.config import load_recipe
from mov3d.geometry import look_at
from mov3d.policy.deploy import Policy
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig, heatmap_loss, heatmap_targets
from mov3d.policy.views import render_policy_views
from timing import median_ms  # benchmarks/timing.py (a script's folder is on sys.path)


def synthetic_frame(K, T, w=640, h=480, seed=0):
    """(rgb (h, w, 3) uint8, depth (h, w) float32 m): a checkered table top at z = 0.1 m and a 16 cm box."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ T[:3, :3].T
    eye = T[:3, 3]
    depth = np.full((h, w), np.nan)
    for z, box in ((0.1, False), (0.25, True)):
        t = (z - eye[2]) / ray[..., 2]
        p = eye + t[..., None] * ray
        hit = t > 0
        if box:
            hit &= (np.abs(p[..., 0] - 0.05) < 0.08) & (np.abs(p[..., 1] - 0.7) < 0.08)
        depth = np.where(hit & ~(depth < t), t, depth)
    p = eye + np.nan_to_num(depth)[..., None] * ray
    checker = ((np.floor(p[..., 0] / 0.05) + np.floor(p[..., 1] / 0.05)) % 2).astype(np.uint8)
    rgb = np.stack([60 + 120 * checker, np.full_like(checker, 90), 200 - 100 * checker], -1).astype(np.uint8)
    depth[np.random.default_rng(seed).random((h, w)) < 0.1] = 0.0  # no reading
    return rgb, depth.astype(np.float32)


def build_policy(encoder: str) -> tuple[MultiviewPolicy, int]:
    rec = load_recipe("finetune_metaworld_cpu", ["policy.rot_bins=72"])
    cfg = PolicyConfig.from_recipe(rec, ("task",))
    enc = None
    if encoder == "tiny":
        from mov3d.models.geolink import GeoLinkConfig
        from mov3d.models.io import Encoder

        enc = Encoder(GeoLinkConfig.from_recipe(load_recipe("pretrain_tiny", ["model.img_size=224", "model.topk=8"])))
    torch.manual_seed(0)
    return MultiviewPolicy(cfg, enc), int(rec["finetune"]["batch_size"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="2 iterations (under a minute on 2 CPU cores)")
    ap.add_argument("--encoder", choices=("tiny", "none"), default="tiny")
    a = ap.parse_args()
    iters = 2 if a.quick else a.iters
    model, batch = build_policy(a.encoder)
    pol = Policy(model)
    cfg = pol.cfg
    K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
    T = look_at([0.0, 0.2, 0.8], [0.0, 0.7, 0.1])
    rgb, depth = synthetic_frame(K, T)
    xyz, col = pol.cloud(rgb, depth, K, T)
    views_rgb, views_depth, cams = render_policy_views(xyz, col, pol.bounds, pol.views, cfg.img_size)
    x_rgb = torch.from_numpy(views_rgb.transpose(0, 3, 1, 2)[None])
    x_dep = torch.from_numpy(views_depth.astype(np.int32)[None])
    b_rgb, b_dep = x_rgb.repeat(batch, 1, 1, 1, 1), x_dep.repeat(batch, 1, 1, 1)
    task = torch.zeros(batch, dtype=torch.long)
    target = torch.tensor(np.asarray(pol.bounds).reshape(2, 3).mean(0), dtype=torch.float32).repeat(batch, 1)
    hm_target = heatmap_targets(target, cams, cfg.heatmap_size)
    grip, rot = torch.ones(batch, dtype=torch.long), torch.full((batch, 3), 36, dtype=torch.long)

    def network():
        from mov3d.policy.rvt import predict_point

        with torch.no_grad():
            o = model.predict(x_rgb, x_dep, task[:1], pol.views)
            predict_point(o["heatmap"][0], cams, pol.bounds)

    def train_step():
        model.train()
        o = model.predict(b_rgb, b_dep, task, pol.views)
        loss = (heatmap_loss(o["heatmap"], hm_target) + F.cross_entropy(o["gripper"], grip)
                + F.cross_entropy(o["rotation"].flatten(0, 1), rot.flatten()))
        model.zero_grad(set_to_none=True)
        loss.backward()
        model.eval()

    cores = len(os.sched_getaffinity(0))
    print(f"policy: finetune_metaworld_cpu size, {len(pol.views)} views at {cfg.img_size} px, rot_bins {cfg.rot_bins}, "
          f"encoder {a.encoder}; frame 640x480 ({len(xyz):,} points in bounds); {iters} iterations; "
          f"torch {torch.__version__}", flush=True)
    rows = []
    for threads in sorted({1, cores}):
        torch.set_num_threads(threads)
        act = median_ms(lambda: pol.act(rgb, depth, K, T), iters)
        cloud = median_ms(lambda: pol.cloud(rgb, depth, K, T), iters)
        render = median_ms(lambda: render_policy_views(xyz, col, pol.bounds, pol.views, cfg.img_size), iters)
        net = median_ms(network, iters)
        train = median_ms(train_step, iters) / batch
        rows.append((threads, act, cloud, render, net, train))
    print(f"| threads | act ms | cloud | render | network | train fwd+bwd ms / sample (batch {batch}) "
          "| act / train |")
    print("|---|---|---|---|---|---|---|")
    for threads, act, cloud, render, net, train in rows:
        print(f"| {threads} | {act:.0f} | {cloud:.0f} | {render:.0f} | {net:.0f} | {train:.0f} | {act / train:.2f} |")
    if len(rows) > 1:
        print(f"act, {rows[-1][0]} threads vs 1: speed-up x{rows[0][1] / rows[-1][1]:.2f} "
              f"({1000 / rows[-1][1]:.1f} Hz vs {1000 / rows[0][1]:.1f} Hz)")
    print(f"load average {os.getloadavg()[0]:.1f} on {cores} cores (threads beyond the idle cores slow every step)")


if __name__ == "__main__":
    main()
