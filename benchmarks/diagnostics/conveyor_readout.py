"""Are a trained network's features enough to select the oranges? A diagnostic for issue 14.

    python benchmarks/diagnostics/conveyor_readout.py NETWORK [NETWORK ...] [--drives 2 10] [--iterations 4000] [--pears]

NETWORK is a simulate run's OUT/networks/seed-N.pt or a `studio pretrain` file. For each one:

1. **ridge R2**: `conveyor_probe.py`'s read-out of the next orange's x from the network's features
   (the actor's, from the episode start), on its 8 drives with the end effector wandering at
   random: how much of the hidden orange the features hold.
2. **an exact-label head**: a fresh policy head (studio's PolicyHead, Adam) fitted on the features
   of ``--drives`` first-stage episodes in which the end effector follows the oracle with smooth
   noise, each step labelled with the oracle's exact x. It then acts alone on simulate's 5
   evaluation episodes of the first stage (height held on the belt), and the share of oranges it
   selects is printed. D-COACH's head on the same features learned from relative corrections; the
   gap between the two says whether the features or the learning from corrections hold it back.
   With ``--label-share p`` only a random share p of each drive's steps is labelled (the features
   still come from the whole episode): as many labels as fewer whole drives, spread over more
   oranges, as a teacher's corrections are.
3. with ``--pears``, the second stage: the drives carry pears and follow the oracle's height too, a
   second head is fitted to the oracle's height (lifted while a pear is next), and both heads act
   on the evaluation episodes with pears: the share of pears rejected is printed beside the oranges.

Prints its rows; records nothing (the figures go into docs/history/ by hand).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from conveyor_probe import EPISODE_STEPS, drive, r2_both  # noqa: E402
from feature_probe import features  # noqa: E402

DRIVE_SEED_BASE = 9_000  # away from conveyor_probe's drives, simulate's training and its evaluation episodes
EVAL_EPISODES = 5


def load_network(path: str):
    """The file's world model in a fresh network of its architecture (checked by ``WorldModelInit.apply``)."""
    from studio.core.config import ModelConfig
    from studio.model import Network
    from studio.runtime.world_model_io import load_world_model

    init = load_world_model(path)
    network = Network(ModelConfig(**init.model), init.action_dim)
    init.apply(network, env="conveyor")
    network.eval()
    return network


