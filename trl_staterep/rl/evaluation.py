"""Deterministic policy evaluation with confidence intervals.

:func:`evaluate_policy` runs whole episodes with the policy's deterministic action (the
``TanhNormal``'s ``tanh(loc)``) under ``set_exploration_type(DETERMINISTIC)`` and
``torch.no_grad()``, and reports the mean episode reward with a Student-t interval, the mean
episode length and the success rate with a Wilson score interval (binomial: sensible at 0/n
and n/n, where the normal approximation collapses to a zero-width interval).

For means over seeds use :func:`t_interval` (few seeds, roughly normal) or
:func:`bootstrap_interval` (percentile bootstrap; no normality assumption, but with three
seeds it is too narrow -- prefer the t-interval there).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.modules.common import eval_mode

__all__ = [
    "EvalResult",
    "bootstrap_interval",
    "evaluate_gym_policy",
    "evaluate_policy",
    "image_strip",
    "summarise_episodes",
    "t_interval",
    "wilson_interval",
]


def _check_confidence(confidence: float) -> float:
    if not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    return float(confidence)


def _check_num_episodes(caller: str, num_episodes: Any) -> None:
    if isinstance(num_episodes, bool) or not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"{caller}: num_episodes must be an int >= 1, got {num_episodes!r}")


def _normal_quantile(p: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(p))


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``.

    Args:
        successes: number of successes (0 <= successes <= n).
        n: number of trials (>= 1).
        confidence: coverage, e.g. 0.95.

    Returns:
        ``(low, high)`` within ``[0, 1]``; it always contains ``successes / n``.

    Example:
        >>> lo, hi = wilson_interval(42, 100)
        >>> round(lo, 3), round(hi, 3)
        (0.328, 0.518)
        >>> wilson_interval(0, 10)[0]
        0.0
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"wilson_interval: n must be an int >= 1, got {n!r}")
    if not isinstance(successes, (int, np.integer)) or not 0 <= successes <= n:
        raise ValueError(
            f"wilson_interval: successes must be an int in [0, {n}], got {successes!r}"
        )
    z = _normal_quantile(0.5 + _check_confidence(confidence) / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Clamp rounding noise so the interval always holds p (and 0 at 0/n, 1 at n/n).
    return max(0.0, min(centre - half, p)), min(1.0, max(centre + half, p))


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Student-t confidence interval of the mean of ``values``.

    With one value the interval is ``(nan, nan)`` (no spread to estimate).

    Example:
        >>> lo, hi = t_interval([0.4, 0.5, 0.6])
        >>> round(lo, 3), round(hi, 3)
        (0.252, 0.748)
    """
    from scipy.stats import t

    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0 or not np.isfinite(x).all():
        raise ValueError(
            f"t_interval: values must be a non-empty 1-D list of finite numbers, got {values!r}"
        )
    conf = _check_confidence(confidence)
    if x.size == 1:
        return float("nan"), float("nan")
    mean, sem = float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size))
    half = float(t.ppf(0.5 + conf / 2, df=x.size - 1)) * sem
    return mean - half, mean + half


def bootstrap_interval(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean of ``values``.

    Example:
        >>> lo, hi = bootstrap_interval([0.4, 0.5, 0.6, 0.5, 0.45])
        >>> lo <= 0.49 <= hi
        True
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0 or not np.isfinite(x).all():
        raise ValueError(
            f"bootstrap_interval: values must be a non-empty 1-D list of finite numbers, got {values!r}"
        )
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 1:
        raise ValueError(
            f"bootstrap_interval: n_resamples must be an int >= 1, got {n_resamples!r}"
        )
    conf = _check_confidence(confidence)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - conf / 2, 0.5 + conf / 2])
    return float(lo), float(hi)


@dataclass
class EvalResult:
    """Outcome of :func:`evaluate_policy`.

    Attributes:
        num_episodes: episodes run.
        mean_reward: mean summed episode reward (KukaGrasp: the grasp success rate).
        reward_ci: Student-t interval of ``mean_reward``.
        mean_length: mean episode length in steps.
        success_rate: fraction of episodes whose reward exceeds the success threshold
            (None without a threshold).
        success_ci: Wilson interval of ``success_rate``.
        confidence: the intervals' coverage.
        rewards: per-episode rewards.
        lengths: per-episode lengths.
    """

    num_episodes: int
    mean_reward: float
    reward_ci: tuple[float, float]
    mean_length: float
    success_rate: float | None
    success_ci: tuple[float, float] | None
    confidence: float
    rewards: list[float] = field(repr=False)
    lengths: list[int] = field(repr=False)

    def to_dict(self, prefix: str = "") -> dict[str, Any]:
        """Flat JSON-friendly dict (per-episode lists included) with optional key prefix."""
        d = asdict(self)
        d["reward_ci"] = list(self.reward_ci)
        d["success_ci"] = None if self.success_ci is None else list(self.success_ci)
        return {f"{prefix}{k}": v for k, v in d.items()}

    def scalars(self, prefix: str = "eval/") -> dict[str, float]:
        """The scalar metrics for a logger (``eval/mean_reward``, ``eval/success_rate`` ...)."""
        out = {
            f"{prefix}mean_reward": self.mean_reward,
            f"{prefix}mean_length": self.mean_length,
            f"{prefix}episodes": float(self.num_episodes),
        }
        if not math.isnan(self.reward_ci[0]):
            out[f"{prefix}reward_ci_low"], out[f"{prefix}reward_ci_high"] = self.reward_ci
        if self.success_rate is not None:
            out[f"{prefix}success_rate"] = self.success_rate
            out[f"{prefix}success_ci_low"], out[f"{prefix}success_ci_high"] = self.success_ci
        return out


