"""Run outputs: HDF5 series (and, later, USD playback)."""
