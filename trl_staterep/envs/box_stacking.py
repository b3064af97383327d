"""BoxStacking-v0: four interchangeable boxes on a vertical 3x3 grid (write-up 002).

The grid has 3 ground positions (columns) and 3 levels. A state is the tuple of column
heights ``(h1, h2, h3)``, each in ``0..3``, summing to 4. Only the top box of a column may
move; it goes onto the ground of an empty column or on top of another column's top box, and a
column holds at most 3 boxes. This gives exactly 12 states and 24 undirected transitions
(48 directed moves), which :func:`enumerate_states` and :func:`enumerate_transitions` compute
by enumeration rather than by listing them.

The environment executes moves, so a plan found in a latent roadmap can be run and checked:
the action is an index into :data:`ACTIONS` (``(from_column, to_column)``), an illegal move
leaves the state unchanged and sets ``info["legal"] = False``, and reaching the goal state
gives reward 1 and ends the episode. Images come from :class:`BoxStackingRenderer`
(PyBullet TinyRenderer) with fresh nuisance (lighting, wall and table colours, box position
noise) on every ``render()``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from trl_staterep.envs._display import HumanWindow, render_modes
from trl_staterep.envs.box_render import VIEWS, validate_image_size, view_index
from trl_staterep.validation import check_bool, check_choice, check_int

State = tuple[int, int, int]

NUM_COLUMNS = 3
NUM_LEVELS = 3
NUM_BOXES = 4

#: The 6 actions: ``ACTIONS[a] = (from_column, to_column)`` with ``from_column != to_column``.
ACTIONS: list[tuple[int, int]] = [
    (i, j) for i in range(NUM_COLUMNS) for j in range(NUM_COLUMNS) if i != j
]

OBS_MODES = ("state", "pixels")
RENDER_MODES = (None, "rgb_array", "human")


def enumerate_states() -> list[State]:
    """All box configurations reachable under the stacking rules, sorted.

    Returns:
        The 12 tuples of column heights ``(h1, h2, h3)`` with ``0 <= h <= 3`` and sum 4.

    Example:
        >>> states = enumerate_states()
        >>> len(states), states[0], states[-1]
        (12, (0, 1, 3), (3, 1, 0))
    """
    heights = range(NUM_LEVELS + 1)
    return sorted(s for s in itertools.product(heights, repeat=NUM_COLUMNS) if sum(s) == NUM_BOXES)


#: The 12 states, sorted; a state's index here is its class label (see :func:`state_index`).
STATES: tuple[State, ...] = tuple(enumerate_states())
_STATE_INDEX = {s: i for i, s in enumerate(STATES)}


def validate_state(state: Any, name: str = "state") -> State:
    """Return ``state`` as a tuple of 3 Python ints, or raise if it is not one of the 12 states.

    Args:
        state: a sequence / array of 3 column heights.
        name: the argument name used in the error message.

    Raises:
        ValueError: if ``state`` is not 3 integer heights in ``0..3`` summing to 4.

    Example:
        >>> validate_state(np.array([2, 2, 0]))
        (2, 2, 0)
    """
    try:
        arr = np.asarray(state)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise ValueError(f"{name} must be 3 column heights, got {state!r}") from exc
    if arr.shape != (NUM_COLUMNS,) or not (
        np.issubdtype(arr.dtype, np.integer)
        or (
            np.issubdtype(arr.dtype, np.floating)
            and np.all(np.isfinite(arr))
            and np.all(arr == np.round(arr))
        )
    ):
        raise ValueError(f"{name} must be 3 integer column heights (h1, h2, h3), got {state!r}")
    tup = tuple(int(h) for h in arr)
    if tup not in _STATE_INDEX:
        raise ValueError(
            f"{name} must be column heights in 0..{NUM_LEVELS} summing to {NUM_BOXES} "
            f"(one of {len(STATES)} states), got {tup}"
        )
    return tup  # type: ignore[return-value]


def state_index(state: Sequence[int]) -> int:
    """Index of ``state`` in :data:`STATES` (a class label in ``0..11``).

    Example:
        >>> state_index((0, 1, 3)), STATES[state_index((2, 1, 1))]
        (0, (2, 1, 1))
    """
    return _STATE_INDEX[validate_state(state)]


def is_legal_move(state: Sequence[int], from_col: int, to_col: int) -> bool:
    """Whether the top box of ``from_col`` may move onto ``to_col`` in ``state``.

    A move is legal when the columns differ, ``from_col`` has a box and ``to_col`` has fewer
    than 3.

    Example:
        >>> is_legal_move((3, 1, 0), 1, 0), is_legal_move((3, 1, 0), 2, 0)
        (False, False)
    """
    s = validate_state(state)
    for name, col in (("from_col", from_col), ("to_col", to_col)):
        if isinstance(col, bool) or not isinstance(col, (int, np.integer)):
            raise ValueError(f"{name} must be an int column index in 0..2, got {col!r}")
        if not 0 <= col < NUM_COLUMNS:
            raise ValueError(f"{name} must be a column index in 0..2, got {col!r}")
    return from_col != to_col and s[from_col] > 0 and s[to_col] < NUM_LEVELS


def legal_moves(state: Sequence[int]) -> list[tuple[int, int]]:
    """The legal ``(from_col, to_col)`` moves in ``state``, in :data:`ACTIONS` order.

    Example:
        >>> legal_moves((3, 1, 0))
        [(0, 1), (0, 2), (1, 2)]
    """
    return [(i, j) for i, j in ACTIONS if is_legal_move(state, i, j)]


def apply_move(state: Sequence[int], from_col: int, to_col: int) -> State:
    """The state after moving the top box of ``from_col`` onto ``to_col``.

    Raises:
        ValueError: if the move is illegal in ``state``.

    Example:
        >>> apply_move((3, 1, 0), 0, 2)
        (2, 1, 1)
    """
    if not is_legal_move(state, from_col, to_col):
        raise ValueError(
            f"apply_move: moving the top box of column {from_col} onto column {to_col} is "
            f"illegal in state {tuple(int(h) for h in state)} (legal moves: {legal_moves(state)})"
        )
    s = list(validate_state(state))
    s[from_col] -= 1
    s[to_col] += 1
    return tuple(s)  # type: ignore[return-value]


def enumerate_directed_transitions() -> list[tuple[State, tuple[int, int], State]]:
    """Every legal move as ``(state, (from_col, to_col), next_state)``: 48 of them.

    Example:
        >>> len(enumerate_directed_transitions())
        48
    """
    return [(s, m, apply_move(s, *m)) for s in STATES for m in legal_moves(s)]


def enumerate_transitions() -> list[tuple[State, State]]:
    """The undirected edges of the state graph as sorted ``(state_a, state_b)`` pairs.

    Every move can be undone by the opposite move, so the 48 directed moves form 24 edges.

    Example:
        >>> edges = enumerate_transitions()
        >>> len(edges), edges[0]
        (24, ((0, 1, 3), (0, 2, 2)))
    """
    edges = {tuple(sorted((s, t))) for s, _, t in enumerate_directed_transitions()}
    return sorted(edges)  # type: ignore[arg-type]


def move_between(state1: Sequence[int], state2: Sequence[int]) -> tuple[int, int] | None:
    """The single legal move turning ``state1`` into ``state2``, or ``None`` if there is none.

    Example:
        >>> move_between((3, 1, 0), (2, 1, 1)), move_between((3, 1, 0), (1, 1, 2))
        ((0, 2), None)
    """
    s1, s2 = validate_state(state1, "state1"), validate_state(state2, "state2")
    for m in legal_moves(s1):
        if apply_move(s1, *m) == s2:
            return m
    return None


def is_one_move_apart(state1: Sequence[int], state2: Sequence[int]) -> bool:
    """Whether one legal move connects the two states (the roadmap's edge-correctness test).

    Example:
        >>> is_one_move_apart((3, 1, 0), (2, 1, 1)), is_one_move_apart((3, 1, 0), (3, 1, 0))
        (True, False)
    """
    return move_between(state1, state2) is not None


def state_graph():
    """The state graph as a ``networkx.Graph``: 12 nodes (height tuples), 24 edges.

    Each edge carries, under ``move``, the ``(from_col, to_col)`` move that turns the smaller
    endpoint (in sort order) into the larger one.

    Example:
        >>> g = state_graph()
        >>> g.number_of_nodes(), g.number_of_edges()
        (12, 24)
    """
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(STATES)
    for a, b in enumerate_transitions():
        g.add_edge(a, b, move=move_between(a, b))
    return g


def _validate_view(view: Any) -> str:
    return VIEWS[view_index(view)]


def _validate_action(action: Any) -> int:
    arr = np.asarray(action)
    if arr.size != 1 or not (np.issubdtype(arr.dtype, np.integer)) or arr.dtype == np.bool_:
        raise ValueError(
            f"action must be an int in [0, {len(ACTIONS)}) (an index into ACTIONS), got {action!r}"
        )
    a = int(arr.reshape(()))
    if not 0 <= a < len(ACTIONS):
        raise ValueError(
            f"action must be an int in [0, {len(ACTIONS)}) (an index into ACTIONS), got {a}"
        )
    return a


# The second word of the nuisance generator's seed, (seed, this): apart from the task stream.
_NUISANCE_STREAM = 0x6E75697361


class BoxStackingEnv(gym.Env):
    """Box stacking on a vertical 3x3 grid, with PyBullet-rendered images.

    Observation (a ``Dict``):
        ``state``: int64 ``[3]`` column heights (``Box(0, 3, (3,), int64)``);
        ``goal_state``: the goal's column heights, same space;
        ``pixels`` (only with ``obs_mode="pixels"``): what :meth:`render` returns.
    TorchRL's ``GymEnv(..., from_pixels=True)`` adds ``pixels`` itself, so keep the default
    ``obs_mode="state"`` there (it also renames ``state`` to ``observation``).

    Action: ``Discrete(6)``, an index into :data:`ACTIONS` = ``(from_column, to_column)``.
    An illegal move leaves the state unchanged (``info["legal"] = False``).

    Reward: 1 and ``terminated`` when the state after the step equals the goal, else 0.
    ``info`` holds ``state``, ``goal_state`` (tuples), ``legal`` and ``move``.

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (a pygame window drawn at every
            reset and step; needs a display, else
            :class:`~trl_staterep.envs._display.NoDisplayError`, and pygame).
        image_size: side of the square image in pixels (default 64; 128 and 256 are the
            write-up-sized options).
        view: camera view, ``"front"``, ``"left"`` or ``"right"`` (or 0, 1, 2).
        goal_state: fixed goal for every episode; ``None`` samples one (different from the
            start) at each reset. Overridden by ``reset(options={"goal_state": ...})``.
        start_state: fixed start state; ``None`` samples one uniformly at each reset.
            Overridden by ``reset(options={"state": ...})``.
        max_steps: truncate after this many steps (an int >= 1; default 50, the episode
            length of every earlier release); ``None``: never. The id registers no
            ``TimeLimit`` (it used to register one of 50 steps, which silently cut any
            ``max_steps`` above 50); ``gym.make(..., max_episode_steps=n)`` adds one that can
            only shorten the episode.
        obs_mode: ``"state"`` or ``"pixels"`` (adds the image to the observation).
        shadows: render TinyRenderer shadows (a ``bool``; slower, and the shadow map shows
            artefacts on the large wall and table).

    Example:
        >>> env = BoxStackingEnv(render_mode="rgb_array", image_size=32)
        >>> obs, info = env.reset(seed=0, options={"state": (3, 1, 0), "goal_state": (2, 1, 1)})
        >>> obs, reward, terminated, truncated, info = env.step(ACTIONS.index((0, 2)))
        >>> info["state"], reward, terminated
        ((2, 1, 1), 1.0, True)
        >>> env.render().shape
        (32, 32, 3)
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        image_size: int = 64,
        view: str | int = "front",
        goal_state: Sequence[int] | None = None,
        start_state: Sequence[int] | None = None,
        max_steps: int | None = 50,
        obs_mode: str = "state",
        shadows: bool = False,
    ) -> None:
        owner = "BoxStackingEnv"
        render_mode = check_choice("render_mode", render_mode, RENDER_MODES, owner=owner)
        obs_mode = check_choice("obs_mode", obs_mode, OBS_MODES, owner=owner)
        max_steps = check_int("max_steps", max_steps, 1, owner=owner, allow_none=True)
        shadows = check_bool("shadows", shadows, owner=owner)
        self.image_size = validate_image_size(image_size)
        self.render_mode = render_mode
        self.view = _validate_view(view)
        self.goal_state_default = (
            None if goal_state is None else validate_state(goal_state, "goal_state")
        )
        self.start_state_default = (
            None if start_state is None else validate_state(start_state, "start_state")
        )
        self.max_steps = max_steps
        self._nuisance_rng: np.random.Generator | None = None
        self.obs_mode = obs_mode
        self.shadows = shadows
        # "human" is listed only where a window can open (gymnasium's check_env makes the
        # env once per listed mode); the class keeps it so gym.make passes it through.
        self.metadata = {**self.metadata, "render_modes": render_modes(["rgb_array", "human"])}
        self._window = None
        if render_mode == "human":
            self._window = HumanWindow(owner, self.metadata["render_fps"])

        self.action_space = spaces.Discrete(len(ACTIONS))
        # An int Box, not MultiDiscrete: TorchRL would turn MultiDiscrete into one-hot [3, 4].
        heights = spaces.Box(0, NUM_LEVELS, (NUM_COLUMNS,), dtype=np.int64)
        obs_spaces: dict[str, spaces.Space] = {"state": heights, "goal_state": heights}
        if obs_mode == "pixels":
            obs_spaces["pixels"] = spaces.Box(
                0, 255, (self.image_size, self.image_size, 3), dtype=np.uint8
            )
        self.observation_space = spaces.Dict(obs_spaces)

        self._renderer = None
        self._state: State = STATES[0]
        self._goal: State = STATES[-1]
        self._steps = 0

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> State:
        """Current column heights."""
        return self._state

    @property
    def goal_state(self) -> State:
        """Goal column heights of the current episode."""
        return self._goal

    @property
    def renderer(self):
        """The scene renderer, built on first use (a state-only env never loads pybullet)."""
        if self._renderer is None:
            from trl_staterep.envs.box_render import BoxStackingRenderer

            self._renderer = BoxStackingRenderer(self.image_size, shadows=self.shadows)
        return self._renderer

    # ------------------------------------------------------------------ gym API
    def _obs(self) -> dict[str, np.ndarray]:
        obs = {
            "state": np.asarray(self._state, dtype=np.int64),
            "goal_state": np.asarray(self._goal, dtype=np.int64),
        }
        if self.obs_mode == "pixels":
            obs["pixels"] = self.render_state(self._state)
        return obs

    def _info(self, legal: bool, move: tuple[int, int] | None) -> dict[str, Any]:
        return {"state": self._state, "goal_state": self._goal, "legal": legal, "move": move}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            # Its own stream, from the seed alone: no draw from np_random, so the tasks of
            # a seed are those of an env that never renders.
            self._nuisance_rng = np.random.default_rng([int(seed), _NUISANCE_STREAM])
        options = dict(options or {})
        unknown = set(options) - {"state", "goal_state"}
        if unknown:
            raise ValueError(
                f"reset: unknown options {sorted(unknown)}; expected 'state' and/or 'goal_state'"
            )
        if options.get("state") is not None:
            start = validate_state(options["state"], "options['state']")
        elif self.start_state_default is not None:
            start = self.start_state_default
        else:
            start = STATES[int(self.np_random.integers(len(STATES)))]
        if options.get("goal_state") is not None:
            goal = validate_state(options["goal_state"], "options['goal_state']")
        elif self.goal_state_default is not None:
            goal = self.goal_state_default
        else:
            others = [s for s in STATES if s != start]
            goal = others[int(self.np_random.integers(len(others)))]
        self._state, self._goal, self._steps = start, goal, 0
        obs = self._obs()
        self._show()
        return obs, self._info(True, None)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        a = _validate_action(action)
        move = ACTIONS[a]
        legal = is_legal_move(self._state, *move)
        if legal:
            self._state = apply_move(self._state, *move)
        self._steps += 1
        terminated = self._state == self._goal
        reward = 1.0 if terminated else 0.0
        truncated = not terminated and self.max_steps is not None and self._steps >= self.max_steps
        obs = self._obs()
        self._show()
        return obs, reward, terminated, truncated, self._info(legal, move)

    def _show(self) -> None:
        if self._window is not None:
            self._window.show(self.render_state(self._state))

    def render(self) -> np.ndarray | None:
        """The current state from the env's view with fresh nuisance (uint8 ``[H, W, 3]``).

        ``None`` with ``render_mode="human"`` (the window is drawn at every reset and step).
        """
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self.render_mode == "human":
            return None
        return self.render_state(self._state)

    def render_state(self, state: Sequence[int], view: str | int | None = None) -> np.ndarray:
        """Render any state (e.g. a goal image) with fresh nuisance.

        The nuisance (light, wall and table colours, box jitter) comes from a generator of its
        own, seeded by ``reset(seed=...)`` apart from the task's: rendering, or not, leaves
        the start and goal states of every later episode as they are (TorchRL's
        ``from_pixels`` renders at every step; a state-only run of the same seed gets the
        same tasks).

        Args:
            state: column heights to draw.
            view: camera view; ``None`` uses the env's view.
        """
        v = self.view if view is None else _validate_view(view)
        if self._nuisance_rng is None:  # never reset with a seed: entropy, as np_random
            self._nuisance_rng = np.random.default_rng()
        return self.renderer.render(validate_state(state), v, self._nuisance_rng)

    def render_goal(self, view: str | int | None = None) -> np.ndarray:
        """An image of the current episode's goal state (fresh nuisance)."""
        return self.render_state(self._goal, view)

    def close(self) -> None:
        if getattr(self, "_window", None) is not None:
            self._window.close()
            self._window = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


def plan_to_actions(states: Iterable[Sequence[int]]) -> list[int]:
    """Turn a path of states (e.g. a roadmap plan) into env action indices.

    Raises:
        ValueError: if two consecutive states are not one legal move apart.

    Example:
        >>> plan_to_actions([(3, 1, 0), (2, 1, 1), (2, 0, 2)])
        [1, 3]
    """
    path = [validate_state(s, "states[i]") for s in states]
    actions = []
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        m = move_between(a, b)
        if m is None:
            raise ValueError(
                f"plan_to_actions: states[{k}]={a} and states[{k + 1}]={b} are not one legal "
                "move apart"
            )
        actions.append(ACTIONS.index(m))
    return actions
