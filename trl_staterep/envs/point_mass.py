"""PointMassPush-v0: a point mass pushes a block to a goal, top-down, in 2-D (pymunk).

A port of the point-mass-and-block task of write-up 000 (github ``sholtodouglas/pointMass``,
``envs/environments.py``, the Feb 2020 version). The original is PyBullet with a buggy
renderer; this one keeps its task semantics in a 2-D pymunk world and renders with numpy.

Semantics kept from the original:

- Point mass: disc of radius 0.2 and mass 1. An action ``a`` in ``[-1, 1]^2`` moves the
  mass's *target* to ``clip(pos + 0.1 * a, -2.6, 2.6)``; a constraint of max force 10 pulls
  the mass there (pymunk: a kinematic control body at the target and a force-limited
  ``PivotJoint``). 20 physics substeps at 240 Hz per env step (12 env steps per second).
  The mass does not turn (the original's fixed constraint also held its orientation).
- Block: square of half-extent 0.35, mass 0.1, sliding on the floor with Coulomb friction
  (pymunk's top-down trick: a ``PivotJoint`` and a ``GearJoint`` to the static body with
  ``max_bias=0`` and a force/torque cap of mu * m * g). Walls at +-2.8 (inner faces at
  +-2.75, as the original's 0.1-thick walls centred on +-2.8). No gravity in the plane.
- Goal and mass start: uniform in ``[-1.3, 1.3]^2``, each coordinate pushed out of
  ``(-0.1, 0.1)`` to +-0.1 as the original's ``crop`` did. Block start: uniform in
  ``[-2, 2]^2``, resampled until its L1 distance to both the goal and the mass is >= 1.0.
  All velocities start at zero, the block unrotated.
- Reward (``reward_type="sparse"``, the default): 0 if ``|block - goal|_1 < 0.5`` else -1.
  ``reward_type="dense"``: ``-(d_t - d_{t-1})`` with ``d`` that L1 distance (times
  ``dense_reward_scale``). The original never ends an episode; the registered id adds a
  200-step ``TimeLimit``. ``terminate_on_success=True`` ends an episode at success.

Images: top-down, x to the right and y up, the view spanning ``[-2.8, 2.8]^2`` (the
original camera's field of view), a plain floor with a thin wall border, a **gold** mass
disc, a **red** block square (rotated with the block) and the goal as a translucent green
diamond that is exactly the success region (L1 ball of radius 0.5). Shapes are anti-aliased
with a one-pixel ramp on their signed distance, drawn only inside each shape's bounding box.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from trl_staterep.envs._display import HumanWindow, render_modes
from trl_staterep.validation import check_bool, check_choice, check_int, check_number

__all__ = [
    "PointMassPushEnv",
    "PointMassRenderer",
    "render_state",
    "world_to_pixel",
    "MASS_RADIUS",
    "BLOCK_HALF_EXTENT",
    "ARENA_HALF_EXTENT",
    "SUCCESS_THRESHOLD",
]

# --- task constants (from the original environment) -------------------------------------
MASS_RADIUS = 0.2
MASS_MASS = 1.0
BLOCK_HALF_EXTENT = 0.35
BLOCK_MASS = 0.1
ACTION_SCALE = 0.1
TARGET_LIMIT = 2.6
MAX_FORCE = 10.0
SUBSTEPS = 20
PHYSICS_DT = 1.0 / 240.0
ARENA_HALF_EXTENT = 2.8  # wall centre lines
WALL_HALF_THICKNESS = 0.05  # inner faces at +-2.75
START_LIMIT = 1.3  # goal and mass start range
MIN_ABS_START = 0.1  # the original's crop(): coordinates pushed out of (-0.1, 0.1)
BLOCK_START_LIMIT = 2.0
MIN_START_DISTANCE = 1.0  # L1, block to goal and block to mass
SUCCESS_THRESHOLD = 0.5  # L1, block to goal
_INNER = ARENA_HALF_EXTENT - WALL_HALF_THICKNESS
VELOCITY_BOUND = 10.0  # observation-space bound on speeds (units/s); never reached

# --- physics details the 2-D port has to choose -----------------------------------------
# PyBullet's defaults under the original's gravity of 10: lateral friction 0.5 on every
# body, combined as a product, so the block slides with mu = 0.25.
_GRAVITY = 10.0
_FLOOR_MU = 0.25
_CONTACT_FRICTION = 0.5  # per shape; pymunk multiplies the two
# Mean distance of a square's points from its centre is 0.765 * half-extent: the friction
# torque of a block turning in place.
_BLOCK_TORQUE = _FLOOR_MU * BLOCK_MASS * _GRAVITY * 0.7652 * BLOCK_HALF_EXTENT
# Bullet corrects constraint error with ERP 0.2 per substep; pymunk's error_bias is the
# fraction left after one second, so 0.8 ** 240 gives the same per-substep correction.
_CONTROL_ERROR_BIAS = 0.8**240
_WALL_THICKNESS = 1.0  # thick static walls so nothing tunnels; only the inner face matters

_ACTION_TOL = 1e-6
_REWARD_TYPES = ("sparse", "dense")
_RENDER_MODES = (None, "rgb_array", "human")
_MAX_IMAGE_SIZE = 1024
_RESET_OPTION_KEYS = ("goal", "mass_pos", "block_pos", "block_angle")

# --- colours (RGB, 0-255) ----------------------------------------------------------------
FLOOR_COLOR = (236, 234, 228)
WALL_COLOR = (90, 90, 90)
MASS_COLOR = (218, 165, 32)  # gold
BLOCK_COLOR = (205, 30, 30)  # red
GOAL_COLOR = (40, 175, 70)  # green
GOAL_ALPHA = 0.55


def world_to_pixel(xy: Any, image_size: int) -> np.ndarray:
    """Map world coordinates to (row, col) pixel coordinates of a rendered image.

    Args:
        xy: array-like ``[..., 2]`` of world x, y.
        image_size: side of the square image.

    Returns:
        float array ``[..., 2]`` of (row, col); the pixel containing the point is their floor.

    Example:
        >>> world_to_pixel([0.0, 0.0], 64)
        array([31.5, 31.5])
    """
    xy = np.asarray(xy, dtype=np.float64)
    px = 2.0 * ARENA_HALF_EXTENT / image_size
    col = (xy[..., 0] + ARENA_HALF_EXTENT) / px - 0.5
    row = (ARENA_HALF_EXTENT - xy[..., 1]) / px - 0.5
    return np.stack([row, col], axis=-1)


class PointMassRenderer:
    """Numpy renderer of the PointMassPush scene at one image size.

    Pixel-centre coordinates and the background (floor and walls) are computed once; each
    frame copies the background and blends three shapes into their bounding boxes.

    Args:
        image_size: side of the square uint8 RGB image (>= 8).

    Example:
        >>> r = PointMassRenderer(32)
        >>> img = r.render((0.0, 0.0), (1.0, 0.0), 0.0, (-1.0, -1.0))
        >>> img.shape, img.dtype
        ((32, 32, 3), dtype('uint8'))
    """

    def __init__(self, image_size: int = 64) -> None:
        _check_image_size(image_size, "PointMassRenderer")
        self.image_size = int(image_size)
        v = ARENA_HALF_EXTENT
        self.pixel_size = 2.0 * v / self.image_size
        centres = (np.arange(self.image_size, dtype=np.float32) + 0.5) * self.pixel_size
        self._xs = (centres - v).astype(np.float32)  # column -> world x
        self._ys = (v - centres).astype(np.float32)  # row -> world y
        self._inv_px = np.float32(1.0 / self.pixel_size)
        self._mass_color = np.asarray(MASS_COLOR, np.float32)
        self._block_color = np.asarray(BLOCK_COLOR, np.float32)
        self._goal_color = np.asarray(GOAL_COLOR, np.float32)
        self.background = self._make_background()

    def _make_background(self) -> np.ndarray:
        img = np.empty((self.image_size, self.image_size, 3), np.float32)
        img[:] = np.asarray(FLOOR_COLOR, np.float32)
        inner = ARENA_HALF_EXTENT - WALL_HALF_THICKNESS
        # Signed distance to the wall region (outside the inner square), coverage ramp.
        d = np.maximum(np.abs(self._xs)[None, :], np.abs(self._ys)[:, None]) - inner
        alpha = np.clip(0.5 + d * self._inv_px, 0.0, 1.0)[..., None]
        img += alpha * (np.asarray(WALL_COLOR, np.float32) - img)
        return (img + 0.5).astype(np.uint8)

    def _window(self, cx: float, cy: float, radius: float):
        """Pixel slices covering a disc of ``radius`` (plus one pixel) around (cx, cy)."""
        v, px, n = ARENA_HALF_EXTENT, self.pixel_size, self.image_size
        r = radius + px
        j0 = max(0, int(math.floor((cx - r + v) / px)))
        j1 = min(n, int(math.ceil((cx + r + v) / px)))
        i0 = max(0, int(math.floor((v - cy - r) / px)))
        i1 = min(n, int(math.ceil((v - cy + r) / px)))
        if j0 >= j1 or i0 >= i1:
            return None
        return slice(i0, i1), slice(j0, j1)

    @staticmethod
    def _blend(img: np.ndarray, rows: slice, cols: slice, alpha: np.ndarray, color) -> None:
        region = img[rows, cols].astype(np.float32)
        region += alpha[..., None] * (color - region)
        region += 0.5
        img[rows, cols] = region  # float -> uint8 truncates: with the +0.5 it rounds

    def _draw_goal(self, img: np.ndarray, gx: float, gy: float) -> None:
        win = self._window(gx, gy, SUCCESS_THRESHOLD)
        if win is None:
            return
        rows, cols = win
        dx = np.abs(self._xs[cols] - np.float32(gx))[None, :]
        dy = np.abs(self._ys[rows] - np.float32(gy))[:, None]
        sdf = (dx + dy - np.float32(SUCCESS_THRESHOLD)) * np.float32(1.0 / math.sqrt(2.0))
        alpha = np.clip(0.5 - sdf * self._inv_px, 0.0, 1.0) * np.float32(GOAL_ALPHA)
        self._blend(img, rows, cols, alpha, self._goal_color)

    def _draw_block(self, img: np.ndarray, bx: float, by: float, angle: float) -> None:
        win = self._window(bx, by, BLOCK_HALF_EXTENT * math.sqrt(2.0))
        if win is None:
            return
        rows, cols = win
        c, s = np.float32(math.cos(angle)), np.float32(math.sin(angle))
        dx = (self._xs[cols] - np.float32(bx))[None, :]
        dy = (self._ys[rows] - np.float32(by))[:, None]
        # Box SDF as max over the two slab distances: exact on the faces, sharp corners.
        u = np.abs(c * dx + s * dy)
        w = np.abs(c * dy - s * dx)
        sdf = np.maximum(u, w) - np.float32(BLOCK_HALF_EXTENT)
        alpha = np.clip(0.5 - sdf * self._inv_px, 0.0, 1.0)
        self._blend(img, rows, cols, alpha, self._block_color)

    def _draw_mass(self, img: np.ndarray, mx: float, my: float) -> None:
        win = self._window(mx, my, MASS_RADIUS)
        if win is None:
            return
        rows, cols = win
        dx = (self._xs[cols] - np.float32(mx))[None, :]
        dy = (self._ys[rows] - np.float32(my))[:, None]
        sdf = np.sqrt(dx * dx + dy * dy) - np.float32(MASS_RADIUS)
        alpha = np.clip(0.5 - sdf * self._inv_px, 0.0, 1.0)
        self._blend(img, rows, cols, alpha, self._mass_color)

    def render(
        self,
        mass_xy: Any,
        block_xy: Any,
        block_angle: float,
        goal_xy: Any,
        *,
        show_goal: bool = True,
        show_mass: bool = True,
    ) -> np.ndarray:
        """Render one state.

        Args:
            mass_xy: mass centre (x, y).
            block_xy: block centre (x, y).
            block_angle: block rotation in radians (counter-clockwise).
            goal_xy: goal (x, y).
            show_goal: draw the goal marker.
            show_mass: draw the mass.

        Returns:
            uint8 array ``[image_size, image_size, 3]``; row 0 is the top (largest y).
        """
        img = self.background.copy()
        if show_goal:
            self._draw_goal(img, float(goal_xy[0]), float(goal_xy[1]))
        self._draw_block(img, float(block_xy[0]), float(block_xy[1]), float(block_angle))
        if show_mass:
            self._draw_mass(img, float(mass_xy[0]), float(mass_xy[1]))
        return img


@lru_cache(maxsize=8)
def _renderer(image_size: int) -> PointMassRenderer:
    return PointMassRenderer(image_size)


def render_state(
    mass_xy: Any,
    block_xy: Any,
    block_angle: float,
    goal_xy: Any,
    image_size: int = 64,
    *,
    show_goal: bool = True,
    show_mass: bool = True,
) -> np.ndarray:
    """Render any PointMassPush state without an environment (e.g. for datasets).

    Args:
        mass_xy: mass centre (x, y).
        block_xy: block centre (x, y).
        block_angle: block rotation in radians.
        goal_xy: goal (x, y).
        image_size: side of the square image (>= 8).
        show_goal: draw the goal marker.
        show_mass: draw the mass.

    Returns:
        uint8 ``[image_size, image_size, 3]`` image, identical to ``env.render()`` for the
        same state.

    Example:
        >>> img = render_state((0.0, 0.0), (1.0, 0.5), 0.3, (-1.0, 1.0), image_size=48)
        >>> img.shape
        (48, 48, 3)
    """
    _check_image_size(image_size, "render_state")
    return _renderer(int(image_size)).render(
        mass_xy, block_xy, block_angle, goal_xy, show_goal=show_goal, show_mass=show_mass
    )


def _check_image_size(image_size: Any, who: str) -> None:
    check_int("image_size", image_size, 8, _MAX_IMAGE_SIZE, owner=who)


def _crop(v: float) -> float:
    """The original's crop(): push a coordinate out of (-0.1, 0.1)."""
    if 0.0 <= v < MIN_ABS_START:
        return MIN_ABS_START
    if -MIN_ABS_START < v < 0.0:
        return -MIN_ABS_START
    return v


