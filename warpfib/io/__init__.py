"""Run outputs: HDF5 series, checkpoints, USD playback."""
