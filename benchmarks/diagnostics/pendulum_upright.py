"""Where a trained pendulum policy stands: upright and balancing, or going round.

    python benchmarks/diagnostics/pendulum_upright.py SOURCE [--seed N] [--episodes 3] [--sessions DIR]

SOURCE is what `studio eval` takes: a `studio simulate` output folder (each seed's saved network,
or --seed's) or a recorded session (its last checkpoint). Each policy acts alone on simulate's
evaluation seeds, as `studio eval` runs it, and the pendulum's true angle is read at every step.
Per episode it prints the return, the share of steps within 0.3 rad of upright (over the episode
and over its second half), the first upright step, the mean angular speed and how often the torque
is saturated. A policy that swings up but cannot catch the rod at the top shows as upright 0.00
with a high angular speed. Records nothing: a diagnostic for issue 11's late losses of the swing-up.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
UPRIGHT_RAD = 0.3


def rollouts(policy, env, episodes: int) -> list[dict]:
    """The policy's evaluation episodes, run by simulate's own evaluation (``evaluate_policy``), with
    the true state read after each step and the executed action beside it."""
    from studio.core.config import ModelConfig, SimulateConfig, WorldModelConfig
    from studio.runtime.evaluation import evaluate_policy

    config = SimulateConfig(
        env=policy.env,
        episode_steps=policy.episode_steps,
        model=ModelConfig(actor_memory=policy.actor_memory),
        world_model=WorldModelConfig(sequence_length=policy.sequence_length),
    )
    runs: list[dict] = []
    stepped = [False]

    def act(action):  # called before each step
        stepped[0] = True
        runs[-1]["actions"].append(float(np.max(np.abs(action))))
        return action

    def scene(_frame):  # called after each reset and after each step
        if not stepped[0]:
            runs.append({"states": [], "actions": []})
        else:
            runs[-1]["states"].append(np.array(env.unwrapped.state, dtype=float))
        stepped[0] = False

    returns = evaluate_policy(policy.network, env, episodes, config, scene=scene, adjust=act)
    return [summarise(run["states"], run["actions"], total) for run, total in zip(runs, returns)]


def summarise(states: list, actions: list, total: float) -> dict:
    theta, theta_dot = np.array(states).T
    angles = (theta + np.pi) % (2 * np.pi) - np.pi  # 0 is upright
    upright = np.abs(angles) < UPRIGHT_RAD
    half = len(upright) // 2
    return {
        "return": total,
        "steps": len(upright),
        "upright": float(upright.mean()),
        "upright_second_half": float(upright[half:].mean()),
        "first_upright": int(np.argmax(upright)) if upright.any() else None,
        "speed": float(np.mean(np.abs(theta_dot))),
        "saturated": float(np.mean(np.array(actions) > 0.95)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 2)[2]
    )
    parser.add_argument("source", help="a studio simulate output folder, a session folder or a session id")
    parser.add_argument("--seed", type=int, default=None, help="only this seed of a simulate run")
    parser.add_argument("--episodes", type=int, default=3, help="evaluation episodes per policy (simulate's seeds)")
    parser.add_argument("--sessions", type=Path, default=ROOT / "sessions", help="where session ids are looked up")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import torch

    from studio.core.errors import StudioError
    from studio.envs import make_env
    from studio.runs.evaluate import load_policies

    torch.set_num_threads(1)
    try:
        policies = load_policies(args.source, sessions=args.sessions, seed=args.seed)
    except StudioError as exc:
        parser.exit(2, f"pendulum_upright.py: error: {exc}\n")
    for policy in policies:
        if "endulum" not in policy.env:
            parser.exit(2, f"pendulum_upright.py: error: {policy.name} is a {policy.env} policy, not a pendulum's\n")
        env = make_env(policy.env, episode_steps=policy.episode_steps)
        print(policy.name)
        for k, row in enumerate(rollouts(policy, env, args.episodes)):
            first = "never" if row["first_upright"] is None else f"at step {row['first_upright']}"
            print(
                f"  episode {k}: return {row['return']:.0f} over {row['steps']} steps; upright {row['upright']:.2f} "
                f"(second half {row['upright_second_half']:.2f}), first upright {first}; "
                f"mean |angular speed| {row['speed']:.2f} rad/s; torque saturated {row['saturated']:.2f} of the steps"
            )
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
