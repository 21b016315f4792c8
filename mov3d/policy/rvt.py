"""An RVT-style multiview manipulation policy with GeoLink features fused in.

Per view (any number of views, named as in docs/cameras.md):

1. ``stem``: RGB (normalised) + depth (v / 65535, 0 = empty) -> 16x16 patches -> tokens on a 14x14 grid at
   224 px, + sin-cos positions + a learned embedding per view name;                        [B, V, 196, D]
2. ``fuse``: GeoLink patch features of the same view (``encoder.encode``; finetuned jointly with the policy
   as the paper does, or frozen; pretrained or random; or no encoder at all: RVT alone) projected to D and added. GeoLink is 14x14 at 224 px, the same raster; an encoder at
   another resolution is resized bilinearly onto it;
3. ``per-view blocks`` (self-attention within a view), then ``joint blocks`` over all views' tokens plus a
   task token (a learned table: the task id is the policy's only non-image input);
4. heads: a translation heatmap per view (each token predicts a (r x r) patch of a (14 r)^2 heatmap,
   pixel-shuffle), gripper open/close from pooled tokens (the task token and the mean of every token), and when
   ``rot_bins`` > 0 the orientation as ``rot_bins`` classes per xyz Euler axis (RVT: 72, 5 degrees;
   ``mov3d.policy.rotation``; Meta-World's Sawyer keeps its orientation: 0, no head) from RVT's features
   (``rot_features = "rvt"``): per view, the max over its tokens and the sum of its tokens weighted by that
   view's heatmap (softmax, detached: the rotation loss does not move the translation heatmap), with the task
   token — what the scene looks like *where the gripper goes*, which a mean over every token washes out.
   ``rot_features = "pooled"``: the gripper's pooled tokens, as policies trained before this head existed
   (their policy.json records no ``rot_features``; the robot protocol's runs) load and act.

Translation in 3D (RVT): the workspace point whose projections score highest summed over views —
``predict_point`` searches a coarse grid, then a finer grid around the best cell, scoring each candidate by
its bilinearly interpolated log-probability in every view.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mov3d_client.action import Action
from mov3d.config import DictConfig, recipe_field
from mov3d.models.layers import Block, init_weights, sincos_pos_embed_2d
from mov3d.models.preprocess import normalise
from mov3d.policy.inputs import Sample, ViewSettings, cloud_views
from mov3d.render.cameras import VIEW_ROTATIONS

KIND = "rvt"  # this policy kind's name (mov3d.policy.kinds; policy.json's policy_kind)
IDENTITY = (0.0, 0.0, 0.0, 1.0)  # x y z w: the orientation a policy without a rotation head returns


@dataclass
class PolicyConfig(DictConfig):
    """The policy's settings. The fields declared with ``recipe_field`` are exactly the recipe's ``[policy]``
    keys, their defaults base.toml's (read when a config is made, never at import time); ``patch_size``,
    ``tasks`` and ``extra`` are not recipe keys. ``from_recipe`` builds the config of a checked recipe from the
    same fields."""

    views: tuple = recipe_field("policy.views", tuple)
    img_size: int = recipe_field("policy.img_size")
    patch_size: int = 16
    dim: int = recipe_field("policy.dim")
    heads: int = recipe_field("policy.heads")
    per_view_depth: int = recipe_field("policy.per_view_depth")
    joint_depth: int = recipe_field("policy.joint_depth")
    heatmap_size: int = recipe_field("policy.heatmap_size")  # per view; multiple of the token grid
    tasks: tuple = ()
    rot_bins: int = recipe_field("policy.rot_bins")  # classes per Euler axis (policy.rotation); 0: no rotation head
    rot_features: str = recipe_field("policy.rot_features")  # rvt: max- and heatmap-pooled per view | pooled (legacy)
    use_depth: bool = recipe_field("policy.use_depth")
    encoder_mode: str = recipe_field("policy.encoder_mode")  # finetune (jointly with the policy, the paper) | frozen
    bounds: tuple = recipe_field("policy.bounds", tuple)  # (x0, y0, z0, x1, y1, z1) m
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        """A policy.json's config; one written before ``rot_bins`` was saved has no rotation head (0), and one
        written before ``rot_features`` its rotation head on the pooled tokens, whatever base.toml says; loading it
        reads no recipe file."""
        return super().from_dict({"rot_bins": 0, "rot_features": "pooled", **d})

    @classmethod
    def from_recipe(cls, recipe: dict, tasks=()) -> "PolicyConfig":
        """The config of a resolved recipe's ``[policy]`` table, for the task names ``tasks`` (the task-id table)."""
        return cls(**cls.recipe_values(recipe), tasks=tuple(tasks))

    @property
    def predicts_rotation(self) -> bool:
        """The policy has a rotation head: its training samples carry each target's orientation."""
        return self.rot_bins > 0