def image_strip(frames: torch.Tensor, max_frames: int = 20) -> np.ndarray:
    """Concatenate up to ``max_frames`` uint8 HWC frames ``[T, H, W, C]`` side by side.

    Example:
        >>> image_strip(torch.zeros(5, 8, 8, 3, dtype=torch.uint8)).shape
        (8, 40, 3)
    """
    if frames.ndim != 4 or frames.dtype != torch.uint8:
        raise ValueError(
            f"image_strip: expected uint8 frames [T, H, W, C], got {frames.dtype} {list(frames.shape)}"
        )
    frames = frames[:max_frames].cpu()
    return torch.cat(list(frames), dim=1).numpy()


def evaluate_policy(
    env,
    policy,
    num_episodes: int = 100,
    seed: int | None = 0,
    *,
    success_threshold: float | None = 0.5,
    max_steps: int = 10_000,
    confidence: float = 0.95,
    pixels_key: str = "pixels",
    logger=None,
    image_name: str | None = None,
    step: int | None = None,
    progress: bool = False,
) -> EvalResult:
    """Run ``num_episodes`` deterministic episodes and summarise them with intervals.

    Args:
        env: an unbatched TorchRL env (batch size ``()``) with the observations the policy
            reads; it must end its episodes by itself (``done``) within ``max_steps``.
        policy: a TensorDict module writing ``action`` (e.g. the PPO actor).
        num_episodes: episodes to run (write-up 001: 100).
        seed: seeds the env once before the first episode (None keeps its RNG).
        success_threshold: an episode is a success when its reward exceeds this; None
            reports no success rate.
        max_steps: safety cap on one episode's length.
        confidence: coverage of the intervals.
        pixels_key: key of the frames for the image strip.
        logger: a ``RunLogger``; with ``image_name`` the first episode's frames are logged
            as one PNG strip.
        image_name: name of the strip (e.g. ``"eval/episode_train"``).
        step: logger step of the strip.
        progress: show a tqdm bar over episodes.

    Returns:
        An :class:`EvalResult`.

    Raises:
        ValueError: batched env, bad ``num_episodes``, an episode that does not end
            within ``max_steps``, or a NaN/inf reward (the message names the key
            ``("next", "reward")``, the episode and the step, both counted from 0).

    Example:
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from trl_staterep.envs import make_env
        >>> env = make_env("PointMassPush", image_size=16, max_episode_steps=5)
        >>> res = evaluate_policy(env, RandomPolicy(env.action_spec), num_episodes=3,
        ...                       success_threshold=None)
        >>> res.num_episodes, res.mean_length
        (3, 5.0)
    """
    from tqdm.auto import tqdm

    _check_num_episodes("evaluate_policy", num_episodes)
    if tuple(env.batch_size) != ():
        raise ValueError(
            f"evaluate_policy: expected an unbatched env (batch size ()), got {tuple(env.batch_size)}"
        )
    if seed is not None:
        env.set_seed(int(seed))
    rewards: list[float] = []
    lengths: list[int] = []
    strip = None
    # eval mode for the episodes; each submodule gets its own mode back afterwards
    mode = eval_mode(policy) if isinstance(policy, torch.nn.Module) else contextlib.nullcontext()
    with mode, torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for ep in tqdm(range(num_episodes), desc="eval", disable=not progress, leave=False):
            td = env.rollout(max_steps, policy, break_when_any_done=True, auto_cast_to_device=True)
            done = td.get(("next", "done")).reshape(-1)
            if not bool(done[-1]):
                raise ValueError(
                    f"evaluate_policy: episode {ep} did not end within max_steps={max_steps}; "
                    "raise max_steps or give the env a time limit"
                )
            reward = td.get(("next", "reward"))
            _check_rewards_finite(reward.reshape(done.numel(), -1), ep)
            rewards.append(float(reward.sum()))
            lengths.append(int(done.numel()))
            if ep == 0 and logger is not None and image_name is not None:
                frames = td.get(pixels_key, None)
                if frames is not None and frames.dtype == torch.uint8:
                    last = td.get(("next", pixels_key))[-1:]
                    strip = image_strip(torch.cat([frames, last]), max_frames=21)
    if strip is not None:
        logger.log_image(image_name, strip, step=step)
    return summarise_episodes(rewards, lengths, success_threshold, confidence)


