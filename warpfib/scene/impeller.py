"""The [impeller] section: a pitched-blade turbine on the tank axis (Derksen 2020, §4, Fig. 1c).

The paper gives the impeller's diameter D, its height (z ≈ H/2), four blades at 45° pumping
down and its speed (one revolution in 4000 steps, ramped up over the first); hub, shaft, blade
width and thickness it leaves open, so they are keys here with defaults of a standard
pitched-blade turbine (blade width W = D/5, hub D/5, shaft D/10). Lengths are in cells.
"""

import dataclasses
import math
from dataclasses import dataclass

from warpfib import units
from warpfib.scene.tables import SceneError, Table, positive

IMPELLER_KEYS = (
    "diameter",
    "steps_per_revolution",
    "ramp_steps",
    "clearance",
    "blades",
    "pitch",
    "blade_width",
    "blade_thickness",
    "hub_diameter",
    "hub_height",
    "shaft_diameter",
)
MIN_CELLS = 2.0  # thinner blades hold markers on opposite faces closer than the trilinear stencil
# Cells: a thinner hub or shaft has one stencil across it, and its forcing grows unstable at
# large tau (a fixed d = 2 cylinder blows up at tau = 1.5, d = 3 does not).
MIN_ROD = 3.0
WALL_GAP = 1.0  # cells the blades and hub keep from the walls (the forcing stencil's reach)


@dataclass(frozen=True)
class ImpellerSettings:
    """A down-pumping pitched-blade turbine turning about +z (counter-clockwise seen from above).

    centre: (x, y, z) of the hub centre, on the tank axis at height `clearance`; lid: z of the
    top wall the shaft runs up to. Blade k points along azimuth 2πk/blades at angle 0; its
    leading edge is the upper one, so that its front face pushes the liquid down. The speed
    ramps linearly from 0 to N = 1/steps_per_revolution over ramp_steps, then stays.
    """

    diameter: float
    steps_per_revolution: float
    ramp_steps: int
    centre: tuple
    lid: float
    blades: int = 4
    pitch: float = 45.0  # degrees between a blade and the horizontal plane
    blade_width: float = 0.0
    blade_thickness: float = MIN_CELLS
    hub_diameter: float = 0.0
    hub_height: float = 0.0
    shaft_diameter: float = 0.0

    @property
    def revolutions_per_step(self) -> float:
        """N once ramped up (its angular speed is 2πN radians per step)."""
        return 1.0 / self.steps_per_revolution

    @property
    def tip_speed(self) -> float:
        return units.tip_speed(self.revolutions_per_step, self.diameter)

    @property
    def blade_half_height(self) -> float:
        """Half the vertical extent of a blade: (W sin α + b cos α) / 2."""
        a = math.radians(self.pitch)
        return 0.5 * (self.blade_width * math.sin(a) + self.blade_thickness * math.cos(a))

    @property
    def swept_radius(self) -> float:
        """Radius of the circle the blade corners sweep: the tip plus half the blade's horizontal extent."""
        a = math.radians(self.pitch)
        across = 0.5 * (self.blade_width * math.cos(a) + self.blade_thickness * math.sin(a))
        return math.hypot(0.5 * self.diameter, across)

    def derived(self, nu: float, gravity: float, particles) -> dict:
        """Check entries: D, N, steps per revolution, the ramp, tip speed and Mach number, Re and
        (with heavy particles under gravity) the Shields number θ = N² D² / (g (γ − 1) d)."""
        out = {
            "impeller_diameter": self.diameter,
            "revolutions_per_step": self.revolutions_per_step,
            "steps_per_revolution": self.steps_per_revolution,
            "ramp_steps": self.ramp_steps,
            "tip_speed": self.tip_speed,
            "tip_mach": units.mach(self.tip_speed),
            "impeller_reynolds": units.impeller_reynolds(self.revolutions_per_step, self.diameter, nu),
        }
        if particles is not None and gravity > 0.0 and particles.gamma > 1.0:
            out["shields"] = units.shields(
                self.revolutions_per_step, self.diameter, gravity, particles.gamma, particles.diameter
            )
        return out


