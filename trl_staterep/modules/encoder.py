"""``StateEncoder`` / ``StateDecoder``: the family-independent wrappers, and their TensorDict view.

A ``StateEncoder`` is a trunk (conv, ResNet, Siamese or MLP features) plus a latent head
(Gaussian or deterministic). It takes any number of batch dimensions, validates its input
against its ``input_spec`` and, called as a function, returns the deterministic latent (the
mean for a Gaussian head): what transforms and policies should see.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from trl_staterep.modules.common import flatten_batch
from trl_staterep.modules.gaussian import GaussianHead


def check_input(x: Any, spec: Mapping[str, Any], name: str = "x") -> None:
    """Raises a clear error unless ``x`` is a float tensor of shape ``[*batch, *spec["shape"]]``.

    Args:
        x: the tensor to check.
        spec: an ``input_spec`` dict (``kind``, ``shape``, ...).
        name: how to call the input in the message (a tensordict key, an argument name).

    Raises:
        TypeError: not a tensor, or not floating point.
        ValueError: wrong trailing shape.
    """
    shape = tuple(spec["shape"])
    if not isinstance(x, torch.Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor of shape [*batch, {', '.join(map(str, shape))}], "
            f"got {type(x).__name__}."
        )
    if not x.is_floating_point():
        hint = ""
        if spec.get("kind") == "image":
            hint = (
                " Images must be float CHW in [0, 1]: convert uint8 HWC pixels with "
                "x.permute(..., 2, 0, 1).float() / 255 (or torchrl's ToTensorImage / EncoderTransform)."
            )
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}.{hint}")
    n = len(shape)
    if x.ndim < n or tuple(x.shape[x.ndim - n :]) != shape:
        hint = ""
        if (
            spec.get("kind") == "image"
            and x.ndim >= 3
            and tuple(x.shape[-3:]) == (shape[1], shape[2], shape[0])
        ):
            hint = " It looks like HWC: images must be channels-first (CHW)."
        raise ValueError(
            f"{name} must have shape [*batch, {', '.join(map(str, shape))}] "
            f"({spec.get('kind', 'input')}), got {list(x.shape)}.{hint}"
        )


class StateEncoder(nn.Module):
    """An encoder: trunk + latent head, with its config and input spec.

    Built by :func:`~trl_staterep.modules.build_encoder`; rarely constructed by hand.

    Args:
        trunk: ``[N, *input_shape] -> [N, F]`` feature network.
        head: :class:`~trl_staterep.modules.GaussianHead` or
            :class:`~trl_staterep.modules.DeterministicHead` (``[N, F] -> (loc, scale|None)``).
        config: the JSON-serialisable config that rebuilds this encoder.
        input_spec: ``{"kind": "image"|"vector", "shape": [...], "dtype": "float32",
            "value_range": [0.0, 1.0] | None}``.

    Attributes:
        latent_dim (int): size of the code.
        stochastic (bool): whether the head is Gaussian.
        inference_memory_format (torch.memory_format): the trunk's preferred weight layout
            for frozen inference on CPU (its ``inference_memory_format``, else contiguous).

    Example:
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "conv", "latent_dim": 8, "image_size": 32})
        >>> x = torch.rand(2, 5, 3, 32, 32)          # any batch dims
        >>> enc(x).shape                              # the mean
        torch.Size([2, 5, 8])
        >>> loc, scale = enc.encode(x)
        >>> z = enc.sample(x)                         # reparameterised sample
    """

    def __init__(
        self,
        trunk: nn.Module,
        head: nn.Module,
        config: Mapping[str, Any],
        input_spec: Mapping[str, Any],
    ) -> None:
        super().__init__()
        self.trunk = trunk
        self.head = head
        self.config = dict(config)
        self.input_spec = dict(input_spec)
        self.latent_dim = int(head.latent_dim)
        self.stochastic = isinstance(head, GaussianHead)
        self._event_dims = len(self.input_spec["shape"])

    @property
    def inference_memory_format(self) -> torch.memory_format:
        return getattr(self.trunk, "inference_memory_format", torch.contiguous_format)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(loc, scale)`` of the latent, each ``[*batch, latent_dim]`` (scale None if deterministic)."""
        check_input(x, self.input_spec, "StateEncoder input")
        flat, batch = flatten_batch(x, self._event_dims)
        loc, scale = self.head(self.trunk(flat))
        loc = loc.reshape(*batch, self.latent_dim)
        if scale is not None:
            scale = scale.reshape(*batch, self.latent_dim)
        return loc, scale

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The deterministic latent ``[*batch, latent_dim]`` (the mean of a Gaussian head)."""
        return self.encode(x)[0]

    def sample(self, x: torch.Tensor) -> torch.Tensor:
        """A reparameterised sample of the latent (the code itself when deterministic)."""
        loc, scale = self.encode(x)
        return loc if scale is None else GaussianHead.sample(loc, scale)

    def distribution(self, x: torch.Tensor) -> torch.distributions.Distribution:
        """``Independent(Normal(loc, scale), 1)`` over the latent (stochastic encoders only)."""
        loc, scale = self.encode(x)
        if scale is None:
            raise ValueError("distribution() needs a stochastic encoder (config stochastic=True).")
        return torch.distributions.Independent(torch.distributions.Normal(loc, scale), 1)

    def as_tensordict_module(
        self, in_key: NestedKey = "pixels", out_prefix: str = "latent"
    ) -> LatentModule:
        """A TensorDict module reading ``in_key`` and writing the latent keys.

        Writes ``{out_prefix}_loc``, ``{out_prefix}_scale`` (zeros for a deterministic
        encoder), ``{out_prefix}_sample`` (always a reparameterised sample) and
        ``out_prefix`` itself, which is the sample only under
        ``set_exploration_type(ExplorationType.RANDOM)`` *and* in train mode, and the mean
        otherwise.

        Example:
            >>> from tensordict import TensorDict
            >>> from trl_staterep.modules import build_encoder
            >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
            >>> mod = enc.as_tensordict_module(in_key="observation")
            >>> td = mod(TensorDict({"observation": torch.zeros(4, 3)}, [4]))
            >>> bool((td["latent"] == td["latent_loc"]).all())
            True
        """
        return LatentModule(self, in_key=in_key, out_prefix=out_prefix)


class LatentModule(TensorDictModuleBase):
    """TensorDict view of a :class:`StateEncoder` (see :meth:`StateEncoder.as_tensordict_module`).

    The mean is the latent unless sampling is asked for twice over: exploration type
    RANDOM *and* ``encoder.training``. TorchRL collectors run with RANDOM exploration, so
    the second condition keeps a frozen (eval-mode) encoder from feeding noisy samples to a
    policy, write-up 001's defect.

    Args:
        encoder: the encoder.
        in_key: key of the observation.
        out_prefix: prefix of the written keys.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
        >>> mod = LatentModule(enc, in_key="observation")
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     td = mod(TensorDict({"observation": torch.zeros(4, 3)}, [4]))
        >>> bool((td["latent"] == td["latent_sample"]).all())
        True
    """

    def __init__(
        self, encoder: StateEncoder, in_key: NestedKey = "pixels", out_prefix: str = "latent"
    ) -> None:
        super().__init__()
        if not isinstance(out_prefix, str) or not out_prefix:
            raise ValueError(f"out_prefix must be a non-empty str, got {out_prefix!r}.")
        self.encoder = encoder
        self.in_keys = [in_key]
        self.out_keys = [
            f"{out_prefix}_loc",
            f"{out_prefix}_scale",
            f"{out_prefix}_sample",
            out_prefix,
        ]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.in_keys[0], None)
        if x is None:
            raise KeyError(
                f"LatentModule: key {self.in_keys[0]!r} not found in the tensordict "
                f"(keys: {list(tensordict.keys())})."
            )
        loc, scale = self.encoder.encode(x)
        if scale is None:
            sample, scale = loc, torch.zeros_like(loc)
        else:
            sample = GaussianHead.sample(loc, scale)
        use_sample = exploration_type() == ExplorationType.RANDOM and self.encoder.training
        loc_key, scale_key, sample_key, latent_key = self.out_keys
        tensordict.set(loc_key, loc)
        tensordict.set(scale_key, scale)
        tensordict.set(sample_key, sample)
        tensordict.set(latent_key, sample if use_sample else loc)
        return tensordict


class StateDecoder(nn.Module):
    """A decoder: ``[*batch, latent_dim]`` -> ``[*batch, *output_shape]`` raw outputs.

    Built by :func:`~trl_staterep.modules.build_decoder`.

    Args:
        net: the decoding network (handles any batch dims).
        config: the config that rebuilds it.
        output_spec: like an encoder's ``input_spec``: what the decoder reconstructs.
        output_type: ``"logits"`` (Bernoulli likelihood: data = sigmoid(output)) or
            ``"mean"`` (Gaussian likelihood: data = output).

    Example:
        >>> from trl_staterep.modules import build_decoder
        >>> dec = build_decoder({"family": "conv", "latent_dim": 8, "image_size": 32})
        >>> dec(torch.zeros(4, 8)).shape, dec.output_type
        (torch.Size([4, 3, 32, 32]), 'logits')
        >>> img = dec.reconstruct(torch.zeros(4, 8))    # sigmoid applied: in [0, 1]
    """

    def __init__(
        self,
        net: nn.Module,
        config: Mapping[str, Any],
        output_spec: Mapping[str, Any],
        output_type: str,
        latent_dim: int,
    ) -> None:
        super().__init__()
        if output_type not in ("logits", "mean"):
            raise ValueError(f"output_type must be 'logits' or 'mean', got {output_type!r}.")
        self.net = net
        self.config = dict(config)
        self.output_spec = dict(output_spec)
        self.output_type = output_type
        self.latent_dim = int(latent_dim)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        if (
            not isinstance(z, torch.Tensor)
            or not z.is_floating_point()
            or z.ndim < 1
            or z.shape[-1] != self.latent_dim
        ):
            got = list(z.shape) if isinstance(z, torch.Tensor) else type(z).__name__
            raise ValueError(
                f"StateDecoder input must be a float tensor [*batch, {self.latent_dim}], got {got}."
            )
        return self.net(z)

    def reconstruct(self, z: torch.Tensor) -> torch.Tensor:
        """The reconstruction in data space: ``sigmoid`` of logits, or the mean itself."""
        out = self(z)
        return torch.sigmoid(out) if self.output_type == "logits" else out
