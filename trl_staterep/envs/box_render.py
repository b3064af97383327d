"""PyBullet TinyRenderer scene for BoxStacking: a table, a back wall and four crates.

The scene is built once per renderer (its own pybullet DIRECT client); each image only moves
the boxes, recolours the wall and table and draws a new light, so rendering costs little more
than TinyRenderer's rasterisation. Nothing is simulated: boxes are placed on their grid cell
with planar position noise (write-up 002: about 17 % of a cell) and stacked by level.

Nuisance drawn per image (all from the ``rng`` passed in):

- box planar offsets, uniform in ``+-position_noise * CELL`` on x and y, independently per box;
- wall colour and table colour, uniform RGB;
- light direction (any azimuth, elevation 20-80 degrees), light colour (a random tint),
  ambient / diffuse / specular coefficients.

The boxes all share one colour (they are interchangeable) and carry a texture with a dark
border, so the boxes of a stack stay distinguishable from each other.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Distance between column centres, and the depth of a grid cell (world units).
CELL = 1.0
#: Side of a box; adjacent boxes never intersect: 2 * 0.17 * CELL + BOX_SIZE < CELL.
BOX_SIZE = 0.6
#: Column x positions, left to right as seen from the front camera.
COLUMN_X = (-CELL, 0.0, CELL)
WALL_Y = 2.0

MIN_IMAGE_SIZE = 8
MAX_IMAGE_SIZE = 1024

VIEWS: tuple[str, ...] = ("front", "left", "right")

# Side views turn by 32 degrees and look down more steeply, so that the columns, which recede
# in depth there, separate vertically on screen; past ~35 degrees the nearest column starts to
# hide the others (checked by eye in docs/box_stacking_montage.png). Targets and distances
# frame a 3-box stack in every column with margin to spare for the position noise.
_CAMERAS = {
    "front": {"yaw": 0.0, "pitch": -28.0, "target": (0.0, 0.0, 0.85), "distance": 4.7},
    "left": {"yaw": -32.0, "pitch": -44.0, "target": (0.0, 0.0, 0.55), "distance": 4.7},
    "right": {"yaw": 32.0, "pitch": -44.0, "target": (0.0, 0.0, 0.55), "distance": 4.7},
}
_FOV = 42.0
_NEAR, _FAR = 1.0, 25.0

BOX_RGBA = (0.86, 0.47, 0.16, 1.0)


def validate_image_size(image_size: Any) -> int:
    """Return ``image_size`` as an int, or raise ``ValueError`` naming the expected range."""
    if (
        isinstance(image_size, bool)
        or not isinstance(image_size, (int, np.integer))
        or not MIN_IMAGE_SIZE <= int(image_size) <= MAX_IMAGE_SIZE
    ):
        raise ValueError(
            f"image_size must be an int in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}] (the side of "
            f"the square image; 64 by default, 128 and 256 as in the write-up), got "
            f"{image_size!r}"
        )
    return int(image_size)


def view_index(view: str | int) -> int:
    """Integer id of a view: ``front`` 0, ``left`` 1, ``right`` 2 (ints pass through).

    Example:
        >>> view_index("left"), view_index(2)
        (1, 2)
    """
    if isinstance(view, (int, np.integer)) and not isinstance(view, bool):
        if 0 <= int(view) < len(VIEWS):
            return int(view)
    elif isinstance(view, str) and view in VIEWS:
        return VIEWS.index(view)
    raise ValueError(f"view must be one of {VIEWS} or its index 0..2, got {view!r}")


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {rng!r}")


@dataclass
class Nuisance:
    """Everything about one image that is not the state or the view."""

    offsets: np.ndarray  # [4, 2] planar box offsets (world units), in box order
    wall_rgb: np.ndarray  # [3] in [0, 1]
    table_rgb: np.ndarray  # [3]
    light_direction: np.ndarray  # [3], unit vector pointing towards the light
    light_rgb: np.ndarray  # [3]
    ambient: float
    diffuse: float
    specular: float


def _cube_mesh(half: float) -> tuple[list, list, list, list]:
    """A cube as 6 separately UV-mapped quads (GEOM_BOX's own UVs do not map a texture per
    face, so the crate border would not show)."""
    vertices, normals, uvs, indices = [], [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = (axis + 1) % 3, (axis + 2) % 3
            if sign < 0:
                a, b = b, a  # keep the winding counter-clockwise seen from outside
            e1, e2 = np.zeros(3), np.zeros(3)
            e1[a], e2[b] = 1.0, 1.0
            base = len(vertices)
            for u, v in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = half * (n + (2 * u - 1) * e1 + (2 * v - 1) * e2)
                vertices.append(p.tolist())
                normals.append(n.tolist())
                uvs.append([float(u), float(v)])
            indices += [base, base + 1, base + 2, base, base + 2, base + 3]
    return vertices, normals, uvs, indices


def _crate_texture(size: int = 64, border: int = 6) -> np.ndarray:
    tex = np.full((size, size, 3), 235, np.uint8)
    tex[:border] = tex[-border:] = 55
    tex[:, :border] = tex[:, -border:] = 55
    return tex


class BoxStackingRenderer:
    """Renders BoxStacking states with PyBullet's TinyRenderer, one DIRECT client each.

    Args:
        image_size: side of the square image in pixels (64 default; 128, 256 as options).
        position_noise: half-width of the uniform planar box offset, as a fraction of a cell.
        shadows: draw TinyRenderer shadows (about 3x slower; its shadow map shows triangular
            artefacts on the large wall and table, so off by default).

    Example:
        >>> r = BoxStackingRenderer(image_size=32)
        >>> img = r.render((3, 1, 0), "left", np.random.default_rng(0))
        >>> img.shape, img.dtype
        ((32, 32, 3), dtype('uint8'))
        >>> r.render_batch([(3, 1, 0), (0, 1, 3)], ["front", "right"], rng=0).shape
        (2, 32, 32, 3)
        >>> r.close()
    """

    def __init__(
        self, image_size: int = 64, *, position_noise: float = 0.17, shadows: bool = False
    ) -> None:
        import pybullet as p

        # Imported here: box_stacking imports this module at its top.
        from trl_staterep.envs.box_stacking import validate_state

        self._validate_state = validate_state
        self.image_size = validate_image_size(image_size)
        if not (isinstance(position_noise, (int, float)) and 0.0 <= position_noise <= 0.17):
            # Above 0.17 adjacent columns can intersect (2 * noise + BOX_SIZE must stay < 1).
            raise ValueError(
                f"position_noise must be a float in [0, 0.17] (fraction of a cell), got "
                f"{position_noise!r}"
            )
        self.position_noise = float(position_noise)
        self.shadows = bool(shadows)
        self._p = p
        self._client = p.connect(p.DIRECT)
        cid = self._client

        # Large, thin slabs so that every view sees only wall and table, never the void.
        table_half = (9.0, 4.0, 0.05)
        self._table = self._body(
            p.createVisualShape(p.GEOM_BOX, halfExtents=table_half, physicsClientId=cid),
            (0.0, WALL_Y - table_half[1], -table_half[2]),
        )
        wall_half = (12.0, 0.05, 6.0)
        self._wall = self._body(
            p.createVisualShape(p.GEOM_BOX, halfExtents=wall_half, physicsClientId=cid),
            (0.0, WALL_Y + wall_half[1], wall_half[2] - 0.5),
        )
        texture = self._load_texture(_crate_texture())
        verts, normals, uvs, indices = _cube_mesh(BOX_SIZE / 2)
        box_shape = p.createVisualShape(
            p.GEOM_MESH,
            vertices=verts,
            normals=normals,
            uvs=uvs,
            indices=indices,
            rgbaColor=BOX_RGBA,
            physicsClientId=cid,
        )
        self._boxes = []
        for _ in range(4):
            body = self._body(box_shape, (0.0, 0.0, -5.0))
            p.changeVisualShape(
                body, -1, textureUniqueId=texture, rgbaColor=BOX_RGBA, physicsClientId=cid
            )
            self._boxes.append(body)

        self._view_matrices = {
            name: p.computeViewMatrixFromYawPitchRoll(
                cam["target"],
                cam["distance"],
                cam["yaw"],
                cam["pitch"],
                0.0,
                2,
                physicsClientId=cid,
            )
            for name, cam in _CAMERAS.items()
        }
        self._projection = p.computeProjectionMatrixFOV(_FOV, 1.0, _NEAR, _FAR, physicsClientId=cid)

    def _body(self, visual: int, position: Sequence[float]) -> int:
        return self._p.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=visual,
            basePosition=position,
            physicsClientId=self._client,
        )

    def _load_texture(self, texture: np.ndarray) -> int:
        from PIL import Image

        # pybullet loads textures from files only; the file is gone once loaded.
        fd, path = tempfile.mkstemp(suffix=".png")
        os.close(fd)
        try:
            Image.fromarray(texture).save(path)
            return self._p.loadTexture(path, physicsClientId=self._client)
        finally:
            os.remove(path)

    # ------------------------------------------------------------------ nuisance
    def sample_nuisance(self, rng: np.random.Generator | int | None = None) -> Nuisance:
        """Draw the per-image nuisance (see the module docstring for the distributions)."""
        rng = _as_rng(rng)
        noise = self.position_noise * CELL
        offsets = rng.uniform(-noise, noise, size=(4, 2))
        wall = rng.uniform(0.1, 0.95, size=3)
        table = rng.uniform(0.1, 0.95, size=3)
        # Lights behind the wall would leave every box face in ambient light only.
        azimuth = rng.uniform(-0.6 * np.pi, 0.6 * np.pi)
        elevation = np.deg2rad(rng.uniform(20.0, 80.0))
        direction = np.array(
            [
                np.cos(elevation) * np.sin(azimuth),
                -np.cos(elevation) * np.cos(azimuth),
                np.sin(elevation),
            ]
        )
        light = rng.uniform(0.65, 1.0, size=3)
        ambient = float(rng.uniform(0.35, 0.7))
        diffuse = float(rng.uniform(0.3, 0.7))
        specular = float(rng.uniform(0.0, 0.4))
        return Nuisance(offsets, wall, table, direction, light, ambient, diffuse, specular)

    # ------------------------------------------------------------------ rendering
    def _place(self, state: Sequence[int], offsets: np.ndarray) -> None:
        p, cid = self._p, self._client
        k = 0
        for col, height in enumerate(state):
            for level in range(height):
                dx, dy = offsets[k]
                pos = (COLUMN_X[col] + dx, dy, (level + 0.5) * BOX_SIZE)
                p.resetBasePositionAndOrientation(
                    self._boxes[k], pos, (0, 0, 0, 1), physicsClientId=cid
                )
                k += 1
        if k != len(self._boxes):
            raise ValueError(f"state must hold exactly 4 boxes, got heights {tuple(state)}")

    def render(
        self,
        state: Sequence[int],
        view: str | int = "front",
        rng: np.random.Generator | int | None = None,
        *,
        nuisance: Nuisance | None = None,
    ) -> np.ndarray:
        """Render one image.

        Args:
            state: column heights ``(h1, h2, h3)``, one of the 12 states.
            view: ``"front"``, ``"left"``, ``"right"`` or 0, 1, 2.
            rng: source of the nuisance (a Generator, a seed, or None for fresh entropy).
            nuisance: use this nuisance instead of drawing one (``rng`` is then unused).

        Returns:
            uint8 array ``[image_size, image_size, 3]``.
        """
        state = self._validate_state(state)
        name = VIEWS[view_index(view)]
        nz = self.sample_nuisance(rng) if nuisance is None else nuisance
        p, cid = self._p, self._client
        self._place(state, nz.offsets)
        p.changeVisualShape(
            self._wall, -1, rgbaColor=(*nz.wall_rgb.tolist(), 1.0), physicsClientId=cid
        )
        p.changeVisualShape(
            self._table, -1, rgbaColor=(*nz.table_rgb.tolist(), 1.0), physicsClientId=cid
        )
        size = self.image_size
        _, _, rgba, _, _ = p.getCameraImage(
            size,
            size,
            viewMatrix=self._view_matrices[name],
            projectionMatrix=self._projection,
            lightDirection=nz.light_direction.tolist(),
            lightColor=nz.light_rgb.tolist(),
            lightDistance=8.0,
            shadow=int(self.shadows),
            lightAmbientCoeff=nz.ambient,
            lightDiffuseCoeff=nz.diffuse,
            lightSpecularCoeff=nz.specular,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=cid,
        )
        return np.ascontiguousarray(
            np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3]
        )

    def render_batch(
        self,
        states: Sequence[Sequence[int]] | np.ndarray,
        views: str | int | Sequence[str | int] | np.ndarray = "front",
        rng: np.random.Generator | int | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Render several images, each with its own nuisance drawn in order from ``rng``.

        Args:
            states: ``N`` states (a sequence or an int array ``[N, 3]``).
            views: one view for all, or ``N`` views (names or ids).
            rng: source of the nuisance.
            out: optional preallocated uint8 array ``[N, H, W, 3]`` (e.g. a memmap slice).

        Returns:
            uint8 array ``[N, image_size, image_size, 3]`` (``out`` if given).
        """
        rng = _as_rng(rng)
        states = [tuple(int(h) for h in s) for s in np.asarray(states).reshape(-1, 3)]
        n = len(states)
        if isinstance(views, (str, int, np.integer)):
            views = [views] * n
        views = list(views)
        if len(views) != n:
            raise ValueError(
                f"views must be one view or {n} views (one per state), got {len(views)}"
            )
        size = self.image_size
        if out is None:
            out = np.empty((n, size, size, 3), np.uint8)
        elif out.shape != (n, size, size, 3) or out.dtype != np.uint8:
            raise ValueError(
                f"out must be a uint8 array of shape {(n, size, size, 3)}, got "
                f"{out.dtype} {out.shape}"
            )
        for i, (s, v) in enumerate(zip(states, views, strict=True)):
            out[i] = self.render(s, v, rng)
        return out

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if getattr(self, "_client", None) is not None:
            try:
                self._p.disconnect(physicsClientId=self._client)
            except Exception:  # already gone (e.g. at interpreter exit)
                pass
            self._client = None

    def __del__(self) -> None:
        self.close()
