"""The network of docs/method.md: a world model that learns temporal features from frames,
and a policy head that reads its state representation.

    o_t --Encoder--> z_t (256) ----------------------------+
                       |                                   |
                     FC2 tanh (256) --+                    v
    a_t --FC1 tanh (256)--------------+--> LSTMCell(150) -> h_t
                                                           |
    s_t = FC3 tanh([h_{t-1}, z_t]) (1000) --> Policy --> a_t        (what the policy acts on)
    p_t = Dec(FC4 tanh(FC3([h_t, z_t])))  --> predicted o_{t+1}      (what the world model learns)

``wm_target="frame"`` (the default) is the paper's network: p_t = Dec(...) through a sigmoid.
``wm_target="delta"`` makes the decoder output the change: p_t = o_t + Dec(...).
``wm_target="warp"`` moves the current frame's pixels by a predicted flow and adds a change.
``wm_target="motion"`` moves the current frame as a whole by a predicted affine motion (a camera
that moves with the agent, as car racing's does).

``encoder="keypoints"`` adds to z_t 16 keypoints, the (x, y) where learned feature maps peak.

``arch="mless"`` drops the recurrence: s_t = FC3(z_t) and the decoder reconstructs o_t.
``arch="dpl"`` keeps the Full network but never trains the transition model; the policy's loss
then trains encoder, LSTM and FC3 (see ``Network.policy_parameters``).
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from studio.core.config import PRECISIONS, ModelConfig

ENCODING = 4 * 8 * 8  # C3's 4 channels at 8x8
ENCODE_CHUNK = 48  # frames per encoder call where no gradient is kept


def bf16_is_fast() -> bool:
    """Whether this CPU has native bfloat16 arithmetic (AVX512-BF16 or AMX), where autocast to
    bfloat16 speeds up training; elsewhere bfloat16 is emulated and slower than float32."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes
        return False


