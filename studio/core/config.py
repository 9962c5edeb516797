"""Typed, frozen configuration for every part of studio.

Each field's docstring is the help text the CLI shows. Defaults are the paper's (docs/method.md;
*ref* values come from the authors' config files) unless a comment says why studio differs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from studio.core.errors import StudioError
from studio.core.methods import METHODS, PERSON_METHODS
from studio.learners.schedule import LearnerCosts

ARCHS = ("full", "mless", "dpl")
WM_SCHEDULES = ("continuous", "episode_end")
PRECISIONS = ("auto", "bf16", "fp32")
WM_TARGETS = ("delta", "warp", "motion", "frame")
ENCODERS = ("conv", "keypoints")
ERROR_MODELS = ("step", "burst")
ACTOR_MEMORIES = ("episode", "window")
WM_LOSSES = ("last", "all")
IMITATION_OPTIMIZERS = ("sgd", "adam")
IMITATION_LOSSES = ("action", "preactivation")


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise StudioError(message)


def _check_recall(model, world_model) -> None:
    """The recalled frame must lie in each training sequence (M-less has no recall: nothing to check)."""
    _check(
        model.arch == "mless" or model.recall_steps < world_model.sequence_length,
        f"--recall-steps {model.recall_steps} needs --tau above it (the recalled frame must lie in each training "
        f"sequence), got --tau {world_model.sequence_length}",
    )


STAGE_KEEPS = ("frozen", "learning")
STAGE_WORLD_MODELS = ("carry", "reset")
STAGE_HEAD_STARTS = ("held", "fresh")


@dataclass(frozen=True)
class CurriculumConfig:
    """Stages (studio.envs.stages): the task taught one part of the action at a time."""

    stages: tuple[tuple[str, int | None], ...] = ()
    """(name, steps) per stage, in order, from the env's declared stages; steps None in a real-time
    session, where the teacher's Next stage button moves on."""
    keep: str = "frozen"
    """The policy heads of finished stages: 'frozen' (never updated again) or 'learning' (each goes on
    fitting its own stage's corrections, replayed beside the current stage's)."""
    world_model: str = "carry"
    """At a switch, 'carry' the world model over (the paper) or 'reset' it and its optimiser (a comparison)."""
    head_start: str = "held"
    """Where a later stage's new head starts: 'held', at the values the stage before executed its dims
    at (conveyor: the height on the belt), so the agent acts as before the switch until corrected; or
    'fresh', the initialisation of the first stage's head (its output near 0, varying across states)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "stages", tuple((str(n), None if k is None else int(k)) for n, k in self.stages))
        _check(len(self.stages) >= 1, "--stages: give at least one stage")
        _check(self.keep in STAGE_KEEPS, f"unknown --stage-keep {self.keep!r}: choose one of {', '.join(STAGE_KEEPS)}")
        _check(
            self.world_model in STAGE_WORLD_MODELS,
            f"unknown --stage-world-model {self.world_model!r}: choose one of {', '.join(STAGE_WORLD_MODELS)}",
        )
        _check(
            self.head_start in STAGE_HEAD_STARTS,
            f"unknown --stage-head-start {self.head_start!r}: choose one of {', '.join(STAGE_HEAD_STARTS)}",
        )

    @property
    def total_steps(self) -> int | None:
        """The steps of all stages, None where a stage has no count."""
        counts = [k for _, k in self.stages]
        return None if None in counts else sum(counts)

    def start_steps(self) -> list[int]:
        """The step after which each stage begins (0 for the first); stages with counts only."""
        starts, total = [], 0
        for _, steps in self.stages:
            starts.append(total)
            total += steps or 0
        return starts


# settings added later, at the value that behaves as before they existed: left out of a config's dict
# there, so runs that do not use them keep the dicts (and the sweep hashes, summary.json) they had
LATER_SETTINGS = {("dcoach", "reaction_steps"): 0, ("world_model", "rest_after"): 0, ("model", "encoder"): "conv"}


def _without_empty_curriculum(values: dict) -> dict:
    """A config's dict without ``curriculum`` where there is none, and without the LATER_SETTINGS at
    their old behaviour, so runs that use neither keep the dicts (and sweep hashes, summary.json)
    they had before those existed."""
    if values.get("curriculum") is None:
        values.pop("curriculum", None)
    for (section, name), old in LATER_SETTINGS.items():
        if isinstance(values.get(section), dict) and values[section].get(name) == old:
            values[section].pop(name)
    return values


@dataclass(frozen=True)
class ModelConfig:
    """The network of docs/method.md."""

    arch: str = "full"
    """full (LSTM world model), mless (memoryless autoencoder) or dpl (no world-model training)."""
    image_size: int = 64
    """Side of the square grayscale observation."""
    lstm_units: int = 150
    """LSTM hidden units."""
    state_units: int = 1000
    """Units of the state representation FC3 that the policy reads."""
    policy_units: int = 1000
    """Units of each of the policy's two hidden layers."""
    actor_memory: str = "episode"
    """'episode': the actor's LSTM state runs from the episode start (the paper); 'window': it is
    recomputed each step over the last tau steps, as in training."""
    lstm_actions: bool = True
    """Feed the executed action to the LSTM through FC1 (the paper). Off (False) feeds zeros instead, an
    ablation: the features then cannot carry the agent's own past actions."""
    recall_steps: int = 0
    """The world model also reconstructs, from the state representation, the frame this many steps
    before the current one (0: off, the paper's network). Predicting the next frame never asks the
    LSTM to keep what has left the camera; recalling a past frame does, so a policy can act on it
    (the orange selector: an orange leaves the camera 30 steps before it reaches the arm). Needs a
    sequence length (--tau) above it."""
    wm_target: str = "frame"
    """What the world model's decoder outputs: 'delta', the change from the current frame to the
    next, added to the current frame (the prediction starts as "nothing moves" and learns the
    motion); 'warp', the current frame's pixels moved by a predicted flow, plus a change; 'motion',
    the current frame moved as a whole by a predicted affine motion (for a camera that moves with
    the agent, as car racing's does); 'frame', the next frame itself through a sigmoid (the paper's
    network). M-less reconstructs the current frame, so it ignores this."""
    encoder: str = "conv"
    """What the encoder gives the LSTM and the policy: 'conv', the paper's three convolutions (a
    256-number code of the frame at 8x8); 'keypoints', that code plus 16 keypoints, each the place
    (x, y) where one learned 16x16 feature map of the second convolution peaks (a spatial soft-argmax,
    as in deep spatial autoencoders and deep visuomotor policies), so small things keep their
    positions. The world-model loss trains both, as it trains the code."""
    precision: str = "auto"
    """Arithmetic of the learner's passes (world-model iterations, recomputed policy features):
    'bf16' autocasts matrix products and convolutions to bfloat16 (losses and the policy head stay
    float32; about 1.5x faster where the CPU has native bfloat16), 'fp32' keeps float32, 'auto' picks bf16 where the CPU has native bfloat16 (AVX512-BF16
    or AMX) and fp32 elsewhere. The actor always acts in float32."""

    def __post_init__(self) -> None:
        _check(self.precision in PRECISIONS, f"unknown --precision {self.precision!r}: choose one of {', '.join(PRECISIONS)}")
        _check(self.arch in ARCHS, f"unknown --arch {self.arch!r}: choose one of {', '.join(ARCHS)}")
        _check(self.actor_memory in ACTOR_MEMORIES, "--actor-memory must be 'episode' or 'window'")
        _check(self.encoder in ENCODERS, f"unknown --encoder {self.encoder!r}: choose one of {', '.join(ENCODERS)}")
        _check(self.wm_target in WM_TARGETS, f"unknown --wm-target {self.wm_target!r}: choose one of {', '.join(WM_TARGETS)}")
        _check(self.recall_steps >= 0, f"--recall-steps must be >= 0, got {self.recall_steps}")
        _check(self.image_size == 64, "image_size must be 64 (the encoder's three stride-2 convs give 8x8)")


