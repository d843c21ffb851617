"""The kernel anchor: its limits (nearest neighbour, mean), leaving a task out, the residual
target built on it, and its checkpoint round trip."""

from __future__ import annotations

import pytest
import torch


def _anchor(sigma: float):
    from wizard_core.metanet.anchor import KernelAnchor

    keys = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [10.0, 10.0]])  # (N, F)
    grids = torch.randn(4, 3, 2, 4, generator=torch.Generator().manual_seed(0))  # (N, T, r, W)
    return KernelAnchor(keys, grids, sigma, ["s/00", "s/01", "s/02", "t/00"])


def test_the_kernel_anchor_runs_from_the_nearest_neighbour_to_the_mean():
    from wizard_core.metanet.anchor import median_nn_distance

    near, wide = _anchor(0.05), _anchor(1e4)
    z = torch.tensor([[[0.9, 0.1]]])  # (B=1, S=1, D=2), next to task 1
    w = near.weights(z)
    assert torch.allclose(w.sum(1), torch.ones(1)) and int(w.argmax()) == 1
    torch.testing.assert_close(near(z)[0], near.grids[1])
    torch.testing.assert_close(wide(z)[0], wide.grids.mean(0), atol=1e-4, rtol=1e-4)
    # leaving task 1 out moves the anchor to its next neighbour (task 0), never to task 1 itself
    torch.testing.assert_close(near(z, exclude=["s/01"])[0], near.grids[0])
    loo = _anchor(0.5).weights(_anchor(0.5).keys[:, None], exclude=_anchor(0.5).tasks)
    assert torch.all(loo.diagonal() == 0) and torch.allclose(loo.sum(1), torch.ones(4))
    assert median_nn_distance(near.keys) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="two training tasks"):
        type(near)(near.keys[:1], near.grids[:1], 1.0, ["s/00"])


def test_a_kernel_anchored_residual_target_starts_at_the_anchor_and_round_trips():
    from wizard_core.metanet.config import MetaNetConfig
    from wizard_core.metanet.targets import ResidualTarget, target_from_state

    anchor = _anchor(0.7)
    mask = torch.ones(3, 2, 4, dtype=torch.bool)
    mask[2, 1] = False
    plan = type("P", (), {"total_tokens": 3, "sides": []})()
    tgt = ResidualTarget.fit((), plan, mask, "ab", anchor)
    z = torch.tensor([[[0.2, 0.7]], [[9.0, 9.5]]])  # (B, S, D)
    zero = torch.zeros(2, 3, 2, 4)
    torch.testing.assert_close(tgt.decode(zero, None, z), anchor(z) * mask)  # untrained: the anchor itself
    # the std is that of the tasks' residuals over their leave-one-out anchors
    res = (anchor.grids - anchor.leave_one_out()) * mask
    assert torch.allclose(tgt.std[mask], res.square().mean(0).sqrt()[mask].clamp_min(1e-12), rtol=1e-5)
    tokens = torch.randn(2, 3, 2, 4) * mask
    torch.testing.assert_close(tgt.decode(tgt.encode(tokens, z), None, z), tokens, atol=1e-5, rtol=1e-5)
    # a training row's target leaves its own task out of the anchor
    assert not torch.allclose(tgt.encode(tokens, z, ["s/02", "t/00"]), tgt.encode(tokens, z))
    with pytest.raises(ValueError, match="needs the evidence z"):
        tgt.decode(zero)
    cfg = MetaNetConfig(target="residual", anchor="kernel")
    stats = {"scale_stats.mean": torch.zeros(3, 2), "scale_stats.std": torch.ones(3, 2)}
    back = target_from_state(cfg, {**stats, **tgt.state()}, mask, "m.safetensors", anchor.tasks)
    assert back.anchor.tasks == anchor.tasks and back.anchor.sigma == pytest.approx(0.7)
    pt = torch.randn(2, 3, 2, 4)
    torch.testing.assert_close(back.decode(pt, None, z), tgt.decode(pt, None, z))
    with pytest.raises(ValueError, match="needs anchor.keys"):
        target_from_state(cfg, {**stats, **{k: v for k, v in tgt.state().items() if not k.startswith("anchor.")}}, mask,
                          "m.safetensors")
    with pytest.raises(ValueError, match="anchor: kernel needs metanet.target: residual"):
        MetaNetConfig(anchor="kernel")
    with pytest.raises(ValueError, match="metanet.bandwidth"):
        MetaNetConfig(target="residual", anchor="kernel", bandwidth=0.0)
    with pytest.raises(ValueError, match="metanet.anchor must be"):
        MetaNetConfig(anchor="median")
