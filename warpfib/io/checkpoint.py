"""Checkpoints: the full state of a run in one HDF5 file, written atomically, read with checks.

A checkpoint holds the scene text, the step and every evolving array (populations, body
state, coupling memory) as datasets, each with the SHA-256 of its bytes, so a truncated or
corrupted file is refused with a message instead of resuming from garbage. It is written to a
temporary file in the same folder and renamed over the old one, so a kill during the write
leaves the previous checkpoint intact.
"""

import hashlib
import os
from pathlib import Path

import h5py
import numpy as np

FORMAT = "warpfib-checkpoint-1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from; the message says why."""


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def write_checkpoint(path, scene_text: str, step: int, state: dict):
    """state: name -> numpy array (names may contain '/' for groups)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["scene"] = scene_text
        f.attrs["step"] = int(step)
        for name, value in state.items():
            value = np.asarray(value)
            data = f.create_dataset(name, data=value)
            data.attrs["sha256"] = _digest(value)
        f.flush()
        os.fsync(f.id.get_vfd_handle())
    os.replace(tmp, path)


def read_checkpoint(path) -> tuple:
    """(scene_text, step, state) of a checkpoint; CheckpointError if it is unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CheckpointError(f"{path} is not a warpfib checkpoint ({FORMAT})")
            state = {}

            def load(name, node):
                if isinstance(node, h5py.Dataset):
                    value = node[()]
                    if _digest(value) != node.attrs.get("sha256"):
                        raise CheckpointError(f"{path}: dataset {name} is corrupted (checksum mismatch)")
                    state[name] = value

            f.visititems(load)
            return str(f.attrs["scene"]), int(f.attrs["step"]), state
    except CheckpointError:
        raise
    except (OSError, KeyError) as err:
        raise CheckpointError(f"{path} cannot be read as a checkpoint (truncated or corrupted): {err}") from None
