"""Actor-critic builders for PPO on pixels or latents (continuous Box actions).

Four architectures, one builder (:func:`make_ppo_models`), named with the words a user sees
in the recipe's yaml, CLI and results: ``encoder=none`` runs ``encoder.pixel_policy`` ``cnn``
or ``mlp``; ``encoder=frozen`` and ``encoder=finetune`` run ``frozen`` and ``finetune``
(:func:`~trl_staterep.configs.policy_architecture`). The older spellings ``"mlp_pixels"``
and ``"latent"`` still work, with a ``DeprecationWarning`` (:func:`canonical_architecture`).

- ``"cnn"`` -- the pixel baseline: a NatureCNN trunk on ``pixels`` (uint8 HWC converted to
  float CHW in ``[0, 1]`` inside the model), shared by the actor and critic through an
  ``ActorValueOperator`` (as TorchRL's Atari PPO and SB3's ``CnnPolicy`` do), with linear
  policy and value heads.
- ``"mlp"`` -- write-up 001's literal baseline: SB3's ``MlpPolicy`` (separate
  ``[64, 64]`` tanh MLPs for policy and value) on the flattened image. ``scale_pixels=True``
  divides by 255; ``False`` feeds raw 0-255 values, as the original did by mistake.
- ``"frozen"`` -- frozen encoder: the same ``MlpPolicy`` heads on a ``latent`` key written
  by an ``EncoderTransform`` on the env (or any float vector under ``latent_key``).
- ``"finetune"`` -- joint fine-tuning: the encoder's TensorDict view
  (:class:`~trl_staterep.modules.EncoderModule`, the one ``EncoderTransform`` uses too) is
  the *shared module* of an ``ActorValueOperator`` reading ``pixels`` and writing ``latent``
  (its deterministic output, the mean of a Gaussian head, never a sample) and, for a
  Gaussian head, ``latent_scale``, followed by the same MLP heads. Whether the
  critic loss reaches the encoder is ``PPOConfig.critic_detach`` (a detach in front of the
  value head), decided in :class:`trl_staterep.rl.update.PPOUpdate`.

The policy is a ``TanhNormal`` over the action box: the MLP outputs the pre-tanh location
and a state-independent scale (``exp`` of a learned log-std, initialised at 1 like SB3's
``log_std_init=0``) is appended by ``AddStateIndependentNormalScale``. Samples always lie in
the box, so no clipping is needed and the stored action is the one the log-probability was
computed for (a clipped Normal stores one action and scores another). The deterministic
action (evaluation, ``ExplorationType.DETERMINISTIC``) is ``tanh(loc)`` rescaled to the box.
Weights use SB3's orthogonal initialisation (gain sqrt(2) in hidden layers, 0.01 on the
policy output, 1 on the value output).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.modules import (
    MLP,
    ActorValueOperator,
    ConvNet,
    ProbabilisticActor,
    TanhNormal,
    ValueOperator,
)

from trl_staterep.modules.encoder import EncoderModule
from trl_staterep.modules.inputs import image_event_shape, to_float_chw

__all__ = [
    "ARCHITECTURES",
    "DEPRECATED_ARCHITECTURES",
    "FlattenPixels",
    "NatureCNN",
    "PPOModels",
    "canonical_architecture",
    "make_ppo_models",
]

#: The policy architectures: the pixel baseline's two (``encoder=none``,
#: ``encoder.pixel_policy=cnn|mlp``), then one per encoder mode (``encoder=frozen|finetune``).
ARCHITECTURES = ("cnn", "mlp", "frozen", "finetune")
#: Spellings of older code -> the name in :data:`ARCHITECTURES` (read with a warning).
DEPRECATED_ARCHITECTURES = {"mlp_pixels": "mlp", "latent": "frozen"}
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}


# ---------------------------------------------------------------------- input modules
class FlattenPixels(nn.Module):
    """Images -> ``[*batch, H * W * C]`` floats in HWC order (SB3's ``MlpPolicy`` input).

    Takes uint8 ``[*batch, H, W, C]`` or float ``[*batch, C, H, W]`` in ``[0, 1]``, converted
    by the package's one image conversion (:func:`~trl_staterep.modules.to_float_chw`).

    Args:
        scale: divide uint8 values by 255 (``False`` keeps 0-255, write-up 001's literal input).
        key: the tensordict key the images come from (for error messages).
        in_shape: the ``(C, H, W)`` expected (``None``: any image of 1-4 channels); needed for
            more channels, e.g. frames stacked by ``CatFrames``.

    Example:
        >>> FlattenPixels()(torch.full((2, 4, 4, 3), 255, dtype=torch.uint8)).max()
        tensor(1.)
    """

    def __init__(
        self,
        scale: bool = True,
        key: NestedKey = "pixels",
        in_shape: tuple[int, int, int] | None = None,
    ):
        super().__init__()
        self.scale = bool(scale)
        self.key = key
        self.in_shape = None if in_shape is None else tuple(int(v) for v in in_shape)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Range checks would cost a device sync per call; uint8 input cannot be out of range.
        chw = to_float_chw(
            x, key=self.key, expected_shape=self.in_shape, check_range=False, scale=self.scale
        )
        return chw.movedim(-3, -1).flatten(-3)


def cnn_min_image_size(
    kernels: Sequence[int] = (8, 4, 3), strides: Sequence[int] = (4, 2, 1)
) -> int:
    """The smallest square image :class:`NatureCNN` takes with these kernels and strides.

    Example:
        >>> cnn_min_image_size(), cnn_min_image_size([4, 3, 3], [2, 2, 1])
        (36, 16)
    """
    size = 1
    for k, s in zip(reversed(list(kernels)), reversed(list(strides)), strict=True):
        size = (size - 1) * int(s) + int(k)  # the input a 1-pixel output (or more) needs
    return size


class NatureCNN(nn.Module):
    """The DQN/SB3 "NatureCNN": three convolutions, a flatten and a ReLU linear layer.

    Built from TorchRL's pieces: ``convs`` is a ``torchrl.modules.ConvNet`` (ReLU
    convolutions, then ``SquashDims``), ``linear`` a one-layer ``torchrl.modules.MLP``
    with its activation. Their parameter names and their initial values from one seed are
    those of the hand-written layers they replace (``convs.0/2/4``, ``linear.0``), so PPO
    checkpoints of older code load as they are.

    Maps float ``[*batch, C, H, W]`` in ``[0, 1]`` to ``[*batch, features_dim]``. The default
    kernels (8, 4, 3) and strides (4, 2, 1) need images of at least 36 pixels; pass smaller
    ones for tiny test images.

    Args:
        in_shape: ``(C, H, W)``.
        channels: output channels of each convolution.
        kernels: kernel sizes.
        strides: strides.
        features_dim: width of the final linear layer.

    Raises:
        ValueError: if the convolutions shrink the image below one pixel.

    Example:
        >>> net = NatureCNN((3, 48, 48))
        >>> net(torch.rand(5, 3, 48, 48)).shape
        torch.Size([5, 512])
    """

    def __init__(
        self,
        in_shape: Sequence[int],
        channels: Sequence[int] = (32, 64, 64),
        kernels: Sequence[int] = (8, 4, 3),
        strides: Sequence[int] = (4, 2, 1),
        features_dim: int = 512,
    ):
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides) >= 1):
            raise ValueError(
                "NatureCNN: channels, kernels and strides must be non-empty lists of equal "
                f"length, got {list(channels)}, {list(kernels)}, {list(strides)}"
            )
        c, h, w = (int(s) for s in in_shape)
        size_h, size_w = h, w
        for k, s in zip(kernels, strides, strict=True):
            size_h, size_w = (size_h - k) // s + 1, (size_w - k) // s + 1
            if size_h < 1 or size_w < 1:
                raise ValueError(
                    f"NatureCNN: a {h}x{w} image is too small for kernels {list(kernels)} and "
                    f"strides {list(strides)} (it needs >= {cnn_min_image_size(kernels, strides)} "
                    "pixels); pass smaller kernels/strides, e.g. make_ppo_models(..., "
                    "cnn={'kernels': [4, 3, 3], 'strides': [2, 2, 1]})"
                )
        self.convs = ConvNet(
            in_features=c,
            num_cells=[int(x) for x in channels],
            kernel_sizes=[int(k) for k in kernels],
            strides=[int(s) for s in strides],
            activation_class=nn.ReLU,
        )
        n_flat = int(channels[-1]) * size_h * size_w
        self.linear = MLP(
            in_features=n_flat,
            out_features=int(features_dim),
            num_cells=[],
            activation_class=nn.ReLU,
            activate_last_layer=True,
        )
        self.in_shape = (int(in_shape[0]), h, w)
        self.features_dim = int(features_dim)
        # What the encoder view checks its input against (as a StateEncoder's).
        self.input_spec = {"kind": "image", "shape": list(self.in_shape)}
        self.latent_dim = self.features_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-3]
        out = self.linear(self.convs(x.reshape(-1, *x.shape[-3:])))
        return out.reshape(*batch, self.features_dim)


# ---------------------------------------------------------------------- helpers
def _mlp(in_features: int, hidden: Sequence[int], activation: str) -> tuple[nn.Module, int]:
    """The hidden layers of a head (TorchRL's ``MLP``, activated last layer), and their width.

    ``Linear, act, Linear, act...``: the indices, so the parameter names, and (one seed) the
    initial values of the hand-written ``nn.Sequential`` this replaced.
    """
    hidden = [int(h) for h in hidden]
    if not hidden:
        return nn.Sequential(), in_features
    body = MLP(
        in_features=in_features,
        out_features=hidden[-1],
        num_cells=hidden[:-1],
        activation_class=_ACTIVATIONS[activation],
        activate_last_layer=True,
    )
    return body, hidden[-1]


def _orthogonal_(module: nn.Module, gain: float) -> None:
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d)):
            nn.init.orthogonal_(m.weight, gain)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def _head(
    in_features: int, hidden: Sequence[int], activation: str, out: int, gain: float
) -> nn.Module:
    body, n = _mlp(in_features, hidden, activation)
    _orthogonal_(body, math.sqrt(2))
    last = nn.Linear(n, out)
    _orthogonal_(last, gain)
    return nn.Sequential(body, last)


def _action_spec(env) -> Any:
    spec = getattr(env, "action_spec_unbatched", None)
    if spec is None:
        spec = env.action_spec
    if (
        not spec.dtype.is_floating_point
        or not hasattr(spec, "space")
        or not hasattr(spec.space, "low")
    ):
        raise TypeError(
            "make_ppo_models: the env needs a continuous bounded (Box) action spec; got "
            f"{type(spec).__name__} with dtype {spec.dtype}"
        )
    if len(spec.shape) != 1:
        raise ValueError(
            f"make_ppo_models: expected a 1-D action of shape [n], got {tuple(spec.shape)}"
        )
    low, high = spec.space.low, spec.space.high
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError("make_ppo_models: the action box must have finite bounds for TanhNormal")
    return spec


def _obs_spec(env, key: NestedKey, what: str):
    spec = env.observation_spec_unbatched if hasattr(env, "observation_spec_unbatched") else None
    if spec is None:
        spec = env.observation_spec
    keys = set(spec.keys(True, True))
    if key not in keys:
        raise KeyError(
            f"make_ppo_models: {what} needs the observation key {key!r}; the env has "
            f"{sorted(map(str, keys))}"
        )
    return spec[key]


def _check_pixel_bounds(spec, key: NestedKey) -> None:
    """Refuse a float image spec whose declared bounds reach outside ``[0, 1]``.

    The pixel policies feed float images to the network as they are (``FlattenPixels`` and
    the trunk skip the per-call range check), so frames declared ``Bounded(0, 255)`` would
    go in raw and saturate the actions. uint8 specs (0-255, converted inside the model) and
    unbounded float specs (nothing declared to check) are accepted.
    """
    from torchrl.data import Bounded

    if not spec.dtype.is_floating_point or not isinstance(spec, Bounded):
        return
    low, high = spec.space.low, spec.space.high
    if bool((low < 0).any()) or bool((high > 1).any()):
        raise ValueError(
            f"make_ppo_models: float images {key!r} must lie in [0, 1], but the env's spec "
            f"declares values in [{float(low.min()):.4g}, {float(high.max()):.4g}]; convert "
            "0-255 frames with torchrl's ToTensorImage (or keep them uint8 HWC)"
        )


@dataclass
class PPOModels:
    """What :func:`make_ppo_models` returns.

    Attributes:
        actor: ``ProbabilisticActor`` writing ``action`` and ``action_log_prob`` (the policy
            the collector runs; for shared-trunk architectures it includes the trunk).
        critic: ``ValueOperator`` (or the critic view of the ``ActorValueOperator``) writing
            ``state_value``.
        operator: the ``ActorValueOperator`` for shared-trunk architectures, else None.
        encoder: the fine-tuned encoder (``"finetune"``), else None; its parameters get the
            encoder learning rate in :func:`~trl_staterep.rl.ppo.train_ppo`.
        architecture: one of :data:`ARCHITECTURES`.
        in_key: the observation key the models read.
        posterior_keys: ``finetune``: ``(latent_key, scale_key | None)``, where the shared
            trunk writes the encoder's posterior mean and (Gaussian head) scale, for
            ``RepresentationAuxLoss(posterior_keys=...)``; else None.
    """

    actor: ProbabilisticActor
    critic: TensorDictModule
    operator: ActorValueOperator | None
    encoder: nn.Module | None
    architecture: str
    in_key: NestedKey
    posterior_keys: tuple[NestedKey, NestedKey | None] | None = None


def canonical_architecture(architecture: str, owner: str = "make_ppo_models") -> str:
    """The name in :data:`ARCHITECTURES` of ``architecture`` (an older spelling warns).

    Example:
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     canonical_architecture("latent"), canonical_architecture("cnn")
        ('frozen', 'cnn')
        >>> [str(w.message) for w in caught]
        ["make_ppo_models: architecture 'latent' is now spelled 'frozen'"]
    """
    if architecture in DEPRECATED_ARCHITECTURES:
        new = DEPRECATED_ARCHITECTURES[architecture]
        warnings.warn(
            f"{owner}: architecture {architecture!r} is now spelled {new!r}",
            DeprecationWarning,
            stacklevel=3,
        )
        return new
    if architecture not in ARCHITECTURES:
        raise ValueError(
            f"{owner}: architecture must be one of {ARCHITECTURES}, got {architecture!r}"
        )
    return architecture


def make_ppo_models(
    env,
    architecture: str,
    *,
    encoder: nn.Module | None = None,
    pixels_key: NestedKey = "pixels",
    latent_key: NestedKey = "latent",
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    scale_pixels: bool = True,
    cnn: Mapping[str, Any] | None = None,
    freeze_batchnorm: bool = True,
    init_scale: float = 1.0,
    device: torch.device | str = "cpu",
    channels: int | None = None,
) -> PPOModels:
    """Build the PPO actor and critic for one of :data:`ARCHITECTURES`.

    Args:
        env: a TorchRL env (used only for its specs): continuous Box action; ``pixels_key``
            (uint8 HWC, or float CHW in [0, 1] as ``ToTensorImage`` gives) for
            ``cnn``/``mlp``/``finetune``, ``latent_key`` (float ``[d]``: exactly one dimension besides the env's
            batch) for ``frozen``.
            A float image spec whose declared bounds leave [0, 1] (e.g. ``Bounded(0, 255)``)
            is refused; an unbounded float spec declares nothing to check and is accepted
            (its values must still lie in [0, 1]).
        architecture: ``"cnn"``, ``"mlp"``, ``"frozen"`` or ``"finetune"`` (older
            spellings: ``"mlp_pixels"``, ``"latent"``, with a ``DeprecationWarning``).
        encoder: the encoder to fine-tune (``"finetune"`` only); any module mapping float
            ``[N, C, H, W]`` in [0, 1] to ``[N, d]`` (the latent mean).
        pixels_key: key of the images.
        latent_key: key of the latent (read in ``frozen``; written by the shared module in
            ``finetune``).
        hidden_sizes: hidden widths of the MLP heads (SB3 ``MlpPolicy``: ``[64, 64]``).
            ``cnn`` uses linear heads on the 512 CNN features, as SB3's ``CnnPolicy``.
        activation: ``"tanh"`` (SB3 default), ``"relu"``, ``"elu"`` or ``"silu"``.
        scale_pixels: ``mlp`` only: divide by 255 (False: write-up 001's raw input).
        cnn: ``NatureCNN`` options (``channels``, ``kernels``, ``strides``, ``features_dim``).
        freeze_batchnorm: ``finetune`` only: keep the encoder's batch-norm layers in eval
            mode (pre-training statistics) from the moment the models are built, see
            :class:`~trl_staterep.modules.EncoderModule`.
        init_scale: initial standard deviation of the pre-tanh Gaussian.
        device: where to build the modules.
        channels: the images' channel count when it is not that of one frame (1-4), e.g.
            ``6`` for two RGB frames stacked by ``CatFrames``; ``None``: one frame's, or for
            ``finetune`` the count the encoder was built for (its ``input_spec``).

    Returns:
        A :class:`PPOModels`.

    Raises:
        ValueError / KeyError / TypeError: unknown architecture or activation, a missing
            observation key, a non-Box action, an encoder missing for ``finetune``, a float
            image spec bounded outside [0, 1].

    Example:
        >>> from trl_staterep.envs import make_env
        >>> env = make_env("PointMassPush", image_size=36)
        >>> m = make_ppo_models(env, "cnn")
        >>> td = m.actor(env.reset())
        >>> td["action"].shape, "action_log_prob" in td.keys()
        (torch.Size([2]), True)
    """
    architecture = canonical_architecture(architecture)
    if activation not in _ACTIVATIONS:
        raise ValueError(
            f"make_ppo_models: activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}"
        )
    if not (isinstance(init_scale, (int, float)) and init_scale > 0):
        raise ValueError(f"make_ppo_models: init_scale must be a number > 0, got {init_scale!r}")
    if architecture == "finetune" and encoder is None:
        raise ValueError("make_ppo_models: architecture='finetune' needs an encoder module")
    if architecture != "finetune" and encoder is not None:
        raise ValueError(
            f"make_ppo_models: encoder is only used with architecture='finetune' (got "
            f"{architecture!r}); frozen encoders belong on the env as an EncoderTransform"
        )
    action_spec = _action_spec(env)
    n_act = int(action_spec.shape[-1])
    hidden_sizes = [int(h) for h in hidden_sizes]
    dist_kwargs = {
        "low": action_spec.space.low.to(device),
        "high": action_spec.space.high.to(device),
        "tanh_loc": False,
    }
    init_value = math.log(float(init_scale))

    def policy_head(
        in_features: int, hidden: Sequence[int], in_key: NestedKey, pre: nn.Module | None = None
    ) -> ProbabilisticActor:
        layers = [] if pre is None else [pre]
        layers += [
            _head(in_features, hidden, activation, n_act, 0.01),
            AddStateIndependentNormalScale(n_act, init_value=init_value, scale_lb=1e-4),
        ]
        return ProbabilisticActor(
            TensorDictModule(nn.Sequential(*layers), in_keys=[in_key], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=action_spec.to(device),
            distribution_class=TanhNormal,
            distribution_kwargs=dist_kwargs,
            return_log_prob=True,
            default_interaction_type=ExplorationType.RANDOM,
        )

    operator = None
    fine_encoder = None
    posterior_keys = None
    if architecture in ("mlp", "frozen"):
        if architecture == "mlp":
            spec = _obs_spec(env, pixels_key, "architecture='mlp'")
            _check_pixel_bounds(spec, pixels_key)
            c, h, w = image_event_shape(spec.shape, spec.dtype, key=pixels_key, channels=channels)
            pre = FlattenPixels(scale_pixels, key=pixels_key, in_shape=(c, h, w))
            n_in, in_key = c * h * w, pixels_key
        else:
            spec = _obs_spec(env, latent_key, "architecture='frozen' (add an EncoderTransform)")
            if not spec.dtype.is_floating_point:
                raise TypeError(
                    f"make_ppo_models: latent key {latent_key!r} must be a float vector, got "
                    f"{spec.dtype} of shape {tuple(spec.shape)}"
                )
            if spec.dtype != torch.get_default_dtype():
                # the heads are built in the default dtype: a float64 gym observation met
                # them only at the first rollout, as torch's "mat1 and mat2" dtype error
                raise TypeError(
                    f"make_ppo_models: latent key {latent_key!r} is {spec.dtype} but the heads "
                    f"are {torch.get_default_dtype()}; convert it first (torchrl's "
                    f"DoubleToFloat(in_keys=[{latent_key!r}]) for float64)"
                )
            if len(spec.shape) != 1:
                # The heads map the last dimension only: a [4, 3] latent gave [4, 2] actions
                # for a [2] action spec, failing deep inside the env's step.
                raise ValueError(
                    f"make_ppo_models: latent key {latent_key!r} must be a vector [d] (one "
                    f"dimension besides the env's batch), got shape {tuple(spec.shape)}; "
                    "flatten it first (e.g. torchrl's FlattenObservation)"
                )
            n_in, pre, in_key = int(spec.shape[-1]), nn.Identity(), latent_key
        # SB3's MlpPolicy: a parameter-free feature extractor, separate pi and vf MLPs.
        actor = policy_head(n_in, hidden_sizes, in_key, pre)
        critic = ValueOperator(
            nn.Sequential(pre, _head(n_in, hidden_sizes, activation, 1, 1.0)), in_keys=[in_key]
        )
    else:
        spec = _obs_spec(env, pixels_key, f"architecture={architecture!r}")
        _check_pixel_bounds(spec, pixels_key)
        if channels is None and architecture == "finetune" and encoder is not None:
            declared = getattr(encoder, "input_spec", {})
            if declared.get("kind") == "image":  # the encoder says what it was built for
                channels = int(declared["shape"][0])
        in_shape = image_event_shape(spec.shape, spec.dtype, key=pixels_key, channels=channels)
        if architecture == "cnn":
            trunk = NatureCNN(in_shape, **dict(cnn or {}))
            _orthogonal_(trunk, math.sqrt(2))
            hidden_key, head_hidden = "cnn_features", []
            common = EncoderModule(
                trunk, pixels_key, hidden_key, check_range=False, owner="make_ppo_models"
            )
        else:
            fine_encoder = encoder
            hidden_key, head_hidden = latent_key, hidden_sizes
            # The same view as EncoderTransform; with a Gaussian head it also writes the
            # scale, so the VAE loss of a fine-tuning run can reuse the update's forward.
            common = EncoderModule(
                encoder,
                pixels_key,
                latent_key,
                freeze_batchnorm=freeze_batchnorm,
                check_range=False,
                owner="make_ppo_models",
            )
            posterior_keys = (latent_key, common.scale_key)
        # Checks the env's images against the trunk's input and finds the latent size.
        n_feat = int(common.latent_spec(spec, pixels_key).shape[-1])
        policy = policy_head(n_feat, head_hidden, hidden_key)
        value = ValueOperator(_head(n_feat, head_hidden, activation, 1, 1.0), in_keys=[hidden_key])
        operator = ActorValueOperator(common, policy, value).to(device)
        actor, critic = operator.get_policy_operator(), operator.get_value_operator()
    actor, critic = actor.to(device), critic.to(device)
    in_key = latent_key if architecture == "frozen" else pixels_key
    return PPOModels(actor, critic, operator, fine_encoder, architecture, in_key, posterior_keys)
