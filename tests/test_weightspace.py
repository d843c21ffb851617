"""Weight-space figures (dW = B A, not raw tokens) and the meta-network's output targets."""

from __future__ import annotations

import pytest
import torch

from wizard_core.metanet import weightspace as ws
from wizard_core.tokenize import token_mask, tokenize


@pytest.fixture(scope="module")
def plan_and_grids(tiny_backbone):
    import copy

    from wizard_core.lora import LoraSettings, attach_lora, lora_state_dict
    from wizard_core.tokenize.plans import plan_for_model

    plan = plan_for_model(tiny_backbone.policy, 4, "tiny")
    torch.manual_seed(0)
    pm = attach_lora(copy.deepcopy(tiny_backbone.policy), LoraSettings(rank=4, alpha=4))
    a0 = {k: v.detach().clone() for k, v in lora_state_dict(pm).items()}
    g = torch.Generator().manual_seed(1)
    grids = []
    for _ in range(3):  # experts: the shared A0 plus a small drift, a task-specific B
        sd = {k: (v + 0.01 * torch.randn(v.shape, generator=g)) if ".lora_A" in k else 0.05 * torch.randn(v.shape, generator=g)
              for k, v in a0.items()}
        grids.append(tokenize(plan, sd).tokens)
    return plan, grids, a0


def _dense_dw(plan, grid):
    f = ws.factors(plan, grid)
    return {m: b @ a for m, (a, b) in f.items()}


def test_figures_match_dense_products(plan_and_grids):
    plan, (g1, g2, _), _ = plan_and_grids
    d1, d2 = _dense_dw(plan, g1), _dense_dw(plan, g2)
    w = {m: float(d2[m].norm()) for m in d2}
    want = sum(w[m] * float(torch.nn.functional.cosine_similarity(d1[m].flatten(), d2[m].flatten(), dim=0))
               for m in d2) / sum(w.values())
    ratio = (sum(float(d1[m].norm()) ** 2 for m in d1) / sum(float(d2[m].norm()) ** 2 for m in d2)) ** 0.5
    got = ws.compare(plan, g1, g2)
    assert got["dw_cosine"] == pytest.approx(want, rel=1e-6)
    assert got["norm_ratio"] == pytest.approx(ratio, rel=1e-6)
    same = ws.compare(plan, g2, g2)
    assert same["dw_cosine"] == pytest.approx(1.0) and same["norm_ratio"] == pytest.approx(1.0)
    assert same["b_cosine"] == pytest.approx(1.0)


def test_a_no_op_adapter_scores_zero_in_weight_space_but_high_in_tokens(plan_and_grids):
    """The reason for these figures: the shared A0 with B = 0 (the base policy) looks like an
    expert to a raw-token cosine."""
    plan, (g1, _, _), _ = plan_and_grids
    got = ws.compare(plan, ws.no_op_grid(plan, g1), g1)
    assert got["dw_cosine"] == 0.0 and got["norm_ratio"] == 0.0 and got["b_cosine"] == 0.0
    assert got["token_cosine"] > 0.5


def test_pairwise_spread(plan_and_grids):
    plan, grids, _ = plan_and_grids
    assert ws.pairwise_dw_cosine(plan, [grids[0], grids[0]]) == pytest.approx(1.0)
    assert abs(ws.pairwise_dw_cosine(plan, grids)) < 0.3  # independent random B: near orthogonal
    assert ws.pairwise_dw_cosine(plan, grids[:1]) != ws.pairwise_dw_cosine(plan, grids[:1])  # NaN for one


def test_residual_target_starts_at_the_mean_adapter_and_keeps_a(plan_and_grids):
    from wizard_core.metanet import MetaNetConfig, MetaNetwork
    from wizard_core.metanet.targets import ResidualTarget, b_mask

    plan, grids, _ = plan_and_grids
    mask = token_mask(plan)
    stack = torch.stack(grids)
    tgt = ResidualTarget.fit(stack, plan, mask, predict="b")
    for decoder in ("conv", "linear"):
        cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                            target="residual", predict="b", decoder=decoder,
                            ).resolved(8, plan.total_tokens, plan.rank, plan.width)
        pt, ps = MetaNetwork(cfg)(torch.randn(2, 5, 8))
        assert torch.count_nonzero(pt) == 0  # zero-initialised output
        torch.testing.assert_close(tgt.decode(pt, ps), stack.mean(0).expand(2, -1, -1, -1), atol=1e-6, rtol=1e-5)
    # the targets invert exactly on the predicted (B) entries; A stays at the mean whatever is predicted
    z = tgt.encode(stack)
    back = tgt.decode(z)
    bm = b_mask(plan, mask)
    torch.testing.assert_close(back[:, bm], stack[:, bm], atol=1e-6, rtol=1e-5)
    noisy = tgt.decode(torch.randn_like(z))
    torch.testing.assert_close(noisy[:, mask & ~bm], stack.mean(0)[mask & ~bm].expand(3, -1), atol=1e-6, rtol=1e-5)
    assert torch.count_nonzero(noisy[:, ~mask]) == 0


def test_residual_target_fits_synthetic_tasks(plan_and_grids):
    """The linear decoder on the residual target reproduces unrelated tasks' updates in weight
    space (a conv decoder's per-token maps of shared features cannot: 0.65 on these)."""
    from wizard_core.metanet import LossConfig, MetaNetConfig, MetaNetwork
    from wizard_core.metanet.targets import ResidualTarget

    plan, grids, _ = plan_and_grids
    torch.manual_seed(0)
    mask = token_mask(plan)
    raw = torch.stack(grids)  # (3, T, r, W)
    z = torch.randn(len(grids), 12, 16)
    tgt = ResidualTarget.fit(raw, plan, mask, predict="b")
    cfg = MetaNetConfig(channels=[8, 16], block_heights=[8, 4], kernel=3, dropout=0.0, scale_hidden=16,
                        target="residual", predict="b", decoder="linear", code_dim=8,
                        ).resolved(16, plan.total_tokens, plan.rank, plan.width)
    net = MetaNetwork(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=0.0)
    for _ in range(300):
        pt, ps = net(z)
        loss, _ = tgt.loss(LossConfig(), pt, ps, raw, None)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        gen = tgt.decode(*net(z))
    for i in range(len(grids)):
        assert ws.compare(plan, gen[i], raw[i])["dw_cosine"] > 0.9


def test_paper_rescale_restandardises_each_chunk():
    from wizard_core.metanet.targets import restandardize

    mask = torch.ones(3, 2, 5, dtype=torch.bool)
    mask[2, :, 3:] = False
    x = torch.randn(1, 3, 2, 5) * 0.3 + 0.7
    y = restandardize(x, mask)
    for t in range(3):
        v = y[0, t][mask[t]]
        assert float(v.mean()) == pytest.approx(0.0, abs=1e-5) and float(v.std(correction=0)) == pytest.approx(1.0, rel=1e-4)
    assert torch.count_nonzero(y[0, 2][~mask[2]]) == 0


def test_bad_target_settings_are_named():
    from wizard_core.metanet import MetaNetConfig

    with pytest.raises(ValueError, match="metanet.target"):
        MetaNetConfig(target="weights")
    with pytest.raises(ValueError, match="predict: b needs"):
        MetaNetConfig(predict="b")
    with pytest.raises(ValueError, match="metanet.pool"):
        MetaNetConfig(pool="max")
