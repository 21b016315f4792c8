"""GeoLink: a multiview masked autoencoder whose embeddings live on a Lorentz hyperboloid (HyperMVP).

The paper's steps, as methods, in order (shapes for B samples of V views, L = (H/p)^2 patches):

1. ``patchify`` / ``embed_views``: each view -> 16x16 patches -> tokens, + fixed sin-cos raster positions,
   + a learnable *view embedding* added to every patch of that view.                       [B*V, L, D]
2. ``random_masking``: 75% of each view's patches dropped, drawn independently per view.    [B*V, L', D]
3. ``forward_encoder``: a per-view CLS token (with its position) prepended; N ViT blocks; views are encoded
   independently (views are folded into the batch), so any number of views works; the final LayerNorm, then
   (hyperbolic only) ``lift_proj``, a learned Linear — the Euclidean embedding that is lifted (MERU projects
   before its lift). Without it every token has norm sqrt(D) after the LayerNorm, the exponential map only
   stretches radially, and hyperbolic and Euclidean neighbour ranks coincide: L_corr would be 0 with no
   gradient (docs/reproducing.md).
   -> CLS embeddings [B*V, D], visible-patch embeddings [B*V, L', D].
4. ``mask_embeddings``: learnable mask tokens (randomly initialised, not zeros) through a Linear, at the
   masked positions.                                                                       [B*V, L-L', D]
5. ``lift``: tangent vectors ``alpha * f`` (MERU's learned scale, alpha <= 1) mapped onto the hyperboloid
   with ``exp_map0`` at the learned curvature c; hyperbolic math in float32. As in MERU, the *parameters*
   log c and log alpha are clamped in place at the start of every forward (c to [c0/10, 10 c0], alpha <= 1),
   so the optimiser can never carry them past a bound where a clamped value would pass no gradient.
6. ``hyperbolic_losses``: L_corr (Top-K rank correlation of full-row ranks, soft surrogate; losses.py),
   entailment CLS -> patches and CLS -> mask embeddings (MERU cones), and the cone angles/apertures as
   metrics. L_hyper = 1 L_corr + 0.5 L_etl,p + 0.1 L_etl,m.
7. ``log_map0`` back to the tangent space before the decoders.
8. ``forward_intra``: the intra-view MAE decoder (2 blocks, width 512): every view reconstructs itself from
   [CLS, visible patches, mask tokens].
9. ``forward_inter``: the inter-view decoder, separate weights (CroCo): one random anchor view a; for each other
   view i, the anchor's patch + mask tokens (queries, on the anchor's grid) cross-attend to view i's *visible
   patch* features (keys/values; no mask tokens, no CLS) through 2 cross-attention blocks (8 heads); its own
   prediction head gives the anchor image Î_{i->a}.
10. ``forward_loss``: pixel MSE on the masked patches (MAE's choice, for both decoders: the anchor's visible
    patches are in the queries, so reconstructing them would be copying); optionally per-patch normalised
    pixels. L_recon = 1 L_intra + 0.5 L_inter (mean over the V-1 views i).

``hyperbolic=False`` is the paper's MAE*: Euclidean features, no lift, no curvature/scale parameters and
no hyperbolic losses. A zero loss weight skips that term's computation entirely.

View embeddings are keyed by view *name* (``config.views``). A view name never seen in pretraining gets
the embedding of the known view whose camera rotation is nearest (``nearest_known_view``: geodesic angle
between rotations, ``mov3d.render.cameras.VIEW_ROTATIONS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from mov3d.config import DictConfig, recipe_field
from mov3d.models import lorentz as L
from mov3d.models.layers import Block, CrossBlock, PatchEmbed, init_weights, sincos_pos_embed_2d
from mov3d.models.losses import corr_loss, masked_mse


@dataclass
class GeoLinkConfig(DictConfig):
    """The model's settings: exactly the recipe's ``[model]`` keys plus its ``[loss]`` weights as ``w_<term>``
    (``in_chans`` and ``extra`` are not recipe keys).

    Every default is base.toml's, read when a config is made (``recipe_field``), never at import time;
    ``from_recipe`` builds the config of a checked recipe from the same fields, and a test keeps the field list
    equal to the recipe tables' keys.
    """

    img_size: int = recipe_field("model.img_size")
    patch_size: int = recipe_field("model.patch_size")
    in_chans: int = 3
    embed_dim: int = recipe_field("model.embed_dim")
    depth: int = recipe_field("model.depth")
    num_heads: int = recipe_field("model.num_heads")
    mlp_ratio: float = recipe_field("model.mlp_ratio")
    decoder_dim: int = recipe_field("model.decoder_dim")  # the intra-view (MAE) decoder
    decoder_depth: int = recipe_field("model.decoder_depth")
    decoder_heads: int = recipe_field("model.decoder_heads")
    inter_decoder_dim: int = recipe_field("model.inter_decoder_dim")  # the inter-view (CroCo) decoder, its own weights
    inter_decoder_heads: int = recipe_field("model.inter_decoder_heads")
    cross_depth: int = recipe_field("model.cross_depth")
    mask_ratio: float = recipe_field("model.mask_ratio")
    views: tuple = recipe_field("model.views", tuple)
    hyperbolic: bool = recipe_field("model.hyperbolic")
    curv_init: float = recipe_field("model.curv_init")
    learn_curv: bool = recipe_field("model.learn_curv")
    topk: int = recipe_field("model.topk")
    corr_tau: float = recipe_field("model.corr_tau")
    corr_soft_euclidean: bool = recipe_field("model.corr_soft_euclidean")
    min_radius: float = recipe_field("model.min_radius")
    norm_pix_loss: bool = recipe_field("model.norm_pix_loss")
    w_corr: float = recipe_field("loss.corr")
    w_etl_patch: float = recipe_field("loss.etl_patch")
    w_etl_mask: float = recipe_field("loss.etl_mask")
    w_intra: float = recipe_field("loss.intra")
    w_inter: float = recipe_field("loss.inter")
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_recipe(cls, recipe: dict, **overrides) -> "GeoLinkConfig":
        """The config of a resolved recipe (``mov3d.config.load_recipe``): its [model] table and [loss] weights."""
        return cls(**{**cls.recipe_values(recipe), **overrides})


def nearest_known_view(name: str, known: list[str]) -> str:
    """The known view whose camera rotation is closest to view ``name``'s: the geodesic angle between rotations,
    ``arccos((tr(R_k^T R) - 1) / 2)``; ties go to the earlier of ``known``."""
    from mov3d.render.cameras import VIEW_ROTATIONS

    if name not in VIEW_ROTATIONS:
        raise ValueError(f"unknown view {name!r}; known views: {', '.join(VIEW_ROTATIONS)}")
    R = VIEW_ROTATIONS[name]

    def angle(other: str) -> float:
        cos = (np.trace(VIEW_ROTATIONS[other].T @ R) - 1.0) / 2.0
        return float(np.arccos(np.clip(cos, -1.0, 1.0)))

    return min(known, key=lambda k: (angle(k), known.index(k)))


class GeoLinkEncoder(nn.Module):
    """The encoder half: views -> CLS and patch embeddings (and their hyperbolic lifts).

    This is what ``RUN/encoder.safetensors`` holds and ``mov3d.models.load_encoder`` returns; ``GeoLink``
    extends it with mask tokens, decoders and losses.
    """

    def __init__(self, cfg: GeoLinkConfig):
        super().__init__()
        self.cfg = cfg
        D = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg.img_size, cfg.patch_size, cfg.in_chans, D)
        self.num_patches = self.patch_embed.num_patches
        self.grid = self.patch_embed.grid
        self.cls_token = nn.Parameter(torch.zeros(1, 1, D))
        self.register_buffer("pos_embed", torch.from_numpy(sincos_pos_embed_2d(D, self.grid, cls_token=True))[None],
                             persistent=False)
        self.view_names = list(cfg.views)
        self.view_embed = nn.Parameter(torch.zeros(len(cfg.views), D))
        self.blocks = nn.ModuleList([Block(D, cfg.num_heads, cfg.mlp_ratio) for _ in range(cfg.depth)])
        self.norm = nn.LayerNorm(D)
        if cfg.hyperbolic:
            self.lift_proj = nn.Linear(D, D)  # the embedding that is lifted: norms differ per token (see step 3)
            # MERU: learned log-curvature and log-scale; the parameters are clamped in place (clamp_hyperbolic)
            self.log_curv = nn.Parameter(torch.tensor(math.log(cfg.curv_init)), requires_grad=cfg.learn_curv)
            self.log_alpha = nn.Parameter(torch.tensor(math.log(D**-0.5)))
        self._init()

    def _init(self) -> None:
        init_weights(self)
        nn.init.normal_(self.cls_token, std=0.02)
        nn.init.normal_(self.view_embed, std=0.02)

    # ------------------------------------------------------------------ hyperbolic parameters

    def curv_bounds(self) -> tuple[float, float]:
        """MERU's bounds of the curvature: [c0 / 10, 10 c0]."""
        return self.cfg.curv_init / 10.0, self.cfg.curv_init * 10.0

    @torch.no_grad()
    def clamp_hyperbolic(self) -> None:
        """Clamp the *parameters* in place (MERU does this at the start of each forward): log c to the bounds
        and log alpha <= 0. A value clamped in the forward pass instead passes zero gradient outside the bounds,
        and Adam's momentum can carry the parameter further out and leave it there."""
        if self.cfg.hyperbolic:
            lo, hi = self.curv_bounds()
            self.log_curv.clamp_(math.log(lo), math.log(hi))
            self.log_alpha.clamp_(max=0.0)

    @property
    def curv(self) -> Tensor:
        """c > 0, in [c0/10, 10 c0] once ``clamp_hyperbolic`` ran."""
        return self.log_curv.exp()

    @property
    def alpha(self) -> Tensor:
        """MERU's feature scale, in (0, 1] once ``clamp_hyperbolic`` ran."""
        return self.log_alpha.exp()

    # ------------------------------------------------------------------ views

    def view_indices(self, views) -> Tensor:
        """Embedding rows for view names; unseen names use the nearest known view (see module docstring)."""
        rows = [self.view_names.index(v) if v in self.view_names else
                self.view_names.index(nearest_known_view(v, self.view_names)) for v in views]
        return torch.tensor(rows, device=self.view_embed.device)

    # ------------------------------------------------------------------ 1-2: patches, masking

    def patchify(self, imgs: Tensor) -> Tensor:
        """imgs (N, 3, H, W) -> (N, L, p*p*3)."""
        p = self.cfg.patch_size
        n, c, h, w = imgs.shape
        x = imgs.reshape(n, c, h // p, p, w // p, p)
        return torch.einsum("nchpwq->nhwpqc", x).reshape(n, (h // p) * (w // p), p * p * c)

    def unpatchify(self, x: Tensor) -> Tensor:
        """(N, L, p*p*3) -> imgs (N, 3, H, W)."""
        p, c = self.cfg.patch_size, self.cfg.in_chans
        g = int(round(x.shape[1] ** 0.5))
        x = x.reshape(x.shape[0], g, g, p, p, c)
        return torch.einsum("nhwpqc->nchpwq", x).reshape(x.shape[0], c, g * p, g * p)

    def view_embedding(self, views, b: int) -> Tensor:
        """(B*V, 1, D): each view's embedding, repeated for the batch (views are folded into the batch)."""
        return self.view_embed[self.view_indices(views)].repeat(b, 1).unsqueeze(1)

    def embed_views(self, imgs: Tensor, views) -> Tensor:
        """imgs (B, V, 3, H, W) -> patch tokens with positions and view embeddings (B*V, L, D)."""
        x = self.patch_embed(imgs.flatten(0, 1)) + self.pos_embed[:, 1:]  # [B*V, L, D]
        return x + self.view_embedding(views, imgs.shape[0])

    def random_masking(self, x: Tensor, generator: torch.Generator | None = None):
        """Keep a random (1 - mask_ratio) of each row's tokens, independently per row (= per view).

        x (N, L, D) -> (x_visible (N, L', D), mask (N, L) with 1 = masked, ids_restore (N, L)).
        """
        n, l, d = x.shape
        keep = int(round(l * (1 - self.cfg.mask_ratio)))
        noise = torch.rand(n, l, generator=generator).to(x.device)  # CPU generator: same draws on any device
        ids_shuffle = noise.argsort(dim=1)
        ids_restore = ids_shuffle.argsort(dim=1)
        x_vis = torch.gather(x, 1, ids_shuffle[:, :keep].unsqueeze(-1).expand(-1, -1, d))
        mask = torch.ones(n, l, device=x.device)
        mask[:, :keep] = 0
        return x_vis, torch.gather(mask, 1, ids_restore), ids_restore

    # ------------------------------------------------------------------ 3: encoder

    def forward_encoder(self, imgs: Tensor, views, mask: bool = True, generator=None):
        """-> cls (B*V, D), patches (B*V, L', D), mask (B*V, L), ids_restore (B*V, L)."""
        x = self.embed_views(imgs, views)
        if mask:
            x, m, ids_restore = self.random_masking(x, generator)
        else:
            m = torch.zeros(x.shape[:2], device=x.device)
            ids_restore = torch.arange(x.shape[1], device=x.device).expand(x.shape[0], -1)
        cls = self.cls_token + self.pos_embed[:, :1] + self.view_embedding(views, imgs.shape[0])  # [B*V, 1, D]
        x = torch.cat([cls, x], dim=1)
        for blk in self.blocks:
            x = blk(x)
        x = self.norm(x)
        if self.cfg.hyperbolic:
            x = self.lift_proj(x)  # [B*V, 1+L', D]: what is lifted, with per-token norms
        return x[:, 0], x[:, 1:], m, ids_restore

    # ------------------------------------------------------------------ 5, 7: hyperboloid

    def lift(self, f: Tensor) -> Tensor:
        """Euclidean features -> hyperboloid space components: exp_map0(alpha * f) at curvature c (float32)."""
        return L.exp_map0(self.alpha * f.float(), self.curv)

    def to_tangent(self, f: Tensor) -> Tensor:
        """Features as the decoders see them: ``log_map0(exp_map0(alpha f))`` (MAE*: f itself).

        The composition is the identity below exp_map0's clamp and saturates the norm at
        ``asinh(2^15) / sqrt(c)`` above it; it is evaluated in that closed form (``lorentz.log_exp0``): the
        same function, one pass instead of a sinh/asinh round trip, and no round-trip rounding error.
        """
        if not self.cfg.hyperbolic:
            return f
        with torch.autocast(device_type=f.device.type, enabled=False):
            return L.log_exp0(self.alpha * f.float(), self.curv).to(f.dtype)

    # ------------------------------------------------------------------ inference

    def encode(self, imgs: Tensor, views) -> dict[str, Tensor]:
        """No masking: imgs (B, V, 3, H, W) normalised -> ``cls`` (B, V, D) and ``patches`` (B, V, L, D) in the
        tangent space at the origin (MAE*: Euclidean features), on a (grid x grid) raster; if hyperbolic also
        ``h_cls``/``h_patches``, the hyperboloid points."""
        b, v = imgs.shape[:2]
        self.clamp_hyperbolic()
        cls, patches, _, _ = self.forward_encoder(imgs, views, mask=False)
        out = {"cls": self.to_tangent(cls).reshape(b, v, -1),
               "patches": self.to_tangent(patches).reshape(b, v, self.num_patches, -1)}
        if self.cfg.hyperbolic:
            with torch.autocast(device_type=imgs.device.type, enabled=False):
                out["h_cls"] = self.lift(cls).reshape(b, v, -1)
                out["h_patches"] = self.lift(patches).reshape(b, v, self.num_patches, -1)
        return out

    forward = encode


class GeoLink(GeoLinkEncoder):
    """The GeoLink pretraining model: the encoder + mask embeddings, intra/inter decoders and losses."""

    def __init__(self, cfg: GeoLinkConfig):
        super().__init__(cfg)
        D, Dd, Di = cfg.embed_dim, cfg.decoder_dim, cfg.inter_decoder_dim
        self.mask_token = nn.Parameter(torch.zeros(1, 1, D))
        self.mask_proj = nn.Linear(D, D)
        # intra-view decoder (MAE)
        self.decoder_embed = nn.Linear(D, Dd)
        self.register_buffer("decoder_pos_embed", torch.from_numpy(
            sincos_pos_embed_2d(Dd, self.grid, cls_token=True))[None], persistent=False)
        self.decoder_blocks = nn.ModuleList([Block(Dd, cfg.decoder_heads, cfg.mlp_ratio) for _ in range(cfg.decoder_depth)])
        self.decoder_norm = nn.LayerNorm(Dd)
        self.decoder_pred = nn.Linear(Dd, cfg.patch_size**2 * cfg.in_chans)
        # inter-view decoder (CroCo): its own embedding, cross-attention blocks and prediction head
        self.inter_embed = nn.Linear(D, Di)
        self.register_buffer("inter_pos_embed", torch.from_numpy(sincos_pos_embed_2d(Di, self.grid))[None],
                             persistent=False)
        self.cross_blocks = nn.ModuleList([CrossBlock(Di, cfg.inter_decoder_heads, cfg.mlp_ratio)
                                           for _ in range(cfg.cross_depth)])
        self.inter_norm = nn.LayerNorm(Di)
        self.inter_pred = nn.Linear(Di, cfg.patch_size**2 * cfg.in_chans)
        self._init()
        nn.init.normal_(self.mask_token, std=0.02)  # randomly initialised mask tokens (paper), not zeros

    def encoder_state_dict(self) -> dict:
        """The parameters ``GeoLinkEncoder`` holds (what is saved as the encoder product)."""
        keep = set(GeoLinkEncoder(self.cfg).state_dict())
        return {k: v for k, v in self.state_dict().items() if k in keep}

    # ------------------------------------------------------------------ 4: mask embeddings

    def mask_embeddings(self, mask: Tensor, ids_restore: Tensor) -> Tensor:
        """Linear(mask token) + position, at each row's masked positions: (N, L-L', D), in shuffle order."""
        n, l = mask.shape
        keep = l - int(mask[0].sum().item())
        tok = self.mask_proj(self.mask_token)  # [1, 1, D]
        ids_masked = ids_restore.argsort(dim=1)[:, keep:]
        pos = torch.gather(self.pos_embed[:, 1:].expand(n, -1, -1), 1,
                           ids_masked.unsqueeze(-1).expand(-1, -1, tok.shape[-1]))
        return tok + pos

    # ------------------------------------------------------------------ 6: hyperbolic losses

    def hyperbolic_losses(self, cls: Tensor, patches: Tensor, masks: Tensor) -> dict[str, Tensor]:
        """L_corr (soft; + paper-form metric), the two entailment losses and their cone angles (metrics), in
        float32 outside autocast."""
        cfg = self.cfg
        out: dict[str, Tensor] = {}
        with torch.autocast(device_type=cls.device.type, enabled=False):
            c = self.curv
            f = self.alpha * patches.float()  # [N, L', D] the Euclidean (tangent) embeddings that are lifted
            h_cls = L.exp_map0(self.alpha * cls.float(), c).unsqueeze(1)  # [N, 1, D]
            h_patch = L.exp_map0(f, c)  # [N, L', D]
            if cfg.w_corr > 0:
                out["corr"], out["corr_paper"] = corr_loss(f, h_patch, cfg.topk, c, cfg.corr_tau,
                                                           cfg.corr_soft_euclidean)
            if cfg.w_etl_patch > 0:
                out["etl_patch"] = L.entailment_loss(h_cls, h_patch, c, cfg.min_radius)
            h_mask = L.exp_map0(self.alpha * masks.float(), c) if cfg.w_etl_mask > 0 else None
            if h_mask is not None:
                out["etl_mask"] = L.entailment_loss(h_cls, h_mask, c, cfg.min_radius)
            with torch.no_grad():  # the cones, watched in TensorBoard (radians)
                out["etl_aperture"] = L.half_aperture(h_cls, c, cfg.min_radius).mean()
                out["etl_patch_angle"] = L.oxy_angle(h_cls, h_patch, c).mean()
                if h_mask is not None:
                    out["etl_mask_angle"] = L.oxy_angle(h_cls, h_mask, c).mean()
            out["norm_cls"] = h_cls.detach().norm(dim=-1).squeeze(1)  # [N] per view, for per-source logging
            out["norm_patch"] = h_patch.detach().norm(dim=-1).mean(dim=1)  # [N]
        return out

    # ------------------------------------------------------------------ 8: intra-view decoder

    def forward_intra(self, cls: Tensor, patches: Tensor, masks: Tensor, ids_restore: Tensor) -> Tensor:
        """Each view reconstructs itself (MAE): [cls, visible, mask tokens] unshuffled onto the grid -> 2 blocks
        -> pixels. cls (N, D), patches (N, L', D), masks (N, L-L', D) -> (N, L, p*p*3)."""
        x = self.decoder_embed(torch.cat([patches, masks], dim=1))  # [N, L, Dd] in shuffle order
        x = torch.gather(x, 1, ids_restore.unsqueeze(-1).expand(-1, -1, x.shape[-1]))  # raster order
        x = torch.cat([self.decoder_embed(cls).unsqueeze(1), x], dim=1) + self.decoder_pos_embed  # [N, 1+L, Dd]
        for blk in self.decoder_blocks:
            x = blk(x)
        return self.decoder_pred(self.decoder_norm(x))[:, 1:]

    # ------------------------------------------------------------------ 9: inter-view decoder

    def forward_inter(self, patches: Tensor, masks: Tensor, ids_restore: Tensor, b: int, v: int, anchor: int) -> Tensor:
        """The anchor view reconstructed from each other view (CroCo): -> (B, V-1, L, p*p*3).

        Queries: the anchor's patch + mask tokens on the anchor's grid (B, L, Di); keys/values: view i's
        visible patch features at their own grid positions (B, L', Di). patches (B*V, L', D), masks
        (B*V, L-L', D), ids_restore (B*V, L), all in shuffle order (visible first).
        """
        l_vis = patches.shape[1]
        q = self.inter_embed(torch.cat([patches, masks], dim=1))  # [B*V, L, Di] shuffle order
        q = torch.gather(q, 1, ids_restore.unsqueeze(-1).expand(-1, -1, q.shape[-1])) + self.inter_pos_embed
        ids_vis = ids_restore.argsort(dim=1)[:, :l_vis]  # [B*V, L'] grid positions of the visible patches
        kv = self.inter_embed(patches) + torch.gather(
            self.inter_pos_embed.expand(patches.shape[0], -1, -1), 1, ids_vis.unsqueeze(-1).expand(-1, -1, q.shape[-1]))
        q, kv = q.reshape(b, v, *q.shape[1:]), kv.reshape(b, v, *kv.shape[1:])
        others = [i for i in range(v) if i != anchor]
        x = q[:, anchor].unsqueeze(1).expand(-1, v - 1, -1, -1).flatten(0, 1)  # [B*(V-1), L, Di]
        memory = kv[:, others].flatten(0, 1)  # [B*(V-1), L', Di]
        for blk in self.cross_blocks:
            x = blk(x, memory)
        return self.inter_pred(self.inter_norm(x)).reshape(b, v - 1, self.num_patches, -1)

    # ------------------------------------------------------------------ 10: losses

    def target(self, imgs: Tensor) -> Tensor:
        t = self.patchify(imgs)
        if self.cfg.norm_pix_loss:
            mean, var = t.mean(dim=-1, keepdim=True), t.var(dim=-1, keepdim=True)
            t = (t - mean) / (var + 1e-6) ** 0.5
        return t

    def forward(self, imgs: Tensor, views, generator: torch.Generator | None = None, anchor: int | None = None) -> dict:
        """imgs (B, V, 3, H, W) normalised pixels, ``views`` V names -> dict with ``loss`` (the weighted sum),
        each term, ``corr_paper`` (metric), cone angles, per-view hyperbolic norms, predictions and the mask."""
        cfg = self.cfg
        b, v = imgs.shape[:2]
        self.clamp_hyperbolic()
        cls, patches, mask, ids_restore = self.forward_encoder(imgs, views, mask=True, generator=generator)
        masks = self.mask_embeddings(mask, ids_restore)
        out: dict = {}
        if cfg.hyperbolic:
            out.update(self.hyperbolic_losses(cls, patches, masks))
        cls_t, patches_t, masks_t = self.to_tangent(cls), self.to_tangent(patches), self.to_tangent(masks)
        target = self.target(imgs.flatten(0, 1))  # [B*V, L, p*p*3]
        if cfg.w_intra > 0:
            pred = self.forward_intra(cls_t, patches_t, masks_t, ids_restore)
            out["intra"] = masked_mse(pred, target, mask)
            out["pred_intra"] = pred.detach()
        if cfg.w_inter > 0 and v > 1:
            if anchor is None:
                anchor = int(torch.randint(v, (1,), generator=generator))
            pred_x = self.forward_inter(patches_t, masks_t, ids_restore, b, v, anchor)  # [B, V-1, L, p*p*3]
            t_a = target.reshape(b, v, *target.shape[1:])[:, anchor]
            m_a = mask.reshape(b, v, -1)[:, anchor]
            out["inter"] = torch.stack([masked_mse(pred_x[:, i], t_a, m_a) for i in range(v - 1)]).mean()
            out["pred_inter"] = pred_x[:, 0].detach()
            out["anchor"] = anchor
        out["loss"] = sum(w * out[k] for k, w in self.loss_weights().items() if k in out)
        out["mask"] = mask.detach()
        return out

    def loss_weights(self) -> dict[str, float]:
        c = self.cfg
        return {"corr": c.w_corr, "etl_patch": c.w_etl_patch, "etl_mask": c.w_etl_mask,
                "intra": c.w_intra, "inter": c.w_inter}


LOSS_TERMS = ("corr", "etl_patch", "etl_mask", "intra", "inter")


# ---------------------------------------------------------------------- sizes (the paper's: GeoLink(GeoLinkConfig()))


def geolink_tiny(**kw) -> GeoLink:
    """The CPU-sized GeoLink of ``pipelines/pretrain_tiny.toml`` (the demo and tests); ``kw`` overrides fields."""
    from mov3d.config import load_recipe

    return GeoLink(GeoLinkConfig.from_recipe(load_recipe("pretrain_tiny"), **kw))