def _check_rewards_finite(rewards: torch.Tensor, episode: int) -> None:
    """Refuse an episode's ``[T, ...]`` rewards holding NaN/inf, naming the episode and step.

    A non-finite reward would make the episode's return NaN: counted as a failure, and a
    mean whose interval ``t_interval`` refuses without saying where the NaN came from.
    """
    ok = torch.isfinite(rewards).all(-1)
    if bool(ok.all()):
        return
    t = int((~ok).nonzero()[0, 0])
    raise ValueError(
        f"evaluate_policy: the env's reward ('next', 'reward') is not finite in episode "
        f"{episode}, step {t} (both counted from 0): {rewards[t].tolist()} "
        f"({int((~ok).sum())} of the episode's {ok.numel()} steps)"
    )


def summarise_episodes(
    rewards: Sequence[float],
    lengths: Sequence[int],
    success_threshold: float | None = 0.5,
    confidence: float = 0.95,
) -> EvalResult:
    """Per-episode rewards and lengths -> :class:`EvalResult` (t and Wilson intervals).

    Example:
        >>> res = summarise_episodes([1.0, 0.0, 1.0, 1.0], [3, 20, 5, 4])
        >>> res.success_rate, res.mean_length
        (0.75, 8.0)
    """
    if len(rewards) != len(lengths) or not len(rewards):
        raise ValueError(
            f"summarise_episodes: rewards and lengths must be non-empty and equally long, "
            f"got {len(rewards)} and {len(lengths)}"
        )
    r = np.asarray(rewards, dtype=np.float64)
    reward_ci = t_interval(r, confidence) if r.size > 1 else (float("nan"), float("nan"))
    if r.size > 1 and r.std() == 0:
        reward_ci = (float(r.mean()), float(r.mean()))
    success_rate = success_ci = None
    if success_threshold is not None:
        wins = int((r > success_threshold).sum())
        success_rate = wins / r.size
        success_ci = wilson_interval(wins, int(r.size), confidence)
    return EvalResult(
        num_episodes=int(r.size),
        mean_reward=float(r.mean()),
        reward_ci=reward_ci,
        mean_length=float(np.mean(lengths)),
        success_rate=success_rate,
        success_ci=success_ci,
        confidence=confidence,
        rewards=[float(v) for v in r],
        lengths=[int(n) for n in lengths],
    )


def evaluate_gym_policy(
    env,
    policy: Callable[[Any, dict], Any],
    num_episodes: int = 100,
    seed: int | None = 0,
    *,
    success_threshold: float | None = 0.5,
    max_steps: int = 10_000,
    confidence: float = 0.95,
    progress: bool = False,
) -> EvalResult:
    """:func:`evaluate_policy` for a gymnasium env and a policy that reads ``info``.

    Reference policies -- uniform random actions, KukaGrasp's scripted grasp, which needs the
    privileged object poses in ``info`` -- are plain callables ``policy(obs, info) ->
    action`` on the gymnasium env; a ``reset()`` method, if any, is called before each
    episode. The env is seeded once, as TorchRL seeds a gymnasium env (``GymWrapper.set_seed``
    calls ``reset(seed=seed)`` and drops its start), so on the same env and seed the episodes
    start from the states :func:`evaluate_policy`'s start from.

    Example:
        >>> import gymnasium as gym
        >>> import trl_staterep.envs  # registers the ids
        >>> env = gym.make("trl_staterep/PointMassPush-v0", max_episode_steps=5)
        >>> res = evaluate_gym_policy(env, lambda obs, info: env.action_space.sample(),
        ...                           num_episodes=2, success_threshold=None)
        >>> res.num_episodes, res.mean_length
        (2, 5.0)
    """
    from tqdm.auto import tqdm

    _check_num_episodes("evaluate_gym_policy", num_episodes)
    rewards: list[float] = []
    lengths: list[int] = []
    if seed is not None:
        # what evaluate_policy's env.set_seed does to a GymWrapper: seeding there resets, and
        # the rollout's own reset starts the first episode (audit 22: seeded here on the
        # first episode's reset, the two scored start states shifted by one)
        env.reset(seed=int(seed))
    for ep in tqdm(range(num_episodes), desc="eval", disable=not progress, leave=False):
        obs, info = env.reset()
        if hasattr(policy, "reset"):
            policy.reset()
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs, info))
            if not math.isfinite(float(reward)):
                raise ValueError(
                    f"evaluate_gym_policy: the env's reward is {float(reward)} in episode {ep}, "
                    f"step {steps} (both counted from 0)"
                )
            total += float(reward)
            steps += 1
            done = terminated or truncated
            if steps >= max_steps and not done:
                raise ValueError(
                    f"evaluate_gym_policy: episode {ep} did not end within max_steps={max_steps}"
                )
        rewards.append(total)
        lengths.append(steps)
    return summarise_episodes(rewards, lengths, success_threshold, confidence)
