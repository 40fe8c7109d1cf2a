"""USD playback stage of a run: deformed cylinders coloured by deflection, the impeller turning,
the domain box and optional velocity slices, one time sample per output frame.

Time: a time code is one lattice step (the stage's documentation and its customLayerData
"warpfib:timeCodeUnit" say so, "warpfib:secondsPerTimeCode" gives dt where the scene has an SI
scale, "warpfib:stepsPerFrame" the output interval). A run's stage (`UsdWriter.for_scene`)
plays one output frame per viewer frame at 24 fps: timeCodesPerSecond is 24 x the output
interval, whatever dt is (1 / dt, real time, would play a 200-step run of a 0.03 ms step in
6.6 ms). Lengths are lattice cells; metersPerUnit is the SI cell size dx when known, else 1.

Files: the stage `playback.usd` is a small root layer; its geometry and its time samples live
in the folder beside it, `playback.d/`:
  static.usd      every prim, its topology and the names and types of animated attributes
  manifest.usd    the animated attributes (the value-clip manifest)
  000000.usd ...  value clips: consecutive frames' time samples, about CLIP_BYTES each
The root sublayers static.usd and names the clips (USD value clips, on /World), so any USD
reader composes one stage with every frame. Each write rewrites the last clip whole and then
the root, each beside itself and renamed over the old one (warpfib.io.atomic): a viewer on a
live run, or a kill at any instant, only ever meets a complete stage whose frames are all
written. A frame costs one clip and the root, not the whole stage. Side files take the root's
extension: .usd and .usdc are binary crate files, .usda is text (slower; for reading).

Stage layout (z up):
  /World                      Xform, the default prim
  /World/Domain               BasisCurves: the 12 edges of the box [0, nx] x [0, ny] x [0, nz]
  /World/Particles/Cylinders  Mesh: all cylinders in one mesh. Cylinder i owns the points
                              [i P, (i + 1) P), P = (n_s + 1) m: m points around each of the
                              n_s + 1 rings at its segment edges, ring k at [k m, (k + 1) m).
                              Faces: n_s m side quads then two m-gon caps per cylinder.
                              primvars:displayColor is uniform and indexed: the face -> cylinder
                              indices are written once, one colour per cylinder per frame.
  /World/Particles/Bodies/b000000 ...  where fibers break: one Mesh per body slot instead,
                              its points, topology (the tube of the body's own c segments),
                              extent, constant displayColor and visibility time-sampled: a
                              slot without a body is "invisible" at that frame, a fragment
                              visible from the frame it appears.
  /World/Impeller             Xform (translate, rotateZ time-sampled) over the Mesh "Blades"
  /World/Slices/<axis>_<pos>  Mesh: a grid through cell centres, vertex colours of a field

One mesh for all cylinders writes a frame in a few array-sized calls, however many cylinders.
"""

import errno
import functools
import hashlib
import math
import os
import types
from pathlib import Path

import numpy as np
from matplotlib import colormaps

from warpfib.bodies import quat_rotate
from warpfib.impeller import impeller_mesh
from warpfib.io import atomic
from warpfib.io.tubes import straight_centerlines, tube_points, tube_topology

COLORMAP = "viridis"
DEFORMATION_COLOR_TOP = 0.1  # |Δw|/d at the top of the colour scale (0 at the bottom); larger clamp
FRAMES_PER_SECOND = 24.0
DEFAULT_TIME_CODES_PER_SECOND = FRAMES_PER_SECOND * 100  # one viewer frame per default output interval
BOX_LINE_WIDTH = 0.002  # of the largest box side
BOX_COLOR = (0.6, 0.6, 0.6)
IMPELLER_COLOR = (0.75, 0.75, 0.8)
STAGE_EXTENSIONS = (".usd", ".usdc", ".usda")
AXES = "xyz"
CLIP_BYTES = 8 << 20  # a clip is rewritten at every frame it holds: keep that cheap
SLICE_KEY = "warpfib:slice"  # custom data of a slice prim: its plane and shape, for reopening
BODIES = "/World/Particles/Bodies"  # the scope of the body slots of fibers that break


class StageError(ValueError):
    """A playback stage that a run cannot continue; the message says why."""


