"""GeoLink: every loss term has a gradient, ablation switches change the graph, any number of views."""

import math

import pytest
import torch

from mov3d.models import GeoLinkConfig, geolink_tiny
from mov3d.models.geolink import GeoLink, nearest_known_view

V5 = ("top", "front", "back", "left", "right")


def _x(b=2, v=5, s=112, seed=0):
    return torch.randn(b, v, 3, s, s, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("term", ["corr", "etl_patch", "etl_mask", "intra", "inter"])
def test_each_loss_term_has_finite_nonzero_encoder_gradient(term):
    torch.manual_seed(0)
    m = geolink_tiny()
    out = m(_x(), V5, generator=torch.Generator().manual_seed(1))
    out[term].backward()
    for name in ("patch_embed.proj.weight", "blocks.0.attn.q.weight"):
        g = dict(m.named_parameters())[name].grad
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0, (term, name)


def test_loss_is_the_weighted_sum_with_paper_weights():
    m = geolink_tiny()
    out = m(_x(), V5, generator=torch.Generator().manual_seed(0))
    w = {"corr": 1.0, "etl_patch": 0.5, "etl_mask": 0.1, "intra": 1.0, "inter": 0.5}
    assert m.loss_weights() == w
    assert torch.allclose(out["loss"], sum(w[k] * out[k] for k in w))


def test_mae_star_has_no_hyperbolic_parameters_or_terms():
    m = geolink_tiny(hyperbolic=False)
    names = {n for n, _ in m.named_parameters()}
    assert not {"log_curv", "log_alpha"} & names
    out = m(_x(), V5, generator=torch.Generator().manual_seed(0))
    assert not {"corr", "corr_paper", "etl_patch", "etl_mask"} & set(out)
    assert torch.allclose(out["loss"], out["intra"] + 0.5 * out["inter"])


@pytest.mark.parametrize("zeroed,module", [("w_corr", None), ("w_etl_patch", None), ("w_etl_mask", None),
                                           ("w_inter", "cross_blocks"), ("w_intra", None)])
def test_a_zero_weight_removes_its_term_from_the_graph(zeroed, module):
    m = geolink_tiny(**{zeroed: 0.0})
    out = m(_x(), V5, generator=torch.Generator().manual_seed(0))
    term = zeroed[2:]
    assert term not in out
    out["loss"].backward()
    if module:  # nothing of the inter decoder took part
        assert all(p.grad is None for p in getattr(m, module).parameters())


@pytest.mark.parametrize("v", [3, 5, 7])
def test_forward_backward_with_any_number_of_views(v):
    views = ("top", "front", "back", "left", "right", "top_front_left", "bottom")[:v]
    m = geolink_tiny()
    out = m(_x(v=v), views, generator=torch.Generator().manual_seed(0))
    out["loss"].backward()
    assert torch.isfinite(out["loss"])
    enc = m.encode(_x(b=1, v=v), views)
    assert enc["patches"].shape == (1, v, 49, 96) and enc["cls"].shape == (1, v, 96)


def test_unseen_views_use_the_nearest_rotation():
    """A view never seen in pretraining is encoded exactly as its nearest known view (same embedding row), and
    nothing else changes: the known views keep their rows, and an unknown name is refused."""
    assert nearest_known_view("bottom", list(V5)) == "back"  # 90 deg about x away; top is 180 deg away
    assert nearest_known_view("top_front_left", list(V5)) in ("top", "front", "left")
    assert nearest_known_view("front", list(V5)) == "front"  # a known view is its own nearest
    m = geolink_tiny().eval()
    near = nearest_known_view("top_front_left", list(V5))
    assert m.view_indices(["top_front_left", *V5]).tolist() == [V5.index(near), 0, 1, 2, 3, 4]
    x = _x(b=2, v=2)
    with torch.no_grad():
        unseen = m.encode(x, ("top_front_left", "bottom"))
        known = m.encode(x, (near, "back"))
    for k in ("cls", "patches", "h_cls", "h_patches"):
        assert torch.equal(unseen[k], known[k]), k
    assert unseen["patches"].shape == (2, 2, 49, 96)
    with pytest.raises(ValueError, match="unknown view 'sideways'"):
        m.view_indices(["sideways"])


def test_masking_is_independent_per_view_and_75_percent():
    m = geolink_tiny()
    x = m.embed_views(_x(), V5)
    _, mask, _ = m.random_masking(x, torch.Generator().manual_seed(0))
    assert mask.shape == (10, 49)
    assert (mask.sum(1) == 37).all()  # round(49 * 0.75) masked, 12 visible
    assert len({tuple(r.tolist()) for r in mask}) == 10  # every view its own mask


def test_curvature_and_scale_parameters_are_clamped_in_place_and_keep_their_gradient():
    """MERU's way: the parameters are clamped at the start of the forward, so at a bound the loss still has a
    gradient with respect to them (a clamp inside the forward pass would pass exactly zero)."""
    m = geolink_tiny(curv_init=1.0)
    with torch.no_grad():
        m.log_curv.fill_(10.0)
        m.log_alpha.fill_(3.0)
    out = m(_x(), V5, generator=torch.Generator().manual_seed(0))
    assert float(m.log_curv) == pytest.approx(math.log(10.0)) and float(m.log_alpha) == 0.0
    assert float(m.curv) == pytest.approx(10.0) and float(m.alpha) == pytest.approx(1.0)
    out["loss"].backward()
    assert m.log_curv.grad is not None and float(m.log_curv.grad.abs()) > 0
    assert m.log_alpha.grad is not None and float(m.log_alpha.grad.abs()) > 0
    with torch.no_grad():
        m.log_curv.fill_(-10.0)
    m.clamp_hyperbolic()
    assert float(m.curv) == pytest.approx(0.1)


def test_config_fields_are_the_recipe_tables_keys():
    """One config surface: GeoLinkConfig is built from the checked recipe ([model] + [loss] as w_*), with
    base.toml's defaults."""
    from dataclasses import fields

    from mov3d.config import load_recipe

    base = load_recipe("base")
    names = {f.name for f in fields(GeoLinkConfig)} - {"in_chans", "extra"}
    assert names == set(base["model"]) | {f"w_{k}" for k in base["loss"]}
    backed = {f.name: f.metadata["recipe"] for f in fields(GeoLinkConfig) if "recipe" in f.metadata}
    assert backed == {**{k: f"model.{k}" for k in base["model"]}, **{f"w_{k}": f"loss.{k}" for k in base["loss"]}}
    tiny = load_recipe("pretrain_tiny", ["model.topk=5", "loss.inter=0.25"])
    cfg = GeoLinkConfig.from_recipe(tiny)
    assert (cfg.embed_dim, cfg.topk, cfg.w_inter, cfg.views) == (96, 5, 0.25, tuple(tiny["model"]["views"]))
    assert GeoLinkConfig() == GeoLinkConfig.from_recipe(base)


def test_paper_size_config():
    cfg = GeoLinkConfig()
    assert (cfg.embed_dim, cfg.depth, cfg.num_heads, cfg.decoder_dim, cfg.decoder_depth, cfg.patch_size) == \
        (768, 8, 8, 512, 2, 16)
    assert GeoLink(GeoLinkConfig(depth=1)).num_patches == 196  # 14 x 14 at 224 px


@pytest.mark.slow
def test_no_nan_under_bf16_autocast_on_cpu_for_200_steps():
    torch.manual_seed(0)
    m = geolink_tiny(img_size=32, patch_size=8, embed_dim=32, depth=1, num_heads=2, decoder_dim=32,
                     decoder_heads=2, topk=3)
    opt = torch.optim.AdamW(m.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(4, 5, 3, 32, 32, generator=g)
    for _ in range(200):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = m(x, V5, generator=g)
        assert torch.isfinite(out["loss"]) and torch.isfinite(out["corr_paper"])
        opt.zero_grad()
        out["loss"].backward()
        assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)
        opt.step()


def test_inter_decoder_is_separate_and_attends_to_visible_patches_only():
    m = geolink_tiny()
    seen = {}
    m.cross_blocks[0].register_forward_hook(lambda mod, args, out: seen.update(memory=args[1].shape))
    out = m(_x(), V5, generator=torch.Generator().manual_seed(0), anchor=2)
    assert seen["memory"] == (2 * 4, 12, m.cfg.inter_decoder_dim)  # B*(V-1) memories of the 12 visible patches
    out["inter"].backward()
    assert all(p.grad is None for p in m.decoder_blocks.parameters())  # the intra decoder takes no part
    assert all(p.grad is None for p in m.decoder_pred.parameters())
    assert m.inter_pred.weight.grad is not None and m.inter_pred.weight.grad.abs().sum() > 0


def test_an_encoder_file_without_the_lift_projection_is_refused_clearly(tmp_path):
    from safetensors.torch import load_file, save_file

    from mov3d.errors import Mov3dError
    from mov3d.models import load_encoder, save_encoder

    m = geolink_tiny()
    path = save_encoder(m, tmp_path / "encoder.safetensors")
    assert torch.equal(load_encoder(path).lift_proj.weight, m.lift_proj.weight)
    old = {k: v for k, v in load_file(str(path)).items() if not k.startswith("lift_proj")}
    save_file(old, str(path))
    with pytest.raises(Mov3dError, match="older mov3d"):
        load_encoder(path)
