"""`warpfib run`: a scene stepped to its end with progress, series written as it goes.

The HDF5 series is flushed at every output interval, so a crash or Ctrl-C loses at most one
interval; Ctrl-C stops cleanly after the step in flight and says what was kept.
"""

import time
from pathlib import Path

import numpy as np
import warp as wp
from tqdm import tqdm

from warpfib.io.hdf5 import SeriesFile
from warpfib.simulation import Simulation


def run(scene, device=None, out_dir=None, steps=None, progress=True) -> Path:
    """Run `scene`; returns the path of the HDF5 series file."""
    sim = Simulation(scene, device)
    total = scene.steps if steps is None else int(steps)
    interval = scene.output.interval
    out = Path(out_dir or scene.output.dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "series.h5"
    derived = scene.derived() | {"device": str(sim.device), "steps": total}
    cells = sim.fluid.cells
    with SeriesFile(path, scene.text, derived) as series:
        series.append(sim.observables())
        bar = tqdm(total=total, unit="step", disable=not progress, dynamic_ncols=True)
        start = time.perf_counter()
        try:
            while sim.steps < total:
                chunk = min(interval - sim.steps % interval, total - sim.steps)
                sim.advance(chunk)
                sim.check_finite()
                if sim.steps % interval == 0 or sim.steps == total:
                    series.append(sim.observables())
                wp.synchronize_device(sim.device)
                elapsed = time.perf_counter() - start
                bar.update(chunk)
                bar.set_postfix(MLUPS=f"{cells * sim.steps / elapsed / 1e6:.1f}", t=f"{sim.steps}", refresh=False)
        except KeyboardInterrupt:
            bar.close()
            print(f"interrupted at step {sim.steps}: series up to the last output kept in {path}")
            raise
        bar.close()
        last = sim.observables()
        if "settling_reynolds" in last:
            print(f"step {sim.steps}: settling Reynolds number {np.array2string(last['settling_reynolds'], precision=4)}")
    print(f"wrote {path}")
    return path
