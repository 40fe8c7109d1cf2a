"""The section readers: TOML text -> the parts of a `Scene`, each bad input one `SceneError` naming its key."""

import dataclasses
import math
import sys
import tomllib

import numpy as np
import warp as wp

from warpfib import units
from warpfib.beam import MIN_SEGMENTS
from warpfib.fiber import MODELS as BENDING_MODELS
from warpfib.fluid import COLLISIONS, FACE_KINDS
from warpfib.kernels.lattice import FACES, STORAGE_DTYPES
from warpfib.scene.impeller import IMPELLER_KEYS, read_impeller
from warpfib.scene.parts import ContactSettings, Domain, Flow, FluidSettings, Forcing, Output, Particles
from warpfib.scene.placement import AXES, NEAR, body_x, check_clamps, check_listed_poses, quaternion_along, random_poses
from warpfib.scene.quality import NO_PRESET, Preset, read_quality
from warpfib.scene.tables import MAX_INTEGER, SceneError, Table, derived, positive, show, show_key
from warpfib.units import LatticeUnits

SHAPES = ("cylinder", "sphere")
MOTIONS = ("free", "fixed")
PLACEMENTS = ("random",)
KERNELS = ("trilinear",)
MARKER_SPACING_RANGE = (0.2, 2.0)  # beyond 2 cells markers leave holes wider than the trilinear stencil
DEFAULT_SEGMENTS = 20
MIN_SEGMENT_LENGTH = 2.0  # cells: shorter segments hold too few markers for a smooth load (paper §5.1)
MIN_DIAMETER = 1.0  # cells: a particle smaller than a cell is not resolved by the lattice
MAX_FORCING_ITERATIONS = 20  # each pass sweeps the grid; the slip settles within a few
MAX_COUNT = 50_000  # particles placed at random (20 000 small spheres place in seconds)
MAX_BREAK_STRAIN = 0.5  # a flexural strain of d/2 over the radius of curvature d: bent double
MAX_WEIBULL_MODULUS = 100.0  # beyond, the strengths are all but equal: leave the modulus out
MAX_STEPS = MAX_INTEGER - 1  # the device counts steps in int32, MAX_INTEGER marking "no step yet"
# Warp addresses arrays with 32-bit byte strides: one population plane (cells x bytes) must fit.
MAX_PLANE_BYTES = MAX_INTEGER

BELOW_SOUND = f"below the lattice sound speed {units.SOUND_SPEED:.4g} (Mach 1)"

SECTIONS = {
    "domain": ("size", "size_d", "faces", "wall_velocity"),
    "fluid": ("tau", "collision", "storage"),
    "units": ("viscosity", "density", "diameter"),
    "groups": ("Ar", "sigma", "chi"),
    "gravity": ("g", "g_si"),
    "particles": (
        "shape",
        "diameter",
        "aspect",
        "gamma",
        "rigid",
        "bending_stiffness",
        "segments",
        "bending",
        "motion",
        "clamp",
        "count",
        "placement",
        "seed",
        "list",
        "break_strain",
        "break_weibull_modulus",
    ),
    "forcing": ("iterations", "marker_spacing", "kernel"),
    "contacts": ("enabled", "k", "delta0", "lam", "kn", "delta_d", "delta_sat", "kt"),
    "flow": ("superficial_velocity", "axis"),
    "impeller": IMPELLER_KEYS,
    "output": ("interval", "dir", "checkpoint"),
    "run": ("steps",),
    "quality": ("preset",),
}
LIST_ENTRY_KEYS = ("position", "orientation", "axis")