@functools.cache
def load_pxr():
    """The pxr modules, imported on first use so that warpfib runs without usd-core (ImportError
    then, saying how to install it)."""
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError as err:
        raise ImportError(
            "writing USD stages needs usd-core (the pxr package): python3 -m pip install usd-core"
        ) from err
    return types.SimpleNamespace(Gf=Gf, Sdf=Sdf, Tf=Tf, Usd=Usd, UsdGeom=UsdGeom, Vt=Vt)


def _vec3f(array):
    return load_pxr().Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(array, dtype=np.float32).reshape(-1, 3))


def _ints(array):
    return load_pxr().Vt.IntArray.FromNumpy(np.ascontiguousarray(array, dtype=np.int32).ravel())


def _extent(points):
    # numpy reduces contiguous columns some 20x faster than (N, 3) along axis 0
    columns = np.ascontiguousarray(np.asarray(points).reshape(-1, 3).T)
    return _vec3f(np.stack([columns.min(axis=1), columns.max(axis=1)]))


def colormap_rgb(values, top: float) -> np.ndarray:
    """(…, 3) float32 RGB of |values| on the colormap, 0 .. top, clamped above top."""
    scaled = np.clip(np.abs(np.asarray(values, dtype=np.float64)) / top, 0.0, 1.0)
    return np.asarray(colormaps[COLORMAP](scaled), dtype=np.float32)[..., :3]


def _shaped(array, shape: tuple, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}; expected {shape}")
    return array


def _export(layer, path):
    """Write `layer` to `path` whole (atomic.replace); USD's write errors become OSError."""

    def write(temporary):
        try:
            written = layer.Export(str(temporary))
        except load_pxr().Tf.ErrorException as err:
            text = str(err)
            code = next(
                (c for c in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES) if os.strerror(c) in text),
                errno.EIO,
            )
            raise OSError(code, os.strerror(code)) from None
        if not written:
            raise OSError(errno.EIO, "USD could not write the layer")

    atomic.replace(path, write)


def _open_layer(path):
    """The layer at `path` as an in-memory copy (edits never reach the file), or StageError."""
    pxr = load_pxr()
    try:
        layer = pxr.Sdf.Layer.OpenAsAnonymous(str(path)) if Path(path).is_file() else None
    except pxr.Tf.ErrorException:
        layer = None
    if layer is None:
        raise StageError(f"{path} is missing or does not open as a USD layer")
    return layer


def _clips(root) -> list:
    """[file name, first time code] of each value clip the root layer names."""
    world = root.GetPrimAtPath("/World")
    clips = world.GetInfo("clips").get("default", {}) if world and world.HasInfo("clips") else {}
    names = [Path(asset.path).name for asset in clips.get("assetPaths", [])]
    return [[names[int(index)], float(time)] for time, index in clips.get("active", [])]


