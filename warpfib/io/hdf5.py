"""HDF5 series of a run: one row per output, readable while the run writes and after a kill.

series.h5 is an index: the scene text and derived parameters as attributes and, under
/series, one virtual dataset per quantity, (rows, ...) in output order, whose rows live in
block files beside it, series.d/000000.h5, ... (consecutive rows, about BLOCK_BYTES each). An
output adds its row to the last block, writes that block whole and then the index whole, each
beside itself and renamed over the old one (warpfib.io.atomic). The index maps each block's
rows by count (a selection of its first rows, not the whole block), so a block that already
holds the next row, or rows a resume has cut, still reads as the rows its index declares. So a
reader — `h5py.File(path)` on a live run, or after a kill at any instant — always opens complete
files with every dataset there (the index has them all, with zero rows, before the first row),
every row the index maps is one its block already holds, and whole-dataset reads
(`ds[()]`, `np.asarray(ds)`, `read_direct`) work as slices do. A row costs one block and the
small index, not the whole series. A block holds each quantity as one chunk, compressed (gzip with byte shuffle):
particle rows of a stirred tank, every 0.1 revolutions over 150, fill a few MB, not tens.
`export` writes a series as one self-contained file, for copying it elsewhere.

A run whose fibers break (particles.break_strain) has its per-body rows one per body slot
(empty slots zero; `body_segments` says which slots hold a body) and its breaks, one row each
(BREAK_EVENT), in the index as the dataset EVENTS, rewritten with it: a break is in the file
once the output row or checkpoint after it is, and a resume cuts the events to its checkpoint's
step as it cuts the rows.

Every series dataset has a `units` attribute, the unit of its numbers (lattice units: cell,
step, and the mass unit rho_f cell^3, written "rho cell^3"), and where the scene has [units]
also `si_units` and `si_factor` (value x si_factor = the SI value). Read it with plain h5py,
f["series/position"][:]; keep series.d beside series.h5: a virtual dataset whose block file is
missing reads as its fill value, NaN or -1, so the index names its block files in the `files`
attribute, and `reading_series` (which `warpfib plot` uses) refuses a series that lacks one.
"""

import hashlib
import json
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from warpfib.io import atomic

FORMAT = "warpfib-series-2"
FILES = "files"  # attribute: the files beside series.h5 that its rows live in, paths relative to it
BLOCK_BYTES = 2 << 20  # a block is rewritten at every output of its rows: keep that cheap
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}  # fast: a block is rewritten often

