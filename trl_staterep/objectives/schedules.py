"""Weight schedules for loss coefficients (beta for the KL term, gamma for the action term).

A schedule maps the loss's ``global_step`` (advanced by ``loss.step()``; the training loop
decides whether a step is a batch or an epoch) to a float. Three kinds:

* :class:`ConstantSchedule` - a fixed value.
* :class:`LinearSchedule` - ``before`` until ``delay``, then linear from ``start`` to
  ``end`` over ``steps``, then ``end``: a beta warm-up (write-up 002: beta 0 -> 1.5) and
  write-up 002's gamma (0 for a 50-epoch warm-up, then 40 -> 100) are both this.
* :class:`CyclicSchedule` - cyclical annealing (Fu et al. 2019): each cycle ramps from
  ``low`` to ``high`` over the first ``ratio`` of the cycle, then holds ``high``.

:func:`make_schedule` builds one from a float or a config mapping (Hydra-friendly).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from typing import Any


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}.")
    return float(value)


def _count(name: str, value: Any, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}.")
    return value


class Schedule:
    """Base class: ``schedule(step) -> float``."""

    def __call__(self, step: int) -> float:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """A config mapping that :func:`make_schedule` turns back into this schedule."""
        raise NotImplementedError


class ConstantSchedule(Schedule):
    """A fixed value.

    Example:
        >>> ConstantSchedule(0.5)(1000)
        0.5
    """

    def __init__(self, value: float) -> None:
        self.value = _number("value", value)

    def __call__(self, step: int) -> float:
        return self.value

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "constant", "value": self.value}

    def __repr__(self) -> str:
        return f"ConstantSchedule({self.value})"


class LinearSchedule(Schedule):
    """``before`` for ``step < delay``, then ``start -> end`` linearly over ``steps``, then ``end``.

    Args:
        start: value at ``step == delay``.
        end: value from ``step >= delay + steps`` on.
        steps: length of the ramp (0 jumps straight to ``end`` at ``delay``).
        delay: number of warm-up steps before the ramp.
        before: value during the warm-up (default ``start``).

    Example:
        >>> beta = LinearSchedule(0.0, 1.5, steps=100)          # write-up 002's beta
        >>> beta(0), beta(50), beta(500)
        (0.0, 0.75, 1.5)
        >>> gamma = LinearSchedule(40.0, 100.0, steps=450, delay=50, before=0.0)
        >>> gamma(49), gamma(50), gamma(500)
        (0.0, 40.0, 100.0)
    """

    def __init__(
        self, start: float, end: float, steps: int, delay: int = 0, before: float | None = None
    ) -> None:
        self.start = _number("start", start)
        self.end = _number("end", end)
        self.steps = _count("steps", steps)
        self.delay = _count("delay", delay)
        self.before = self.start if before is None else _number("before", before)

    def __call__(self, step: int) -> float:
        if step < self.delay:
            return self.before
        if self.steps == 0:
            return self.end
        frac = min(1.0, (step - self.delay) / self.steps)
        return self.start + frac * (self.end - self.start)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "linear",
            "start": self.start,
            "end": self.end,
            "steps": self.steps,
            "delay": self.delay,
            "before": self.before,
        }

    def __repr__(self) -> str:
        return (
            f"LinearSchedule(start={self.start}, end={self.end}, steps={self.steps}, "
            f"delay={self.delay}, before={self.before})"
        )


class CyclicSchedule(Schedule):
    """Cyclical annealing: within each ``period``, ramp ``low -> high`` over ``ratio * period``.

    Args:
        low: value at the start of each cycle.
        high: value held for the rest of the cycle.
        period: cycle length in steps (>= 1).
        ratio: fraction of the cycle spent ramping, in (0, 1].
        cycles: number of cycles; after them the value stays ``high`` (None: forever).

    Example:
        >>> s = CyclicSchedule(0.0, 1.0, period=10, ratio=0.5)
        >>> [s(i) for i in (0, 1, 5, 9, 10)]
        [0.0, 0.2, 1.0, 1.0, 0.0]
    """

    def __init__(
        self, low: float, high: float, period: int, ratio: float = 0.5, cycles: int | None = None
    ) -> None:
        self.low = _number("low", low)
        self.high = _number("high", high)
        self.period = _count("period", period, minimum=1)
        self.ratio = _number("ratio", ratio)
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {ratio!r}.")
        self.cycles = None if cycles is None else _count("cycles", cycles, minimum=1)

    def __call__(self, step: int) -> float:
        if self.cycles is not None and step >= self.cycles * self.period:
            return self.high
        pos = (step % self.period) / (self.period * self.ratio)
        return self.low + min(1.0, pos) * (self.high - self.low)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "cyclic",
            "low": self.low,
            "high": self.high,
            "period": self.period,
            "ratio": self.ratio,
            "cycles": self.cycles,
        }

    def __repr__(self) -> str:
        return (
            f"CyclicSchedule(low={self.low}, high={self.high}, period={self.period}, "
            f"ratio={self.ratio}, cycles={self.cycles})"
        )


_KINDS: dict[str, type[Schedule]] = {
    "constant": ConstantSchedule,
    "linear": LinearSchedule,
    "cyclic": CyclicSchedule,
}

ScheduleLike = float | int | Schedule | Mapping[str, Any] | Callable[[int], float]


# The values a built-in schedule takes lie between these attributes (piecewise linear).
_EXTREMES = {
    "ConstantSchedule": ("value",),
    "LinearSchedule": ("start", "end", "before"),
    "CyclicSchedule": ("low", "high"),
}


def make_schedule(
    spec: ScheduleLike, name: str = "schedule", *, minimum: float | None = None
) -> Schedule | Callable[[int], float]:
    """Builds a schedule from a number, a schedule, a callable, or a mapping with ``kind``.

    Args:
        spec: ``0.5``; a :class:`Schedule`; any ``callable(step) -> float``; or
            ``{"kind": "constant"|"linear"|"cyclic", **kwargs}`` (the class's arguments).
        name: the coefficient's name, for error messages (``"beta"``, ``"gamma"``).
        minimum: the smallest value the coefficient may take (e.g. 0 for a loss weight):
            numbers and built-in schedules are checked here, other callables when evaluated
            by the loss.

    Raises:
        ValueError: a malformed spec, or a value below ``minimum`` (naming ``name``).

    Example:
        >>> make_schedule({"kind": "linear", "start": 0.0, "end": 1.0, "steps": 10})(5)
        0.5
        >>> make_schedule(2.0)(7)
        2.0
        >>> make_schedule(-1, "beta", minimum=0.0)
        Traceback (most recent call last):
        ...
        ValueError: beta must be a finite number >= 0.0, got -1
    """
    schedule = _make_schedule(spec, name)
    if minimum is not None:
        for attr in _EXTREMES.get(type(schedule).__name__, ()):
            value = getattr(schedule, attr, None)
            if value is not None and value < minimum:
                shown = spec if isinstance(spec, (int, float)) else f"{schedule!r} ({attr}={value})"
                raise ValueError(f"{name} must be a finite number >= {minimum}, got {shown}")
    return schedule


def _make_schedule(spec: ScheduleLike, name: str) -> Schedule | Callable[[int], float]:
    if isinstance(spec, Schedule):
        return spec
    if isinstance(spec, bool):
        raise ValueError(
            f"{name} must be a number, a schedule or a mapping with 'kind', got {spec!r}."
        )
    if isinstance(spec, (int, float)):
        return ConstantSchedule(_number(name, spec))
    if isinstance(spec, Mapping):
        kwargs = dict(spec)
        kind = kwargs.pop("kind", None)
        if kind not in _KINDS:
            raise ValueError(
                f"{name} schedule 'kind' must be one of {sorted(_KINDS)}, got {kind!r}."
            )
        try:
            return _KINDS[kind](**kwargs)
        except TypeError as err:
            raise ValueError(f"{name} schedule {dict(spec)!r}: {err}") from err
    if callable(spec):
        return spec
    raise ValueError(f"{name} must be a number, a schedule or a mapping with 'kind', got {spec!r}.")


def fit_to_training(spec: Any, units: int, warmup_fraction: float = 0.0) -> Any:
    """A linear schedule mapping with ``steps`` / ``delay`` left ``None``, laid over a
    training of ``units`` schedule units (epochs or optimiser steps); anything else as given.

    Unit ``u`` (from 0) trains at schedule step ``u``, so the ramp gets ``units - 1 - delay``
    steps: the last unit trains at ``end`` (write-up 002: "beta scheduled 0 -> 1.5 over
    training"). A ``delay`` of ``None`` is ``round(warmup_fraction * units)`` (write-up 002's
    gamma: 50 warm-up epochs of 500, 0.1).

    Example:
        >>> gamma = {"kind": "linear", "start": 40.0, "end": 100.0, "steps": None,
        ...          "delay": None, "before": 0.0}
        >>> fitted = fit_to_training(gamma, 10, warmup_fraction=0.1)
        >>> fitted["delay"], fitted["steps"], [make_schedule(fitted)(u) for u in (0, 1, 9)]
        (1, 8, [0.0, 40.0, 100.0])
        >>> fit_to_training(0.5, 10)
        0.5
    """
    if not isinstance(spec, Mapping) or spec.get("kind") != "linear":
        return spec
    units = _count("units", units, 1)
    out = dict(spec)
    if "delay" in out and out["delay"] is None:
        out["delay"] = int(round(_number("warmup_fraction", warmup_fraction) * units))
    if out.get("steps") is None:
        out["steps"] = max(units - 1 - int(out.get("delay") or 0), 0)  # 0: end at once
    return out


def check_fits_training(
    schedule: Any,
    name: str,
    units: int,
    unit: str = "step",
    *,
    steps: int | None = None,
    steps_per_epoch: int | None = None,
) -> None:
    """Refuse a linear schedule that never leaves its warm-up within ``units`` training units.

    ``python recipes/train_encoder.py model=vae_a`` with a 50-epoch gamma warm-up and 20
    epochs trained a VAE-A whose action loss never acted; this names the schedule instead.
    A ramp cut short by more than 1 % of its span (it ends after the last unit) is allowed,
    with a warning.

    Args:
        schedule: the schedule (only a :class:`LinearSchedule` is checked).
        name: its name in the messages (``"beta"``, ``"gamma"``).
        units: the schedule units the training runs (its last epoch counted when a ``steps``
            limit cuts it).
        unit: ``"step"`` or ``"epoch"``.
        steps: the training's optimiser-step limit, if any.
        steps_per_epoch: the batches of an epoch. With ``unit="epoch"`` and ``steps``, a
            limit that stops training inside an epoch is named in the warning (that epoch
            stays incomplete) rather than counted as a whole epoch.

    Raises:
        ValueError: the schedule waits at least ``units`` units before its ramp.

    Example:
        >>> check_fits_training(LinearSchedule(40.0, 100.0, steps=50, delay=50, before=0.0),
        ...                     "gamma", 20, "epoch")
        Traceback (most recent call last):
        ...
        ValueError: gamma waits 50 epochs at 0.0 before its ramp, but training runs 20 epochs: it would stay 0.0 throughout. Shorten its delay, train longer, or leave its steps and delay null to lay it over the training.
    """
    if not isinstance(schedule, LinearSchedule) or units < 1:
        return
    if schedule.delay >= units and schedule.before != schedule.end:
        raise ValueError(
            f"{name} waits {schedule.delay} {unit}s at {schedule.before} before its ramp, but "
            f"training runs {units} {unit}s: it would stay {schedule.before} throughout. "
            "Shorten its delay, train longer, or leave its steps and delay null to lay it over "
            "the training."
        )
    last = units - 1
    short = abs(schedule.end - schedule(last))
    # A ramp cut short by a rounding's worth (a 2000-step ramp over 2000 steps) says nothing.
    if schedule.delay + schedule.steps > last and short > 0.01 * abs(schedule.end - schedule.start):
        # In counts, not the schedule's 0-based index: "ends at epoch 0" read as no training
        # for a run that a `steps` limit stopped inside its first epoch.
        ends = f"runs {units} {unit}s"
        if unit == "epoch" and steps is not None and steps_per_epoch:
            into = steps - (units - 1) * steps_per_epoch  # batches of the last epoch trained
            if 0 < into < steps_per_epoch:
                ends = (
                    f"stops after {steps} steps, {into} of the {steps_per_epoch} batches into "
                    f"epoch {units}, which stays incomplete"
                )
        warnings.warn(
            f"{name} ramps {schedule.start} -> {schedule.end} until {unit} "
            f"{schedule.delay + schedule.steps}, but training {ends}: it reaches only "
            f"{schedule(last):.4g}.",
            stacklevel=2,
        )
