"""`studio export`: a recorded session as CSV or as a Minari dataset.

    csv     OUT/steps.csv (one row per step, no images: step, episode, t, wall, eval, agent and
            executed actions, h, the teacher's action, source, client, reward, true state) and
            OUT/episodes.csv (the session's own)
    minari  a Minari dataset (hdf5, images stored losslessly: ``jpeg_encoding=False``) under
            OUT/<dataset id>/, one Minari episode per recorded episode: observations are the 64x64
            uint8 inputs (the episode's last observation from terminal/ where recorded, else the
            last input repeated and ``infos["terminal_observation_recorded"]`` False), actions the
            executed ones. ``infos`` hold, per step, h, the teacher's action, the source, the
            client, the agent's action, the evaluation flag and the predicted frame; like Minari's
            own collector they have one row more than the actions (row 0 is the reset, row t + 1
            describes step t).

A crashed session exports as far as it was recorded; its unfinished last episode is marked
truncated.
"""

from __future__ import annotations

import csv
import os
import shutil
import warnings
import zipfile
from pathlib import Path

import numpy as np

from studio.core.errors import StudioError
from studio.sessions.catalog import read_metadata
from studio.sessions.recorder import read_steps

FORMATS = ("csv", "minari")
SOURCE_BYTES = "S64"


def _steps_of(folder: Path) -> dict[str, np.ndarray]:
    try:
        steps = read_steps(folder)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise StudioError(f"{folder}: a steps chunk cannot be read ({exc})") from None
    if not steps:
        raise StudioError(f"{folder}: no recorded steps to export")
    return steps


def _columns(name: str, values: np.ndarray) -> list[str]:
    return [name] if values.ndim == 1 else [f"{name}_{i}" for i in range(values.shape[1])]


def export_csv(folder: Path, out: Path) -> list[Path]:
    """steps.csv and episodes.csv in ``out``; returns their paths."""
    read_metadata(folder)
    steps = _steps_of(folder)
    scalar = ["step", "episode", "t", "wall", "eval"]
    vectors = ["agent_action", "executed_action", "h", "teacher_action"]
    text = ["source", "client"]
    tail = ["reward"]
    header = scalar + [c for v in vectors for c in _columns(v, steps[v])] + text + tail + _columns("state", steps["state"])
    out.mkdir(parents=True, exist_ok=True)
    path = out / "steps.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for i in range(len(steps["step"])):
            row = [_cell(steps[k][i]) for k in scalar]
            for v in vectors:
                row += [_cell(x) for x in np.atleast_1d(steps[v][i])]
            row += [str(steps[k][i]) for k in text] + [_cell(steps["reward"][i])]
            row += [_cell(x) for x in np.atleast_1d(steps["state"][i])]
            writer.writerow(row)
    written = [path]
    if (folder / "episodes.csv").exists():
        shutil.copyfile(folder / "episodes.csv", out / "episodes.csv")
        written.append(out / "episodes.csv")
    return written


def _cell(value) -> str:
    value = np.asarray(value).item()
    if isinstance(value, float):
        return "" if np.isnan(value) else repr(value)
    return str(int(value)) if isinstance(value, (bool, np.bool_)) else str(value)


