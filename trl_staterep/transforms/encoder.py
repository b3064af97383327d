"""``EncoderTransform``: run a state encoder on observations inside TorchRL pipelines."""

from __future__ import annotations

import contextlib
import copy
import os
import sys
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from trl_staterep.modules.encoder import EncoderModule, _module_device
from trl_staterep.modules.inputs import _key_str
from trl_staterep.transforms.image import check_found_somewhere
from trl_staterep.validation import check_device

__all__ = ["EncoderTransform"]


class _EncoderCaller:
    """The encoder transforms' handle on the one view, :class:`~trl_staterep.modules.EncoderModule`.

    Not a module: the owning transform registers the encoder itself, so it is moved, saved and
    pickled with the transform (and its ``state_dict`` keys stay ``encoder.*``). Adds the
    grad switch: frozen encoders run under ``torch.no_grad()``.
    """

    def __init__(
        self,
        encoder: nn.Module,
        owner: str,
        input_kind: str | None = None,
        latent_dim: int | None = None,
    ):
        self.view = EncoderModule(
            encoder, input_kind=input_kind, latent_dim=latent_dim, owner=owner
        )

    @property
    def latent_dim(self) -> int | None:
        return self.view.latent_dim

    @property
    def kind(self) -> str:
        return self.view.kind

    @property
    def event_ndim(self) -> int:
        return self.view.event_ndim

    def _bind(self, encoder: nn.Module) -> EncoderModule:
        if self.view.encoder is not encoder:
            self.view.encoder = encoder
        return self.view

    def event_shape(
        self, shape: Sequence[int], dtype: torch.dtype, key: NestedKey, batch_dims: int = 0
    ) -> tuple:
        """The input's event shape in the encoder's layout ((C, H, W) or (D,)), validated."""
        return self.view.event_shape(shape, dtype, key, batch_dims)

    def encode(self, encoder: nn.Module, value: Any, key: NestedKey, *, grad: bool) -> torch.Tensor:
        """Encode ``value`` (any batch shape) with one encoder call; returns [*batch, D]."""
        view = self._bind(encoder)
        with contextlib.nullcontext() if grad else torch.no_grad():
            return view.posterior(value, key, with_scale=False)[0]

    def latent_spec(
        self, encoder: nn.Module, spec: TensorSpec, key: NestedKey, batch_dims: int = 0
    ) -> Unbounded:
        """The float32 ``[*batch, latent_dim]`` spec of the encoding of ``spec``."""
        return self._bind(encoder).latent_spec(spec, key, batch_dims)


# TorchRL's worker entry points: a ParallelEnv worker builds its env inside the first two, a
# multi-process collector inside the last. Any other child process (a sweep launcher's job,
# a multiprocessing.Pool task) runs its own trainer, where a trainable transform is right.
_TORCHRL_WORKER_FUNCTIONS = frozenset(
    {"_run_worker_pipe_shared_mem", "_run_worker_pipe_direct", "_main_async_collector_impl"}
)


def _in_worker_process() -> bool:
    """Whether this call runs inside a TorchRL env or collector worker process."""
    import multiprocessing

    if multiprocessing.parent_process() is None:
        return False
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name in _TORCHRL_WORKER_FUNCTIONS and str(
            frame.f_globals.get("__name__", "")
        ).startswith("torchrl."):
            return True
        frame = frame.f_back
    return False