def resolve_precision(precision: str) -> str:
    """'auto' -> 'bf16' where the CPU computes it natively, else 'fp32'."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if bf16_is_fast() else "fp32"
    return precision


def training_precision(precision: str):
    """The context the training passes run in: bfloat16 autocast (matrix products and convolutions
    in bfloat16, reductions and the loss in float32) or plain float32."""
    if resolve_precision(precision) == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


class FloatSigmoid(nn.Module):
    """A sigmoid computed in float32 even under bfloat16 autocast, so the predicted frame keeps
    float32 resolution (bfloat16 steps are 0.004 near 1, coarser than the model's errors)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(x.float())


class LSTMState(NamedTuple):
    h: torch.Tensor  # (B, lstm_units)
    c: torch.Tensor  # (B, lstm_units)


class Encoder(nn.Module):
    """(B, 64, 64) in [0, 1] -> (B, 256): C1 16, C2 8 (ReLU + LayerNorm), C3 4 (sigmoid)."""

    units = ENCODING

    def __init__(self) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(1, 16, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.LayerNorm([16, 32, 32]),
            nn.Conv2d(16, 8, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.LayerNorm([8, 16, 16]),
            nn.Conv2d(8, 4, 3, stride=2, padding=1),
            nn.Sigmoid(),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs.unsqueeze(1)).flatten(1)

    def code_and_maps(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The code (B, 256) and C2's maps (B, 8, 16, 16) it was computed from."""
        c2 = self.layers[:6](obs.unsqueeze(1))
        return self.layers[6:](c2).flatten(1), c2


class KeypointEncoder(nn.Module):
    """(B, 64, 64) -> (B, 256 + 2K): the paper's code (``Encoder``) and K keypoints beside it.

    Each keypoint is one feature map, a 3x3 convolution over C2's 16x16 maps, turned into a
    distribution over its cells by a softmax (sharpened by a learned temperature) and read as the
    expected (x, y) in [-1, 1]: where that feature is strongest (a spatial soft-argmax, as in deep
    spatial autoencoders). The code's three stride-2 convolutions blur a few-pixel object into a
    cell of an 8x8 map; the soft-argmax keeps its position to a fraction of a cell.
    """

    KEYPOINTS = 16

    def __init__(self) -> None:
        super().__init__()
        self.code = Encoder()
        self.points = nn.Conv2d(8, self.KEYPOINTS, 3, padding=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        self.units = ENCODING + 2 * self.KEYPOINTS

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        code, c2 = self.code.code_and_maps(obs)
        maps = self.points(c2).float()
        batch, keypoints, rows, cols = maps.shape
        weights = torch.softmax(maps.flatten(2) * self.log_temperature.exp(), dim=2).view(batch, keypoints, rows, cols)
        xs = torch.linspace(-1.0, 1.0, cols, dtype=weights.dtype)
        ys = torch.linspace(-1.0, 1.0, rows, dtype=weights.dtype)
        x = (weights.sum(dim=2) * xs).sum(dim=2)
        y = (weights.sum(dim=3) * ys).sum(dim=2)
        return torch.cat([code.to(x.dtype), x, y], dim=1)


def make_encoder(name: str) -> nn.Module:
    """The encoder ``ModelConfig.encoder`` names; its ``units`` are the encoding's size."""
    return KeypointEncoder() if name == "keypoints" else Encoder()


class FloatTanh(nn.Module):
    """A tanh computed in float32 even under bfloat16 autocast (see ``FloatSigmoid``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(x.float())


class Decoder(nn.Module):
    """(B, state_units) -> (B, 64, 64): FC4 256 tanh, DC1 8, DC2 16 (ReLU + LayerNorm), DC3.

    ``target="frame"``: DC3 gives one channel through a sigmoid, the frame itself (the paper).
    ``target="delta"``: DC3's one channel through a tanh is the change from the current frame, which
    is added to it, so the decoder only has to learn what moves. (A DC3 started at zero would predict
    "nothing moves" from the first step, but its zero weights pass no gradient back and the model stays
    at the copy: measured in docs/history/world-model-target.md. It starts Glorot-initialised like the rest.)
    ``target="warp"``: DC3 gives three channels: where each pixel of the next frame comes from in the
    current one (a displacement of up to ``MAX_FLOW`` pixels, sampled bilinearly), plus a change added
    after the move. Moving picture detail then needs no room in the 256-unit code: the code has to
    carry the motion, which is what the policy needs to know too.
    """

    MAX_FLOW = 4.0  # pixels of the 64x64 frame

    def __init__(self, state_units: int, target: str = "frame") -> None:
        super().__init__()
        self.target = target
        channels = 3 if target == "warp" else 1
        self.fc = nn.Sequential(nn.Linear(state_units, ENCODING), nn.Tanh())
        self.layers = nn.Sequential(
            nn.ConvTranspose2d(4, 8, 3, stride=2, padding=1, output_padding=1),
            nn.ReLU(),
            nn.LayerNorm([8, 16, 16]),
            nn.ConvTranspose2d(8, 16, 3, stride=2, padding=1, output_padding=1),
            nn.ReLU(),
            nn.LayerNorm([16, 32, 32]),
            nn.ConvTranspose2d(16, channels, 3, stride=2, padding=1, output_padding=1),
            FloatSigmoid() if target == "frame" else FloatTanh(),
        )

    def forward(self, state: torch.Tensor, current: torch.Tensor | None = None) -> torch.Tensor:
        """The predicted frame; ``current`` (B, 64, 64), the frame the change is made to, is needed
        for the ``delta`` and ``warp`` targets."""
        out = self.layers(self.fc(state).view(-1, 4, 8, 8))
        if self.target == "frame":
            return out.squeeze(1)
        if current is None:
            raise ValueError(f"a {self.target} decoder needs the current frame")
        current = current.float()
        if self.target == "delta":
            return current + out.squeeze(1)
        side = current.shape[-1]
        base = torch.linspace(-1.0, 1.0, side, dtype=torch.float32)
        grid = torch.stack(torch.meshgrid(base, base, indexing="xy"), dim=-1)  # (64, 64, 2): x, y
        flow = out[:, :2].permute(0, 2, 3, 1) * (2.0 * self.MAX_FLOW / (side - 1))
        moved = nn.functional.grid_sample(current.unsqueeze(1), grid + flow, mode="bilinear", padding_mode="border", align_corners=True)
        return moved.squeeze(1) + out[:, 2]


class MotionDecoder(nn.Module):
    """(B, state_units) and the current frame (B, 64, 64) -> the next frame: the current one moved
    as a whole by an affine motion read from the state (FC4 256 tanh, then 6 numbers: rotation,
    scale, shear and shift), sampled bilinearly.

    A camera that moves with the agent sees the world slide under it: in car racing the next frame is
    the current one shifted and turned by the car's own motion, a fraction of a pixel a step, plus a
    strip of new road at the top. The frame and change decoders must redraw low-contrast textures
    through a 256-unit code to get that right, and end above "nothing moves"; this one only has to
    know the car's speed and turn, which is what the policy needs to know too. A learned per-pixel
    share (``moving``, started near 1) says where the picture moves at all: the occluded half of
    car racing's frame never does.

    It starts at (nearly) no motion, so its first predictions are the copy baseline's.
    """

    MAX_MOTION = 0.25  # the largest change of each affine entry: shifts up to 8 px, turns up to about 14 degrees

    def __init__(self, state_units: int) -> None:
        super().__init__()
        self.target = "motion"
        self.fc = nn.Sequential(nn.Linear(state_units, ENCODING), nn.Tanh(), nn.Linear(ENCODING, 6))
        self.moving = nn.Parameter(torch.full((64, 64), 4.0))  # logits: sigmoid(4) = 0.98 of each pixel moves
        self.register_buffer("identity", torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), persistent=False)

    def start_still(self) -> None:
        """Shrink the motion layer's Glorot weights 1000x (after the network's initialisation), so
        that the first motions are near zero but every weight still passes a gradient back."""
        with torch.no_grad():
            self.fc[-1].weight.mul_(0.001)
            self.fc[-1].bias.zero_()

    def forward(self, state: torch.Tensor, current: torch.Tensor | None = None) -> torch.Tensor:
        if current is None:
            raise ValueError("a motion decoder needs the current frame")
        current = current.float()
        offset = self.MAX_MOTION * torch.tanh(self.fc(state).float())
        with torch.autocast("cpu", enabled=False):  # sampling positions need float32's resolution
            theta = self.identity + offset.view(-1, 2, 3)
            grid = nn.functional.affine_grid(theta, [current.shape[0], 1, *current.shape[1:]], align_corners=True)
            moved = nn.functional.grid_sample(
                current.unsqueeze(1), grid, mode="bilinear", padding_mode="border", align_corners=True
            ).squeeze(1)
            return current + torch.sigmoid(self.moving) * (moved - current)


# A head started at a held value outputs at most this far from 0: at 0.95 the tanh's slope is still
# 0.1, and the start is within the simulated teacher's dead band (0.1) of an end at +-1
START_LIMIT = 0.95


class PolicyHead(nn.Module):
    """(B, state_units) -> (B, action_dim) in [-1, 1]: LayerNorm, FC5 ReLU, FC6 ReLU, FC7 tanh."""

    def __init__(self, state_units: int, hidden: int, action_dim: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.LayerNorm(state_units),
            nn.Linear(state_units, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, action_dim),
            nn.Tanh(),
        )

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.layers(state)

    @torch.no_grad()
    def start_at(self, values) -> None:
        """Output ``values`` (one per action dim) whatever the state: FC7's weights zero, its bias
        atanh of each value, kept within +-START_LIMIT so that the tanh still has a gradient."""
        last = self.layers[-2]
        last.weight.zero_()
        limited = torch.as_tensor(values, dtype=last.bias.dtype).clamp(-START_LIMIT, START_LIMIT)
        last.bias.copy_(torch.atanh(limited))

    def preactivation(self, state: torch.Tensor) -> torch.Tensor:
        """FC7's output before the tanh: atanh of the action."""
        return self.layers[:-1](state)

    @torch.no_grad()
    def sgd_step(self, state: torch.Tensor, target: torch.Tensor, lr: float, *, preactivation: bool = False) -> float:
        """One plain SGD step on 0.5 * MSE(head(state), target), or on FC7's pre-tanh output with
        ``preactivation``; returns the loss before the step.

        The same step as autograd and ``torch.optim.SGD`` (no momentum, no weight decay) to float
        rounding, in fewer passes over the two 1000 x 1000 weights: their gradients are never
        materialised, each is added into its weight by one in-place ``addmm_`` once every
        gradient that reads the old weight is done. On one core at batch 8 that is 1.6-1.9x
        faster than autograd, at batch 1 about 4x (the update is bound by memory, not arithmetic).
        ``state`` carries no gradient (it comes from the world model under ``no_grad``).
        """
        norm, fc5, _, fc6, _, fc7, _ = self.layers
        mean = state.mean(1, keepdim=True)
        inv_std = torch.rsqrt(state.var(1, unbiased=False, keepdim=True) + norm.eps)
        normed = (state - mean) * inv_std
        x5 = torch.addcmul(norm.bias, normed, norm.weight)
        x6 = torch.relu(nn.functional.linear(x5, fc5.weight, fc5.bias))
        x7 = torch.relu(nn.functional.linear(x6, fc6.weight, fc6.bias))
        z7 = nn.functional.linear(x7, fc7.weight, fc7.bias)
        out = z7 if preactivation else torch.tanh(z7)
        error = out - target
        count = error.numel()
        loss = 0.5 * float((error * error).sum()) / count
        g7 = error / count if preactivation else error * (1.0 - out * out) / count  # dL/dz7
        g6 = (g7 @ fc7.weight) * (x7 > 0)  # dL/dz6
        g5 = (g6 @ fc6.weight) * (x6 > 0)  # dL/dz5
        g_norm = g5 @ fc5.weight  # dL/dx5, for the LayerNorm's scale and shift
        norm.weight.sub_((g_norm * normed).sum(0), alpha=lr)
        norm.bias.sub_(g_norm.sum(0), alpha=lr)
        for layer, grad, inputs in ((fc5, g5, x5), (fc6, g6, x6), (fc7, g7, x7)):
            layer.weight.addmm_(grad.t(), inputs, alpha=-lr)
            layer.bias.sub_(grad.sum(0), alpha=lr)
        return loss


class StagedPolicy(nn.Module):
    """One PolicyHead per stage (studio.envs.stages), each over the action dims its stage teaches:
    (B, state_units) -> (B, action_dim), each dim from the head that teaches it, 0 where none does.
    Which heads learn, and which dims are held, the learner and the control loop decide.

    Args:
        heads: the dims of each head, in stage order (no dim in two heads).
    """

    def __init__(self, state_units: int, hidden: int, action_dim: int, heads: tuple[tuple[int, ...], ...]) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.dims = tuple(tuple(int(d) for d in dims) for dims in heads)
        self.heads = nn.ModuleList(PolicyHead(state_units, hidden, len(dims)) for dims in self.dims)

    def _compose(self, outputs: list[torch.Tensor]) -> torch.Tensor:
        action = outputs[0].new_zeros(outputs[0].shape[0], self.action_dim)
        for dims, out in zip(self.dims, outputs):
            action[:, list(dims)] = out
        return action

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self._compose([head(state) for head in self.heads])

    def preactivation(self, state: torch.Tensor) -> torch.Tensor:
        return self._compose([head.preactivation(state) for head in self.heads])


def _reference_init(module: nn.Module) -> None:
    """TensorFlow 1's defaults, which the paper's hyperparameters were tuned with: Glorot-uniform
    weights, zero biases, LSTM forget-gate bias 1. (PyTorch's defaults give the 1000-unit policy
    layers about half the scale, and plain SGD at lr 0.003 then learns much more slowly.)"""
    if isinstance(module, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.xavier_uniform_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LSTMCell):
        for weight in (module.weight_ih, module.weight_hh):
            for gate in weight.chunk(4, dim=0):  # i, f, g, o: one Glorot matrix per gate
                nn.init.xavier_uniform_(gate)
        nn.init.zeros_(module.bias_ih)
        nn.init.zeros_(module.bias_hh)
        with torch.no_grad():
            hidden = module.hidden_size
            module.bias_ih[hidden : 2 * hidden] = 1.0


class Network(nn.Module):
    """World model and policy in one module (so one state_dict is one snapshot).

    Args:
        config: the architecture.
        action_dim: action dimensions (normalised to [-1, 1]).
        heads: with stages, the dims of each stage's policy head (``StagedPolicy``); None: one
            head over every dim (``PolicyHead``, state_dict keys ``policy.layers.*``).
        head_starts: with stages, per head the values it starts at (``PolicyHead.start_at``), or None
            for the reference initialisation (``Curriculum.head_starts``); None: every head's is.
    """

    heads: tuple[tuple[int, ...], ...] | None = None  # (a class default: networks pickled before stages lack it)

    def __init__(
        self,
        config: ModelConfig,
        action_dim: int,
        heads: tuple[tuple[int, ...], ...] | None = None,
        head_starts: tuple[tuple[float, ...] | None, ...] | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.action_dim = action_dim
        self.recurrent = config.arch != "mless"
        self.encoder = make_encoder(config.encoder)
        self.encoding = self.encoder.units
        if self.recurrent:
            self.fc_action = nn.Sequential(nn.Linear(action_dim, 256), nn.Tanh())  # FC1
            self.fc_obs = nn.Sequential(nn.Linear(self.encoding, 256), nn.Tanh())  # FC2
            self.lstm = nn.LSTMCell(512, config.lstm_units)
            self.fc_state = nn.Sequential(nn.Linear(config.lstm_units + self.encoding, config.state_units), nn.Tanh())  # FC3
        else:
            self.fc_state = nn.Sequential(nn.Linear(self.encoding, config.state_units), nn.Tanh())
        self.predicts_change = self.recurrent and config.wm_target != "frame"  # M-less reconstructs o_t
        if self.predicts_change and config.wm_target == "motion":
            self.decoder = MotionDecoder(config.state_units)
        else:
            self.decoder = Decoder(config.state_units, config.wm_target if self.predicts_change else "frame")
        self.recall_steps = config.recall_steps if self.recurrent else 0
        if self.recall_steps:  # the frame recall_steps before the current one, from the same state
            self.recall = Decoder(config.state_units, "frame")
        self.heads = heads
        if heads is None:
            self.policy = PolicyHead(config.state_units, config.policy_units, action_dim)
        else:
            self.policy = StagedPolicy(config.state_units, config.policy_units, action_dim, heads)
        self.apply(_reference_init)
        if head_starts is not None:
            if heads is None or len(head_starts) != len(heads):
                raise ValueError("head_starts needs one entry per stage head")
            for head, start in zip(self.policy.heads, head_starts):
                if start is not None:
                    head.start_at(start)
        if isinstance(self.decoder, MotionDecoder):
            self.decoder.start_still()

    # -- parameter groups ------------------------------------------------------------------
    def world_model_parameters(self) -> list[nn.Parameter]:
        """What the world-model loss trains (everything but the policy head)."""
        return [p for name, p in self.named_parameters() if not name.startswith("policy.")]

    def policy_parameters(self, heads: tuple[int, ...] | None = None) -> list[nn.Parameter]:
        """What the policy loss trains: the head, plus encoder/LSTM/FC3 for DPL. ``heads``: with
        stages, the stage heads that learn (None: all)."""
        policy = self.policy.parameters() if heads is None else (p for k in heads for p in self.policy.heads[k].parameters())
        if self.config.arch == "dpl":
            return [p for name, p in self.named_parameters() if not name.startswith(("decoder.", "policy."))] + list(policy)
        return list(policy)

    def training_precision(self):
        """The context a training pass runs in (``ModelConfig.precision``)."""
        return training_precision(self.config.precision)

    @property
    def policy_reaches_world_model(self) -> bool:
        return self.config.arch == "dpl"

    # -- one step (the actor's path) -------------------------------------------------------
    def initial_state(self, batch: int = 1) -> LSTMState:
        zeros = torch.zeros(batch, self.config.lstm_units)
        return LSTMState(zeros, zeros.clone())

    def represent(self, z: torch.Tensor, h: torch.Tensor | None) -> torch.Tensor:
        """State representation FC3([h, z]) (FC3(z) without recurrence)."""
        if not self.recurrent:
            return self.fc_state(z)
        return self.fc_state(torch.cat([h, z], dim=1))

    def advance(self, z: torch.Tensor, action: torch.Tensor, state: LSTMState) -> LSTMState:
        """h_t = LSTM(FC1(a_t), FC2(z_t), h_{t-1})."""
        if not self.recurrent:
            return state
        h, c = self.lstm(torch.cat([self._action_input(action), self.fc_obs(z)], dim=1), state)
        return LSTMState(h, c)

    def _action_input(self, actions: torch.Tensor) -> torch.Tensor:
        """FC1(a), or FC1(0) where the config leaves the executed actions out of the LSTM."""
        return self.fc_action(actions if self.config.lstm_actions else torch.zeros_like(actions))

    def predict_frame(self, z: torch.Tensor, state: LSTMState, frame: torch.Tensor) -> torch.Tensor:
        """The world model's output for this step: the next frame (Full) or this frame (M-less).

        Args:
            z: (B, 256) the encoding of ``frame``. state: after advancing with this step's action.
            frame: (B, 64, 64) the current frame (what a delta decoder adds its change to).
        """
        return self.decoder(self.represent(z, state.h), frame)

    # -- sequences (training) --------------------------------------------------------------
    def _hidden_sequence(self, z: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, LSTMState]:
        """The LSTM from a zero state over T steps in one fused call (the input projections of all
        steps as one matrix product), with the LSTMCell's own weights: the same numbers as T cell
        steps, in about half the time.

        Args:
            z: (B, T, 256) encodings. actions: (B, T, A).

        Returns:
            h after each step (B, T, lstm_units) and the state after the last.
        """
        inputs = torch.cat([self._action_input(actions), self.fc_obs(z)], dim=2)
        cell = self.lstm
        zeros = torch.zeros(1, z.shape[0], cell.hidden_size, dtype=inputs.dtype)
        weights = (cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh)
        # torch.lstm(input, (h0, c0), weights, has_biases, num_layers, dropout, train, bidirectional, batch_first)
        hs, h, c = torch.lstm(inputs, (zeros, zeros), weights, True, 1, 0.0, self.training, False, True)
        return hs, LSTMState(h[0], c[0])

    def _unroll(self, z: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor) -> LSTMState:
        """The LSTM state after a history whose first steps may be padding (``valid`` 0), through
        which the state stays zero as before an episode starts. Padding only ever leads a history
        (``History``), so a row with k real steps is the LSTM over its last k steps: rows are
        grouped by k, one fused call each.

        Args:
            z: (B, T, 256) encodings. actions: (B, T, A). valid: (B, T) 0 for front padding.
        """
        real = valid.sum(dim=1).round().long()
        expected = (torch.arange(z.shape[1]) >= z.shape[1] - real[:, None]).to(valid.dtype)
        if not torch.equal(valid, expected):
            raise ValueError("valid must mark a run of padding at the front of each history, then real steps")
        state = self.initial_state(z.shape[0])
        h, c = state.h.to(z.dtype), state.c.to(z.dtype)
        for k in torch.unique(real).tolist():
            if k == 0:
                continue
            rows = torch.nonzero(real == k).flatten()
            _, last = self._hidden_sequence(z[rows, -k:], actions[rows, -k:])
            h, c = h.index_copy(0, rows, last.h.to(h.dtype)), c.index_copy(0, rows, last.c.to(c.dtype))
        return LSTMState(h, c)

    def _encode_sequence(self, frames: torch.Tensor, chunk: int | None = None) -> torch.Tensor:
        """(B, T, 64, 64) -> (B, T, 256); ``chunk``: at most this many frames per encoder call."""
        batch, steps = frames.shape[:2]
        flat = frames.reshape(batch * steps, *frames.shape[2:])
        z = self.encoder(flat) if chunk is None else torch.cat([self.encoder(part) for part in flat.split(chunk)])
        return z.view(batch, steps, z.shape[-1])

    def _encode_truncated(self, frames: torch.Tensor, grad_steps: int) -> torch.Tensor:
        """``_encode_sequence``, with the encoder's gradient kept for the last ``grad_steps`` frames
        only (0: all). The encoder's backward pass is most of an iteration's cost, and in a last-step
        loss the latest frames carry most of its gradient (benchmarks/wm_throughput.py)."""
        steps = frames.shape[1]
        if grad_steps <= 0 or grad_steps >= steps or not torch.is_grad_enabled():
            return self._encode_sequence(frames)
        early_steps = steps - grad_steps
        with torch.no_grad():  # in chunks whose activations stay in the CPU's cache (about 20 % faster here)
            early = self._encode_sequence(frames[:, :early_steps], chunk=ENCODE_CHUNK)
        return torch.cat([early, self._encode_sequence(frames[:, early_steps:])], dim=1)

    def world_model_loss(
        self,
        frames: torch.Tensor,
        actions: torch.Tensor,
        loss_steps: str = "last",
        encoder_grad_steps: int = 0,
        recall_weight: float = 1.0,
        targets: int = 1,
    ) -> torch.Tensor:
        """MSE of the predicted next frames, plus (with ``recall_steps``) ``recall_weight`` times the
        MSE of the frame recalled at each supervised step.

        Args:
            frames: (B, T+1, 64, 64) o_0..o_T from one episode. actions: (B, T, A) a_0..a_{T-1}.
            loss_steps: 'last' (predict the last ``targets`` frames) or 'all' (predict o_1..o_T).
            encoder_grad_steps: with 'last', the encoder learns from the encodings of the last this
                many frames only; the earlier ones are encoded without a gradient (0: from all).
                Everything after the encoder still learns from the whole sequence.
            recall_weight: the recall term's weight beside the next frame's (``recall_steps`` > 0).
            targets: with 'last', predict o_{T-targets+1}..o_T, each from the LSTM's state over every
                step before it, so that one encoded sequence supervises several steps (1: o_T only,
                the paper's loss). The memoryless autoencoder reconstructs the last ``targets`` frames.
        """
        steps = frames.shape[1] - 1
        if loss_steps == "last" and not 1 <= targets <= steps:
            raise ValueError(f"targets must be between 1 and the sequence's {steps} steps, got {targets}")
        if not self.recurrent:  # memoryless autoencoder: reconstruct the frames themselves
            target = frames[:, -targets:] if loss_steps == "last" else frames
            target = target.reshape(-1, *frames.shape[2:])
            return torch.mean((self.decoder(self.fc_state(self.encoder(target))) - target) ** 2)
        z = self._encode_truncated(frames[:, :-1], encoder_grad_steps if loss_steps == "last" else 0)
        hs, _ = self._hidden_sequence(z, actions)
        supervised = targets if loss_steps == "last" else steps  # the last this many steps predict their next frame
        s = self.represent(z[:, -supervised:].reshape(-1, z.shape[-1]), hs[:, -supervised:].reshape(-1, hs.shape[2]))
        current = frames[:, -supervised - 1 : -1].reshape(-1, *frames.shape[2:])
        target = frames[:, -supervised:].reshape(-1, *frames.shape[2:])
        loss = torch.mean((self.decoder(s, current) - target) ** 2)
        if getattr(self, "recall_steps", 0):  # the frame recall_steps before each supervised step's current one
            recalled = targets if loss_steps == "last" else 1
            if steps < recalled + self.recall_steps:
                raise ValueError(
                    f"recalling {self.recall_steps} steps back at the last {recalled} steps needs sequences "
                    f"longer than that (at least {recalled + self.recall_steps} steps, got {steps})"
                )
            states = s.view(frames.shape[0], supervised, -1)[:, -recalled:].reshape(-1, s.shape[1])
            remembered = frames[:, steps - recalled - self.recall_steps : steps - self.recall_steps]
            loss = loss + recall_weight * torch.mean((self.recall(states) - remembered.reshape(-1, *frames.shape[2:])) ** 2)
        return loss

    def window_state(self, frames: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, LSTMState]:
        """Encode a raw history and run the LSTM over it from a zero state.

        Args:
            frames: (B, T+1, 64, 64) the last T frames and the current one. actions: (B, T, A).
            valid: (B, T) which history steps are real (0 = before the episode started).

        Returns:
            z of the current frame (B, 256) and the LSTM state after the T history steps.
        """
        batch = frames.shape[0]
        if not self.recurrent:
            return self.encoder(frames[:, -1]), self.initial_state(batch)
        z = self._encode_sequence(frames)
        if actions.shape[1] == 0:
            return z[:, -1], self.initial_state(batch)
        return z[:, -1], self._unroll(z[:, :-1], actions, valid)

    def policy_state(self, frames: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Recompute s_T = FC3([h_{T-1}, z_T]) from a stored raw history, with today's weights
        (shapes as in ``window_state``)."""
        z, state = self.window_state(frames, actions, valid)
        return self.represent(z, state.h)


class Actor:
    """The one-step path the control loop runs: batch 1, no gradients.

    Call ``reset()`` at every episode start, ``act(obs)`` for the agent's action, then
    ``commit(executed_action)`` to advance the LSTM with what was really executed.

    Args:
        network: the network to act with (read at every call, so weight updates apply at once).
        memory: 'episode': one LSTMCell step per control step, the state carried from the episode
            start (the paper's run-time path). 'window': the state recomputed each step from a zero
            state over the last ``window`` steps, exactly as the world model is trained and as
            replayed corrections are seen.
        window: tau, for ``memory='window'``.
    """

    def __init__(self, network: Network, *, memory: str = "episode", window: int = 10) -> None:
        if memory not in ("episode", "window"):
            raise ValueError(f"memory must be 'episode' or 'window', got {memory!r}")
        self.network = network
        self.memory = memory
        self.window = window
        self.reset()

    def reset(self) -> None:
        self.state = self.network.initial_state(1)
        self._z: torch.Tensor | None = None
        self._frame: torch.Tensor | None = None
        self._frames: list[torch.Tensor] = []
        self._actions: list[torch.Tensor] = []

    @torch.inference_mode()
    def act(self, obs) -> np.ndarray:
        """obs (64, 64) float in [0, 1] -> the agent's action (A,) in [-1, 1] as numpy."""
        frame = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
        self._frame = frame
        if self.memory == "episode":
            self._z = self.network.encoder(frame)
        else:
            self._frames = (self._frames + [frame])[-(self.window + 1) :]
            history = len(self._actions)
            frames = torch.cat(self._frames).unsqueeze(0)
            actions = torch.cat(self._actions).unsqueeze(0) if history else torch.zeros(1, 0, self.network.action_dim)
            self._z, self.state = self.network.window_state(frames, actions, torch.ones(1, history))
        s = self.network.represent(self._z, self.state.h)
        return self.network.policy(s)[0].numpy().copy()

    @torch.inference_mode()
    def commit(self, action, *, predict: bool = False):
        """Advance h with the executed action; return the predicted next frame (64, 64) if asked."""
        a = torch.as_tensor(action, dtype=torch.float32).reshape(1, -1)
        if self.memory == "window":
            self._actions = (self._actions + [a])[-self.window :]
        if self.memory == "episode" or predict:
            self.state = self.network.advance(self._z, a, self.state)
        if predict:
            return self.network.predict_frame(self._z, self.state, self._frame)[0].numpy().copy()
        return None
