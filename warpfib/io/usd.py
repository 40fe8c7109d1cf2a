"""USD playback stage of a run: deformed cylinders coloured by deflection, the impeller turning,
the domain box and optional velocity slices, one time sample per output frame.

Time: a time code is a lattice step number. timeCodesPerSecond is the number of steps per
second of simulated time (1 / dt) where the scene has an SI time step, so viewers that honour
it play in simulated time; otherwise (`UsdWriter.for_scene`) 24 x the output interval: one
output frame per viewer frame at 24 fps. Lengths are lattice cells; metersPerUnit is the SI
cell size dx when known, else 1.

Stage layout (z up):
  /World                      Xform, the default prim
  /World/Domain               BasisCurves: the 12 edges of the box [0, nx] x [0, ny] x [0, nz]
  /World/Particles/Cylinders  Mesh: all cylinders in one mesh. Cylinder i owns the points
                              [i P, (i + 1) P), P = (n_s + 1) m: m points around each of the
                              n_s + 1 rings at its segment edges, ring k at [k m, (k + 1) m).
                              Faces: n_s m side quads then two m-gon caps per cylinder.
                              primvars:displayColor is uniform and indexed: the face -> cylinder
                              indices are written once, one colour per cylinder per frame.
  /World/Impeller             Xform (translate, rotateZ time-sampled) over the Mesh "Blades"
  /World/Slices/<axis>_<pos>  Mesh: a grid through cell centres, vertex colours of a field

One mesh for all cylinders because a crate save rewrites the sample table of every
time-sampled attribute: with per-cylinder prims (3 such attributes each) each save cost, and
grew the file by, prims x frames so far; one mesh keeps that small and writes a frame in a few
array-sized calls.

The stage is saved after every write, so a run killed between writes leaves a stage that opens
with its frames. .usd and .usdc are binary crate files, saved incrementally; .usda is text and
rewritten whole at each save (fine for small runs and for reading).
"""

import functools
import math
import types
from pathlib import Path

import numpy as np
from matplotlib import colormaps

from warpfib.bodies import quat_rotate
from warpfib.impeller import impeller_mesh

COLORMAP = "viridis"
DEFORMATION_COLOR_TOP = 0.1  # |Δw|/d at the top of the colour scale (0 at the bottom); larger clamp
FRAMES_PER_SECOND = 24.0
DEFAULT_TIME_CODES_PER_SECOND = FRAMES_PER_SECOND * 100  # one viewer frame per default output interval
BOX_LINE_WIDTH = 0.002  # of the largest box side
BOX_COLOR = (0.6, 0.6, 0.6)
IMPELLER_COLOR = (0.75, 0.75, 0.8)
STAGE_EXTENSIONS = (".usd", ".usdc", ".usda")
AXES = "xyz"


@functools.cache
def _pxr():
    """The pxr modules, imported when a stage is first written so that warpfib runs without them."""
    try:
        from pxr import Gf, Usd, UsdGeom, Vt
    except ImportError as err:
        raise ImportError("writing USD stages needs usd-core (the pxr package): python3 -m pip install usd-core") from err
    return types.SimpleNamespace(Gf=Gf, Usd=Usd, UsdGeom=UsdGeom, Vt=Vt)


def _vec3f(array):
    return _pxr().Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(array, dtype=np.float32).reshape(-1, 3))


def _ints(array):
    return _pxr().Vt.IntArray.FromNumpy(np.ascontiguousarray(array, dtype=np.int32).ravel())


def _extent(points):
    # numpy reduces contiguous columns some 20x faster than (N, 3) along axis 0
    columns = np.ascontiguousarray(np.asarray(points).reshape(-1, 3).T)
    return _vec3f(np.stack([columns.min(axis=1), columns.max(axis=1)]))


def colormap_rgb(values, top: float) -> np.ndarray:
    """(…, 3) float32 RGB of |values| on the colormap, 0 .. top, clamped above top."""
    scaled = np.clip(np.abs(np.asarray(values, dtype=np.float64)) / top, 0.0, 1.0)
    return np.asarray(colormaps[COLORMAP](scaled), dtype=np.float32)[..., :3]


# ---------------------------------------------------------------------------------------------
# Tube geometry