class UsdWriter:
    """One USD stage per run; `write_*` add time samples at time code `step`, each leaving a
    complete stage on disk."""

    def __init__(
        self,
        path,
        domain_shape,
        meters_per_unit=1.0,
        time_codes_per_second=DEFAULT_TIME_CODES_PER_SECOND,
        seconds_per_step=None,
        steps_per_frame=None,
    ):
        """path: .usd or .usdc (binary) or .usda (text); domain_shape (nx, ny, nz) cells;
        meters_per_unit: the SI cell size; time_codes_per_second: steps a second of playback,
        by default one viewer frame per 100 steps at 24 fps; seconds_per_step: dt, and
        steps_per_frame: the steps between frames, recorded in the stage where known."""
        path = Path(path)
        if path.suffix not in STAGE_EXTENSIONS:
            raise ValueError(f"USD stage {path} must end in one of {', '.join(STAGE_EXTENSIONS)}")
        pxr = load_pxr()
        self.path = path
        self.stage = pxr.Usd.Stage.CreateInMemory(f"static{path.suffix}")  # every prim, no time samples
        layer = self.stage.GetRootLayer()
        unit = "" if seconds_per_step is None else f" of {seconds_per_step:.6g} s"
        layer.documentation = f"warpfib run: a time code is one lattice step{unit}; lengths in cells"
        info = {"warpfib:timeCodeUnit": "lattice step", "warpfib:lengthUnit": "cell"}
        if seconds_per_step is not None:
            info["warpfib:secondsPerTimeCode"] = float(seconds_per_step)
        if steps_per_frame is not None:
            info["warpfib:stepsPerFrame"] = int(steps_per_frame)
        layer.customLayerData = info
        pxr.UsdGeom.SetStageUpAxis(self.stage, "Z")  # the layout of the module docstring
        pxr.UsdGeom.SetStageMetersPerUnit(self.stage, meters_per_unit)
        self.stage.SetTimeCodesPerSecond(time_codes_per_second)
        self.stage.SetFramesPerSecond(FRAMES_PER_SECOND)
        world = pxr.UsdGeom.Xform.Define(self.stage, "/World")
        self.stage.SetDefaultPrim(world.GetPrim())
        self._define_box(np.asarray(domain_shape, dtype=np.float64))
        self.manifest = pxr.Sdf.Layer.CreateAnonymous(f"manifest{path.suffix}")
        self._clips = []  # [file name, first time code]; the last one takes new samples
        self._clip, self._clip_bytes, self._clip_last = None, 0, None  # its layer, size, last step
        self._closed = {}  # file name -> digest of the samples of a clip that takes no more
        self._steps = None  # (first, last) step written
        self._cylinders = self._bodies = None
        self._impeller_turn = None
        self._slices = {}
        atomic.parts_folder(path).mkdir(exist_ok=True)
        self._changed = {"static", "manifest"}
        self._save()

    @classmethod
    def for_scene(cls, path, scene) -> "UsdWriter":
        """The stage of a scene: its box, SI scale, one output frame per viewer frame, and its
        cylinders and impeller if it has them."""
        si, interval = scene.units, scene.output.interval
        writer = cls(
            path,
            scene.domain.shape,
            si.dx if si is not None else 1.0,
            FRAMES_PER_SECOND * interval,
            seconds_per_step=si.dt if si is not None else None,
            steps_per_frame=interval,
        )
        p = scene.particles
        if scene.breaks:  # one body slot a segment
            writer.add_bodies(p.diameter, p.length, p.segments, p.count * p.segments)
        elif p is not None and p.shape == "cylinder":
            writer.add_cylinders(p.diameter, p.length, p.segments or 1, p.count)
        if scene.impeller is not None:
            writer.add_impeller(*impeller_mesh(scene.impeller), center=scene.impeller.centre)
        return writer

    @staticmethod
    def check(path, last_step: int, digests=None):
        """StageError unless the stage at `path` opens with every layer it names, its frames
        reach `last_step` (-1: none needed) and, given `digests` (clip path in the run directory
        -> digest, as `digests` gave them), are the frames the run wrote up to it. Reads only."""
        root = _open_layer(path)
        folder = atomic.parts_folder(path)
        for name in ["static" + Path(path).suffix, "manifest" + Path(path).suffix]:
            _open_layer(folder / name)
        clips = {_key(folder / name): (_open_layer(folder / name), first) for name, first in _clips(root)}
        if digests is not None:
            found = {
                name: _samples_digest(clip, last_step) for name, (clip, first) in clips.items() if first <= last_step
            }
            for name in sorted(found.keys() | digests.keys()):
                if found.get(name) != digests.get(name):
                    raise StageError(
                        f"{Path(path).parent / name} differs from the frames the run wrote up to "
                        "its checkpoint (checksum mismatch)"
                    )
        if last_step >= 0 and not (root.HasEndTimeCode() and root.endTimeCode >= last_step):
            raise StageError(f"{path} ends before step {last_step}, the checkpoint's last frame")

    def digests(self, last_step: int) -> dict:
        """Clip path in the run directory (playback.d/000000.usd) -> digest of its samples up
        to `last_step`."""
        folder = atomic.parts_folder(self.path)
        found = {_key(folder / name): digest for name, digest in self._closed.items()}
        if self._clip is not None:
            found[_key(folder / self._clips[-1][0])] = _samples_digest(self._clip, last_step)
        return found

    @classmethod
    def reopen(cls, path, after_step: int) -> "UsdWriter":
        """The stage of a run resumed at `after_step`: frames later than that (written after the
        checkpoint by the interrupted leg) are cleared, and new frames append to the stage;
        `check` it first."""
        pxr = load_pxr()
        self = cls.__new__(cls)
        self.path = Path(path)
        ext, folder = self.path.suffix, atomic.parts_folder(self.path)
        root = _open_layer(self.path)
        self.stage = pxr.Usd.Stage.Open(_open_layer(folder / f"static{ext}"))
        self.manifest = _open_layer(folder / f"manifest{ext}")
        self._clips = [clip for clip in _clips(root) if clip[1] <= after_step]
        self._clip, self._clip_bytes, self._clip_last = None, 0, after_step
        self._closed = {name: _samples_digest(_open_layer(folder / name), after_step) for name, _ in self._clips[:-1]}
        self._steps = None
        if self._clips:
            self._clip = _open_layer(folder / self._clips[-1][0])
            self._clip_bytes = (folder / self._clips[-1][0]).stat().st_size
            _erase_samples_after(self._clip, after_step)
            self._steps = (int(root.startTimeCode), int(min(root.endTimeCode, after_step)))
        self._find_prims()
        self._changed = {"clip"} if self._clip is not None else set()
        self._save()
        return self

    def _find_prims(self):
        """The handles write_* need, from the prims of a reopened stage."""
        pxr = load_pxr()
        self._cylinders = None
        mesh = pxr.UsdGeom.Mesh.Get(self.stage, "/World/Particles/Cylinders")
        if mesh:
            info = mesh.GetPrim().GetCustomData()
            self._cylinders = self._cylinder_handles(
                mesh, info["diameter"], info["length"], info["segments"], info["count"], info["ring_points"]
            )
        scope = self.stage.GetPrimAtPath(BODIES)
        self._bodies = None
        if scope:
            info = scope.GetCustomData()
            keys = ("diameter", "length", "segments", "slots", "ring_points")
            self._bodies = self._body_handles(scope, *(info[key] for key in keys))
        turn = pxr.UsdGeom.Xformable.Get(self.stage, "/World/Impeller")
        self._impeller_turn = turn.GetOrderedXformOps()[-1] if turn else None
        self._slices = {}
        slices = self.stage.GetPrimAtPath("/World/Slices")
        for prim in slices.GetChildren() if slices else []:
            key = prim.GetCustomDataByKey(SLICE_KEY)
            mesh = pxr.UsdGeom.Mesh(prim)
            self._slices[(key["axis"], float(key["position"]))] = (
                mesh.GetDisplayColorPrimvar().GetAttr(),
                tuple(key["shape"]),
            )

    def _define_box(self, shape):
        corners = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)]) * shape
        edges = [(c, c | bit) for bit in (1, 2, 4) for c in range(8) if not c & bit]
        curves = load_pxr().UsdGeom.BasisCurves.Define(self.stage, "/World/Domain")
        curves.CreateTypeAttr("linear")
        curves.CreateCurveVertexCountsAttr(_ints(np.full(len(edges), 2)))
        curves.CreatePointsAttr(_vec3f(corners[np.array(edges).ravel()]))
        curves.CreateWidthsAttr(load_pxr().Vt.FloatArray([BOX_LINE_WIDTH * shape.max()]))
        curves.SetWidthsInterpolation("constant")
        curves.CreateExtentAttr(_extent(corners))
        curves.CreateDisplayColorAttr(_vec3f(BOX_COLOR))

    def _mesh(self, prim_path, counts, indices):
        mesh = load_pxr().UsdGeom.Mesh.Define(self.stage, prim_path)
        mesh.CreateFaceVertexCountsAttr(_ints(counts))
        mesh.CreateFaceVertexIndicesAttr(_ints(indices))
        mesh.CreateSubdivisionSchemeAttr("none")  # flat polygons, not a Catmull-Clark cage
        return mesh

    # -- writing ------------------------------------------------------------------------------

    def _sample(self, attribute, value, step: int, nbytes: int):
        """A time sample of `attribute` (declared on the static stage) into the last clip; a
        clip past CLIP_BYTES is closed when a later step begins."""
        pxr = load_pxr()
        if self._opens_clip(step):
            if self._clip is not None:
                self._closed[self._clips[-1][0]] = _samples_digest(self._clip, self._clip_last)
            self._clips.append([f"{len(self._clips):06d}{self.path.suffix}", float(step)])
            self._clip, self._clip_bytes = pxr.Sdf.Layer.CreateAnonymous(f"clip{self.path.suffix}"), 0
        self._clip_last = step
        path = attribute.GetPath()
        for layer in (self.manifest, self._clip):
            if not layer.GetAttributeAtPath(path):
                prim = pxr.Sdf.CreatePrimInLayer(layer, path.GetPrimPath())
                pxr.Sdf.AttributeSpec(prim, path.name, attribute.GetTypeName())
                if layer is self.manifest:
                    self._changed.add("manifest")
        self._clip.SetTimeSample(path, step, value)
        self._clip_bytes += nbytes
        self._changed.add("clip")

    def _opens_clip(self, step: int) -> bool:
        """Whether a sample at `step` goes to a new clip (none yet, or the last one full)."""
        return self._clip is None or (self._clip_bytes >= CLIP_BYTES and step > self._clip_last)

    def _wrote(self, step: int):
        """Stretch the stage's time range over `step` and save, so the frame survives a kill."""
        first, last = self._steps or (step, step)
        self._steps = (min(first, step), max(last, step))
        self._save()

    def _save(self):
        """Write what changed, the root last: it names only layers already on disk."""
        folder, ext = atomic.parts_folder(self.path), self.path.suffix
        if "static" in self._changed:
            _export(self.stage.GetRootLayer(), folder / f"static{ext}")
        if "manifest" in self._changed:
            _export(self.manifest, folder / f"manifest{ext}")
        if "clip" in self._changed:
            _export(self._clip, folder / self._clips[-1][0])
        _export(self._root(), self.path)
        self._changed = set()
        used = {f"static{ext}", f"manifest{ext}"} | {name for name, _ in self._clips}
        for path in folder.iterdir():
            if path.name not in used:
                path.unlink(missing_ok=True)

    def _root(self):
        """The root layer: the stage's metadata, the static sublayer and the clips."""
        pxr = load_pxr()
        static = self.stage.GetRootLayer()
        root = pxr.Sdf.Layer.CreateAnonymous(f"root{self.path.suffix}")
        for key in ("upAxis", "metersPerUnit"):
            root.pseudoRoot.SetInfo(key, static.pseudoRoot.GetInfo(key))
        for key in ("timeCodesPerSecond", "framesPerSecond", "documentation", "customLayerData", "defaultPrim"):
            setattr(root, key, getattr(static, key))
        root.subLayerPaths.append(f"{atomic.parts_folder(self.path).name}/static{self.path.suffix}")
        if self._steps is not None:
            root.startTimeCode, root.endTimeCode = self._steps
        if self._clips:
            folder = atomic.parts_folder(self.path).name
            world = pxr.Sdf.CreatePrimInLayer(root, "/World")
            world.SetInfo(
                "clips",
                {
                    "default": {
                        "assetPaths": pxr.Sdf.AssetPathArray([f"{folder}/{name}" for name, _ in self._clips]),
                        "active": pxr.Vt.Vec2dArray(
                            [pxr.Gf.Vec2d(first, k) for k, (_, first) in enumerate(self._clips)]
                        ),
                        "times": pxr.Vt.Vec2dArray([pxr.Gf.Vec2d(t, t) for t in self._steps]),  # stage time = clip time
                        "primPath": "/World",
                        "manifestAssetPath": pxr.Sdf.AssetPath(f"{folder}/manifest{self.path.suffix}"),
                    }
                },
            )
        return root

    # -- cylinders ----------------------------------------------------------------------------

    def add_cylinders(self, diameter, length, n_segments, count, ring_points=16):
        """Define the mesh of `count` cylinders of n_segments segments, ring_points around."""
        counts, indices = tube_topology(n_segments, ring_points)
        per_cylinder = (n_segments + 1) * ring_points
        offsets = per_cylinder * np.arange(count)[:, None]
        load_pxr().UsdGeom.Scope.Define(self.stage, "/World/Particles")
        mesh = self._mesh("/World/Particles/Cylinders", np.tile(counts, count), (indices[None, :] + offsets).ravel())
        mesh.CreatePointsAttr()
        mesh.CreateExtentAttr()
        color = mesh.CreateDisplayColorPrimvar("uniform")
        color.SetIndices(_ints(np.repeat(np.arange(count), len(counts))))
        sizes = {
            "diameter": float(diameter),
            "length": float(length),
            "segments": int(n_segments),
            "count": int(count),
            "ring_points": int(ring_points),
        }
        mesh.GetPrim().SetCustomData(sizes)
        self._cylinders = self._cylinder_handles(mesh, **sizes)
        self._changed.add("static")
        self._save()

    @staticmethod
    def _cylinder_handles(mesh, diameter, length, segments, count, ring_points):
        return types.SimpleNamespace(
            diameter=float(diameter),
            n_segments=int(segments),
            ring_points=int(ring_points),
            count=int(count),
            straight=tube_points(straight_centerlines(length, segments), diameter, ring_points),
            points=mesh.GetPointsAttr(),
            extent=mesh.GetExtentAttr(),
            colors=mesh.GetDisplayColorPrimvar().GetAttr(),
        )

    def write_frame(self, step, positions, quats, centerlines=None, deformation=None, segments=None):
        """One frame of the cylinders at time code `step`.

        positions (n, 3) centres and quats (n, 4) (x, y, z, w) body -> world; centerlines
        (n, n_s + 1, 3) body-frame points at the segment edges, None for straight cylinders;
        deformation (n,) Δw/d, coloured by |Δw|/d from 0 to DEFORMATION_COLOR_TOP (None: 0).
        A stage of body slots (`add_bodies`) takes n = the slots and segments (n,), each
        slot's segments c (0: no body); its centerlines rows past c + 1 are not read (NaN).
        """
        if self._bodies is not None:
            self._write_bodies(int(step), positions, quats, centerlines, deformation, segments)
            return
        c = self._cylinders
        if c is None:
            raise RuntimeError("add_cylinders before write_frame")
        positions = _shaped(positions, (c.count, 3), "positions")
        quats = _shaped(quats, (c.count, 4), "quats")
        if centerlines is None:
            body = c.straight
        else:
            body = tube_points(
                _shaped(centerlines, (c.count, c.n_segments + 1, 3), "centerlines"), c.diameter, c.ring_points
            )
        # rotating each cylinder's 3 basis vectors and multiplying is several times faster
        # than rotating every point by its quaternion
        basis = quat_rotate(quats[:, None, :], np.eye(3))
        points = (np.matmul(body, basis) + positions[:, None, :]).astype(np.float32)
        deformation = np.zeros(c.count) if deformation is None else _shaped(deformation, (c.count,), "deformation")
        colors = colormap_rgb(deformation, DEFORMATION_COLOR_TOP)
        step = int(step)
        self._sample(c.points, _vec3f(points), step, points.nbytes)
        self._sample(c.extent, _extent(points), step, 24)
        self._sample(c.colors, _vec3f(colors), step, colors.nbytes)
        self._wrote(step)

    # -- bodies that break --------------------------------------------------------------------

    def add_bodies(self, diameter, length, n_segments, slots, ring_points=16):
        """Define the meshes of `slots` body slots of fibers of n_segments segments that break
        (BODIES), each empty and invisible until `write_frame` gives it a body."""
        pxr = load_pxr()
        pxr.UsdGeom.Scope.Define(self.stage, "/World/Particles")
        scope = pxr.UsdGeom.Scope.Define(self.stage, BODIES).GetPrim()
        sizes = {
            "diameter": float(diameter),
            "length": float(length),
            "segments": int(n_segments),
            "slots": int(slots),
            "ring_points": int(ring_points),
        }
        scope.SetCustomData(sizes)
        for slot in range(slots):
            mesh = pxr.UsdGeom.Mesh.Define(self.stage, _body_path(slot))
            for create in (mesh.CreateFaceVertexCountsAttr, mesh.CreateFaceVertexIndicesAttr, mesh.CreatePointsAttr):
                create()
            mesh.CreateSubdivisionSchemeAttr("none")
            mesh.CreateExtentAttr()
            mesh.CreateDisplayColorPrimvar("constant")
            mesh.CreateVisibilityAttr("invisible")
        self._bodies = self._body_handles(scope, **sizes)
        self._changed.add("static")
        self._save()

    @staticmethod
    def _body_handles(scope, diameter, length, segments, slots, ring_points):
        pxr = load_pxr()
        meshes = [pxr.UsdGeom.Mesh(scope.GetStage().GetPrimAtPath(_body_path(slot))) for slot in range(slots)]
        return types.SimpleNamespace(
            diameter=float(diameter),
            h=float(length) / int(segments),
            n_segments=int(segments),
            ring_points=int(ring_points),
            slots=int(slots),
            written=None,  # each slot's segments as the last clip holds them; None: not known
            clip=None,  # the number of clips when they were written
            meshes=[
                types.SimpleNamespace(
                    points=mesh.GetPointsAttr(),
                    counts=mesh.GetFaceVertexCountsAttr(),
                    indices=mesh.GetFaceVertexIndicesAttr(),
                    extent=mesh.GetExtentAttr(),
                    color=mesh.GetDisplayColorPrimvar().GetAttr(),
                    visibility=mesh.GetVisibilityAttr(),
                )
                for mesh in meshes
            ],
        )

    def _write_bodies(self, step, positions, quats, centerlines, deformation, segments):
        """One frame of the body slots: each body a tube of its own c segments, the empty
        slots invisible. Bodies of one length are meshed together. Visibility and topology,
        held between samples, are written where a slot's body changed, and for every slot in
        each clip's first frame (a clip holds all it shows)."""
        c = self._bodies
        if segments is None:
            raise ValueError("a stage of body slots needs each slot's segments")
        segments = np.asarray(segments)
        if segments.shape != (c.slots,) or segments.min() < 0 or segments.max() > c.n_segments:
            raise ValueError(f"segments must be ({c.slots},) whole numbers from 0 to {c.n_segments}")
        positions = _shaped(positions, (c.slots, 3), "positions")
        quats = _shaped(quats, (c.slots, 4), "quats")
        if centerlines is not None:
            centerlines = _shaped(centerlines, (c.slots, c.n_segments + 1, 3), "centerlines")
        deformation = np.zeros(c.slots) if deformation is None else _shaped(deformation, (c.slots,), "deformation")
        colors = colormap_rgb(deformation, DEFORMATION_COLOR_TOP)
        basis = quat_rotate(quats[:, None, :], np.eye(3))
        fresh = c.written is None or c.clip != len(self._clips) or self._opens_clip(step)
        changed = np.ones(c.slots, bool) if fresh else segments != c.written
        for slot in np.flatnonzero(changed & (segments == 0)):
            self._sample(c.meshes[slot].visibility, "invisible", step, 8)
        for count in np.unique(segments[segments > 0]):
            slots = np.flatnonzero(segments == count)
            if centerlines is None:  # straight: c h along body x1, centred on the origin
                lines = straight_centerlines(count * c.h, count).repeat(len(slots), axis=0)
            else:
                lines = centerlines[slots, : count + 1]
                if not np.isfinite(lines).all():
                    raise ValueError(
                        f"centerlines of bodies of {count} segments are not finite in their {count + 1} points"
                    )
            body = tube_points(lines, c.diameter, c.ring_points)
            points = (np.matmul(body, basis[slots]) + positions[slots, None, :]).astype(np.float32)
            face_counts, face_indices = (_ints(a) for a in tube_topology(int(count), c.ring_points))
            for slot, own in zip(slots, points):
                mesh = c.meshes[slot]
                if changed[slot]:
                    self._sample(mesh.visibility, "inherited", step, 8)
                    self._sample(mesh.counts, face_counts, step, 4 * len(face_counts))
                    self._sample(mesh.indices, face_indices, step, 4 * len(face_indices))
                self._sample(mesh.points, _vec3f(own), step, own.nbytes)
                self._sample(mesh.extent, _extent(own), step, 24)
                self._sample(mesh.color, _vec3f(colors[slot]), step, 12)
        c.written, c.clip = segments.copy(), len(self._clips)
        self._wrote(step)

    # -- impeller -----------------------------------------------------------------------------

    def add_impeller(self, points, face_counts, face_indices, center=(0.0, 0.0, 0.0)):
        """The impeller mesh, points (m, 3) in its own frame, written once; that frame's origin
        sits at `center` in the box and it turns about its z axis (`write_impeller`)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        face_counts, face_indices = np.asarray(face_counts), np.asarray(face_indices)
        if face_counts.sum() != len(face_indices) or face_indices.min() < 0 or face_indices.max() >= len(points):
            raise ValueError("impeller faces: face_counts must sum to len(face_indices), indices within the points")
        pxr = load_pxr()
        frame = pxr.UsdGeom.Xform.Define(self.stage, "/World/Impeller")
        frame.AddTranslateOp().Set(pxr.Gf.Vec3d(*map(float, center)))
        self._impeller_turn = frame.AddRotateZOp()
        mesh = self._mesh("/World/Impeller/Blades", face_counts, face_indices)
        mesh.CreatePointsAttr(_vec3f(points))
        mesh.CreateExtentAttr(_extent(points))
        mesh.CreateDisplayColorAttr(_vec3f(IMPELLER_COLOR))
        self._changed.add("static")
        self._save()

    def write_impeller(self, step, angle):
        """The impeller's turn at time code `step`, angle in radians about its z axis. Give the
        accumulated angle, not wrapped to 2π, so that playback between frames turns forward."""
        if self._impeller_turn is None:
            raise RuntimeError("add_impeller before write_impeller")
        self._sample(self._impeller_turn.GetAttr(), math.degrees(angle), int(step), 4)
        self._wrote(int(step))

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
        rgb = colormap_rgb(values, top if top > 0.0 else 1.0)
        self._sample(colors, _vec3f(rgb), int(step), rgb.nbytes)
        self._wrote(int(step))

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
        load_pxr().UsdGeom.Scope.Define(self.stage, "/World/Slices")
        mesh = self._mesh(f"/World/Slices/{name}", np.full(corner.size, 4), quads)
        mesh.CreatePointsAttr(_vec3f(points))
        mesh.CreateExtentAttr(_extent(points))
        mesh.CreateDoubleSidedAttr(True)
        mesh.GetPrim().SetCustomDataByKey(SLICE_KEY, {"axis": axis, "position": position, "shape": _ints(shape)})
        self._changed.add("static")
        return mesh.CreateDisplayColorPrimvar("vertex").GetAttr(), shape

    # -- end ----------------------------------------------------------------------------------

    def close(self):
        """Let go of the stage: every write has already left it complete on disk."""
        self.stage = self._cylinders = self._bodies = self._impeller_turn = self._clip = None
        self._slices = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _body_path(slot: int) -> str:
    return f"{BODIES}/b{slot:06d}"


def _key(part: Path) -> str:
    """The path of a part file in the run directory: playback.d/000000.usd."""
    return f"{part.parent.name}/{part.name}"


def _samples_digest(layer, last_step: float) -> str:
    """SHA-256 over the time samples of `layer` up to `last_step`: path, time, type, shape, bytes."""
    paths = []
    layer.Traverse(layer.pseudoRoot.path, lambda path: paths.append(path) if path.IsPropertyPath() else None)
    digest = hashlib.sha256()
    for path in sorted(paths, key=str):
        for time in layer.ListTimeSamplesForPath(path):
            if time <= last_step:
                value = np.asarray(layer.QueryTimeSample(path, time))
                digest.update(f"{path} {time} {value.dtype.str} {value.shape}\n".encode())
                digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


def _erase_samples_after(layer, step: int):
    """Remove the time samples later than `step` from every attribute of `layer`."""

    def visit(path):
        if path.IsPropertyPath():
            for time in layer.ListTimeSamplesForPath(path):
                if time > step:
                    layer.EraseTimeSample(path, time)

    layer.Traverse(layer.pseudoRoot.path, visit)
