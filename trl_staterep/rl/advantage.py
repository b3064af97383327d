"""Advantages: GAE from a ``PPOConfig`` and ``StepValues``, the critic pass GAE reads."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

from trl_staterep.rl.config import PPOConfig, resolve_device

__all__ = ["StepValues", "make_gae"]


def make_gae(cfg: PPOConfig, critic):
    """TorchRL's GAE from ``cfg``; ``critic=None`` reads ``state_value`` / ``("next", "state_value")``
    (written by :class:`StepValues`) instead of running a critic.

    Example:
        >>> type(make_gae(PPOConfig(), None)).__name__
        'GAE'
    """
    from torchrl.objectives.value import GAE

    return GAE(
        gamma=cfg.gamma,
        lmbda=cfg.gae_lambda,
        value_network=critic,
        average_gae=False,
        # torchrl 0.14 defaults to the per-step Python loop: 15 ms per 2048-step batch
        # against 0.5 ms vectorised (same values to 3e-6), paid every epoch.
        vectorized=True,
        skip_existing=False,
        device=resolve_device(cfg.device),
    )


class StepValues:
    """``V(s_t)`` and ``V(s_{t+1})`` for GAE with one critic pass over the distinct frames.

    Along a collected trajectory ``("next", obs)`` at step ``t`` is the root ``obs`` at
    ``t + 1`` unless the episode ended at ``t`` (or ``t`` is the batch's last step), so the
    next-state values are the state values shifted by one step, and the critic only runs on
    the few next states that are not also root states: ~1.05 instead of 2 critic passes per
    step, which matters when the critic is a pixel encoder (fine-tuning, the CNN baseline),
    evaluated again every epoch. :meth:`plan` checks, once per batch, that the shifted
    frames really are equal and that the last dimension is time; when not, ``__call__``
    runs the critic on both (TorchRL's GAE does the same).

    Args:
        critic: the value module (reads ``critic.in_keys``, writes ``value_key``).
        value_key: the critic's output key.
        done_key: the end-of-episode flag under ``"next"``.

    Example:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torch import nn
        >>> critic = TensorDictModule(nn.Linear(2, 1), ["obs"], ["state_value"])
        >>> obs = torch.randn(6, 2)
        >>> done = torch.tensor([0, 0, 1, 0, 0, 0], dtype=torch.bool)[:, None]
        >>> nxt = torch.cat([obs[1:], torch.randn(1, 2)]); nxt[2] = torch.randn(2)
        >>> td = TensorDict({"obs": obs, "next": {"obs": nxt, "done": done}}, [6], names=["time"])
        >>> sv = StepValues(critic)
        >>> sv.plan(td), sv.critic_rows  # every root frame + 2 next frames (episode end, last)
        (True, 8)
        >>> td = sv(td)
        >>> torch.allclose(td["next", "state_value"], critic(td["next"].clone())["state_value"])
        True
    """

    def __init__(
        self, critic, value_key: NestedKey = "state_value", done_key: NestedKey = "done"
    ) -> None:
        self.critic = critic
        self.value_key = value_key
        self.done_key = done_key
        self._need: torch.Tensor | None = None
        self.critic_rows = 0

    def plan(self, data: TensorDictBase) -> bool:
        """Find the next states to evaluate; False (no reuse) unless the layout allows it."""
        self._need = None
        names = data.names if data.batch_dims else None
        if not names or names[-1] != "time" or data.shape[-1] < 2:
            return False
        done = data.get(("next", self.done_key), None)
        if done is None:
            return False
        done = done.reshape(data.shape)
        same = ~done[..., :-1]
        keys = list(self.critic.in_keys)
        present = set(data.keys(True))
        if any(k not in present or unravel_key(("next", k)) not in present for k in keys):
            return False
        later = data.select(*keys)[..., 1:]  # root states from t + 1 on
        nexts = data.get("next").select(*keys)[..., :-1]
        if not all(torch.equal(later.get(k)[same], nexts.get(k)[same]) for k in keys):
            return False
        need = done.clone()
        need[..., -1] = True
        self._need = need
        self.critic_rows = int(data.numel() + need.sum())
        return True

    def __call__(self, data: TensorDictBase) -> TensorDictBase:
        keys = list(self.critic.in_keys)
        values = self.critic(data.select(*keys).clone(False)).get(self.value_key)
        if self._need is None or self._need.shape != data.shape:
            nxt = self.critic(data.get("next").select(*keys).clone(False)).get(self.value_key)
        else:
            nxt = torch.empty_like(values)
            nxt[..., :-1, :] = values[..., 1:, :]
            idx = self._need.nonzero(as_tuple=True)
            sub = data.get("next").select(*keys)[idx]
            nxt[idx] = self.critic(sub.clone(False)).get(self.value_key)
        data.set(self.value_key, values)
        data.set(("next", self.value_key), nxt)
        return data
