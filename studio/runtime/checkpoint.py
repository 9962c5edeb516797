"""Learner checkpoints that never stall the control loop.

A checkpoint is a folder ``checkpoints/gen-NNNNNN/``: ``state.pkl`` (the pickled learner: network,
optimisers, buffers, counters) with every large numpy array (the buffers' frames) kept out of the
pickle and written beside it raw, ``array-K.bin``, in 4 MiB pieces. Python releases the GIL for
each piece's write, so the 20 Hz loop goes on while hundreds of MB reach the disk (pickling them
inline held the GIL for over a second: benchmarks in BENCHMARKS.md). ``done`` is written last;
a reader takes the newest generation that has it, so a crash while writing leaves the previous
one in use. Older generations are removed once a new one is done.

``prepare`` and ``Prepared.write`` split a save in two: the pickling and a copy of the large arrays
(tens of ms) where the state is consistent, and the writing (up to a few hundred ms on a busy
disk) in another thread while the owner goes on changing the state.
"""

from __future__ import annotations

import io
import pickle
import shutil
from pathlib import Path
from typing import NamedTuple

import numpy as np

EXTERNAL_BYTES = 1 << 20  # arrays from 1 MiB up are written raw, outside the pickle
PIECE = 4 << 20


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
            f.write(view[start:start + PIECE])


def generations(root: Path) -> list[Path]:
    """The complete checkpoints under ``root``, oldest first."""
    if not root.is_dir():
        return []
    return sorted(p for p in root.glob("gen-*") if p.is_dir() and (p / "done").exists())


def latest(root: Path) -> Path | None:
    done = generations(Path(root))
    return done[-1] if done else None


class Prepared(NamedTuple):
    """A state ready to be written: its pickle and copies of its large arrays."""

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
    """Pickle ``state`` now; nothing it holds is read again after this returns."""
    arrays: list[np.ndarray] = []
    buffer = io.BytesIO()
    _Pickler(buffer, arrays).dump(state)
    return Prepared(buffer.getvalue(), arrays)


def save(root: Path, state: dict) -> Path:
    """Write ``state`` as a new generation under ``root``; returns its folder."""
    return prepare(state).write(root)


def load(folder: Path) -> dict:
    """A generation's state (our own files only: this unpickles)."""
    folder = Path(folder)
    with open(folder / "state.pkl", "rb") as f:
        return _Unpickler(f, folder).load()


def remove_partial(root: Path) -> None:
    """Drop generations a crash left without their ``done`` marker."""
    for folder in Path(root).glob("gen-*"):
        if folder.is_dir() and not (folder / "done").exists():
            shutil.rmtree(folder, ignore_errors=True)

