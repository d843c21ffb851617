"""Meta-network shapes (tiny and pi0.5), loss terms, masking, and overfitting synthetic pairs."""

from __future__ import annotations

import pytest
import torch

from wizard_core.metanet import LossConfig, MetaNetConfig, MetaNetwork
from wizard_core.metanet.loss import ScaleStats, composite_loss, cosine_loss, masked_mse, rescale


def test_pi05_shapes_through_every_block_on_meta():
    cfg = MetaNetConfig().resolved(embed_dim=2048, tokens=5929, height=16, width=512)
    with torch.device("meta"):
        net = MetaNetwork(cfg)
        z = torch.empty(2, 1280, 2048)
        a = net.aligned(z)
        assert a.shape == (2, 16, 512)
        x = a[:, None].expand(-1, 168, -1, -1)
        shapes = []
        for blk in net.blocks:
            x = blk(x)
            shapes.append(tuple(x.shape[1:]))
        tokens, scales = net(z)
    assert shapes == [(128, 32, 512), (128, 32, 512), (1024, 16, 512), (5929, 16, 512)]
    assert tokens.shape == (2, 5929, 16, 512) and scales.shape == (2, 5929, 2)
    assert net.scale[0].in_features == 8192 and net.scale[0].out_features == 1024


def test_tiny_shapes_from_params():
    from pathlib import Path

    from wizard_core.io.config import load_section

    cfg = load_section(MetaNetConfig, "metanet", Path(__file__).parents[1] / "params.yaml")
    cfg = cfg.resolved(embed_dim=128, tokens=235, height=16, width=64)
    net = MetaNetwork(cfg)
    tokens, scales = net(torch.randn(3, 200, 128))
    assert tokens.shape == (3, 235, 16, 64) and scales.shape == (3, 235, 2)


def test_bad_config_values_are_named():
    with pytest.raises(ValueError, match="kernel must be a positive odd number, got 4"):
        MetaNetConfig(kernel=4)
    with pytest.raises(ValueError, match="block_heights"):
        MetaNetConfig(channels=[8, 8], block_heights=[4])
    with pytest.raises(ValueError, match="not resolved"):
        MetaNetwork(MetaNetConfig())


def _toy(B=2, T=6, r=3, W=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(T, r, W, dtype=torch.bool)
    mask[-1, :, 5:] = False  # a padded token
    tgt = torch.randn(B, T, r, W, generator=g) * mask
    scales = torch.stack([torch.randn(B, T, generator=g) * 0.01, torch.rand(B, T, generator=g) * 0.1 + 0.01], -1)
    stats = ScaleStats(scales.mean(0), scales.std(0) + 1e-3)
    return tgt, scales, mask, stats


@pytest.mark.parametrize("terms", [dict(mse=True, scale=False, cos=False), dict(mse=True, cos=True, scale=False),
                                   dict(mse=True, scale=True, cos=False), dict(mse=True, scale=True, cos=True)])
def test_loss_rows_zero_for_perfect_prediction_positive_otherwise(terms):
    cfg = LossConfig(**terms)
    tgt, scales, mask, stats = _toy()
    crit = torch.rand(mask.shape) + 0.5
    perfect, parts = composite_loss(cfg, tgt.clone(), stats.standardize(scales), tgt, scales, mask, stats, crit)
    assert perfect.item() == pytest.approx(0.0, abs=1e-6)
    assert set(parts) == {k for k, v in terms.items() if v}
    noisy, parts = composite_loss(cfg, tgt + 0.3 * torch.randn_like(tgt), stats.standardize(scales) + 0.2,
                                  tgt, scales, mask, stats, crit)
    assert noisy.item() > 0.01 and all(v > 0 for v in parts.values())


def test_masked_entries_never_affect_the_loss():
    tgt, scales, mask, stats = _toy()
    pred = tgt + 0.1
    cfg = LossConfig()
    base, _ = composite_loss(cfg, pred, stats.standardize(scales), tgt, scales, mask, stats)
    garbage = pred.clone()
    garbage[:, ~mask] = 1e6  # only padded entries change
    other_tgt = tgt.clone()
    other_tgt[:, ~mask] = -1e6
    again, _ = composite_loss(cfg, garbage, stats.standardize(scales), other_tgt, scales, mask, stats)
    assert again.item() == pytest.approx(base.item(), rel=1e-6)
    assert masked_mse(garbage, other_tgt, mask).item() == pytest.approx(masked_mse(pred, tgt, mask).item())


def test_cosine_of_rescaled_generation():
    tgt, scales, mask, _ = _toy()
    a = rescale(tgt, scales, mask)
    assert cosine_loss(a, a, mask).item() == pytest.approx(0.0, abs=1e-6)
    assert cosine_loss(-a, a, mask).item() == pytest.approx(2.0, abs=1e-5)


def test_overfits_synthetic_pairs_to_cosine_above_099():
    torch.manual_seed(0)
    n, S, D, T, r, W = 4, 12, 16, 10, 4, 16
    z = torch.randn(n, S, D)
    raw = torch.randn(n, T, r, W) * 0.02 + 0.005 * torch.randn(n, T, 1, 1)
    mask = torch.ones(T, r, W, dtype=torch.bool)
    mask[-2:, :, 10:] = False
    raw = raw * mask
    from wizard_core.tokenize.tokens import denormalize, normalize

    cnt = mask.sum((1, 2)).float()
    mu = raw.sum((2, 3)) / cnt
    sig = ((raw.square().sum((2, 3)) / cnt) - mu.square()).sqrt()
    scales = torch.stack([mu, sig], -1)  # (n, T, 2)
    normed = normalize(raw, scales, mask)
    torch.testing.assert_close(denormalize(normed, scales, mask), raw, atol=1e-6, rtol=1e-5)
    stats = ScaleStats(scales.mean(0), scales.std(0) + 1e-6)
    cfg = MetaNetConfig(channels=[8, 16, 32], block_heights=[8, 8, 4], kernel=3, dropout=0.0,
                        scale_hidden=64).resolved(D, T, r, W)
    net = MetaNetwork(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=0.0)
    loss_cfg = LossConfig()
    for _ in range(400):
        pt, ps = net(z)
        loss, _ = composite_loss(loss_cfg, pt, ps, normed, scales, mask, stats)
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        pt, ps = net(z)
        gen = rescale(pt, stats.destandardize(ps), mask)
    cos = torch.nn.functional.cosine_similarity(gen.flatten(1), raw.flatten(1), dim=1)
    assert cos.min().item() > 0.99, cos
