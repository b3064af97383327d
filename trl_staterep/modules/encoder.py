"""``StateEncoder`` / ``StateDecoder``: the family-independent wrappers, and the one TensorDict view.

A ``StateEncoder`` is a trunk (conv, ResNet, Siamese or MLP features) plus a latent head
(Gaussian or deterministic). It takes env frames (uint8 HWC) or float CHW images in
``[0, 1]`` with any number of batch dimensions, validates its input against its
``input_spec`` and, called on a tensor, returns the deterministic latent (the mean for a
Gaussian head): what transforms and policies should see. Called on a TensorDict it writes
``latent`` (and ``latent_scale``).

:class:`EncoderModule` is the one TensorDict view of any encoder, used by the PPO
fine-tuning trunk, ``EncoderTransform`` and ``LatentDistanceReward``;
:func:`encode_posterior` is the one place batch dimensions are folded for an encoder call
(the losses use it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec, Unbounded

from trl_staterep.modules.common import eval_mode, flatten_batch
from trl_staterep.modules.gaussian import GaussianHead
from trl_staterep.modules.inputs import _key_str, encoder_input, image_event_shape

_KINDS = ("image", "vector")


def _module_device(module: nn.Module) -> torch.device | None:
    for t in module.parameters():
        return t.device
    for t in module.buffers():
        return t.device
    return None


def _module_float_dtype(module: nn.Module) -> torch.dtype:
    for t in module.parameters():
        if t.dtype.is_floating_point:
            return t.dtype
    return torch.float32


def _suffix(key: NestedKey, suffix: str) -> NestedKey:
    if isinstance(key, str):
        return key + suffix
    return (*key[:-1], key[-1] + suffix)


class StateEncoder(TensorDictModuleBase):
    """An encoder: trunk + latent head, with its config and input spec; a TensorDict module.

    Built by :func:`~trl_staterep.modules.build_encoder`; rarely constructed by hand.

    It takes env frames as they come (uint8 ``[*batch, H, W, C]``) or float
    ``[*batch, C, H, W]`` in ``[0, 1]`` (state vectors: float ``[*batch, D]``), with any
    number of batch dimensions; anything else raises an error naming the expected form.

    - Called on a tensor it returns the deterministic latent (the mean for a Gaussian head):
      what transforms and policies should see.
    - Called on a TensorDict it is the TensorDict module :meth:`as_tensordict_module` gives
      with its default keys: it reads ``in_keys[0]`` (``"pixels"`` for images,
      ``"observation"`` for vectors) and writes ``"latent"`` (and ``"latent_scale"`` when
      stochastic), so it can sit in a ``TensorDictSequential`` or a policy on raw env pixels.

    Args:
        trunk: ``[N, *input_shape] -> [N, F]`` feature network.
        head: :class:`~trl_staterep.modules.GaussianHead` or
            :class:`~trl_staterep.modules.DeterministicHead` (``[N, F] -> (loc, scale|None)``).
        config: the JSON-serialisable config that rebuilds this encoder.
        input_spec: ``{"kind": "image"|"vector", "shape": [...], "dtype": "float32",
            "value_range": [0.0, 1.0] | None}``: the float form the trunk sees.

    Attributes:
        latent_dim (int): size of the code.
        stochastic (bool): whether the head is Gaussian.
        inference_memory_format (torch.memory_format): the trunk's preferred weight layout
            for frozen inference on CPU (its ``inference_memory_format``, else contiguous).

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "conv", "latent_dim": 8, "image_size": 32})
        >>> x = torch.rand(2, 5, 3, 32, 32)          # any batch dims
        >>> enc(x).shape                              # the mean
        torch.Size([2, 5, 8])
        >>> loc, scale = enc.encode(x)
        >>> z = enc.sample(x)                         # reparameterised sample
        >>> frames = torch.zeros(4, 32, 32, 3, dtype=torch.uint8)   # env pixels
        >>> td = enc(TensorDict(pixels=frames, batch_size=[4]))
        >>> td["latent"].shape, td["latent_scale"].shape
        (torch.Size([4, 8]), torch.Size([4, 8]))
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
        self.in_keys = ["pixels" if self.input_spec.get("kind") == "image" else "observation"]
        self.out_keys = ["latent", "latent_scale"] if self.stochastic else ["latent"]

    @property
    def inference_memory_format(self) -> torch.memory_format:
        return getattr(self.trunk, "inference_memory_format", torch.contiguous_format)

    def encode(
        self, x: torch.Tensor, *, key: NestedKey = "StateEncoder input"
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(loc, scale)`` of the latent, each ``[*batch, latent_dim]`` (scale None if deterministic).

        ``x`` is checked (dtype, layout, shape, range) and converted as the class docstring
        says; ``key`` names it in error messages.
        """
        x = encoder_input(x, self.input_spec, key=key, dtype=_module_float_dtype(self))
        return self._encode_checked(x)

    def _encode_checked(
        self, x: torch.Tensor, with_scale: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        # x is already in the trunk's form (float, validated): fold the batch, run, unfold.
        # with_scale=False: the mean alone (what a frozen encode keeps), so a Gaussian head's
        # scale branch is not run; loc is the same either way.
        one_batch_dim = x.ndim == self._event_dims + 1  # no reshape views (autograd nodes)
        flat, batch = (x, None) if one_batch_dim else flatten_batch(x, self._event_dims)
        h = self.trunk(flat)
        loc, scale = self.head(h) if with_scale or not self.stochastic else (self.head.loc(h), None)
        if batch is not None:
            loc = loc.reshape(*batch, self.latent_dim)
            if scale is not None:
                scale = scale.reshape(*batch, self.latent_dim)
        return loc, scale

    def forward(self, x: torch.Tensor | TensorDictBase) -> torch.Tensor | TensorDictBase:
        """The deterministic latent ``[*batch, latent_dim]`` of a tensor (a Gaussian head's
        mean), or, given a TensorDict, that TensorDict with the latent keys written."""
        if isinstance(x, TensorDictBase):
            return self.as_tensordict_module(self.in_keys[0], self.out_keys[0])(x)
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
        self, in_key: NestedKey = "pixels", out_key: NestedKey = "latent", **kwargs: Any
    ) -> EncoderModule:
        """The :class:`EncoderModule` reading ``in_key`` and writing ``out_key`` (the mean)
        and, when stochastic, ``out_key + "_scale"``.

        Example:
            >>> from tensordict import TensorDict
            >>> from trl_staterep.modules import build_encoder
            >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
            >>> mod = enc.as_tensordict_module(in_key="observation")
            >>> mod(TensorDict({"observation": torch.zeros(4, 3)}, [4]))["latent"].shape
            torch.Size([4, 2])
        """
        return EncoderModule(self, in_key, out_key, **kwargs)


def encode_posterior(
    encoder: nn.Module, x: torch.Tensor, event_ndim: int
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(loc, scale | None)`` for an input already in the trunk's form, any batch dims.

    The one place where batch dimensions are folded for an encoder call: a
    :class:`StateEncoder` folds them itself; any other module (tensor -> tensor, or with
    ``encode() -> (loc, scale)``) gets one ``[N, *event]`` call.
    """
    if isinstance(encoder, StateEncoder):
        return encoder._encode_checked(x)
    batch = x.shape[: x.ndim - event_ndim]
    flat = x.reshape(-1, *x.shape[x.ndim - event_ndim :])
    if hasattr(encoder, "encode"):
        loc, scale = encoder.encode(flat)
    else:
        loc, scale = encoder(flat), None
    if not isinstance(loc, torch.Tensor) or loc.ndim != 2 or loc.shape[0] != flat.shape[0]:
        got = list(loc.shape) if isinstance(loc, torch.Tensor) else type(loc).__name__
        raise ValueError(
            f"the encoder must map [N, *event] to [N, latent_dim]; given {list(flat.shape)} "
            f"it returned {got}"
        )
    loc = loc.reshape(*batch, loc.shape[-1])
    if scale is not None:
        scale = scale.reshape(*batch, scale.shape[-1])
    return loc, scale


class EncoderModule(TensorDictModuleBase):
    """The TensorDict view of an encoder: ``in_key`` -> ``out_key`` (and its scale).

    The one view used everywhere an encoder meets a TensorDict: the PPO fine-tuning trunk
    (:func:`~trl_staterep.rl.models.make_ppo_models`), ``EncoderTransform`` and
    ``LatentDistanceReward`` (frozen under ``no_grad``, or trainable on replay-buffer
    samples), and :meth:`StateEncoder.as_tensordict_module`.

    It reads images as uint8 ``[*batch, H, W, C]`` or float ``[*batch, C, H, W]`` in
    ``[0, 1]`` (vectors: float ``[*batch, D]``), checks them against the encoder's
    ``input_spec`` when it has one, folds every batch dimension into one encoder call and
    writes the deterministic latent (a Gaussian head's mean, never a sample) at ``out_key``
    and, for a stochastic encoder, its scale at ``scale_key``. It never changes grad mode:
    wrap it in ``torch.no_grad()`` to freeze.

    Args:
        encoder: a :class:`StateEncoder`, or any module mapping float ``[N, C, H, W]`` in
            ``[0, 1]`` (or ``[N, D]``) to ``[N, latent_dim]``.
        in_key: the observation key.
        out_key: the latent key.
        scale_key: the scale key of a stochastic encoder (default ``out_key + "_scale"``).
        input_kind: ``"image"`` or ``"vector"``; by default the encoder's
            ``input_spec["kind"]``, else ``"image"``.
        latent_dim: latent size; by default ``encoder.latent_dim``, else found from the
            first spec or output.
        freeze_batchnorm: keep the encoder's batch-norm layers in eval mode (pre-training
            statistics) from now on, even when this module is put in train mode: rollouts
            (a frame per env) and updates (minibatches) then normalise alike and rollouts
            never move the statistics.
        check_range: check float inputs for NaN and the ``[0, 1]`` range (one device sync a
            call; uint8 frames need none).
        owner: the name error messages start with.

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 16})
        >>> view = EncoderModule(enc)
        >>> td = TensorDict(pixels=torch.zeros(2, 3, 16, 16, 3, dtype=torch.uint8), batch_size=[2, 3])
        >>> view(td)["latent"].shape, view.out_keys
        (torch.Size([2, 3, 4]), ['latent', 'latent_scale'])
    """

    def __init__(
        self,
        encoder: nn.Module,
        in_key: NestedKey = "pixels",
        out_key: NestedKey = "latent",
        *,
        scale_key: NestedKey | None = None,
        input_kind: str | None = None,
        latent_dim: int | None = None,
        freeze_batchnorm: bool = False,
        check_range: bool = True,
        owner: str = "EncoderModule",
    ) -> None:
        super().__init__()
        if not isinstance(encoder, nn.Module):
            raise TypeError(
                f"{owner}: encoder must be a torch.nn.Module mapping a float tensor "
                f"[*batch, C, H, W] (or [*batch, D]) to [*batch, latent_dim], "
                f"got {type(encoder).__name__}"
            )
        if any(nn.parameter.is_lazy(p) for p in encoder.parameters()):
            raise ValueError(
                f"{owner}: the encoder has uninitialised (lazy) parameters; run one forward "
                f"pass on a dummy batch before wrapping it"
            )
        spec = getattr(encoder, "input_spec", None)
        self.input_spec = dict(spec) if isinstance(spec, Mapping) else {}
        kind = input_kind if input_kind is not None else self.input_spec.get("kind", "image")
        if kind not in _KINDS:
            raise ValueError(f"{owner}: input_kind must be one of {_KINDS}, got {kind!r}")
        if latent_dim is None:
            latent_dim = getattr(encoder, "latent_dim", None)
        if latent_dim is not None and (
            not isinstance(latent_dim, int) or isinstance(latent_dim, bool) or latent_dim < 1
        ):
            raise ValueError(f"{owner}: latent_dim must be a positive int, got {latent_dim!r}")
        self.encoder = encoder
        self.owner = owner
        self.kind = kind
        shape = self.input_spec.get("shape")
        self.expected_shape = tuple(int(s) for s in shape) if shape is not None else None
        self.latent_dim: int | None = latent_dim
        self.stochastic = bool(getattr(encoder, "stochastic", False))
        self.freeze_batchnorm = bool(freeze_batchnorm)
        self.check_range = bool(check_range)
        self.scale_key = (
            (_suffix(out_key, "_scale") if scale_key is None else scale_key)
            if self.stochastic
            else None
        )
        self.in_keys = [in_key]
        self.out_keys = [out_key] if self.scale_key is None else [out_key, self.scale_key]
        self._checked: tuple | None = None  # the last input form event_shape() passed
        if self.freeze_batchnorm:
            self._freeze_batchnorm()

    # ------------------------------------------------------------------ modes
    def _freeze_batchnorm(self) -> None:
        for m in self.encoder.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.eval()

    def train(self, mode: bool = True) -> EncoderModule:
        super().train(mode)
        if self.freeze_batchnorm:
            self._freeze_batchnorm()
        return self

    # ------------------------------------------------------------------ inputs
    @property
    def event_ndim(self) -> int:
        return 3 if self.kind == "image" else 1

    def event_shape(
        self, shape: Sequence[int], dtype: torch.dtype, key: NestedKey, batch_dims: int = 0
    ) -> tuple:
        """The event shape ((C, H, W) or (D,)) of an input or spec, checked against the
        encoder's ``input_spec``; ``batch_dims`` leading dims of ``shape`` are known to be
        batch dims (an env's ``batch_size``), which makes the errors more precise."""
        if self.kind == "image":
            try:
                channels = None if self.expected_shape is None else self.expected_shape[0]
                event = image_event_shape(
                    shape, dtype, key=key, channels=channels, batch_dims=batch_dims
                )
            except (TypeError, ValueError) as err:
                raise type(err)(f"{self.owner}: {err}") from None
        else:
            if not dtype.is_floating_point:
                raise TypeError(
                    f"{self.owner}: vector input {_key_str(key)} must be a floating tensor "
                    f"[*batch, D], got dtype {dtype}"
                )
            if len(shape) < 1:
                raise ValueError(
                    f"{self.owner}: vector input {_key_str(key)} must have shape [*batch, D], "
                    f"got a scalar"
                )
            event = (int(shape[-1]),)
        if self.expected_shape is not None and event != self.expected_shape:
            layout = "(C, H, W)" if self.kind == "image" else "(D,)"
            hint = ""
            if self.kind == "image" and event[0] == self.expected_shape[0]:
                # Only the size differs: say how to fix it. TorchRL's own Resize needs
                # torchvision, which is often missing beside a CPU-only torch.
                h, w = self.expected_shape[1:]
                hint = (
                    f"; resize the frames before the encoder with "
                    f"trl_staterep.transforms.Resize({w}, {h}) (torchvision-free), or use an "
                    f"encoder built for {event[1]}x{event[2]} images"
                )
            raise ValueError(
                f"{self.owner}: the encoder expects {self.kind} input {layout} = "
                f"{self.expected_shape} (its input_spec), but {_key_str(key)} has {layout} = "
                f"{event} (a {dtype} tensor/spec of shape {list(shape)}){hint}"
            )
        return event

    def prepare(self, value: Any, key: NestedKey | None = None) -> torch.Tensor:
        """``value`` checked and converted to the encoder's input form, on its device."""
        key = self.in_keys[0] if key is None else key
        if not isinstance(value, torch.Tensor):
            raise TypeError(
                f"{self.owner}: {_key_str(key)} must be a torch.Tensor, got {type(value).__name__}"
            )
        # The event-shape check depends on nothing else, so it runs once per input form.
        checked = (value.shape, value.dtype, key, self.kind, self.expected_shape)
        if checked != self._checked:
            self.event_shape(value.shape, value.dtype, key)
            self._checked = checked
        device = _module_device(self.encoder)
        if device is not None and value.device != device:
            value = value.to(device, non_blocking=True)
        try:
            return encoder_input(
                value,
                # the shape was checked above; the spec also says how many channels to take
                None if self.expected_shape is None else {"shape": self.expected_shape},
                key=key,
                kind=self.kind,
                dtype=_module_float_dtype(self.encoder),
                check_range=self.check_range,
            )
        except ValueError as err:
            raise ValueError(f"{self.owner}: {err}") from None

    # ------------------------------------------------------------------ encoding
    def posterior(
        self, value: Any, key: NestedKey | None = None, *, with_scale: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(loc, scale | None)``, each float32 ``[*batch, latent_dim]`` on ``value``'s device.

        ``with_scale=False``: the mean alone, ``(loc, None)``; a :class:`StateEncoder`'s
        Gaussian head then skips its scale branch (the same ``loc``, bit for bit).
        """
        x = self.prepare(value, key)
        try:
            if not with_scale and isinstance(self.encoder, StateEncoder):
                loc, scale = self.encoder._encode_checked(x, with_scale=False)
            else:
                loc, scale = encode_posterior(self.encoder, x, self.event_ndim)
                if not with_scale:
                    scale = None
        except ValueError as err:
            if "[N, latent_dim]" not in str(err):
                raise
            raise ValueError(f"{self.owner}: {err}") from None
        if self.latent_dim is not None and loc.shape[-1] != self.latent_dim:
            raise ValueError(
                f"{self.owner}: the encoder returned latents of size {loc.shape[-1]}, "
                f"but latent_dim is {self.latent_dim}"
            )
        out = []
        for t in (loc, scale):
            if t is not None:
                if t.dtype != torch.float32:
                    t = t.float()
                if isinstance(value, torch.Tensor) and t.device != value.device:
                    t = t.to(value.device, non_blocking=True)
            out.append(t)
        return out[0], out[1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        in_key = self.in_keys[0]
        value = tensordict.get(in_key, None)
        if value is None:
            raise KeyError(
                f"{self.owner}: key {_key_str(in_key)} not found in the tensordict "
                f"(keys: {sorted(map(str, tensordict.keys(True, True)))})"
            )
        loc, scale = self.posterior(value, in_key)
        tensordict.set(self.out_keys[0], loc)
        if self.scale_key is not None:
            if scale is None:
                raise ValueError(
                    f"{self.owner}: the encoder declares stochastic=True but encode() gave no scale"
                )
            tensordict.set(self.scale_key, scale)
        return tensordict

    # ------------------------------------------------------------------ specs
    def infer_latent_dim(self, spec: TensorSpec, key: NestedKey) -> int:
        """``latent_dim`` from the encoder, else from one dummy forward in eval mode."""
        if self.latent_dim is None:
            batch_ndim = len(spec.shape) - self.event_ndim
            dummy = spec.zero()[(0,) * batch_ndim]
            # eval so the dummy input never updates batch-norm statistics; each submodule
            # gets its own mode back (a frozen batch norm stays frozen)
            with eval_mode(self.encoder), torch.no_grad():
                try:
                    loc, _ = self.posterior(dummy, key)
                except RuntimeError as err:
                    # an encoder without an input_spec meets the env's frames here first;
                    # torch's own message names neither the key nor the frames
                    fed = self.prepare(dummy, key)
                    raise ValueError(
                        f"{self.owner}: the encoder failed on {_key_str(key)} (a "
                        f"{spec.dtype} spec of shape {list(spec.shape)}, fed to the encoder "
                        f"as {fed.dtype} [N, {', '.join(map(str, fed.shape))}]): {err}. Is it "
                        "built for inputs of this size and layout?"
                    ) from err
            self.latent_dim = int(loc.shape[-1])
        return self.latent_dim

    def latent_spec(self, spec: TensorSpec, key: NestedKey, batch_dims: int = 0) -> Unbounded:
        """The float32 ``[*batch, latent_dim]`` spec of the encoding of ``spec`` (whose first
        ``batch_dims`` dims are known to be batch dims, see :meth:`event_shape`)."""
        self.event_shape(spec.shape, spec.dtype, key, batch_dims)
        batch = spec.shape[: len(spec.shape) - self.event_ndim]
        dim = self.infer_latent_dim(spec, key)
        return Unbounded(shape=(*batch, dim), dtype=torch.float32, device=spec.device)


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
