"""Planning in latent space: interpolation plans (write-up 000)."""

from trl_staterep.planning.interpolation import (
    decode_path,
    interpolate,
    interpolate_at,
    lerp,
    slerp,
)

__all__ = ["decode_path", "interpolate", "interpolate_at", "lerp", "slerp"]
