"""``render_mode="human"`` support shared by the envs: a display check and a pygame window.

A GUI needs a display. Without one, pybullet's GUI client prints "cannot connect to X
server" and then waits forever, and pygame fails with a message about video drivers, so the
envs check first and raise :class:`NoDisplayError` naming the missing display. They also
list ``"human"`` in an instance's ``metadata["render_modes"]`` only where it can work, so
``gymnasium.utils.env_checker.check_env`` (which makes the env once per listed mode) passes
on a headless machine; the class's ``metadata`` keeps ``"human"`` so that ``gym.make(...,
render_mode="human")`` reaches the env (and its clear error) instead of gymnasium's
``HumanRendering`` wrapper.

Example:
    >>> problem = display_problem()
    >>> problem is None or "display" in problem
    True
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from typing import Any

import numpy as np

__all__ = ["NoDisplayError", "display_problem", "require_display", "render_modes", "HumanWindow"]


class NoDisplayError(RuntimeError):
    """``render_mode="human"`` was asked for on a machine without a usable display."""


def _x11_opens(name: str) -> bool | None:
    """Whether Xlib can open display ``name`` (``None``: libX11 not found, cannot tell)."""
    lib = ctypes.util.find_library("X11")
    if lib is None:
        return None
    try:
        x11 = ctypes.CDLL(lib)
    except OSError:
        return None
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(name.encode())
    if not handle:
        return False
    x11.XCloseDisplay(handle)
    return True


def display_problem(x11: bool = False) -> str | None:
    """Why a window cannot open here, or ``None`` if it can (as far as can be told).

    Args:
        x11: the window needs an X server (pybullet's GUI); otherwise a Wayland display
            also counts (pygame).

    Only Linux is checked: macOS and Windows always have their native window systems.
    """
    if not sys.platform.startswith("linux"):
        return None
    display = os.environ.get("DISPLAY", "")
    if display:
        if _x11_opens(display) is False:
            return f"cannot open the X display DISPLAY={display!r} (no X server there?)"
        return None
    if not x11 and os.environ.get("WAYLAND_DISPLAY"):
        return None
    needs = "DISPLAY (an X server)" if x11 else "DISPLAY or WAYLAND_DISPLAY"
    return f"no display: {needs} is not set (a headless machine?)"


def require_display(owner: str, x11: bool = False) -> None:
    """Raise :class:`NoDisplayError` for ``owner`` if :func:`display_problem` finds one."""
    problem = display_problem(x11=x11)
    if problem is not None:
        raise NoDisplayError(
            f"{owner}: render_mode='human' opens a window, but {problem}. Use "
            f"render_mode='rgb_array' (frames from render()) or None on this machine, or run "
            f"under a display (e.g. xvfb-run)."
        )


def render_modes(modes: list[str], x11: bool = False) -> list[str]:
    """``modes`` without ``"human"`` when no window can open here (an instance's metadata)."""
    if "human" in modes and display_problem(x11=x11) is not None:
        return [m for m in modes if m != "human"]
    return list(modes)


class HumanWindow:
    """A pygame window showing uint8 ``[H, W, 3]`` frames at ``fps`` (``render_mode="human"``).

    Args:
        owner: the env's name, for error messages.
        fps: frames per second the window is paced to.
    """

    def __init__(self, owner: str, fps: float) -> None:
        require_display(owner)
        try:
            import pygame
        except ImportError as err:
            raise ImportError(
                f"{owner}: render_mode='human' draws its window with pygame, which is not "
                f"installed (pip install pygame)"
            ) from err
        self._pygame = pygame
        self.fps = fps
        self._window: Any = None
        self._clock: Any = None

    def show(self, frame: np.ndarray) -> None:
        """Draw one frame (opening the window, sized to the frame, on first use)."""
        pg = self._pygame
        if self._window is None:
            pg.init()
            pg.display.init()
            self._window = pg.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pg.time.Clock()
        surface = pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pg.event.pump()
        self._clock.tick(self.fps)
        pg.display.flip()

    def close(self) -> None:
        """Close the window (if it was opened)."""
        if self._window is not None:
            self._pygame.display.quit()
            self._pygame.quit()
            self._window = None
