"""The three files a network is kept in: each saved, read back and checked here, with its format.

    file                               written by                   format
    OUT/networks/seed-N.pt             `studio simulate`            ``NETWORK_FORMAT``: a seed's whole network
                                                                    as its last evaluation used it, with what
                                                                    `studio eval` needs to run it again
    FILE.pt                            `studio pretrain`            ``WORLD_MODEL_FORMAT``: the world model alone
    sessions/ID/checkpoints/gen-N/     a served session's learner   ``CHECKPOINT_VERSION``: the learner's whole
                                                                    state (network, optimisers, buffers, counters)

The two torch files hold plain tensors, numbers and strings: they load with ``weights_only=True``.
Reading either checks its ``format`` and its fields; a file that is foreign, truncated or
incomplete is refused with a StudioError that names it and what is wrong.

A checkpoint is a folder ``checkpoints/gen-NNNNNN/``: ``state.pkl`` (the pickled learner) with
every large numpy array (the buffers' frames) kept out of the pickle and written beside it raw,
``array-K.bin``, in 4 MiB pieces. Python releases the GIL for each piece's write, so the 20 Hz loop
goes on while hundreds of MB reach the disk (pickling them inline held the GIL for over a second:
benchmarks in docs/history/speed.md). ``done`` is written last; a reader takes the newest generation that
has it, so a crash while writing leaves the previous one in use. Older generations are removed once
a new one is done. ``prepare`` and ``Prepared.write`` split a save in two: the pickling and a copy of
the large arrays (tens of ms) where the state is consistent, and the writing (up to a few hundred ms
on a busy disk) in another thread while the owner goes on changing the state. Loading one unpickles
it: read only the session folders this studio wrote.
"""

from __future__ import annotations

import io
import os
import pickle
import shutil
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from studio.core.config import ModelConfig
from studio.core.errors import StudioError
from studio.model.network import Network

NETWORK_FORMAT = "studio-network-1"
WORLD_MODEL_FORMAT = "studio-world-model-1"
CHECKPOINT_VERSION = 2
DESCRIPTIONS = {
    WORLD_MODEL_FORMAT: f"a `studio pretrain` file ({WORLD_MODEL_FORMAT})",
    NETWORK_FORMAT: f"a simulate run's network ({NETWORK_FORMAT}, OUT/networks/seed-N.pt)",
}
# the fields a reader needs, by format (a network's for `studio eval`, a world model's to be checked and loaded)
REQUIRED = {
    NETWORK_FORMAT: ("state_dict", "action_dim", "model", "env", "episode_steps", "seed", "sequence_length", "last_returns"),
    WORLD_MODEL_FORMAT: ("state_dict", "action_dim", "model", "env"),
}
EXTERNAL_BYTES = 1 << 20  # checkpoint arrays from 1 MiB up are written raw, outside the pickle
PIECE = 4 << 20


def first_line(exc: Exception) -> str:
    """An exception in one short line, for a message that says why a file cannot be read."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def _save_atomic(path: Path, saved: dict) -> None:
    """torch.save to a temporary name, then renamed: a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(saved, tmp)
    os.replace(tmp, path)


def read_file(path: Path, formats: tuple[str, ...], *, name: str | None = None) -> dict:
    """A network or world-model file whose format is one of ``formats``, its fields checked. The
    StudioError when it is not calls it ``name`` (default: its path)."""
    name = name or str(path)
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file
        raise StudioError(f"{name} cannot be read ({first_line(exc)}): not a torch file, or a truncated one") from None
    tag = saved.get("format") if isinstance(saved, dict) else None
    if tag not in formats:
        expected = [DESCRIPTIONS[f] for f in formats]
        raise StudioError(
            f"{name} is not {expected[0]}" if len(expected) == 1 else f"{name} is neither {', '.join(expected[:-1])} nor {expected[-1]}"
        )
    missing = [field for field in REQUIRED[tag] if field not in saved]
    if missing:
        raise StudioError(f"{name} is incomplete (no {', '.join(missing)})")
    state_dict = saved["state_dict"]
    if not isinstance(state_dict, dict) or not all(isinstance(v, torch.Tensor) for v in state_dict.values()):
        raise StudioError(f"{name}: its weights are corrupt")
    if not isinstance(saved["model"], dict) or not isinstance(saved["action_dim"], int):
        raise StudioError(f"{name}: its model settings are missing or corrupt")
    return saved


# -- a simulate run's network ----------------------------------------------------------------


def save_network(path: Path, state: dict, config: dict, *, seed: int, last_returns) -> None:
    """One seed's final network (``state``: its ``state_dict``, ``action_dim`` and, with stages,
    ``heads``) with what `studio eval` needs to rebuild and evaluate it; ``config``: the run's
    ``SimulateConfig.to_dict()``, ``last_returns``: its last evaluation's returns."""
    _save_atomic(
        path,
        {
            "format": NETWORK_FORMAT,
            "state_dict": state["state_dict"],
            "action_dim": int(state["action_dim"]),
            "model": config["model"],
            "env": config["env"],
            "episode_steps": config["episode_steps"],
            "oracle": config["oracle"],
            "method": config["method"],
            "seed": int(seed),
            "steps": int(config["steps"]),
            "eval_episodes": int(config["eval_episodes"]),
            "sequence_length": int(config["world_model"]["sequence_length"]),
            "last_returns": [float(x) for x in last_returns],
            # with stages: the heads' dims and the stages (the last one's settings are how it acts)
            **(
                {"heads": [list(dims) for dims in state["heads"]], "stages": [list(stage) for stage in config["curriculum"]["stages"]]}
                if "heads" in state
                else {}
            ),
        },
    )