@dataclass
class Batch:
    """A rendered training batch (``MultiviewPolicy.make_batch``)."""

    rgb: torch.Tensor  # [B, V, 3, S, S] uint8
    depth: torch.Tensor  # [B, V, S, S] int32 (uint16 values)
    task: torch.Tensor  # [B] long
    target: torch.Tensor  # [B, 3] float32 m
    gripper_open: torch.Tensor  # [B] bool
    cameras: list  # the views' camera dicts (the same for every sample: fixed workspace bounds)
    quaternion: np.ndarray | None = None  # [B, 4] float64 x y z w (augmented), when the samples carry one
    rotation: torch.Tensor | None = None  # [B, 3] long: its classes, when cfg.rot_bins > 0


class MultiviewPolicy(nn.Module):
    """The ``rvt`` policy kind's model (module docstring). Its interface (``mov3d.policy.kinds``):
    ``forward(batch)`` -> its loss terms; ``make_batch`` the training input of samples; ``decide(batch)`` and
    ``act_on_cloud`` the next keyframe as an ``Action``; ``info()`` what a client is told of it. ``predict`` is the
    network itself."""

    kind = KIND

    def __init__(self, cfg: PolicyConfig, encoder: nn.Module | None = None):
        super().__init__()
        self.cfg = cfg
        D, p = cfg.dim, cfg.patch_size
        self.grid = cfg.img_size // p
        assert cfg.heatmap_size % self.grid == 0
        self.up = cfg.heatmap_size // self.grid
        self.stem = nn.Conv2d(3 + int(cfg.use_depth), D, kernel_size=p, stride=p)
        self.register_buffer("pos", torch.from_numpy(sincos_pos_embed_2d(D, self.grid))[None], persistent=False)
        self.view_names = sorted(VIEW_ROTATIONS)
        self.view_embed = nn.Embedding(len(self.view_names), D)
        self.task_embed = nn.Embedding(max(1, len(cfg.tasks)), D)
        if cfg.encoder_mode not in ("finetune", "frozen"):
            raise ValueError(f"policy.encoder_mode {cfg.encoder_mode!r}: finetune or frozen")
        self.per_view = nn.ModuleList([Block(D, cfg.heads) for _ in range(cfg.per_view_depth)])
        self.joint = nn.ModuleList([Block(D, cfg.heads) for _ in range(cfg.joint_depth)])
        self.norm = nn.LayerNorm(D)
        self.heat = nn.Linear(D, self.up * self.up)
        self.grip = nn.Sequential(nn.Linear(2 * D, D), nn.GELU(), nn.Linear(D, 2))
        if cfg.rot_features not in ("rvt", "pooled"):
            raise ValueError(f"policy.rot_features {cfg.rot_features!r}: rvt or pooled")
        rot_in = (1 + 2 * len(cfg.views)) * D if cfg.rot_features == "rvt" else 2 * D
        self.rot = nn.Linear(rot_in, 3 * cfg.rot_bins) if cfg.rot_bins else None
        init_weights(self.stem)
        for m in (self.per_view, self.joint, self.heat, self.grip):
            init_weights(m)
        if self.rot is not None:  # MAE's init like the other heads; rot_bins = 0 adds no draw
            init_weights(self.rot)
        # the GeoLink branch is built last, so that under one torch seed every shared part of the policy starts
        # from the same weights with or without it (paired training seeds across conditions)
        self.encoder = encoder
        if encoder is not None:
            self.fuse = nn.Linear(encoder.cfg.embed_dim, D)
            if cfg.encoder_mode == "frozen":
                for prm in encoder.parameters():
                    prm.requires_grad_(False)

    def view_index(self, views) -> Tensor:
        return torch.tensor([self.view_names.index(v) for v in views], device=self.view_embed.weight.device)

    def encoder_features(self, rgb_u8: Tensor, views) -> Tensor:
        """GeoLink patch features on the policy's token grid: [B, V, G*G, D_enc], from the views through the
        encoder's own preprocessing (``Encoder.encode_images``: its one resize, then its normalisation)."""
        enc = self.encoder
        b, v = rgb_u8.shape[:2]
        with torch.set_grad_enabled(self.cfg.encoder_mode == "finetune" and self.training):
            f = enc.encode_images(rgb_u8, views)["patches"]  # [B, V, g*g, De]
        g = enc.grid
        if g != self.grid:
            f = F.interpolate(f.reshape(b * v, g, g, -1).permute(0, 3, 1, 2), size=self.grid, mode="bilinear",
                              align_corners=False).permute(0, 2, 3, 1).reshape(b, v, self.grid**2, -1)
        return f

    def predict(self, rgb_u8: Tensor, depth_u16: Tensor, task: Tensor, views) -> dict[str, Tensor]:
        """The network: rgb [B, V, 3, S, S] uint8, depth [B, V, S, S] uint16, task [B] long ->
        heatmap logits [B, V, H, H], gripper logits [B, 2] (, rotation logits [B, 3, bins])."""
        b, v = rgb_u8.shape[:2]
        rgb = normalise(rgb_u8)
        x = rgb
        if self.cfg.use_depth:
            x = torch.cat([rgb, (depth_u16.float() / 65535.0).unsqueeze(2)], dim=2)
        t = self.stem(x.flatten(0, 1)).flatten(2).transpose(1, 2) + self.pos  # [B*V, G*G, D]
        t = t + self.view_embed(self.view_index(views)).repeat(b, 1).unsqueeze(1)
        if self.encoder is not None:
            t = t + self.fuse(self.encoder_features(rgb_u8, views).flatten(0, 1))
        for blk in self.per_view:
            t = blk(t)
        n = t.shape[1]
        t = t.reshape(b, v * n, -1)
        t = torch.cat([self.task_embed(task).unsqueeze(1), t], dim=1)  # joint attention with the task token
        for blk in self.joint:
            t = blk(t)
        t = self.norm(t)
        task_tok, tokens = t[:, 0], t[:, 1:].reshape(b, v, n, -1)
        h = self.heat(tokens)  # [B, V, G*G, up*up]
        h = h.reshape(b * v, self.grid, self.grid, self.up, self.up).permute(0, 1, 3, 2, 4)
        heat = h.reshape(b, v, self.cfg.heatmap_size, self.cfg.heatmap_size)
        pooled = torch.cat([task_tok, tokens.mean(dim=(1, 2))], dim=-1)
        out = {"heatmap": heat, "gripper": self.grip(pooled)}
        if self.rot is not None:
            feat = rot_features(task_tok, tokens, heat, self.up) if self.cfg.rot_features == "rvt" else pooled
            out["rotation"] = self.rot(feat).reshape(b, 3, self.cfg.rot_bins)
        return out

    # -- the policy-kind interface (mov3d.policy.kinds) ------------------------------------------------------------
    def forward(self, batch: Batch) -> dict[str, Tensor]:
        """A training batch -> the loss terms the trainer sums: ``translation`` (each view's heatmap against the
        Gaussian around the target's projection, cross-entropy), ``gripper`` (cross-entropy) and, with a rotation
        head, ``rotation`` (the mean cross-entropy over the three Euler axes' classes)."""
        cfg = self.cfg
        o = self.predict(batch.rgb, batch.depth, batch.task, cfg.views)
        terms = {"translation": heatmap_loss(o["heatmap"], heatmap_targets(batch.target, batch.cameras, cfg.heatmap_size)),
                 "gripper": F.cross_entropy(o["gripper"], batch.gripper_open.long())}
        if cfg.rot_bins:
            terms["rotation"] = rotation_loss(o["rotation"], batch.rotation)
        return terms

    def settings(self) -> ViewSettings:
        """The views this policy is given (its config, base.toml's [render]: what training renders)."""
        return ViewSettings.of_config(self.cfg)

    def make_batch(self, samples: list[Sample], idx, rng, aug: dict | None, blank: bool = False) -> Batch:
        """The samples ``idx``, augmented (``aug``: translate_frac, yaw_deg; None: as recorded) with draws from
        ``rng``, rendered into the policy's views (``inputs.cloud_views``)."""
        from mov3d.errors import Mov3dError
        from mov3d.policy.rotation import quat_to_bins
        from mov3d.policy.views import draw_augmentation

        cfg, views = self.cfg, self.settings()
        rgbs, deps, tgts, grips, tasks, quats = [], [], [], [], [], []
        cams = None
        for i in idx:
            s = samples[i]
            xyz, tgt, q = s.xyz, s.target, s.quaternion
            if aug:
                a = draw_augmentation(cfg.bounds, rng, aug["translate_frac"], aug["yaw_deg"])
                xyz, tgt = a.points(s.xyz).astype(np.float32), a.points(s.target)
                q = a.orientation(q) if q is not None else None
            rgb, dep, cams = cloud_views(xyz, s.rgb, views, blank=blank)
            rgbs.append(rgb.transpose(0, 3, 1, 2))
            deps.append(dep.astype(np.int32))
            tgts.append(tgt)
            grips.append(s.gripper_open)
            tasks.append(s.task)
            quats.append(q)
        quat = np.stack(quats) if all(q is not None for q in quats) else None
        if cfg.rot_bins and quat is None:
            raise Mov3dError("policy.rot_bins > 0 but the samples carry no orientation (load_samples(rotation=True))")
        rot = torch.from_numpy(quat_to_bins(quat, cfg.rot_bins)) if cfg.rot_bins else None
        return Batch(torch.from_numpy(np.stack(rgbs)), torch.from_numpy(np.stack(deps)), torch.tensor(tasks),
                     torch.tensor(np.stack(tgts), dtype=torch.float32), torch.tensor(grips) > 0.5, cams, quat, rot)

    @torch.no_grad()
    def decide(self, batch: Batch) -> list[Action]:
        """Each sample's next keyframe (``decode``), as the deployed policy decides it."""
        o = self.predict(batch.rgb, batch.depth, batch.task, self.cfg.views)
        return [decode(o, batch.cameras, self.cfg.bounds, self.cfg.rot_bins, b) for b in range(len(batch.task))]

    def act_on_cloud(self, xyz: np.ndarray, rgb: np.ndarray, task_index: int, settings: ViewSettings | None = None,
                     blank: bool = False, views_out: list | None = None) -> Action:
        """The next keyframe from a world cloud: its views (``settings``: the run's; None: the config's with
        base.toml's [render]) -> the network, without gradients, in eval mode -> ``decode``. ``views_out`` gets the
        rendered views side by side (S, V*S, 3)."""
        s = settings or self.settings()
        views_rgb, views_depth, cams = cloud_views(xyz, rgb, s, blank=blank)
        if views_out is not None:
            views_out.append(np.concatenate(list(views_rgb), axis=1))
        if self.training:  # someone switched it back (fine-tuning it in place): eval()'s walk only then
            self.eval()
        dev = self.view_embed.weight.device
        with torch.no_grad():
            o = self.predict(torch.from_numpy(views_rgb.transpose(0, 3, 1, 2)[None]).to(dev),
                             torch.from_numpy(views_depth.astype(np.int32)[None]).to(dev),
                             torch.tensor([task_index], device=dev), s.views)
        return decode(o, cams, s.bounds, self.cfg.rot_bins)

    def info(self) -> dict:
        """What a client is told of the policy (``mov3d serve``'s hello): its orientation classes."""
        return {"rot_bins": int(self.cfg.rot_bins)}


