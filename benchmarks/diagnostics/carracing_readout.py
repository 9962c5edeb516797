"""Do a car-racing run's features hold a driving policy? A diagnostic for issue 13: features or teaching.

    python benchmarks/diagnostics/carracing_readout.py NETWORK [NETWORK ...] [--drives 3 6] [--iterations 4000]

NETWORK is a car-racing simulate run's OUT/networks/seed-N.pt. D-COACH-Full loses to M-less at 6000
steps (docs/history/car-racing.md). Either Full's features hold less of what steering needs, or the policy learns
less from the teacher on them. For each network this separates the two:

1. **ridge R2** (``feature_probe``'s read-out, on the labelled tracks: all but the last two fit,
   then one picks the penalty and one tests) of what the features hold: the oracle's steer, gas and
   brake, and what the occlusion hides: the offset from the centre line, the speed, the yaw rate.
2. **its own head**: the run's policy as it was saved, on simulate's first 5 evaluation tracks
   (the run's last curve point, evaluated again here as a check).
3. **an exact-label head**: a fresh policy head (studio's PolicyHead, Adam) fitted on the network's
   features (the actor's, from the episode start) on ``--drives`` tracks that the oracle drives with
   slowly drifting steering noise (``feature_probe.drive``), every step labelled with the oracle's
   clean action: steer, gas and brake. It then drives the same 5 evaluation tracks alone.

Both are normalised with the run's summary.json (0 random, 1 the oracle). A Full network whose
exact-label head drives as well as M-less's has the features; the gap is then in the teaching.
Prints its rows; records nothing (the figures go into docs/history/ by hand).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from conveyor_readout import fit_head, readout_parser  # noqa: E402
from feature_probe import EPISODE_STEPS, TARGETS, drive, features, ridge_r2  # noqa: E402

DRIVE_SEED_BASE = 300  # feature_probe's tracks from TRACK_SEED_BASE + 300: away from its own probes
EVAL_EPISODES = 5


def references(path: Path) -> dict:
    """The run's random and oracle returns, from the summary.json beside its networks/ folder."""
    if not path.is_file():
        raise SystemExit(f"{path}: no such file (give a car-racing simulate run's OUT/networks/seed-N.pt)")
    summary = path.resolve().parent.parent / "summary.json"
    try:
        data = json.loads(summary.read_text())
        return {"oracle_return": float(data["oracle_return"]), "random_return": float(data["random_return"])}
    except (OSError, ValueError, KeyError) as exc:
        raise SystemExit(f"{path}: needs the run's summary.json at {summary} ({type(exc).__name__}: {exc})") from None


def saved_network(path: Path):
    """The whole saved network, its own policy head included (``studio eval``'s loader, which checks it)."""
    from studio.runs.evaluate import load_policies

    seed = path.stem.removeprefix("seed-")
    if not seed.isdigit():
        raise SystemExit(f"{path}: expected a simulate run's OUT/networks/seed-N.pt")
    (policy,) = load_policies(str(path.resolve().parent.parent), sessions=path.parent, seed=int(seed))
    if policy.env != "carracing":
        raise SystemExit(f"{path}: a {policy.env} run's network, not a car-racing one")
    return policy.network


def drive_alone(network, head=None) -> list[float]:
    """Returns on simulate's evaluation tracks with ``head`` (or the network's own) as the policy."""
    from studio.core.config import SimulateConfig
    from studio.envs import make_env
    from studio.runtime.evaluation import evaluate_policy

    if head is not None:
        network.policy = head
    env = make_env("carracing", episode_steps=EPISODE_STEPS)
    try:
        return evaluate_policy(network, env, EVAL_EPISODES, SimulateConfig(env="carracing", model=network.config))
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = readout_parser(
        __doc__,
        networks="a car-racing simulate run's OUT/networks/seed-N.pt",
        drives=[3, 6],
        drives_help="labelled tracks (1000 steps each) per head fit",
        lr_help="Adam's learning rate",
    )
    args = parser.parse_args(argv)
    if min(args.drives) < 1 or args.iterations < 1:
        parser.error("--drives and --iterations must be >= 1")
    torch.set_num_threads(1)
    from studio.core.errors import StudioError
    from studio.results.curves import normalize

    paths = [Path(p) for p in args.networks]
    refs = {p: references(p) for p in paths}
    try:
        networks = {p: saved_network(p) for p in paths}  # each one's own head drives first; fitted heads then replace it
    except StudioError as exc:
        parser.error(str(exc))
    tracks = []
    for k in range(max(args.drives)):
        tracks.append(drive(DRIVE_SEED_BASE + k, EPISODE_STEPS))
        print(f"drove labelled track {k + 1}/{max(args.drives)}: {len(tracks[-1]['actions'])} steps", flush=True)
    for path in paths:
        show = lambda returns: f"{normalize(float(np.mean(returns)), refs[path]):+.3f} (returns {', '.join(f'{r:.0f}' for r in returns)})"
        network = networks[path]
        if len(tracks) >= 3:
            x = [features(network, track, "episode") for track in tracks]
            y = [track["targets"] for track in tracks]
            r2 = ridge_r2(np.concatenate(x[:-2]), np.concatenate(y[:-2]), x[-2], y[-2], x[-1], y[-1])
            print(f"{path} [{network.config.arch}]: ridge R2 " + ", ".join(f"{t} {v:+.2f}" for t, v in zip(TARGETS, r2)), flush=True)
        print(f"{path} [{network.config.arch}]: its own head {show(drive_alone(network))}", flush=True)
        for drives in args.drives:
            head, samples, mse = fit_head(network, tracks[:drives], args.iterations, args.lr, seed=0, dims=(0, 1, 2))
            print(
                f"{path} [{network.config.arch}]: exact-label head on {samples} labelled steps ({drives} tracks), "
                f"train MSE {mse:.4f}: {show(drive_alone(network, head))}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
