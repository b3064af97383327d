"""KukaGrasp-v0: pybullet's ``KukaDiverseObjectEnv`` as a seedable, faster gymnasium env.

A port of ``pybullet_envs/bullet/kuka_diverse_object_gym_env.py`` (with ``kuka.py``), which
ships in the pybullet wheel but imports the old ``gym``. Every constructor option of the
original is kept with its semantics (snake_case names; the original camelCase names are
accepted too), and the defaults are write-up 001's configuration: no height hack (4-D action
``[dx, dy, dz, da]``), ``max_steps=20``, 48x48 RGB, 5 objects, training split.

Semantics kept from the original:

- Scene: plane at z=-1, table at (0.5, 0, -0.82), Kuka iiwa with gripper, tray at
  (0.64, 0.075, -0.19); time step 1/240 s, 150 solver iterations, gravity -10.
- Objects: ``num_objects`` URDFs drawn with replacement from ``random_urdfs/*[1-9]/*.urdf``
  (train) or ``random_urdfs/*0/*.urdf`` (``is_test=True``), placed one after the other at
  x = 0.4 + b U, y = b (U - 0.5), z = 0.15, yaw = pi/2 + b pi U (b = ``block_random``).
- Action: ``[dx, dy, dz, da]`` in [-1, 1] (``[dx, dy, da]`` with the height hack, where
  dz = -dv); xyz scaled by ``dv``, da by 0.25 rad, fingers held open at 0.3. Discrete mode:
  ``Discrete(9)`` (``Discrete(7)`` with the height hack), the original's tables.
- Step: the arm follows the commanded end-effector target for ``action_repeat`` physics
  steps. As in the original, the repeat loop stops after one physics step on the episode's
  last step (it tests the step-limit termination inside the loop). If the end effector is
  then at z <= 0.1, the scripted grasp runs (500 steps closing the fingers, 500 lifting).
- Reward 1 if any object's base is above z = 0.2, else 0, so the mean episode reward is the
  grasp success rate. ``terminated`` = a grasp was attempted; ``truncated`` = ``max_steps``
  reached without one (the original reports both as ``done``).
- Camera: yaw 245, pitch -56, roll 0, distance 1 around [0.23, 0.2, 0.54], FOV 20,
  near 0.01, far 10; ``camera_random`` jitters pitch/yaw by +-3 and FOV by +-2 degrees.

What is different (``physics_shortcuts=True``, the default; ``False`` runs the original's
physics path -- one world, ``resetSimulation`` and reloading every URDF per reset, 500
settling steps per object, full renders -- for A/B checks):

- The static world (plane, table, arm, tray) is built once per instance; a reset restores
  a saved start state (arm already at rest under its motors) and loads only the objects.
  The object file list is globbed once and sorted, so a seed picks the same objects on
  every machine.
- Objects fall and settle one after the other in a second, arm-free pybullet world (the
  arm's motors cost more per physics step than a falling object), each with the
  original's 500 physics steps before the next is dropped, then are loaded into the arm's
  world at their settled poses. An object whose drop pose could touch the arm (bounding
  boxes, then the exact shape test in the arm's world; rare) makes that reset drop
  everything beside the arm instead, as the original does.
- Objects and static bodies are single rigid bodies (``useMaximalCoordinates``), so Bullet
  can put them to sleep: an object whose pose stayed within 0.5 mm / 0.01 rad over 50
  steps is frozen and asleep until something touches it; one still rocking, creeping or
  rolling stays awake (and is put to sleep once it stops). When every object sleeps, the
  rest of a 500-step settling period would change nothing and is skipped; arm motion above
  the tray costs what the arm alone costs. pybullet damps a multibody base by
  ``0.04 v (1 + |v|)`` and a rigid body not at all, so the objects' rigid-body damping is
  set from their speed every 10 steps. (A looser rest test -- 2 mm / 0.05 rad, next object
  dropped early -- was 12 % faster but froze objects that were still tipping over and cost
  the scripted policy ~4 points of success, so it is not used.)
- While the end effector is more than 0.35 m above the tray and every object (so nothing
  can touch the arm during that action) and no object is awake, the solver runs 25
  iterations instead of 150: the only constraints are the joint motors (the end effector
  then differs by at most ~0.15 mm after 20 random actions). 150 otherwise, always during
  the grasp and in the settling world.
- Images: camera matrices are computed once when ``camera_random == 0``; the still part
  of the scene (plane, table, tray, arm base, sleeping objects) is rendered once per reset
  into colour and depth buffers, and each frame renders only the arm and moving objects
  and composites by depth. TinyRenderer, no shadows, no segmentation mask, so this equals
  a full render (measured: 0 differing pixels in 82 frames at 48x48, one pixel off by one
  colour level in 82 frames at 128x128). Frames are rendered only when needed.
- Each instance owns its pybullet clients (several envs per process work), so an env
  cannot be copied or pickled (a clear ``TypeError``: build another), and all
  randomness comes from ``reset(seed=...)`` (``self.np_random``), none from global state.
- pybullet frees a removed body's collision meshes only in ``resetSimulation``, so a world
  that has loaded ``_MAX_WORLD_LOADS`` objects is reset and built again as the constructor
  built it (``world_rebuilds`` counts them): memory stays flat over thousands of resets
  and the frames are those of a fresh env.

Observation (``obs_mode``): ``"pixels"`` (default, as the original) is the uint8 HxWx3
camera image; ``"state"`` is a float32 proprioceptive vector ``[ee_x, ee_y, ee_z,
cos(angle), sin(angle), steps_left / max_steps]``. ``render()`` returns the camera image of
the current step from a per-step cache, so TorchRL's ``GymEnv(..., from_pixels=True,
pixels_only=False)`` (gymnasium's ``AddRenderObservation``) adds ``pixels`` without
rendering twice: with the default mode the TorchRL env has just ``pixels``; with
``obs_mode="state"`` it has ``observation`` (the 6-vector) beside ``pixels``.

Extra cameras (``views``, off by default; write-up 000's RLBench setting): ``"left_shoulder"``
and ``"right_shoulder"`` look at the tray from above and beside the arm's base, ``"gripper"``
rides on the end effector looking down between the fingers. With the option every step's
``info["views"]`` holds their images (the observation's size), and :meth:`render_views`
renders any of them on demand. They are single full renders that leave the default camera's
layers, the physics and the random draws as they were, so the observation stream of a seed
is bit-identical with and without the option (``tests/test_kuka.py`` checks it).

Object mask (``object_mask=True``, off by default; issue 15's object-weighted
reconstruction): every step's ``info["object_ids"]`` is a uint8 HxW map of the observation
image, 0 where no object is drawn and ``k`` where the ``k``-th object of
``info["object_positions"]`` is (1-based), from pybullet's segmentation mask of a full render
of the same scene (:meth:`object_id_map`). Like ``views`` it is an extra render that changes
no physics and draws no random numbers, so the observation stream of a seed is bit-identical
with and without it (``tests/test_kuka.py`` checks it).

``info`` carries ``grasp_success`` (bool), ``attempted_grasp``, ``step`` and privileged state:
``object_positions`` (n, 3), ``object_orientations`` (n, 4, xyzw), ``ee_position``,
``ee_orientation``, ``ee_target`` (commanded end-effector position) and ``ee_angle``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import math
import os
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p
import pybullet_data
from gymnasium import spaces

from trl_staterep.envs._display import render_modes, require_display
from trl_staterep.envs._kuka_robot import IK_MODES, KukaArm
from trl_staterep.validation import check_bool, check_choice, check_int, check_number

__all__ = ["KukaGraspEnv", "object_files", "DEFAULT_URDF_ROOT", "MAX_NUM_OBJECTS", "VIEWS"]

DEFAULT_URDF_ROOT = pybullet_data.getDataPath()
TIME_STEP = 1.0 / 240.0
SOLVER_ITERATIONS = 150
FREE_SOLVER_ITERATIONS = 25  # while the arm moves through free space only
_FREE_CLEARANCE = 0.35  # m, end effector above the scene top (fingertips hang ~0.25 m)
GRASP_HEIGHT = 0.1  # end-effector z that triggers the scripted grasp
LIFT_HEIGHT = 0.2  # an object base above this counts as lifted
SETTLE_STEPS = 500  # the original's settling steps per object (our upper bound)
FINGER_OPEN = 0.3
_CAM_LOOK = (0.23, 0.2, 0.54)
#: The extra cameras of the ``views`` option (write-up 000's RLBench setting: two fixed
#: over-the-shoulder cameras and one on the gripper), beside ``"default"``, the env's own
#: camera (the observation's).
VIEWS = ("default", "left_shoulder", "right_shoulder", "gripper")
# Shoulder cameras: above and beside the arm's base (at (-0.1, 0, 0.07)), looking down at
# the tray; 45 degree field of view, so the whole tray and the descending gripper show.
_SHOULDER_EYES = {"left_shoulder": (0.05, 0.5, 0.45), "right_shoulder": (0.05, -0.4, 0.45)}
_SHOULDER_LOOK = (0.62, 0.07, -0.2)
_SHOULDER_FOV = 45.0
# Gripper camera: 5 cm along the end-effector link's z axis (which points down, between the
# fingers), looking along it with the link's x axis up; 70 degrees shows both fingers.
_GRIPPER_OFFSET = 0.05
_GRIPPER_FOV = 70.0
# Rest test for settling: over the last _WINDOW steps, moved < _REST_MOVE and turned < _REST_TURN.
_REST_MOVE = 5e-4  # m
_REST_TURN = 1e-2  # rad
_WINDOW = 50
_CHECK_EVERY = 10
_MB_DAMPING = 0.04  # btMultiBody's default linear and angular damping
_ARM_PRESETTLE_STEPS = 200
_SPAWN_MARGIN = 0.01  # m, spawn box vs arm link boxes
#: Most objects per tray. Objects settle one after the other, each against all before it,
#: so a reset costs more than linearly in their number: ~0.3 s at 5 (the original's
#: default), ~1.5 s at 10 and ~6 s at 20 on one busy core; 100 takes over 90 s.
MAX_NUM_OBJECTS = 20
MAX_IMAGE_SIZE = 1024
_RENDER_MODES = (None, "rgb_array", "human")
_RENDER_MODES_LISTED = ("rgb_array", "human")
# Object loads after which a world is built afresh (see KukaGraspEnv._rebuild_if_grown):
# every 20 resets of 5 objects; the arm world's rebuild costs ~0.15 s (about half a reset),
# and RSS then saws between +2 and +11 MB (200 loads: up to +23 MB).
_MAX_WORLD_LOADS = 100

_DISCRETE_HH = (  # height hack: dz = -dv always
    (0, -1, 1, 0, 0, 0, 0),
    (0, 0, 0, -1, 1, 0, 0),
    (0, 0, 0, 0, 0, -1, 1),
)
_DISCRETE_NOHH = (
    (0, -1, 1, 0, 0, 0, 0, 0, 0),
    (0, 0, 0, -1, 1, 0, 0, 0, 0),
    (0, 0, 0, 0, 0, -1, 1, 0, 0),
    (0, 0, 0, 0, 0, 0, 0, -1, 1),
)

# The original's camelCase keyword names, accepted as aliases.
_ALIASES = {
    "urdfRoot": "urdf_root",
    "actionRepeat": "action_repeat",
    "isEnableSelfCollision": "is_enable_self_collision",
    "renders": "renders",
    "isDiscrete": "is_discrete",
    "maxSteps": "max_steps",
    "removeHeightHack": "remove_height_hack",
    "blockRandom": "block_random",
    "cameraRandom": "camera_random",
    "numObjects": "num_objects",
    "isTest": "is_test",
}


def _check_views(views: Any, where: str) -> tuple[str, ...]:
    """``views`` as a tuple of distinct names from :data:`VIEWS`, else a ValueError."""
    names = None
    if not isinstance(views, str):
        try:
            names = list(views)
        except TypeError:
            names = None
    if names is None or not all(isinstance(v, str) for v in names):
        raise ValueError(
            f"{where} must be a list of camera names from {list(VIEWS)} "
            f"(e.g. ['left_shoulder', 'right_shoulder', 'gripper']), got {views!r}"
        )
    unknown = [v for v in names if v not in VIEWS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(
            f"{where} {names!r}: each must be one of {list(VIEWS)} and appear once "
            f"(unknown: {unknown})"
        )
    return tuple(names)


def object_files(urdf_root: str = DEFAULT_URDF_ROOT, is_test: bool = False) -> list[str]:
    """Sorted object URDFs of one split: test = ``*0/*.urdf``, train = ``*[1-9]/*.urdf``.

    Example:
        >>> len(object_files(is_test=True)), len(object_files(is_test=False))
        (100, 900)
    """
    pattern = "random_urdfs/*0/*.urdf" if is_test else "random_urdfs/*[1-9]/*.urdf"
    return sorted(glob.glob(os.path.join(urdf_root, pattern)))


def _release_freed_memory() -> None:
    # glibc keeps the many small blocks a world rebuild frees in its heap, where later loads
    # reuse them only in part; malloc_trim hands the free pages back to the system.
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def _load_libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim  # noqa: B018 - glibc only (not musl)
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _load_libc()


def _at_rest(old: tuple, new: tuple) -> bool:
    (p0, q0), (p1, q1) = old, new
    if max(abs(p1[k] - p0[k]) for k in range(3)) >= _REST_MOVE:
        return False
    dot = abs(sum(q0[k] * q1[k] for k in range(4)))
    return 2.0 * math.acos(min(dot, 1.0)) < _REST_TURN


def _put_to_sleep(c: int, uid: int) -> None:
    # An object at rest is frozen where it is and put to sleep; Bullet wakes it on contact.
    # (A sleeping body that still has a velocity does not stay asleep.)
    p.resetBaseVelocity(uid, [0, 0, 0], [0, 0, 0], physicsClientId=c)
    p.changeDynamics(uid, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=c)


def _damp_like_multibody(c: int, uids: list[int], initial: bool = False) -> None:
    """Give rigid-body objects the damping they would have as pybullet multibodies.

    The original loads objects as multibodies, whose base is damped by an acceleration of
    ``-0.04 v (1 + |v|)`` (and the same for the angular velocity); a rigid body's damping is
    a constant rate ``-ln(1 - d)``. Setting ``d`` from the current speeds keeps rolling and
    sliding objects slowing down as they did in the original (updated every few steps).
    ``initial``: also set it for objects at rest (just loaded, not yet asleep).
    """
    for uid in uids:
        v, w = p.getBaseVelocity(uid, physicsClientId=c)
        sv = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        sw = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if sv == 0.0 and sw == 0.0 and not initial:
            continue  # asleep (frozen at exactly zero); changeDynamics would wake it
        p.changeDynamics(
            uid,
            -1,
            linearDamping=1.0 - math.exp(-_MB_DAMPING * (1.0 + sv)),
            angularDamping=1.0 - math.exp(-_MB_DAMPING * (1.0 + sw)),
            physicsClientId=c,
        )


def _segmentation(client: int, width: int, height: int, view, proj) -> np.ndarray:
    # One TinyRenderer pass with the segmentation mask on (uid per pixel, -1 for none).
    _, _, _, _, seg = p.getCameraImage(
        width,
        height,
        viewMatrix=view,
        projectionMatrix=proj,
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    return np.asarray(seg, dtype=np.int32).reshape(height, width)


class _LayeredCamera:
    """TinyRenderer images of a scene whose parts are mostly still, composited by depth.

    The still part (plane, table, tray, arm base and the objects at rest) is rendered once
    into colour and depth buffers; each frame renders only the moving part (the arm and any
    moving object) and takes, per pixel, whichever is nearer. Without shadows or
    transparency this equals a full render (the tests check it pixel for pixel) at a
    fraction of the cost, since the still part holds most of the drawn pixels. Hidden visual
    shapes (alpha 0) are skipped by the renderer; the moving part stays visible and the still
    part hidden between frames, so a frame needs no visibility changes.
    """

    def __init__(self, client: int, width: int, height: int) -> None:
        self.client, self.width, self.height = client, width, height
        self._rgba: dict[tuple[int, int], tuple] = {}  # original colour of each visual
        self._still: list[tuple[int, int]] = []
        self._moving: list[tuple[int, int]] = []
        self._watch: dict[int, tuple] = {}  # still bodies that may move: uid -> pose
        self._layer: tuple[np.ndarray, np.ndarray] | None = None

    def _visuals(self, uid: int, links: list[int] | None, fresh: bool) -> list[tuple[int, int]]:
        # Colours are read while a body is still shown as loaded: once for the lasting bodies
        # (later they may be hidden), again for every newly loaded object (ids are reused).
        out = []
        for v in p.getVisualShapeData(uid, physicsClientId=self.client):
            if links is None or v[1] in links:
                if fresh or (uid, v[1]) not in self._rgba:
                    self._rgba[(uid, v[1])] = tuple(v[7])
                out.append((uid, v[1]))
        return out

    def _show(self, items: list[tuple[int, int]], visible: bool) -> None:
        for uid, link in items:
            r, g, b, a = self._rgba[(uid, link)]
            p.changeVisualShape(
                uid, link, rgbaColor=[r, g, b, a if visible else 0.0], physicsClientId=self.client
            )

    def set_scene(
        self,
        still: list[tuple[int, list[int] | None]],
        moving: list[tuple[int, list[int] | None]],
        watch: list[int],
        fresh: list[int],
    ) -> None:
        """Declare the still and moving parts ``(uid, links or None for all)``.

        ``fresh``: bodies loaded since the last call (their colours are read again).

        ``watch``: still bodies (the objects) whose pose is checked before every frame; one
        that has moved joins the moving part and the still layer is rendered again.
        """
        fresh = set(watch) | set(fresh)
        self._still = [it for u, links in still for it in self._visuals(u, links, u in fresh)]
        self._moving = [it for u, links in moving for it in self._visuals(u, links, u in fresh)]
        self._show(self._still, False)
        self._show(self._moving, True)
        self._watch = {
            u: p.getBasePositionAndOrientation(u, physicsClientId=self.client) for u in watch
        }
        self._layer = None

    def _raw(self, view, proj) -> tuple[np.ndarray, np.ndarray]:
        _, _, rgba, depth, _ = p.getCameraImage(
            self.width,
            self.height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3]
        return rgb, np.asarray(depth, dtype=np.float32).reshape(self.height, self.width)

    def segmentation(self, view, proj) -> np.ndarray:
        """pybullet's int32 HxW segmentation mask (body uid, -1: none) of the whole scene."""
        self._show(self._still, True)
        try:
            seg = _segmentation(self.client, self.width, self.height, view, proj)
        finally:
            self._show(self._still, False)
        return seg

    def full_render(self, view, proj) -> np.ndarray:
        """The scene drawn in one pass (every part shown), for checking :meth:`render`."""
        self._show(self._still, True)
        rgb = self._raw(view, proj)[0]
        self._show(self._still, False)
        return rgb

    def render(self, view, proj) -> np.ndarray:
        """The uint8 HxWx3 image of the whole scene."""
        moved = [
            u
            for u, pose in self._watch.items()
            if p.getBasePositionAndOrientation(u, physicsClientId=self.client) != pose
        ]
        if moved:
            for u in moved:
                del self._watch[u]
                items = [it for it in self._still if it[0] == u]
                self._still = [it for it in self._still if it[0] != u]
                self._moving += items
                self._show(items, True)
            self._layer = None
        if self._layer is None:
            self._show(self._moving, False)
            self._show(self._still, True)
            self._layer = self._raw(view, proj)
            self._show(self._still, False)
            self._show(self._moving, True)
        rgb_s, depth_s = self._layer
        rgb_m, depth_m = self._raw(view, proj)
        return np.where((depth_m < depth_s)[..., None], rgb_m, rgb_s)


class KukaGraspEnv(gym.Env):
    """Grasp one of several random objects from a tray with a Kuka arm (pybullet).

    Args:
        urdf_root: pybullet data folder with the scene, arm and ``random_urdfs``.
        action_repeat: physics steps per action (original: 80).
        is_enable_self_collision: kept for compatibility; the original stores it unused.
        renders: open the pybullet GUI (same as ``render_mode="human"``).
        is_discrete: discrete actions (9, or 7 with the height hack) instead of a Box.
        max_steps: actions per episode before truncation.
        dv: end-effector displacement per unit action (m).
        remove_height_hack: if False, the gripper moves down by ``dv`` on every step and
            the action is ``[dx, dy, da]``; if True the policy chooses dz.
        block_random: object placement randomness in [0, 1].
        camera_random: camera jitter in [0, 1] (0: fixed camera).
        width: image width in pixels.
        height: image height in pixels.
        num_objects: objects put in the tray (drawn with replacement), 1 to
            :data:`MAX_NUM_OBJECTS` (20: a reset's cost grows faster than the count).
        is_test: use the test split of objects.
        image_size: square image side; overrides ``width`` and ``height`` (sides are ints
            in [8, 1024]).
        render_mode: ``None``, ``"rgb_array"`` (camera image) or ``"human"`` (pybullet GUI;
            needs an X display, else :class:`~trl_staterep.envs._display.NoDisplayError`
            before anything connects, and an instance's ``metadata`` lists ``"human"`` only
            where a display is found).
        obs_mode: ``"pixels"`` (uint8 HxWx3 image) or ``"state"`` (float32 6-vector).
        views: extra cameras, names from :data:`VIEWS`: ``"left_shoulder"`` and
            ``"right_shoulder"`` (fixed, above and beside the arm's base, looking at the
            tray), ``"gripper"`` (on the end effector, looking down between the fingers) and
            ``"default"`` (the env's own camera). Each step's ``info["views"]`` then maps
            every name to its uint8 HxWx3 image (:meth:`render_views`), rendered at the
            observation's size. The default ``()`` renders nothing extra: the observation,
            the action and reward streams, ``info`` and the random draws are those of an
            env without the option (extra renders change no physics and draw no numbers).
        object_mask: add ``info["object_ids"]``, a uint8 HxW map of the observation image
            (0: no object; ``k``: the ``k``-th object of ``info["object_positions"]``,
            1-based), see :meth:`object_id_map`. ``False`` (default) renders nothing extra;
            the option changes neither the observation stream nor the random draws.
        physics_shortcuts: the speed-ups described in the module docstring; ``False`` runs
            the original's physics path (slow; for checking that statistics agree).
        ik: the arm's inverse kinematics: ``"null_space"`` (default, the recorded results'
            form) or ``"original"``, the call the original ``Kuka`` class makes (its
            ``useNullSpace = 21`` skips the null-space branch): see
            :mod:`trl_staterep.envs._kuka_robot`. With ``physics_shortcuts=False`` it is the
            original's arm to the step.
        **aliases: the original's camelCase names (``maxSteps=20`` ...).

    Flags (``is_test``, ``is_discrete``, ``renders`` ...) must be ``bool``s (``is_test="no"``
    is refused, not read as true) and numbers must lie in their ranges; a wrong option
    raises ``ValueError`` naming it.

    Example:
        >>> env = KukaGraspEnv(image_size=32, num_objects=1)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, env.action_space.shape
        ((32, 32, 3), dtype('uint8'), (4,))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> sorted(k for k in info if k.startswith("object"))
        ['object_orientations', 'object_positions']
        >>> env.close()
    """

    metadata = {"render_modes": list(_RENDER_MODES_LISTED), "render_fps": 3}

    def __init__(
        self,
        urdf_root: str = DEFAULT_URDF_ROOT,
        action_repeat: int = 80,
        is_enable_self_collision: bool = True,
        renders: bool = False,
        is_discrete: bool = False,
        max_steps: int = 20,
        dv: float = 0.06,
        remove_height_hack: bool = True,
        block_random: float = 0.3,
        camera_random: float = 0.0,
        width: int = 48,
        height: int = 48,
        num_objects: int = 5,
        is_test: bool = False,
        *,
        image_size: int | None = None,
        render_mode: str | None = None,
        obs_mode: str = "pixels",
        views: Any = (),
        object_mask: bool = False,
        physics_shortcuts: bool = True,
        ik: str = "null_space",
        **aliases: Any,
    ) -> None:
        given = dict(
            urdf_root=urdf_root,
            action_repeat=action_repeat,
            is_enable_self_collision=is_enable_self_collision,
            renders=renders,
            is_discrete=is_discrete,
            max_steps=max_steps,
            remove_height_hack=remove_height_hack,
            block_random=block_random,
            camera_random=camera_random,
            num_objects=num_objects,
            is_test=is_test,
        )
        for key, value in aliases.items():
            if key not in _ALIASES:
                valid = sorted(
                    set(given)
                    | {
                        "dv",
                        "width",
                        "height",
                        "image_size",
                        "render_mode",
                        "obs_mode",
                        "views",
                        "object_mask",
                        "physics_shortcuts",
                        "ik",
                    }
                )
                # Python's own wording, which wrappers (TorchRL's GymEnv) look for.
                raise TypeError(
                    f"KukaGraspEnv.__init__() got an unexpected keyword argument {key!r}; "
                    f"expected one of {valid} (or the original's camelCase names "
                    f"{sorted(_ALIASES)})"
                )
            given[_ALIASES[key]] = value

        def check(fn, name, value, *args):
            return fn(name, value, *args, owner="KukaGraspEnv")

        render_mode = check(check_choice, "render_mode", render_mode, _RENDER_MODES)
        obs_mode = check(check_choice, "obs_mode", obs_mode, ("pixels", "state"))
        self._ik = check(check_choice, "ik", ik, IK_MODES)
        self.views: tuple[str, ...] = _check_views(views, "KukaGraspEnv: views")
        if image_size is not None:
            width = height = check(check_int, "image_size", image_size, 8, MAX_IMAGE_SIZE)
        self._width = check(check_int, "width", width, 8, MAX_IMAGE_SIZE)
        self._height = check(check_int, "height", height, 8, MAX_IMAGE_SIZE)
        self._action_repeat = check(check_int, "action_repeat", given["action_repeat"], 1)
        self._max_steps = check(check_int, "max_steps", given["max_steps"], 1)
        self._num_objects = check(
            check_int, "num_objects", given["num_objects"], 1, MAX_NUM_OBJECTS
        )
        self._block_random = check(check_number, "block_random", given["block_random"], 0, 1)
        self._camera_random = check(check_number, "camera_random", given["camera_random"], 0, 1)
        self._dv = check(check_number, "dv", dv, 0, 1)
        if self._dv == 0:
            raise ValueError(f"KukaGraspEnv: dv must be a number in (0, 1] metres, got {dv!r}")
        for name in ("is_discrete", "remove_height_hack", "is_test", "is_enable_self_collision"):
            given[name] = check(check_bool, name, given[name])
        self._is_discrete = given["is_discrete"]
        self._remove_height_hack = given["remove_height_hack"]
        self._is_test = given["is_test"]
        self._is_enable_self_collision = given["is_enable_self_collision"]
        self._shortcuts = check(check_bool, "physics_shortcuts", physics_shortcuts)
        self.object_mask: bool = check(check_bool, "object_mask", object_mask)
        given["renders"] = check(check_bool, "renders", given["renders"])
        if not isinstance(given["urdf_root"], str | os.PathLike):
            raise ValueError(
                f"KukaGraspEnv: urdf_root must be a folder path (str), got {given['urdf_root']!r}"
            )
        self._urdf_root = os.fspath(given["urdf_root"])
        if given["renders"] and render_mode not in (None, "human"):
            raise ValueError("KukaGraspEnv: renders=True opens the GUI; use render_mode='human'")
        self.render_mode = "human" if given["renders"] else render_mode
        self.obs_mode = obs_mode
        if self.render_mode == "human":
            # Before connecting: without an X server pybullet's GUI client hangs for ever.
            require_display("KukaGraspEnv", x11=True)
        # "human" is listed only where a window can open (gymnasium's check_env makes the
        # env once per listed mode); the class keeps it so gym.make passes it through.
        self.metadata = {
            **self.metadata,
            "render_modes": render_modes(list(_RENDER_MODES_LISTED), x11=True),
        }
        self._files = object_files(self._urdf_root, self._is_test)
        if not self._files:
            raise ValueError(
                f"KukaGraspEnv: urdf_root={self._urdf_root!r} holds no random_urdfs objects "
                f"of the {'test' if self._is_test else 'train'} split"
            )

        if self._is_discrete:
            self.action_space = spaces.Discrete(9 if self._remove_height_hack else 7)
        else:
            dim = 4 if self._remove_height_hack else 3
            self.action_space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        if obs_mode == "pixels":
            self.observation_space = spaces.Box(
                0, 255, shape=(self._height, self._width, 3), dtype=np.uint8
            )
        else:
            high = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0], dtype=np.float32)
            self.observation_space = spaces.Box(-high, high, dtype=np.float32)

        self._client = self._settle_client = -1
        self._layers: _LayeredCamera | None = None
        self.settled_with_arm = 0  # resets that had to drop the objects beside the arm
        self.world_rebuilds = 0  # pybullet worlds built again to free removed objects' meshes
        self._connect()
        self._build_world()
        self._view_matrix = self._proj_matrix = None
        if self._camera_random == 0:
            self._set_camera(0.0, 0.0, 0.0)
        self._object_uids: list[int] = []
        self.scene_files: list[str] = []  # URDFs of the objects in the tray this episode
        self._awake_check: list[int] = []
        self._scene_top = math.inf
        self._image: np.ndarray | None = None
        self._ids: np.ndarray | None = None  # this step's object_id_map (cached)
        self._env_step = 0
        self._attempted_grasp = False
        self._needs_reset = True

    # ------------------------------------------------------------------ set-up
    def _connect(self) -> None:
        if self.render_mode == "human":
            cid = p.connect(p.SHARED_MEMORY)
            if cid < 0:
                cid = p.connect(p.GUI)
            p.resetDebugVisualizerCamera(1.3, 180, -41, [0.52, -0.2, -0.33], physicsClientId=cid)
        else:
            cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("KukaGraspEnv: could not connect to a pybullet physics server")
        self._client = cid

    def _build_world(self) -> None:
        c, root = self._client, self._urdf_root
        if not self._shortcuts:
            p.resetSimulation(physicsClientId=c)
        static = self._build_static(c)
        self._arm = KukaArm(c, root, ik=self._ik)
        self._tray = p.loadURDF(
            os.path.join(root, "tray/tray.urdf"),
            [0.64, 0.075, -0.19],
            [0, 0, 1, 0],
            useMaximalCoordinates=self._shortcuts,
            physicsClientId=c,
        )
        self._static_uids = [*static, self._tray]
        p.stepSimulation(physicsClientId=c)
        self._arm_world_loads = 0
        if not self._shortcuts:
            return
        # The arm reaches its rest pose under its motors within ~100 steps (joints move by
        # 2e-5 rad); the original gets 1 + 500 * num_objects steps before the first action.
        for _ in range(_ARM_PRESETTLE_STEPS):
            p.stepSimulation(physicsClientId=c)
        self._start_state = p.saveState(physicsClientId=c)
        self._arm_aabbs = [
            p.getAABB(self._arm.uid, link, physicsClientId=c)
            for link in range(-1, self._arm.num_joints)
        ]
        # Objects fall and settle in a second world without the arm (which cannot touch them
        # there, see _reset_fast): the arm's motors cost more per step than the drop.
        if self._settle_client < 0:  # first build (a rebuild leaves the settling world be)
            sc = p.connect(p.DIRECT)
            if sc < 0:
                raise RuntimeError("KukaGraspEnv: could not connect a pybullet settling client")
            self._settle_client = sc
            self._build_settle_world()

    def _build_settle_world(self) -> None:
        sc = self._settle_client
        static = self._build_static(sc)
        tray = p.loadURDF(
            os.path.join(self._urdf_root, "tray/tray.urdf"),
            [0.64, 0.075, -0.19],
            [0, 0, 1, 0],
            useMaximalCoordinates=True,
            physicsClientId=sc,
        )
        self._settle_static_uids = [*static, tray]
        self._settle_state = p.saveState(physicsClientId=sc)
        self._settle_uids: list[int] = []
        self._settle_world_loads = 0

    def _rebuild_if_grown(self) -> None:
        """Build a world afresh once it has loaded enough objects (the leak fix).

        pybullet frees a body's collision meshes only in ``resetSimulation``, not in
        ``removeBody`` (bullet3 issues 1807, 3319), so every object loaded and removed costs
        its meshes (~40 kB for a random_urdfs object): ~0.6 MB per reset of 5 objects in two
        worlds. After ``_MAX_WORLD_LOADS`` loads a world is reset and built again the way
        the constructor built it, which releases them (and glibc is asked to hand the freed
        pages back); the static bodies, the saved start state and so every later frame are
        the same as in a fresh env.
        """
        rebuilt = False
        if self._settle_world_loads >= _MAX_WORLD_LOADS:
            p.resetSimulation(physicsClientId=self._settle_client)
            self._build_settle_world()
            self.world_rebuilds += 1
            rebuilt = True
        if self._arm_world_loads >= _MAX_WORLD_LOADS:
            p.resetSimulation(physicsClientId=self._client)
            self._object_uids = []
            self._layers = None  # body colours and layers belong to the old world
            self._build_world()
            self.world_rebuilds += 1
            rebuilt = True
        if rebuilt:
            _release_freed_memory()

    def _build_static(self, c: int) -> list[int]:
        root, mc = self._urdf_root, self._shortcuts
        p.setPhysicsEngineParameter(
            numSolverIterations=SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        p.setTimeStep(TIME_STEP, physicsClientId=c)
        plane = p.loadURDF(
            os.path.join(root, "plane.urdf"),
            [0, 0, -1],
            useMaximalCoordinates=mc,
            physicsClientId=c,
        )
        table = p.loadURDF(
            os.path.join(root, "table/table.urdf"),
            [0.5, 0.0, -0.82],
            [0, 0, 0, 1],
            useMaximalCoordinates=mc,
            physicsClientId=c,
        )
        p.setGravity(0, 0, -10, physicsClientId=c)
        return [plane, table]

    def _fixed_view_matrices(self) -> dict[str, tuple]:
        aspect = self._width / self._height
        c = self._client
        proj = p.computeProjectionMatrixFOV(_SHOULDER_FOV, aspect, 0.01, 10, physicsClientId=c)
        return {
            name: (p.computeViewMatrix(eye, _SHOULDER_LOOK, [0, 0, 1], physicsClientId=c), proj)
            for name, eye in _SHOULDER_EYES.items()
        }

    def _gripper_view_matrix(self) -> tuple:
        pos, orn = self._arm.ee_pose()
        rot = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        forward, up = rot[:, 2], rot[:, 0]
        eye = np.asarray(pos) + _GRIPPER_OFFSET * forward
        c = self._client
        view = p.computeViewMatrix(
            eye.tolist(), (eye + forward).tolist(), up.tolist(), physicsClientId=c
        )
        proj = p.computeProjectionMatrixFOV(
            _GRIPPER_FOV, self._width / self._height, 0.01, 10, physicsClientId=c
        )
        return view, proj

    def _full_image(self, view, proj) -> np.ndarray:
        # The still layer of _LayeredCamera belongs to the default camera: another camera
        # draws the whole scene in one pass (and leaves the layers as they were).
        if self._layers is not None:
            return np.ascontiguousarray(self._layers.full_render(view, proj))
        _, _, rgba, _, _ = p.getCameraImage(
            self._width,
            self._height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._client,
        )
        return np.ascontiguousarray(
            np.asarray(rgba, dtype=np.uint8).reshape(self._height, self._width, 4)[:, :, :3]
        )

    def render_views(self, views: Any = None) -> dict[str, np.ndarray]:
        """Images of the current step from the cameras ``views`` (default: the env's option).

        Args:
            views: names from :data:`VIEWS`; ``None`` renders the constructor's ``views``.

        Returns:
            ``{name: uint8 HxWx3 image}`` (a copy each; the observation's size).

        Example:
            >>> env = KukaGraspEnv(image_size=16, num_objects=1)
            >>> _ = env.reset(seed=0)
            >>> {k: v.shape for k, v in env.render_views(["gripper", "left_shoulder"]).items()}
            {'gripper': (16, 16, 3), 'left_shoulder': (16, 16, 3)}
            >>> env.close()
        """
        names = self.views if views is None else _check_views(views, "KukaGraspEnv.render_views")
        if not self._object_uids:
            raise RuntimeError("KukaGraspEnv: call reset() before render_views()")
        out = {}
        fixed = None
        for name in names:
            if name == "default":
                out[name] = self._camera_image().copy()
            elif name == "gripper":
                out[name] = self._full_image(*self._gripper_view_matrix())
            else:
                if fixed is None:
                    fixed = self._fixed_view_matrices()
                out[name] = self._full_image(*fixed[name])
        return out

    def object_id_map(self) -> np.ndarray:
        """Which object each pixel of the current observation image shows (uint8 HxW).

        0 where no object is drawn (tray, table, arm, background), ``k`` where the ``k``-th
        object of :meth:`object_positions` is (1-based). It is pybullet's segmentation mask
        of one full render of the default camera, rendered at most once a step; the layers
        of the observation's renderer and the physics are left as they were.

        Example:
            >>> env = KukaGraspEnv(image_size=32, num_objects=2)
            >>> _ = env.reset(seed=0)
            >>> ids = env.object_id_map()
            >>> ids.shape, ids.dtype, sorted(set(ids.ravel().tolist()) - {0}) == [1, 2]
            ((32, 32), dtype('uint8'), True)
            >>> env.close()
        """
        if not self._object_uids:
            raise RuntimeError("KukaGraspEnv: call reset() before object_id_map()")
        if self._ids is None:
            view, proj = self._view_matrix, self._proj_matrix
            if self._layers is not None:
                seg = self._layers.segmentation(view, proj)
            else:
                seg = _segmentation(self._client, self._width, self._height, view, proj)
            ids = np.zeros(seg.shape, dtype=np.uint8)
            for k, uid in enumerate(self._object_uids, 1):
                ids[seg == uid] = k
            self._ids = ids
        return self._ids.copy()

    def _set_camera(self, dpitch: float, dyaw: float, dfov: float) -> None:
        self._view_matrix = p.computeViewMatrixFromYawPitchRoll(
            _CAM_LOOK, 1.0, 245 + dyaw, -56 + dpitch, 0, 2, physicsClientId=self._client
        )
        self._proj_matrix = p.computeProjectionMatrixFOV(
            20.0 + dfov, self._width / self._height, 0.01, 10, physicsClientId=self._client
        )

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: new objects dropped into the tray, arm at its start pose.

        Args:
            seed: seeds ``self.np_random``, the env's only source of randomness.
            options: unused (accepted for the gymnasium API).

        Returns:
            ``(observation, info)``.
        """
        super().reset(seed=seed)
        rng = self.np_random
        if self._camera_random > 0:
            cr = self._camera_random
            dpitch, dyaw, dfov = (
                cr * rng.uniform(-3, 3),
                cr * rng.uniform(-3, 3),
                cr * rng.uniform(-2, 2),
            )
            self._set_camera(dpitch, dyaw, dfov)
        self._attempted_grasp = False
        self._env_step = 0
        chosen = rng.choice(len(self._files), self._num_objects)
        files = [self._files[i] for i in chosen]
        self.scene_files = files
        poses = []
        for _ in files:  # drawn in the original's order: x, y, yaw per object
            x = 0.4 + self._block_random * rng.random()
            y = self._block_random * (rng.random() - 0.5)
            yaw = math.pi / 2 + self._block_random * math.pi * rng.random()
            poses.append(([x, y, 0.15], p.getQuaternionFromEuler([0, 0, yaw])))
        if self._shortcuts:
            self._reset_fast(files, poses)
        else:
            self._build_world()
            self._object_uids = []
            for path, (pos, orn) in zip(files, poses, strict=True):
                self._object_uids.append(p.loadURDF(path, pos, orn, physicsClientId=self._client))
                for _ in range(SETTLE_STEPS):
                    p.stepSimulation(physicsClientId=self._client)
        self._needs_reset = False
        self._image = self._ids = None
        return self._observation(), self._info(False)

    def _reset_fast(self, files: list[str], poses: list) -> None:
        self._rebuild_if_grown()
        c, sc = self._client, self._settle_client
        for uid in self._object_uids:
            p.removeBody(uid, physicsClientId=c)
        p.restoreState(self._start_state, physicsClientId=c)
        self._sleep_static(c, self._static_uids)
        self._arm.reset_targets()
        self._arm.hold_start_pose()  # motor targets are not part of a saved state
        for uid in self._settle_uids:
            p.removeBody(uid, physicsClientId=sc)
        p.restoreState(self._settle_state, physicsClientId=sc)
        self._sleep_static(sc, self._settle_static_uids)
        self._settle_uids = []
        self._object_uids = []
        for path, (pos, orn) in zip(files, poses, strict=True):
            # Each object falls and settles in the arm-free world -- unless at its drop pose
            # it could touch the arm (box test, then the exact shape test in the arm's world).
            suid = p.loadURDF(
                path,
                pos,
                orn,
                useMaximalCoordinates=True,
                flags=p.URDF_IGNORE_VISUAL_SHAPES,
                physicsClientId=sc,
            )
            self._settle_world_loads += 1
            self._settle_uids.append(suid)
            if self._may_touch_arm(path, pos, orn, p.getAABB(suid, physicsClientId=sc)):
                self._settle_beside_arm(files, poses)
                return
            _damp_like_multibody(sc, [suid], initial=True)
            self._settle(sc, self._settle_uids)
        for path, suid in zip(files, self._settle_uids, strict=True):
            pos, orn = p.getBasePositionAndOrientation(suid, physicsClientId=sc)
            uid = p.loadURDF(path, pos, orn, useMaximalCoordinates=True, physicsClientId=c)
            self._arm_world_loads += 1
            self._object_uids.append(uid)
            lin, ang = p.getBaseVelocity(suid, physicsClientId=sc)
            p.resetBaseVelocity(uid, lin, ang, physicsClientId=c)
            _damp_like_multibody(c, [uid], initial=True)
        for uid, still in zip(self._object_uids, self._calm, strict=True):
            if still:
                _put_to_sleep(c, uid)
        self._declare_scene(self._calm)

    def _declare_scene(self, calm: list[bool]) -> None:
        self._awake_check = [
            u for u, still in zip(self._object_uids, calm, strict=True) if not still
        ]
        c = self._client
        self._scene_top = max(
            p.getAABB(u, physicsClientId=c)[1][2] for u in [self._tray, *self._object_uids]
        )
        if self.render_mode == "human":
            return
        if self._layers is None:
            self._layers = _LayeredCamera(self._client, self._width, self._height)
        arm, objs = self._arm.uid, self._object_uids
        still = [(u, None) for u in self._static_uids] + [(arm, [-1])]
        still += [(u, None) for u, ok in zip(objs, calm, strict=True) if ok]
        moving = [(arm, list(range(self._arm.num_joints)))]
        moving += [(u, None) for u, ok in zip(objs, calm, strict=True) if not ok]
        self._layers.set_scene(
            still, moving, watch=[u for u, ok in zip(objs, calm, strict=True) if ok], fresh=objs
        )

    def _may_touch_arm(self, path: str, pos, orn, aabb) -> bool:
        lo, hi = aabb
        m = _SPAWN_MARGIN
        if not any(
            all(lo[k] - m <= ahi[k] and alo[k] <= hi[k] + m for k in range(3))
            for alo, ahi in self._arm_aabbs
        ):
            return False
        c = self._client
        probe = p.loadURDF(path, pos, orn, useMaximalCoordinates=True, physicsClientId=c)
        self._arm_world_loads += 1
        touch = bool(p.getClosestPoints(probe, self._arm.uid, m, physicsClientId=c))
        p.removeBody(probe, physicsClientId=c)
        return touch

    def _settle_beside_arm(self, files: list[str], poses: list) -> None:
        # Rare: an object put down under the gripper could touch it, so drop them all in the
        # arm's world, one after the other, as the original does.
        c = self._client
        self.settled_with_arm += 1
        for uid in self._object_uids:
            p.removeBody(uid, physicsClientId=c)
        self._object_uids = []
        for path, (pos, orn) in zip(files, poses, strict=True):
            uid = p.loadURDF(path, pos, orn, useMaximalCoordinates=True, physicsClientId=c)
            self._arm_world_loads += 1
            self._object_uids.append(uid)
            _damp_like_multibody(c, [uid], initial=True)
            self._settle(c, self._object_uids)
        self._declare_scene(self._calm)

    @staticmethod
    def _sleep_static(c: int, uids: list[int]) -> None:
        # pybullet leaves static bodies "active", so Bullet would test every sleeping object
        # against the tray each step; asleep, those pairs are skipped (touching wakes them).
        for uid in uids:
            p.changeDynamics(uid, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=c)

    def _settle(self, c: int, uids: list[int]) -> None:
        """The original's 500 physics steps after an object is dropped, cheaper.

        An object at rest sleeps at once (so the ones still falling or sliding are simulated
        alone) and wakes when something touches it. "At rest": at every check of the last
        ``_WINDOW`` steps its base was within ``_REST_MOVE`` and ``_REST_TURN`` of its
        current pose -- tight enough that an object still tipping over or creeping keeps
        being simulated, as it is in the original. Once every object sleeps, the remaining
        steps would change nothing and are skipped. ``self._calm`` holds who is at rest.
        """
        history = []
        calm = [False] * len(uids)
        asleep = [False] * len(uids)
        back = _WINDOW // _CHECK_EVERY
        for i in range(1, SETTLE_STEPS + 1):
            p.stepSimulation(physicsClientId=c)
            if i % _CHECK_EVERY:
                continue
            now = [p.getBasePositionAndOrientation(u, physicsClientId=c) for u in uids]
            history.append(now)
            _damp_like_multibody(c, uids)
            if len(history) <= back:
                continue
            window = history[-1 - back : -1]
            calm = [all(_at_rest(old[k], now[k]) for old in window) for k in range(len(uids))]
            for k, uid in enumerate(uids):
                if calm[k] and not (asleep[k] and now[k] == window[-1][k]):
                    _put_to_sleep(c, uid)
                asleep[k] = calm[k]
            if all(asleep):
                break  # nothing awake: the rest of the 500 steps would change nothing
        self._calm = calm

    def step(self, action: Any):
        """Move the gripper by ``action``; grasp automatically once it is low enough.

        Args:
            action: ``[dx, dy, dz, da]`` in [-1, 1] (``[dx, dy, da]`` with the height hack),
                or an int in ``range(n)`` in discrete mode.

        Returns:
            ``(observation, reward, terminated, truncated, info)``.
        """
        if self._needs_reset:
            raise RuntimeError(
                "KukaGraspEnv: call reset() before step() (and after an episode ends)"
            )
        dx, dy, dz, da = self._decode_action(action)
        c, arm = self._client, self._arm
        self._env_step += 1
        arm.apply_action([dx, dy, dz, da, FINGER_OPEN])
        human = self.render_mode == "human"
        before = self._awake_poses()
        free = self._free_motion()
        if free:
            p.setPhysicsEngineParameter(
                numSolverIterations=FREE_SOLVER_ITERATIONS, physicsClientId=c
            )
        n = 0
        for _ in range(self._action_repeat):
            p.stepSimulation(physicsClientId=c)
            n += 1
            if self._awake_check and n % _CHECK_EVERY == 0:
                _damp_like_multibody(c, self._awake_check)
            if human:
                time.sleep(TIME_STEP)
            # The original tests termination inside the loop: on the last step it stops here.
            if self._env_step >= self._max_steps:
                break
        if free:
            p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=c)
        if before and n >= _WINDOW:
            self._sleep_if_still(before)
        if arm.ee_position()[2] <= GRASP_HEIGHT:
            self._grasp()
        self._image = self._ids = None
        reward, success = self._reward()
        terminated = self._attempted_grasp
        truncated = (not terminated) and self._env_step >= self._max_steps
        self._needs_reset = terminated or truncated
        return self._observation(), reward, terminated, truncated, self._info(success)

    def _free_motion(self) -> bool:
        """Whether this action moves the arm through free space only (nothing can touch it).

        The fingertips hang ~0.25 m below the end effector; with the end effector (now and
        at its new target) higher than ``_FREE_CLEARANCE`` above the top of the tray and of
        every object, and no object awake, the only constraints are the arm's joint motors,
        which converge in fewer solver iterations (the end effector then ends up within ~0.15
        mm of where 150 iterations put it, over 20 random actions).
        """
        if not self._shortcuts or self._awake_check:
            return False
        low = min(self._arm.ee_position()[2], self._arm.ee_target[2])
        return low > self._scene_top + _FREE_CLEARANCE

    def _awake_poses(self) -> dict[int, tuple]:
        if not self._shortcuts:
            return {}
        c = self._client
        return {u: p.getBasePositionAndOrientation(u, physicsClientId=c) for u in self._awake_check}

    def _sleep_if_still(self, before: dict[int, tuple]) -> None:
        # An object that came to rest during the step goes to sleep like the settled ones.
        c = self._client
        for uid, old in before.items():
            if _at_rest(old, p.getBasePositionAndOrientation(uid, physicsClientId=c)):
                _put_to_sleep(c, uid)
                self._awake_check.remove(uid)

    def _grasp(self) -> None:
        c, arm = self._client, self._arm
        human = self.render_mode == "human"
        finger = FINGER_OPEN
        for phase_dz in (0.0, 0.001):  # 500 steps closing, then 500 steps lifting
            for i in range(500):
                arm.apply_action([0.0, 0.0, phase_dz, 0.0, finger])
                p.stepSimulation(physicsClientId=c)
                if self._shortcuts and i % _CHECK_EVERY == 0:
                    _damp_like_multibody(c, self._object_uids)
                if human and phase_dz > 0:
                    time.sleep(TIME_STEP)
                finger = max(finger - FINGER_OPEN / 100.0, 0.0)
        self._attempted_grasp = True

    def _reward(self) -> tuple[float, bool]:
        for uid in self._object_uids:
            if (
                p.getBasePositionAndOrientation(uid, physicsClientId=self._client)[0][2]
                > LIFT_HEIGHT
            ):
                return 1.0, True
        return 0.0, False

    def _decode_action(self, action: Any) -> tuple[float, float, float, float]:
        dv = self._dv
        if self._is_discrete:
            n = self.action_space.n
            a = np.asarray(action)
            if a.shape != () or not np.issubdtype(a.dtype, np.integer) or not 0 <= int(a) < n:
                raise ValueError(
                    f"KukaGraspEnv.step: action must be an int in range({n}) in discrete mode, "
                    f"got {action!r}"
                )
            k = int(a)
            if self._remove_height_hack:
                tx, ty, tz, ta = _DISCRETE_NOHH
                return dv * tx[k], dv * ty[k], dv * tz[k], 0.25 * ta[k]
            tx, ty, ta = _DISCRETE_HH
            return dv * tx[k], dv * ty[k], -dv, 0.25 * ta[k]
        shape = self.action_space.shape
        form = "[dx, dy, dz, da]" if self._remove_height_hack else "[dx, dy, da]"
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"KukaGraspEnv.step: action must be a float array {form} of shape {shape}, "
                f"got {action!r}"
            ) from err
        if a.shape != shape:
            raise ValueError(
                f"KukaGraspEnv.step: action must have shape {shape} ({form}), got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"KukaGraspEnv.step: action must be finite, got {a.tolist()}")
        if np.any(np.abs(a) > 1.0 + 1e-6):
            raise ValueError(
                f"KukaGraspEnv.step: action {form} must lie in [-1, 1], got {a.tolist()}"
            )
        a = np.clip(a, -1.0, 1.0)
        if self._remove_height_hack:
            return dv * a[0], dv * a[1], dv * a[2], 0.25 * a[3]
        return dv * a[0], dv * a[1], -dv, 0.25 * a[2]

    # ------------------------------------------------------------------ observations
    def _camera_image(self) -> np.ndarray:
        if self._image is None and self._layers is not None:
            self._image = self._layers.render(self._view_matrix, self._proj_matrix)
        if self._image is None:
            _, _, rgba, _, _ = p.getCameraImage(
                self._width,
                self._height,
                viewMatrix=self._view_matrix,
                projectionMatrix=self._proj_matrix,
                renderer=p.ER_TINY_RENDERER,
                flags=p.ER_NO_SEGMENTATION_MASK,
                physicsClientId=self._client,
            )
            self._image = np.ascontiguousarray(
                np.asarray(rgba, dtype=np.uint8).reshape(self._height, self._width, 4)[:, :, :3]
            )
        return self._image

    def _observation(self) -> np.ndarray:
        if self.obs_mode == "pixels":
            return self._camera_image().copy()
        return self.proprio_state()

    def proprio_state(self) -> np.ndarray:
        """``[ee_x, ee_y, ee_z, cos(angle), sin(angle), steps_left / max_steps]`` (float32)."""
        x, y, z = self._arm.ee_position()
        a = self._arm.ee_angle
        left = (self._max_steps - self._env_step) / self._max_steps
        s = np.array([x, y, z, math.cos(a), math.sin(a), left], dtype=np.float32)
        return np.clip(s, self.observation_space.low, self.observation_space.high)

    def object_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Base positions ``(n, 3)`` and xyzw orientations ``(n, 4)`` of the objects."""
        poses = [
            p.getBasePositionAndOrientation(u, physicsClientId=self._client)
            for u in self._object_uids
        ]
        pos = np.array([q[0] for q in poses], dtype=np.float64).reshape(-1, 3)
        orn = np.array([q[1] for q in poses], dtype=np.float64).reshape(-1, 4)
        return pos, orn

    def object_positions(self) -> np.ndarray:
        """Base positions of the objects in the tray, shape ``(num_objects, 3)``."""
        return self.object_poses()[0]

    def object_orientations(self) -> np.ndarray:
        """Base orientations (xyzw quaternions) of the objects, shape ``(num_objects, 4)``."""
        return self.object_poses()[1]

    def _info(self, success: bool) -> dict[str, Any]:
        pos, orn = self._arm.ee_pose()
        obj_pos, obj_orn = self.object_poses()
        return {
            "grasp_success": bool(success),
            "attempted_grasp": bool(self._attempted_grasp),
            "step": self._env_step,
            "object_positions": obj_pos,
            "object_orientations": obj_orn,
            "ee_position": np.array(pos, dtype=np.float64),
            "ee_orientation": np.array(orn, dtype=np.float64),
            "ee_target": np.array(self._arm.ee_target, dtype=np.float64),
            "ee_angle": float(self._arm.ee_angle),
            **({"views": self.render_views()} if self.views else {}),
            **({"object_ids": self.object_id_map()} if self.object_mask else {}),
        }

    def render(self) -> np.ndarray | None:
        """The camera image of the current step (uint8 HxWx3), rendered at most once a step.

        Returns ``None`` when ``render_mode`` is not ``"rgb_array"`` (the GUI draws itself).
        """
        if self.render_mode != "rgb_array":
            return None
        if not self._object_uids:
            raise RuntimeError("KukaGraspEnv: call reset() before render()")
        return self._camera_image().copy()

    @property
    def client(self) -> int:
        """The pybullet client id this env owns."""
        return self._client

    def close(self) -> None:
        """Disconnect this env's pybullet clients."""
        for name in ("_client", "_settle_client"):
            cid = getattr(self, name, -1)
            if cid >= 0:
                setattr(self, name, -1)
                if p.isConnected(cid):
                    p.disconnect(physicsClientId=cid)
        super().close()

    def __getstate__(self) -> dict:
        # copy.copy, copy.deepcopy and pickle all come here. A copied int client id would
        # drive this env's pybullet world, and the copy's close() would disconnect it.
        raise TypeError(
            "KukaGraspEnv cannot be copied or pickled: its world lives in the pybullet "
            f"physics server of client {self._client}, which a copy would share (and close). "
            "Make another env with the same arguments instead (gymnasium.make(...) or "
            "trl_staterep.envs.make_env(...)); vector envs and TorchRL's ParallelEnv take a "
            "factory that builds one per worker"
        )

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: pybullet may be gone
            pass
