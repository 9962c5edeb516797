"""Push-T from pixels: the imitation-learning field's pushing task, written for studio on pymunk.

A round agent (radius 15) pushes a T-shaped block (a 120x30 bar over a 90x30 stem) across a
512x512 table, walled at 5 and 506, until the block lies on a fixed target pose drawn on the table
(the T at (256, 256), turned by pi/4). The facts are the common task's (gym-pusht, Diffusion Policy,
CLIC): the sizes, the target, a kinematic agent driven by a PD controller (k_p 100, k_v 20) with
10 physics steps of 10 ms per action, no friction, a table that stops the block as soon as nothing
pushes it (pymunk's damping 0), the block's mass 1, moment 2550 and centre of gravity (0, 45) in
its own frame, the reset (agent at integers in [50, 450), block in [100, 400), angle in [-pi, pi)),
the reward (the share of the target the block covers, over 0.95, at most 1) and success at a
coverage above 0.95. The code, the picture and the oracle are studio's own.

    the agent's action (right, up) in [-1, 1]
        -> the PD controller's target: the agent's position + REACH x (right, -up) (relative)
        -> 10 pymunk steps of 10 ms (0.1 s)
    env.render(): a 512x512 picture (wrapper.last_frame, what the page shows a person)
        -> the task's frame (below) -> 64x64 gray, what the agent sees

Two changes from gym-pusht, for studio:

- **A relative target.** gym-pusht's action is the PD controller's target as an absolute position
  in [0, 512]. Here it is relative to where the agent is: REACH (30 px) times the action, kept
  inside the walls. A key then means a direction, as a person presses it ("further right"), the
  same wherever the agent is; an action of 0 (nobody pressing, a policy at its start) leaves the
  agent where it is rather than sending it to the middle of the table; and the frame shows all the
  network needs (where the agent is relative to the block), not coordinates. Held at +1, the agent
  settles at 12 px a step (122 px/s), about 35 steps across the table. It is a target position,
  not a velocity: the stock PD controller still drives the agent, with its lag. The second
  dimension is "up" on the screen (pymunk's y grows downward, as the picture's rows), so that the
  up arrow moves the agent up.
- **Episodes run to their end** (EPISODE_STEPS). gym-pusht ends an episode at the first step over
  0.95 coverage, which makes a sum of per-step rewards smaller for the faster pusher. Here the
  episode goes on (the block stays put once the agent stops pushing), so the return, the sum of the
  stock reward, grows with how soon the block is on the target and how long it stays there;
  ``info["is_success"]`` and ``info["coverage"]`` say where it stands each step.

Colours: the stock RoyalBlue agent and LightSlateGray block are the same gray (132 and 136 of 255)
once the picture is gray, so the agent is drawn navy (58) and the block slate (135) on a light
green target (185) and a white table (255).

The whole table at 64x64 is 8 px to 1: the agent is a 4 px disc and the bar 15x4 px. So the task
has two frames, and you choose one with the task's name (the frame option):

| task        | frame                                                        | agent, bar at 64x64 |
|-------------|--------------------------------------------------------------|---------------------|
| pusht       | ``table``: rows and columns 48:464, the table but its outer 48 px | 4.6 px, 18x5 px |
| pusht-full  | ``full``: the whole 512x512 picture                          | 3.8 px, 15x4 px     |

The agent starts at least 50 px in from the edge, the block's origin 100 px, and the target is in
the middle, so ``table`` loses little: the agent's centre never comes nearer the picture's edge
than 22 px (AGENT_LIMITS) and is out of sight only within 33 px of it, and the block is partly
hidden only where it lies against a wall.
"""

from __future__ import annotations

import math

import cv2
import gymnasium as gym
import numpy as np
import pymunk