@dataclass(frozen=True)
class WorldModelConfig:
    """Online temporal feature learning (Algorithm 3): how the world model is trained."""

    sequence_length: int = 10
    """tau: steps per training sequence (sequences never cross an episode boundary), and the history a
    stored correction keeps to recompute its state representation. A task whose policy must remember
    further back than tau steps needs a longer one; the costs grow with it."""
    batch_sequences: int = 10
    """Sequences per world-model iteration (the paper: 20)."""
    targets_per_sequence: int = 2
    """With the last-step loss: how many of each sequence's last steps predict their next frame. The
    sequences are this many steps minus one longer than tau, so that every prediction still sees at
    least tau steps of history. 10 sequences with 2 predictions each supervise as many frames as the
    paper's 20 with 1 (--wm-batch 20 --wm-targets 1), while encoding 110 frames rather than 200."""
    learning_rate: float = 5e-4
    """Adam learning rate of the world model."""
    loss_steps: str = "last"
    """'last': loss on the last step(s) of each sequence (the paper); 'all': every step (~2x the compute)."""
    encoder_grad_steps: int = 2
    """With the last-step loss, the encoder learns from the encodings of each sequence's last this
    many frames; the earlier ones are encoded without a gradient (0: from every frame, the paper).
    The LSTM and everything after it learn from the whole sequence either way. The encoder's
    backward pass was most of an iteration's cost, and learning per iteration did not change
    (benchmarks/wm_throughput.py)."""
    recall_weight: float = 1.0
    """With --recall-steps: the recall term's weight in the world-model loss, beside the next frame's."""
    updates_per_step: float | None = None
    """World-model iterations per environment step (fractions accumulate). None (the default):
    what is left of studio serve's real-time learner budget after the policy's updates
    (``LearnerCosts``), so that many corrections mean less world-model training, as in serve. A
    number: that fixed rate, with policy updates free."""
    feature_refresh: int = 100
    """A stored correction's cached state representation is recomputed once the world model has
    made more than this many iterations since it was computed (0: after any change). 100 left the
    world model 20 % more of the learner's time than 20 did, and the pendulum learned faster."""
    policy_share: float = 0.6
    """Replay updates run while the policy's share of the learner's recent time is at most this;
    beyond it they are declined and the world model keeps its time. A correction's own update
    always runs."""
    wm_floor: float = 0.3
    """Replay updates also wait while the world model has made fewer than this many iterations per
    step lately (about the last 10 s, counted once it has enough frames to train), so that a
    learner starved of CPU by other programs still trains the world model; 0: no floor. Where the
    learner has its core, the world model is above it and the floor changes nothing."""
    rest_after: int = 600
    """Learning rests once the teacher has been quiet this many steps since its last correction (600:
    30 s at 20 Hz): no world-model iterations and no replays, so the policy stays exactly as taught;
    the next correction wakes it. Never before the first correction (the world model learns from the
    start). 0: never rests (the paper's learner, which keeps training and drifts once the teacher
    goes quiet)."""
    schedule: str = "continuous"
    """'continuous': spread the budget over every step (as studio serve does); 'episode_end': the
    reference regime, a burst of `episode_end_iterations` after each training episode."""
    episode_end_iterations: int = 500
    """Iterations of each end-of-episode burst in the 'episode_end' schedule (ref: 500)."""
    buffer_capacity: int = 50_000
    """Transitions kept for world-model training (the reference's grew without bound)."""
    min_transitions: int = 100
    """Training starts once this many transitions are stored."""

    def __post_init__(self) -> None:
        _check(self.sequence_length >= 1, "sequence_length must be >= 1")
        _check(self.batch_sequences >= 1, f"--wm-batch must be >= 1, got {self.batch_sequences}")
        _check(self.targets_per_sequence >= 1, f"--wm-targets must be >= 1, got {self.targets_per_sequence}")
        _check(math.isfinite(self.learning_rate) and self.learning_rate > 0, f"--wm-lr must be > 0, got {self.learning_rate}")
        _check(math.isfinite(self.recall_weight) and self.recall_weight >= 0, f"--recall-weight must be >= 0, got {self.recall_weight}")
        _check(self.loss_steps in WM_LOSSES, "loss_steps must be 'last' or 'all'")
        _check(
            self.updates_per_step is None or (math.isfinite(self.updates_per_step) and self.updates_per_step >= 0),
            f"--wm-updates-per-step must be a number >= 0, got {self.updates_per_step}",
        )
        _check(self.encoder_grad_steps >= 0, f"--wm-encoder-grad-steps must be >= 0, got {self.encoder_grad_steps}")
        _check(self.feature_refresh >= 0, f"--feature-refresh must be >= 0, got {self.feature_refresh}")
        _check(0 < self.policy_share <= 1, f"--policy-share must be in (0, 1], got {self.policy_share}")
        _check(math.isfinite(self.wm_floor) and self.wm_floor >= 0, f"--wm-floor must be a number >= 0, got {self.wm_floor}")
        _check(self.rest_after >= 0, f"--rest-after must be >= 0 steps (0: never rest), got {self.rest_after}")
        _check(
            self.schedule in WM_SCHEDULES,
            f"unknown --wm-schedule {self.schedule!r}: choose one of {', '.join(WM_SCHEDULES)}",
        )
        _check(self.buffer_capacity > self.sampled_length, "buffer_capacity must exceed the training sequences' length")
        _check(self.episode_end_iterations >= 0, f"--wm-episode-end-iterations must be >= 0, got {self.episode_end_iterations}")

    @property
    def targets(self) -> int:
        """Predictions per training sequence: ``targets_per_sequence`` with the last-step loss, 1 with
        'all' (whose every step predicts)."""
        return self.targets_per_sequence if self.loss_steps == "last" else 1

    @property
    def sampled_length(self) -> int:
        """Steps per training sequence: tau, plus one for each prediction after the first."""
        return self.sequence_length + self.targets - 1


