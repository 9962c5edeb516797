"""The orange selector (paper, Fig. 6, supplement section 2) simulated: a belt carries oranges and
pears past a camera; an arm downstream, out of the camera's sight, must touch every orange with
its end effector and lift it over every pear.

The whole belt, top view, belt running down the picture (``render()``, 240 x 420, 1 px a unit)::

    row   0 +----------------------+  camera window: rows 0..CAMERA_ROWS-1, all the agent sees
          |   o        (pear)      |  (``crop_camera_window`` -> 64x64 gray)
    CAMERA_ROWS ==================   the window's downstream edge
          |         o              |  the gap: TRAVEL_STEPS steps of belt, seen by nobody but the person
    WORK_LINE - - - - (E) - - - - -   the working line; E the end effector, the arm reaching it from the side
          |                        |  crossed objects leave, marked with what happened to them
    row 420 +----------------------+

Objects enter above the window at BELT_SPEED px a step, in slots SLOT_STEPS apart: every other
slot holds an orange at the next x of a fixed pattern (FIXED_PATTERN), the slots between hold a
random object or nothing, at a random x and a little off the slot, so the sequence cannot be
memorised. An object is judged once, in the step its centre crosses the working line:

    orange  selected when the end effector is low (z < Z_CONTACT) and overlaps it across the belt
            (centres within the two radii, the paper's "the end effector intersects the object";
            reward +1), else missed (-1)
    pear    rejected when the end effector is high (z >= Z_CONTACT); touched when it is low and
            overlaps the pear (-1); low but beside it is neither (0, not rejected)

The action is the end effector's target: x across the belt and z, its height, both in [-1, 1]
(z -1 on the belt, +1 lifted); it moves toward the target by at most EE_SPEED px and Z_SPEED a
step. The observation (and ``info["state"]`` through the image wrapper) is the true state as a
flat vector, ``set_state`` writes it back (``studio.teachers.mirror``).
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np

WIDTH, HEIGHT = 240, 420  # the rendered belt, px
CAMERA_ROWS = 240  # the camera window: rows [0, CAMERA_ROWS) of the frame, the whole belt width
BELT_SPEED = 4.0  # px a step (80 px/s at 20 Hz)
TRAVEL_STEPS = 30  # steps from the window's downstream edge to the working line (1.5 s at 20 Hz)
WORK_LINE = CAMERA_ROWS + TRAVEL_STEPS * BELT_SPEED  # row 360
X_MIN, X_MAX = 24.0, 216.0  # where objects ride and the end effector reaches (action x -1 .. +1)
EE_SPEED = 16.0  # px a step across the belt: the whole reach in 12 steps, under one slot
Z_SPEED = 0.25  # height units a step: from the belt to fully lifted in 8 steps
Z_CONTACT = 0.0  # below it the end effector is on the belt
# steps between slots (144 px of belt): more than the gap, so that at most one object is between the
# window's edge and the working line. With slots 16 steps apart two were, and the policy had to
# remember a queue of them: a policy with a perfect memory of the last orange to leave the window
# then selected 0.36 of the oranges (docs/history/orange-selector.md)
SLOT_STEPS = 36
SLOT_JITTER = 3.0  # a random object sits up to this many steps off its slot
FIXED_PATTERN = (-0.6, 0.2, 0.8, -0.1, -0.9, 0.5)  # x (action units) of the fixed oranges, in turn
EMPTY_CHANCE = 0.25  # a random slot left empty
PEAR_CHANCE = 0.5  # a random object that is a pear (with pears on)
MAX_OBJECTS = 12  # slots in the state vector; the belt holds about 8 objects at a time
SPAWN_ROW = -64.0  # objects are made this far above the frame, out of sight
EXIT_ROW = HEIGHT + 64.0  # and dropped past this row

ORANGE, PEAR = 1, 2
RADIUS = {ORANGE: 16.0, PEAR: 19.0}  # the reach across the belt; a pear also has a 12 px neck
PEAR_NECK_RADIUS, PEAR_NECK_OFFSET = 12.0, 18.0  # the neck, upstream of the body
EE_RADIUS = 8.0  # the end effector's disc on the belt, as drawn: it selects what it overlaps
EE_FIELDS = ("ee_x", "ee_z")  # then MAX_OBJECTS x (kind, x, y); kind 0 is an empty slot
STATE_SIZE = len(EE_FIELDS) + 3 * MAX_OBJECTS

BELT_COLOR = (64, 64, 64)  # gray 0.25 in the agent's frame
ORANGE_COLOR = (255, 140, 0)  # gray 0.52
PEAR_COLOR = (210, 235, 140)  # gray 0.76, and the larger outline
OUTCOME_COLORS = {
    "selected": (60, 200, 60),
    "rejected": (60, 200, 60),
    "missed": (230, 40, 40),
    "touched": (230, 40, 40),
    "passed": (160, 160, 160),
}


def x_from_action(a: float) -> float:
    """Action units [-1, 1] -> px across the belt."""
    return X_MIN + (float(np.clip(a, -1.0, 1.0)) + 1.0) * 0.5 * (X_MAX - X_MIN)


def action_from_x(x: float) -> float:
    """Px across the belt -> action units (clipped to [-1, 1])."""
    return float(np.clip(2.0 * (x - X_MIN) / (X_MAX - X_MIN) - 1.0, -1.0, 1.0))


class Conveyor(gym.Env):
    """The simulated orange selector.

    Args:
        render_mode: ``"rgb_array"`` (the whole belt) or None.
        pears: put pears among the random objects (off: the first sub-task, oranges only).
        pear_chance: with pears on, the share of the random objects that are pears (PEAR_CHANCE: about
            3 pears and 3 random oranges an episode, beside the 8 fixed oranges).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 20,
        # studio's evaluations report numerator / denominator of these info counters, summed over episodes
        "success_rates": {
            "orange_selection_rate": ("oranges_selected", "oranges_total"),
            "pear_rejection_rate": ("pears_rejected", "pears_total"),
        },
        # the paper's two sub-tasks, taught in turn (studio.envs.stages): the end effector's x over the
        # oranges with it held on the belt and no pears; then its height, over pears, with x kept
        "stages": [
            {
                "name": "orange",
                "taught": [0],
                "held": {1: -1.0},
                "env_options": {"pears": False},
                "description": "select the oranges: move the end effector across the belt (it stays low; no pears yet)",
            },
            {
                "name": "pear",
                "taught": [1],
                "description": "reject the pears: lift the end effector over each pear (moving across is kept)",
            },
        ],
    }

    def __init__(self, render_mode: str | None = None, pears: bool = True, pear_chance: float = PEAR_CHANCE) -> None:
        if not 0.0 <= float(pear_chance) <= 1.0:
            raise ValueError(f"pear_chance must be in [0, 1], got {pear_chance}")
        self.render_mode = render_mode
        self.pears = bool(pears)
        self.pear_chance = float(pear_chance)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(STATE_SIZE,), dtype=np.float64)
        self.ee_x, self.ee_z = x_from_action(0.0), 1.0
        self.objects: list[list] = []  # [kind, x, y, outcome or None], downstream first
        self.counts = dict.fromkeys(("oranges_selected", "oranges_total", "pears_rejected", "pears_total", "pears_touched"), 0)
        self._slot, self._slot_row = 0, 0.0

    # -- state ------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """(STATE_SIZE,) float64: ee_x (px), ee_z, then (kind, x px, y px) per object, downstream first."""
        vector = np.zeros(STATE_SIZE, dtype=np.float64)
        vector[:2] = self.ee_x, self.ee_z
        for i, (kind, x, y, _) in enumerate(self.objects[:MAX_OBJECTS]):
            vector[2 + 3 * i : 5 + 3 * i] = kind, x, y
        return vector

    def set_state(self, vector) -> None:
        """The end effector and the objects from a ``state`` vector (the counters and the slots to come stay)."""
        vector = np.asarray(vector, dtype=np.float64)
        self.ee_x, self.ee_z = float(vector[0]), float(vector[1])
        rows = vector[2:STATE_SIZE].reshape(-1, 3)
        self.objects = [[int(kind), float(x), float(y), None] for kind, x, y in rows if int(kind) in RADIUS]
        self.objects.sort(key=lambda o: -o[2])

    def upcoming(self) -> list[tuple[int, float, float]]:
        """(kind, x, y) of the objects still to cross the working line, the next first."""
        return [(kind, x, y) for kind, x, y, _ in self.objects if y < WORK_LINE]

    def unpassed(self) -> list[tuple[int, float, float]]:
        """(kind, x, y) of the objects the end effector can still reach along the belt, the next first:
        those still to cross the working line and those crossing it now, until they have passed the
        end effector's disc."""
        return [(kind, x, y) for kind, x, y, _ in self.objects if y < WORK_LINE + RADIUS[kind] + EE_RADIUS]

    # -- dynamics -----------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.ee_x, self.ee_z = x_from_action(0.0), 1.0
        self.objects = []
        self.counts = dict.fromkeys(self.counts, 0)
        # the belt has been running: the first fixed orange sits inside the window, the gap is empty
        self._slot, self._slot_row = 0, CAMERA_ROWS - 2 * BELT_SPEED
        self._spawn()
        return self.state, self._info()

    def step(self, action):
        target = np.clip(np.asarray(action, dtype=np.float64).ravel(), -1.0, 1.0)
        self.ee_x += float(np.clip(x_from_action(target[0]) - self.ee_x, -EE_SPEED, EE_SPEED))
        self.ee_z += float(np.clip(target[1] - self.ee_z, -Z_SPEED, Z_SPEED))
        reward = 0.0
        for obj in self.objects:
            before = obj[2]
            obj[2] += BELT_SPEED
            if before < WORK_LINE <= obj[2]:
                reward += self._judge(obj)
        self._slot_row += BELT_SPEED
        self.objects = [o for o in self.objects if o[2] < EXIT_ROW]
        self._spawn()
        return self.state, reward, False, False, self._info()

    def _judge(self, obj: list) -> float:
        """The outcome of an object crossing the working line now; its reward."""
        kind, x = obj[0], obj[1]
        low = self.ee_z < Z_CONTACT
        within = abs(self.ee_x - x) <= RADIUS[kind] + EE_RADIUS
        if kind == ORANGE:
            self.counts["oranges_total"] += 1
            if low and within:
                self.counts["oranges_selected"] += 1
                obj[3] = "selected"
                return 1.0
            obj[3] = "missed"
            return -1.0
        self.counts["pears_total"] += 1
        if not low:
            self.counts["pears_rejected"] += 1
            obj[3] = "rejected"
            return 0.0
        if within:
            self.counts["pears_touched"] += 1
            obj[3] = "touched"
            return -1.0
        obj[3] = "passed"
        return 0.0

    def _spawn(self) -> None:
        """Make the objects of the slots that have come within SPAWN_ROW of the frame."""
        rng = self.np_random
        while self._slot_row >= SPAWN_ROW:
            if self._slot % 2 == 0:
                x = x_from_action(FIXED_PATTERN[(self._slot // 2) % len(FIXED_PATTERN)])
                self.objects.append([ORANGE, x, self._slot_row, None])
            elif rng.random() >= EMPTY_CHANCE:
                kind = PEAR if self.pears and rng.random() < self.pear_chance else ORANGE
                y = self._slot_row + rng.uniform(-SLOT_JITTER, SLOT_JITTER) * BELT_SPEED
                self.objects.append([kind, float(rng.uniform(X_MIN, X_MAX)), y, None])
            self._slot += 1
            self._slot_row -= SLOT_STEPS * BELT_SPEED
        self.objects.sort(key=lambda o: -o[2])

    def _info(self) -> dict:
        return dict(self.counts)

    # -- pictures -----------------------------------------------------------------------------

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        frame = np.full((HEIGHT, WIDTH, 3), BELT_COLOR, dtype=np.uint8)
        for kind, x, y, outcome in self.objects:
            _draw_object(frame, kind, x, y)
            if outcome is not None:
                cv2.circle(frame, _px(x, y), int(RADIUS[kind]) + 4, OUTCOME_COLORS[outcome], 3, cv2.LINE_AA)
        # below the window only: none of this may reach the agent's frame
        frame[CAMERA_ROWS : CAMERA_ROWS + 3] = (240, 240, 240)  # the window's edge
        line = int(round(WORK_LINE))
        for x in range(0, WIDTH, 12):
            cv2.line(frame, (x, line), (x + 6, line), (200, 200, 60), 2)
        self._draw_arm(frame)
        return frame

    def _draw_arm(self, frame: np.ndarray) -> None:
        """The arm from its base at the right edge; the end effector drawn larger the higher it is,
        filled when it is on the belt."""
        tip = _px(self.ee_x, WORK_LINE)
        base = (WIDTH - 8, HEIGHT - 20)
        cv2.line(frame, base, tip, (150, 150, 170), 6, cv2.LINE_AA)
        cv2.circle(frame, base, 10, (150, 150, 170), -1, cv2.LINE_AA)
        lift = (self.ee_z + 1.0) / 2.0
        radius = int(round(EE_RADIUS + 8 * lift))
        if self.ee_z < Z_CONTACT:
            cv2.circle(frame, tip, radius, (30, 90, 230), -1, cv2.LINE_AA)
        else:
            cv2.circle(frame, tip, radius, (30, 90, 230), 3, cv2.LINE_AA)


def _px(x: float, y: float) -> tuple[int, int]:
    return int(round(x)), int(round(y))


def _draw_object(frame: np.ndarray, kind: int, x: float, y: float) -> None:
    if kind == ORANGE:
        cv2.circle(frame, _px(x, y), int(RADIUS[ORANGE]), ORANGE_COLOR, -1, cv2.LINE_AA)
        return
    cv2.circle(frame, _px(x, y), int(RADIUS[PEAR]), PEAR_COLOR, -1, cv2.LINE_AA)
    cv2.circle(frame, _px(x, y - PEAR_NECK_OFFSET), int(PEAR_NECK_RADIUS), PEAR_COLOR, -1, cv2.LINE_AA)


def crop_camera_window(frame: np.ndarray) -> np.ndarray:
    """The camera's view of the whole belt frame: rows [0, CAMERA_ROWS), a view, not a copy."""
    return frame[:CAMERA_ROWS]