def rotation_loss(logits: Tensor, classes: Tensor) -> Tensor:
    """Cross-entropy of each Euler axis' classes, mean over the batch and the three axes:
    logits [B, 3, bins], classes [B, 3] long -> scalar."""
    return F.cross_entropy(logits.flatten(0, 1), classes.flatten())


def decode(out: dict, cameras, bounds, rot_bins: int, b: int = 0) -> Action:
    """Sample ``b`` of the network's output -> Action: position = ``predict_point`` over the views' ``cameras``;
    gripper open = class 1 of the gripper head; orientation = the centre of each Euler axis' highest class
    (``rotation.bins_to_quat``; identity without a rotation head)."""
    from mov3d.policy.rotation import bins_to_quat

    position = predict_point(out["heatmap"][b].cpu(), cameras, bounds).numpy()
    gripper_open = int(out["gripper"][b].argmax()) == 1  # class 1 = open
    if "rotation" in out and rot_bins:
        quaternion = bins_to_quat(out["rotation"][b].argmax(-1).cpu().numpy(), rot_bins)
    else:
        quaternion = np.array(IDENTITY)
    return Action(position, quaternion, gripper_open)


def heatmap_ceiling(targets: list, bounds, size: int) -> list:
    """Keyframe targets (anything with a ``position``) with every position as a policy with ``size``-pixel
    heatmaps over ``bounds`` decodes it when it predicts the training target exactly: each view's heatmap the
    Gaussian around the position's projection that the finetune trains towards (``heatmap_targets``), decoded by
    ``predict_point``, in the paper's five views of the workspace cube — the point the heatmaps' pixel grid can
    express (for 56 px over robosuite's 0.70 m cube: within half a pixel, 0.63 cm, per axis); the rest kept."""
    from mov3d.policy.views import render_policy_views

    empty = np.zeros((0, 3), np.float32)
    cameras = render_policy_views(empty, empty.astype(np.uint8), bounds, blank=True)[2]  # they depend on bounds only
    out = []
    for t in targets:
        p = torch.as_tensor(np.asarray(t.position, np.float32))[None]  # [1, 3]
        logits = torch.log(heatmap_targets(p, cameras, size)[0].clamp_min(1e-30))  # [V, size, size]
        out.append(replace(t, position=predict_point(logits, cameras, bounds).numpy().astype(np.float64)))
    return out


