"""Tests of the RowDetr network (rowdetr.model), on the tiny preset unless said otherwise."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from rowdetr.model import (
    ResNet,
    RowDetrConfig,
    build_model,
    count_parameters,
    dn_attention_mask,
    evaluate_curves,
    get_config,
    load_backbone_weights,
    normalize_images,
    tiny_config,
)
from rowdetr.model.curves import equidistant_lambdas, line_curves
from rowdetr.model.deformable_attention import MSDeformableAttention
from rowdetr.model.denoising import row_half_extent
from rowdetr.model.poly_sampler import PolySampler, sample_own_level
from rowdetr.model.position_encoding import sincos_position_embedding_2d
from rowdetr.model.query_selection import flatten_maps

torch.set_num_threads(2)


def random_targets(counts: list[int], degree: int = 2, seed: int = 0) -> list[torch.Tensor]:
    """Straight on-image rows (n, 2, k+1) from the bottom half to the top half."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for n in counts:
        start = torch.stack([torch.rand(n, generator=g), 0.7 + 0.3 * torch.rand(n, generator=g)], -1)
        end = torch.stack([torch.rand(n, generator=g), 0.3 * torch.rand(n, generator=g)], -1)
        out.append(line_curves(start, end, degree))
    return out


def curve_points(curves: torch.Tensor, n: int = 11) -> torch.Tensor:
    return evaluate_curves(curves, torch.linspace(0, 1, n))


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return build_model(tiny_config())


# ----------------------------------------------------------------------------------------------
# Whole model


def test_forward_backward_all_shapes(tiny_model):
    cfg = tiny_model.config
    B, M, k1, L = 3, cfg.num_queries, cfg.num_coeffs, len(tiny_model.decoder.layers)
    tiny_model.train()
    images = torch.randn(B, 3, cfg.input_height, cfg.input_width)
    targets = random_targets([3, 0, 1])
    out = tiny_model(images, targets)
    assert out.curves.shape == (B, M, 2, k1)
    assert out.logits.shape == (B, M)
    assert len(out.layer_curves) == len(out.layer_logits) == L
    assert [(i, tuple(c.shape)) for i, c in enumerate(out.layer_curves) if c.shape != (B, M, 2, k1)] == []
    assert [(i, tuple(c.shape)) for i, c in enumerate(out.layer_logits) if c.shape != (B, M)] == []
    assert torch.equal(out.layer_curves[-1], out.curves)
    assert out.encoder_curves.shape == (B, M, 2, k1)
    assert out.encoder_logits.shape == (B, M)
    assert out.encoder_token_index.shape == out.encoder_level.shape == (B, M)
    assert out.image_size == (cfg.input_width, cfg.input_height)
    meta = out.dn_meta
    assert meta is not None
    assert meta.num_positive_slots == 3
    n_dn = meta.num_dn_queries
    assert n_dn == cfg.dn_groups * meta.group_size
    assert [(i, tuple(c.shape)) for i, c in enumerate(out.dn_layer_curves) if c.shape != (B, n_dn, 2, k1)] == []
    assert [(i, tuple(c.shape)) for i, c in enumerate(out.dn_layer_logits) if c.shape != (B, n_dn)] == []
    assert out.sampler_points is None  # not asked for
    assert out.attention_locations is None

    loss = (sum(c.square().mean() for c in out.layer_curves + out.dn_layer_curves)
            + sum(lg.mean() for lg in out.layer_logits + out.dn_layer_logits)
            + out.encoder_curves.square().mean() + out.encoder_logits.mean())
    tiny_model.zero_grad()
    loss.backward()
    must_learn = {
        "backbone": tiny_model.backbone.stem[0][0].weight,
        "encoder aifi": tiny_model.encoder.aifi.self_attn.q_proj.weight,
        "encoder poly head": tiny_model.query_selection.poly_head.last.weight,
        "encoder score head": tiny_model.query_selection.score_head.weight,
        "decoder curve head": tiny_model.decoder.curve_heads[-1].last.weight,
        "decoder score head": tiny_model.decoder.score_heads[0].weight,
        "poly sampler offsets": tiny_model.decoder.samplers[0].offset_mlp.last.weight,
        "dn embedding": tiny_model.denoising.embed.weight,
    }
    for name, p in must_learn.items():
        assert p.grad is not None, f"{name}: no gradient"
        assert p.grad.abs().sum() > 0, f"{name}: zero gradient"
    assert [name for name, p in tiny_model.named_parameters()
            if p.grad is not None and not torch.isfinite(p.grad).all()] == []