def read_sections(text: str) -> dict:
    """Scene TOML -> the fields of warpfib.scene.model.Scene but its name and text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"not valid TOML: {err}") from None
    except ValueError as err:  # int() refuses to read past sys.get_int_max_str_digits()
        digits = f"a whole number has more than {sys.get_int_max_str_digits()} digits"
        raise SceneError(f"not valid TOML: {digits if 'digits' in str(err) else err}") from None
    except RecursionError:
        raise SceneError("not valid TOML: arrays or tables nested too deeply") from None
    for section in data:
        if section not in SECTIONS:
            allowed = ", ".join(f"[{s}]" for s in SECTIONS)
            raise SceneError(f"unknown section [{show_key(section)}]; allowed sections: {allowed}")
    tables = {section: Table(data.get(section, {}), section, keys) for section, keys in SECTIONS.items()}
    preset = read_quality(tables["quality"]) if "quality" in data else NO_PRESET
    fluid = _read_fluid(tables["fluid"], preset)
    forcing = _read_forcing(tables["forcing"], preset)
    body = _read_body(tables["particles"]) if "particles" in data else None
    domain = _read_domain(tables["domain"], body, fluid.storage)
    scale = _read_units(tables["units"], body, fluid.tau) if "units" in data else None
    gravity = _read_gravity(tables["gravity"], tables["groups"], body, fluid.viscosity, scale)
    flow = _read_flow(tables["flow"], domain) if "flow" in data else None
    impeller = read_impeller(tables["impeller"], domain) if "impeller" in data else None
    particles = None
    if body is not None:
        stiffness = _read_stiffness(tables["particles"], tables["groups"], body, gravity, flow, fluid.viscosity, preset)
        bending = (
            None if body.rigid else tables["particles"].choice("bending", BENDING_MODELS, default=BENDING_MODELS[0])
        )
        body = dataclasses.replace(body, **stiffness, bending=bending)
        body = dataclasses.replace(body, **_read_breakage(tables["particles"], body))
        positions, quaternions = _read_poses(tables["particles"], body, domain, max(NEAR, forcing.marker_spacing))
        particles = dataclasses.replace(body, positions=positions, quaternions=quaternions)
    else:
        for group in ("sigma", "chi"):
            if group in tables["groups"]:
                raise SceneError(f"groups.{group} is given but there is no [particles] section to bend")
    steps = tables["run"].integer("steps", f"a whole number from 1 to {MAX_STEPS}", lambda v: 1 <= v <= MAX_STEPS)
    return dict(
        domain=domain,
        fluid=fluid,
        gravity=gravity,
        particles=particles,
        forcing=forcing,
        output=_read_output(tables["output"]),
        steps=steps,
        units=scale,
        contacts=_read_contacts(tables["contacts"]),
        flow=flow,
        impeller=impeller,
        quality=preset.name,
    )


def _read_fluid(t: Table, preset: Preset) -> FluidSettings:
    return FluidSettings(
        tau=t.number("tau", "a number > 0.5 (the viscosity (tau - 1/2)/3 must be positive)", lambda v: v > 0.5),
        collision=t.choice("collision", COLLISIONS, default="trt"),
        storage=t.choice("storage", tuple(STORAGE_DTYPES), default=preset.storage),
    )


def _read_forcing(t: Table, preset: Preset) -> Forcing:
    low, high = MARKER_SPACING_RANGE
    return Forcing(
        iterations=t.integer(
            "iterations",
            f"a whole number from 1 to {MAX_FORCING_ITERATIONS}",
            lambda v: 1 <= v <= MAX_FORCING_ITERATIONS,
            default=preset.iterations,
        ),
        marker_spacing=t.number(
            "marker_spacing",
            f"a number of cells from {low:g} to {high:g}",
            lambda v: low <= v <= high,
            default=preset.marker_spacing,
        ),
        kernel=t.choice("kernel", KERNELS, default=Forcing.kernel),
    )


def _read_contacts(t: Table) -> ContactSettings:
    d, cells = ContactSettings(), "a number of cells > 0"
    c = ContactSettings(
        enabled=t.flag("enabled", default=d.enabled),
        k=t.number("k", "a number > 0", positive, default=d.k),
        delta0=t.number("delta0", cells, positive, default=d.delta0),
        lam=t.number("lam", cells, positive, default=d.lam),
        kn=t.number("kn", "a number >= 0", lambda v: v >= 0, default=d.kn),
        delta_d=t.number("delta_d", cells, positive, default=d.delta_d),
        delta_sat=t.number("delta_sat", cells, positive, default=d.delta_sat),
        kt=t.number("kt", "a number >= 0", lambda v: v >= 0, default=d.kt),
    )
    # Both ranges lie inside the lubrication range; name the key given, else delta_d.
    for name, below, ok in (("delta0", "<=", c.delta0 <= c.delta_d), ("delta_sat", "<", c.delta_sat < c.delta_d)):
        if not ok:
            if name in t:
                raise t.bad(name, f"{cells} and {below} contacts.delta_d = {c.delta_d:g}")
            above = ">=" if below == "<=" else ">"
            raise t.bad("delta_d", f"{above} contacts.{name} = {getattr(c, name):g} (its default)")
    return c


def _read_flow(t: Table, domain: Domain) -> Flow:
    speed = t.number("superficial_velocity", f"a number > 0 and {BELOW_SOUND}", lambda v: 0 < v < units.SOUND_SPEED)
    periodic = [axis for axis, kind in zip(AXES, domain.faces) if kind == "periodic"]
    if not periodic:
        raise SceneError(
            f"flow.superficial_velocity = {speed:g} needs a periodic axis to drive the flow along, but every axis "
            'of domain.faces is a wall; make the flow axis periodic, e.g. domain.faces = {x = "periodic", ...}'
        )
    if "axis" in t:
        axis = t.data["axis"]
        if axis not in periodic:
            raise t.bad("axis", f"a periodic axis of domain.faces ({', '.join(map(show, periodic))} here)")
    elif len(periodic) == 1:
        axis = periodic[0]
    else:
        raise SceneError(
            f"flow.axis is missing: the domain is periodic along {', '.join(periodic)}; name the flow's axis"
        )
    return Flow(superficial_velocity=speed, axis=AXES.index(axis))


def _read_output(t: Table) -> Output:
    interval = t.integer(
        "interval",
        f"a whole number of steps from 1 to {MAX_STEPS}",
        lambda v: 1 <= v <= MAX_STEPS,
        default=Output.interval,
    )
    checkpoint = t.integer(
        "checkpoint",
        f"0 or a whole multiple of output.interval = {interval}",
        lambda v: v >= 0 and v % interval == 0,
        default=10 * interval,
    )
    return Output(interval=interval, dir=t.text("dir", default=Output.dir), checkpoint=checkpoint)


def _read_body(t: Table) -> Particles:
    """Shape and material; stiffness and poses come once gravity and the domain are known."""
    shape = t.choice("shape", SHAPES)
    diameter = t.number("diameter", f"a number of cells >= {MIN_DIAMETER:g}", lambda v: v >= MIN_DIAMETER)
    length = None
    if shape == "cylinder":
        length = diameter * t.number("aspect", "a number > 0 (length over diameter)", positive)
    elif "aspect" in t:
        raise SceneError(f'particles.aspect is for cylinders, but particles.shape = "{shape}"')
    rigid = t.flag("rigid", default=True)
    if shape == "sphere" and not rigid:
        raise SceneError('particles.rigid = false is not allowed for particles.shape = "sphere": only cylinders bend')
    clamp = t.flag("clamp", default=False)
    motion = t.choice("motion", MOTIONS, default="fixed" if clamp else "free")
    if clamp and shape != "cylinder":
        raise SceneError(f'particles.clamp = true is for cylinders, but particles.shape = "{shape}"')
    if clamp and rigid:
        raise SceneError(
            "particles.clamp = true needs particles.rigid = false: a clamped cylinder is a cantilever that bends; "
            'a rigid one held in place is particles.motion = "fixed"'
        )
    if clamp and motion != "fixed":
        raise SceneError(
            f'particles.motion = "{motion}" is not allowed with particles.clamp = true: a clamped cylinder is fixed '
            'at its wall; leave particles.motion out or set it to "fixed"'
        )
    return Particles(
        shape=shape,
        diameter=diameter,
        length=length,
        gamma=t.number("gamma", "a number > 0 (particle over fluid density)", positive, default=1.0),
        rigid=rigid,
        motion=motion,
        clamp=clamp,
    )


def _read_domain(t: Table, body: Particles | None, storage: str) -> Domain:
    if ("size" in t) == ("size_d" in t):
        raise SceneError("give exactly one of domain.size (cells) or domain.size_d (particle diameters)")
    if "size" in t:
        key, cells = "size", t.vector("size", "three whole numbers of cells [nx, ny, nz]", integers=True)
    else:
        if body is None:
            raise SceneError("domain.size_d counts particle diameters, but there is no [particles]; give domain.size")
        key = "size_d"
        exact = [n * body.diameter for n in t.vector("size_d", "three numbers of particle diameters [nx, ny, nz]")]
        if any(abs(n - round(n)) > 1e-9 for n in exact):
            allowed = f"whole cells once multiplied by particles.diameter = {body.diameter:g}"
            raise t.bad(key, allowed, f" (it gives {show(exact)})")
        cells = tuple(round(n) for n in exact)
    note = "" if key == "size" else f" (it gives {show(list(cells))} cells)"
    if min(cells) <= 0:
        raise t.bad(key, "positive along every axis", note)
    if min(cells) < 3:
        raise t.bad(key, "at least 3 cells along every axis (the lattice needs 3)", note)
    most = MAX_PLANE_BYTES // wp.types.type_size_in_bytes(STORAGE_DTYPES[storage])
    if math.prod(cells) > most:
        allowed = (
            f'at most {most} cells with fluid.storage = "{storage}" (Warp addresses a population plane of '
            "cells x bytes with 32-bit strides)"
        )
        raise t.bad(key, allowed, f" (it gives {math.prod(cells)} cells)")
    faces = t.table("faces", tuple(AXES))
    kinds = tuple(faces.choice(axis, FACE_KINDS, default="wall") for axis in AXES)
    moving = t.table("wall_velocity", FACES)
    walls = [f for f in FACES if kinds[AXES.index(f[0])] == "wall"]
    wall_velocity = {}
    for face in FACES:
        if face in moving:
            normal = AXES.index(face[0])
            allowed = (
                f"three numbers with a zero {face[0]} component, on a wall face ({', '.join(walls) or 'none here'}), "
                f"with a speed {BELOW_SOUND}"
            )
            wall_velocity[face] = moving.vector(
                face,
                allowed,
                lambda v, n=normal, f=face: f in walls and v[n] == 0.0 and math.hypot(*v) < units.SOUND_SPEED,
            )
    return Domain(cells, kinds, wall_velocity)


def _read_units(t: Table, body: Particles | None, tau: float) -> LatticeUnits:
    if body is None:
        raise SceneError("[units] maps units.diameter onto particles.diameter cells, but there is no [particles]")
    scale = LatticeUnits.from_si(
        nu=t.number("viscosity", "a kinematic viscosity > 0 in m^2/s", positive),
        rho=t.number("density", "a density > 0 in kg/m^3", positive),
        length=t.number("diameter", "a particle diameter > 0 in m", positive),
        cells=body.diameter,
        tau=tau,
    )
    source = (
        f"units.diameter = {t.data['diameter']:g} and units.viscosity = {t.data['viscosity']:g} (with "
        f"particles.diameter = {body.diameter:g}, fluid.tau = {tau:g})"
    )
    for what in ("dx", "dt"):
        derived(f"the SI {what}", getattr(scale, what), source, positive_only=True)
    return scale


def _read_gravity(t: Table, groups: Table, body: Particles | None, nu: float, scale) -> tuple:
    given = [table.key(k) for table, k in ((t, "g"), (t, "g_si"), (groups, "Ar")) if k in table]
    if len(given) > 1:
        twice = " and ".join(given)
        raise SceneError(f"gravity is given twice ({twice}); give one of gravity.g, gravity.g_si, groups.Ar")
    if "g" in t:
        return t.vector("g", "three numbers [gx, gy, gz] in lattice units")
    if "g_si" in t:
        if scale is None:
            raise SceneError("gravity.g_si is in m/s^2 and needs the SI scale of a [units] section")
        g_si = np.array(t.vector("g_si", "three numbers [gx, gy, gz] in m/s^2"))
        g = [float(v) for v in scale.to_lattice(g_si, "acceleration")]
        source = f"gravity.g_si = {show(list(g_si))} (dx = {scale.dx:g} m, dt = {scale.dt:g} s)"
        return tuple(derived("gravity in lattice units", v, source) for v in g)
    if "Ar" in groups:
        ar = groups.number("Ar", "a number > 0", positive)
        if body is None:
            raise SceneError("groups.Ar needs a [particles] section: Ar = (gamma - 1) g d^3 / nu^2")
        if body.gamma <= 1.0:
            raise SceneError(
                f"groups.Ar needs particles.gamma > 1 (Ar = (gamma - 1) g d^3 / nu^2 with g > 0), "
                f"but particles.gamma = {body.gamma:g}; give gravity.g instead"
            )
        g = units.gravity_for_archimedes(ar, body.gamma, body.diameter, nu)
        source = (
            f"groups.Ar = {ar:g} (fluid.tau = {units.tau_for_viscosity(nu):g}, particles.gamma = {body.gamma:g}, "
            f"d = {body.diameter:g})"
        )
        return (0.0, 0.0, -derived("gravity in lattice units", g, source, positive_only=True))
    return (0.0, 0.0, 0.0)


def _read_stiffness(
    t: Table, groups: Table, body: Particles, gravity, flow: Flow | None, nu: float, preset: Preset
) -> dict:
    """The Particles fields of flexible particles: segments, EI and the flexibility groups sigma
    and chi, each as given or from EI where it applies; none for rigid ones."""
    sources = ((groups, "sigma"), (groups, "chi"), (t, "bending_stiffness"))
    given = [table.key(k) for table, k in (*sources, (t, "segments"), (t, "bending")) if k in table]
    if body.rigid:
        if given:
            raise SceneError(
                f"{given[0]} given but particles.rigid = true: a rigid particle does not bend; "
                f"set particles.rigid = false or remove {given[0]}"
            )
        return {}
    if sum(k in table for table, k in sources) != 1:
        raise SceneError(
            "particles.rigid = false needs exactly one of groups.sigma or particles.bending_stiffness "
            "(or groups.chi in a [flow])"
        )
    most = int(body.length // MIN_SEGMENT_LENGTH)
    if most < MIN_SEGMENTS:
        raise SceneError(
            f"particles.rigid = false is not allowed for a cylinder of l = {body.length:g} cells (particles.aspect x "
            f"particles.diameter): a flexible one needs at least {MIN_SEGMENTS} segments of {MIN_SEGMENT_LENGTH:g} cells, "
            f"l >= {MIN_SEGMENTS * MIN_SEGMENT_LENGTH:g}"
        )
    default = preset.segments(body.length, body.diameter, most) or min(DEFAULT_SEGMENTS, most)
    segments = t.integer("segments", f"a whole number >= {MIN_SEGMENTS}", lambda v: v >= MIN_SEGMENTS, default=default)
    if body.length / segments < MIN_SEGMENT_LENGTH:
        raise SceneError(
            f"particles.segments = {segments} makes segments {body.length / segments:.3g} cells long "
            f"(l = {body.length:g}); each needs at least {MIN_SEGMENT_LENGTH:g} cells to hold enough markers "
            f"(Derksen 2020 §5.1): use at most {most} segments or a larger particles.diameter"
        )
    g = float(np.linalg.norm(gravity))
    heavy = g > 0.0 and body.gamma > 1.0
    if "bending_stiffness" in t:
        ei = t.number("bending_stiffness", "a number > 0 (EI, lattice units)", positive)
        sigma = units.sigma(ei, body.gamma, g, body.diameter) if heavy else None
        chi = None if flow is None else units.chi(ei, nu, flow.superficial_velocity, body.length, body.diameter)
    elif "chi" in groups:
        chi = groups.number("chi", "a number > 0", positive)
        if flow is None:
            raise SceneError("groups.chi = rho nu U l^2 d / EI needs the superficial velocity U of a [flow] section")
        # chi = rho nu U l^2 d / EI is its own inverse in (chi, EI)
        ei = units.chi(chi, nu, flow.superficial_velocity, body.length, body.diameter)
        ei = derived("the bending stiffness EI", ei, f"groups.chi = {chi:g}", positive_only=True)
        sigma = units.sigma(ei, body.gamma, g, body.diameter) if heavy else None
    else:
        sigma = groups.number("sigma", "a number > 0", positive)
        if not heavy:
            raise SceneError(
                "groups.sigma = EI / (rho (gamma - 1) g d^5) needs gravity and particles.gamma > 1; "
                "give particles.bending_stiffness instead"
            )
        ei = units.bending_stiffness_for_sigma(sigma, body.gamma, g, body.diameter)
        ei = derived("the bending stiffness EI", ei, f"groups.sigma = {sigma:g}", positive_only=True)
        chi = None if flow is None else units.chi(ei, nu, flow.superficial_velocity, body.length, body.diameter)
    return {"segments": segments, "bending_stiffness": ei, "sigma": sigma, "chi": chi}


def _read_breakage(t: Table, body: Particles) -> dict:
    """The Particles fields of fibers that break: the break strain, the Weibull modulus of their
    strengths and the seed (also that of random placement)."""
    seed = t.integer("seed", "a whole number >= 0", lambda v: v >= 0, default=0)
    if "break_strain" not in t:
        if "break_weibull_modulus" in t:
            raise SceneError(
                "particles.break_weibull_modulus spreads the strengths about particles.break_strain; give "
                "particles.break_strain too"
            )
        return {"seed": seed}
    needs = {
        "particles.shape": (body.shape, "cylinder"),
        "particles.rigid": (body.rigid, False),
        "particles.bending": (body.bending, "rod"),
    }
    for key, (value, wanted) in needs.items():
        if value != wanted:
            raise SceneError(
                f"particles.break_strain needs {key} = {show(wanted)}, but {key} = {show(value)}: fibers break "
                'where the geometrically exact rod (particles.rigid = false, particles.bending = "rod") bends them'
            )
    # a rod has at least MIN_SEGMENTS >= 2 segments (_read_stiffness), so a joint to break at
    strain = t.number(
        "break_strain",
        f"a flexural strain 0 < epsilon_b <= {MAX_BREAK_STRAIN:g}",
        lambda v: 0 < v <= MAX_BREAK_STRAIN,
    )
    modulus = None
    if "break_weibull_modulus" in t:
        modulus = t.number(
            "break_weibull_modulus",
            f"a Weibull modulus 0 < m <= {MAX_WEIBULL_MODULUS:g}",
            lambda v: 0 < v <= MAX_WEIBULL_MODULUS,
        )
    return {"seed": seed, "break_strain": strain, "break_weibull_modulus": modulus}


def _read_poses(t: Table, body: Particles, domain: Domain, clearance: float) -> tuple:
    if ("list" in t) == ("count" in t):
        raise SceneError("place the particles with exactly one of particles.count (random) or [[particles.list]]")
    if "count" in t:
        if body.clamp:
            raise SceneError(
                "particles.clamp = true needs [[particles.list]] poses (each clamped end at a wall), "
                "not random placement with particles.count"
            )
        t.choice("placement", PLACEMENTS, default="random")
        return random_poses(
            t.integer("count", f"a whole number from 1 to {MAX_COUNT}", lambda v: 1 <= v <= MAX_COUNT),
            body.seed,
            body,
            domain,
            clearance,
        )
    for key in ("placement", "seed"):
        if key in t and not (key == "seed" and body.break_weibull_modulus is not None):
            raise SceneError(
                f"{t.key(key)} is for random placement with particles.count (or the strengths of "
                "particles.break_weibull_modulus), not for [[particles.list]]"
            )
    entries = t.tables("list", LIST_ENTRY_KEYS)
    positions = np.array([e.vector("position", "three numbers [x, y, z] in cells") for e in entries])
    quaternions = np.array([_read_orientation(e) for e in entries])
    check_listed_poses(entries, body, domain, positions, body_x(quaternions))
    if body.clamp:
        check_clamps(entries, body, domain, positions, body_x(quaternions))
    return positions, quaternions


def _read_orientation(e: Table) -> np.ndarray:
    if "orientation" in e and "axis" in e:
        raise SceneError(f"give {e.key('orientation')} or {e.key('axis')}, not both")
    if "axis" in e:
        axis = np.array(e.vector("axis", "three numbers, not all zero", any))
        axis /= np.abs(axis).max()  # first, so that neither 1e30 nor 1e-300 over- or underflows the norm
        return quaternion_along(axis / np.linalg.norm(axis))
    q = np.array(
        e.vector(
            "orientation",
            "a unit quaternion [x, y, z, w]",
            lambda v: abs(math.hypot(*v) - 1.0) < 1e-3,
            default=(0.0, 0.0, 0.0, 1.0),
            length=4,
        )
    )
    return q / np.linalg.norm(q)