def rot_features(task_tok: Tensor, tokens: Tensor, heat: Tensor, up: int) -> Tensor:
    """RVT's rotation features: task [B, D], tokens [B, V, G*G, D], heatmap logits [B, V, H, H] (H = G up) ->
    [B, (1 + 2 V) D] = [task, per view: max over its tokens, sum of its tokens weighted by the heatmap's softmax
    over the view summed onto the token grid (w_v,g = sum of the (up x up) cells of token g), detached]."""
    b, v, n, d = tokens.shape
    g = int(round(n ** 0.5))
    w = F.softmax(heat.detach().flatten(2), dim=-1).reshape(b, v, g, up, g, up).sum(dim=(3, 5))  # [B, V, G, G]
    weighted = (w.reshape(b, v, n, 1) * tokens).sum(dim=2)  # [B, V, D]
    return torch.cat([task_tok, tokens.amax(dim=2).flatten(1), weighted.flatten(1)], dim=-1)


# ---------------------------------------------------------------------------------------------- geometry


def project_to_heatmap(points: Tensor, cameras: list[dict], hm: int) -> Tensor:
    """World points [..., 3] -> continuous heatmap coordinates [..., V, 2] (x = column, y = row, in cells)."""
    out = []
    for cam in cameras:
        w2v = torch.as_tensor(np.asarray(cam["world_to_view"]), dtype=points.dtype, device=points.device)
        h = float(cam["cube_half_extent"])
        q = (points @ w2v[:3, :3].T + w2v[:3, 3]) / h  # [..., 3] normalised view coords
        col = (q[..., 0] + 1.0) / 2.0 * hm
        row = (1.0 - q[..., 1]) / 2.0 * hm
        out.append(torch.stack([col, row], dim=-1))
    return torch.stack(out, dim=-2)