def follow(seed: int, steps: int, noise: float, pears: bool = False) -> dict:
    """An episode whose end effector follows the oracle's x plus smooth noise (and, with pears, its
    height exactly; else held on the belt); its targets, (steps, 2): the oracle's x and height."""
    from studio.envs import make_env
    from studio.teachers.oracles import conveyor_oracle

    env = make_env("conveyor", episode_steps=steps, options=None if pears else {"pears": False})
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=DRIVE_SEED_BASE + seed)
    frames, actions, targets, wander = [obs], [], [], 0.0
    for _ in range(steps):
        target = conveyor_oracle(env.unwrapped).astype(np.float32)
        wander = 0.9 * wander + rng.normal(0.0, noise)
        action = np.array([np.clip(target[0] + wander, -1.0, 1.0), target[1] if pears else -1.0], np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        frames.append(obs)
        actions.append(action)
        targets.append(target)
        if terminated or truncated:
            break
    env.close()
    return {"frames": np.array(frames, np.float32), "actions": np.array(actions), "targets": np.array(targets, np.float32)}


def fit_head(network, episodes: list[dict], iterations: int, lr: float, seed: int, dims: tuple[int, ...] = (0,)):
    """A fresh head fitted on the features of ``episodes`` (each with ``frames``, ``actions`` and
    ``targets``, and optionally ``labelled``, a mask of the steps to fit) to the targets' columns
    ``dims``, one output each."""
    from studio.model.network import PolicyHead, _reference_init

    def rows(e: dict) -> np.ndarray:
        return e.get("labelled", np.ones(len(e["targets"]), bool))

    x = torch.tensor(np.concatenate([features(network, e, "episode")[rows(e)] for e in episodes]), dtype=torch.float32)
    y = torch.tensor(np.concatenate([e["targets"][rows(e)][:, list(dims)] for e in episodes]), dtype=torch.float32)
    torch.manual_seed(seed)
    head = PolicyHead(network.config.state_units, network.config.policy_units, len(dims))
    head.apply(_reference_init)  # studio's initialisation (Glorot, zero biases)
    optimizer = torch.optim.Adam(head.parameters(), lr)
    for _ in range(iterations):
        rows = torch.randint(0, len(x), (64,))
        loss = torch.mean((head(x[rows]) - y[rows]) ** 2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return head, len(x), float(torch.mean((head(x) - y) ** 2))


class FittedPolicy(torch.nn.Module):
    """Fitted heads as a whole policy: x from the x head; the height from the height head, or held on
    the belt (-1) without one."""

    def __init__(self, head: torch.nn.Module, height: torch.nn.Module | None = None) -> None:
        super().__init__()
        self.head, self.height = head, height

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        x = self.head(state)
        return torch.cat([x, -torch.ones_like(x) if self.height is None else self.height(state)], dim=1)


def rates(network, head, height=None) -> dict:
    """The info counters summed over simulate's first evaluation episodes, with the fitted heads
    acting as the network's policy (``evaluate_policy``, as simulate evaluates): on the first
    stage's belt (no pears) without a height head, with pears with one."""
    from studio.core.config import ModelConfig, SimulateConfig
    from studio.envs import make_env
    from studio.runtime.evaluation import evaluate_policy

    network.policy = FittedPolicy(head, height)  # the network's own heads play no part in this script
    env = make_env("conveyor", episode_steps=EPISODE_STEPS, options={"pears": False} if height is None else None)
    finals: list[dict] = []
    try:
        evaluate_policy(
            network, env, EVAL_EPISODES, SimulateConfig(env="conveyor", model=ModelConfig(actor_memory="episode")), finals=finals
        )
    finally:
        env.close()
    return {key: sum(f[key] for f in finals) for key in finals[0]}


def readout_parser(doc: str, *, networks: str, drives: list[int], drives_help: str, lr_help: str) -> argparse.ArgumentParser:
    """The read-out scripts' shared arguments: the networks, the labelled drives per fit, Adam's steps and rate."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("networks", nargs="+", help=networks)
    parser.add_argument("--drives", type=int, nargs="+", default=drives, help=drives_help)
    parser.add_argument("--iterations", type=int, default=4000, help="Adam steps of 64 samples per head fit")
    parser.add_argument("--lr", type=float, default=1e-4, help=lr_help)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = readout_parser(
        __doc__,
        networks="OUT/networks/seed-N.pt of a simulate run, or a studio pretrain file",
        drives=[2, 10],
        drives_help="labelled episodes (600 steps each) per head fit",
        lr_help="Adam's learning rate (5e-4 saturates the tanh here)",
    )
    parser.add_argument("--noise", type=float, default=0.3, help="the followed path's noise (an AR(1) of this step size)")
    parser.add_argument("--no-ridge", action="store_true", help="skip the ridge R2")
    parser.add_argument(
        "--label-share",
        type=float,
        default=1.0,
        help="label only this random share of each drive's steps (as many labels as fewer drives, over more oranges)",
    )
    parser.add_argument(
        "--pears", action="store_true", help="the second stage: drives with pears, a height head fitted beside the x head, both acting"
    )
    args = parser.parse_args(argv)
    if min(args.drives) < 1 or args.iterations < 1:
        parser.error("--drives and --iterations must be >= 1")
    if not 0 < args.label_share <= 1:
        parser.error(f"--label-share must be in (0, 1], got {args.label_share}")
    torch.set_num_threads(1)
    from studio.core.errors import StudioError

    probes = [] if args.no_ridge else [drive(k, EPISODE_STEPS) for k in range(8)]
    followed = [follow(k, EPISODE_STEPS, args.noise, pears=args.pears) for k in range(max(args.drives))]
    if args.label_share < 1:
        share = np.random.default_rng(0)
        for e in followed:
            e["labelled"] = share.random(len(e["targets"])) < args.label_share
    for path in args.networks:
        try:
            network = load_network(path)
        except StudioError as exc:
            parser.error(str(exc))
        if probes:
            x = {id(e): features(network, e, "episode") for e in probes}
            r2, hidden, mlp = r2_both(x, probes[:5], probes[5], probes[6:])
            print(f"{path}: ridge R2 of the next orange's x {r2:+.2f} (out of view {hidden:+.2f}), MLP {mlp:+.2f}", flush=True)
        for drives in args.drives:
            head, samples, mse = fit_head(network, followed[:drives], args.iterations, args.lr, seed=0)
            height = fit_head(network, followed[:drives], args.iterations, args.lr, seed=1, dims=(1,)) if args.pears else None
            counts = rates(network, head, None if height is None else height[0])
            line = (
                f"{path}: exact-label head on {samples} labelled steps ({drives} drives, share {args.label_share:g}), train MSE {mse:.4f}: selects "
                f"{counts['oranges_selected']}/{counts['oranges_total']} = "
                f"{counts['oranges_selected'] / max(counts['oranges_total'], 1):.2f} of the oranges"
            )
            if height is not None:
                line += (
                    f"; height head, train MSE {height[2]:.4f}: rejects {counts['pears_rejected']}/{counts['pears_total']} = "
                    f"{counts['pears_rejected'] / max(counts['pears_total'], 1):.2f} of the pears"
                )
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