def load_network(path: Path) -> tuple[Network, dict]:
    """A simulate run's saved network, rebuilt (in training mode, as built), and the file's fields."""
    saved = read_file(path, (NETWORK_FORMAT,))
    try:
        heads = tuple(tuple(dims) for dims in saved["heads"]) if "heads" in saved else None  # a run with stages
        network = Network(ModelConfig(**saved["model"]), saved["action_dim"], heads)
        network.load_state_dict(saved["state_dict"])
    except (TypeError, RuntimeError, StudioError) as exc:
        raise StudioError(f"{path} does not fit this studio's network: {exc}") from None
    return network, saved


# -- a `studio pretrain` world model ---------------------------------------------------------


def world_model_names(network: Network) -> list[str]:
    """The names of the parameters that the world-model loss trains, in ``state_dict`` order."""
    trained = {id(p) for p in network.world_model_parameters()}
    return [name for name, p in network.named_parameters() if id(p) in trained]


def world_model_state(network: Network) -> dict[str, torch.Tensor]:
    """Copies of the world-model parameters (what a `studio pretrain` file holds)."""
    names = set(world_model_names(network))
    return {name: p.detach().clone() for name, p in network.named_parameters() if name in names}


def save_world_model(path: Path, saved: dict) -> None:
    """Write a `studio pretrain` file (``saved``: its fields, ``format`` among them)."""
    if saved.get("format") != WORLD_MODEL_FORMAT:
        raise ValueError(f"a world model file's format is {WORLD_MODEL_FORMAT}, not {saved.get('format')!r}")
    _save_atomic(path, saved)


# -- a session's learner checkpoint ----------------------------------------------------------


class _Pickler(pickle.Pickler):
    def __init__(self, file, arrays: list) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.arrays = arrays

    def persistent_id(self, obj):
        if isinstance(obj, np.ndarray) and obj.nbytes >= EXTERNAL_BYTES and obj.dtype.hasobject is False:
            self.arrays.append(np.array(obj, order="C", copy=True))  # the owner may write to it while it is saved
            return ("array", len(self.arrays) - 1, obj.dtype.str, obj.shape)
        return None


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, folder: Path) -> None:
        super().__init__(file)
        self.folder = folder

    def persistent_load(self, pid):
        kind, index, dtype, shape = pid
        if kind != "array":
            raise pickle.UnpicklingError(f"unknown persistent id {kind!r}")
        array = np.fromfile(self.folder / f"array-{index}.bin", dtype=np.dtype(dtype))
        return array.reshape(shape)


def _write_raw(path: Path, array: np.ndarray) -> None:
    view = memoryview(array).cast("B")
    with open(path, "wb") as f:
        for start in range(0, len(view), PIECE):
            f.write(view[start : start + PIECE])


def generations(root: Path) -> list[Path]:
    """The complete checkpoints under ``root``, oldest first."""
    if not root.is_dir():
        return []
    return sorted(p for p in root.glob("gen-*") if p.is_dir() and (p / "done").exists())


def latest(root: Path) -> Path | None:
    """The newest complete checkpoint under ``root`` (None: there is none)."""
    done = generations(Path(root))
    return done[-1] if done else None


class Prepared(NamedTuple):
    """A checkpoint's state ready to be written: its pickle and copies of its large arrays."""

    pickle: bytes
    arrays: list[np.ndarray]

    def write(self, root: Path) -> Path:
        """Write it as a new generation under ``root``; returns its folder."""
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        numbers = [int(p.name[4:]) for p in root.glob("gen-*") if p.name[4:].isdigit()]
        folder = root / f"gen-{max(numbers, default=0) + 1:06d}"
        folder.mkdir()
        for index, array in enumerate(self.arrays):
            _write_raw(folder / f"array-{index}.bin", array)
        (folder / "state.pkl").write_bytes(self.pickle)
        (folder / "done").write_text("")
        for old in root.glob("gen-*"):
            if old != folder:
                shutil.rmtree(old, ignore_errors=True)
        return folder


def prepare(state: dict) -> Prepared:
    """Pickle a checkpoint's ``state`` now; nothing it holds is read again after this returns."""
    arrays: list[np.ndarray] = []
    buffer = io.BytesIO()
    _Pickler(buffer, arrays).dump(state)
    return Prepared(buffer.getvalue(), arrays)


def save(root: Path, state: dict) -> Path:
    """Write ``state`` as a new checkpoint generation under ``root``; returns its folder."""
    return prepare(state).write(root)


def load(folder: Path) -> dict:
    """A checkpoint generation's state, unchecked (our own files only: this unpickles)."""
    folder = Path(folder)
    with open(folder / "state.pkl", "rb") as f:
        return _Unpickler(f, folder).load()


def read_checkpoint(folder: Path, *, name: str | None = None) -> dict:
    """A checkpoint generation's state, checked to be a studio learner's (``CHECKPOINT_VERSION``, a
    network). The StudioError when it is not calls it ``name`` (default: its folder). Unpickles."""
    name = name or str(folder)
    try:
        state = load(folder)
    except Exception as exc:  # a truncated or foreign file
        raise StudioError(f"{name} cannot be read ({first_line(exc)}): a truncated or foreign checkpoint") from None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION or not isinstance(state.get("network"), Network):
        raise StudioError(f"{name} is not a studio learner checkpoint (version {CHECKPOINT_VERSION})")
    return state


def remove_partial(root: Path) -> None:
    """Drop checkpoint generations a crash left without their ``done`` marker."""
    for folder in Path(root).glob("gen-*"):
        if folder.is_dir() and not (folder / "done").exists():
            shutil.rmtree(folder, ignore_errors=True)
