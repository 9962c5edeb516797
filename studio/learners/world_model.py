"""Online temporal feature learning (Algorithm 3): the world model trained on random sequences.

The trainer owns the sequence buffer and the world model's Adam optimiser. Whoever runs it
(`studio simulate` inline, the learner thread in `studio serve`) decides how many iterations
to spend per environment step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from studio.core.config import WorldModelConfig
from studio.learners.buffers import SequenceBuffer
from studio.model import Network


class WorldModelTrainer:
    """Trains the transition model of ``network`` from ``buffer``.

    Args:
        network: the shared network (its world-model parameters are trained).
        config: sequence length, batch, learning rate, loss steps, buffer size.
        rng: samples the sequences.
    """

    def __init__(self, *, network: Network, config: WorldModelConfig, rng: np.random.Generator) -> None:
        self.network = network
        self.config = config
        self.buffer = SequenceBuffer(config.buffer_capacity, network.action_dim, rng=rng)
        self.optimizer = self._new_optimizer()
        self.iterations = 0
        self.last_loss = float("nan")

    def _new_optimizer(self) -> torch.optim.Optimizer:
        # fused: one kernel for all parameters (the per-tensor loop cost ~5 ms of each iteration)
        return torch.optim.Adam(self.network.world_model_parameters(), lr=self.config.learning_rate, fused=True)

    def reinitialise(self, seed: int) -> None:
        """The world model's weights drawn afresh (as a new network's, from torch seed ``seed``) and a
        new optimiser; the stored transitions and the policy stay (``--stage-world-model reset``)."""
        network = self.network
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            fresh = type(network)(network.config, network.action_dim, network.heads)
        with torch.no_grad():
            for weight, new in zip(network.world_model_parameters(), fresh.world_model_parameters()):
                weight.copy_(new)
        self.optimizer = self._new_optimizer()

    @property
    def enabled(self) -> bool:
        """DPL never trains the transition model."""
        return self.network.config.arch != "dpl"

    def ready(self, upto: int | None = None) -> bool:
        stored = min(self.buffer.total if upto is None else upto, self.buffer.capacity)
        return self.enabled and stored >= self.config.min_transitions

    def train(
        self, iterations: int = 1, *, upto: int | None = None, margin: int = 0, between: Callable[[], None] | None = None
    ) -> float | None:
        """Run up to ``iterations`` updates; returns the mean loss, or None if nothing ran.

        ``upto`` and ``margin``: train only on records that stay fixed while another thread
        keeps writing (see ``SequenceBuffer.sample``). ``between``: called after each forward and
        each backward pass, where other work may run without waiting for the whole iteration
        (serve's learner thread learns a waiting correction there); it must leave the world
        model's parameters alone.
        """
        if not self.ready(upto):
            return None
        losses, config = [], self.config
        for _ in range(iterations):
            batch = self.buffer.sample(config.batch_sequences, config.sampled_length, upto=upto, margin=margin)
            if batch is None:
                break
            with self.network.training_precision():
                loss = self.network.world_model_loss(
                    batch.frames, batch.actions, config.loss_steps, config.encoder_grad_steps, config.recall_weight, config.targets
                )
            if between is not None:
                between()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if between is not None:
                between()
            self.optimizer.step()
            losses.append(loss.item())
            self.iterations += 1
        if not losses:
            return None
        self.last_loss = float(np.mean(losses))
        return self.last_loss


class PredictionQuality:
    """The world model's next-frame error on held-out frames, beside two baselines on the same frames.

    ``wm``: the mean squared error of the model's output against its target (Full and DPL: the next
    frame; M-less: the current frame, which its autoencoder reconstructs); ``copy``: the next frame
    predicted as the current one ("nothing moves"); ``mean``: the next frame predicted as the
    per-pixel mean of all the next frames seen. A world model that has learned the dynamics beats
    the copy.
    """

    def __init__(self, reconstructs: bool = False) -> None:
        self.reconstructs = reconstructs
        self.count = 0
        self._wm = self._copy = 0.0
        self._sum: np.ndarray | None = None
        self._squares: np.ndarray | None = None

    def add(self, frame: np.ndarray, predicted: np.ndarray, next_frame: np.ndarray) -> None:
        next_frame = np.asarray(next_frame, np.float64)
        target = np.asarray(frame, np.float64) if self.reconstructs else next_frame
        self._wm += float(np.mean((np.asarray(predicted, np.float64) - target) ** 2))
        self._copy += float(np.mean((np.asarray(frame, np.float64) - next_frame) ** 2))
        if self._sum is None:
            self._sum, self._squares = np.zeros_like(next_frame), np.zeros_like(next_frame)
        self._sum += next_frame
        self._squares += next_frame**2
        self.count += 1

    def losses(self) -> dict:
        """``wm_eval_loss``, ``copy_eval_loss`` and ``mean_eval_loss`` (None before any frame)."""
        if not self.count:
            return {"wm_eval_loss": None, "copy_eval_loss": None, "mean_eval_loss": None}
        mean = self._sum / self.count
        return {
            "wm_eval_loss": self._wm / self.count,
            "copy_eval_loss": self._copy / self.count,
            "mean_eval_loss": float(np.mean(np.maximum(self._squares / self.count - mean**2, 0.0))),
        }