def _disc_square_overlap(mass_xy, block_xy, block_angle: float) -> bool:
    """Whether the mass disc intersects the (rotated) block square."""
    dx, dy = mass_xy[0] - block_xy[0], mass_xy[1] - block_xy[1]
    c, s = math.cos(block_angle), math.sin(block_angle)
    u, v = abs(c * dx + s * dy), abs(c * dy - s * dx)
    qu, qv = max(u - BLOCK_HALF_EXTENT, 0.0), max(v - BLOCK_HALF_EXTENT, 0.0)
    return qu * qu + qv * qv < MASS_RADIUS * MASS_RADIUS


def _as_xy(value: Any, name: str, limit: float) -> tuple[float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > limit):
        raise ValueError(
            f"reset options[{name!r}] must be a finite (x, y) pair within [-{limit}, {limit}], "
            f"got {value!r}"
        )
    return float(arr[0]), float(arr[1])


class PointMassPushEnv(gym.Env):
    """Point mass pushes a block to a goal (top-down, 2-D, pymunk); a gymnasium goal env.

    Observation: a ``Dict`` with ``observation`` (float32 ``[8]``: mass x, y, vx, vy, block
    x, y, vx, vy), ``achieved_goal`` (block x, y) and ``desired_goal`` (goal x, y). Action:
    ``Box(-1, 1, (2,), float32)``, a displacement of the mass's target by ``0.1 * action``.
    ``info`` holds ``is_success`` (L1 distance of block to goal < 0.5), ``distance`` (that
    L1 distance) and ``previous_achieved_goal`` (the block position before the step, which
    the dense :meth:`compute_reward` needs).

    Args:
        render_mode: ``None``, ``"rgb_array"`` (``render()`` then returns a uint8 image) or
            ``"human"`` (a pygame window drawn at every reset and step; needs a display,
            else :class:`~trl_staterep.envs._display.NoDisplayError`, and pygame).
        image_size: side of the square rendered image (an int in [8, 1024]).
        reward_type: ``"sparse"`` (0 on success, else -1) or ``"dense"`` (minus the change
            of the block-goal L1 distance).
        terminate_on_success: end the episode (``terminated=True``) at success; the
            original never ends by itself.
        dense_reward_scale: factor on the dense reward (the original's dense variant used
            1000; 1.0 keeps the reference's ``-(change of distance)``).
        goal_pixels: add the goal image (:meth:`render_goal`, uint8 HWC) to the
            observation under ``goal_pixels``, so goal-conditioned transforms such as
            ``LatentDistanceReward`` read it from the env. Rendered once per reset.

    Reset ``options`` may fix the start: ``goal``, ``mass_pos``, ``block_pos`` (x, y pairs)
    and ``block_angle`` (radians); the others are sampled as usual, and with a fixed
    ``block_pos`` a sampled goal or mass keeps the usual L1 distance (``MIN_START_DISTANCE``)
    from it. Fixed positions are taken as given (a mass on the block is refused).

    Example:
        >>> import gymnasium as gym
        >>> import trl_staterep.envs  # registers the ids
        >>> env = gym.make("trl_staterep/PointMassPush-v0", render_mode="rgb_array")
        >>> obs, info = env.reset(seed=0)
        >>> obs["observation"].shape, env.render().shape
        ((8,), (64, 64, 3))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> reward in (0.0, -1.0)
        True
    """

    metadata = {
        "render_modes": ["rgb_array", "human"],
        "render_fps": int(round(1.0 / (SUBSTEPS * PHYSICS_DT))),
    }

    def __init__(
        self,
        render_mode: str | None = None,
        image_size: int = 64,
        reward_type: str = "sparse",
        terminate_on_success: bool = False,
        dense_reward_scale: float = 1.0,
        goal_pixels: bool = False,
    ) -> None:
        owner = "PointMassPushEnv"
        self.render_mode = check_choice("render_mode", render_mode, _RENDER_MODES, owner=owner)
        self.image_size = check_int("image_size", image_size, 8, _MAX_IMAGE_SIZE, owner=owner)
        self.reward_type = check_choice("reward_type", reward_type, _REWARD_TYPES, owner=owner)
        self.terminate_on_success = check_bool(
            "terminate_on_success", terminate_on_success, owner=owner
        )
        self.dense_reward_scale = check_number(
            "dense_reward_scale", dense_reward_scale, owner=owner
        )
        self.goal_pixels = check_bool("goal_pixels", goal_pixels, owner=owner)
        # "human" is listed only where a window can open (gymnasium's check_env makes the
        # env once per listed mode); the class keeps it so gym.make passes it through.
        self.metadata = {**self.metadata, "render_modes": render_modes(["rgb_array", "human"])}
        self._window = None
        if render_mode == "human":
            self._window = HumanWindow(owner, self.metadata["render_fps"])
        self._goal_image: np.ndarray | None = None

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        # Positions stay inside the walls; speeds stay far below VELOCITY_BOUND (the
        # force-limited drive keeps the mass under about 1.6 units/s, the block follows it).
        p, v = ARENA_HALF_EXTENT, VELOCITY_BOUND
        obs_high = np.array([p, p, v, v, p, p, v, v], dtype=np.float32)
        goal_box = spaces.Box(-ARENA_HALF_EXTENT, ARENA_HALF_EXTENT, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-obs_high, obs_high, dtype=np.float32),
                "achieved_goal": goal_box,
                "desired_goal": goal_box,
            }
        )
        if self.goal_pixels:
            self.observation_space["goal_pixels"] = spaces.Box(
                0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8
            )
        self._renderer = _renderer(self.image_size)
        self._goal = (0.0, 0.0)
        self._goal_mass_xy = (0.0, 0.0)
        self._prev_distance = 0.0
        self._space: pymunk.Space | None = None
        self._build_space()

    # --- physics -------------------------------------------------------------------------
    def _build_space(self) -> None:
        """A fresh pymunk world: rebuilt on every reset so no contact cache or warm start
        carries over between episodes (same seed -> same trajectory, whatever came before)."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = 10
        # pymunk's default slop (0.1) is sized for pixel units; ours are metres.
        space.collision_slop = 0.002

        inner = ARENA_HALF_EXTENT - WALL_HALF_THICKNESS
        t, length = _WALL_THICKNESS, 2.0 * (inner + _WALL_THICKNESS)
        walls = []
        for cx, cy, w, h in (
            (inner + t / 2, 0.0, t, length),
            (-inner - t / 2, 0.0, t, length),
            (0.0, inner + t / 2, length, t),
            (0.0, -inner - t / 2, length, t),
        ):
            hw, hh = w / 2, h / 2
            wall = pymunk.Poly(
                space.static_body,
                [(cx - hw, cy - hh), (cx + hw, cy - hh), (cx + hw, cy + hh), (cx - hw, cy + hh)],
            )
            wall.friction = _CONTACT_FRICTION
            wall.elasticity = 0.0
            walls.append(wall)
        space.add(*walls)

        mass = pymunk.Body(MASS_MASS, math.inf)  # infinite moment: the mass never turns
        mass_shape = pymunk.Circle(mass, MASS_RADIUS)
        mass_shape.friction = _CONTACT_FRICTION
        mass_shape.elasticity = 0.0
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        drive = pymunk.PivotJoint(control, mass, (0.0, 0.0), (0.0, 0.0))
        drive.max_force = MAX_FORCE
        drive.error_bias = _CONTROL_ERROR_BIAS

        h = BLOCK_HALF_EXTENT
        block = pymunk.Body(BLOCK_MASS, pymunk.moment_for_box(BLOCK_MASS, (2 * h, 2 * h)))
        block_shape = pymunk.Poly.create_box(block, (2 * h, 2 * h))
        block_shape.friction = _CONTACT_FRICTION
        block_shape.elasticity = 0.0
        slide = pymunk.PivotJoint(space.static_body, block, (0.0, 0.0), (0.0, 0.0))
        slide.max_bias = 0.0  # only resists velocity: Coulomb friction, no spring back
        slide.max_force = _FLOOR_MU * BLOCK_MASS * _GRAVITY
        turn = pymunk.GearJoint(space.static_body, block, 0.0, 1.0)
        turn.max_bias = 0.0
        turn.max_force = _BLOCK_TORQUE

        space.add(mass, mass_shape, control, drive, block, block_shape, slide, turn)
        self._space, self._mass, self._control, self._block = space, mass, control, block

    def _check_action(self, action: Any) -> tuple[float, float]:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise TypeError(
                f"PointMassPushEnv.step: action must be an array of shape (2,) with values in "
                f"[-1, 1], got {action!r}"
            ) from err
        if a.shape != (2,):
            raise ValueError(
                f"PointMassPushEnv.step: action must have shape (2,) with values in [-1, 1], "
                f"got shape {a.shape}"
            )
        a0, a1 = float(a[0]), float(a[1])
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(
                f"PointMassPushEnv.step: action must be finite, shape (2,), in [-1, 1]; got {a}"
            )
        if abs(a0) > 1.0 + _ACTION_TOL or abs(a1) > 1.0 + _ACTION_TOL:
            raise ValueError(
                f"PointMassPushEnv.step: action must lie in [-1, 1] (shape (2,)); got {a}"
            )
        return a0, a1

    # --- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - set(_RESET_OPTION_KEYS)
        if unknown:
            raise ValueError(
                f"PointMassPushEnv.reset: unknown options {sorted(unknown)}; "
                f"expected keys among {_RESET_OPTION_KEYS}"
            )
        rng = self.np_random
        # A fixed block keeps the sampled goal and mass as far from it as the usual
        # block sampling keeps the block from them; without that a sampled mass could lie
        # on the fixed block (an error) or the goal under it (solved at reset).
        fixed_block = None
        if "block_pos" in opts:
            fixed_block = _as_xy(opts["block_pos"], "block_pos", _INNER - BLOCK_HALF_EXTENT)

        def far_from_block(xy: tuple[float, float]) -> bool:
            if fixed_block is None:
                return True
            return abs(xy[0] - fixed_block[0]) + abs(xy[1] - fixed_block[1]) >= MIN_START_DISTANCE

        def sample_start() -> tuple[float, float]:
            while True:  # the L1 ball (area 2) never covers the start square (area 6.76)
                xy = (
                    _crop(rng.uniform(-START_LIMIT, START_LIMIT)),
                    _crop(rng.uniform(-START_LIMIT, START_LIMIT)),
                )
                if far_from_block(xy):
                    return xy

        # Sampling order of the original: goal, then mass, then block.
        if "goal" in opts:
            goal = _as_xy(opts["goal"], "goal", ARENA_HALF_EXTENT)
        else:
            goal = sample_start()
        if "mass_pos" in opts:
            mass_pos = _as_xy(opts["mass_pos"], "mass_pos", _INNER - MASS_RADIUS)
        else:
            mass_pos = sample_start()
        if fixed_block is not None:
            block_pos = fixed_block
        else:
            while True:
                bx, by = rng.uniform(-BLOCK_START_LIMIT, BLOCK_START_LIMIT, size=2)
                if (
                    abs(bx - goal[0]) + abs(by - goal[1]) >= MIN_START_DISTANCE
                    and abs(bx - mass_pos[0]) + abs(by - mass_pos[1]) >= MIN_START_DISTANCE
                ):
                    block_pos = (float(bx), float(by))
                    break
        block_angle = opts.get("block_angle", 0.0)
        if not isinstance(block_angle, (int, float, np.floating)) or not math.isfinite(block_angle):
            raise ValueError(
                f"reset options['block_angle'] must be a finite angle in radians, got {block_angle!r}"
            )
        block_angle = float(block_angle)
        if _disc_square_overlap(mass_pos, block_pos, block_angle):
            raise ValueError(
                f"reset options: the mass at {mass_pos} would overlap the block at {block_pos}"
            )

        self._build_space()
        self._mass.position = mass_pos
        self._control.position = mass_pos
        self._block.position = block_pos
        self._block.angle = block_angle
        self._space.reindex_shapes_for_body(self._mass)
        self._space.reindex_shapes_for_body(self._block)
        self._goal = (float(goal[0]), float(goal[1]))

        # Where the goal image puts the mass: just behind the block, as a push from the
        # block's start would leave it.
        dx, dy = goal[0] - block_pos[0], goal[1] - block_pos[1]
        norm = math.hypot(dx, dy) or 1.0
        back = BLOCK_HALF_EXTENT + MASS_RADIUS + 0.05
        lim = ARENA_HALF_EXTENT - WALL_HALF_THICKNESS - MASS_RADIUS
        self._goal_mass_xy = (
            min(max(goal[0] - back * dx / norm, -lim), lim),
            min(max(goal[1] - back * dy / norm, -lim), lim),
        )
        self._goal_image = None  # the new episode's goal image is rendered on first use

        obs = self._get_obs()
        self._prev_distance = self._distance()
        info = self._info(self._prev_distance, obs["achieved_goal"].copy())
        self._show()
        return obs, info

    def step(self, action: Any):
        a0, a1 = self._check_action(action)
        mass = self._mass
        mx, my = mass.position
        prev_block = np.array(self._block.position, dtype=np.float32)
        tx = min(max(mx + ACTION_SCALE * a0, -TARGET_LIMIT), TARGET_LIMIT)
        ty = min(max(my + ACTION_SCALE * a1, -TARGET_LIMIT), TARGET_LIMIT)
        self._control.position = (tx, ty)
        step = self._space.step
        for _ in range(SUBSTEPS):
            step(PHYSICS_DT)

        obs = self._get_obs()
        d = self._distance()
        success = d < SUCCESS_THRESHOLD
        if self.reward_type == "sparse":
            reward = 0.0 if success else -1.0
        else:
            reward = -(d - self._prev_distance) * self.dense_reward_scale
        self._prev_distance = d
        terminated = bool(success and self.terminate_on_success)
        self._show()
        return obs, float(reward), terminated, False, self._info(d, prev_block)

    def _show(self) -> None:
        if self._window is not None:
            self._window.show(self._frame())

    def _distance(self) -> float:
        bx, by = self._block.position
        return abs(bx - self._goal[0]) + abs(by - self._goal[1])

    def _get_obs(self) -> dict[str, np.ndarray]:
        mx, my = self._mass.position
        mvx, mvy = self._mass.velocity
        bx, by = self._block.position
        bvx, bvy = self._block.velocity
        obs = {
            "observation": np.array([mx, my, mvx, mvy, bx, by, bvx, bvy], dtype=np.float32),
            "achieved_goal": np.array([bx, by], dtype=np.float32),
            "desired_goal": np.array(self._goal, dtype=np.float32),
        }
        if self.goal_pixels:
            if self._goal_image is None:
                self._goal_image = self.render_goal()
            obs["goal_pixels"] = self._goal_image.copy()  # callers may keep or mutate it
        return obs

    def _info(self, distance: float, previous_achieved_goal: np.ndarray) -> dict[str, Any]:
        return {
            "is_success": bool(distance < SUCCESS_THRESHOLD),
            "distance": float(distance),
            "previous_achieved_goal": previous_achieved_goal,
        }

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | float:
        """Reward of (possibly relabelled, batched) goals, as ``step`` computes it (for HER).

        Args:
            achieved_goal: block positions ``[..., 2]``.
            desired_goal: goals ``[..., 2]``.
            info: for ``reward_type="dense"``, a dict (or a sequence of dicts, one per
                batch entry) with ``previous_achieved_goal``; unused for sparse rewards.

        Returns:
            float (unbatched input) or float array ``[...]``.
        """
        ag = np.asarray(achieved_goal, dtype=np.float64)
        dg = np.asarray(desired_goal, dtype=np.float64)
        d = np.abs(ag - dg).sum(-1)
        if self.reward_type == "sparse":
            r = np.where(d < SUCCESS_THRESHOLD, 0.0, -1.0)
        else:
            if info is None:
                raise ValueError(
                    "compute_reward: reward_type='dense' needs info with 'previous_achieved_goal'"
                )
            if isinstance(info, dict):
                prev = np.asarray(info["previous_achieved_goal"], dtype=np.float64)
            else:
                prev = np.stack([np.asarray(i["previous_achieved_goal"]) for i in info])
            d_prev = np.abs(prev - dg).sum(-1)
            r = -(d - d_prev) * self.dense_reward_scale
        return float(r) if np.ndim(r) == 0 else r

    # --- state access and rendering --------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Full physical state: positions, velocities, block angle and goal (floats/tuples)."""
        return {
            "mass_pos": tuple(self._mass.position),
            "mass_vel": tuple(self._mass.velocity),
            "block_pos": tuple(self._block.position),
            "block_vel": tuple(self._block.velocity),
            "block_angle": float(self._block.angle),
            "block_angular_velocity": float(self._block.angular_velocity),
            "goal": self._goal,
        }

    @property
    def block_angle(self) -> float:
        """The block's rotation in radians (not part of the observation)."""
        return float(self._block.angle)

    @property
    def goal_mass_position(self) -> tuple[float, float]:
        """Where :meth:`render_goal` draws the mass: just behind the goal, away from the
        block's start (fixed for the episode)."""
        return self._goal_mass_xy

    def _frame(self) -> np.ndarray:
        return self._renderer.render(
            self._mass.position, self._block.position, self._block.angle, self._goal
        )

    def render(self) -> np.ndarray | None:
        """Top-down uint8 ``[image_size, image_size, 3]`` image (``render_mode="rgb_array"``).

        ``None`` with ``render_mode="human"`` (the window is drawn at every reset and step).
        """
        if self.render_mode is None:
            gym.logger.warn(
                "PointMassPushEnv.render() called with render_mode=None; "
                "construct the env with render_mode='rgb_array' to get images."
            )
            return None
        if self.render_mode == "human":
            return None
        return self._frame()

    def render_goal(self, *, show_mass: bool = True, block_angle: float = 0.0) -> np.ndarray:
        """The goal image: the scene with the block (unrotated) centred on the goal.

        The mass sits at :attr:`goal_mass_position`, fixed for the episode, so the image is
        constant within an episode (a usable target for goal-conditioned rewards).

        Args:
            show_mass: draw the mass.
            block_angle: rotation of the block in the goal image.

        Returns:
            uint8 ``[image_size, image_size, 3]`` image (works in any render mode).
        """
        return self._renderer.render(
            self._goal_mass_xy, self._goal, block_angle, self._goal, show_mass=show_mass
        )

    goal_image = render_goal

    def close(self) -> None:
        self._space = None
        if getattr(self, "_window", None) is not None:
            self._window.close()
            self._window = None
        super().close()
