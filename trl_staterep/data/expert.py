"""Scripted expert for PointMassPush and expert-trajectory datasets (write-up 000).

The write-up's expert was a HER+SAC policy of which only successful episodes were kept;
ours is a deterministic scripted pusher (:class:`ScriptedPusher`), and
:func:`collect_expert_trajectories` runs it to build the trajectory dataset the
linear-latent VAE trains on, as a TorchRL memmap TensorDict.

Dataset layout (``n`` trajectories, padded to ``T`` frames, the longest kept trajectory):

===================  ===================  =================================================
key                  shape / dtype        meaning
===================  ===================  =================================================
``observation``      [n, T, 8] float32    state before action t (frame t)
``pixels``           [n, T, H, W, 3] u8   image of frame t
``achieved_goal``    [n, T, 2] float32    block xy of frame t
``block_angle``      [n, T] float32       block rotation of frame t (to re-render)
``action``           [n, T, 2] float32    action taken at frame t (zero on the last frame)
``mask``             [n, T] bool          frame t is valid (t < length)
``action_mask``      [n, T] bool          action t is valid (t < length - 1)
``length``           [n] int64            number of valid frames (actions + 1)
``success``          [n] bool             the block reached the goal
``desired_goal``     [n, 2] float32       goal xy
``goal_pixels``      [n, H, W, 3] u8      ``env.render_goal()``: block at the goal
``seed``             [n] int64            reset seed of the episode
===================  ===================  =================================================

Frame convention: frame ``t`` is the observation *before* action ``t``, and the final
observation (the first successful one) is stored as frame ``length - 1``, so a trajectory
has ``length`` frames and ``length - 1`` actions; padding (``t >= length``) is zero.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from trl_staterep.data.store import (
    DatasetError,
    load_memmap,
    open_or_build,
    read_sidecar,
    write_sidecar,
)
from trl_staterep.envs.point_mass import (
    BLOCK_HALF_EXTENT,
    MASS_RADIUS,
    TARGET_LIMIT,
    PointMassPushEnv,
)
from trl_staterep.validation import check_int

__all__ = [
    "FRAME_KEYS",
    "ScriptedPusher",
    "collect_expert_trajectories",
    "load_expert_trajectories",
    "point_mass_trajectories",
    "trajectory_frames",
]

#: The sidecar's ``metadata.kind`` of an expert trajectory dataset. The sidecar
#: (:func:`~trl_staterep.data.store.write_sidecar`) says ``complete: false`` while
#: :func:`collect_expert_trajectories` writes into ``path``: the preallocated (zero-filled)
#: files of a killed collection must not load as trajectories.
KIND = "trajectories"

#: Per-frame keys of an expert dataset (shape ``[n, T, ...]``).
FRAME_KEYS = (
    "observation",
    "pixels",
    "achieved_goal",
    "block_angle",
    "action",
    "mask",
    "action_mask",
)

_CONTACT = MASS_RADIUS + BLOCK_HALF_EXTENT  # centre distance when the disc touches a face
_HALF_DIAGONAL = BLOCK_HALF_EXTENT * math.sqrt(2.0)
_REACH = TARGET_LIMIT - 0.1  # how far out the expert sends the mass's centre


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class ScriptedPusher:
    """Deterministic pushing policy for ``PointMassPush`` that reads only the observation.

    It goes round the block (on a circle that clears the block's corners) to the point
    behind it on the line goal -> block, pushes through the block towards the goal while
    steering the mass back onto that line, and goes round again when the block has slid
    too far off it.

    Args:
        clearance: gap kept between the mass and the block's corners while circling.
        standoff: gap between mass and block face at the approach point behind the block.
        lateral_gain: steering gain on the lateral offset while pushing.
        approach_angle: angular distance (radians) from the behind point under which the
            mass heads straight for it instead of circling.

    Example:
        >>> import gymnasium as gym
        >>> import trl_staterep.envs  # registers the ids
        >>> env = gym.make("trl_staterep/PointMassPush-v0")
        >>> policy = ScriptedPusher()
        >>> obs, info = env.reset(seed=0)
        >>> for _ in range(200):
        ...     obs, r, terminated, truncated, info = env.step(policy(obs))
        ...     if info["is_success"]:
        ...         break
        >>> info["is_success"]
        True
    """

    def __init__(
        self,
        clearance: float = 0.15,
        standoff: float = 0.2,
        lateral_gain: float = 4.0,
        approach_angle: float = math.radians(30.0),
    ) -> None:
        for name, value in (
            ("clearance", clearance),
            ("standoff", standoff),
            ("lateral_gain", lateral_gain),
            ("approach_angle", approach_angle),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"ScriptedPusher: {name} must be a finite number >= 0, got {value!r}"
                )
        self.clearance = float(clearance)
        self.standoff = float(standoff)
        self.lateral_gain = float(lateral_gain)
        self.approach_angle = float(approach_angle)
        self._pushing = False

    def reset(self) -> None:
        """Forget the push/approach mode (call at the start of every episode)."""
        self._pushing = False

    def _feasible_direction(self, block: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Push direction whose approach point behind the block the mass can reach.

        Near a wall the point behind the block on the goal line can lie beyond the wall;
        then tilt the push along the wall just enough that it is reachable (the block
        then works its way off the wall) instead of wedging the mass behind it.
        """
        c = _CONTACT + self.standoff
        tilted = u.copy()
        clamped = []
        for k in (0, 1):
            lo, hi = (block[k] - _REACH) / c, (block[k] + _REACH) / c  # reachable u[k]
            if not lo <= u[k] <= hi:
                tilted[k] = min(max(u[k], lo), hi)
                clamped.append(k)
        if len(clamped) != 1 or abs(tilted[clamped[0]]) >= 1.0:
            # No wall in the way, or a corner where no tilt helps: keep the goal direction.
            return u
        k, o = clamped[0], 1 - clamped[0]
        side = math.copysign(1.0, u[o]) if abs(u[o]) > 1e-9 else -math.copysign(1.0, block[o])
        tilted[o] = side * math.sqrt(1.0 - tilted[k] ** 2)
        return tilted

    @staticmethod
    def _move_to(mass: np.ndarray, target: np.ndarray) -> np.ndarray:
        # The env moves the mass's target by 0.1 * action: aim straight at the waypoint.
        a = (target - mass) / 0.1
        m = np.abs(a).max()
        return a / m if m > 1.0 else a

    def __call__(self, obs: dict[str, Any] | Any) -> np.ndarray:
        """Action (float32 ``[2]`` in ``[-1, 1]``) for one observation dict."""
        if not isinstance(obs, dict) or "observation" not in obs or "desired_goal" not in obs:
            raise TypeError(
                "ScriptedPusher: obs must be the env's observation dict with keys "
                "'observation' (8,) and 'desired_goal' (2,)"
            )
        o = np.asarray(obs["observation"], dtype=np.float64).reshape(-1)
        goal = np.asarray(obs["desired_goal"], dtype=np.float64).reshape(-1)
        if o.shape != (8,) or goal.shape != (2,):
            raise ValueError(
                f"ScriptedPusher: expected observation of shape (8,) and desired_goal of shape "
                f"(2,), got {o.shape} and {goal.shape}"
            )
        mass, block = o[0:2], o[4:6]
        to_goal = goal - block
        dist = math.hypot(*to_goal)
        if dist < 1e-6:
            return np.zeros(2, dtype=np.float32)
        u = self._feasible_direction(block, to_goal / dist)
        n = np.array([-u[1], u[0]])
        r = mass - block
        along, lat = float(r @ u), float(r @ n)

        if self._pushing:
            self._pushing = along < -0.3 and abs(lat) < 0.3
        else:
            self._pushing = along < -0.4 and abs(lat) < 0.12

        if self._pushing:
            direction = u - self.lateral_gain * lat * n
            return (direction / np.abs(direction).max()).astype(np.float32)

        behind = block - (_CONTACT + self.standoff) * u
        lim = _REACH
        behind = np.clip(behind, -lim, lim)
        radius = math.hypot(*r)
        # Angle from the mass's bearing (seen from the block) to the bearing of `behind`.
        theta_m = math.atan2(r[1], r[0])
        theta_b = math.atan2(-u[1], -u[0])
        delta = (theta_b - theta_m + math.pi) % (2.0 * math.pi) - math.pi
        if abs(delta) <= self.approach_angle:
            return self._move_to(mass, behind).astype(np.float32)
        # Go round: a waypoint on the clearance circle up to 45 degrees further round.
        r_clear = MASS_RADIUS + _HALF_DIAGONAL + self.clearance
        step = math.copysign(min(abs(delta), math.radians(45.0)), delta)
        if radius < 1e-9:
            r_hat = -u
        else:
            r_hat = r / radius
        waypoint = block + r_clear * _rotate(r_hat, step)
        return self._move_to(mass, np.clip(waypoint, -lim, lim)).astype(np.float32)


def _run_episode(
    env: PointMassPushEnv, policy: ScriptedPusher, seed: int, max_steps: int, render: bool
):
    """One episode until the first success or ``max_steps`` actions."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    observations, angles, actions = [obs["observation"]], [env.block_angle], []
    pixels = [env.render()] if render else None
    success = bool(info["is_success"])
    while not success and len(actions) < max_steps:
        action = policy(obs)
        obs, _, _, _, info = env.step(action)
        actions.append(action)
        observations.append(obs["observation"])
        angles.append(env.block_angle)
        if render:
            pixels.append(env.render())
        success = bool(info["is_success"])
    return {
        "observation": np.stack(observations),
        "block_angle": np.asarray(angles, dtype=np.float32),
        "action": np.stack(actions) if actions else np.zeros((0, 2), np.float32),
        "pixels": np.stack(pixels) if render else None,
        "desired_goal": obs["desired_goal"],
        "success": success,
    }


def collect_expert_trajectories(
    n: int,
    seed: int = 0,
    image_size: int = 64,
    path: str | Path | None = None,
    max_steps: int = 200,
    only_successful: bool = True,
    policy: ScriptedPusher | None = None,
    max_attempts: int | None = None,
    progress: bool = True,
) -> TensorDict:
    """Run the scripted expert and store its trajectories as a (memmap) TensorDict.

    Episode ``k`` is reset with seed ``seed + k``; each stops at its first success or
    after ``max_steps`` actions. With ``only_successful`` failed episodes are skipped (the
    write-up kept only successful expert episodes) and further seeds are tried until ``n``
    are kept. A first pass simulates states only (no rendering, cheap) to choose the seeds
    and the padded length; the second replays those seeds (the env is deterministic) with
    rendering and writes each episode straight into storage preallocated at its final size
    (sparse files on disk when ``path`` is given), so a large dataset never sits in memory.
    See the module docstring for the keys and the frame convention.

    Args:
        n: number of trajectories to keep (>= 1).
        seed: seed of the first episode (>= 0).
        image_size: side of the square images (>= 8).
        path: directory to write the memmap TensorDict to (created; must be new or
            empty); ``None`` returns an in-memory TensorDict.
        max_steps: action limit per episode (the registered env's 200 by default).
        only_successful: keep only episodes that reached the goal.
        policy: the expert; a fresh :class:`ScriptedPusher` by default.
        max_attempts: most episodes to try (default ``10 * n + 100``) before giving up.
        progress: show tqdm progress bars.

    Returns:
        TensorDict of batch size ``[n]`` (memory-mapped under ``path`` if given).

    Example:
        >>> td = collect_expert_trajectories(2, seed=0, image_size=16, progress=False)
        >>> td["pixels"].shape[0], td["pixels"].shape[2:], bool(td["mask"][:, 0].all())
        (2, torch.Size([16, 16, 3]), True)
    """
    owner = "collect_expert_trajectories"
    n = check_int("n", n, 1, owner=owner)
    max_steps = check_int("max_steps", max_steps, 1, owner=owner)
    image_size = check_int("image_size", image_size, 8, owner=owner)
    seed = check_int("seed", seed, 0, owner=owner)
    if max_attempts is None:
        max_attempts = 10 * n + 100
    max_attempts = check_int("max_attempts", max_attempts, n, owner=owner)
    if path is not None:
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ValueError(
                f"collect_expert_trajectories: path {str(path)!r} exists and is not an empty "
                "directory; give a new or empty directory"
            )
    policy = policy if policy is not None else ScriptedPusher()
    env = PointMassPushEnv(render_mode="rgb_array", image_size=int(image_size))

    # Pass 1: states only, to choose the seeds and the padded length.
    kept: list[tuple[int, int, bool]] = []  # (seed, number of frames, success)
    attempts = 0
    with tqdm(total=n, desc="expert episodes (states)", disable=not progress) as bar:
        while len(kept) < n:
            if attempts >= max_attempts:
                raise RuntimeError(
                    f"collect_expert_trajectories: only {len(kept)} of {n} successful episodes "
                    f"in {attempts} attempts; raise max_attempts or set only_successful=False"
                )
            ep_seed = int(seed) + attempts
            attempts += 1
            ep = _run_episode(env, policy, ep_seed, max_steps, render=False)
            if ep["success"] or not only_successful:
                kept.append((ep_seed, len(ep["observation"]), ep["success"]))
                bar.update(1)

    T = max(k[1] for k in kept)
    H = W = int(image_size)
    shapes = {
        "observation": ((n, T, 8), torch.float32),
        "pixels": ((n, T, H, W, 3), torch.uint8),
        "achieved_goal": ((n, T, 2), torch.float32),
        "block_angle": ((n, T), torch.float32),
        "action": ((n, T, 2), torch.float32),
        "mask": ((n, T), torch.bool),
        "action_mask": ((n, T), torch.bool),
        "length": ((n,), torch.int64),
        "success": ((n,), torch.bool),
        "desired_goal": ((n, 2), torch.float32),
        "goal_pixels": ((n, H, W, 3), torch.uint8),
        "seed": ((n,), torch.int64),
    }
    if path is None:
        td = TensorDict(
            {k: torch.zeros(shape, dtype=dt) for k, (shape, dt) in shapes.items()}, batch_size=[n]
        )
    else:
        # Expanded zero-size tensors carry shapes and dtypes without memory; memmap_like
        # then allocates (sparse, zero-filled) files at the final size.
        template = TensorDict(
            {k: torch.zeros((), dtype=dt).expand(shape) for k, (shape, dt) in shapes.items()},
            batch_size=[n],
        )
        path.mkdir(parents=True, exist_ok=True)
        params = {
            "kind": KIND,
            "n_trajectories": n,
            "image_size": int(image_size),
            "seed": int(seed),
            "max_steps": max_steps,
            "only_successful": bool(only_successful),
        }
        write_sidecar(path, complete=False, metadata=params)
        td = template.memmap_like(prefix=str(path))

    # Pass 2: replay the kept seeds with rendering and write them episode by episode.
    for i, (ep_seed, length, success) in enumerate(
        tqdm(kept, desc="expert episodes (pixels)", disable=not progress)
    ):
        ep = _run_episode(env, policy, ep_seed, max_steps, render=True)
        if len(ep["observation"]) != length or ep["success"] != success:
            raise RuntimeError(
                f"collect_expert_trajectories: replay of seed {ep_seed} diverged "
                f"({len(ep['observation'])} vs {length} frames); the env must be deterministic"
            )
        obs = torch.from_numpy(ep["observation"])
        td["observation"][i, :length] = obs
        td["achieved_goal"][i, :length] = obs[:, 4:6]
        td["pixels"][i, :length] = torch.from_numpy(ep["pixels"])
        td["block_angle"][i, :length] = torch.from_numpy(ep["block_angle"])
        td["action"][i, : length - 1] = torch.from_numpy(ep["action"])
        td["mask"][i, :length] = True
        td["action_mask"][i, : length - 1] = True
        td["length"][i] = length
        td["success"][i] = success
        td["desired_goal"][i] = torch.from_numpy(ep["desired_goal"])
        td["goal_pixels"][i] = torch.from_numpy(env.render_goal())
        td["seed"][i] = ep_seed
    env.close()
    if path is not None:
        write_sidecar(path, complete=True, metadata=params)
    return td


def load_expert_trajectories(path: str | Path) -> TensorDict:
    """Load a dataset written by :func:`collect_expert_trajectories` (memory-mapped).

    Args:
        path: the directory given as ``path`` when collecting.

    Returns:
        The memmap TensorDict of batch size ``[n]``.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = collect_expert_trajectories(1, image_size=8, path=d, progress=False)
        >>> load_expert_trajectories(d)["length"].shape
        torch.Size([1])
    """
    path = Path(path)
    if not (path / "meta.json").exists():
        raise FileNotFoundError(
            f"load_expert_trajectories: {str(path)!r} holds no memmap TensorDict (no meta.json)"
        )
    sidecar = read_sidecar(path)  # None: made elsewhere, without our sidecar
    if sidecar is not None and not sidecar.complete:
        raise DatasetError(
            f"load_expert_trajectories: {str(path)!r} is a collection that did not finish (its "
            "sidecar says it is not complete: killed while collecting?); its unwritten rows "
            "are zeros. Delete the folder and collect again."
        )
    td = load_memmap(path)
    missing = {"observation", "pixels", "action", "mask", "length"} - set(td.keys())
    if missing:
        raise ValueError(
            f"load_expert_trajectories: {str(path)!r} is not an expert dataset (missing {sorted(missing)})"
        )
    return td


def trajectory_frames(trajectories: TensorDict) -> TensorDict:
    """The per-frame entries of an expert dataset as a TensorDict of batch ``[n, T]``.

    The dataset itself has batch ``[n]`` (it also holds per-trajectory entries such as
    ``desired_goal`` and ``goal_pixels``); consumers that index frames, such as
    ``trl_staterep.data.datasets.TrajectoryWindowSampler``, want ``[n, T]``. No data is
    copied: memory-mapped entries stay memory-mapped.

    Args:
        trajectories: a TensorDict from :func:`collect_expert_trajectories` or
            :func:`load_expert_trajectories`.

    Returns:
        TensorDict ``[n, T]`` with the keys of :data:`FRAME_KEYS` present in the input.

    Example:
        >>> td = collect_expert_trajectories(2, image_size=8, progress=False)
        >>> frames = trajectory_frames(td)
        >>> frames.batch_size == td["mask"].shape
        True
    """
    if "mask" not in trajectories.keys():
        raise ValueError("trajectory_frames: trajectories need a 'mask' entry of shape [n, T]")
    batch = trajectories.get("mask").shape
    return TensorDict(
        {k: trajectories.get(k) for k in FRAME_KEYS if k in trajectories.keys()},
        batch_size=batch,
    )


def point_mass_trajectories(
    path: str | os.PathLike,
    n_trajectories: int,
    *,
    image_size: int = 64,
    seed: int = 0,
    max_steps: int = 200,
    progress: bool = True,
) -> TensorDict:
    """Expert trajectories of PointMassPush (write-up 000), generated once and reused.

    :func:`collect_expert_trajectories` through the one open-or-build
    (:func:`~trl_staterep.data.store.open_or_build`): written to a temporary folder and
    renamed when complete, with the parameters checked when the dataset exists.

    Args:
        path: dataset folder.
        n_trajectories: number of successful expert trajectories.
        image_size: side of the images.
        seed: seed of the first episode.
        max_steps: action limit per episode.
        progress: show tqdm bars.

    Returns:
        The memory-mapped trajectory TensorDict (batch ``[n]``).

    Example:
        >>> import tempfile
        >>> td = point_mass_trajectories(tempfile.mkdtemp() + "/t", 2, image_size=16,
        ...                              progress=False)
        >>> td["observation"].shape[0]
        2
    """
    owner = "point_mass_trajectories"
    params = {
        "kind": "trajectories",
        "n_trajectories": check_int("n_trajectories", n_trajectories, 1, owner=owner),
        "image_size": check_int("image_size", image_size, 8, owner=owner),
        "seed": check_int("seed", seed, 0, owner=owner),
        "max_steps": check_int("max_steps", max_steps, 1, owner=owner),
    }

    def build(folder: Path) -> None:
        collect_expert_trajectories(
            params["n_trajectories"],
            seed=params["seed"],
            image_size=params["image_size"],
            path=folder,
            max_steps=params["max_steps"],
            progress=progress,
        )  # writes the sidecar, with these parameters, once complete

    def found_params(folder: Path, recorded: dict[str, Any]) -> dict[str, Any]:
        if recorded:
            return recorded
        # Made elsewhere, without our sidecar: check what the data itself shows.
        td = load_expert_trajectories(folder)
        return {**params, "n_trajectories": td.shape[0], "image_size": td["pixels"].shape[-2]}

    return open_or_build(
        path,
        params,
        build=build,
        load=load_expert_trajectories,
        found_params=found_params,
        owner=owner,
    )
