"""A world model to start from (``--world-model PATH``): read, checked against the run, loaded.

    PATH                                          kind                what is read
    sessions/ID/  or  sessions/ID/checkpoints/gen-N/   "session-checkpoint"  the learner checkpoint's network (state.pkl)
    OUT/networks/seed-N.pt                        "simulate-network"  a simulate run's network ("studio-network-1")
    FILE.pt written by `studio pretrain`          "pretrained"        a world model alone ("studio-world-model-1")

(the files themselves are read and checked by ``studio.model.files``)

Only the world model is taken: every parameter that ``Network.world_model_parameters`` trains
(encoder, FC1/FC2, LSTM, FC3, decoder), none of the policy head's. The policy keeps the run's own
seeded initialisation and the world model's Adam optimiser starts fresh. Before anything starts,
the architecture the file was made with is compared with the run's: every ``ModelConfig`` field
except those that leave the world model alone (``NOT_WORLD_MODEL``), the env, and the action
dimensions where the LSTM reads the action. A field added to ``ModelConfig`` later is compared
without a change here.

Reading a session checkpoint unpickles it: give only session folders this studio wrote.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import torch

from studio.core.config import ModelConfig
from studio.core.errors import StudioError
from studio.model import Network, files
from studio.model.files import NETWORK_FORMAT, WORLD_MODEL_FORMAT, world_model_names
from studio.sessions.catalog import read_metadata
from studio.sessions.folder import CHECKPOINTS, SESSION_JSON

# ModelConfig fields that leave the world model's parameters and what they compute alone: the
# policy head's width, how the actor carries its memory, and the arithmetic of the training passes
NOT_WORLD_MODEL = ("policy_units", "actor_memory", "precision")
KINDS = ("session-checkpoint", "simulate-network", "pretrained")


def architecture(model) -> dict:
    """The ModelConfig fields that fix the world model, from a ModelConfig, an older pickled one
    (a field it lacks takes its default) or a dict of them."""
    get = model.get if isinstance(model, dict) else lambda name, default: getattr(model, name, default)
    return {f.name: get(f.name, f.default) for f in dataclasses.fields(ModelConfig) if f.name not in NOT_WORLD_MODEL}


@dataclasses.dataclass(frozen=True)
class WorldModelInit:
    """A world model read from ``path``, ready to be checked against a run and loaded into it.

    Args:
        path: the file read (a checkpoint's state.pkl for a session).
        sha256: of that file.
        kind: one of ``KINDS``.
        env: the env whose frames it learned (None where the file does not say).
        model: the ModelConfig fields it was made with (``architecture``).
        action_dim: the action dimensions of its network.
        state_dict: at least its world-model parameters (a simulate network's holds the policy too).
        unknown: ModelConfig fields the file names that this studio does not know.
    """

    path: Path
    sha256: str
    kind: str
    env: str | None
    model: dict
    action_dim: int
    state_dict: dict
    unknown: tuple[str, ...] = ()

    def record(self) -> dict:
        """What session.json and summary.json keep of it (``world_model_init``)."""
        return {"path": str(self.path), "sha256": self.sha256, "kind": self.kind}

    def mismatches(self, *, env: str, model: ModelConfig, action_dim: int | None = None) -> list[str]:
        """'field: the file's X, this run's Y' for each setting where the file and the run differ."""
        ours = architecture(model)
        found = [f"{name}: this studio does not know it (a newer studio's file)" for name in self.unknown]
        if self.env is not None and self.env != env:
            found.append(f"env: the file's {self.env}, this run's {env}")
        found += [f"{name}: the file's {self.model[name]!r}, this run's {ours[name]!r}" for name in ours if self.model[name] != ours[name]]
        recurrent = ours["arch"] != "mless"
        if recurrent and action_dim is not None and self.action_dim != action_dim:
            found.append(f"action_dim: the file's {self.action_dim}, this run's {action_dim} (the LSTM reads the action)")
        return found

    def fits(self, *, env: str, model: ModelConfig, action_dim: int | None = None) -> bool:
        return not self.mismatches(env=env, model=model, action_dim=action_dim)

    def check(self, *, env: str, model: ModelConfig, action_dim: int | None = None) -> None:
        """A StudioError naming every mismatched field, if any."""
        found = self.mismatches(env=env, model=model, action_dim=action_dim)
        if found:
            raise StudioError(
                f"--world-model {self.path} does not fit this run ({'; '.join(found)}): start from a world "
                "model made with the same env and network settings (`studio pretrain` takes simulate's network flags), "
                "or leave --world-model out to start cold"
            )

    def apply(self, network: Network, *, env: str) -> None:
        """Load the world-model parameters into ``network`` (its policy is left as it is). Checks
        first; on any mismatch the network is unchanged."""
        self.check(env=env, model=network.config, action_dim=network.action_dim)
        names = world_model_names(network)
        params = dict(network.named_parameters())
        missing = [n for n in names if n not in self.state_dict]
        wrong = [
            f"{n} {tuple(self.state_dict[n].shape)} vs {tuple(params[n].shape)}"
            for n in names
            if n not in missing and tuple(self.state_dict[n].shape) != tuple(params[n].shape)
        ]
        if missing or wrong:
            raise StudioError(
                f"--world-model {self.path} does not fit this studio's network "
                f"(missing: {', '.join(missing) or 'none'}; other shapes: {', '.join(wrong) or 'none'})"
            )
        with torch.no_grad():
            for name in names:
                params[name].copy_(self.state_dict[name])


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _model_fields(saved, path: Path) -> tuple[dict, tuple[str, ...]]:
    if dataclasses.is_dataclass(saved):
        return architecture(saved), ()
    if not isinstance(saved, dict):
        raise StudioError(f"--world-model {path}: its model settings are missing or corrupt")
    known = {f.name for f in dataclasses.fields(ModelConfig)}
    return architecture(saved), tuple(sorted(set(saved) - known))


def load_world_model(source: str | Path) -> WorldModelInit:
    """Read the world model ``source`` names (see the module docstring); a StudioError that says
    what is wrong when it is missing, corrupt or not one of the three kinds."""
    path = Path(source)
    if not path.exists():
        raise StudioError(f"--world-model {path}: no such file or folder")
    if path.is_dir() or path.name == "state.pkl":
        return _from_checkpoint(path)
    kinds = {WORLD_MODEL_FORMAT: "pretrained", NETWORK_FORMAT: "simulate-network"}
    saved = files.read_file(path, tuple(kinds), name=f"--world-model {path}")
    model, unknown = _model_fields(saved["model"], path)
    return WorldModelInit(
        path, _sha256(path), kinds[saved["format"]], saved["env"], model, saved["action_dim"], saved["state_dict"], unknown
    )


def _from_checkpoint(path: Path) -> WorldModelInit:
    """A session folder (its newest complete checkpoint), a checkpoint folder, or its state.pkl."""
    if path.name == "state.pkl":
        path = path.parent
    if (path / CHECKPOINTS).is_dir() or (path / SESSION_JSON).is_file():
        session, folder = path, files.latest(path / CHECKPOINTS)
        if folder is None:
            raise StudioError(f"--world-model {path}: the session has no complete checkpoint (one is written after each training episode)")
    elif (path / "state.pkl").is_file():
        folder, session = path, path.parent.parent
        if not (folder / "done").exists():
            raise StudioError(
                f"--world-model {path}: the checkpoint is incomplete (no 'done' marker): give the session folder, "
                "which picks its newest complete checkpoint"
            )
    elif (path / "summary.json").is_file():
        found = sorted(p.name for p in (path / "networks").glob("seed-*.pt"))
        raise StudioError(
            f"--world-model {path} is a simulate run: give one seed's network, {path / 'networks' / 'seed-N.pt'}"
            + (f" ({', '.join(found)})" if found else " (this run saved none)")
        )
    else:
        raise StudioError(
            f"--world-model {path} is neither a session folder, a checkpoint folder (checkpoints/gen-N), "
            "a simulate network (.pt) nor a `studio pretrain` file"
        )
    file = folder / "state.pkl"
    network = files.read_checkpoint(folder, name=f"--world-model {folder}")["network"]  # unpickles: our own folders
    env = None
    if (session / SESSION_JSON).is_file():
        metadata = read_metadata(session)
        env = metadata.get("env") or (metadata.get("config") or {}).get("env")
    model, unknown = _model_fields(network.config, path)
    return WorldModelInit(
        file,
        _sha256(file),
        "session-checkpoint",
        env,
        model,
        int(network.action_dim),
        {k: v.detach().clone() for k, v in network.state_dict().items()},
        unknown,
    )
