"""Picklable env factories for PPO: our envs, optionally with a frozen ``EncoderTransform``."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

__all__ = ["PPOEnvFactory"]


class PPOEnvFactory:
    """``env_fn`` for :func:`~trl_staterep.rl.ppo.train_ppo` and evaluation.

    Builds ``make_env(name, pixels=True, image_size=..., **env_kwargs)`` and, with an
    ``encoder``, appends a frozen :class:`~trl_staterep.transforms.encoder.EncoderTransform`
    writing ``latent_key`` (the encoder's deterministic output: a Gaussian head's mean) after
    every reset and step.

    The factory keeps a frozen *snapshot* of the encoder, taken when it is built: every env
    it makes, in this process or in a collector's worker processes (the factory pickles with
    the snapshot), encodes with the same weights, and later changes to the module passed in
    (e.g. a fine-tuning run) reach none of them, so nothing can go stale in one process and
    not in another. The module passed in is not modified. Build a new factory to encode with
    new weights; an encoder that trains during PPO belongs in the policy
    (``make_ppo_models(..., "finetune")``), not on the env.

    Args:
        name: env name for :func:`~trl_staterep.envs.make_env` (``"KukaGrasp"``...).
        image_size: camera image side (None: the env's default).
        encoder: the encoder to encode with, frozen (module: float ``[N, C, H, W]`` in [0, 1]
            -> ``[N, d]``); the factory keeps a snapshot of it.
        pixels_key: image key.
        latent_key: latent key written by the transform.
        keep_pixels: keep the images beside the latents (frame datasets, image strips).
        encoder_device: where the transform runs the encoder (None: where it is).
        num_workers: env copies per collector (``SerialEnv``/``ParallelEnv`` when > 1).
        parallel: ``ParallelEnv`` (one process per copy) rather than a serial batched env.
        vector: the serial form (``make_env``'s ``vector``): a gymnasium ``SyncVectorEnv``
            (:class:`~trl_staterep.envs.batched.SyncVectorGymEnv`, the default: the same
            rollouts and seeds as ``SerialEnv``, faster) or TorchRL's ``SerialEnv``.
        env_kwargs: constructor arguments of the gymnasium env.

    Example:
        >>> from torch import nn
        >>> enc = nn.Sequential(nn.Flatten(), nn.Linear(3 * 16 * 16, 4))
        >>> env = PPOEnvFactory("PointMassPush", image_size=16, encoder=enc)()
        >>> env.reset()["latent"].shape
        torch.Size([4])
    """

    def __init__(
        self,
        name: str,
        *,
        image_size: int | None = None,
        encoder: nn.Module | None = None,
        pixels_key: str = "pixels",
        latent_key: str = "latent",
        keep_pixels: bool = True,
        encoder_device: str | torch.device | None = None,
        num_workers: int = 1,
        parallel: bool = False,
        vector: bool = True,
        env_kwargs: Mapping[str, Any] | None = None,
    ):
        self.name = name
        self.image_size = image_size
        # A snapshot (see the class docstring); the transforms copy it again and freeze it.
        self.encoder = None if encoder is None else copy.deepcopy(encoder).requires_grad_(False)
        self.pixels_key = pixels_key
        self.latent_key = latent_key
        self.keep_pixels = keep_pixels
        self.encoder_device = encoder_device
        self.num_workers = num_workers
        self.parallel = parallel
        self.vector = vector
        self.env_kwargs = dict(env_kwargs or {})

    def with_kwargs(self, **env_kwargs: Any) -> PPOEnvFactory:
        """A copy with more env arguments (e.g. ``is_test=True`` for the test split)."""
        new = PPOEnvFactory.__new__(PPOEnvFactory)
        new.__dict__.update(self.__dict__)
        new.env_kwargs = {**self.env_kwargs, **env_kwargs}
        return new

    def single(self) -> PPOEnvFactory:
        """A copy that makes one unbatched env: evaluation (``evaluate_policy`` steps one env)
        and spec probes, whatever ``num_workers`` the collector's envs have.

        Example:
            >>> PPOEnvFactory("PointMassPush", image_size=16, num_workers=2).single()().batch_size
            torch.Size([])
        """
        new = self.with_kwargs()
        new.num_workers, new.parallel = 1, False
        return new

    def __call__(self):
        from torchrl.envs import TransformedEnv

        from trl_staterep.envs import make_env
        from trl_staterep.transforms.encoder import EncoderTransform

        env = make_env(
            self.name,
            pixels=True,
            image_size=self.image_size,
            num_workers=self.num_workers,
            parallel=self.parallel,
            # getattr: factories pickled before the option existed
            vector=getattr(self, "vector", True),
            **self.env_kwargs,
        )
        if self.encoder is not None:
            env = TransformedEnv(
                env,
                EncoderTransform(
                    self.encoder,
                    in_keys=[self.pixels_key],
                    out_keys=[self.latent_key],
                    keep_input=self.keep_pixels,
                    device=self.encoder_device,
                ),
            )
        return env