def heatmap_targets(points: Tensor, cameras: list[dict], hm: int, sigma: float = 1.5) -> Tensor:
    """Gaussian target distributions [B, V, hm, hm] around each target point's projections (RVT)."""
    uv = project_to_heatmap(points, cameras, hm)  # [B, V, 2]
    ys, xs = torch.meshgrid(torch.arange(hm, dtype=points.dtype) + 0.5, torch.arange(hm, dtype=points.dtype) + 0.5,
                            indexing="ij")
    d2 = (xs - uv[..., 0, None, None]) ** 2 + (ys - uv[..., 1, None, None]) ** 2
    g = torch.exp(-d2 / (2 * sigma**2))
    return g / g.sum(dim=(-1, -2), keepdim=True).clamp_min(1e-12)


def heatmap_loss(logits: Tensor, target: Tensor) -> Tensor:
    """Cross-entropy between each view's softmax heatmap and its target distribution, mean over views."""
    logp = F.log_softmax(logits.flatten(-2), dim=-1)
    return -(target.flatten(-2) * logp).sum(-1).mean()


def _sample_grid(cand: Tensor, cameras: list[dict], hm: int) -> Tensor:
    """Each candidate's projection in every view as grid_sample's coordinates: cand [N, 3] -> [V, 1, N, 2] in [-1, 1]."""
    uv = project_to_heatmap(cand, cameras, hm)  # [N, V, 2]
    return (uv / hm * 2.0 - 1.0).permute(1, 0, 2).unsqueeze(1)