def _terminal(folder: Path, episode: int) -> dict | None:
    path = folder / "terminal" / f"{episode:06d}.npz"
    try:
        with np.load(path) as data:
            return {"obs": data["obs"], "terminated": bool(data["terminated"]), "truncated": bool(data["truncated"])}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def episode_buffers(folder: Path) -> list:
    """Minari EpisodeBuffers, one per recorded episode, in order."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    steps = _steps_of(folder)
    buffers = []
    episodes = steps["episode"]
    starts = np.flatnonzero(np.r_[True, episodes[1:] != episodes[:-1]])
    ends = np.r_[starts[1:], len(episodes)]
    for index, (start, end) in enumerate(zip(starts, ends)):
        part = {k: v[start:end] for k, v in steps.items()}
        terminal = _terminal(folder, int(episodes[start]))
        last_obs = terminal["obs"] if terminal is not None else part["obs"][-1]
        observations = np.concatenate([part["obs"], last_obs[None]]).astype(np.uint8)
        length = end - start
        terminations = np.zeros(length, bool)
        truncations = np.zeros(length, bool)
        terminations[-1] = terminal is not None and terminal["terminated"]
        truncations[-1] = not terminations[-1]
        buffers.append(
            EpisodeBuffer(
                id=index,
                observations=observations,
                actions=part["executed_action"].astype(np.float32),
                rewards=part["reward"].astype(np.float64),
                terminations=terminations,
                truncations=truncations,
                infos=_infos(part, terminal is not None),
            )
        )
    return buffers


def _infos(part: dict, terminal_recorded: bool) -> dict:
    """Per-step infos, with a leading row for the reset (Minari's layout)."""

    def with_reset(values: np.ndarray, fill) -> np.ndarray:
        first = np.full((1, *values.shape[1:]), fill, dtype=values.dtype)
        return np.concatenate([first, values])

    predicted = part["predicted"]
    if predicted.shape[1:] != part["obs"].shape[1:]:  # not recorded: zeros of the input's shape
        predicted = np.zeros_like(part["obs"])
    length = len(part["step"])
    return {
        "step": with_reset(part["step"].astype(np.int64), 0),
        "h": with_reset(part["h"].astype(np.float32), 0.0),
        "teacher_action": with_reset(part["teacher_action"].astype(np.float32), np.nan),
        "agent_action": with_reset(part["agent_action"].astype(np.float32), np.nan),
        "source": with_reset(np.asarray(part["source"]).astype(SOURCE_BYTES), b""),
        "client": with_reset(np.asarray(part["client"]).astype(SOURCE_BYTES), b""),
        "eval": with_reset(part["eval"].astype(bool), False),
        "predicted": with_reset(predicted.astype(np.uint8), 0),
        "terminal_observation_recorded": np.full(length + 1, terminal_recorded),
    }


def dataset_id_for(metadata: dict, folder: Path) -> str:
    """``studio/<env>/<session id>-v0``, with characters Minari accepts."""
    env = "".join(c if c.isalnum() else "_" for c in str(metadata.get("env", "env")))
    name = "".join(c if c.isalnum() else "_" for c in folder.name)
    return f"studio/{env}/{name}-v0"


def export_minari(folder: Path, out: Path, dataset_id: str | None = None):
    """Write the session as a Minari dataset under ``out``; returns (dataset id, its folder)."""
    import minari

    metadata = read_metadata(folder)
    dataset_id = dataset_id or dataset_id_for(metadata, folder)
    buffers = episode_buffers(folder)
    action_dim = buffers[0].actions.shape[1]
    out.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out.resolve())
    try:
        if (out / dataset_id).exists():
            raise StudioError(f"{out / dataset_id} exists already: remove it or export to another --out")
        with warnings.catch_warnings():  # Minari asks for an e-mail, a code link and an env spec we do not have
            warnings.simplefilter("ignore", UserWarning)
            _create(minari, dataset_id, buffers, metadata, folder, action_dim)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return dataset_id, out / dataset_id


def _create(minari, dataset_id: str, buffers: list, metadata: dict, folder: Path, action_dim: int) -> None:
    import gymnasium as gym

    minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        observation_space=gym.spaces.Box(0, 255, (64, 64), np.uint8),
        action_space=gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32),
        algorithm_name=str(metadata.get("method")),
        author="studio",
        description=(
            f"studio session {folder.name}: {metadata.get('env')} taught with {metadata.get('method')}, "
            f"participant {metadata.get('participant') or '-'}, status {metadata.get('status')}. "
            "Observations: the 64x64 grayscale network inputs; actions: executed, normalised to [-1, 1]; "
            "infos: h, teacher_action, agent_action, source, client, eval, predicted (row t+1 = step t)."
        ),
        data_format="hdf5",
        jpeg_encoding=False,
        code_permalink=f"studio git {metadata['git_sha']}" if metadata.get("git_sha") else None,
    )