@dataclass(frozen=True)
class DCoachConfig:
    """D-COACH (Algorithm 2), *ref* values."""

    error_magnitude: float = 1.0
    """e: how far one correction moves the target action, in normalised action units."""
    learning_rate: float = 0.003
    """Plain SGD learning rate of the policy."""
    buffer_capacity: int = 1000
    """Corrections kept for replay."""
    replay_start: int = 20
    """Replay begins once the buffer holds this many corrections."""
    replay_batch: int = 8
    """Corrections per replay mini-batch."""
    replay_every: int = 10
    """b: one more replay mini-batch every b steps."""
    adaptive_error: bool = False
    """Per action dim, a correction that reverses the last one's sign (the action went past the
    teacher's) halves e, down to e / 8, and one that repeats it doubles e back up to e; it starts
    again at e after tau steps without a correction or in a new episode (an extension, not the
    paper's: corrections bisect toward the teacher's action)."""
    credit_steps: int = 1
    """A correction labels this many steps: its own and the uncorrected steps of the episode just
    before it (at most --tau), each step's action moved by e in the corrected direction, so that an
    answer that comes a few steps late (a person's, 200-300 ms) still labels the step it judged
    (1: its own only, the paper)."""
    reaction_steps: int = 0
    """A correction judges the step this many steps before it (a person's reaction time: 6 steps is
    300 ms at 20 Hz): its label is that step's action moved by e, in that step's history, and a held
    key labels the steps that long before each held step (0: the step it arrives on, the paper)."""

    def __post_init__(self) -> None:
        _check(self.error_magnitude > 0, "error_magnitude must be > 0")
        _check(self.reaction_steps >= 0, f"--reaction-steps must be >= 0, got {self.reaction_steps}")
        _check(self.credit_steps >= 1, f"--credit-steps must be >= 1, got {self.credit_steps}")
        _check(self.learning_rate > 0, "learning_rate must be > 0")
        _check(self.buffer_capacity >= 1, f"--feedback-buffer must be >= 1, got {self.buffer_capacity}")
        _check(self.replay_batch >= 1, f"--replay-batch must be >= 1, got {self.replay_batch}")
        _check(self.replay_every >= 1, f"--replay-every must be >= 1, got {self.replay_every}")