def read_impeller(t: Table, domain) -> ImpellerSettings:
    nx, ny, nz = domain.shape
    if domain.faces[2] != "wall":
        raise SceneError(
            "[impeller] needs walls on the z faces (a bottom, and a lid its shaft runs up to), but domain.faces has "
            f'z = "{domain.faces[2]}"'
        )
    cells, rod = f"a number of cells >= {MIN_CELLS:g}", f"a number of cells >= {MIN_ROD:g}"
    diameter = t.number("diameter", "a number of cells > 0", positive)
    blade_width = t.number("blade_width", cells, lambda v: v >= MIN_CELLS, default=0.2 * diameter)
    blade_thickness = t.number("blade_thickness", cells, lambda v: v >= MIN_CELLS, default=MIN_CELLS)
    hub_diameter = t.number(
        "hub_diameter",
        f"{rod} and <= impeller.diameter = {diameter:g}",
        lambda v: MIN_ROD <= v <= diameter,
        default=max(MIN_ROD, 0.2 * diameter),
    )
    steps = t.number("steps_per_revolution", "a number of steps > 0", positive)
    shape = ImpellerSettings(
        diameter=diameter,
        steps_per_revolution=steps,
        ramp_steps=t.integer("ramp_steps", "a whole number of steps >= 0", lambda v: v >= 0, default=round(steps)),
        centre=(0.5 * nx, 0.5 * ny, 0.0),
        lid=float(nz),
        blades=t.integer("blades", "a whole number >= 1", lambda v: v >= 1, default=4),
        pitch=t.number("pitch", "an angle in degrees, 0 < pitch <= 90", lambda v: 0.0 < v <= 90.0, default=45.0),
        blade_width=blade_width,
        blade_thickness=blade_thickness,
        hub_diameter=hub_diameter,
        shaft_diameter=t.number(
            "shaft_diameter",
            f"{rod} and <= impeller.hub_diameter = {hub_diameter:g}",
            lambda v: MIN_ROD <= v <= hub_diameter,
            default=max(MIN_ROD, 0.1 * diameter),
        ),
    )
    # the hub holds the blade roots: by default as tall as a blade
    hub_height = t.number(
        "hub_height", rod, lambda v: v >= MIN_ROD, default=max(MIN_ROD, 2.0 * shape.blade_half_height)
    )
    tank = min(nx, ny)
    if shape.swept_radius > 0.5 * tank - WALL_GAP:
        a = math.radians(shape.pitch)
        across = 0.5 * (shape.blade_width * math.cos(a) + shape.blade_thickness * math.sin(a))
        largest = 2.0 * math.sqrt(max((0.5 * tank - WALL_GAP) ** 2 - across**2, 0.0))
        raise t.bad(
            "diameter",
            f"smaller than the tank: the blades sweep a circle of radius {shape.swept_radius:.4g} about the axis "
            f"({0.5 * nx:g}, {0.5 * ny:g}), which must stay {WALL_GAP:g} cell clear of the side walls "
            f"(tank width {tank}): at most {largest:.4g} cells here",
        )
    half = max(shape.blade_half_height, 0.5 * hub_height)
    low, high = half + WALL_GAP, nz - half - WALL_GAP
    clearance = t.number(
        "clearance",
        f"a height in cells that keeps the blades and hub {WALL_GAP:g} cell inside the tank, "
        f"{low:.4g} <= clearance <= {high:.4g} here",
        lambda v: low <= v <= high,
        default=0.5 * nz,
    )
    if not low <= clearance <= high:  # the default of a tank too low for its impeller
        raise SceneError(
            f"impeller: the blades and hub reach {half:.4g} cells above and below the hub centre, more than the "
            f"tank height {nz} allows; lower impeller.blade_width or impeller.hub_height"
        )
    return dataclasses.replace(shape, centre=(0.5 * nx, 0.5 * ny, clearance), hub_height=hub_height)
