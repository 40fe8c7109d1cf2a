"""Warnings of a parsed scene: risky but allowed choices, one named check each.

A check takes the `Scene` and returns its sentences (none when all is well); `Scene.warnings()`
runs every check in WARNINGS, in order, so a new warning is one function and one entry there.
Refusals are not here: a scene reader refuses what one key allows (warpfib.scene.sections),
`warpfib.preflight` what a run needs beyond the scene.
"""

from warpfib import stability
from warpfib.scene.placement import proximity_warnings

TAU_NEAR_HALF = 0.02
TAU_HIGH = 2.0
MACH_LIMIT = 0.1
# The fastest closing speed (cells a step) the contact tests drive bodies into each other at
# (tests/test_contacts.py -k impacts): a d = 6 cylinder end-on and rim-first onto a plate, and a
# plate onto the cylinder, keep their true-surface points apart; at 0.3 the plate meets the rim.
MAX_CLOSING_SPEED = 0.25


def tau_near_half(scene) -> list:
    tau = scene.fluid.tau
    if tau - 0.5 >= TAU_NEAR_HALF:
        return []
    return [f"fluid.tau = {tau:g} is within {TAU_NEAR_HALF} of 1/2: the lattice nears its stability limit"]


def tau_high(scene) -> list:
    tau = scene.fluid.tau
    if tau <= TAU_HIGH:
        return []
    return [
        (
            f"fluid.tau = {tau:g} is above {TAU_HIGH:g}: BGK wall slip grows as (tau - 1/2)^2 and immersed-boundary "
            "surfaces blur; accuracy drops"
        )
    ]


def mach(scene) -> list:
    if scene.mach() <= MACH_LIMIT:
        return []
    speeds = scene.speeds()
    fastest = max(speeds, key=speeds.get)
    return [
        (
            f"Mach estimate {scene.mach():.3g} ({fastest} {speeds[fastest]:.3g}) is above {MACH_LIMIT}: "
            "compressibility errors (~ Ma^2) show; slow the lattice down (smaller lattice speeds, or for fixed "
            "dimensionless groups a smaller tau or a larger d)"
        )
    ]


def marker_spacing(scene) -> list:
    spacing = scene.forcing.marker_spacing
    if spacing <= 1.0:
        return []
    return [f"forcing.marker_spacing = {spacing:g} is above 1 cell: fluid leaks between markers"]


def proximity(scene) -> list:
    """Particles that start in contact; none for a settled bed, which is in contact at rest."""
    if scene.particles is None or not scene.contacts.enabled or scene.particles.settled:
        return []
    return proximity_warnings(scene.particles, scene.domain)


def closing_speed(scene) -> list:
    """Two bodies head-on at the fastest speed the scene drives, against what contacts are tested at."""
    speeds = scene.speeds()
    if scene.particles is None or not scene.contacts.enabled or not speeds:
        return []
    fastest = max(speeds, key=speeds.get)
    closing = 2.0 * speeds[fastest]
    if closing <= MAX_CLOSING_SPEED:
        return []
    return [
        (
            f"particles may close in at {closing:.3g} cells a step (twice the {fastest} {speeds[fastest]:.3g}), above "
            f"the {MAX_CLOSING_SPEED:g} that contacts are tested at: bodies may pass into each other; slow the scene "
            "down as for the Mach limit"
        )
    ]


def stability_margin(scene) -> list:
    """Limits of the measured stability map that the scene comes near (those it crosses are
    refused by warpfib.preflight)."""
    return [finding.message for finding in stability.assess(scene) if not finding.diverges]


WARNINGS = (tau_near_half, tau_high, mach, marker_spacing, proximity, closing_speed, stability_margin)
