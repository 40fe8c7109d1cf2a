"""Whether this tree steps today's scenes bit for bit as another tree does, for a refactor that
must change no result:

    python tools/same_states.py --other /path/to/other/tree

runs each of CASES for a few steps on the CPU, once with this tree's warpfib and once with the
other's (a checkout or a `git archive` export, with its warpfib/kernels link), and compares every
state array (`Simulation.state`) and the bodies' fluid loads. Prints the cases and the arrays
that differ; exits 1 if any does.
"""

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]
FLEXIBLE = ["particles.rigid=false", "particles.bending_stiffness=2000.0"]
# name: (scene, --set assignments, steps): rigid and flexible bodies, with contacts, an
# impeller, a held flow, the rod and the paper beam
CASES = {
    "tank_rigid": ("scenes/ci_tank.toml", [], 12),
    "tank_rod": ("scenes/ci_tank.toml", [*FLEXIBLE, "particles.segments=4"], 24),
    "settling_rod": ("scenes/ci_settling.toml", [*FLEXIBLE, "particles.segments=6"], 12),
    "settling_paper": ("scenes/ci_settling.toml", [*FLEXIBLE, "particles.segments=6", 'particles.bending="paper"'], 8),
    "channel": ("scenes/ci_microchannel.toml", [], 12),
}


def dump(path: str):
    """Run CASES with the warpfib on the import path; save their arrays to `path`."""
    import warp as wp

    from warpfib.scene import Scene
    from warpfib.simulation import Simulation

    wp.config.quiet = True
    arrays = {}
    for name, (scene, assignments, steps) in CASES.items():
        sim = Simulation(Scene.load(HERE / scene, assignments), "cpu")
        sim.advance(steps)
        arrays |= {f"{name}:{key}": np.asarray(value) for key, value in sim.state().items()}
        arrays[f"{name}:loads"] = np.concatenate(sim.hydrodynamic_loads(), axis=1)
    np.savez(path, **arrays)


def states(tree: Path, path: Path):
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, __file__, "--dump", str(path)], env=env, cwd=tree, check=True)
    return np.load(path)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--other", type=Path, help="the tree to compare this one with")
    parser.add_argument("--dump", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.dump:
        return dump(args.dump)
    if args.other is None:
        parser.error("give --other")
    with tempfile.TemporaryDirectory() as tmp:
        mine, other = states(HERE, Path(tmp, "mine.npz")), states(args.other.resolve(), Path(tmp, "other.npz"))
        keys = sorted(set(mine.files) | set(other.files))
        differ = [k for k in keys if k not in mine or k not in other or not np.array_equal(mine[k], other[k], True)]
    print(f"{len(CASES)} cases ({', '.join(CASES)}), {len(keys)} arrays; differing: {differ or 'none'}")
    sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