# name: (unit of the stored numbers, SI unit, exponents of the lattice (mass, length, time)
# units in it); None for numbers without a unit (counts, ratios).
SERIES_UNITS = {
    "step": ("step", None, None),
    "time": ("step", "s", (0, 0, 1)),
    "body_force": ("rho cell/step^2 (force per cell volume)", "N/m^3", (1, -2, -2)),
    "superficial_velocity": ("cell/step", "m/s", (0, 1, -1)),
    "position": ("cell", "m", (0, 1, 0)),
    "quaternion": ("1 (x, y, z, w), body to world", None, None),
    "velocity": ("cell/step", "m/s", (0, 1, -1)),
    "omega": ("rad/step", "rad/s", (0, 0, -1)),
    "settling_reynolds": ("1", None, None),
    "contact_pairs": ("1 (count)", None, None),
    "wall_contacts": ("1 (count)", None, None),
    "smallest_gap": ("cell", "m", (0, 1, 0)),
    "closest_distance": ("cell", "m", (0, 1, 0)),
    "largest_contact_force": ("rho cell^4/step^2", "N", (1, 1, -2)),
    "deflection": ("cell", "m", (0, 1, 0)),
    "bending_load": ("rho cell^3/step^2 (force per length)", "N/m", (1, 0, -2)),
    "delta_w": ("1 (per diameter)", None, None),
    "delta_w_magnitude": ("1 (per diameter)", None, None),
    "large_deflection_steps": ("step", None, None),
    "clipped_slope_steps": ("step", None, None),
    "open_joint_steps": ("step", None, None),
    "tip_deflection": ("1 (per length)", None, None),
    "bending_strain_max": ("1 (strain kappa d/2 at the fiber's most bent joint)", None, None),
    "bending_strain_joint": ("1 (joint index: edge 0 ... n_s from body x1 = -l/2; 0 a cantilever's clamp)", None, None),
    "bending_strain_percentiles": (
        "1 (strain: median, 90th and 99th percentile and largest of the fibers' bending_strain_max)",
        None,
        None,
    ),
    "body_segments": ("1 (segments of the body in each slot; 0 an empty slot)", None, None),
    "body_parent": ("1 (the slot a body broke off from; -1 a fiber as built or an empty slot)", None, None),
    "fiber_count": ("1 (count: bodies held)", None, None),
    "mean_length": ("1 (segments: the mean length of the bodies held)", None, None),
    "length_distribution": ("1 (count: bodies of each length in segments, index 0 always 0)", None, None),
    "breaks": ("1 (count: breaks so far)", None, None),
    "impeller_revolutions": ("1 (revolutions)", None, None),
    "impeller_speed": ("1/step (revolutions per step)", "1/s", (0, 0, -1)),
    "torque_fluid": ("rho cell^5/step^2", "N m", (1, 2, -2)),
    "torque_solids": ("rho cell^5/step^2", "N m", (1, 2, -2)),
    "torque_steps": ("rho cell^5/step^2 (fluid, solids per step)", "N m", (1, 2, -2)),
    "power_number_fluid": ("1", None, None),
    "power_number_solids": ("1", None, None),
    "power_number": ("1", None, None),
}


# The breaks of a run whose fibers break (warpfib.breakage), one row each, in the index.
EVENTS = "breakage/events"
BREAK_EVENT = np.dtype(
    [("step", np.int64), ("body", np.int32), ("parent", np.int32), ("joint", np.int32), ("strain", np.float64)]
)
EVENT_UNITS = (
    "step: the step count once the break is in place; body: the slot of the new body; parent: the slot "
    "it broke off from; joint: the joint broken, counted in segments from the parent's body x1 = -l/2 end; "
    "strain: 1 (kappa d/2 at that joint)"
)
EVENT_CHUNK = 4096  # rows of one chunk of the events


def break_events(events) -> np.ndarray:
    """Break events (a structured array with BREAK_EVENT's fields, in any order) as BREAK_EVENT
    rows, copied field by field (numpy casts structured arrays by position, not by name)."""
    events = np.asarray(events)
    rows = np.empty(len(events), BREAK_EVENT)
    for name in BREAK_EVENT.names:
        rows[name] = events[name]
    return rows


class SeriesError(ValueError):
    """A series file that a run cannot continue; the message says why."""


def units_attributes(name: str, scale=None) -> dict:
    """The unit attributes of series `name`; scale: the scene's LatticeUnits or None."""
    if name not in SERIES_UNITS:
        raise KeyError(f"series {name!r} has no entry in warpfib.io.hdf5.SERIES_UNITS: give it its units")
    unit, si_unit, exponents = SERIES_UNITS[name]
    attributes = {"units": unit}
    if scale is not None and si_unit is not None:
        mass, length, time = exponents
        factor = scale.scale("mass") ** mass * scale.scale("length") ** length * scale.scale("time") ** time
        attributes |= {"si_units": si_unit, "si_factor": factor}
    return attributes