@dataclass(frozen=True)
class ImitationConfig:
    """HG-DAgger and DAgger: supervised learning of the teacher's actions (*ref* HG-DAgger values)."""

    optimizer: str = "sgd"
    """'sgd' (D-COACH's optimiser) or 'adam' (the reference's, lr 5e-4: on this 1000-unit head it
    drives the tanh output into saturation within a few updates; tests/test_imitation.py)."""
    learning_rate: float = 0.003
    """Learning rate of the policy's optimiser."""
    buffer_capacity: int = 1000
    """Labelled samples kept in the aggregated dataset D (the oldest are overwritten)."""
    replay_start: int = 20
    """Training begins once D holds this many samples."""
    batch: int = 20
    """Samples per training mini-batch."""
    episode_end_iterations: int = 500
    """Mini-batch updates after each training episode (ref: 500 pendulum, 300 mountain car,
    1000 car racing)."""
    updates_per_step: float = 0.0
    """Mini-batch updates per step during the episode as well (fractions accumulate); 0 trains
    only at episode ends, as the reference does."""
    loss: str = "action"
    """'action': 0.5 * MSE on the policy's tanh output (the paper's); 'preactivation': 0.5 * MSE
    before the tanh, against atanh of the label clipped to +-0.95."""
    beta_decay: float = 3e-4
    """DAgger: the teacher's action is executed with probability beta = exp(-beta_decay * t)."""

    def __post_init__(self) -> None:
        _check(self.optimizer in IMITATION_OPTIMIZERS, f"--imitation-optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        _check(self.learning_rate > 0, "the imitation learning rate must be > 0")
        _check(self.buffer_capacity >= 1, f"--imitation-buffer must be >= 1, got {self.buffer_capacity}")
        _check(self.replay_start >= 1, "replay_start must be >= 1")
        _check(self.batch >= 1, f"--imitation-batch must be >= 1, got {self.batch}")
        _check(self.episode_end_iterations >= 0, f"--imitation-iterations must be >= 0, got {self.episode_end_iterations}")
        _check(
            math.isfinite(self.updates_per_step) and self.updates_per_step >= 0,
            f"--imitation-updates-per-step must be a number >= 0, got {self.updates_per_step}",
        )
        _check(self.loss in IMITATION_LOSSES, f"--imitation-loss must be 'action' or 'preactivation', got {self.loss!r}")
        _check(math.isfinite(self.beta_decay) and self.beta_decay >= 0, f"--beta-decay must be >= 0, got {self.beta_decay}")


@dataclass(frozen=True)
class TeacherConfig:
    """The simulated teacher (docs/method.md) and its mistakes (studio.teachers.simulated)."""

    alpha: float = 0.6
    """Feedback probability at t = 0."""
    decay: float = 3e-4
    """lambda: the probability decays as alpha * exp(-lambda * t), t in total steps (with stages:
    steps since the current stage began)."""
    deadband: float = 0.1
    """theta: no feedback where |a_teacher - a_agent| <= theta (normalised units)."""
    error_prob: float = 0.0
    """Long-run fraction of the teacher's answers that are mistakes: D-COACH's sign flips (per
    action dimension), HG-DAgger's and DAgger's demonstrations point the wrong way (mirrored about
    the agent's action, or about 0)."""
    delay: int = 0
    """Reaction delay in steps: the feedback is computed on what the teacher saw `delay` steps ago
    (human teachers answer 200-300 ms late, 4-6 steps at 20 Hz)."""
    takeover_threshold: float = 0.2
    """HG-DAgger: the teacher takes over (with probability P(t)) where its action differs from the
    agent's by more than this in some dimension (normalised units)."""
    error_model: str = "step"
    """'step': each answer errs independently with probability error_prob; 'burst': mistakes come
    in runs of mean length error_burst_steps (a confused teacher), error_prob of the steps in all."""
    error_burst_steps: float = 20.0
    """Burst model: mean length in steps of a run of mistakes (20 steps: 1 s at 20 Hz)."""
    demo_noise: float = 0.0
    """HG-DAgger, DAgger: standard deviation of Gaussian noise on each demonstrated action
    (imprecision, not mistakes; normalised units, clipped to [-1, 1])."""
    error_until_step: int | None = None
    """Mistakes only before this step (the teacher stops erring halfway); None: all along."""
    exact_labels: bool = False
    """D-COACH, `studio simulate` only, a diagnostic: a correction also hands D-COACH the oracle's
    action, which it fits in place of a + e * h (the executed action stays the agent's, the steps
    corrected are the same). It measures how much the relative labels cost; no person can teach so."""

    def __post_init__(self) -> None:
        _check(self.error_model in ERROR_MODELS, f"unknown --error-model {self.error_model!r}: choose one of {', '.join(ERROR_MODELS)}")
        _check(
            math.isfinite(self.error_burst_steps) and self.error_burst_steps >= 1,
            f"--error-burst-steps must be >= 1, got {self.error_burst_steps}",
        )
        burst_limit = self.error_burst_steps / (self.error_burst_steps + 1)
        _check(
            self.error_model != "burst" or self.error_prob <= burst_limit,
            f"--error-model burst with runs of {self.error_burst_steps:g} steps needs --error-prob <= "
            f"{burst_limit:.4f} (L / (L + 1)), got {self.error_prob}",
        )
        _check(math.isfinite(self.demo_noise) and self.demo_noise >= 0, f"--demo-noise must be >= 0, got {self.demo_noise}")
        _check(self.error_until_step is None or self.error_until_step >= 0, f"--error-until-step must be >= 0, got {self.error_until_step}")
        _check(0 <= self.alpha <= 1, f"--alpha must be in [0, 1], got {self.alpha}")
        _check(self.decay >= 0, f"--lambda must be >= 0, got {self.decay}")
        _check(self.deadband >= 0, f"--deadband must be >= 0, got {self.deadband}")
        _check(0 <= self.error_prob <= 1, f"--error-prob must be in [0, 1], got {self.error_prob}")
        _check(self.delay >= 0, f"--delay must be >= 0 steps, got {self.delay}")
        _check(self.takeover_threshold >= 0, f"--takeover-threshold must be >= 0, got {self.takeover_threshold}")


@dataclass(frozen=True)
class TaskDefaults:
    """The settings a task starts from; any flag given on the command line overrides them."""

    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    dcoach: DCoachConfig = field(default_factory=DCoachConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)


# The orange selector: an orange leaves the camera 30 steps before it reaches the arm, and the
# paper's next-frame loss trains the LSTM to forget it (benchmarks/diagnostics/conveyor_probe.py: R2 of the
# target x from the features -0.01 to 0.02). Recalling the frame 32 steps back keeps it (R2 0.5,
# weighted 4x: sooner); the sequences must be longer than that. docs/history/orange-selector.md.
CONVEYOR_RECALL = 32

# Car racing's camera moves with the car: the next frame is the current one slid and turned by a
# fraction of a pixel. The frame, delta and warp decoders stay above copying the frame (1.2-69 x);
# moving the whole frame by a predicted motion gets 0.59-0.63 x in a 6000-step run, every seed
# (docs/history/world-model-target.md).
#
# lambda as in the authors' short tasks (3e-4..7e-4). Pendulum departs from the reference's
# D-COACH values (e 1, buffer 1000, replay every 10 steps): e = 0.5, because with e = 1 a single
# correction of a balancing pendulum saturates the torque; a 5000-sample buffer, because ~1400
# corrections in 7000 steps overflow 1000 and the swing-up is forgotten; and a replay batch every
# step, so the policy keeps up with the world model's changing features. docs/history/pendulum-and-mountain-car.md has
# the runs that compare them (late-phase normalised return 0.72 -> 0.88).
TASK_DEFAULTS = {
    "pendulum": TaskDefaults(
        TeacherConfig(alpha=0.6, decay=3e-4),
        DCoachConfig(error_magnitude=0.5, buffer_capacity=5000, replay_every=1),
        ImitationConfig(batch=8, episode_end_iterations=500, beta_decay=3e-4),
    ),
    "mountaincar": TaskDefaults(
        TeacherConfig(alpha=0.6, decay=7e-4), DCoachConfig(), ImitationConfig(episode_end_iterations=300, beta_decay=7e-4)
    ),
    "carracing": TaskDefaults(
        TeacherConfig(alpha=0.6, decay=1e-5),
        DCoachConfig(buffer_capacity=2000),
        ImitationConfig(buffer_capacity=2000, episode_end_iterations=1000, beta_decay=1e-4),
        model=ModelConfig(wm_target="motion"),
    ),
    "conveyor": TaskDefaults(
        model=ModelConfig(recall_steps=CONVEYOR_RECALL),
        world_model=WorldModelConfig(sequence_length=CONVEYOR_RECALL + 4, recall_weight=4.0),
    ),
    # The lunar lander (studio.envs.lunarlander), not tuned: the generic teacher and network, and a
    # 2000-correction buffer. Its oracle, gymnasium's heuristic, is a high-gain controller whose side
    # engines swing between their bounds, so the teacher disagrees with the agent at most steps it
    # answers: up to 0.6 (1 - exp(-0.9)) / 3e-4 = 1190 answers in 3000 steps (1136 in a measured run),
    # 1750 in 7000, which would overflow 1000 as the pendulum's did.
    "lunarlander": TaskDefaults(dcoach=DCoachConfig(buffer_capacity=2000)),
}
# Tasks that are another task seen through a different frame, and share its settings
SAME_SETTINGS = {"lunarlander-pad": "lunarlander", "lunarlander-full": "lunarlander", "pusht-full": "pusht"}


FRAME_MARK = "@"  # ENV@crop=...: the env's picture cut to a window (studio.envs.tasks.make_env)


def task_of(env: str) -> str:
    """The task or env id an env name is built from, without its frame option: ``pendulum@crop=0,0,1,0.5``
    is the pendulum (its settings, its oracle, its keys) seen through another frame."""
    return env.partition(FRAME_MARK)[0]


def task_defaults(env: str) -> TaskDefaults:
    """The settings ``env`` starts from (a plain TaskDefaults for an env without its own)."""
    task = task_of(env)
    return TASK_DEFAULTS.get(SAME_SETTINGS.get(task, task), TaskDefaults())


def override(config, **values):
    """``config`` with the fields in ``values`` that are not None replaced."""
    return dataclasses.replace(config, **{k: v for k, v in values.items() if v is not None})


@dataclass(frozen=True)
class SimulateConfig:
    """`studio simulate`: a simulated teacher trains several seeds headless."""

    env: str = "pendulum"
    """pendulum, mountaincar, carracing, conveyor, lunarlander (-pad, -full: its frames), pusht (-full), or any gymnasium id (module:EnvName-v0 too); ENV@crop=LEFT,TOP,RIGHT,BOTTOM sees a window of its picture."""
    method: str = "dcoach"
    """The learning rule: dcoach (relative corrections), hg_dagger (the teacher takes over), dagger
    (the teacher labels every step)."""
    steps: int = 7000
    """Training steps per seed (with stages: their sum)."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """The seeds, one run each."""
    eval_every: int = 500
    """Steps between evaluations of the policy alone."""
    eval_episodes: int = 3
    """Episodes per evaluation (env seeds 1000000, 1000001, ...)."""
    workers: int = 1
    """Parallel processes (one torch thread each)."""
    oracle: str | None = None
    """The teacher's oracle: a task name or module:function(env) -> action in env units; None: the env's."""
    episode_steps: int | None = None
    """Episode length; None: the task's (400 for pendulum and mountaincar)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    dcoach: DCoachConfig = field(default_factory=DCoachConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    costs: LearnerCosts = field(default_factory=LearnerCosts)
    actor_lag: int = 0
    """Extra steps before the agent acts on an update: an update made at step s reaches the actor at
    step s + 1 + actor_lag (serve's actor acts on the learner's last published snapshot: measured
    K p50 1, p90 2, p99 8); 0: the agent acts on the learner's own network."""
    curriculum: CurriculumConfig | None = None
    """Stages with their steps (None: the whole task at once, as the paper's other tasks)."""

    def __post_init__(self) -> None:
        _check_recall(self.model, self.world_model)
        _check(
            self.curriculum is None or self.curriculum.total_steps == self.steps,
            f"--stages: the stages' steps add up to {self.curriculum and self.curriculum.total_steps}, --steps is {self.steps}: "
            "drop --steps or make it their sum",
        )
        _check(self.actor_lag >= 0, f"--actor-lag must be >= 0 steps, got {self.actor_lag}")
        _check(self.method in METHODS, f"unknown --method {self.method!r}: choose one of {', '.join(METHODS)}")
        _check(
            not self.teacher.exact_labels or self.method == "dcoach",
            f"--exact-labels is a D-COACH diagnostic ({self.method} already learns from the teacher's actions)",
        )
        _check(self.steps >= 1, f"--steps must be >= 1, got {self.steps}")
        _check(len(self.seeds) >= 1, "--seeds must be >= 1")
        _check(all(seed >= 0 for seed in self.seeds), f"seeds must be >= 0 (got --first-seed {min(self.seeds)})")
        _check(self.eval_every >= 1, f"--eval-every must be >= 1, got {self.eval_every}")
        _check(self.eval_episodes >= 1, f"--eval-episodes must be >= 1, got {self.eval_episodes}")
        _check(self.workers >= 1, f"--workers must be >= 1, got {self.workers}")
        _check(self.episode_steps is None or self.episode_steps >= 1, "--episode-steps must be >= 1")

    def to_dict(self) -> dict:
        return _without_empty_curriculum(dataclasses.asdict(self))


NOISES = ("ou", "held", "uniform")  # studio pretrain's exploration


@dataclass(frozen=True)
class PretrainConfig:
    """`studio pretrain`: the world model alone, on exploration with no teacher."""

    env: str = "pendulum"
    """pendulum, mountaincar, carracing, conveyor, lunarlander (-pad, -full: its frames), pusht (-full), or any gymnasium id (module:EnvName-v0 too); ENV@crop=LEFT,TOP,RIGHT,BOTTOM sees a window of its picture."""
    steps: int = 7000
    """Exploration steps (each one a stored transition)."""
    seed: int = 0
    """Seed of the network, the exploration and the sampling."""
    noise: str = "ou"
    """'ou': Ornstein-Uhlenbeck noise, a_{t+1} = a_t - a_t / T + scale * sqrt(2 / T) * N(0, 1), clipped
    (smooth pushes that last about T steps, enough to swing a pendulum); 'held': a uniform action in
    [-scale, scale] held for a geometric number of steps of mean T; 'uniform': a new uniform action
    every step (the normalisation's random policy, which barely leaves the start)."""
    noise_scale: float = 0.7
    """The spread of the actions in normalised units (OU: its stationary standard deviation)."""
    noise_steps: float = 10.0
    """T: how many steps an action lasts (OU: its correlation time; held: the mean hold)."""
    episode_steps: int | None = None
    """Episode length; None: the task's."""
    eval_episodes: int = 3
    """Held-out episodes for the prediction quality at the end."""
    model: ModelConfig = field(default_factory=ModelConfig)
    world_model: WorldModelConfig = field(default_factory=lambda: WorldModelConfig(updates_per_step=1.0))
    """Its ``updates_per_step`` is the iterations per exploration step (no teacher, no policy: the
    world model has the learner to itself)."""

    def __post_init__(self) -> None:
        _check_recall(self.model, self.world_model)
        _check(self.steps >= 1, f"--steps must be >= 1, got {self.steps}")
        _check(self.seed >= 0, f"--seed must be >= 0, got {self.seed}")
        _check(self.noise in NOISES, f"unknown --noise {self.noise!r}: choose one of {', '.join(NOISES)}")
        _check(math.isfinite(self.noise_scale) and 0 < self.noise_scale <= 1, f"--noise-scale must be in (0, 1], got {self.noise_scale}")
        _check(math.isfinite(self.noise_steps) and self.noise_steps >= 1, f"--noise-steps must be >= 1, got {self.noise_steps}")
        _check(self.episode_steps is None or self.episode_steps >= 1, "--episode-steps must be >= 1")
        _check(self.eval_episodes >= 1, f"--eval-episodes must be >= 1, got {self.eval_episodes}")
        _check(self.model.arch != "dpl", "--arch dpl never trains the world model: pretrain --arch full (or mless)")
        _check(
            self.steps > self.world_model.min_transitions,
            f"--steps must exceed the {self.world_model.min_transitions} transitions the world model's training waits for, got {self.steps}",
        )
        _check(
            self.world_model.updates_per_step is not None and self.world_model.updates_per_step > 0,
            f"--wm-updates-per-step must be > 0, got {self.world_model.updates_per_step}",
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ServeConfig:
    """`studio serve`: one teaching session at a time, driven from the browser."""

    env: str = "pendulum"
    """pendulum, mountaincar, carracing, conveyor, lunarlander (-pad, -full), pusht (-full), or any gymnasium
    id (module:EnvName-v0 too); ENV@crop=LEFT,TOP,RIGHT,BOTTOM sees a window of its picture."""
    method: str = "dcoach"
    """dcoach: keys push the action; hg_dagger: keys take over and drive; dagger: a scripted teacher
    labels every step (--clock lockstep only)."""
    seed: int = 0
    """Seed of the network, the learners and the episodes."""
    hz: float = 20.0
    """Control-loop rate (the paper's 0.05 s steps)."""
    press_reaction: float = 0.35
    """How late a person's key press or button is, in seconds: a D-COACH or BD-COACH correction from
    the page judges the step this long before the one it reaches (a person's reaction of about 0.3 s,
    and the way from the page to the loop; 0: the step it reaches, the paper). Scripted answers
    (`studio teach`) name their step and use --reaction-steps instead."""
    loop_priority: str = "realtime"
    """The control loop's scheduling: 'realtime' puts it under SCHED_FIFO where the OS permits (root,
    CAP_SYS_NICE, or an rtprio limit in /etc/security/limits.conf), so it gets a core the moment it
    wakes, and falls back to normal otherwise (/api/status says which it got); 'normal' never asks. The
    API's event loop, which reads the page's key presses, asks for the same one step below the loop."""
    episode_steps: int | None = None
    """Episode length; None: the task's."""
    sessions_dir: str = "sessions"
    """The folder that receives the session folders."""
    participant: str | None = None
    """Pseudonymous participant id recorded with the session."""
    model: ModelConfig = field(default_factory=ModelConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    dcoach: DCoachConfig = field(default_factory=DCoachConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    record_predictions: bool = True
    """Store the predicted frame of every step in the session folder (for replay)."""
    clock: str = "realtime"
    """realtime: a fixed --hz clock that never waits; lockstep: each step waits for the scripted
    teacher's answer (up to answer_timeout), trains as `studio simulate` does, and evaluates
    every eval_every steps."""
    allow_scripted_teacher: bool = False
    """Send the true state to websocket teachers (never in a session with a human teacher)."""
    answer_timeout: float = 5.0
    """Lockstep: seconds a step waits for a connected teacher's answer before going on without."""
    steps: int | None = None
    """Lockstep: end the session after this many steps (None: run until stopped)."""
    eval_every: int = 500
    """Lockstep: evaluate the policy alone every this many steps."""
    eval_episodes: int = 3
    """Lockstep: episodes per evaluation (simulate's evaluation seeds)."""
    curriculum: CurriculumConfig | None = None
    """Stages: lockstep with each stage's steps (as simulate), real time with names only (the Next stage button)."""

    def __post_init__(self) -> None:
        _check_recall(self.model, self.world_model)
        _check(
            math.isfinite(self.press_reaction) and 0 <= self.press_reaction <= 1,
            f"--press-reaction must be between 0 and 1 second, got {self.press_reaction}",
        )
        if self.curriculum is not None:
            counted = self.curriculum.total_steps
            if self.clock == "lockstep":
                _check(counted is not None, "--stages: a lockstep session needs each stage's steps (NAME:STEPS,...)")
                _check(
                    self.steps in (None, counted),
                    f"--stages: the stages' steps add up to {counted}, --steps is {self.steps}: drop --steps or make it their sum",
                )
            else:
                _check(counted is None, "--stages: a real-time session moves on with the Next stage button; give the names only")
        methods = METHODS if self.clock == "lockstep" else SERVE_METHODS
        _check(
            self.method in methods,
            f"unknown --method {self.method!r} for serve: choose one of {', '.join(methods)} "
            "(DAgger needs a teacher who answers every step: use --clock lockstep with a scripted teacher, or studio simulate)",
        )
        _check(self.clock in CLOCKS, f"unknown --clock {self.clock!r}: choose one of {', '.join(CLOCKS)}")
        _check(
            self.loop_priority in LOOP_PRIORITIES,
            f"unknown --loop-priority {self.loop_priority!r}: choose one of {', '.join(LOOP_PRIORITIES)}",
        )
        _check(0 < self.hz <= 100, f"--hz must be in (0, 100], got {self.hz}")
        _check(self.episode_steps is None or self.episode_steps >= 1, "--episode-steps must be >= 1")
        _check(0 < self.answer_timeout <= 3600, f"--answer-timeout must be in (0, 3600] seconds, got {self.answer_timeout}")
        _check(self.steps is None or self.steps >= 1, f"--steps must be >= 1, got {self.steps}")
        _check(self.eval_every >= 1, f"--eval-every must be >= 1, got {self.eval_every}")
        _check(self.eval_episodes >= 1, f"--eval-episodes must be >= 1, got {self.eval_episodes}")

    def to_dict(self) -> dict:
        return _without_empty_curriculum(dataclasses.asdict(self))

    def simulate_config(self) -> SimulateConfig:
        """The `studio simulate` run a lockstep session performs (one seed, this config's)."""
        staged = self.curriculum is not None and self.curriculum.total_steps is not None
        steps = self.curriculum.total_steps if staged else self.steps or UNLIMITED_STEPS
        return SimulateConfig(
            env=self.env,
            method=self.method,
            steps=steps,
            seeds=(self.seed,),
            curriculum=self.curriculum,
            eval_every=self.eval_every,
            eval_episodes=self.eval_episodes,
            episode_steps=self.episode_steps,
            model=self.model,
            world_model=self.world_model,
            dcoach=self.dcoach,
            imitation=self.imitation,
        )


def serve_config_from_dict(values: dict) -> ServeConfig:
    """The ServeConfig a session recorded in its session.json (``ServeConfig.to_dict()``)."""
    nested = {
        "model": ModelConfig,
        "world_model": WorldModelConfig,
        "dcoach": DCoachConfig,
        "imitation": ImitationConfig,
        "curriculum": CurriculumConfig,
    }
    known = {f.name for f in dataclasses.fields(ServeConfig)}
    if not isinstance(values, dict) or set(values) - known:
        extra = sorted(set(values) - known) if isinstance(values, dict) else values
        raise StudioError(
            f"the recorded config has fields this studio does not know ({extra}); resume it with the studio version that recorded it"
        )
    # a setting the dict leaves out at its old value (LATER_SETTINGS) is that value, not today's default
    values = {k: dict(v) if isinstance(v, dict) else v for k, v in values.items()}
    for (section, name), old in LATER_SETTINGS.items():
        if isinstance(values.get(section), dict):
            values[section].setdefault(name, old)
    try:
        parts = {k: (nested[k](**v) if k in nested and v is not None else v) for k, v in values.items()}
        return ServeConfig(**parts)
    except TypeError as exc:
        raise StudioError(f"the recorded config does not fit this studio ({exc})") from None


SERVE_METHODS = PERSON_METHODS  # what a person can teach in the page (studio.core.methods)
CLOCKS = ("realtime", "lockstep")
LOOP_PRIORITIES = ("realtime", "normal")
UNLIMITED_STEPS = 10**12


def serve_config(env: str = "pendulum", method: str = "dcoach", **values) -> ServeConfig:
    """A ServeConfig with the task's defaults for the learning rules, the network and the world model
    (``model`` and ``world_model`` in ``values`` replace the task's)."""
    defaults = task_defaults(env)
    values = {
        "model": defaults.model,
        "world_model": defaults.world_model,
        "dcoach": defaults.dcoach,
        "imitation": defaults.imitation,
        **values,
    }
    return ServeConfig(env=env, method=method, **values)
