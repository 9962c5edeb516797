"""Online temporal feature learning (Algorithm 3): the world model trained on random sequences.

The trainer owns the sequence buffer and the world model's Adam optimiser. Whoever runs it
(`studio simulate` inline, the learner thread in `studio serve`) decides how many iterations
to spend per environment step.
"""

from __future__ import annotations

import numpy as np
import torch

from studio.buffers import SequenceBuffer
from studio.config import WorldModelConfig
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
        # fused: one kernel for all parameters (the per-tensor loop cost ~5 ms of each iteration)
        self.optimizer = torch.optim.Adam(network.world_model_parameters(), lr=config.learning_rate, fused=True)
        self.iterations = 0
        self.last_loss = float("nan")

    @property
    def enabled(self) -> bool:
        """DPL never trains the transition model."""
        return self.network.config.arch != "dpl"

    def ready(self, upto: int | None = None) -> bool:
        stored = min(self.buffer.total if upto is None else upto, self.buffer.capacity)
        return self.enabled and stored >= self.config.min_transitions

    def train(self, iterations: int = 1, *, upto: int | None = None, margin: int = 0) -> float | None:
        """Run up to ``iterations`` updates; returns the mean loss, or None if nothing ran.

        ``upto`` and ``margin``: train only on records that stay fixed while another thread
        keeps writing (see ``SequenceBuffer.sample``).
        """
        if not self.ready(upto):
            return None
        losses = []
        for _ in range(iterations):
            batch = self.buffer.sample(self.config.batch_sequences, self.config.sequence_length, upto=upto, margin=margin)
            if batch is None:
                break
            with self.network.training_precision():
                loss = self.network.world_model_loss(batch.frames, batch.actions, self.config.loss_steps)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
            self.iterations += 1
        if not losses:
            return None
        self.last_loss = float(np.mean(losses))
        return self.last_loss
