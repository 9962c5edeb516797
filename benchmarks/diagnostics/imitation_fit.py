"""How well can HG-DAgger's policy fit its own dataset on the pendulum? A diagnostic for issue 3.

    python benchmarks/diagnostics/imitation_fit.py [--steps 2400] [--dump runs/hg_fit.pt] [--reuse]

Trains HG-DAgger on the pendulum for --steps (seed 0, the task defaults), keeping the true state
(theta, theta_dot) of every labelled sample, and saves the network and the dataset D to --dump
(--reuse loads an earlier dump instead). Then it fits the labels of D, split 80/20, with:

- an MLP on the true state: can the labels be learned at all?
- a fresh policy head on the world model's features, with several optimisers: what each reaches
  after 100 / 500 / all iterations (train and test MSE, share of saturated outputs);
- linear probes of theta_dot and its sign from the features: how much velocity they carry.

Prints a table; records nothing (the figures go into docs/history/ by hand).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]

PROBES = (  # name, optimiser, learning rate, iterations, batch
    ("sgd 0.003, batch 8 (default)", torch.optim.SGD, 0.003, 500, 8),
    ("sgd 0.01, batch 32", torch.optim.SGD, 0.01, 2000, 32),
    ("sgd 0.03, batch 32", torch.optim.SGD, 0.03, 2000, 32),
    ("adam 1e-4, batch 32", torch.optim.Adam, 1e-4, 2000, 32),
    ("adam 1e-5, batch 32", torch.optim.Adam, 1e-5, 2000, 32),
)


def collect(steps: int) -> dict:
    from studio.core.config import SimulateConfig, task_defaults
    from studio.learners.hg_dagger import HGDAgger
    from studio.runs import simulate
    from studio.teachers.simulated import SimulatedTeacher

    defaults = task_defaults("pendulum")
    config = SimulateConfig(
        env="pendulum",
        method="hg_dagger",
        steps=steps,
        seeds=(0,),
        teacher=defaults.teacher,
        dcoach=defaults.dcoach,
        imitation=defaults.imitation,
        eval_every=10**9,
    )
    seen, states, learners = {}, {}, []
    correct, init = SimulatedTeacher.correct, HGDAgger.__init__

    def correct_and_remember(self, env, agent_action, t):
        seen["state"] = np.array(env.unwrapped.state, np.float32)
        return correct(self, env, agent_action, t)

    def init_and_watch(self, **kwargs):
        init(self, **kwargs)
        learners.append(self)
        add = self.buffer.add

        def add_with_state(*args):
            index = add(*args)
            states[index] = seen["state"]
            return index

        self.buffer.add = add_with_state

    SimulatedTeacher.correct, HGDAgger.__init__ = correct_and_remember, init_and_watch
    try:
        simulate.run_seed(config, 0)
    finally:
        SimulatedTeacher.correct, HGDAgger.__init__ = correct, init
    learner = learners[0]
    n = len(learner.buffer)
    return {
        "net": learner.network.state_dict(),
        "frames": learner.buffer.frames[:n].copy(),
        "actions": learner.buffer.actions[:n].copy(),
        "valid": learner.buffer.valid[:n].copy(),
        "targets": learner.buffer.targets[:n].copy(),
        "states": np.stack([states[i] for i in range(n)]),
    }


def mse(model, x, y) -> float:
    with torch.no_grad():
        return float(((model(x) - y) ** 2).mean())


def fit(model, optimiser, x, y, train, iterations: int, batch: int, generator):
    """Mini-batch steps on 0.5 * MSE; yields the iteration count at 100, 500 and the end."""
    for iteration in range(1, iterations + 1):
        index = train[torch.randint(len(train), (batch,), generator=generator)]
        loss = 0.5 * ((model(x[index]) - y[index]) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if iteration in (100, 500, iterations):
            yield iteration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2400, help="HG-DAgger training steps before the fit")
    parser.add_argument("--dump", type=Path, default=ROOT / "runs" / "hg_fit.pt")
    parser.add_argument("--reuse", action="store_true", help="load --dump instead of training")
    args = parser.parse_args()

    from studio.core.config import ModelConfig
    from studio.learners.buffers import _to_float
    from studio.model import Network

    torch.set_num_threads(1)
    if args.reuse:
        data = torch.load(args.dump, weights_only=False)
    else:
        data = collect(args.steps)
        args.dump.parent.mkdir(parents=True, exist_ok=True)
        torch.save(data, args.dump)
    network = Network(ModelConfig(), 1)
    network.load_state_dict(data["net"])
    n = len(data["targets"])
    labels = torch.tensor(data["targets"])
    with torch.no_grad():
        features = torch.cat(
            [
                network.policy_state(
                    torch.as_tensor(_to_float(data["frames"][i : i + 100])),
                    torch.tensor(data["actions"][i : i + 100]),
                    torch.tensor(data["valid"][i : i + 100]),
                )
                for i in range(0, n, 100)
            ]
        )
    generator = torch.Generator().manual_seed(0)
    order = torch.randperm(n, generator=generator)
    train, test = order[: int(0.8 * n)], order[int(0.8 * n) :]
    state = torch.tensor(data["states"])
    true = torch.stack([torch.cos(state[:, 0]), torch.sin(state[:, 0]), state[:, 1] / 8.0], 1)
    print(f"{n} labels; label variance {float(labels.var()):.3f}; |label| > 0.9 for {float((labels.abs() > 0.9).float().mean()):.0%}")

    torch.manual_seed(0)
    mlp = torch.nn.Sequential(
        torch.nn.Linear(3, 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, 1), torch.nn.Tanh()
    )
    optimiser = torch.optim.Adam(mlp.parameters(), lr=1e-3)
    for _ in fit(mlp, optimiser, true, labels, train, 3000, 32, generator):
        pass
    print(
        f"{'MLP on the true state, adam 1e-3':34s} train {mse(mlp, true[train], labels[train]):.3f} "
        f"test {mse(mlp, true[test], labels[test]):.3f}"
    )
    for name, optimiser_class, learning_rate, iterations, batch in PROBES:
        torch.manual_seed(1)
        head = Network(ModelConfig(), 1).policy  # a fresh head, as at the start of a run
        optimiser = optimiser_class(head.parameters(), lr=learning_rate)
        cells = []
        for iteration in fit(head, optimiser, features, labels, train, iterations, batch, generator):
            with torch.no_grad():
                saturated = float((head(features[train]).abs() > 0.99).float().mean())
            cells.append(
                f"it {iteration}: train {mse(head, features[train], labels[train]):.3f} "
                f"test {mse(head, features[test], labels[test]):.3f} sat {saturated:.2f}"
            )
        print(f"{'head on features, ' + name:34s} " + " | ".join(cells), flush=True)
    design = torch.cat([features, torch.ones(n, 1)], 1)
    velocity = state[:, 1:2]
    weights = torch.linalg.lstsq(design[train], velocity[train]).solution
    residual = float(((design[test] @ weights - velocity[test]) ** 2).mean() / velocity[test].var())
    weights = torch.linalg.lstsq(design[train], torch.sign(velocity[train])).solution
    accuracy = float((torch.sign(design[test] @ weights) == torch.sign(velocity[test])).float().mean())
    print(f"linear probe of theta_dot from the features: test R2 {1 - residual:.3f}; sign accuracy {accuracy:.3f}")


if __name__ == "__main__":
    sys.exit(main())
