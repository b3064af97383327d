"""Latent heads: a diagonal-Gaussian head (mean and scale) and a deterministic head.

Both return ``(loc, scale)``; the deterministic head returns ``scale=None``.

Scale parameterisation (``scale_mapping``):

* ``"exp"`` (default): the head predicts the log-variance, as write-ups 001 and 002 do,
  and ``scale = exp(log_var / 2)``. The log-variance is clamped to [-30, 20] only so that
  the exponential can neither underflow to 0 nor overflow: inside that range gradients
  are exact.
* ``"softplus"``: ``scale = softplus(raw) + 1e-4``, smoother for long training runs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

LOG_VAR_RANGE = (-30.0, 20.0)
SOFTPLUS_MIN_SCALE = 1e-4


class GaussianHead(nn.Module):
    """Two linear maps from features to the mean and the scale of a diagonal Gaussian.

    Args:
        in_features: size of the trunk's features.
        latent_dim: size of the latent code.
        scale_mapping: ``"exp"`` (log-variance head) or ``"softplus"``.

    Example:
        >>> head = GaussianHead(16, 4)
        >>> loc, scale = head(torch.zeros(3, 16))
        >>> loc.shape, bool((scale > 0).all())
        (torch.Size([3, 4]), True)
        >>> z = GaussianHead.sample(loc, scale)  # reparameterised: gradients flow
    """

    def __init__(self, in_features: int, latent_dim: int, scale_mapping: str = "exp") -> None:
        super().__init__()
        if scale_mapping not in ("exp", "softplus"):
            raise ValueError(f"scale_mapping must be 'exp' or 'softplus', got {scale_mapping!r}.")
        self.loc = nn.Linear(in_features, latent_dim)
        self.log_var = nn.Linear(in_features, latent_dim)
        self.scale_mapping = scale_mapping
        self.latent_dim = latent_dim

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.loc(h)
        raw = self.log_var(h)
        if self.scale_mapping == "exp":
            scale = torch.exp(0.5 * raw.clamp(*LOG_VAR_RANGE))
        else:
            scale = F.softplus(raw) + SOFTPLUS_MIN_SCALE
        return loc, scale

    @staticmethod
    def sample(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """A reparameterised sample ``loc + scale * eps``, ``eps ~ N(0, I)``."""
        return loc + scale * torch.randn_like(loc)


class DeterministicHead(nn.Module):
    """A linear map to the code, with an optional output activation and L2 normalisation.

    Args:
        in_features: size of the trunk's features.
        latent_dim: size of the code.
        activation: ``"none"``, ``"relu"`` (write-up 002's Siamese ``FC(12, relu)``) or
            ``"tanh"``.
        normalize: L2-normalise the code (the follow-up code's Siamese embedding).

    Example:
        >>> head = DeterministicHead(16, 4, normalize=True)
        >>> z, scale = head(torch.randn(3, 16))
        >>> scale is None, torch.allclose(z.norm(dim=-1), torch.ones(3))
        (True, True)
    """

    def __init__(
        self, in_features: int, latent_dim: int, activation: str = "none", normalize: bool = False
    ) -> None:
        super().__init__()
        acts = {"none": nn.Identity, "relu": nn.ReLU, "tanh": nn.Tanh}
        if activation not in acts:
            raise ValueError(f"activation must be one of {sorted(acts)}, got {activation!r}.")
        self.fc = nn.Linear(in_features, latent_dim)
        self.act = acts[activation]()
        self.normalize = normalize
        self.latent_dim = latent_dim

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, None]:
        z = self.act(self.fc(h))
        if self.normalize:
            z = F.normalize(z, dim=-1)
        return z, None