def _reflect(vectors, normal):
    """vectors mirrored in the plane perpendicular to normal (left as they are where normal is 0)."""
    square = np.sum(normal * normal, axis=-1, keepdims=True)
    return vectors - 2.0 * np.sum(normal * vectors, axis=-1, keepdims=True) / np.where(square > 0.0, square, 1.0) * normal


def _perpendicular(tangents):
    """A unit vector perpendicular to each unit tangent: body y made perpendicular (z where y is near the tangent)."""
    guess = np.where(np.abs(tangents[..., 1:2]) < 0.9, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    normal = guess - np.sum(guess * tangents, axis=-1, keepdims=True) * tangents
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True)


def tube_frames(centerlines):
    """Unit tangents and ring normals, both (n, K, 3), along (n, K, 3) centrelines.

    Normals follow the rotation-minimising frame (double reflection, Wang et al. 2008), so the
    rings do not twist as a fibre bends, however far it bends.
    """
    tangents = np.gradient(centerlines, axis=1)
    tangents /= np.linalg.norm(tangents, axis=-1, keepdims=True)
    normals = np.empty_like(tangents)
    normals[:, 0] = _perpendicular(tangents[:, 0])
    for k in range(centerlines.shape[1] - 1):
        chord = centerlines[:, k + 1] - centerlines[:, k]
        mirrored_normal = _reflect(normals[:, k], chord)
        mirrored_tangent = _reflect(tangents[:, k], chord)
        normals[:, k + 1] = _reflect(mirrored_normal, tangents[:, k + 1] - mirrored_tangent)
    return tangents, normals


def tube_points(centerlines, diameter: float, ring_points: int) -> np.ndarray:
    """(n, K m, 3) tube points: a ring of m points of diameter d perpendicular to each of the
    K centreline points of (n, K, 3) centrelines, rings in centreline order."""
    centerlines = np.asarray(centerlines, dtype=np.float64)
    tangents, normals = tube_frames(centerlines)
    ring_axes = np.stack([normals, np.cross(tangents, normals)], axis=-2)  # (n, K, 2, 3)
    angle = 2.0 * np.pi * np.arange(ring_points) / ring_points
    ring = 0.5 * diameter * np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (m, 2)
    points = np.matmul(ring, ring_axes) + centerlines[:, :, None]
    return points.reshape(len(centerlines), -1, 3)


def tube_topology(n_segments: int, ring_points: int):
    """faceVertexCounts and faceVertexIndices of one closed tube of tube_points' layout:
    outward-facing side quads, then the caps at the first and the last ring."""
    m = ring_points
    start = np.arange(n_segments)[:, None] * m + np.arange(m)[None, :]
    after = np.arange(n_segments)[:, None] * m + (np.arange(m)[None, :] + 1) % m
    quads = np.stack([start, after, after + m, start + m], axis=-1).reshape(-1)
    caps = np.concatenate([np.arange(m)[::-1], n_segments * m + np.arange(m)])
    counts = np.concatenate([np.full(n_segments * m, 4), [m, m]])
    return counts, np.concatenate([quads, caps])


def straight_centerlines(length: float, n_segments: int) -> np.ndarray:
    """(1, n_s + 1, 3) body-frame centreline of a rigid cylinder: -l/2 .. l/2 along x."""
    line = np.zeros((1, n_segments + 1, 3))
    line[0, :, 0] = np.linspace(-0.5 * length, 0.5 * length, n_segments + 1)
    return line


def _shaped(array, shape: tuple, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}; expected {shape}")
    return array


# ---------------------------------------------------------------------------------------------
# The stage


