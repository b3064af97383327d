"""Siamese contrastive loss (write-up 002, eq. 5) and the Hadsell et al. (2006) form."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.objectives.action import _pair_distances, latent_distance
from trl_staterep.objectives.common import RepresentationLoss, encode
from trl_staterep.objectives.registry import LossRequest, register_loss_family

FORMS = ("writeup", "hadsell")


class ContrastiveLoss(RepresentationLoss):
    """Pairwise margin loss on encoder outputs; no decoder.

    ``form="writeup"`` (eq. 5, margin ``m = 0.5``)::

        L = 1/2 * max(0, m - ||z_i - z_j||^2)   if a = 1 (action pair: dissimilar)
        L = 1/2 * ||z_i - z_j||^2               if a = 0 (no-action pair: similar)

    ``form="hadsell"`` (the follow-up code: L2-normalised embeddings, margin 1)::

        L = 1/2 * max(0, m - ||z_i - z_j||)^2   if a = 1
        L = 1/2 * ||z_i - z_j||^2               if a = 0

    The codes are the encoder's deterministic output (the mean of a Gaussian head).

    ``batch_negatives = w > 0`` (not in the write-up) adds ``w`` times the dissimilar term for
    each ``image1`` against the *next* row's ``image2`` (the batch rolled by one). Eq. 5 only
    pushes apart states one action apart; nothing keeps two states two actions apart from
    drifting together, and HDBSCAN then merges them (measured on D_f: ``(0, 1, 3)`` and
    ``(0, 3, 1)``, results/lsr_box_stacking.md). Rows of a shuffled pair batch mostly show
    different states, so the rolled pairs are treated as dissimilar; the few that share a
    state (about 1 in 12 on box stacking) are wrongly pushed apart, which ``w`` trades off.

    Args:
        encoder: a :class:`~trl_staterep.modules.StateEncoder` (e.g. family ``"siamese"``)
            or any module ``[N, *x] -> [N, d]``.
        form: ``"writeup"`` or ``"hadsell"``.
        margin: ``m``; ``None`` gives 0.5 (writeup) or 1.0 (hadsell).
        normalize: L2-normalise the codes first; ``None`` gives False (writeup) or True
            (hadsell).
        batch_negatives: weight ``w >= 0`` of the rolled-batch dissimilar term (0: eq. 5
            alone, the write-up). The rows of any batch shape are rolled as one flat batch
            (``[T, B]`` gives what ``[T * B]`` gives); a single pair gets no such term.
        reduction: ``"mean"`` or ``"sum"`` over pairs.
        validate_inputs: check inputs for NaN and range.

    Returns (``forward``):
        ``loss_contrastive`` and diagnostics ``distance_action`` / ``distance_no_action``
        (mean Euclidean distance per pair type, NaN if absent) and ``margin``; with
        ``batch_negatives > 0`` also ``distance_batch_negative`` (mean over rolled pairs, NaN
        for a single pair).

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "siamese", "latent_dim": 12, "image_size": 32})
        >>> loss = ContrastiveLoss(enc)
        >>> td = TensorDict({"image1": torch.rand(4, 3, 32, 32), "image2": torch.rand(4, 3, 32, 32),
        ...     "action": torch.tensor([1, 0, 1, 0])}, [4])
        >>> loss(td)["loss_contrastive"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys.

        Attributes:
            image1: first observation of each pair.
            image2: second observation of each pair.
            action: 1 if an action separates the two (dissimilar), 0 if not (similar).
        """

        image1: NestedKey = "image1"
        image2: NestedKey = "image2"
        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: nn.Module,
        *,
        form: str = "writeup",
        margin: float | None = None,
        normalize: bool | None = None,
        batch_negatives: float = 0.0,
        reduction: str = "mean",
        validate_inputs: bool = True,
    ) -> None:
        super().__init__(reduction=reduction, validate_inputs=validate_inputs)
        if form not in FORMS:
            raise ValueError(f"form must be one of {list(FORMS)}, got {form!r}.")
        if margin is None:
            margin = 0.5 if form == "writeup" else 1.0
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not margin > 0:
            raise ValueError(f"margin must be a number > 0, got {margin!r}.")
        if (
            isinstance(batch_negatives, bool)
            or not isinstance(batch_negatives, (int, float))
            or not batch_negatives >= 0
        ):
            raise ValueError(f"batch_negatives must be a number >= 0, got {batch_negatives!r}.")
        self.encoder = encoder
        self.batch_negatives = float(batch_negatives)
        self.form = form
        self.margin = float(margin)
        self.normalize = (form == "hadsell") if normalize is None else bool(normalize)

    def _output_keys(self) -> list[str]:
        # distance_batch_negative: with batch_negatives > 0, on the batches it applies to
        negatives = ["distance_batch_negative"] if self.batch_negatives > 0 else []
        return ["loss_contrastive", "distance_action", "distance_no_action", *negatives, "margin"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        spec = getattr(self.encoder, "input_spec", None)
        x1 = self._read(tensordict, keys.image1, spec)
        x2 = self._read(tensordict, keys.image2, spec)
        if x1.shape != x2.shape:
            raise ValueError(
                f"ContrastiveLoss: {keys.image1!r} {list(x1.shape)} and {keys.image2!r} "
                f"{list(x2.shape)} differ in shape."
            )
        event_ndim = self._event_ndim(self.encoder, x1, tensordict.batch_dims, keys.image1)
        batch = x1.shape[: x1.ndim - event_ndim]
        a = self._read_action(tensordict, keys.action, batch)
        z, _ = encode(self.encoder, torch.stack([x1, x2], 0), event_ndim)
        if self.normalize:
            z = F.normalize(z, dim=-1)
        sq = latent_distance(z[0], z[1], "l2_squared")
        per_pair = 0.5 * (a * self._dissimilar(z[0], z[1], sq) + (1 - a) * sq)
        extra = {}
        if self.batch_negatives > 0:
            # over all rows, whatever the batch shape: a collector's [T, B] batch gets the
            # term that its flattened [T * B] form gets
            za, zb = z[0].reshape(-1, z.shape[-1]), z[1].reshape(-1, z.shape[-1])
            if za.shape[0] > 1:
                other = torch.roll(zb, 1, dims=0)
                rolled = latent_distance(za, other, "l2_squared")
                term = self._dissimilar(za, other, rolled).reshape(per_pair.shape)
                per_pair = per_pair + self.batch_negatives * 0.5 * term
                extra["distance_batch_negative"] = rolled.detach().sqrt().mean()
            else:  # one pair: no other row to push away from
                extra["distance_batch_negative"] = torch.tensor(float("nan"), device=sq.device)
        out = {"loss_contrastive": self._reduce(per_pair)}
        out.update(_pair_distances(sq.detach().sqrt(), a))
        out.update(extra)
        out["margin"] = torch.tensor(self.margin, device=sq.device)
        return TensorDict(out, batch_size=[])

    def _dissimilar(self, za: torch.Tensor, zb: torch.Tensor, sq: torch.Tensor) -> torch.Tensor:
        # The form's dissimilar-pair term (sq: the squared distance, already computed).
        if self.form == "writeup":
            return torch.relu(self.margin - sq)
        return torch.relu(self.margin - latent_distance(za, zb, "l2")) ** 2


def _build_contrastive(req: LossRequest) -> ContrastiveLoss:
    options = dict(req.options)
    return ContrastiveLoss(req.encoder, margin=options.pop("margin", None), **options)


register_loss_family(
    "contrastive",
    _build_contrastive,
    options=("form", "margin", "normalize", "batch_negatives", "reduction", "validate_inputs"),
    data="pairs",
    needs_decoder=False,
    schema="trl_staterep.configs:ContrastiveModel",
)