EPISODE_STEPS = 300  # 30 s of the task's time (0.1 s a step), as gym-pusht's time limit
ARENA = 512  # the picture and the table, in px (the physics' units)
WALL_LOW, WALL_HIGH, WALL_RADIUS = 5.0, 506.0, 2.0
AGENT_RADIUS = 15.0
REACH = 30.0  # the PD target is the agent's position + REACH x the action, in px
AGENT_LIMITS = (WALL_LOW + WALL_RADIUS + AGENT_RADIUS, WALL_HIGH - WALL_RADIUS - AGENT_RADIUS)  # where its target may be
K_P, K_V = 100.0, 20.0  # the PD controller
SUBSTEPS, DT = 10, 0.01  # physics steps of DT seconds per action
GOAL_POSE = (256.0, 256.0, math.pi / 4)  # the target: the T's origin (x, y) and angle
SUCCESS_COVERAGE = 0.95
# the T in its own frame (y down the stem): the bar, then the stem, as (x, y) corners
BAR = np.array([(-60.0, 0.0), (60.0, 0.0), (60.0, 30.0), (-60.0, 30.0)])
STEM = np.array([(-15.0, 30.0), (15.0, 30.0), (15.0, 120.0), (-15.0, 120.0)])
T_AREA = 120.0 * 30.0 + 30.0 * 90.0
BLOCK_MASS, BLOCK_MOMENT, BLOCK_COG = 1.0, 2550.0, (0.0, 45.0)
STATE_FIELDS = ("agent_x", "agent_y", "block_x", "block_y", "block_angle")
# RGB
TABLE, WALL_COLOR, GOAL_COLOR, BLOCK_COLOR, AGENT_COLOR = (255, 255, 255), (180, 180, 180), (160, 235, 160), (120, 135, 150), (20, 35, 120)
TABLE_MARGIN = 48  # table: the frame's rows and columns MARGIN:ARENA - MARGIN
FRAMES = {"pusht": "table", "pusht-full": "full"}  # task -> frame
TASKS = tuple(FRAMES)


def rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def t_corners(pose) -> tuple[np.ndarray, np.ndarray]:
    """The world corners of the T's bar and stem at ``pose`` (x, y, angle of its origin)."""
    x, y, angle = (float(v) for v in pose)
    turn = rotation(angle)
    return BAR @ turn.T + (x, y), STEM @ turn.T + (x, y)


def _signed_area(polygon: np.ndarray) -> float:
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip(subject: list, a: np.ndarray, b: np.ndarray, sign: float) -> list:
    """The part of a polygon on the inner side of the line a -> b (Sutherland-Hodgman, one edge)."""
    edge = b - a

    def side(p):
        return sign * (edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]))

    kept = []
    for i, current in enumerate(subject):
        previous = subject[i - 1]
        s_cur, s_prev = side(current), side(previous)
        if s_cur >= 0:
            if s_prev < 0:
                kept.append(previous + (current - previous) * (s_prev / (s_prev - s_cur)))
            kept.append(current)
        elif s_prev >= 0:
            kept.append(previous + (current - previous) * (s_prev / (s_prev - s_cur)))
    return kept


def convex_overlap(first: np.ndarray, second: np.ndarray) -> float:
    """The area where two convex polygons overlap."""
    sign = 1.0 if _signed_area(second) > 0 else -1.0
    polygon = list(first)
    for i in range(len(second)):
        if not polygon:
            return 0.0
        polygon = _clip(polygon, second[i], second[(i + 1) % len(second)], sign)
    return abs(_signed_area(np.array(polygon))) if len(polygon) >= 3 else 0.0


def coverage(pose, goal=GOAL_POSE) -> float:
    """The share of the target T that the block at ``pose`` covers, exactly: the bar and the stem
    are convex and meet only along an edge, so the overlap is the sum of their four overlaps."""
    block, target = t_corners(pose), t_corners(goal)
    return sum(convex_overlap(part, goal_part) for part in block for goal_part in target) / T_AREA


