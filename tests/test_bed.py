"""The bed: twenty d = 6 cylinders settle onto the floor of a closed box and come to rest.

scenes/bed_d6.toml (five layers of four, 1.5 cells apart, large g): 4000 steps, about two
minutes on one CPU core. Every 100 steps: nothing non-finite, no particle outside the box, no
two contacting true-surface points closer than 0.1 cells. At the end the bed rests: the fastest
body moves at under 5 % of the speed the bodies fell at and slower than 1000 steps before (the
last creep still decays; measured 3.2 %), and the top of the pile stays put over the last 500
steps.
"""

from pathlib import Path

import numpy as np

from warpfib.scene import Scene
from warpfib.simulation import Simulation

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "bed_d6.toml"


def test_twenty_cylinders_settle_into_a_resting_bed(device):
    scene = Scene.load(SCENE)
    sim = Simulation(scene, device)
    closest, fastest, top = [], [], {}
    while sim.steps < scene.steps:
        sim.advance(100)
        sim.check_diverged()  # non-finite loads or state, or a particle outside the box, raise
        row = sim.observables()
        closest.append(row["closest_distance"])
        fastest.append(np.linalg.norm(row["velocity"], axis=1).max())
        top[sim.steps] = row["position"][:, 2].max()
    fall = max(fastest)
    print(
        f"closest {min(closest):.3f}, fastest fall {fall:.2e}, at the end {fastest[-1]:.2e}, top {top[sim.steps]:.2f}"
    )
    assert min(closest) > 0.1
    assert fall > 5e-3  # they did fall
    assert fastest[-1] < 0.05 * fall and fastest[-1] < fastest[-11]
    assert abs(top[sim.steps] - top[sim.steps - 500]) < 0.05
    assert top[sim.steps] < 0.8 * top[100]  # the pile came down
