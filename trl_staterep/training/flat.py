"""An element-wise optimiser run on one flat copy of all parameters (fewer, larger kernels).

On CPU, torch's multi-tensor ("foreach") Adam still runs each of its ~8 element-wise ops
once per parameter tensor: the 8-D MLP VAE's 14 tensors cost ~110 kernel launches a step,
and its update takes about 0.42 ms flat against 0.57 ms foreach and 0.66 ms per-tensor (CPU
time, one thread, load 5; ``results/ppo_speed_session11_micro.md``). Adam and AdamW update
every element from that element's own gradient and state and the step's scalars alone, so
running them on one concatenated vector gives the same numbers, bit for
bit (``tests/test_flat_optimizer.py``; ``benchmarks/bit_identity.py``), in ~8 launches.
On a large model the flat temporaries cost more than the launches save (the 64 px conv VAE:
10.5 against 3.5 ms), so ``make_optimizer`` uses it only up to
:data:`FLAT_MAX_NUMEL` values unless asked.

:class:`FlatOptimizer` keeps the model as it is: the parameters keep their own storage. Per
step it concatenates the gradients into the flat master's gradient, runs the wrapped torch
optimiser on the master, and copies the master's slices back into the parameters. A
parameter changed from outside between steps (``load_state_dict``, a manual edit: its
version counter or storage moved) is copied into the master first; a change made through
``p.data``, which torch does not count, is not seen (nothing in this package does that). The
first step on which
some parameter has no gradient (torch's optimisers skip those, so their step counts part)
turns it, for good, into the plain optimiser over the same parameters with the same state;
so does ``add_param_group`` or loading a state whose parameters are at different steps.
``state_dict`` and ``load_state_dict`` use the plain optimiser's per-parameter format, so
checkpoints written with either load into the other.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn

#: ``flat`` unset: Adam/AdamW run flat only up to this many parameter values (1 MB of float32).
#: Measured on one CPU thread at load 5 (``results/ppo_speed_session11_micro.md``): the flat
#: update is faster at 47,688 values (160 against 293 us), 160,840 (420 / 574) and 241,992
#: (462 / 526), and 3.5x slower at 583,752 (4.2 / 1.2 ms) and for the 64 px conv VAE's
#: 1,777,411 (10.5 / 3.5 ms): large flat temporaries cost more than the launches they save.
FLAT_MAX_NUMEL = 262_144

__all__ = ["FLAT_MAX_NUMEL", "FlatOptimizer"]


class FlatOptimizer(torch.optim.Optimizer):
    """``optimizer_class`` (Adam or AdamW) on one flat copy of ``params``: the same numbers,
    fewer kernel launches.

    Args:
        params: the parameters (one group; dense tensors of one dtype on one device).
        optimizer_class: ``torch.optim.Adam`` or ``torch.optim.AdamW`` (element-wise updates
            only: that is what makes the flat run identical).
        **kwargs: the optimiser's arguments (``lr``, ``betas``, ``foreach``, ...).

    Attributes:
        optimizer_class: the wrapped class (checkpoints record its name).
        flat: ``True`` while it runs flat, ``False`` once it became the plain optimiser.

    Example:
        >>> net = nn.Linear(3, 2)
        >>> opt = FlatOptimizer(net.parameters(), torch.optim.Adam, lr=1e-2, foreach=True)
        >>> net(torch.ones(4, 3)).sum().backward(); opt.step()
        >>> opt.flat, sorted(opt.state_dict()["state"][0])
        (True, ['exp_avg', 'exp_avg_sq', 'step'])
    """

    ELEMENTWISE = (torch.optim.Adam, torch.optim.AdamW)

    def __init__(
        self,
        params: Iterable[nn.Parameter],
        optimizer_class: type[torch.optim.Optimizer] = torch.optim.Adam,
        **kwargs: Any,
    ) -> None:
        if optimizer_class not in self.ELEMENTWISE:
            raise ValueError(
                "FlatOptimizer: optimizer_class must be torch.optim.Adam or torch.optim.AdamW "
                f"(element-wise updates), got {getattr(optimizer_class, '__name__', optimizer_class)!r}."
            )
        params = list(params)
        if not params or any(isinstance(p, dict) for p in params):
            raise ValueError(
                "FlatOptimizer: params must be a non-empty list of tensors (one group)."
            )
        p0 = params[0]
        for p in params:
            if not isinstance(p, torch.Tensor) or p.is_sparse or not p.requires_grad:
                raise ValueError(
                    "FlatOptimizer: every parameter must be a dense tensor that requires grad."
                )
            if p.device != p0.device or p.dtype != p0.dtype:
                raise ValueError(
                    "FlatOptimizer: every parameter must share one device and dtype, got "
                    f"{p0.device}/{p0.dtype} and {p.device}/{p.dtype}."
                )
        if kwargs.get("fused") or kwargs.get("differentiable") or kwargs.get("capturable"):
            raise ValueError(
                "FlatOptimizer: fused, differentiable and capturable are not supported."
            )
        self.optimizer_class = optimizer_class
        self._kwargs = dict(kwargs)
        self._params = params
        self._plain: torch.optim.Optimizer | None = None
        self._master = nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
        self._views: list[torch.Tensor] = []
        offset = 0
        for p in params:
            n = p.numel()
            self._views.append(self._master.detach()[offset : offset + n].view_as(p))
            offset += n
        # One tensor: torch's single-tensor path, with less Python around the same kernels
        # than the multi-tensor one (the two give the same numbers, tests/test_foreach_adam.py).
        # ``foreach`` stays in the groups as asked: the state_dict and a plain take-over use it.
        self._inner = optimizer_class([self._master], **{**kwargs, "foreach": False})
        self._initialised = False
        super().__init__(params, {**self._inner.defaults, "foreach": kwargs.get("foreach")})
        self._initialised = True
        self._stamp = self._stamps()

    # ------------------------------------------------------------------ state
    @property
    def flat(self) -> bool:
        """Whether the flat copy is in use (``False``: the plain optimiser took over)."""
        return self._plain is None

    def _stamps(self) -> list[tuple[int, int]]:
        return [(p.data_ptr(), p._version) for p in self._params]

    def _hyper(self) -> dict[str, Any]:
        return {k: v for k, v in self.param_groups[0].items() if k != "params"}

    def _sync_master(self) -> None:
        # A parameter changed outside the optimiser: take its values (same device and dtype).
        for p, v in zip(self._params, self._views, strict=True):
            if p.device != v.device or p.dtype != v.dtype:
                raise RuntimeError(
                    f"FlatOptimizer: a parameter moved to {p.device}/{p.dtype} after the optimiser "
                    f"was built on {v.device}/{v.dtype}; build the optimiser after moving the model."
                )
        with torch.no_grad():
            self._master.copy_(torch.cat([p.detach().reshape(-1) for p in self._params]))
        self._stamp = self._stamps()

    def _per_param_state(self) -> dict[int, dict[str, Any]]:
        flat = self._inner.state.get(self._master)
        if not flat:
            return {}
        n = self._master.numel()
        out = {}
        for i, (p, v) in enumerate(zip(self._params, self._views, strict=True)):
            offset = v.storage_offset() - self._master.storage_offset()
            out[i] = {
                k: (
                    s[offset : offset + p.numel()].view_as(p).clone()
                    if isinstance(s, torch.Tensor) and s.ndim == 1 and s.shape[0] == n
                    else (s.clone() if isinstance(s, torch.Tensor) else s)
                )
                for k, s in flat.items()
            }
        return out

    def _become_plain(self, state_dict: dict[str, Any] | None = None) -> torch.optim.Optimizer:
        if self._plain is None:
            sd = self.state_dict() if state_dict is None else state_dict
            # The optimiser's own arguments only: a group may carry the caller's keys too
            # (train_ppo's ``name``, ``base_lr``), which ``load_state_dict`` restores.
            hyper = {k: v for k, v in self._hyper().items() if k in self.defaults}
            plain = self.optimizer_class(self._params, **{**self._kwargs, **hyper})
            plain.load_state_dict(sd)
            self._plain = plain
            # Schedulers and loops read ``param_groups``: the plain optimiser's from now on.
            self.param_groups = plain.param_groups
            self.state = plain.state
            self._inner = self._master = None  # type: ignore[assignment]
            self._views = []
        return self._plain

    def state_dict(self) -> dict[str, Any]:
        """The plain optimiser's format: per-parameter state, one parameter group."""
        if self._plain is not None:
            return self._plain.state_dict()
        sd = super().state_dict()  # param_groups packed as the plain optimiser packs them
        sd["state"] = self._per_param_state()
        return sd

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Loads a state in the plain optimiser's format (e.g. a checkpoint of either)."""
        if self._plain is not None:
            self._plain.load_state_dict(state_dict)
            return
        groups = state_dict.get("param_groups")
        if not isinstance(groups, list) or len(groups) != 1:
            raise ValueError(
                "FlatOptimizer.load_state_dict: the state has "
                f"{len(groups) if isinstance(groups, list) else 'no'} parameter groups; expected 1."
            )
        n = len(self._params)
        if len(groups[0].get("params", ())) != n:
            raise ValueError(
                "loaded state dict contains a parameter group that doesn't match the size of "
                f"optimizer's group ({len(groups[0].get('params', ()))} against {n} parameters)."
            )
        index = list(groups[0]["params"])
        state = state_dict.get("state", {})
        per = [state.get(i) for i in index]
        steps = {float(s["step"]) if s and "step" in s else None for s in per}
        keys = {tuple(s) if s else () for s in per}
        if (
            (any(s is None for s in per) and any(s is not None for s in per))
            or len(steps) > 1
            or len(keys) > 1
        ):
            self._become_plain(state_dict)  # parameters at different steps: no common flat state
            return
        hyper = {k: v for k, v in groups[0].items() if k != "params"}
        flat_state: dict[int, dict[str, Any]] = {}
        if per and per[0] is not None:
            flat_state[0] = {}
            for k, s0 in per[0].items():
                if (
                    isinstance(s0, torch.Tensor)
                    and s0.shape == self._params[0].shape
                    and k != "step"
                ):
                    parts = [s[k] for s in per]
                    for p, t in zip(self._params, parts, strict=True):
                        if t.shape != p.shape:
                            raise ValueError(
                                f"FlatOptimizer.load_state_dict: state {k!r} has shape "
                                f"{tuple(t.shape)} for a parameter of shape {tuple(p.shape)}."
                            )
                    flat_state[0][k] = torch.cat([t.reshape(-1) for t in parts])
                else:
                    flat_state[0][k] = s0
        self._inner.load_state_dict(
            {"state": flat_state, "param_groups": [{**hyper, "foreach": False, "params": [0]}]}
        )
        self.param_groups[0].update(hyper)

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """Adds a group: the plain optimiser takes over (the flat copy holds one group)."""
        if not getattr(self, "_initialised", False):
            super().add_param_group(param_group)
            return
        self._become_plain().add_param_group(param_group)

    def zero_grad(self, set_to_none: bool = True) -> None:
        if self._plain is not None:
            self._plain.zero_grad(set_to_none)
            return
        super().zero_grad(set_to_none)

    # ------------------------------------------------------------------ step
    def step(self, closure: Callable[[], float] | None = None) -> Any:
        """One update of every parameter (flat, or by the plain optimiser)."""
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        if self._plain is not None:
            self._plain.step()
            return loss
        grads = [p.grad for p in self._params]
        if any(g is None or g.is_sparse for g in grads):
            # torch skips parameters without a gradient; from here their step counts part.
            self._become_plain().step()
            return loss
        if self._stamps() != self._stamp:
            self._sync_master()
        inner_group = self._inner.param_groups[0]
        for k, v in self.param_groups[0].items():  # an lr scheduler edits these
            if k != "params" and k != "foreach":
                inner_group[k] = v
        master = self._master
        master.grad = torch.cat([g.reshape(-1) for g in grads])
        self._inner.step()
        master.grad = None
        with torch.no_grad():
            torch._foreach_copy_(self._params, self._views)
        self._stamp = self._stamps()
        return loss