class UsdWriter:
    """One USD stage per run; `write_*` add one time sample at time code `step` and save."""

    def __init__(self, path, domain_shape, meters_per_unit=1.0, time_codes_per_second=DEFAULT_TIME_CODES_PER_SECOND, up_axis="Z"):
        """path: .usd or .usdc (binary) or .usda (text); domain_shape (nx, ny, nz) cells;
        meters_per_unit: the SI cell size; time_codes_per_second: steps per second of simulated
        time (1 / dt), by default one viewer frame per 100 steps at 24 fps."""
        path = Path(path)
        if path.suffix not in STAGE_EXTENSIONS:
            raise ValueError(f"USD stage {path} must end in one of {', '.join(STAGE_EXTENSIONS)}")
        pxr = _pxr()
        self.path = path
        self.stage = pxr.Usd.Stage.CreateNew(str(path))
        self.stage.GetRootLayer().documentation = "warpfib run: time code = lattice step, lengths in cells"
        pxr.UsdGeom.SetStageUpAxis(self.stage, up_axis)
        pxr.UsdGeom.SetStageMetersPerUnit(self.stage, meters_per_unit)
        self.stage.SetTimeCodesPerSecond(time_codes_per_second)
        self.stage.SetFramesPerSecond(FRAMES_PER_SECOND)
        world = pxr.UsdGeom.Xform.Define(self.stage, "/World")
        self.stage.SetDefaultPrim(world.GetPrim())
        self._define_box(np.asarray(domain_shape, dtype=np.float64))
        self._steps = None  # (first, last) step written
        self._cylinders = None
        self._impeller_turn = None
        self._slices = {}
        self.stage.Save()

    @classmethod
    def for_scene(cls, path, scene) -> "UsdWriter":
        """The stage of a scene: its box, SI scale and time codes, and its cylinders if it has any."""
        si = scene.units
        time_codes = 1.0 / si.dt if si is not None else FRAMES_PER_SECOND * scene.output.interval
        writer = cls(path, scene.domain.shape, si.dx if si is not None else 1.0, time_codes)
        p = scene.particles
        if p is not None and p.shape == "cylinder":
            writer.add_cylinders(p.diameter, p.length, p.segments or 1, p.count)
        if scene.impeller is not None:
            writer.add_impeller(*impeller_mesh(scene.impeller), center=scene.impeller.centre)
        return writer

    @classmethod
    def reopen_for_scene(cls, path, scene, after_step: int) -> "UsdWriter":
        """The stage of a run resumed at `after_step`: frames later than that (written after the
        checkpoint by the interrupted leg) are cleared, and new frames append to the stage."""
        pxr = _pxr()
        self = cls.__new__(cls)
        self.path = Path(path)
        self.stage = pxr.Usd.Stage.Open(str(path))
        if self.stage is None:
            raise ValueError(f"{path} does not open as a USD stage")
        self._impeller_turn = None
        self._slices = {}
        self._cylinders = None
        p = scene.particles
        mesh = pxr.UsdGeom.Mesh.Get(self.stage, "/World/Particles/Cylinders")
        if mesh:
            n_segments = p.segments or 1
            ring_points = (len(mesh.GetFaceVertexCountsAttr().Get()) // p.count - 2) // n_segments  # n_s m quads + 2 caps
            color = pxr.UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor")
            self._cylinders = types.SimpleNamespace(
                diameter=float(p.diameter), n_segments=n_segments, ring_points=ring_points, count=p.count,
                straight=tube_points(straight_centerlines(p.length, n_segments), p.diameter, ring_points),
                points=mesh.GetPointsAttr(), extent=mesh.GetExtentAttr(), colors=color.GetAttr(),
            )  # fmt: skip
            for attr in (self._cylinders.points, self._cylinders.extent, self._cylinders.colors):
                for t in attr.GetTimeSamples():
                    if t > after_step:
                        attr.ClearAtTime(t)
        frame = pxr.UsdGeom.Xform.Get(self.stage, "/World/Impeller")
        if frame:
            rotate_z = pxr.UsdGeom.XformOp.TypeRotateZ
            self._impeller_turn = next(op for op in frame.GetOrderedXformOps() if op.GetOpType() == rotate_z)
            for t in self._impeller_turn.GetTimeSamples():
                if t > after_step:
                    self._impeller_turn.GetAttr().ClearAtTime(t)
        self._steps = (int(self.stage.GetStartTimeCode()), int(after_step))
        self.stage.SetEndTimeCode(after_step)
        self.stage.Save()
        return self

    def _define_box(self, shape):
        corners = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)]) * shape
        edges = [(c, c | bit) for bit in (1, 2, 4) for c in range(8) if not c & bit]
        curves = _pxr().UsdGeom.BasisCurves.Define(self.stage, "/World/Domain")
        curves.CreateTypeAttr("linear")
        curves.CreateCurveVertexCountsAttr(_ints(np.full(len(edges), 2)))
        curves.CreatePointsAttr(_vec3f(corners[np.array(edges).ravel()]))
        curves.CreateWidthsAttr(_pxr().Vt.FloatArray([BOX_LINE_WIDTH * shape.max()]))
        curves.SetWidthsInterpolation("constant")
        curves.CreateExtentAttr(_extent(corners))
        curves.CreateDisplayColorAttr(_vec3f(BOX_COLOR))

    def _wrote(self, step: int):
        """Stretch the stage's time range over `step` and save, so the frame survives a kill."""
        step = int(step)
        first, last = self._steps or (step, step)
        self._steps = (min(first, step), max(last, step))
        self.stage.SetStartTimeCode(self._steps[0])
        self.stage.SetEndTimeCode(self._steps[1])
        self.stage.Save()

    def _mesh(self, prim_path, counts, indices):
        mesh = _pxr().UsdGeom.Mesh.Define(self.stage, prim_path)
        mesh.CreateFaceVertexCountsAttr(_ints(counts))
        mesh.CreateFaceVertexIndicesAttr(_ints(indices))
        mesh.CreateSubdivisionSchemeAttr("none")  # flat polygons, not a Catmull-Clark cage
        return mesh

    # -- cylinders ----------------------------------------------------------------------------

    def add_cylinders(self, diameter, length, n_segments, count, ring_points=16):
        """Define the mesh of `count` cylinders of n_segments segments, ring_points around."""
        counts, indices = tube_topology(n_segments, ring_points)
        per_cylinder = (n_segments + 1) * ring_points
        offsets = per_cylinder * np.arange(count)[:, None]
        _pxr().UsdGeom.Scope.Define(self.stage, "/World/Particles")
        mesh = self._mesh("/World/Particles/Cylinders", np.tile(counts, count), (indices[None, :] + offsets).ravel())
        color = mesh.CreateDisplayColorPrimvar("uniform")
        color.SetIndices(_ints(np.repeat(np.arange(count), len(counts))))
        self._cylinders = types.SimpleNamespace(
            diameter=float(diameter),
            n_segments=int(n_segments),
            ring_points=int(ring_points),
            count=int(count),
            straight=tube_points(straight_centerlines(length, n_segments), diameter, ring_points),
            points=mesh.CreatePointsAttr(),
            extent=mesh.CreateExtentAttr(),
            colors=color.GetAttr(),
        )
        self.stage.Save()

    def write_frame(self, step, positions, quats, centerlines=None, deformation=None):
        """One frame of the cylinders at time code `step`.

        positions (n, 3) centres and quats (n, 4) (x, y, z, w) body -> world; centerlines
        (n, n_s + 1, 3) body-frame points at the segment edges, None for straight cylinders;
        deformation (n,) Δw/d, coloured by |Δw|/d from 0 to DEFORMATION_COLOR_TOP (None: 0).
        """
        c = self._cylinders
        if c is None:
            raise RuntimeError("add_cylinders before write_frame")
        positions = _shaped(positions, (c.count, 3), "positions")
        quats = _shaped(quats, (c.count, 4), "quats")
        if centerlines is None:
            body = c.straight
        else:
            body = tube_points(_shaped(centerlines, (c.count, c.n_segments + 1, 3), "centerlines"), c.diameter, c.ring_points)
        # rotating each cylinder's 3 basis vectors and multiplying is several times faster
        # than rotating every point by its quaternion
        basis = quat_rotate(quats[:, None, :], np.eye(3))
        points = (np.matmul(body, basis) + positions[:, None, :]).astype(np.float32)
        deformation = np.zeros(c.count) if deformation is None else _shaped(deformation, (c.count,), "deformation")
        c.points.Set(_vec3f(points), step)
        c.extent.Set(_extent(points), step)
        c.colors.Set(_vec3f(colormap_rgb(deformation, DEFORMATION_COLOR_TOP)), step)
        self._wrote(step)

    # -- impeller -----------------------------------------------------------------------------

    def add_impeller(self, points, face_counts, face_indices, center=(0.0, 0.0, 0.0)):
        """The impeller mesh, points (m, 3) in its own frame, written once; that frame's origin
        sits at `center` in the box and it turns about its z axis (`write_impeller`)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        face_counts, face_indices = np.asarray(face_counts), np.asarray(face_indices)
        if face_counts.sum() != len(face_indices) or face_indices.min() < 0 or face_indices.max() >= len(points):
            raise ValueError("impeller faces: face_counts must sum to len(face_indices), indices within the points")
        pxr = _pxr()
        frame = pxr.UsdGeom.Xform.Define(self.stage, "/World/Impeller")
        frame.AddTranslateOp().Set(pxr.Gf.Vec3d(*map(float, center)))
        self._impeller_turn = frame.AddRotateZOp()
        mesh = self._mesh("/World/Impeller/Blades", face_counts, face_indices)
        mesh.CreatePointsAttr(_vec3f(points))
        mesh.CreateExtentAttr(_extent(points))
        mesh.CreateDisplayColorAttr(_vec3f(IMPELLER_COLOR))
        self.stage.Save()

    def write_impeller(self, step, angle):
        """The impeller's turn at time code `step`, angle in radians about its z axis. Give the
        accumulated angle, not wrapped to 2π, so that playback between frames turns forward."""
        if self._impeller_turn is None:
            raise RuntimeError("add_impeller before write_impeller")
        self._impeller_turn.Set(math.degrees(angle), step)
        self._wrote(step)

    # -- field slices -------------------------------------------------------------------------

    def write_slice(self, step, plane, values, vmax=None):
        """A coloured grid through the cell centres of one lattice plane at time code `step`.

        plane = (axis, position): the normal axis "x" | "y" | "z" and the plane's coordinate
        along it in cells. values: the field on that plane, indexed [v, u] with (u, v) the
        other two axes in xyz order, which is how a (nz, ny, nx) field slices: speed[:, j, :]
        for a y plane. Colours run 0 .. vmax (this frame's maximum where None), clamped above.
        """
        axis, position = plane
        values = np.asarray(values, dtype=np.float64)
        key = (axis, float(position))
        if key not in self._slices:
            self._slices[key] = self._define_slice(axis, float(position), values.shape)
        colors, shape = self._slices[key]
        if values.shape != shape:
            raise ValueError(f"slice {plane} values have shape {values.shape}; it was defined with {shape}")
        top = float(np.abs(values).max()) if vmax is None else float(vmax)
        colors.Set(_vec3f(colormap_rgb(values, top if top > 0.0 else 1.0)), step)
        self._wrote(step)

    def _define_slice(self, axis, position, shape):
        if axis not in AXES:
            raise ValueError(f"slice axis {axis!r} must be one of x, y, z")
        if len(shape) != 2 or min(shape) < 2:
            raise ValueError(f"slice values must be a 2D array of at least 2 x 2 cells, not {shape}")
        normal = AXES.index(axis)
        u_axis, v_axis = (a for a in range(3) if a != normal)
        n_v, n_u = shape
        points = np.full((n_v, n_u, 3), position)
        points[..., u_axis] = np.arange(n_u)[None, :] + 0.5
        points[..., v_axis] = np.arange(n_v)[:, None] + 0.5
        corner = np.arange(n_v - 1)[:, None] * n_u + np.arange(n_u - 1)[None, :]
        quads = np.stack([corner, corner + 1, corner + n_u + 1, corner + n_u], axis=-1)
        name = f"{axis}_{position:g}".replace(".", "_").replace("-", "m")
        _pxr().UsdGeom.Scope.Define(self.stage, "/World/Slices")
        mesh = self._mesh(f"/World/Slices/{name}", np.full(corner.size, 4), quads)
        mesh.CreatePointsAttr(_vec3f(points))
        mesh.CreateExtentAttr(_extent(points))
        mesh.CreateDoubleSidedAttr(True)
        return mesh.CreateDisplayColorPrimvar("vertex").GetAttr(), shape

    # -- end ----------------------------------------------------------------------------------

    def close(self):
        """Save and let go of the stage (it can then be opened afresh, here or elsewhere)."""
        if self.stage is not None:
            self.stage.Save()
            self.stage = self._cylinders = self._impeller_turn = None
            self._slices = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
