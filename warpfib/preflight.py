"""Pre-flight of a run: what `warpfib run` needs beyond a valid scene, checked before anything is
allocated or written, and checked the same way by `warpfib check` (one shared `preflight()`).

Each refusal is one `SceneError` line naming the key or option at fault:
  --device     a device Warp has here;
  --steps      a step count the device can count to;
  processes    at most one a slab of MIN_PLANES z planes (warpfib.parallel.slab);
  REFUSALS     named checks of the scene against what a run builds (particles clear of the
               impeller at the start, contacts, indices) and against the measured stability
               map (add one there);
  memory       `memory_estimate()` against the device's free memory (per process);
  output dir   the run directory can be created (only directories on its path) and written.
"""

import math
import os
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

import warp as wp

from warpfib import stability
from warpfib.contacts import PAIRS_PER_MARKER
from warpfib.immersed import CHUNK_BYTES, NODE_BYTES, SLOT_BYTES, body_node_bound
from warpfib.impeller import check_clear_of_particles, impeller_markers
from warpfib.io.rundir import CHECKPOINT_FILE, PLAYBACK_FILE, SCENE_FILE, SERIES_FILE
from warpfib.kernels.lattice import STORAGE_DTYPES, Q
from warpfib.parallel.slab import check_ranks
from warpfib.scene import SceneError
from warpfib.scene.placement import AXES
from warpfib.scene.sections import MAX_STEPS
from warpfib.scene.tables import MAX_INTEGER, show
from warpfib.contacts import contact_skin
from warpfib.markers import RETRACTION

# Bytes a run allocates per item (see memory_estimate for what each holds).
FORCE_FIELD_BYTES = 12  # a cell: one vec3
# a marker: its body 4, world position, normal and velocity 36 (MarkerSet), forcing weight 4
# (ImmersedBoundary)
MARKER_BYTES = 44
TEMPLATE_ROW_BYTES = 28  # a marker of the template, held once: body-frame position, normal, segment
# a marker, with contacts: listed flag 4, partner run 8, grid slot (next, point, id) 20, its
# share of the partner list 32 (8 entries to start) and the anchor point of a bending marker 12
# (counted for rigid ones too); a run keeps no per-marker loads (Contacts record_loads)
CONTACT_MARKER_BYTES = 76
HASH_CELL_BYTES = 4  # a cell of the contact grid: the head of its list
BODY_BYTES = 1024  # a body: float64 and float32 states, loads, filter state, neighbour list (~700 B)
# a bending segment: IB and contact loads 48, their fixed-point sums 64 + 48, ranges 12, bending transform 28
SEGMENT_BYTES = 200
INTERNAL_BYTES = 64  # a free body: the fixed-point sums of the internal momentum (warpfib.immersed)
# a segment of the fiber model (warpfib.fiber, the rod; the linear beam holds less): body-frame
# loads 24, shape (offset, quat, velocity, omega) 52, edge 24, angles, rates and filtered loads
# 56, solver work 16, the fluid momentum inside it (fixed-point sum 32, last value 24); a fiber:
# its extra edge and work 40, its flags and radius 4 and the step of its last inside value 4
FIBER_SEGMENT_BYTES = 228
FIBER_BODY_BYTES = 48
FP16_HINT = ', or halve the populations with fluid.storage = "fp16"'


def estimated_markers(particles, marker_spacing: float) -> int:
    """Markers of all particles: surface area / spacing^2 each, as the templates of
    warpfib.markers place them (rings of round(pi d / s) markers every s; caps of annuli)."""
    d, s = particles.diameter, marker_spacing
    area = math.pi * d * d if particles.shape == "sphere" else math.pi * d * (particles.length + 0.5 * d)
    return particles.count * math.ceil(area / s**2)


