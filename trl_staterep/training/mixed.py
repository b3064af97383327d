"""One training stream from several: each batch is one batch of every part, concatenated.

For a model shared by several tasks (write-up 000's multi-task setting): every task keeps its
own sampler settings (e.g. Algorithm 1's ``endpoint_window`` suited to its trajectory lengths)
and its own share of each batch (its batch size), instead of one sampler over the pooled
trajectories, where a task's share would follow its trajectory count. Windows are concatenated,
so the parts must agree on ``num_intermediate``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from trl_staterep.training.datasets import EncoderData

__all__ = ["MixedData"]


class MixedData(EncoderData):
    """Batches that concatenate one batch of each part (same kind, keys, observation shape and
    ``num_intermediate``).

    An epoch is as many steps as the shortest part's epoch (each part reseeds itself per
    epoch, so no part repeats its own batches). The previews and eval sets are the first
    part's; ``info["parts"]`` holds every part's info.

    Args:
        parts: ``{name: EncoderData}``, at least one, e.g. one ``WindowData`` per task.

    Example:
        >>> from trl_staterep.training import WindowData
        >>> a = TensorDict({"observation": torch.randn(4, 30, 8),
        ...                 "mask": torch.ones(4, 30, dtype=torch.bool)}, [4])
        >>> b = TensorDict({"observation": torch.randn(6, 5, 8),
        ...                 "mask": torch.ones(6, 5, dtype=torch.bool)}, [6])
        >>> data = MixedData({"a": WindowData(a, batch_size=3, num_intermediate=4),
        ...                   "b": WindowData(b, batch_size=2, num_intermediate=4,
        ...                                   endpoint_window=1)})
        >>> next(data.batches(0))["intermediate"].shape
        torch.Size([5, 4, 8])
    """

    def __init__(self, parts: Mapping[str, EncoderData]) -> None:
        if not isinstance(parts, Mapping) or not parts:
            raise ValueError(
                f"MixedData: parts must be a non-empty {{name: EncoderData}}, got {parts!r}"
            )
        self.parts = dict(parts)
        first_name, first = next(iter(self.parts.items()))
        for name, part in self.parts.items():
            if not isinstance(part, EncoderData):
                raise ValueError(
                    f"MixedData: parts[{name!r}] must be an EncoderData, got {type(part).__name__}"
                )
            if part.kind != first.kind or tuple(part.keys) != tuple(first.keys):
                raise ValueError(
                    f"MixedData: parts[{name!r}] is {part.kind!r} data with keys {part.keys}, "
                    f"parts[{first_name!r}] {first.kind!r} with {first.keys}; mix one kind only"
                )
            if part.input_fields() != first.input_fields():
                raise ValueError(
                    f"MixedData: parts[{name!r}] has observations {part.input_fields()}, "
                    f"parts[{first_name!r}] {first.input_fields()}; give every part the same "
                    "observation shape (e.g. one image size)"
                )
            n, n_first = (
                getattr(part, "num_intermediate", None),
                getattr(first, "num_intermediate", None),
            )
            if n != n_first:
                raise ValueError(
                    f"MixedData: parts[{name!r}] has num_intermediate={n}, parts[{first_name!r}] "
                    f"{n_first}; batches concatenate windows, so give every part the same"
                )
        self.kind, self.keys = first.kind, first.keys
        self.frame_key = first.frame_key
        self.seed = first.seed
        self.steps_per_epoch = min(p.steps_per_epoch for p in self.parts.values())
        self.info = {
            "kind": f"mixed {self.kind}",
            "parts": {n: dict(p.info) for n, p in self.parts.items()},
        }

    def batches(self, epoch: int) -> Iterator[TensorDictBase]:
        streams = [p.batches(epoch) for p in self.parts.values()]
        for _ in range(self.steps_per_epoch):
            bs = [next(s) for s in streams]
            yield TensorDict(
                {k: torch.cat([b[k] for b in bs]) for k in self.keys},
                batch_size=[sum(b.batch_size[0] for b in bs)],
            )

    def preview(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        return next(iter(self.parts.values())).preview(*args, **kwargs)

    def eval_set(self, n: int = 512) -> dict[str, Any]:
        return next(iter(self.parts.values())).eval_set(n)

    def input_fields(self) -> dict[str, int]:
        return next(iter(self.parts.values())).input_fields()