def _score(logp: Tensor, cand: Tensor, cameras: list[dict], hm: int, grid: Tensor | None = None) -> Tensor:
    """Sum over views of bilinear log-prob at each candidate's projection: logp [V, hm, hm], cand [N, 3] -> [N]
    (``grid``: the candidates' ``_sample_grid``, when already computed)."""
    grid = _sample_grid(cand, cameras, hm) if grid is None else grid
    s = F.grid_sample(logp.unsqueeze(1), grid, mode="bilinear", padding_mode="border", align_corners=False)
    return s[:, 0, 0].sum(0)  # [N]


_COARSE: dict = {}  # (bounds, views' cameras, sizes) -> (candidates, their sample grid): the same for every decision


def _coarse_candidates(b: Tensor, cameras: list[dict], hm: int, coarse: int) -> tuple[Tensor, Tensor]:
    """The coarse grid over the bounds ``b`` [2, 3] ([coarse^3, 3]) and its sample grid, computed once per policy
    (its cameras are fixed by its bounds and views) and kept: the same tensors every decision would compute."""
    key = (b.numpy().tobytes(), hm, coarse, tuple((np.asarray(c["world_to_view"], np.float64).tobytes(),
                                                   float(c["cube_half_extent"])) for c in cameras))
    got = _COARSE.get(key)
    if got is None:
        axes = [torch.linspace(float(b[0, k]), float(b[1, k]), coarse) for k in range(3)]
        cand = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        got = _COARSE[key] = (cand, _sample_grid(cand, cameras, hm))
        while len(_COARSE) > 8:  # a few policies at most in one process
            _COARSE.pop(next(iter(_COARSE)))
    return got


def inner_float32(bounds) -> np.ndarray:
    """Bounds (x0, y0, z0, x1, y1, z1) -> [2, 3] float32 rounded inwards: each float32 bound lies inside the given
    one (float32(0.55) is 0.550000012; its inner neighbour 0.549999952), so a point clamped to them is inside the
    bounds in any precision."""
    b = np.asarray(bounds, np.float64).reshape(2, 3)
    f = b.astype(np.float32)
    f[0] = np.where(f[0].astype(np.float64) < b[0], np.nextafter(f[0], np.float32(np.inf)), f[0])
    f[1] = np.where(f[1].astype(np.float64) > b[1], np.nextafter(f[1], np.float32(-np.inf)), f[1])
    return f


@torch.no_grad()
def predict_point(logits: Tensor, cameras: list[dict], bounds, coarse: int = 24, fine: int = 9) -> Tensor:
    """The workspace point whose projections score highest: logits [V, hm, hm] -> point [3] (coarse-to-fine), inside
    ``bounds`` (x0, y0, z0, x1, y1, z1).

    The coarse grid spans the bounds; each refinement searches ``fine`` points per axis within one step of the best
    point, of which those outside the bounds are not candidates (a peak at or beyond the boundary used to come back
    up to ~1.3 coarse steps outside it). So the result changes only where the refinement used to step outside."""
    hm = logits.shape[-1]
    logp = F.log_softmax(logits.float().flatten(-2), dim=-1).reshape_as(logits)
    b = torch.as_tensor(np.asarray(bounds, np.float32).reshape(2, 3))  # [2, 3] the grids' span, as always
    inner = torch.as_tensor(inner_float32(bounds))  # [2, 3] what the result must lie within
    cand, grid = _coarse_candidates(b, cameras, hm, coarse)
    best = cand[_score(logp, cand, cameras, hm, grid).argmax()]
    step = (b[1] - b[0]) / (coarse - 1)
    tol = 1e-6 * (b[1] - b[0]).abs().max().clamp_min(1e-6)  # float32 rounding of the grid, not a margin
    for _ in range(2):  # refine twice around the best point
        axes = [torch.linspace(float(best[k] - step[k]), float(best[k] + step[k]), fine) for k in range(3)]
        cand = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)  # [fine^3, 3]
        outside = ((cand < inner[0] - tol) | (cand > inner[1] + tol)).any(-1)  # [fine^3]; the centre (best) is inside
        best = cand[_score(logp, cand, cameras, hm).masked_fill(outside, float("-inf")).argmax()]
        step = step * 2 / (fine - 1)
    return torch.minimum(torch.maximum(best, inner[0]), inner[1])  # exactly inside, past float32 rounding
