"""Kernel ridge regression from task evidence to adapter grids: the closed-form predictor that a
meta-network trained on a few dozen tasks competes with (`wizard cv`'s `kernel-ridge` rows).

    K_ij = exp(-|z_i - z_j|^2 / (2 sigma^2))          z_i: training task i's evidence (no noise)
    alpha = (K + lam I)^-1 (G - G_mean)                 G_i: the mean of task i's grids (T, r, W)
    grid(z) = G_mean + sum_i k_i(z) alpha_i

sigma is the kernel anchor's (`metanet.bandwidth` x the median nearest-neighbour distance of the
training evidence). Where the kernel mean (Nadaraya-Watson) always returns a weighted average of
training adapters, the ridge returns the fold's mean adapter far from every training task and
interpolates the training tasks' own adapters as lam -> 0; a large lam tends to the mean adapter.
"""

from __future__ import annotations

import torch


class KernelRidge:
    def __init__(self, keys: torch.Tensor, grids: torch.Tensor, sigma: float, lam: float):
        if keys.shape[0] != grids.shape[0]:
            raise ValueError(f"kernel ridge: {keys.shape[0]} keys and {grids.shape[0]} grids differ")
        if not sigma > 0:
            raise ValueError(f"kernel ridge: sigma must be positive, got {sigma}")
        if not lam > 0:
            raise ValueError(f"kernel ridge: lam must be positive, got {lam}")
        self.keys = keys.double()  # (N, F)
        self.sigma, self.lam = float(sigma), float(lam)
        g = grids.double()  # (N, T, r, W)
        self.shape = g.shape[1:]
        self.mean = g.mean(0)  # (T, r, W)
        k = self.kernel(self.keys)  # (N, N)
        eye = torch.eye(k.shape[0], dtype=k.dtype)
        self.alpha = torch.linalg.solve(k + self.lam * eye, (g - self.mean).flatten(1))  # (N, T*r*W)

    def kernel(self, z: torch.Tensor) -> torch.Tensor:
        """(B, F) -> (B, N) RBF kernel against the training evidence."""
        return torch.exp(-torch.cdist(z.double(), self.keys).square() / (2 * self.sigma**2))

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, S, D) -> grids (B, T, r, W)."""
        out = self.mean.flatten() + self.kernel(z.flatten(1)) @ self.alpha  # (B, T*r*W)
        return out.view(-1, *self.shape).float()