@contextmanager
def reading(path, format_name: str, error, what: str):
    """A warpfib HDF5 file of `format_name` open for reading; `error` (a ValueError class), in one
    line, if it is missing, of another kind, or cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path} is missing")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != format_name:
                raise error(f"{path} is not a warpfib {what} ({format_name})")
            yield f
    except error:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise error(f"{path} cannot be read as a {what} (truncated or corrupted): {reason}") from None


def _fill(dtype) -> object:
    return np.nan if np.issubdtype(dtype, np.floating) else -1


class SeriesFile:
    """The series of one run; `append` adds a row and leaves both files complete on disk."""

    def __init__(self, path, scene_text: str, derived: dict, template: dict, scale=None, breakage=False):
        """A new series without rows (replacing any at `path`) whose rows have the names, types
        and shapes of `template` (a row, e.g. the first; its values are not written); with
        `breakage`, and its EVENTS dataset without rows."""
        self.path = Path(path)
        self.events = np.zeros(0, BREAK_EVENT) if breakage else None
        self.scale = scale
        self.attributes = {"format": FORMAT, "scene": scene_text, "derived": json.dumps(derived, default=float)}
        for key, value in derived.items():
            if isinstance(value, (int, float, str, bool, np.integer, np.floating)):
                self.attributes[key] = value
        self.layout = {name: (value.dtype, value.shape) for name, value in _arrays(template).items()}
        for name in self.layout:
            units_attributes(name)  # every series has its units before it is written
        self.blocks = []  # [file name, first row, rows], the last one open for more rows
        self.current = {name: [] for name in self.layout}  # name -> rows of the last block
        self.closed = {}  # file name -> digest of the rows of a block that takes no more
        self.rows = 0
        atomic.parts_folder(self.path).mkdir(exist_ok=True)
        self._write_index()
        self._remove_unused_blocks()

    @classmethod
    def reopen(cls, path, keep_rows: int, scale=None, step=None) -> "SeriesFile":
        """An existing series to append to, cut to its first `keep_rows` rows (those before the
        checkpoint a run resumes from) and its break events to those up to that checkpoint's
        `step`; `check` it first."""
        self = cls.__new__(cls)
        self.path, self.scale = Path(path), scale
        with h5py.File(self.path, "r") as f:
            self.attributes = {key: f.attrs[key] for key in f.attrs if key not in ("rows", "blocks")}
            self.layout = {name: (data.dtype, data.shape[1:]) for name, data in f["series"].items()}
            blocks = json.loads(f.attrs["blocks"])
            self.events = break_events(f[EVENTS][:]) if EVENTS in f else None
        if self.events is not None and step is not None:
            self.events = self.events[self.events["step"] <= step]
        self.blocks = [[name, start, min(rows, keep_rows - start)] for name, start, rows in blocks if start < keep_rows]
        self.current = {name: [] for name in self.layout}
        self.closed = {}
        for number, (name, _, rows) in enumerate(self.blocks):
            held = _block_rows(atomic.parts_folder(self.path) / name, self.layout, rows)
            if number + 1 < len(self.blocks):
                self.closed[name] = _rows_digest(held)
            else:
                self.current = {key: list(values) for key, values in held.items()}
        self.rows = keep_rows
        self._write_index()
        self._remove_unused_blocks()
        return self

    @staticmethod
    def check(path, scene_text: str, rows: int, last_step: int, digests: dict):
        """SeriesError unless `path` is a series of this scene whose first `rows` rows are all
        there, the last of them at step `last_step`, and are the rows the run wrote: `digests`
        (block path in the run directory -> digest, as `digests` gave them). Reads only."""
        path = Path(path)
        with reading(path, FORMAT, SeriesError, "series") as f:
            if f.attrs["scene"] != scene_text:
                raise SeriesError(f"{path} belongs to another scene than the checkpoint")
            if int(f.attrs["rows"]) < rows:
                raise SeriesError(f"{path} holds {int(f.attrs['rows'])} rows; the checkpoint needs {rows}")
            layout = {name: (data.dtype, data.shape[1:]) for name, data in f["series"].items()}
            found = {}
            for name, start, count in json.loads(f.attrs["blocks"]):
                needed = min(count, rows - start)
                if needed > 0:
                    block = atomic.parts_folder(path) / name
                    found[_key(block)] = _rows_digest(_block_rows(block, layout, needed))
            for name in sorted(found.keys() | digests.keys()):
                if found.get(name) != digests.get(name):
                    raise SeriesError(
                        f"{path.parent / name} differs from the rows the run wrote up to its "
                        f"checkpoint (checksum mismatch)"
                    )
            if rows and int(f["series/step"][rows - 1]) != last_step:
                raise SeriesError(f"{path}: row {rows - 1} is not step {last_step} where the checkpoint expects it")

    def digests(self) -> dict:
        """Block path in the run directory (series.d/000000.h5) -> digest of the rows it holds."""
        folder = atomic.parts_folder(self.path)
        found = {_key(folder / name): digest for name, digest in self.closed.items()}
        if self.blocks:
            found[_key(folder / self.blocks[-1][0])] = self._current_digest()
        return found

    def append(self, row: dict, events=None):
        """Add one output row: name -> scalar or array, with the names and shapes of the template;
        and the break `events` since the last row (a series with breakage)."""
        row = _arrays(row)
        events = self._checked_events(events)
        if row.keys() != self.layout.keys():
            raise ValueError(f"series row has {sorted(row)}; the series holds {sorted(self.layout)}")
        for name, value in row.items():
            if value.shape != self.layout[name][1]:
                raise ValueError(f"series {name} has shape {value.shape}; its rows are {self.layout[name][1]}")
        row_bytes = sum(value.nbytes for value in row.values())
        if not self.blocks or (self.blocks[-1][2] and (self.blocks[-1][2] + 1) * row_bytes > BLOCK_BYTES):
            if self.blocks:
                self.closed[self.blocks[-1][0]] = self._current_digest()
            self.blocks.append([f"{len(self.blocks):06d}.h5", self.rows, 0])
            self.current = {name: [] for name in self.layout}
        for name, value in row.items():
            self.current[name].append(value.astype(self.layout[name][0]))
        self.blocks[-1][2] += 1
        self.rows += 1
        atomic.replace(atomic.parts_folder(self.path) / self.blocks[-1][0], self._write_block)
        self._add_events(events)
        self._write_index()

    def append_events(self, events):
        """Add break events without a row (those before a checkpoint between outputs); the
        index is rewritten only where there are any."""
        events = self._checked_events(events)
        if len(events):
            self._add_events(events)
            self._write_index()

    def _checked_events(self, events) -> np.ndarray:
        if events is None:
            return np.zeros(0, BREAK_EVENT)
        if self.events is None:
            raise ValueError(f"break events given for a series without {EVENTS}")
        return break_events(events)

    def _add_events(self, events: np.ndarray):
        if len(events):
            self.events = np.concatenate([self.events, events])

    def _current_digest(self) -> str:
        return _rows_digest({name: np.stack(rows) for name, rows in self.current.items()})

    def _write_block(self, temporary):
        with atomic.hdf5_file(temporary) as f:
            for name, rows in self.current.items():
                data = np.stack(rows)
                f.create_dataset(name, data=data, **_compressed(data.shape))

    def _write_index(self):
        atomic.replace(self.path, self._index)

    def _index(self, temporary):
        folder = atomic.parts_folder(self.path).name
        with atomic.hdf5_file(temporary) as f:
            f.attrs.update(self.attributes)
            f.attrs["rows"] = self.rows
            f.attrs["blocks"] = json.dumps(self.blocks)
            f.attrs[FILES] = json.dumps([f"{folder}/{block}" for block, _, _ in self.blocks])
            group = f.create_group("series")
            for name, (dtype, shape) in self.layout.items():
                layout = h5py.VirtualLayout(shape=(self.rows, *shape), dtype=dtype)
                for block, start, rows in self.blocks:
                    # the first `rows` rows, selected by count: the block may already hold one more
                    source = h5py.VirtualSource(f"{folder}/{block}", name, shape=(rows, *shape))
                    layout[start : start + rows] = source[:rows]
                data = group.create_virtual_dataset(name, layout, fillvalue=_fill(dtype))
                data.attrs.update(units_attributes(name, self.scale))
            if self.events is not None:
                _write_events(f, self.events)

    def _remove_unused_blocks(self):
        used = {block for block, _, _ in self.blocks}
        for path in atomic.parts_folder(self.path).iterdir():
            if path.name not in used:
                path.unlink(missing_ok=True)


@contextmanager
def reading_series(path):
    """The series at `path` open for reading (h5py.File), once every block file it reads its
    rows from is there beside it; SeriesError (one line) naming the missing ones."""
    path = Path(path)
    with reading(path, FORMAT, SeriesError, "series") as f:
        missing = [name for name in json.loads(f.attrs.get(FILES, "[]")) if not (path.parent / name).is_file()]
        if missing:
            shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
            raise SeriesError(
                f"{path} reads its rows from files beside it that are missing: {shown} "
                f"(copy {atomic.parts_folder(path).name}/ with it)"
            )
        yield f


def export(path, out):
    """The series at `path` (also of a live run) as one file at `out` without block files: its
    attributes and /series datasets with their units, each chunked by rows and compressed."""
    with reading_series(path) as f, h5py.File(out, "w") as g:
        g.attrs.update({key: value for key, value in f.attrs.items() if key not in ("blocks", FILES)})
        group = g.create_group("series")
        for name, data in f["series"].items():
            values = data[:]
            rows = max(1, min(len(values), BLOCK_BYTES // max(1, values[:1].nbytes)))
            copy = group.create_dataset(name, data=values, **_compressed((rows, *values.shape[1:])))
            copy.attrs.update(data.attrs)
        if EVENTS in f:
            _write_events(g, f[EVENTS][:])


def _write_events(f, events):
    """The EVENTS dataset of `f`, resizable (rows unlimited) and chunked as a growing log is."""
    data = f.create_dataset(EVENTS, data=events, maxshape=(None,), chunks=(EVENT_CHUNK,), **COMPRESSION)
    data.attrs["units"] = EVENT_UNITS


def _arrays(row: dict) -> dict:
    return {name: np.asarray(value) for name, value in row.items()}


def _compressed(chunk: tuple) -> dict:
    """Keywords of create_dataset for chunks of this shape, compressed; none for empty data."""
    return {"chunks": chunk, **COMPRESSION} if all(chunk) else {}


def _rows_digest(rows: dict) -> str:
    """SHA-256 over the names, types, shapes and bytes of a block's rows (name -> array)."""
    digest = hashlib.sha256()
    for name in sorted(rows):
        values = np.ascontiguousarray(rows[name])
        digest.update(f"{name} {values.dtype.str} {values.shape}\n".encode())
        digest.update(values.tobytes())
    return digest.hexdigest()


def _key(block: Path) -> str:
    """The path of a block file in the run directory: series.d/000000.h5."""
    return f"{block.parent.name}/{block.name}"


def _block_rows(path: Path, layout: dict, rows: int) -> dict:
    """The first `rows` rows of each series in the block at `path`; SeriesError if it lacks them."""
    if not path.is_file():
        raise SeriesError(f"{path} is missing")
    try:
        with h5py.File(path, "r") as f:
            held = {}
            for name, (dtype, shape) in layout.items():
                if name not in f or f[name].shape[0] < rows or (f[name].dtype, f[name].shape[1:]) != (dtype, shape):
                    raise SeriesError(f"{path} lacks rows of {name}")
                held[name] = f[name][:rows]
            return held
    except OSError as err:
        raise SeriesError(f"{path} cannot be read (truncated or corrupted): {atomic.reason(err)}") from None
