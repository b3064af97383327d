"""A scripted grasp policy for KukaGrasp (ours and pybullet's original) from privileged state.

The policy reads only the ``info`` dict an env returns (object positions and orientations,
the commanded end-effector target and gripper angle, the actual end-effector position), so
the same object drives :class:`~trl_staterep.envs.kuka.KukaGraspEnv` and the original
``KukaDiverseObjectEnv`` behind ``benchmarks/_original_kuka.py``. It picks the object that
the gripper can reach best (inside the tray, nearest to the clipped workspace, then highest),
moves over it while coming down to a safe height, turns the fingers across the object's yaw
and descends until the env's automatic grasp fires (end effector at z <= 0.1).

Example:
    >>> from trl_staterep.envs.kuka import KukaGraspEnv
    >>> env = KukaGraspEnv(image_size=32, num_objects=1)
    >>> policy = ScriptedGraspPolicy()
    >>> obs, info = env.reset(seed=1)
    >>> done = False
    >>> while not done:
    ...     obs, reward, terminated, truncated, info = env.step(policy(obs, info))
    ...     done = terminated or truncated
    >>> info["attempted_grasp"]
    True
    >>> env.close()
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from trl_staterep.envs._kuka_robot import X_LIMITS, Y_LIMITS

__all__ = ["ScriptedGraspPolicy", "record_scripted_episode"]

_TRAY_FLOOR = -0.3  # objects below this fell out of the tray


def _yaw(q: np.ndarray) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _wrap_half_pi(a: float) -> float:
    """Wrap an angle to [-pi/2, pi/2): a two-finger grasp is symmetric under a half turn."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


class ScriptedGraspPolicy:
    """Move over the best-reachable object, align the fingers, descend until the grasp fires.

    Args:
        dv: the env's ``dv`` (metres per unit action).
        remove_height_hack: the env's setting; ``True`` gives 4-D actions ``[dx, dy, dz, da]``,
            ``False`` 3-D ``[dx, dy, da]`` (the env then descends by itself).
        safe_height: end-effector height down to which it descends while still moving over
            the object (the fingertips hang about 0.25 m below it).
        align_tolerance: xy distance (m) of the commanded target from the object below which
            the final descent starts.
        yaw_offset: gripper angle relative to the object's yaw (radians).

    Example:
        >>> policy = ScriptedGraspPolicy()
        >>> info = {"object_positions": np.array([[0.6, 0.05, -0.15]]),
        ...         "object_orientations": np.array([[0.0, 0.0, 0.0, 1.0]]),
        ...         "ee_target": np.array([0.537, 0.0, 0.5]),
        ...         "ee_angle": 0.0, "step": 0}
        >>> policy(None, info).shape
        (4,)
    """

    def __init__(
        self,
        dv: float = 0.06,
        remove_height_hack: bool = True,
        safe_height: float = 0.28,
        align_tolerance: float = 0.012,
        yaw_offset: float = 0.0,
    ) -> None:
        if not dv > 0:
            raise ValueError(f"ScriptedGraspPolicy: dv must be > 0, got {dv!r}")
        self.dv = float(dv)
        self.remove_height_hack = bool(remove_height_hack)
        self.safe_height = float(safe_height)
        self.align_tolerance = float(align_tolerance)
        self.yaw_offset = float(yaw_offset)
        self._target: int | None = None

    def reset(self) -> None:
        """Forget the chosen object (called automatically when ``info["step"] == 0``)."""
        self._target = None

    @staticmethod
    def choose_object(positions: np.ndarray) -> int:
        """Index of the object to grasp: in the tray, nearest the workspace, then highest."""
        best, best_key = 0, None
        for i, (x, y, z) in enumerate(positions):
            cx = min(max(x, X_LIMITS[0]), X_LIMITS[1])
            cy = min(max(y, Y_LIMITS[0]), Y_LIMITS[1])
            outside = math.hypot(x - cx, y - cy)
            key = (z < _TRAY_FLOOR, round(outside / 0.01), -z)
            if best_key is None or key < best_key:
                best, best_key = i, key
        return best

    def __call__(self, obs: Any, info: dict) -> np.ndarray:
        """The action for the current step, from ``info`` (``obs`` is not used)."""
        if info.get("step", 0) == 0 or self._target is None:
            self._target = self.choose_object(np.asarray(info["object_positions"]))
        pos = np.asarray(info["object_positions"])[self._target]
        orn = np.asarray(info["object_orientations"])[self._target]
        target = np.asarray(info["ee_target"], dtype=np.float64)
        gx = min(max(pos[0], X_LIMITS[0]), X_LIMITS[1])
        gy = min(max(pos[1], Y_LIMITS[0]), Y_LIMITS[1])
        ex, ey = gx - target[0], gy - target[1]
        ax = float(np.clip(ex / self.dv, -1.0, 1.0))
        ay = float(np.clip(ey / self.dv, -1.0, 1.0))
        aligned = math.hypot(ex, ey) < self.align_tolerance
        if aligned:
            az = -1.0
        else:
            az = float(np.clip((self.safe_height - target[2]) / self.dv, -1.0, 1.0))
        angle = float(info["ee_angle"])
        want = angle + _wrap_half_pi(_yaw(orn) + self.yaw_offset - angle)
        aa = float(np.clip((want - angle) / 0.25, -1.0, 1.0))
        if self.remove_height_hack:
            return np.array([ax, ay, az, aa], dtype=np.float32)
        return np.array([ax, ay, aa], dtype=np.float32)


