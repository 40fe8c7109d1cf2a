"""Checkpoints: the full state of a run in one HDF5 file, written atomically, read with checks.

A checkpoint holds the scene text, the step, where the run is headed (target step, device),
what its outputs held when it was written (series rows, the step of the last output, a digest
of the rows and frames in each of their part files), and
every evolving array (populations, body state, coupling memory) as datasets. Each dataset
carries the SHA-256 of its bytes, and the file carries one SHA-256 over all of that — the
attributes, the names, types and shapes of the datasets and their digests — so an edited step,
a removed dataset or a damaged tail is refused with a message instead of resuming from
garbage. The checkpoint of step 0 holds the whole start too: the scene text does not give it
where a run starts from a bed (`warpfib run --from-bed`), and a resume must rebuild it exactly.
It is written beside the old one and renamed over it (warpfib.io.atomic), so a kill or a full
disk during the write leaves the previous checkpoint as it was.
"""

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from warpfib.io import atomic
from warpfib.io.hdf5 import reading

FORMAT = "warpfib-checkpoint-2"


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from; the message says why."""


@dataclass(frozen=True)
class Checkpoint:
    """scene: the scene text; step: the step of `state`; target: the step the run is to reach;
    device: the Warp device it ran on; rows: series rows written up to this step, the last at
    step `last_output` (-1: none yet); outputs: the output files the run writes (names in the
    run directory); state: name -> numpy array (names may hold '/' for groups); digests: part
    file of an output (path in the run directory, e.g. series.d/000000.h5) -> SHA-256 of what it
    held up to this checkpoint, which a resume checks before it writes."""

    scene: str
    step: int
    target: int
    device: str
    rows: int
    last_output: int
    outputs: tuple
    state: dict = field(default_factory=dict)
    digests: dict = field(default_factory=dict)

    def attributes(self) -> dict:
        attributes = {
            "format": FORMAT,
            "scene": self.scene,
            "step": int(self.step),
            "target": int(self.target),
            "device": str(self.device),
            "rows": int(self.rows),
            "last_output": int(self.last_output),
            "outputs": json.dumps(list(self.outputs)),
        }
        if self.digests:  # none in a bed file, or before the first output
            attributes["digests"] = json.dumps(self.digests, sort_keys=True)
        return attributes


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _manifest_digest(attributes: dict, datasets: dict) -> str:
    """SHA-256 over the attributes and, per dataset, its name, type, shape and digest."""
    listing = [[name, data["dtype"], list(data["shape"]), data["sha256"]] for name, data in sorted(datasets.items())]
    text = json.dumps({"attributes": attributes, "datasets": listing}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def write_checkpoint(path, checkpoint: Checkpoint):
    """Write `checkpoint` to `path` atomically (OutputError if it cannot be written)."""
    attributes = checkpoint.attributes()
    arrays = {name: np.asarray(value) for name, value in checkpoint.state.items()}
    described = {name: {"dtype": a.dtype.str, "shape": a.shape, "sha256": _digest(a)} for name, a in arrays.items()}

    def write(temporary):
        with atomic.hdf5_file(temporary) as f:
            f.attrs.update(attributes)
            f.attrs["sha256"] = _manifest_digest(attributes, described)
            for name, value in arrays.items():
                f.create_dataset(name, data=value).attrs["sha256"] = described[name]["sha256"]

    atomic.replace(path, write)


def read_checkpoint(path) -> Checkpoint:
    """The checkpoint at `path`; CheckpointError if it is missing, damaged or edited."""
    path = Path(path)
    with reading(path, FORMAT, CheckpointError, "checkpoint") as f:
        state, described = {}, {}

        def load(name, node):
            if isinstance(node, h5py.Dataset):
                value = node[()]
                if _digest(value) != node.attrs.get("sha256"):
                    raise CheckpointError(f"{path}: dataset {name} is corrupted (checksum mismatch)")
                state[name] = value
                described[name] = {"dtype": value.dtype.str, "shape": value.shape, "sha256": node.attrs["sha256"]}

        f.visititems(load)
        checkpoint = Checkpoint(
            scene=str(f.attrs["scene"]),
            step=int(f.attrs["step"]),
            target=int(f.attrs["target"]),
            device=str(f.attrs["device"]),
            rows=int(f.attrs["rows"]),
            last_output=int(f.attrs["last_output"]),
            outputs=tuple(json.loads(f.attrs["outputs"])),
            state=state,
            digests=json.loads(f.attrs.get("digests", "{}")),
        )
        if _manifest_digest(checkpoint.attributes(), described) != f.attrs.get("sha256"):
            raise CheckpointError(
                f"{path} was altered after it was written (its attributes or its set of "
                "datasets do not match its checksum)"
            )
    if checkpoint.step < 0 or checkpoint.step > checkpoint.target:
        raise CheckpointError(f"{path} is inconsistent: step {checkpoint.step}, target {checkpoint.target}")
    # a checkpoint follows the outputs it counts: rows only once an output was written, the last
    # no later than the checkpoint's own step (so a forged one with a valid checksum is refused)
    if checkpoint.last_output > checkpoint.step or (checkpoint.rows > 0) != (checkpoint.last_output >= 0):
        raise CheckpointError(
            f"{path} is inconsistent: step {checkpoint.step}, {checkpoint.rows} series rows, the "
            f"last at step {checkpoint.last_output}"
        )
    if not state:
        raise CheckpointError(
            f"{path} holds no state at step {checkpoint.step}, so the run's start (the "
            "scene's placement or a bed's) cannot be rebuilt; start the run again"
        )
    return checkpoint
