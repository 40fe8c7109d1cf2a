"""Torque of immersed boundaries against an analytic solution and the walls' momentum exchange,
and the tank's power check split in its two errors.

The runs print what they assert (python -m pytest -q -s tests/test_torque.py).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from momentum_exchange import WallLoad

from warpfib.fluid import Fluid, LatticeConfig
from warpfib.immersed import ImmersedBoundary
from warpfib.markers import cylinder_template
from warpfib.scene import Scene
from warpfib.markers import RETRACTION
from warpfib.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
sys.path.insert(0, str(ROOT / "tools"))
from tank_energy import balance, order, scaled  # noqa: E402  (the power check's own runs)

SIDE_WALLS = {face: "wall" for face in ("x-", "x+", "y-", "y+")}


def vertical_shell(radius, height, spacing, shift):
    """Side markers of a cylinder about z from z = 0 to `height` (markers.cylinder_template, axis
    turned from body x to z), moved `shift` outward along their normals; positions, normals, areas."""
    t = cylinder_template(2.0 * radius, height, spacing)
    side = np.abs(t.normals[:, 0]) < 0.5
    to_z = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # (x, y, z) = body (y, z, x)
    normals = t.normals[side].astype(np.float64) @ to_z.T
    positions = t.positions[side].astype(np.float64) @ to_z.T + [0.0, 0.0, 0.5 * height] + shift * normals
    return positions, normals, t.areas[side].astype(np.float64)


def taylor_couette(r1, r2, device, height=3, tip_speed=0.01, tau=1.0, spacing=0.5):
    """Rotor of radius r1 turning in a stationary ring of radius r2 (both immersed boundaries of
    the default forcing, markers retracted into their solids), periodic along the axis, side walls
    3 cells beyond the ring; run to steady state (6 diffusion times of the gap). Returns the torque
    per length on the fluid of rotor and ring, the walls' torque per length, and the analytic
    4 pi mu omega r1^2 r2^2 / (r2^2 - r1^2)."""
    n = int(2 * r2 + 6)
    fluid = Fluid(LatticeConfig((n, n, height), tau, faces=SIDE_WALLS, force_field=True), device)
    fluid.set_equilibrium()
    centre = np.array([0.5 * n, 0.5 * n, 0.0])
    rotor, _, rotor_areas = vertical_shell(r1, height, spacing, -RETRACTION)
    ring, _, ring_areas = vertical_shell(r2, height, spacing, RETRACTION)  # its solid lies outside
    omega = tip_speed / r1
    velocity = np.concatenate([omega * np.stack([-rotor[:, 1], rotor[:, 0], np.zeros(len(rotor))], 1), 0.0 * ring])
    starts = [0, len(rotor), len(rotor) + len(ring)]
    ib = ImmersedBoundary(fluid, np.concatenate([rotor_areas, ring_areas]), starts, [0, 1])
    d = fluid.device
    arrays = [
        wp.array(a.astype(np.float32), dtype=wp.vec3, device=d)
        for a in (np.concatenate([rotor, ring]) + centre, velocity, np.stack([centre, centre]))
    ]
    nu = fluid.config.viscosity
    for _ in range(int(6 * (r2 - r1) ** 2 / nu)):
        ib.apply(*arrays)
        fluid.step()
    walls = WallLoad(fluid, centre).measure()[1][2] / height
    ib.apply(*arrays)
    rotor_torque, ring_torque = -ib.segment_torque.numpy()[:, 2].astype(np.float64) / height
    exact = 4.0 * math.pi * nu * omega * r1**2 * r2**2 / (r2**2 - r1**2)
    return rotor_torque, ring_torque, walls, exact


def test_rotor_torque_in_a_taylor_couette_gap_approaches_the_analytic_torque(device):
    """Gap r2 - r1 = 4 and 8 cells (r2 = 2 r1): the rotor's torque per length within 6 % and 3 %
    of 4 pi mu omega r1^2 r2^2 / (r2^2 - r1^2) (measured -3.7 % and -2.3 %), the finer closer by
    at least a third. At steady state the torques on the fluid add up to what the walls take
    (the ring's exceeds the rotor's: its thin shell also drags the liquid outside it backward)."""
    errors = []
    for r1, tolerance in ((4, 0.06), (8, 0.03)):
        rotor, ring, walls, exact = taylor_couette(r1, 2 * r1, device)
        errors.append(rotor / exact - 1.0)
        print(
            f"r1 = {r1}, r2 = {2 * r1}: rotor {rotor:.5e}, ring {ring:.5e}, walls {walls:.5e}, analytic {exact:.5e} "
            f"({100 * errors[-1]:+.2f} %)"
        )
        assert abs(errors[-1]) < tolerance
        assert rotor + ring == pytest.approx(walls, abs=1e-5 * rotor)
    assert abs(errors[1]) < abs(errors[0]) * 2.0 / 3.0


def test_tank_drive_torque_leaves_through_the_walls(device):
    """scenes/ci_tank_single.toml (the shaft meets the lid) after one revolution: over the next
    quarter revolution (the four blades' period) the impeller's mean drive torque equals the mean
    torque about the axis the walls take by bounce-back momentum exchange within 0.1 % (measured
    0.003 %): the recorded torque is the one the liquid receives, and the liquid's angular
    momentum is periodic."""
    scene = Scene.load(SCENES / "ci_tank_single.toml")
    sim = Simulation(scene, device)
    quarter = round(0.25 / scene.impeller.revolutions_per_step)
    sim.advance(4 * quarter)
    sim.observables()  # forget the torques so far
    walls, taken = WallLoad(sim.fluid, scene.impeller.centre), []
    for _ in range(quarter):
        taken.append(walls.measure()[1][2])  # what the next streaming hands the walls
        sim.step()
    drive = sim.impeller.drive_torque()[:, 0]
    assert len(drive) == quarter
    taken = np.mean(taken)
    print(f"drive torque {drive.mean():.6e}, walls {taken:.6e} ({100 * (taken / drive.mean() - 1):+.4f} %)")
    assert taken == pytest.approx(drive.mean(), rel=1e-3)


# The power check's errors 1 - ratio at D = 12 and their orders from D = 12 to 24, measured on the
# CPU with `python tools/tank_energy.py --device cpu --scale 1 2`: slip = sum F.u / 2 pi N Gamma,
# estimator = dissipation / sum F.u.
POWER_ERRORS = {"slip": (0.0396, 0.52), "estimator": (0.0829, 0.94)}
POWER_MARGIN = 1.15  # on the bound e_12 (12 / D)^p


def power_bound(key: str, diameter: float) -> float:
    error, p = POWER_ERRORS[key]
    return POWER_MARGIN * error * (12.0 / diameter) ** p


def check_power_split(result: dict):
    for key in POWER_ERRORS:
        error, bound = 1.0 - result[key], power_bound(key, result["diameter"])
        print(f"D = {result['diameter']:g}: {key} {result[key]:.4f}, error {error:.4f} (bound {bound:.4f})")
        assert 0.0 < error <= bound


def test_power_check_splits_into_slip_and_estimator_errors(device):
    """D = 12 (scenes/ci_tank_single.toml), the second revolution: the immersed boundary's slip
    (the force field's power below the drive's) and the dissipation estimator's deficit (the strain
    jumps across the blades) are each positive and within their bound e_12 (12 / D)^p."""
    check_power_split(balance(scaled(1), device))


# Orders measured on an H200 with `python tools/tank_energy.py --device cuda:0 --scale 1 2 4`:
# from D = 12 to 24 slip 0.52, estimator 0.94; from 24 to 48 slip 1.10, estimator 0.65; over the
# whole range 0.81 and 0.80. Neither order is constant at these sizes, so the bounds are an order
# of at least ORDER_STEP between neighbouring scales and ORDER_RANGE from 12 to 48.
ORDER_STEP, ORDER_RANGE = 0.4, 0.7


def test_power_check_errors_converge_at_their_orders(cuda_device):
    """D = 12, 24, 48: each error positive and falling with D, at an order of at least ORDER_STEP
    from each scale to the next and ORDER_RANGE from the first to the last."""
    results = [balance(scaled(scale), cuda_device) for scale in (1, 2, 4)]
    for key in POWER_ERRORS:
        assert all(0.0 < 1.0 - result[key] for result in results)
        for coarse, fine in [*zip(results, results[1:]), (results[0], results[-1])]:
            measured = order(coarse, fine, key)
            print(f"{key} order from D = {coarse['diameter']:g} to {fine['diameter']:g}: {measured:.2f}")
            assert measured >= (ORDER_RANGE if fine["diameter"] / coarse["diameter"] > 2 else ORDER_STEP)
