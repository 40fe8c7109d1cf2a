"""The names of what a run directory holds (what each file records: warpfib.run), shared by
the run that writes them, the checks made before it (warpfib.preflight) and their readers."""

SCENE_FILE = "scene.toml"
SERIES_FILE = "series.h5"
PLAYBACK_FILE = "playback.usd"
CHECKPOINT_FILE = "checkpoint.h5"
PLOTS_FOLDER = "plots"
