"""TOML scene -> validated, frozen `Scene`; every bad input is one `SceneError` naming its key.

Lattice units throughout (cell = 1, step = 1, fluid density = 1; see warpfib.units). Every number
is finite and at most 1e30 in magnitude, every whole number at most 2147483647 (the device's
int32), and so is what the readers derive from them (gravity, dx, dt, EI; those that must be
positive at least 1e-30); strings hold no NUL characters. Sections and keys, defaults in brackets; where keys are alternatives,
give exactly one of them:

[domain]      (required)
  size        = [nx, ny, nz]   cells, whole numbers >= 3             | one of these two
  size_d      = [8, 8, 12]     in particle diameters (needs [particles]); must give whole cells
                               At most 536870911 cells in fp32 (1073741823 in fp16): Warp's
                               32-bit strides must address a population plane.
  faces       = {x = "wall", y = "periodic", z = "wall"}  per axis "wall" | "periodic"
                               [an axis not named is "wall": the paper's closed boxes]
  wall_velocity = {"z+" = [u, v, 0], ...}  tangential velocity of wall faces (x-, x+, y-, ... z+)
                               [walls at rest], speed below the sound speed 1/sqrt(3); e.g.
                               opposite velocities on z- and z+ for shear
[fluid]       (required)
  tau         relaxation time > 0.5; viscosity nu = (tau - 1/2)/3
  collision   "trt" | "bgk" ["trt"]
  storage     "fp32" | "fp16" ["fp32"]
[units]       optional SI scale of the scene; tau sets the time step dt = (tau - 1/2)/3 dx^2/viscosity
  viscosity   liquid kinematic viscosity, m^2/s
  density     liquid density, kg/m^3
  diameter    particle diameter in m: particles.diameter cells, so dx = diameter / particles.diameter
[groups]      optional dimensionless input (Derksen 2020, Table 1)
  Ar          Archimedes number (gamma - 1) g d^3 / nu^2 > 0: sets gravity, along -z (paper §2)
  sigma       flexibility EI / (rho (gamma - 1) g d^5) > 0: sets the bending stiffness
              (flexible particles only; d^5, not the d^2 misprinted in Table 1: see units.sigma)
  chi         flexibility rho nu U l^2 d / EI > 0, U = flow.superficial_velocity: sets the
              bending stiffness (flexible cylinders in a [flow] only; the micro channel, §5.2)
[gravity]     optional; gravity is given at most once: gravity.g, gravity.g_si or groups.Ar [none]
  g           = [gx, gy, gz]   lattice units
  g_si        = [gx, gy, gz]   m/s^2, needs [units]
              Particles feel (m - V) g; the fluid's own hydrostatics are left out (closed boxes).
[particles]   optional; all particles share shape and material
  shape       "cylinder" | "sphere"
  diameter    d in cells >= 1: the resolution of the scene
  aspect      l/d > 0 (cylinders only)
  gamma       density ratio rho_p / rho > 0 [1.0]
  rigid       true | false [true]; false (cylinders only) needs groups.sigma | groups.chi |
              bending_stiffness
  bending_stiffness   EI in lattice units > 0 (flexible only)
  segments    n_s bending segments, whole number >= 3, each >= 2 cells long [20, the paper's for
              l/d = 4, or as many as are 2 cells long if fewer] (flexible only; so l >= 6)
  bending     "rod" | "linear" | "paper" ["rod"] (flexible only; warpfib/fiber.py): "rod" a
              dynamic, geometrically exact, inextensible rod of the n_s segments; "paper" the
              paper's linear quasistatic beam (§3.2, its small-deflection limit) as the paper
              ran it, segment slopes clipped at 1 (counted: clipped_slope_steps); "linear" that
              beam relaxed toward each step's deflection, stopped at a slope of 1
  motion      "free" | "fixed" ["free"]
  clamp       true | false [false]: each cylinder's end at body x1 = -l/2 is clamped to the wall
              it touches (within 1 cell, the cylinder pointing away from it), as the fiber of the
              micro channel (§5.2, Fig. 1b): the body is fixed (motion "fixed", the default
              then) and bends as a cantilever (w = w' = 0 at the clamp). Flexible cylinders in
              [[particles.list]] only.
  break_strain  epsilon_b, 0 < epsilon_b <= 0.5: the flexural strain (d/2 over the radius of
              curvature) at which a joint of a fiber breaks, the fiber becoming two bodies [none:
              fibers do not break]; flexible cylinders with bending "rod" only
  break_weibull_modulus   m, 0 < m <= 100 (with break_strain): each fiber's strength is drawn
              from a Weibull distribution of modulus m and scale break_strain (median
              break_strain (ln 2)^(1/m)), reproducibly from seed; fragments keep their
              fiber's strength [none: all fibers break at break_strain]
  placement, one of:
    count     number of particles, 1 to 50000, placed at random without overlap, at least
              max(1 cell, forcing.marker_spacing) from each other and from walls; refused at once
              if the particles grown by half that clearance would fill more than 0.4 of the
              domain, and when 32768 tries in a row (or 2^21 in all) find no room
    placement "random" ["random"] (with count)
    seed      random seed, whole number >= 0 [0] (with count, or with break_weibull_modulus)
  | [[particles.list]]  one table per particle:
    position    = [x, y, z]      centre, cells
    orientation = [x, y, z, w]   unit quaternion, body -> world  | axis = [ax, ay, az], the
                                 direction of the cylinder axis (body x) [body x along world x]
[forcing]     optional immersed-boundary settings
  iterations      direct-forcing iterations per step, 1 to 20 [1]
  marker_spacing  cells between surface markers, 0.2..2 [0.5, paper §3.1]; > 1 gets a warning
  kernel          "trilinear" ["trilinear", paper §3.1]
[contacts]    optional marker contact forces, Derksen 2020 Table 2, lattice units
  enabled     true | false [true]
  k           elastic stiffness > 0 [5.0];      delta0   elastic range, 0 < delta0 <= delta_d [0.5]
  lam         lateral range lambda > 0 [0.5]
  kn          normal lubrication >= 0 [5.0];    delta_d  lubrication range > 0 [1.0]
  delta_sat   lubrication saturation gap, 0 < delta_sat < delta_d [0.2]
  kt          tangential lubrication >= 0 [0.5]  (kn = 0 or kt = 0 leaves that force out)
[flow]        optional: a flow held at a flow rate through a periodic channel (§5.2)
  superficial_velocity  U = Q / A > 0 along flow.axis, lattice units, below the sound speed
              1/sqrt(3): a uniform body force along
              the axis is adjusted as the run goes so that the mean momentum holds U (warpfib.flow)
  axis        "x" | "y" | "z", a periodic axis of domain.faces [the only periodic axis]
[impeller]    optional: a down-pumping pitched-blade turbine on the tank axis (x, y centre of the
              domain), turning about +z; needs walls on the z faces (warpfib.scene.impeller).
              Its markers are forced with the particles' and are the contacts' obstacle.
  diameter    D, cells > 0: blade tip to blade tip; the blades' corners must sweep a circle that
              stays 1 cell inside the side walls
  steps_per_revolution   1 / N > 0, steps
  ramp_steps  whole number >= 0 [steps_per_revolution]: the speed ramps linearly from 0 to N
  clearance   height of the hub centre, cells [H/2]; blades and hub stay 1 cell inside the tank
  blades      whole number >= 1 [4];  pitch  blade angle to the horizontal, 0 < pitch <= 90 [45]
  blade_width     W, cells >= 2 [D/5];  blade_thickness  b, cells >= 2 [2]
  hub_diameter    cells >= 3, <= D [D/5];  hub_height  cells >= 3 [the blades' height]
  shaft_diameter  cells >= 3, <= hub_diameter [D/10]: from the hub up to the lid
[output]      optional
  interval    steps between frames, 1 to 2147483646 [100]
  checkpoint  steps between checkpoints, a multiple of interval, or 0 for none but the ones
              written at the end and on Ctrl-C / SIGTERM [10 x interval]
  dir         output folder, relative to the working directory ["output"]
[run]         (required)
  steps       number of time steps, 1 to 2147483646
[quality]     optional: a preset of the resolution-independent knobs (warpfib.scene.quality), chosen
              from measured speed against accuracy (docs/speed-accuracy.md); a key given in
              its own section wins over the preset. The diameter in cells and tau stay yours.
  preset      "draft" | "standard" | "paper"
                        forcing.iterations  forcing.marker_spacing  fluid.storage  segments per d
              draft     1                   0.7                     "fp16"         2.5
              standard  1                   0.5                     "fp32"         5
              paper     1                   0.5                     "fp32"         7.5
              (particles.segments = segments per d x particles.aspect, rounded, within the
              allowed 3 to l/2; without a preset the defaults are those of each key above)
              `warpfib check` prints the error and run time the measured table expects.

What a run needs beyond the scene (the device, its memory, the output folder) is checked by
warpfib.preflight, for `warpfib check` and `warpfib run` alike.

Example (a small closed box, one settling cylinder):

    [domain]
    size_d = [6, 3, 6]
    [fluid]
    tau = 0.75
    [groups]
    Ar = 4.15
    [particles]
    shape = "cylinder"
    diameter = 6
    aspect = 4
    gamma = 1.25
    [[particles.list]]
    position = [18.0, 9.0, 27.0]
    axis = [1.0, 0.0, 0.0]
    [run]
    steps = 300
"""

from warpfib.scene.model import Scene
from warpfib.scene.parts import ContactSettings, Domain, Flow, FluidSettings, Forcing, Output, Particles
from warpfib.scene.sections import DEFAULT_SEGMENTS, MIN_SEGMENT_LENGTH
from warpfib.scene.tables import SceneError

__all__ = [
    "DEFAULT_SEGMENTS",
    "MIN_SEGMENT_LENGTH",
    "ContactSettings",
    "Domain",
    "Flow",
    "FluidSettings",
    "Forcing",
    "Output",
    "Particles",
    "Scene",
    "SceneError",
]