def test_any_multiple_of_32_works_and_others_raise(tiny_model):
    tiny_model.eval()
    cfg = tiny_model.config
    with torch.no_grad():
        for W, H in [(160, 96), (224, 128), (96, 160)]:
            out = tiny_model(torch.randn(2, 3, H, W))
            assert out.curves.shape == (2, cfg.num_queries, 2, cfg.num_coeffs)
            assert out.image_size == (W, H)
            n_tokens = cfg.num_tokens(W, H)
            assert int(out.encoder_token_index.max()) < n_tokens
            # level follows from the token index (level-major flattening)
            bounds = torch.tensor([(W // s) * (H // s) for s in (8, 16)]).cumsum(0)
            expected = (out.encoder_token_index[..., None] >= bounds).sum(-1)
            assert torch.equal(out.encoder_level, expected)
    with pytest.raises(ValueError, match="multiples of 32"):
        tiny_model(torch.randn(1, 3, 100, 160))
    with pytest.raises(ValueError, match="multiples of 32"):
        RowDetrConfig(input_width=650)
    with pytest.raises(ValueError, match="3, H, W"):
        tiny_model(torch.randn(1, 1, 96, 160))


def test_return_intermediates_shapes(tiny_model):
    tiny_model.eval()
    cfg = tiny_model.config
    B, M, S, Np, R = 2, cfg.num_queries, cfg.num_sample_points, cfg.num_offsets, cfg.num_reference_points
    Ha, L, P = cfg.decoder_heads, cfg.num_levels, R * cfg.deform_points
    with torch.no_grad():
        out = tiny_model(torch.randn(B, 3, 96, 160), return_intermediates=True)
    for field in ("layer_input_curves", "sampler_points", "sampler_offsets", "reference_points",
                  "attention_locations", "attention_weights"):
        assert len(getattr(out, field)) == cfg.decoder_layers, field
    assert out.sampler_points[-1].shape == (B, M, S, 2)
    assert out.sampler_offsets[-1].shape == (B, M, S, Np, 2)
    assert out.sampler_offsets[-1].abs().max() <= cfg.offset_scale + 1e-6
    assert out.reference_points[-1].shape == (B, M, R, 2)
    assert out.attention_locations[-1].shape == (B, M, Ha, L, P, 2)
    assert out.attention_weights[-1].shape == (B, M, Ha, L, P)
    sums = out.attention_weights[-1].sum(dim=(-1, -2))
    assert torch.allclose(sums, torch.ones_like(sums), atol=1e-5)
    # reference points = sample point + offset, r = i * N_p + n
    ref = out.sampler_points[-1][:, :, :, None] + out.sampler_offsets[-1]
    assert torch.allclose(ref.reshape(B, M, R, 2), out.reference_points[-1], atol=1e-6)


def test_iterative_refinement_chains_layers():
    torch.manual_seed(1)
    model = build_model(tiny_config(decoder_layers=3)).eval()
    for head in model.decoder.curve_heads:  # make the deltas non-zero
        nn.init.normal_(head.last.weight, std=0.05)
    out = model(torch.randn(1, 3, 96, 160), return_intermediates=True)
    assert torch.allclose(out.layer_input_curves[0], out.encoder_curves)
    lam = equidistant_lambdas(model.config.num_sample_points)
    for i in range(1, 3):
        assert torch.equal(out.layer_input_curves[i], out.layer_curves[i - 1])
        assert not torch.allclose(out.layer_curves[i], out.layer_curves[i - 1])
        # the PolySampler of layer i samples on layer i-1's refined curve
        assert torch.allclose(out.sampler_points[i], evaluate_curves(out.layer_curves[i - 1], lam), atol=1e-6)
    # detached between layers: the last layer's output does not train the first layer's curve head
    out.layer_curves[-1].sum().backward()
    assert model.decoder.curve_heads[0].last.weight.grad is None
    assert model.decoder.curve_heads[-1].last.weight.grad is not None


@pytest.mark.parametrize("preset", ["tiny", "demo", "fast"])
def test_fresh_model_curves_lie_on_the_image(preset):
    torch.manual_seed(2)
    model = build_model(get_config(preset)).eval()
    cfg = model.config
    with torch.no_grad():
        out = model(torch.randn(2, 3, cfg.input_height, cfg.input_width))
    for curves in (out.encoder_curves, out.curves):
        pts = curve_points(curves)
        inside = ((pts >= 0) & (pts <= 1)).all(-1).float().mean()
        assert inside > 0.95
        # and they are real segments, not points: bottom end (λ=0) below the top end (λ=1)
        assert (pts[..., 0, 1] - pts[..., -1, 1]).min() > 0.2


# ----------------------------------------------------------------------------------------------
# Components


def test_poly_sampler_reads_the_querys_own_level():
    torch.manual_seed(3)
    B, Q, d = 2, 9, 8
    constants = (0.1, 0.5, 1.0)
    maps = [torch.full((B, d, h, w), c) for c, (h, w) in zip(constants, [(12, 20), (6, 10), (3, 5)],
                                                                    strict=True)]
    start, end = 0.2 + 0.6 * torch.rand(B, Q, 2), 0.2 + 0.6 * torch.rand(B, Q, 2)
    curves = line_curves(start, end, 2)  # inside [0.2, 0.8]^2: away from every map's zero padding
    level = torch.randint(0, 3, (B, Q))
    level[0, :3] = torch.tensor([0, 1, 2])
    points = evaluate_curves(curves, torch.linspace(0, 1, 3))
    feats = sample_own_level(maps, points, level)  # (B, Q, 3, d)
    expected = torch.tensor(constants)[level]  # (B, Q)
    assert torch.allclose(feats, expected[:, :, None, None].expand_as(feats), atol=1e-6)

    # end to end: offsets = s * tanh(tanh(mean feature)), so they tell which level was read
    sampler = PolySampler(d, num_sample_points=3, num_offsets=2, offset_scale=0.035)
    first, last = sampler.offset_mlp.layers
    for lin in (first, last):
        nn.init.constant_(lin.weight, 1.0 / lin.in_features)
        nn.init.zeros_(lin.bias)
    out = sampler(curves, level, maps)
    want = 0.035 * torch.tanh(torch.tanh(expected))[:, :, None, None, None].expand_as(out.offsets)
    assert torch.allclose(out.offsets, want, atol=1e-6)


def test_deformable_attention_zero_offsets_sample_at_reference_points():
    torch.manual_seed(4)
    B, Q, H, R, K, hd = 2, 5, 2, 6, 2, 3
    d = H * hd
    attn = MSDeformableAttention(d, H, num_levels=3, num_reference_points=R, points_per_reference=K)
    nn.init.zeros_(attn.sampling_offsets.weight)
    nn.init.zeros_(attn.sampling_offsets.bias)
    for lin in (attn.value_proj, attn.output_proj):
        nn.init.eye_(lin.weight)
        nn.init.zeros_(lin.bias)
    # every channel is the same linear function a*u + b*v + c of the normalized cell centre, on every
    # level: bilinear sampling at (u, v) then returns exactly a*u + b*v + c
    a, b, c = torch.randn(d), torch.randn(d), torch.randn(d)
    shapes = [(16, 24), (8, 12), (4, 6)]
    maps = []
    for h, w in shapes:
        v = ((torch.arange(h) + 0.5) / h)[:, None].expand(h, w)
        u = ((torch.arange(w) + 0.5) / w)[None, :].expand(h, w)
        maps.append((a[:, None, None] * u + b[:, None, None] * v + c[:, None, None])[None].expand(B, d, h, w))
    ref = 0.15 + 0.7 * torch.rand(B, Q, R, 2)  # inside every map's interior (>= half a cell from edges)
    out, locations, weights = attn(torch.randn(B, Q, d), ref, maps)
    assert locations.shape == (B, Q, H, 3, R * K, 2)
    assert weights.shape == (B, Q, H, 3, R * K)
    expected_loc = ref.repeat_interleave(K, dim=2)[:, :, None, None].expand_as(locations)
    assert torch.equal(locations, expected_loc)
    # uniform weights at init (zero-initialized weight layer): output = f(mean reference point)
    mean_ref = ref.mean(dim=2)  # (B, Q, 2)
    want = a * mean_ref[..., :1] + b * mean_ref[..., 1:] + c  # (B, Q, d)
    assert torch.allclose(out, want, atol=1e-5)


def test_dn_mask_blocks_leakage_to_matching_queries():
    torch.manual_seed(5)
    model = build_model(tiny_config(dropout=0.0)).train()  # no dropout: outputs are deterministic
    images = torch.randn(2, 3, 96, 160)
    with torch.no_grad():
        plain = model(images)  # train mode, no targets: no DN queries
        dn_a = model(images, random_targets([2, 1], seed=1))
        dn_b = model(images, random_targets([4, 0], seed=2))
    assert plain.dn_meta is None
    assert dn_a.dn_meta is not None
    assert dn_a.dn_meta.num_dn_queries != dn_b.dn_meta.num_dn_queries
    for other in (dn_a, dn_b):
        for x, y in zip(plain.layer_curves + plain.layer_logits, other.layer_curves + other.layer_logits,
                        strict=True):
            assert torch.allclose(x, y, atol=1e-5)


def test_dn_groups_do_not_see_each_other():
    torch.manual_seed(6)
    model = build_model(tiny_config(dropout=0.0)).eval()
    cfg = model.config
    for head in model.decoder.curve_heads:  # non-zero deltas, so curves depend on the queries
        nn.init.normal_(head.last.weight, std=0.05)
    with torch.no_grad():
        maps = model.encoder(model.backbone(torch.randn(1, 3, 96, 160)))
        memory, shapes, levels = flatten_maps(maps)
        sel = model.query_selection(memory, shapes, levels)
        dn = model.denoising(random_targets([3]), cfg.num_queries)
        G, n_dn = dn.meta.group_size, dn.meta.num_dn_queries

        def run(dn_tgt, dn_curves, mask):
            tgt = torch.cat([dn_tgt, sel.features], 1)
            curves = torch.cat([dn_curves, sel.curves], 1)
            level = torch.cat([dn.level, sel.level], 1)
            dec = model.decoder(tgt, curves, level, maps, mask)
            return torch.cat([dec.layer_curves[-1].flatten(2), dec.layer_logits[-1][..., None]], dim=-1)

        base = run(dn.features, dn.curves, dn.attn_mask)
        poked_tgt, poked_curves = dn.features.clone(), dn.curves.clone()
        poked_tgt[:, :G] += 1.0  # perturb group 0 only
        poked_curves[:, :G] += 0.1
        poked = run(poked_tgt, poked_curves, dn.attn_mask)
        assert not torch.allclose(poked[:, :G], base[:, :G])  # group 0 itself changes
        assert torch.allclose(poked[:, G:n_dn], base[:, G:n_dn], atol=1e-5)  # other groups do not
        assert torch.allclose(poked[:, n_dn:], base[:, n_dn:], atol=1e-5)  # nor matching queries
        # sanity: without the mask the perturbation does leak
        leak = run(poked_tgt, poked_curves, None)
        assert not torch.allclose(leak[:, n_dn:], run(dn.features, dn.curves, None)[:, n_dn:], atol=1e-5)


def test_dn_mask_structure():
    mask = dn_attention_mask(num_groups=2, group_size=3, num_queries=4)
    assert mask.shape == (10, 10)
    # matching: no DN, all matching
    assert mask[6:, :6].all()
    assert not mask[6:, 6:].any()
    assert not mask[0:3, 0:3].any()
    assert mask[0:3, 3:6].all()
    assert not mask[0:3, 6:].any()
    assert mask[3:6, 0:3].all()
    assert not mask[3:6, 3:6].any()


@pytest.mark.parametrize("degree", [2, 3])
def test_denoising_meta_and_noise(degree):
    torch.manual_seed(7)
    cfg = tiny_config(degree=degree, dn_groups=3)
    gen = build_model(cfg).denoising
    targets = random_targets([3, 0, 1], degree=degree)
    dn = gen(targets, cfg.num_queries)
    meta = dn.meta
    n_dn = meta.num_dn_queries
    assert meta.num_groups == 3
    assert meta.num_positive_slots == 3
    assert meta.num_negative_slots == 3
    assert dn.curves.shape == (3, n_dn, 2, degree + 1)
    assert dn.features.shape == (3, n_dn, cfg.d_model)
    assert dn.attn_mask.shape == (n_dn + cfg.num_queries,) * 2
    for b, t in enumerate(targets):
        pos, tgt, neg = meta.positive_index[b], meta.target_index[b], meta.negative_index[b]
        assert len(pos) == len(tgt) == 3 * len(t)
        assert sorted(torch.cat([pos, neg]).tolist()) == list(range(n_dn))
        if len(t):
            assert torch.equal(tgt, torch.arange(len(t)).repeat(3))
            root_d = (2 * (degree + 1)) ** 0.5
            sigma = cfg.dn_noise * row_half_extent(t[tgt])  # (P,)
            err = (dn.curves[b, pos] - t[tgt]).flatten(1).norm(dim=1)
            assert (err < 3 * sigma * root_d).all()  # Gaussian: almost surely within 3x its mean norm
            # hard negatives lie 2x to 3x the positives' expected noise norm from their target
            neg_slots = neg[neg % meta.group_size >= meta.num_positive_slots]
            base = t[(neg_slots % meta.group_size - meta.num_positive_slots) % len(t)]
            neg_err = (dn.curves[b, neg_slots] - base).flatten(1).norm(dim=1)
            neg_sigma = cfg.dn_noise * row_half_extent(base)
            assert (neg_err >= 2 * neg_sigma * root_d - 1e-5).all()
            assert (neg_err <= 3 * neg_sigma * root_d + 1e-5).all()
        else:  # an image without targets: only "no row" queries, random on-image segments
            assert len(pos) == 0
            assert ((curve_points(dn.curves[b]) >= 0) & (curve_points(dn.curves[b]) <= 1)).all()
    assert gen([torch.zeros(0, 2, degree + 1)] * 2, cfg.num_queries) is None  # no target at all
    with pytest.raises(ValueError, match="targets\\[0\\]"):
        gen([torch.zeros(2, 2, degree + 2)], cfg.num_queries)


def test_zero_target_batch_trains_without_dn(tiny_model):
    tiny_model.train()
    out = tiny_model(torch.randn(2, 3, 96, 160), [torch.zeros(0, 2, 3), torch.zeros(0, 2, 3)])
    assert out.dn_meta is None
    assert out.dn_layer_curves is None
    out.curves.sum().backward()


def test_position_embedding_rows_and_columns():
    h, w, d = 3, 5, 16
    emb = sincos_position_embedding_2d(h, w, d).view(h, w, d)
    assert emb.shape == (h, w, d)
    # first half encodes the column, second half the row
    assert torch.allclose(emb[0, :, : d // 2], emb[2, :, : d // 2])
    assert torch.allclose(emb[:, 0, d // 2:], emb[:, 4, d // 2:])
    assert not torch.allclose(emb[1, 2], emb[2, 1])
    assert torch.allclose(emb[2, 1, d // 2], torch.tensor(2.0).sin())  # row index 2, ω_0 = 1


# ----------------------------------------------------------------------------------------------
# Backbone


TORCHVISION_RESNET18_KEYS = [
    "conv1.weight", "bn1.weight", "bn1.bias", "bn1.running_mean", "bn1.running_var",
    "layer1.0.conv1.weight", "layer1.0.bn1.weight", "layer1.1.conv2.weight", "layer1.1.bn2.bias",
    "layer2.0.downsample.0.weight", "layer2.0.downsample.1.running_mean", "layer3.0.conv1.weight",
    "layer3.1.bn2.bias", "layer4.0.downsample.1.weight", "layer4.1.conv2.weight", "layer4.1.bn2.running_var",
]


def test_resnet_state_dict_names_match_torchvision():
    net = ResNet("resnet18")
    keys = net.state_dict().keys()
    for key in TORCHVISION_RESNET18_KEYS:
        assert key in keys, key
    assert len(keys) == 120  # torchvision's resnet18 has 122 tensors, fc.weight and fc.bias included
    assert count_parameters(net) == 11_689_512 - 513_000  # torchvision resnet18 minus its fc
    assert net.out_channels == [128, 256, 512]
    r50 = ResNet("resnet50")
    assert "layer1.0.conv3.weight" in r50.state_dict()
    assert r50.out_channels == [512, 1024, 2048]
    c3, c4, c5 = ResNet("resnet34")(torch.randn(1, 3, 64, 96))
    assert c3.shape == (1, 128, 8, 12)
    assert c4.shape == (1, 256, 4, 6)
    assert c5.shape == (1, 512, 2, 3)


def test_load_backbone_weights_round_trip(tmp_path):
    torch.manual_seed(8)
    src = ResNet("resnet18")
    with torch.no_grad():
        for p in src.parameters():
            p.add_(torch.randn_like(p))
    state = {f"module.{k}": v for k, v in src.state_dict().items()}  # e.g. saved from DataParallel
    state["module.fc.weight"], state["module.fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    path = tmp_path / "resnet18.pth"
    torch.save({"state_dict": state}, path)

    for frozen in (False, True):
        dst = ResNet("resnet18", frozen_bn=frozen)
        report = load_backbone_weights(dst, path)
        assert report.missing == []
        assert report.unexpected == []
        assert "fc.weight" in report.ignored
        for k, v in dst.state_dict().items():
            assert torch.equal(v, src.state_dict()[k]), k

    bad = dict(state)
    bad["module.layer2.0.conv1.weight"] = torch.zeros(3, 3, 3, 3)
    with pytest.raises(ValueError, match="layer2.0.conv1.weight"):
        load_backbone_weights(ResNet("resnet18"), bad)
    partial = {k: v for k, v in state.items() if "layer4" not in k}
    with pytest.raises(ValueError, match="layer4"):
        load_backbone_weights(ResNet("resnet18"), partial)
    assert load_backbone_weights(ResNet("resnet18"), partial, strict=False).missing
    with pytest.raises(FileNotFoundError):
        load_backbone_weights(ResNet("resnet18"), tmp_path / "nope.pth")


def test_parameter_count_full_resnet18():
    from rowdetr.model.fusion import fuse_for_inference

    trained = build_model("full")
    assert round(count_parameters(trained) / 1e6, 2) == 26.47  # RowDetr[resnet18] as it trains
    # as it predicts (BatchNorm folded, RepVGG branches merged): the figure of docs/benchmarks.md's model table
    assert round(count_parameters(fuse_for_inference(trained.eval())) / 1e6, 2) == 25.67


# ----------------------------------------------------------------------------------------------
# Config and input normalization


def test_config_round_trip_and_validation():
    for name in ("tiny", "demo", "full", "fast"):
        cfg = get_config(name)
        again = RowDetrConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert again == cfg
    with pytest.raises(ValueError, match="unknown key"):
        RowDetrConfig.from_dict({**tiny_config().to_dict(), "num_querys": 5})
    with pytest.raises(ValueError, match="backbone"):
        RowDetrConfig(backbone="vgg")
    with pytest.raises(ValueError, match="divisible"):
        RowDetrConfig(d_model=100, encoder_heads=8)
    with pytest.raises(ValueError, match="num_queries"):
        tiny_config(num_queries=10_000)
    with pytest.raises(ValueError, match="preset"):
        get_config("huge")


def test_normalize_images():
    img = torch.full((3, 4, 4), 255, dtype=torch.uint8)
    x = normalize_images(img)
    assert x.shape == (1, 3, 4, 4)
    want = (1 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    assert torch.allclose(x[0, :, 0, 0], want)
    floats = torch.ones(2, 3, 4, 4)
    assert torch.allclose(normalize_images(floats), x.expand(2, 3, 4, 4))
    assert torch.equal(floats, torch.ones(2, 3, 4, 4)), "the caller's float images were changed in place"
    with pytest.raises(ValueError):
        normalize_images(torch.ones(1, 4, 4, 4))


def test_fusing_for_inference_keeps_every_output():
    import copy

    from rowdetr.model.fusion import FusedRepVgg, fuse_for_inference

    torch.manual_seed(3)
    for config in (tiny_config(), tiny_config(backbone="resnet18", input_width=128, input_height=64)):
        model = build_model(config).eval()
        # Non-trivial BatchNorm statistics, as after training.
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.data.uniform_(0.5, 1.5)
                module.bias.data.uniform_(-0.2, 0.2)
        fused = fuse_for_inference(copy.deepcopy(model))
        assert [name for name, m in fused.named_modules() if isinstance(m, torch.nn.BatchNorm2d)] == []
        assert any(isinstance(m, FusedRepVgg) for m in fused.modules()), "no FusedRepVgg block in the fused model"
        x = torch.randn(2, 3, config.input_height, config.input_width)
        with torch.no_grad():
            a, b = model(x, return_intermediates=True), fused(x, return_intermediates=True)
        torch.testing.assert_close(b.curves, a.curves, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(b.logits, a.logits, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(b.encoder_token_index, a.encoder_token_index)
        torch.testing.assert_close(b.attention_weights[-1], a.attention_weights[-1], atol=1e-4, rtol=1e-4)
