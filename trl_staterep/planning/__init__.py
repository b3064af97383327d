"""Planning in latent space: interpolation plans (write-up 000) and the Latent Space Roadmap
(write-up 002)."""

from trl_staterep.planning.interpolation import (
    decode_path,
    interpolate,
    interpolate_at,
    lerp,
    slerp,
)
from trl_staterep.planning.roadmap import INVERSE_ACTIONS, LatentSpaceRoadmap, RoadmapPlan

__all__ = [
    "INVERSE_ACTIONS",
    "LatentSpaceRoadmap",
    "RoadmapPlan",
    "decode_path",
    "interpolate",
    "interpolate_at",
    "lerp",
    "slerp",
]