def memory_estimate(scene, processes=1) -> dict:
    """Bytes of device memory a run of `scene` allocates, by term; terms the scene does not use
    are left out. cells = nx ny nz, or over `processes` slabs (warpfib.parallel) the cells of
    the largest slab with its two ghost planes (every process holds every marker and body);
    M = markers (`estimated_markers`); n = particles.

      populations   2 buffers x 19 x cells x 4 B (fp32) or 2 B (fp16)              warpfib.fluid
      force field   FORCE_FIELD_BYTES a cell, scenes with particles or an impeller  warpfib.fluid
      IB fields     SLOT_BYTES a cell (slot map) + NODE_BYTES a node of the node list, which
                    holds n x body_node_bound nodes (at most 8 M, at most cells) and 8 a
                    marker of the impeller, + CHUNK_BYTES a chunk of up to 256 markers of one
                    segment (or load range of the impeller)                    warpfib.immersed
      markers       MARKER_BYTES x M + TEMPLATE_ROW_BYTES x M / n (one template)
                                                                warpfib.markers, warpfib.immersed
      contacts      CONTACT_MARKER_BYTES x M + HASH_CELL_BYTES a grid cell (cells of the
                    contact reach); the partner list grows as contacts need, up to
                    PAIRS_PER_MARKER x M entries                                warpfib.contacts
      bodies        BODY_BYTES x n + SEGMENT_BYTES a bending segment + INTERNAL_BYTES a free body
      fiber         FIBER_SEGMENT_BYTES a bending segment + FIBER_BODY_BYTES a fiber + the
                    float64 operators of every count of segments 1 ... n_s, at most
                    8 n_s^2 (n_s + 2) B (the linear beam's)                      warpfib.fiber
      impeller      (MARKER_BYTES + TEMPLATE_ROW_BYTES, + CONTACT_MARKER_BYTES with particles
                    and contacts) x its markers (counted exactly) + 8 B a step of its torque
                    history                                                     warpfib.impeller

    Not counted: Warp's own context and kernels, the density and velocity fields made on demand
    (16 B a cell, only when something asks for them), host copies of outputs and checkpoints.
    """
    cells = scene.domain.volume
    if processes > 1:
        nx, ny, nz = scene.domain.shape
        cells = nx * ny * (-(-nz // processes) + 2)
    element = wp.types.type_size_in_bytes(STORAGE_DTYPES[scene.fluid.storage])
    terms = {"populations": 2 * Q * cells * element}
    p = scene.particles
    if p is None and scene.impeller is None:
        return terms
    terms["force field"] = FORCE_FIELD_BYTES * cells
    nodes = ranges = 0  # of the immersed boundary's node list and load chunks
    if scene.impeller is not None:
        count = impeller_markers(scene.impeller, scene.forcing.marker_spacing).count
        contact = CONTACT_MARKER_BYTES if p is not None and scene.contacts.enabled else 0
        terms["impeller"] = (MARKER_BYTES + TEMPLATE_ROW_BYTES + contact) * count + 8 * scene.output.interval
        nodes, ranges = 8 * count, count // 256 + 1
    if p is not None:
        markers = estimated_markers(p, scene.forcing.marker_spacing)
        internal = INTERNAL_BYTES if p.motion == "free" else 0
        segments = p.count * (p.segments or 1)
        nodes += min(8 * markers, p.count * body_node_bound(p, RETRACTION))
        ranges += markers // 256 + segments
        terms |= {
            "markers": MARKER_BYTES * markers + TEMPLATE_ROW_BYTES * (markers // p.count),
            "bodies": p.count * (BODY_BYTES + SEGMENT_BYTES * (p.segments or 1) + internal),
        }
        if not p.rigid:  # and the operators of every count of segments, shared by all fibers
            operators = 8 * p.segments**2 * (p.segments + 2)
            terms["fiber"] = p.count * (FIBER_SEGMENT_BYTES * p.segments + FIBER_BODY_BYTES) + operators
    terms["IB fields"] = SLOT_BYTES * cells + NODE_BYTES * min(cells, nodes) + CHUNK_BYTES * ranges
    if p is None:
        return terms
    if scene.contacts.enabled:
        reach = contact_reach(scene)
        hash_cells = math.prod(max(1, math.floor(n / reach)) for n in scene.domain.shape)
        terms["contacts"] = CONTACT_MARKER_BYTES * markers + HASH_CELL_BYTES * hash_cells
    return terms


def contact_reach(scene) -> float:
    """Cells within which the contact search pairs markers (warpfib.contacts): the force reach
    plus the skin for the scene's speeds (warpfib.contacts.contact_skin)."""
    return math.hypot(scene.contacts.delta_d, scene.contacts.lam) + contact_skin(scene)


def free_memory(device) -> int | None:
    """Bytes free on a Warp device: the CUDA driver's count, or the host's available memory for
    the CPU; None where the system does not say."""
    if device.is_cuda:
        return int(device.free_memory)
    try:
        with open("/proc/meminfo", encoding="ascii") as info:
            for line in info:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def size(nbytes: float) -> str:
    return f"{nbytes / 1e9:.3g} GB" if nbytes >= 1e8 else f"{nbytes / 1e6:.3g} MB"


# -- named refusals of the scene: each raises SceneError or returns ---------------------------


def contacts_fit_periodic_axes(scene):
    """A contact search wraps a periodic axis only if it is longer than twice the reach."""
    if scene.particles is None or not scene.contacts.enabled:
        return
    reach = contact_reach(scene)
    for axis, n, wrap in zip(AXES, scene.domain.shape, scene.domain.periodic):
        if wrap and n <= 2.0 * reach:
            raise SceneError(
                f"domain.size: the periodic {axis} axis of {n} cells is not allowed with contacts: it must be longer "
                f"than twice the contact reach, 2 x {reach:.3g} cells (hypot(contacts.delta_d, contacts.lam) plus a "
                f"{contact_skin(scene):.3g} skin); lengthen it, narrow the contact ranges or set contacts.enabled = false"
            )


def markers_fit_32_bits(scene):
    """Marker indices are 32-bit, and the contact pair list may grow to PAIRS_PER_MARKER a marker."""
    p = scene.particles
    if p is None:
        return
    markers = estimated_markers(p, scene.forcing.marker_spacing)
    per_marker = PAIRS_PER_MARKER if scene.contacts.enabled else 1
    if markers * per_marker > MAX_INTEGER:
        why = f", {PAIRS_PER_MARKER} contact pairs a marker," if scene.contacts.enabled else ""
        raise SceneError(
            f"particles: about {markers} markers (particle surfaces / forcing.marker_spacing^2) are not allowed: "
            f"32-bit indices{why} hold at most {MAX_INTEGER // per_marker}; use fewer or smaller particles or a "
            "larger forcing.marker_spacing"
        )


def stable_on_the_map(scene):
    """What the measured stability map shows diverging (warpfib.stability): tau outside the
    window of free particles, settling too fast, too soft, too dense."""
    for finding in stability.assess(scene):
        if finding.diverges:
            raise SceneError(finding.message)


REFUSALS = (check_clear_of_particles, contacts_fit_periodic_axes, markers_fit_32_bits, stable_on_the_map)


@dataclass(frozen=True)
class Plan:
    """What the pre-flight found: the device, the memory estimate by term (bytes), the device's
    free memory (None if unknown) and the run directory."""

    device: str
    memory: dict
    free: int | None
    out: Path

    def summary(self) -> str:
        terms = ", ".join(f"{name} {size(nbytes)}" for name, nbytes in self.memory.items())
        free = "unknown" if self.free is None else size(self.free)
        return f"memory estimate {size(sum(self.memory.values()))} on {self.device} ({terms}); free there: {free}"


def preflight(scene, device=None, out=None, steps=None, processes=1) -> Plan:
    """Refuse, before anything is allocated or written, what a run of `scene` on `device` into
    `out` (None: output.dir) for `steps` steps (None: run.steps) over `processes` slabs
    (warpfib.parallel) would fail on; SceneError."""
    target = device_named(device)
    if steps is not None and not (isinstance(steps, int) and 1 <= steps <= MAX_STEPS):
        raise SceneError(f"--steps = {show(steps)} is not allowed: must be a whole number from 1 to {MAX_STEPS}")
    try:
        check_ranks(scene.domain.shape[2], processes)
    except ValueError as err:
        raise SceneError(str(err)) from None
    for check in REFUSALS:
        check(scene)
    memory, free = memory_estimate(scene, processes), free_memory(target)
    if free is not None and sum(memory.values()) > free:
        terms = ", ".join(f"{name} {size(nbytes)}" for name, nbytes in memory.items())
        raise SceneError(
            f"{_largest_input(scene, memory)} is not allowed on {target}: a run needs about {size(sum(memory.values()))} "
            f"there ({terms}), more than the {size(free)} free; shrink it{FP16_HINT if scene.fluid.storage == 'fp32' else ''}"
        )
    path = Path(out if out is not None else scene.output.dir)
    _check_output(path, "--out" if out is not None else "output.dir")
    return Plan(str(target), memory, free, path)


def device_named(name):
    """The Warp device called `name` (None: Warp's preferred; a Device: itself); SceneError
    naming those there are. The name is looked up among the devices here before Warp is asked
    for it: Warp asked for "cuda" without a GPU prints CUDA driver errors before it fails."""
    if name is None or isinstance(name, wp.Device):
        return wp.get_device(name)
    devices = wp.get_devices()
    names = {d.alias for d in devices} | ({"cuda"} if wp.is_cuda_available() else set())
    if str(name) not in names:
        here = ", ".join(d.alias for d in devices)
        raise SceneError(f"--device = {show(str(name))} is not allowed: must be one of {here} (the devices here)")
    return wp.get_device(name)


def _largest_input(scene, memory) -> str:
    """The key and value behind the largest memory term: the domain for the per-cell terms,
    the particles for the rest."""
    given = tomllib.loads(scene.text)
    largest = max(memory, key=memory.get)
    if largest in ("populations", "force field", "IB fields"):
        key = "size_d" if "size_d" in given.get("domain", {}) else "size"
        return f"domain.{key} = {show(given['domain'][key])} ({' x '.join(map(str, scene.domain.shape))} cells)"
    if "count" in given.get("particles", {}):
        return f"particles.count = {scene.particles.count}"
    return f"[[particles.list]] of {scene.particles.count} particles"


def _check_output(out: Path, key: str):
    """The run directory can be made (every existing part of its path a directory, new names not
    too long) and written: a probe directory, or a probe file where it exists, is made and
    removed there (permissions, read-only and special file systems all show), and the files a
    run writes there, where they exist, are writable files."""

    def refuse(why):
        return SceneError(f"{key} = {show(str(out))} is not allowed: {why}")

    if "\0" in str(out):
        raise refuse("a path holds no NUL characters")
    try:
        existing = next(part for part in (out, *out.parents) if os.path.lexists(part))
        if not existing.is_dir():
            raise refuse(f"{existing} is not a directory")
        longest = os.pathconf(existing, "PC_NAME_MAX")
        for part in out.relative_to(existing).parts:
            if len(os.fsencode(part)) > longest:
                raise refuse(f"the name {show(part)} is longer than {longest} bytes")
    except OSError as err:
        raise refuse(err.strerror or str(err)) from None
    try:
        if existing != out:
            os.rmdir(tempfile.mkdtemp(prefix=PROBE, dir=existing))
        else:
            with tempfile.NamedTemporaryFile(prefix=PROBE, dir=out):
                pass
    except OSError as err:
        what = f"cannot make a directory in {existing}" if existing != out else f"cannot write a file in {out}"
        raise refuse(f"{what} ({err.strerror or err})") from None
    for name in (SCENE_FILE, SERIES_FILE, CHECKPOINT_FILE, PLAYBACK_FILE):
        file = out / name
        if os.path.lexists(file) and not (file.is_file() and os.access(file, os.W_OK)):
            raise refuse(f"{file} is in the way (not a writable file)")


PROBE = ".warpfib-probe-"  # names of the directory or file the output check makes and removes