class EncoderTransform(Transform):
    """Encode observations (images or state vectors) into latents with any ``nn.Module``.

    One object serves environments, collectors and replay buffers:

    - in a ``TransformedEnv`` it encodes after every ``reset`` (so the first observation of
      each episode has a latent) and every ``step``, and registers a float32
      ``[*batch, latent_dim]`` ``Unbounded`` spec per output key;
    - called on a tensordict (``transform(td)``, or by a replay buffer on ``sample``) it
      encodes the root entries and, when present, the ``("next", ...)`` entries;
    - as a write-time replay-buffer transform
      (``rb.append_transform(EncoderTransform(...), invert=True)``, TorchRL's way to run a
      transform's forward at ``extend`` instead of at ``sample``) it encodes the same
      entries, root and ``"next"``, before they are stored (and with ``keep_input=False``
      stores no frames). A replay-buffer transform appended without ``invert=True`` runs at
      ``sample`` only: like any TorchRL transform without ``in_keys_inv``, its inverse
      (run at ``extend``) leaves the data as it is.

    Encoding goes through the package's one TensorDict view of an encoder,
    :class:`~trl_staterep.modules.EncoderModule` (the latent is the deterministic output, a
    Gaussian head's mean). Images may be uint8 ``[*batch, H, W, C]`` (converted to float CHW
    in ``[0, 1]``) or float ``[*batch, C, H, W]`` in ``[0, 1]``; all batch dimensions are
    flattened into one encoder call. Vectors (``input_kind="vector"`` or an encoder whose
    ``input_spec["kind"]`` is ``"vector"``) are float ``[*batch, D]``. Anything else raises
    an error naming the key and the expected shape and dtype.

    Gradients, train/eval mode and ownership:

    - ``trainable=False`` (default): the transform encodes with **its own frozen copy** of the
      encoder (``transform.encoder``): ``requires_grad_(False)``, eval mode, encoding under
      ``torch.no_grad()``. The module passed in is never changed (its flags, mode and weight
      layout stay as they were, so it can still be trained elsewhere), and later updates to
      it do not reach the copy. ``train()`` on the transform (or on its env / replay buffer)
      keeps the copy in eval mode.
    - ``trainable=True``: the transform uses the module itself and encoding runs with
      autograd on, so latents computed on replay-buffer samples carry gradients to the
      encoder. The transform then **never changes the encoder's train/eval mode**: a replay
      buffer calls ``transform.eval()`` when it is built, and letting that switch
      batch-norm/dropout off behind the trainer's back would be a silent change. Whoever
      trains the encoder sets its mode (``encoder.train()`` / ``.eval()``). Collectors roll
      out under ``no_grad``, so latents written during collection are detached either way.
      A trainable transform must live in the trainer's process: attached to an env in a
      worker process (inside a ``ParallelEnv`` or a multi-process collector) it would
      encode with a copy that the trainer's updates never reach (``update_policy_weights_``
      does not sync env transforms), so that raises a ``RuntimeError``. Put it on the
      replay buffer, or on the env in the main process
      (``TransformedEnv(ParallelEnv(...), EncoderTransform(...))``).

    Device: with ``device=None`` the encoder stays where it is; inputs are moved to the
    encoder's device and latents back to the input's device. ``device=...`` (or
    ``transform.to(device)``) moves the encoder (the frozen copy, or the trainable module).

    Weight layout: a frozen copy on CPU gets its 4-D weights in the layout it declares
    fastest for inference (``encoder.inference_memory_format``: channels-last for the
    ``conv`` family, see :class:`~trl_staterep.modules.conv.ConvEncoder`; contiguous
    otherwise). Only the layout changes, not the values or the ``state_dict``;
    ``memory_format=`` picks one by hand.

    Checks: the in_keys, the image layout and the encoder's ``input_spec`` shape are checked
    against the env's observation spec as soon as the transform is attached to an env
    (``TransformedEnv(env, transform)`` or ``env.append_transform``), not at the first
    rollout.

    Args:
        encoder: module mapping float ``[N, C, H, W]`` in ``[0, 1]`` (or ``[N, D]``) to
            ``[N, latent_dim]``; e.g. a ``trl_staterep.modules`` ``StateEncoder``.
        in_keys: observation keys to encode; ``["pixels"]`` by default.
        out_keys: latent keys, one per in_key; ``["latent"]`` by default.
        trainable: let gradients reach the encoder (see above).
        keep_input: keep the input entries (and their specs); ``False`` removes them.
        device: move the encoder to this device.
        input_kind: ``"image"`` or ``"vector"``; by default the encoder's
            ``input_spec["kind"]``, else ``"image"``.
        latent_dim: latent size; by default ``encoder.latent_dim``, else found with one
            dummy forward when the specs are built.
        memory_format: weight layout for a frozen encoder (see above); ``None``: the
            encoder's ``inference_memory_format`` on CPU, else unchanged.

    Example:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> encoder = nn.Sequential(nn.Flatten(), nn.Linear(3 * 8 * 8, 4))
        >>> t = EncoderTransform(encoder)
        >>> td = TensorDict(pixels=torch.zeros(2, 5, 8, 8, 3, dtype=torch.uint8), batch_size=[2, 5])
        >>> t(td)["latent"].shape
        torch.Size([2, 5, 4])
    """

    def __init__(
        self,
        encoder: nn.Module,
        in_keys: Sequence[NestedKey] | NestedKey | None = None,
        out_keys: Sequence[NestedKey] | NestedKey | None = None,
        *,
        trainable: bool = False,
        keep_input: bool = True,
        device: torch.device | str | None = None,
        input_kind: str | None = None,
        latent_dim: int | None = None,
        memory_format: torch.memory_format | None = None,
    ):
        in_keys = ["pixels"] if in_keys is None else in_keys
        out_keys = ["latent"] if out_keys is None else out_keys
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        if len(self.in_keys) != len(self.out_keys) or not self.in_keys:
            raise ValueError(
                f"EncoderTransform: in_keys and out_keys must be non-empty and of equal length, "
                f"got in_keys={self.in_keys}, out_keys={self.out_keys}"
            )
        if len(set(self.out_keys)) != len(self.out_keys):
            raise ValueError(f"EncoderTransform: out_keys must be distinct, got {self.out_keys}")
        if not isinstance(trainable, bool) or not isinstance(keep_input, bool):
            raise TypeError(
                f"EncoderTransform: trainable and keep_input must be bools, got "
                f"trainable={trainable!r}, keep_input={keep_input!r}"
            )
        if not isinstance(encoder, nn.Module):
            _EncoderCaller(encoder, "EncoderTransform")  # raises the TypeError naming the form
        if device is not None:
            device = check_device("device", device, owner="EncoderTransform")
        if not trainable:
            if (
                memory_format is None
                and _module_device(encoder) == torch.device("cpu")
                and (device is None or torch.device(device) == torch.device("cpu"))
            ):
                memory_format = getattr(encoder, "inference_memory_format", None)
            # The frozen transform owns a copy: freezing, eval mode and the weight layout
            # must not change a module its caller may still train.
            encoder = copy.deepcopy(encoder)
        elif memory_format is not None:
            raise ValueError(
                "EncoderTransform: memory_format applies to a frozen encoder; a trainable one "
                "keeps the layout its trainer chose"
            )
        self._caller = _EncoderCaller(encoder, "EncoderTransform", input_kind, latent_dim)
        self.trainable = trainable
        self.keep_input = keep_input
        if device is not None:
            encoder = encoder.to(device)
        self.encoder = encoder
        if not trainable:
            self.encoder.requires_grad_(False)
            self.encoder.eval()
            if memory_format is not None:
                # Module.to only re-lays 4-D (and 5-D) tensors: the conv weights.
                self.encoder.to(memory_format=memory_format)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        *,
        expected_config: dict | None = None,
        map_location: str | torch.device = "cpu",
        **kwargs: Any,
    ) -> EncoderTransform:
        """Build the transform from an encoder checkpoint written by ``save_encoder``.

        The checkpoint's ``input_spec`` is checked against the env's observation spec when
        the transform is attached (a mismatch raises a ``ValueError`` saying what differs).

        Args:
            path: checkpoint file, or a run folder holding ``encoder.pt`` or
                ``encoder/encoder.pt``.
            expected_config: forwarded to ``trl_staterep.modules.load_encoder``, which raises
                if the file's config differs.
            map_location: where to load the weights.
            **kwargs: forwarded to ``EncoderTransform`` (``in_keys``, ``trainable``, ...).

        Example:
            >>> import tempfile
            >>> from trl_staterep.modules.builder import build_encoder
            >>> from trl_staterep.modules.checkpoint import save_encoder
            >>> enc = build_encoder({"family": "conv", "latent_dim": 8, "image_size": 32})
            >>> path = save_encoder(tempfile.mkdtemp() + "/enc.pt", enc)
            >>> EncoderTransform.from_checkpoint(path, out_keys=["z"]).latent_dim
            8
        """
        from trl_staterep.modules.checkpoint import load_encoder

        encoder = load_encoder(path, expected_config=expected_config, map_location=map_location)
        return cls(encoder, **kwargs)

    # ------------------------------------------------------------------ properties
    @property
    def latent_dim(self) -> int | None:
        """Latent size (``None`` until known from the encoder or from the specs)."""
        return self._caller.latent_dim

    @property
    def input_kind(self) -> str:
        """``"image"`` or ``"vector"``."""
        return self._caller.kind

    def train(self, mode: bool = True) -> EncoderTransform:
        """Set the transform's mode; a frozen encoder stays in eval mode, a trainable one
        keeps whatever mode its trainer gave it (see the class docstring)."""
        self.training = mode
        if not self.trainable:
            self.encoder.eval()
        return self

    # ------------------------------------------------------------------ encoding
    def encode(self, value: torch.Tensor, key: NestedKey = "pixels") -> torch.Tensor:
        """Encode one tensor of any batch shape; ``key`` is only used in error messages.

        Example:
            >>> import torch
            >>> from torch import nn
            >>> t = EncoderTransform(nn.Linear(3, 2), input_kind="vector")
            >>> t.encode(torch.zeros(4, 7, 3)).shape
            torch.Size([4, 7, 2])
        """
        return self._caller.encode(self.encoder, value, key, grad=self.trainable)

    def _encode_td(
        self, tensordict: TensorDictBase, strict: bool, prefix: tuple[str, ...] = ()
    ) -> list[NestedKey]:
        # prefix: where ``tensordict`` sits in the caller's one (("next",) for the sub-td of
        # a replay-buffer sample), so an error names the entry the user holds.
        found = []
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            value = tensordict.get(in_key, None)
            if value is None:
                if strict and not self.missing_tolerance:
                    raise KeyError(
                        f"EncoderTransform: key {_key_str(in_key)} not found in the tensordict "
                        f"(keys: {sorted(map(str, tensordict.keys(True, True)))})"
                    )
                continue
            shown = unravel_key((*prefix, in_key)) if prefix else in_key
            try:
                encoded = self.encode(value, shown)
            except ValueError:
                # The per-value check cannot tell a batch dim from a channel dim; the
                # tensordict's batch_size can ([B, H, W] grey frames are not "CHW").
                if tensordict.batch_dims and isinstance(value, torch.Tensor):
                    self._caller.event_shape(value.shape, value.dtype, shown, tensordict.batch_dims)
                raise
            tensordict.set(out_key, encoded)
            found.append(in_key)
        if not self.keep_input:
            for in_key in found:
                if in_key not in self.out_keys:
                    del tensordict[in_key]
        return found

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if isinstance(next_tensordict.get("next", None), TensorDictBase):
            # Not an env's new observation (that never holds a "next" entry) but a
            # transition: TorchRL's write-time replay-buffer path
            # (rb.append_transform(t, invert=True)) reaches _call, and must encode what
            # forward encodes at sample time, "next" included.
            return self.forward(next_tensordict)
        self._encode_td(next_tensordict, strict=True)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        # TorchRL's default _reset leaves the reset observation untransformed.
        return self._call(tensordict_reset)

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Encode the root entries and the ``("next", ...)`` ones (replay-buffer samples).

        Each in_key must be found at the root or under ``"next"``.
        """
        found = set(self._encode_td(tensordict, strict=False))
        nxt = tensordict.get("next", None)
        if isinstance(nxt, TensorDictBase):
            found.update(self._encode_td(nxt, strict=False, prefix=("next",)))
        check_found_somewhere(self, found, tensordict)
        return tensordict

    # ------------------------------------------------------------------ attaching
    def set_container(self, container) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is None:
            return
        if self.trainable and _in_worker_process():
            raise RuntimeError(
                "EncoderTransform(trainable=True) is attached to an env in a worker process "
                "(a ParallelEnv or multi-process collector worker): it would encode with a "
                "copy of the encoder that the trainer's updates never reach. Put the "
                "transform on the replay buffer, or on the env in the main process "
                "(TransformedEnv(ParallelEnv(...), EncoderTransform(...))), or make it frozen."
            )
        # The key, layout and size checks, now rather than at the first rollout.
        self._check_specs(parent.output_spec["full_observation_spec"].clone())

    def _check_specs(self, observation_spec: Composite) -> None:
        keys = set(observation_spec.keys(True, True))
        for in_key in self.in_keys:
            if in_key not in keys:
                raise KeyError(
                    f"EncoderTransform: key {_key_str(in_key)} is not in the env's observation "
                    f"spec (keys: {sorted(map(str, keys))})"
                )
        # the env's batch dims lead every spec: they are never the image's channel dim
        batch_dims = len(observation_spec.shape)
        for in_key in self.in_keys:
            self._caller.latent_spec(self.encoder, observation_spec[in_key], in_key, batch_dims)

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        keys = set(observation_spec.keys(True, True))
        for in_key in self.in_keys:
            if in_key not in keys:
                raise KeyError(
                    f"EncoderTransform: key {_key_str(in_key)} is not in the env's observation "
                    f"spec (keys: {sorted(map(str, keys))})"
                )
        batch_dims = len(observation_spec.shape)  # the env's batch dims
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            observation_spec[out_key] = self._caller.latent_spec(
                self.encoder, observation_spec[in_key], in_key, batch_dims
            )
        if not self.keep_input:
            for in_key in self.in_keys:
                if in_key not in self.out_keys:
                    del observation_spec[in_key]
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(in_keys={self.in_keys}, out_keys={self.out_keys}, "
            f"latent_dim={self.latent_dim}, trainable={self.trainable}, "
            f"keep_input={self.keep_input}, input_kind={self.input_kind!r})"
        )