class PushT(gym.Env):
    """Push-T (the module's docstring): a round agent pushes a T onto its target.

    The observation is the state, (agent x, agent y, block x, block y, block angle) in px and
    radians (the angle in [0, 2 pi)), as gym-pusht's ``obs_type="state"``; ``set_state`` writes one
    into the bodies (the agent at rest), for a remote teacher's mirror and for tests.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(low=np.zeros(5), high=np.array([ARENA, ARENA, ARENA, ARENA, 2 * math.pi]), dtype=np.float64)
        self._background = self._draw_background()
        self._build()

    def _build(self) -> None:
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.damping = 0.0  # a body's velocity is gone after each step: the block moves only while pushed
        corners = [(WALL_LOW, WALL_HIGH), (WALL_LOW, WALL_LOW), (WALL_HIGH, WALL_LOW), (WALL_HIGH, WALL_HIGH)]
        walls = [pymunk.Segment(self.space.static_body, corners[i - 1], corners[i], WALL_RADIUS) for i in range(4)]
        self.agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.agent.position = (256.0, 400.0)
        agent_shape = pymunk.Circle(self.agent, AGENT_RADIUS)
        self.block = pymunk.Body(BLOCK_MASS, BLOCK_MOMENT)
        block_shapes = [pymunk.Poly(self.block, [tuple(c) for c in part]) for part in (BAR, STEM)]
        self.block.center_of_gravity = BLOCK_COG
        self.space.add(*walls, self.agent, agent_shape, self.block, *block_shapes)
        self.coverage = coverage(self.block_pose)

    @property
    def block_pose(self) -> np.ndarray:
        x, y = self.block.position
        return np.array([x, y, self.block.angle], dtype=np.float64)

    @property
    def state(self) -> np.ndarray:
        """(agent x, agent y, block x, block y, block angle in [0, 2 pi)), what the oracle reads."""
        x, y = self.agent.position
        bx, by, angle = self.block_pose
        return np.array([x, y, bx, by, angle % (2 * math.pi)], dtype=np.float64)

    def set_state(self, vector) -> None:
        """Put the agent (at rest) and the block (at rest) where ``vector`` says."""
        values = [float(v) for v in np.asarray(vector, dtype=np.float64)[: len(STATE_FIELDS)]]
        self.agent.position = (values[0], values[1])
        self.agent.velocity = (0.0, 0.0)
        self.block.angle = values[4]  # the angle first: setting it turns the block about its centre of gravity
        self.block.position = (values[2], values[3])
        self.block.velocity, self.block.angular_velocity = (0.0, 0.0), 0.0
        self.space.reindex_shapes_for_body(self.block)
        self.coverage = coverage(self.block_pose)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._build()
        rng = self.np_random
        agent = rng.integers(50, 450, size=2)
        block = rng.integers(100, 400, size=2)
        self.set_state([agent[0], agent[1], block[0], block[1], rng.uniform(-math.pi, math.pi)])
        self.space.step(DT)  # as gym-pusht: one physics step settles a block that starts in a wall or under the agent
        self.coverage = coverage(self.block_pose)
        return self.state, self._info()

    def step(self, action):
        right, up = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        x, y = self.agent.position
        # the target stays on the table (gym-pusht's absolute targets are bounded by the picture): a
        # kinematic agent goes through walls
        target = np.clip([x + REACH * right, y - REACH * up], AGENT_LIMITS[0], AGENT_LIMITS[1])
        for _ in range(SUBSTEPS):
            velocity = np.array(self.agent.velocity)
            acceleration = K_P * (target - np.array(self.agent.position)) - K_V * velocity
            self.agent.velocity = tuple(velocity + acceleration * DT)
            self.space.step(DT)
        self.coverage = coverage(self.block_pose)
        reward = min(self.coverage / SUCCESS_COVERAGE, 1.0)
        return self.state, reward, False, False, self._info()

    def _info(self) -> dict:
        return {"coverage": self.coverage, "is_success": self.coverage > SUCCESS_COVERAGE}

    @staticmethod
    def _draw_background() -> np.ndarray:
        picture = np.full((ARENA, ARENA, 3), TABLE, dtype=np.uint8)
        low, high = round(WALL_LOW), round(WALL_HIGH)
        cv2.rectangle(picture, (low, low), (high, high), WALL_COLOR, int(2 * WALL_RADIUS))
        for part in t_corners(GOAL_POSE):
            cv2.fillPoly(picture, [np.round(part * 16).astype(np.int32)], GOAL_COLOR, cv2.LINE_AA, shift=4)
        return picture

    def render(self):
        """The table (512x512 RGB): the target, the block over it and the agent on top."""
        if self.render_mode != "rgb_array":
            return None
        picture = self._background.copy()
        for part in t_corners(self.block_pose):
            cv2.fillPoly(picture, [np.round(part * 16).astype(np.int32)], BLOCK_COLOR, cv2.LINE_AA, shift=4)
        centre = np.round(np.array(self.agent.position) * 16).astype(int)
        cv2.circle(picture, (int(centre[0]), int(centre[1])), int(AGENT_RADIUS * 16), AGENT_COLOR, -1, cv2.LINE_AA, shift=4)
        return picture


def table_window(picture: np.ndarray) -> np.ndarray:
    """``table``: rows and columns TABLE_MARGIN:ARENA - TABLE_MARGIN."""
    return picture[TABLE_MARGIN : ARENA - TABLE_MARGIN, TABLE_MARGIN : ARENA - TABLE_MARGIN]


FRAME_TRANSFORMS = {"table": table_window, "full": None}


def frame_transform(task: str):
    """The frame transform of a Push-T task name (None: the whole picture)."""
    return FRAME_TRANSFORMS[FRAMES[task]]


# ---------------------------------------------------------------------------------------------
# The scripted pusher (the oracle, studio.teachers.oracles.pusht_oracle), on the true state.


_EDGES = (  # the T's outline in its own frame: (start, end, outward normal), clockwise on the screen
    ((-60, 0), (60, 0), (0, -1)),
    ((60, 0), (60, 30), (1, 0)),
    ((60, 30), (15, 30), (0, 1)),
    ((15, 30), (15, 120), (1, 0)),
    ((15, 120), (-15, 120), (0, 1)),
    ((-15, 120), (-15, 30), (-1, 0)),
    ((-15, 30), (-60, 30), (0, 1)),
    ((-60, 30), (-60, 0), (-1, 0)),
)
_EDGE_LENGTHS = np.array([math.dist(start, end) for start, end, _ in _EDGES])
_EDGE_STARTS = np.concatenate([[0.0], np.cumsum(_EDGE_LENGTHS)[:-1]])
OUTLINE_LENGTH = float(_EDGE_LENGTHS.sum())


def _outline(spacing: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` px along the T's outline, in its own frame, with their outward normals."""
    points, normals = [], []
    for start, end, normal in _EDGES:
        start, end = np.array(start, float), np.array(end, float)
        count = max(int(np.linalg.norm(end - start) // spacing), 1)
        for f in (np.arange(count) + 0.5) / count:
            points.append(start + f * (end - start))
            normals.append(normal)
    return np.array(points), np.array(normals, float)


_BOXES = (((0.0, 15.0), (60.0, 15.0)), ((0.0, 75.0), (15.0, 45.0)))  # the bar and the stem: centre, half size


def nearest_on_t(points: np.ndarray) -> np.ndarray:
    """The nearest point of the T to each of ``points`` (..., 2), all in the T's own frame."""
    best, best_distance = None, None
    for centre, half in _BOXES:
        low, high = np.subtract(centre, half), np.add(centre, half)
        nearest = np.clip(points, low, high)
        distance = np.linalg.norm(points - nearest, axis=-1)
        if best is None:
            best, best_distance = nearest, distance
        else:
            closer = distance < best_distance
            best = np.where(closer[..., None], nearest, best)
            best_distance = np.where(closer, distance, best_distance)
    return best


def distance_to_t(points: np.ndarray) -> np.ndarray:
    """The distance from points in the T's own frame (..., 2) to the T (0 inside)."""
    return np.linalg.norm(points - nearest_on_t(points), axis=-1)


CONTACT_GAP = 2.0  # px between the agent and the block where it lines up to push
APPROACH = 30.0  # px: it comes to a contact down its normal, from this much farther out
CLEARANCE = AGENT_RADIUS + 12.0  # how far from the block the agent's centre keeps when it goes round it
_POINTS, _NORMALS = _outline()
# a contact is usable where the agent's disc fits against it, and APPROACH px out along its normal,
# without touching the rest of the T
_SLIDE = np.linspace(0.0, APPROACH, 7)
_USABLE = np.all(
    distance_to_t(_POINTS[:, None] + _NORMALS[:, None] * (AGENT_RADIUS + CONTACT_GAP + _SLIDE[None, :, None]))
    >= AGENT_RADIUS + CONTACT_GAP - 0.5,
    axis=1,
)
_POINTS, _NORMALS = _POINTS[_USABLE], _NORMALS[_USABLE]
ANGLE_SCALE = 60.0  # px of position error that weigh as much as 1 rad of angle error
TRAVEL_SCALE = 160.0  # px: a contact this far away counts half as good as one the agent is at
REACHABLE = (AGENT_LIMITS[0] + 1.0, AGENT_LIMITS[1] - 1.0)
_ARC = np.linspace(0.0, 1.0, 16)
OFF_TABLE_COST = 20.0  # the cost of a way round, in px of travel, per px that a point of it lies off the table


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _inside(points: np.ndarray) -> np.ndarray:
    return np.all((points >= REACHABLE[0]) & (points <= REACHABLE[1]), axis=-1)


def _off_table(points: np.ndarray) -> np.ndarray:
    """How far each point lies outside where the agent can go (0 inside), in px."""
    return (np.maximum(REACHABLE[0] - points, 0.0) + np.maximum(points - REACHABLE[1], 0.0)).sum(axis=-1)


def _clear(start: np.ndarray, ends: np.ndarray, pose, margin: float = 3.0) -> np.ndarray:
    """Whether the agent can move in a straight line from ``start`` to each of ``ends`` (N, 2)
    without touching the block at ``pose`` (its disc stays ``margin`` px off it)."""
    turn = rotation(float(pose[2]))
    start_local = (start - pose[:2]) @ turn
    ends_local = (np.atleast_2d(ends) - pose[:2]) @ turn
    f = np.linspace(0.0, 1.0, 24)[None, :, None]
    samples = start_local + f * (ends_local[:, None, :] - start_local)
    return distance_to_t(samples).min(axis=1) >= AGENT_RADIUS + margin


def outline_position(local: np.ndarray) -> np.ndarray:
    """How far along the T's outline (0 to OUTLINE_LENGTH, the order of ``_EDGES``) the point of
    the outline nearest to each of ``local`` (..., 2, in the T's own frame) lies."""
    best_s, best_distance = None, None
    for (start, end, _), offset in zip(_EDGES, _EDGE_STARTS):
        start, end = np.array(start, float), np.array(end, float)
        length = float(np.linalg.norm(end - start))
        t = np.clip((local - start) @ (end - start) / length, 0.0, length)
        distance = np.linalg.norm(local - (start + t[..., None] * (end - start) / length), axis=-1)
        if best_s is None:
            best_s, best_distance = offset + t, distance
        else:
            closer = distance < best_distance - 1e-9
            best_s, best_distance = np.where(closer, offset + t, best_s), np.where(closer, distance, best_distance)
    return best_s


def _ways_round(agent_local: np.ndarray, goals_local: np.ndarray, pose, turn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each goal (N, 2, the T's own frame), which way round the block's outline the agent goes to
    it (+1: the order of ``_EDGES``, -1: against it) and how far: the shorter way, unless it leaves
    the table."""
    start = float(outline_position(agent_local))
    ends = outline_position(goals_local)
    forward = (ends - start) % OUTLINE_LENGTH
    costs = []
    for sense, length in ((1.0, forward), (-1.0, OUTLINE_LENGTH - forward)):
        s = (start + sense * length[:, None] * _ARC[None, :]) % OUTLINE_LENGTH
        path = _outline_at(s, CLEARANCE) @ turn.T + pose[:2]
        costs.append(length + OFF_TABLE_COST * _off_table(path).sum(axis=1))
    backward = costs[1] < costs[0]
    return np.where(backward, -1.0, 1.0), np.where(backward, costs[1], costs[0])


def _outline_at(s: np.ndarray, clearance: float) -> np.ndarray:
    """The points ``clearance`` px out from the outline at positions ``s`` (the T's own frame)."""
    index = np.clip(np.searchsorted(_EDGE_STARTS, s, side="right") - 1, 0, len(_EDGES) - 1)
    starts = np.array([e[0] for e in _EDGES], float)[index]
    ends = np.array([e[1] for e in _EDGES], float)[index]
    normals = np.array([e[2] for e in _EDGES], float)[index]
    t = (s - _EDGE_STARTS[index])[..., None] / np.linalg.norm(ends - starts, axis=-1, keepdims=True)
    return starts + t * (ends - starts) + normals * clearance


def pusher(state) -> np.ndarray:
    """The scripted teacher's action (right, up) in [-1, 1] for ``state`` (PushT.state's five numbers).

    It pushes the block at the point of its outline, along the inward normal, where a push lowers
    the block's error fastest, error being the distance of its centre of gravity from the target's
    and ANGLE_SCALE x the angle between them: with no friction, a push at a point moves and turns
    the block by amounts that follow from the point's place relative to the centre of gravity (an
    off-centre push turns it), so each point's rate of progress is known. A point the agent must
    travel to counts less (TRAVEL_SCALE), which keeps it on the one it has. It reaches a point down
    the point's normal, going there in a straight line where that misses the block and round the
    block, along its outline, where not, and pushes more gently as the error shrinks. It stops once
    the block covers 97 % of the target. A pure function: the same state gives the same action.
    """
    return _plan(state)[0]


def _plan(state) -> tuple[np.ndarray, dict]:
    """pusher's action and why (the mode, the contact, its gain and travel), for tests and tuning."""
    state = np.asarray(state, dtype=np.float64)
    agent, pose = state[:2], state[2:5]
    if coverage(pose) > SUCCESS_COVERAGE + 0.02:
        return np.zeros(2, np.float32), {"mode": "done"}
    turn = rotation(float(pose[2]))
    cog = pose[:2] + turn @ BLOCK_COG
    position_error = np.array(GOAL_POSE[:2]) + rotation(GOAL_POSE[2]) @ BLOCK_COG - cog
    angle_error = _wrap(GOAL_POSE[2] - float(pose[2]))
    error = math.hypot(math.hypot(*position_error), ANGLE_SCALE * angle_error)

    points = _POINTS @ turn.T + pose[:2]
    normals = _NORMALS @ turn.T
    push = -normals
    pre_push = points + normals * (AGENT_RADIUS + CONTACT_GAP)
    approach = pre_push + normals * APPROACH
    arm = points - cog
    moment = arm[:, 0] * push[:, 1] - arm[:, 1] * push[:, 0]
    # a push that moves the contact point in by one px moves and turns the block by these
    compliance = 1.0 / BLOCK_MASS + moment**2 / BLOCK_MOMENT
    velocity = push / compliance[:, None]
    spin = moment / (BLOCK_MOMENT * compliance)
    gain = velocity @ position_error + ANGLE_SCALE**2 * spin * angle_error

    offset = agent - points
    along = np.einsum("ij,ij->i", offset, normals)
    across = offset[:, 0] * normals[:, 1] - offset[:, 1] * normals[:, 0]
    lined_up = (np.abs(across) < 4.0) & (along >= AGENT_RADIUS - 4.0) & (along <= AGENT_RADIUS + CONTACT_GAP + APPROACH + 2.0)
    direct = _clear(agent, approach, pose)
    agent_local = (agent - pose[:2]) @ turn
    turns, arcs = _ways_round(agent_local, _POINTS, pose, turn)
    # lined up on a contact, the agent is as good as there: it keeps to it rather than turn back
    travel = np.where(lined_up, 0.0, np.linalg.norm(approach - agent, axis=1) + APPROACH)
    travel = np.where(lined_up | direct, travel, arcs + APPROACH)
    reachable = _inside(pre_push) & _inside(approach)
    score = np.where(reachable & (gain > 0), gain / (1.0 + travel / TRAVEL_SCALE), -np.inf)
    best = int(np.argmax(score))
    if not np.isfinite(score[best]):
        return np.zeros(2, np.float32), {"mode": "stuck"}

    tangent = np.array([-normals[best, 1], normals[best, 0]])
    if lined_up[best]:  # down the normal to the contact, then push: slower as the error shrinks
        gap = max(float(along[best]) - AGENT_RADIUS, 0.0)
        reach = min(REACH, gap + min(REACH, max(error, 1.5)))
        mode = "push" if gap <= CONTACT_GAP + 1.0 else "line up"
        move = push[best] * reach - tangent * across[best]
    elif direct[best]:
        move, mode = approach[best] - agent, "go"
    else:
        move, mode = _follow_outline(agent, pose, turn, float(turns[best])), "round"
    right, down = np.clip(move / REACH, -1.0, 1.0)
    why = {"mode": mode, "contact": best, "gain": float(gain[best]), "travel": float(travel[best]), "error": error}
    return np.array([right, -down], dtype=np.float32), why


def _follow_outline(agent: np.ndarray, pose, turn: np.ndarray, sense: float) -> np.ndarray:
    """A move round the block, ``sense`` along its outline, to a point REACH px on that stays
    CLEARANCE px from the block (a chord of that contour: clear of the block)."""
    local = (agent - pose[:2]) @ turn
    out = local - nearest_on_t(local)
    distance = float(np.linalg.norm(out))
    out = out / distance if distance > 1e-6 else np.array([0.0, -1.0])
    ahead = local + sense * np.array([-out[1], out[0]]) * REACH
    ahead_out = ahead - nearest_on_t(ahead)
    ahead = nearest_on_t(ahead) + ahead_out / max(float(np.linalg.norm(ahead_out)), 1e-6) * CLEARANCE
    return turn @ ahead + pose[:2] - agent
