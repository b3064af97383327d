"""The PPO update: one object, :class:`PPOUpdate`, decides where every gradient goes.

One step on a minibatch reads top to bottom for every mode (pixel CNN, raw-pixel MLP,
frozen latents, fine-tuned encoder with or without critic detach):

1. trunk forward: the shared trunk of an ``ActorValueOperator`` (the CNN, or the fine-tuned
   encoder) runs once; models without one (MLP heads on pixels or latents) skip this;
2. PPO heads: ``ClipPPOLoss`` on the policy and value heads; with ``critic_detach`` the value
   head sees the trunk's output detached, so the critic loss stops at the trunk (the one
   critic-detach mechanism);
3. the optional auxiliary representation loss (e.g. the VAE loss) on the same forward;
4. total = PPO terms + ``aux_loss_weight`` x auxiliary ``loss_*`` terms, checked finite,
   then backward;
5. gradient-norm clip per parameter group (policy + critic; encoder + auxiliary);
6. Adam step, and the auxiliary loss's schedule step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.rl.advantage import make_gae
from trl_staterep.rl.config import PPOConfig
from trl_staterep.validation import check_finite

__all__ = [
    "PPOUpdate",
    "RepresentationAuxLoss",
    "UpdateOutput",
    "make_adam",
    "make_ppo_loss",
    "param_groups",
    "total_loss",
    "update_keys",
]

PPO_TERMS = ("loss_objective", "loss_critic", "loss_entropy")
DIAGNOSTICS = ("entropy", "kl_approx", "clip_fraction", "explained_variance", "ESS")


class RepresentationAuxLoss(nn.Module):
    """Adapt a representation loss (e.g. ``VAELoss``) to PPO minibatches.

    The loss reads the minibatch as it is: the representation losses take the env's uint8
    HWC ``pixels`` (or float CHW), so there is nothing to convert, and with the shared trunk
    the encoder's posterior is read under the names the encoder's TensorDict view wrote
    (``latent``, ``latent_scale``): one tensor, one name, from the env to the loss. Its
    parameters (the decoder; the encoder is shared with the policy) are trained by
    :func:`train_ppo` at the encoder learning rate, and ``step()`` advances the loss's
    schedules (e.g. a beta ramp) once per update.

    Args:
        loss: a ``LossModule`` returning ``loss_*`` terms, with a ``pixels`` tensor key
            (``set_keys(pixels=...)``) when ``in_key`` is not ``"pixels"``.
        in_key: the minibatch key holding the frames.
        posterior_keys: ``(loc_key, scale_key | None)``: minibatch keys where the policy's
            shared trunk (``train_ppo(..., operator=...)``) wrote the encoder's posterior
            in this update's graph (``PPOModels.posterior_keys``); the loss (one with
            ``set_keys(loc=, scale=)``, e.g. ``VAELoss``) then decodes them instead of
            encoding the frames a second time. None: the loss encodes the frames itself.

    Example:
        >>> from trl_staterep.modules.builder import build_decoder, build_encoder
        >>> from trl_staterep.objectives.vae import VAELoss
        >>> cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
        >>> aux = RepresentationAuxLoss(VAELoss(build_encoder(cfg), build_decoder(cfg), beta=0.1))
        >>> td = TensorDict({"pixels": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8])
        >>> sorted(k for k in aux(td).keys() if k.startswith("loss_"))
        ['loss_kl', 'loss_reconstruction']
    """

    def __init__(
        self,
        loss: nn.Module,
        in_key: NestedKey = "pixels",
        posterior_keys: tuple[NestedKey, NestedKey | None] | None = None,
    ):
        super().__init__()
        self.loss = loss
        self.in_key = in_key
        self.posterior_keys = None if posterior_keys is None else tuple(posterior_keys)
        fields = getattr(getattr(loss, "_AcceptedKeys", None), "__dataclass_fields__", {})
        if in_key != "pixels":
            if "pixels" not in fields:
                raise ValueError(
                    f"RepresentationAuxLoss: in_key={in_key!r} needs a loss with a 'pixels' "
                    f"tensor key (set_keys(pixels=...)); {type(loss).__name__} has none"
                )
            loss.set_keys(pixels=in_key)
        if self.posterior_keys is not None:
            if "loc" not in fields or "scale" not in fields or len(self.posterior_keys) != 2:
                raise ValueError(
                    f"RepresentationAuxLoss: posterior_keys=(loc_key, scale_key) needs a loss "
                    f"that reads a precomputed posterior (set_keys(loc=, scale=), e.g. VAELoss); "
                    f"got {type(loss).__name__} and {posterior_keys!r}"
                )
            loss.set_keys(loc=self.posterior_keys[0], scale=self.posterior_keys[1])

    @property
    def in_keys(self) -> list[NestedKey]:
        """The minibatch keys this loss reads (``train_ppo`` keeps them for the updates)."""
        return [self.in_key]

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.get(self.in_key, None) is None:
            raise KeyError(
                f"RepresentationAuxLoss: key {self.in_key!r} not in the PPO minibatch (keys: "
                f"{sorted(map(str, batch.keys(True, True)))})"
            )
        for key in self.posterior_keys or ():
            if key is None:
                continue
            v = batch.get(key, None)
            if v is None:
                raise KeyError(
                    f"RepresentationAuxLoss: posterior key {key!r} not in the minibatch; "
                    "train_ppo writes it when given operator= (the shared trunk)."
                )
            if torch.is_grad_enabled() and not v.requires_grad:
                # A rollout's stored latent has no graph: using it would silently stop
                # the auxiliary loss from training the encoder.
                raise ValueError(
                    f"RepresentationAuxLoss: posterior key {key!r} carries no gradient, so "
                    "it was not computed by the encoder in this update (a stale rollout "
                    "value?); pass operator= to train_ppo, or posterior_keys=None."
                )
        return self.loss(batch)

    def step(self, n: int = 1) -> None:
        if hasattr(self.loss, "step"):
            self.loss.step(n)


class _Detach(nn.Module):
    """Identity forward, no gradient back: what the value head reads under critic detach."""

    def forward(self, *xs: torch.Tensor):
        return xs[0].detach() if len(xs) == 1 else tuple(x.detach() for x in xs)


def _heads(operator, critic_detach: bool):
    """The policy and value heads of an ``ActorValueOperator``, the value head behind a
    detach when ``critic_detach`` (the one critic-detach mechanism)."""
    from torchrl.modules import ActorValueOperator

    if not isinstance(operator, ActorValueOperator):
        raise TypeError(
            f"operator must be the torchrl ActorValueOperator the actor and critic view, got "
            f"{type(operator).__name__}"
        )
    actor_head, value_head = operator.get_policy_head(), operator.get_value_head()
    if critic_detach:
        keys = list(value_head.in_keys)
        value_head = TensorDictSequential(
            TensorDictModule(_Detach(), in_keys=keys, out_keys=keys), value_head
        )
    return actor_head, value_head


_CLIP_PPO_LOSS: type | None = None


def _clip_ppo_loss_class() -> type:
    """``ClipPPOLoss`` whose entropy term runs without a graph when its coefficient is 0.

    ``ClipPPOLoss`` draws a Monte-Carlo entropy sample for ``TanhNormal`` (no analytic
    entropy) and, with ``entropy_coeff=0`` (write-up 001's setting), still back-propagates
    ``-0 * entropy`` through it: the sample's and its log-prob's backward, for a gradient
    of exact zeros. Here the entropy is computed under ``no_grad`` in that case: the same
    draw (the same RNG use), the same logged ``entropy`` and ``loss_entropy`` values, and
    gradients that are the same bit for bit (``x + 0 == x``; tests/test_ppo_update_speed.py,
    ``benchmarks/bit_identity.py``). Any other coefficient, a per-head coefficient map, or a
    coefficient that is a learned parameter runs ``ClipPPOLoss``'s own code.
    """
    global _CLIP_PPO_LOSS
    if _CLIP_PPO_LOSS is None:
        from torchrl.objectives import ClipPPOLoss

        class ZeroEntropyGradClipPPOLoss(ClipPPOLoss):
            """``ClipPPOLoss``; with ``entropy_coeff == 0`` its entropy needs no backward."""

            def _get_entropy(self, dist, adv_shape):
                coeff = getattr(self, "entropy_coeff", None)
                if (
                    torch.is_grad_enabled()
                    and getattr(self, "_entropy_coeff_map", None) is None
                    and isinstance(coeff, torch.Tensor)
                    and not coeff.requires_grad
                    and coeff.numel() == 1
                    and float(coeff) == 0.0
                ):
                    with torch.no_grad():
                        return super()._get_entropy(dist, adv_shape)
                return super()._get_entropy(dist, adv_shape)

        _CLIP_PPO_LOSS = ZeroEntropyGradClipPPOLoss
    return _CLIP_PPO_LOSS


def make_ppo_loss(actor, critic, cfg: PPOConfig | Mapping[str, Any], *, operator=None):
    """The ``ClipPPOLoss`` and the ``GAE`` module :func:`~trl_staterep.rl.loop.train_ppo` uses.

    With ``operator`` (the ``ActorValueOperator`` that ``actor`` and ``critic`` view), the
    loss is built on its policy and value *heads*: the caller runs the shared trunk
    (``operator.module[0]``) once per minibatch and the loss reads its output, where the full
    actor and critic would each run the trunk again (an encoder's forward and backward
    twice). ``cfg.critic_detach`` then puts a detach in front of the value head. The gradients
    are those of the full networks. GAE always uses the full ``critic``.

    Without ``operator`` the loss runs the full ``actor`` and ``critic``; critic detach needs
    the trunk to detach at, so ``critic_detach`` with models that share parameters asks for
    ``operator``.

    Returns:
        ``(loss_module, advantage_module)``.

    Raises:
        ValueError: ``cfg.critic_detach`` for models sharing parameters, without ``operator``.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> m = make_ppo_models(make_env("PointMassPush", image_size=36), "cnn")
        >>> loss, gae = make_ppo_loss(m.actor, m.critic, PPOConfig())
        >>> from torchrl.objectives import ClipPPOLoss
        >>> isinstance(loss, ClipPPOLoss), loss.tensor_keys.sample_log_prob
        (True, 'action_log_prob')
    """
    cfg = PPOConfig.from_dict(cfg)
    loss_actor, loss_critic = actor, critic
    if operator is not None:
        loss_actor, loss_critic = _heads(operator, cfg.critic_detach)
    elif cfg.critic_detach:
        actor_ids = {id(p) for p in actor.parameters()}
        if any(id(p) in actor_ids for p in critic.parameters()):
            raise ValueError(
                "make_ppo_loss: critic_detach with an actor and critic that share parameters "
                "needs operator= (their ActorValueOperator, PPOModels.operator): the value "
                "head is detached from the shared trunk's output"
            )
    loss_module = _clip_ppo_loss_class()(
        actor_network=loss_actor,
        critic_network=loss_critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_bonus=True,
        entropy_coeff=cfg.entropy_coeff,
        critic_coeff=cfg.critic_coeff,
        loss_critic_type=cfg.loss_critic_type,
        normalize_advantage=cfg.normalize_advantage,
        clip_value=cfg.clip_value,
        # The modules are called as they are, not through a functional copy of their
        # parameters swapped in for every call (``to_module``): the same parameters and ops,
        # so the same values and gradients bit for bit, and the same parameter order
        # (tests/test_ppo_update_speed.py); ~3 % of the update phase on PointMassPush state
        # (results/ppo_speed_session12.md). Nothing here uses the functional form (no
        # target networks, no delayed actor, advantages always computed outside the loss).
        functional=False,
    )
    return loss_module, make_gae(cfg, critic)


def param_groups(
    loss_module: nn.Module,
    aux_loss,
    encoder: nn.Module | None,
    cfg: PPOConfig,
    trunk: nn.Module | None = None,
) -> list[dict[str, Any]]:
    """Adam's parameter groups: ``policy`` (actor + critic, at ``cfg.lr``) and ``encoder``
    (the fine-tuned ``encoder`` and the auxiliary loss's own parameters, at ``cfg.encoder_lr``).

    Each parameter appears once, in the order the modules list them (the trunk first), so a
    checkpoint's optimiser state fits a loss on the heads and one on the full networks alike.
    """
    enc_ids = {id(p) for p in encoder.parameters()} if encoder is not None else set()
    policy, rep, seen = [], [], set()
    shared = list(trunk.parameters()) if trunk is not None else []
    for p in [*shared, *loss_module.parameters()]:
        if p.requires_grad and id(p) not in seen:
            seen.add(id(p))
            (rep if id(p) in enc_ids else policy).append(p)
    if isinstance(aux_loss, nn.Module):
        for p in aux_loss.parameters():
            # Shared encoder weights are already in; the rest (a decoder) is the aux's own.
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                rep.append(p)
    trainable = {id(p) for p in encoder.parameters() if p.requires_grad} if encoder else set()
    if trainable and not trainable & seen:
        # e.g. a trainable EncoderTransform on the env: its latents reach the batch detached,
        # so the encoder would run for the whole training and never change
        raise ValueError(
            "train_ppo: encoder= is a module whose parameters none of the actor, the critic, "
            "the shared operator or the auxiliary loss uses, so no update would reach it. To "
            "fine-tune it, build the networks on it (make_ppo_models(env, 'finetune', "
            "encoder=...) and pass its operator); for frozen latents, leave encoder=None."
        )
    groups = [{"params": policy, "lr": cfg.lr, "name": "policy"}]
    if rep:
        lr = cfg.encoder_lr if cfg.encoder_lr is not None else cfg.lr
        groups.append({"params": rep, "lr": lr, "name": "encoder"})
    for g in groups:
        g["base_lr"] = g["lr"]
    return groups


def make_adam(groups: list[dict[str, Any]], cfg: PPOConfig) -> torch.optim.Optimizer:
    """Adam over :func:`param_groups`' groups: flat when that gives the same numbers cheaper.

    One group of at most :data:`~trl_staterep.training.flat.FLAT_MAX_NUMEL` CPU values of
    one dtype (the MLP heads on a state or frozen latents) runs as a
    :class:`~trl_staterep.training.flat.FlatOptimizer`: Adam on one concatenated copy of the
    parameters, element-wise the same updates bit for bit, in ~8 kernel launches instead of
    ~8 per parameter tensor. Anything else (two groups: a fine-tuned encoder; a large CNN,
    where the flat temporaries cost more than the launches save) gets torch's Adam with its
    multi-tensor kernels (on CPU torch would pick the per-tensor loop; the two give the same
    values, ``benchmarks/bit_identity.py``). Both write the same ``state_dict`` format, so a
    checkpoint of either loads into the other.

    Example:
        >>> net = torch.nn.Linear(3, 2)
        >>> groups = [{"params": list(net.parameters()), "lr": 1e-3, "name": "policy", "base_lr": 1e-3}]
        >>> opt = make_adam(groups, PPOConfig())
        >>> type(opt).__name__, opt.param_groups[0]["name"]
        ('FlatOptimizer', 'policy')
    """
    from trl_staterep.training.flat import FLAT_MAX_NUMEL, FlatOptimizer

    kwargs = {"eps": cfg.adam_eps, "weight_decay": cfg.weight_decay, "foreach": True}
    if len(groups) == 1:
        params = groups[0]["params"]
        if (
            params
            and sum(p.numel() for p in params) <= FLAT_MAX_NUMEL
            and all(p.device.type == "cpu" and not p.is_sparse for p in params)
            and len({p.dtype for p in params}) == 1
        ):
            extra = {k: v for k, v in groups[0].items() if k not in ("params", "lr")}
            opt = FlatOptimizer(params, torch.optim.Adam, lr=groups[0]["lr"], **kwargs)
            opt.param_groups[0].update(extra)  # name, base_lr (read by anneal, checkpoints)
            return opt
    return torch.optim.Adam(groups, **kwargs)


def update_keys(
    loss_module: nn.Module, advantage: nn.Module, aux_loss, trunk: nn.Module | None = None
) -> list | None:
    """The batch entries the PPO updates read, or None (keep all) for an opaque aux loss.

    A frozen-encoder batch also carries the frames (``pixels`` and ``("next", "pixels")``,
    ~14 kB a step at 48x48) that no update reads; copying them into the replay buffer every
    epoch and out of it every minibatch is ~5 % of a frame's cost.
    """
    keys = {*loss_module.in_keys, *advantage.in_keys}
    if trunk is not None:
        keys.update(trunk.in_keys)
    if aux_loss is not None:
        aux_keys = getattr(aux_loss, "in_keys", None)
        if aux_keys is None:
            return None
        keys.update(aux_keys)
    return sorted(keys, key=str)


def total_loss(
    loss_td: TensorDictBase, aux_td: TensorDictBase | None, aux_weight: float
) -> tuple[torch.Tensor, TensorDict]:
    """The PPO terms plus the weighted auxiliary ``loss_*`` terms: ``(total, terms)``.

    Example:
        >>> ppo = TensorDict({"loss_objective": torch.tensor(1.0), "loss_critic": torch.tensor(2.0)})
        >>> total, terms = total_loss(ppo, TensorDict({"loss_kl": torch.tensor(10.0)}), 0.1)
        >>> float(total), sorted(terms.keys())
        (4.0, ['aux_loss_kl', 'loss_critic', 'loss_objective'])
    """
    terms = TensorDict({k: loss_td[k] for k in PPO_TERMS if k in loss_td.keys()}, [])
    total = sum(terms.values())
    if aux_td is not None:
        for key in aux_td.keys():
            if isinstance(key, str) and key.startswith("loss_"):
                terms[f"aux_{key}"] = aux_td[key] * aux_weight
                total = total + terms[f"aux_{key}"]
    return total, terms


@dataclass
class UpdateOutput:
    """What one :meth:`PPOUpdate.step` returns (for logging).

    Attributes:
        terms: the loss terms summed into the total (``loss_*``, ``aux_loss_*``), weighted.
        ppo: ``ClipPPOLoss``'s output (terms and diagnostics: entropy, kl_approx, ...).
        aux: the auxiliary loss's output, or None.
        grad_norm: the sum over parameter groups of the gradient norms before clipping
            (0 without clipping).
    """

    terms: TensorDictBase
    ppo: TensorDictBase
    aux: TensorDictBase | None
    grad_norm: float


class PPOUpdate:
    """PPO's update step as one object: the trunk, the loss, the optimiser and its groups.

    The one place that decides where gradients go (see the module docstring): the PPO terms
    train the policy and value heads and -- through the trunk forward they share -- the trunk,
    except the critic term under ``critic_detach``; the auxiliary loss trains the encoder and
    its own parameters (a decoder), at ``cfg.encoder_lr``.

    Args:
        actor: a ``ProbabilisticActor`` writing ``action`` and ``action_log_prob``.
        critic: a value module writing ``state_value``.
        cfg: the :class:`~trl_staterep.rl.config.PPOConfig`.
        operator: the ``ActorValueOperator`` that ``actor`` and ``critic`` view (shared-trunk
            models, ``PPOModels.operator``), or None (separate networks).
        aux_loss: callable ``minibatch -> TensorDict`` whose ``loss_*`` entries are added
            (times ``cfg.aux_loss_weight``); an ``nn.Module``'s own parameters are trained.
        encoder: the fine-tuned encoder (its parameters go to the ``encoder`` group).

    Attributes:
        trunk: the shared trunk (run once per minibatch), or None.
        loss: the ``ClipPPOLoss`` (on the heads when there is a trunk).
        advantage: TorchRL's GAE on the full critic.
        optimizer: Adam over :func:`param_groups` (:func:`make_adam`: flat for one small group).

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.collection import add_episode_stats
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> env = add_episode_stats(make_env("PointMassPush", image_size=36))
        >>> m = make_ppo_models(env, "cnn")
        >>> update = PPOUpdate(m.actor, m.critic, PPOConfig(critic_detach=True), operator=m.operator)
        >>> with torch.no_grad():
        ...     batch = update.advantage(env.rollout(8, m.actor))
        >>> out = update.step(batch)
        >>> sorted(out.terms.keys())
        ['loss_critic', 'loss_entropy', 'loss_objective']
    """

    def __init__(
        self,
        actor,
        critic,
        cfg: PPOConfig | Mapping[str, Any],
        *,
        operator=None,
        aux_loss: Callable[[TensorDictBase], TensorDictBase] | None = None,
        encoder: nn.Module | None = None,
    ) -> None:
        self.cfg = cfg = PPOConfig.from_dict(cfg)
        self.trunk = None
        if operator is not None:
            self.trunk = operator.module[0]
            actor_ids = {id(p) for p in actor.parameters()}
            critic_ids = {id(p) for p in critic.parameters()}
            if not all(id(p) in actor_ids and id(p) in critic_ids for p in self.trunk.parameters()):
                raise ValueError(
                    "train_ppo: operator's trunk is not shared by this actor and critic; pass "
                    "the ActorValueOperator they were built from (PPOModels.operator)"
                )
        self.loss, self.advantage = make_ppo_loss(actor, critic, cfg, operator=operator)
        self.aux_loss = aux_loss
        self.aux_weight = cfg.aux_loss_weight
        self.optimizer = make_adam(param_groups(self.loss, aux_loss, encoder, cfg, self.trunk), cfg)

    def step(self, batch: TensorDictBase, where: Mapping[str, Any] | None = None) -> UpdateOutput:
        """One gradient step on ``batch`` (a minibatch with advantages).

        ``where`` (frames, batch, epoch, minibatch, update, checkpoint) names the step in the
        error a non-finite loss raises; nothing is updated then.
        """
        if self.trunk is not None:
            batch = self.trunk(batch)  # 1. trunk forward, once: pixels -> latent
        ppo = self.loss(batch)  # 2. heads (value head on the detached latent: critic_detach)
        aux = self.aux_loss(batch) if self.aux_loss is not None else None  # 3. same forward
        total, terms = total_loss(ppo, aux, self.aux_weight)
        _check_finite(terms, where or {})  # before anything changes
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()  # 4.
        grad_norm = self.clip_gradients()  # 5. per parameter group
        self.optimizer.step()  # 6.
        if hasattr(self.aux_loss, "step"):
            self.aux_loss.step()  # the auxiliary loss's schedules (e.g. a beta ramp)
        return UpdateOutput(terms, ppo, aux, grad_norm)

    def clip_gradients(self) -> float:
        """Clip each parameter group's gradient norm to ``max_grad_norm``; the summed norms."""
        norm = 0.0
        if self.cfg.max_grad_norm is None:
            return norm
        for group in self.optimizer.param_groups:
            norm += float(torch.nn.utils.clip_grad_norm_(group["params"], self.cfg.max_grad_norm))
        return norm

    def anneal(self, alpha: float) -> None:
        """Scale the learning rates and (if so configured) the clip range by ``alpha``."""
        if self.cfg.anneal_lr:
            for group in self.optimizer.param_groups:
                group["lr"] = group["base_lr"] * alpha
        if self.cfg.anneal_clip_epsilon:
            self.loss.clip_epsilon.copy_(self.cfg.clip_epsilon * alpha)

    def update_keys(self) -> list | None:
        """The batch entries the updates read (see :func:`update_keys`)."""
        return update_keys(self.loss, self.advantage, self.aux_loss, self.trunk)


def _check_finite(terms: TensorDictBase, where: Mapping[str, Any]) -> None:
    detail = ", ".join(
        f"{k} {where[k]}" for k in ("batch", "epoch", "minibatch", "update") if k in where
    )
    check_finite(
        terms,
        step=where.get("frames"),
        checkpoint=where.get("checkpoint"),
        owner="train_ppo",
        where=f"frames collected; PPO {detail}" if detail else None,
        prefixes=("loss", "aux_loss"),
    )


def add_metrics(sums: dict[str, float], out: UpdateOutput) -> None:
    """Add one update's loss terms, PPO diagnostics, scalar aux outputs and gradient norm to
    the running Python-float ``sums`` (``train/...`` keys)."""
    for key, value in out.terms.items():
        sums[f"train/{key}"] = sums.get(f"train/{key}", 0.0) + float(value.detach())
    for key in DIAGNOSTICS:
        if key in out.ppo.keys():
            sums[f"train/{key}"] = sums.get(f"train/{key}", 0.0) + float(
                out.ppo[key].detach().float().mean()
            )
    if out.aux is not None:
        for key in out.aux.keys():
            if isinstance(key, str) and not key.startswith("loss_"):
                v = out.aux[key]
                if isinstance(v, torch.Tensor) and v.numel() == 1:
                    sums[f"train/aux_{key}"] = sums.get(f"train/aux_{key}", 0.0) + float(v)
    sums["train/grad_norm"] = sums.get("train/grad_norm", 0.0) + out.grad_norm
