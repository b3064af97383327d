"""Representation losses as TorchRL ``LossModule``s, and their schedules.

:class:`VAELoss` (AE through beta-VAE), :class:`LinearisedVAELoss` (write-up 000),
:class:`ActionContrastiveLoss` (VAE-A, write-up 002), :class:`ContrastiveLoss` (Siamese).
Each returns ``loss_*`` terms to sum plus diagnostics, and samples latents itself where the
method needs samples (TorchRL losses are deterministic by default).

Each loss file registers its family (name, accepted options, the batches it trains on, how
it is built from a ``model`` config node) in :mod:`trl_staterep.objectives.registry`;
importing this package imports them all. Adding a loss is one file calling
:func:`register_loss_family` (see the registry's docstring).
"""

from trl_staterep.objectives.action import ActionContrastiveLoss, estimate_margin, latent_distance
from trl_staterep.objectives.common import (
    ReconstructionTerm,
    RepresentationLoss,
    check_finite,
    gaussian_kl,
)
from trl_staterep.objectives.contrastive import ContrastiveLoss
from trl_staterep.objectives.linearised import LinearisedVAELoss
from trl_staterep.objectives.registry import (
    LossFamily,
    LossRequest,
    loss_family,
    loss_family_names,
    register_loss_family,
    unregister_loss_family,
)
from trl_staterep.objectives.schedules import (
    ConstantSchedule,
    CyclicSchedule,
    LinearSchedule,
    Schedule,
    check_fits_training,
    fit_to_training,
    make_schedule,
)
from trl_staterep.objectives.ssim import RandomFeatureNet, ssim
from trl_staterep.objectives.vae import VAELoss

__all__ = [
    "ActionContrastiveLoss",
    "ConstantSchedule",
    "ContrastiveLoss",
    "CyclicSchedule",
    "LinearSchedule",
    "LinearisedVAELoss",
    "LossFamily",
    "LossRequest",
    "RandomFeatureNet",
    "ReconstructionTerm",
    "RepresentationLoss",
    "Schedule",
    "VAELoss",
    "check_finite",
    "estimate_margin",
    "gaussian_kl",
    "latent_distance",
    "loss_family",
    "loss_family_names",
    "check_fits_training",
    "fit_to_training",
    "make_schedule",
    "register_loss_family",
    "ssim",
    "unregister_loss_family",
]