def record_scripted_episode(
    env: Any, seed: int, views: Any = None, policy: ScriptedGraspPolicy | None = None
) -> dict[str, Any]:
    """One scripted-grasp episode of ``env`` with every step's images from ``views``.

    Args:
        env: a :class:`~trl_staterep.envs.kuka.KukaGraspEnv` (or a wrapper around one).
        seed: the reset seed (fixes the objects and their poses).
        views: camera names (:data:`~trl_staterep.envs.kuka.VIEWS`); ``None``: the env's
            ``views`` option, else ``("default",)``.
        policy: the policy (a fresh :class:`ScriptedGraspPolicy` by default).

    Returns:
        ``{"frames": {view: uint8 [T, H, W, 3]}, "ee_position": [T, 3],
        "object_positions": [T, n, 3], "success": bool, "seed": int}``, ``T`` = actions + 1
        (the reset frame, then one frame after every action; the last shows the lift).

    Example:
        >>> from trl_staterep.envs.kuka import KukaGraspEnv
        >>> env = KukaGraspEnv(image_size=16, num_objects=1)
        >>> ep = record_scripted_episode(env, 1, ["gripper", "left_shoulder"])
        >>> ep["frames"]["gripper"].shape[1:], len(ep["ee_position"]) == len(ep["frames"]["gripper"])
        ((16, 16, 3), True)
        >>> env.close()
    """
    base = getattr(env, "unwrapped", env)
    names = tuple(views) if views is not None else (base.views or ("default",))
    policy = policy or ScriptedGraspPolicy(
        dv=getattr(base, "_dv", 0.06), remove_height_hack=getattr(base, "_remove_height_hack", True)
    )
    policy.reset()
    obs, info = env.reset(seed=int(seed))
    frames: dict[str, list[np.ndarray]] = {v: [] for v in names}
    ee, objects = [], []
    reward, done = 0.0, False

    def record(info: dict) -> None:
        for v, img in base.render_views(names).items():
            frames[v].append(img)
        ee.append(np.asarray(info["ee_position"], dtype=np.float32))
        objects.append(np.asarray(info["object_positions"], dtype=np.float32))

    record(info)
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        done = terminated or truncated
        record(info)
    return {
        "frames": {v: np.stack(f) for v, f in frames.items()},
        "ee_position": np.stack(ee),
        "object_positions": np.stack(objects),
        "success": bool(reward > 0),
        "seed": int(seed),
    }
