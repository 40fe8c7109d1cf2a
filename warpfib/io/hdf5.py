"""HDF5 run file: the scene and derived parameters as attributes, appendable time series.

Every `append` extends each series by one row and flushes, so a run that is killed loses
at most the rows since its last output.
"""

import json

import h5py
import numpy as np


class SeriesFile:
    """One HDF5 file per run; series live under /series/<name>, one row per output."""

    def __init__(self, path, scene_text: str, derived: dict):
        self.path = path
        self.file = h5py.File(path, "w")
        self.file.attrs["scene"] = scene_text
        self.file.attrs["derived"] = json.dumps(derived, default=float)
        for key, value in derived.items():
            if isinstance(value, (int, float, str, bool, np.integer, np.floating)):
                self.file.attrs[key] = value
        self.series = self.file.create_group("series")

    @classmethod
    def reopen(cls, path, after_step: int) -> "SeriesFile":
        """Open an existing run's series to append to, dropping rows later than `after_step`
        (written after the checkpoint a run resumes from)."""
        self = cls.__new__(cls)
        self.path = path
        self.file = h5py.File(path, "r+")
        self.series = self.file["series"]
        keep = int(np.count_nonzero(self.series["step"][:] <= after_step))
        for data in self.series.values():
            data.resize(keep, axis=0)
        self.file.flush()
        return self

    @property
    def rows(self) -> int:
        return self.series["step"].shape[0] if "step" in self.series else 0

    def append(self, row: dict):
        """Append one output row: name -> scalar or array (same shape every row)."""
        for name, value in row.items():
            value = np.asarray(value)
            if name not in self.series:
                self.series.create_dataset(
                    name,
                    shape=(0, *value.shape),
                    maxshape=(None, *value.shape),
                    dtype=value.dtype,
                    chunks=(64, *value.shape),
                    compression="gzip",
                    compression_opts=4,
                )
            data = self.series[name]
            data.resize(data.shape[0] + 1, axis=0)
            data[-1] = value
        self.file.flush()

    def close(self):
        if self.file.id.valid:
            self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
