"""Kernel ridge from evidence to adapter grids: it interpolates the training tasks as lam -> 0,
tends to the mean adapter for a large lam and far from every training task, and names bad input."""

from __future__ import annotations

import pytest
import torch


def _data():
    keys = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [3.0, 3.0]])  # (N, F)
    grids = torch.randn(4, 3, 2, 4, generator=torch.Generator().manual_seed(0))  # (N, T, r, W)
    return keys, grids


def test_the_kernel_ridge_runs_from_interpolation_to_the_mean_adapter():
    from wizard_core.metanet.ridge import KernelRidge

    keys, grids = _data()
    z_train = keys[:, None]  # (N, S=1, D=2)
    exact = KernelRidge(keys, grids, sigma=1.0, lam=1e-8)
    torch.testing.assert_close(exact(z_train), grids, atol=1e-4, rtol=1e-4)
    heavy = KernelRidge(keys, grids, sigma=1.0, lam=1e8)
    torch.testing.assert_close(heavy(z_train), grids.mean(0).expand_as(grids), atol=1e-5, rtol=1e-5)
    far = torch.tensor([[[50.0, -40.0]]])
    torch.testing.assert_close(exact(far)[0], grids.mean(0), atol=1e-5, rtol=1e-5)
    # in between: the prediction at a training task moves from the mean toward that task's grid
    mid = KernelRidge(keys, grids, sigma=1.0, lam=1.0)(z_train[3:])[0]
    d_mid, d_mean = (mid - grids[3]).norm(), (grids.mean(0) - grids[3]).norm()
    assert 0 < d_mid < d_mean
    for kw, msg in (({"sigma": 0.0, "lam": 1.0}, "sigma"), ({"sigma": 1.0, "lam": 0.0}, "lam")):
        with pytest.raises(ValueError, match=msg):
            KernelRidge(keys, grids, **kw)
    with pytest.raises(ValueError, match="3 keys and 4 grids"):
        KernelRidge(keys[:3], grids, 1.0, 1.0)
