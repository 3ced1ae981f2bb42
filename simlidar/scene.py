"""MuJoCo scenes: loading MJCF, stepping in time, and turning geoms into labelled triangles.

A scene is an MJCF file under the repository's ``scenes/`` folder (``load_scene("street")``)
or any path. What simlidar reads from it, all addressed by name:

Geoms
    Every geom becomes triangles (planes, boxes, spheres, capsules, cylinders, ellipsoids,
    meshes, height fields), except geoms in group ``LIDAR_INVISIBLE_GROUP`` (5). Its semantic
    class is its name prefix (``building_facade_2`` -> building; see simlidar.labels), its
    instance ``GEOM_INSTANCE_OFFSET + geom id``, its material the name of its MJCF
    ``material`` (``"default"`` without one). Planes of size 0 (infinite in MuJoCo) become
    ``INFINITE_PLANE_HALF`` metres squares. Height fields give their top surface only.
Static and dynamic geometry
    Geoms welded to the world (world body, bodies without joints under it) are static: one
    Embree scene for the whole sequence. Geoms of mocap bodies and bodies with joints (free
    bodies under physics) are dynamic: one Embree scene per body, built once in the body's
    frame and moved rigidly each time (:meth:`Scene.dynamic_targets`).
Sensor mounts
    Sites named ``lidar_*``; their frame is the sensor frame (x forward, y left, z up). A
    site on a moving body gives ego-motion. A site inside geometry gives a warning at load.
Subject region
    A box site named ``subject_region``: its centre and its half sizes in x and y (axis
    aligned, the site's rotation is ignored) bound where the subject may stand.
Paths (MJCF ``<custom><numeric>``)
    ``path_<body>``: ``speed x0 y0 z0 x1 y1 z1 ...`` (m/s, metres): a mocap body moves along
    the polyline, its yaw turned to the direction of travel (body +x forward, on top of its
    MJCF orientation). ``person_<name>``: ``speed x0 y0 x1 y1 ...``: a walking path for
    another person (posed by the capture with the SMPL body), feet on the ground. Both go
    to the end and back again, for ever (ping-pong), so every time t is defined.
Initial velocities
    ``vel_<body>``: ``vx vy vz wx wy wz`` for a free body's joint at reset (a rolling ball).

Time: :meth:`Scene.step_to` sets mocap bodies on their paths at exactly t and advances physics
in steps of the model's timestep (free bodies are at the last step not after t); going back
in time resets and replays, so a scene is deterministic in t.
"""
from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass
from pathlib import Path as _FsPath
from typing import Callable

import mujoco
import numpy as np
import trimesh

from simlidar.labels import Semantic, geom_instance, semantic_from_name, NO_PART
from simlidar.primitives import Primitive, proxy_mesh
from simlidar.raycast import DEFAULT_MATERIAL, EmbreeMesh, Mesh, cast

SCENES_DIR = _FsPath(os.environ.get("SIMLIDAR_SCENES_DIR",
                                    _FsPath(__file__).resolve().parent.parent / "scenes"))
LIDAR_INVISIBLE_GROUP = 5
# MuJoCo's infinite planes need an edge; 500 m is beyond every sensor's maximum range from
# anywhere inside our scenes.
INFINITE_PLANE_HALF = 500.0
# Segments around a circle of a curved primitive's proxy: rays get exact hits whatever the
# count; fewer segments only send a few more rays through the shell between proxy and surface
# (cast again), and a proxy's faces stand at most r (1 / cos(pi / 32) - 1) = 0.0048 r out.
DEFAULT_SEGMENTS = 32
# Directions probed to tell whether a sensor sits inside geometry.
_INSIDE_PROBES = 26


def available_scenes() -> tuple[str, ...]:
    """Names of the scenes in SCENES_DIR (file stems of ``*.xml``)."""
    return tuple(sorted(p.stem for p in SCENES_DIR.glob("*.xml")))


@dataclass(frozen=True)
class Path:
    """A polyline walked at constant speed, there and back again.

    Attributes
    ----------
    name : str, the custom field's name without its prefix (a body or a person's name)
    waypoints : (K, 3) float64, metres, world (for people z is the ground under them)
    speed : float, m/s
    ground : callable or None, ``ground(x, y) -> z`` (people: feet follow the terrain)
    """

    name: str
    waypoints: np.ndarray
    speed: float
    ground: Callable | None = None

    @property
    def start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def end(self) -> np.ndarray:
        return self.waypoints[-1]

    @functools.cached_property
    def _polyline(self) -> tuple:
        """(d (K-1, 3), cum (K,), length): the legs, the arc length at each waypoint and the
        whole, made once (the scene's mocap bodies ask for them at every sector). The waypoints
        are not changed after the path is made."""
        d = np.diff(self.waypoints, axis=0)
        seg = np.linalg.norm(d, axis=1)
        return d, np.concatenate([[0.0], np.cumsum(seg)]), float(seg.sum())

    @property
    def length(self) -> float:
        """Metres along the polyline, one way."""
        return self._polyline[2]

    def _arc(self, t):
        t = np.asarray(t, dtype=np.float64)
        length = self.length
        if length == 0 or self.speed == 0:
            return np.zeros_like(t), np.ones_like(t)
        s = np.mod(self.speed * t, 2 * length)
        back = s > length
        return np.where(back, 2 * length - s, s), np.where(back, -1.0, 1.0)

    def position(self, t) -> np.ndarray:
        """Position (..., 3) float64, metres, at time(s) t (...,) seconds."""
        out = self.flat_position(t)
        if self.ground is not None:
            out[..., 2] = self.ground(out[..., 0], out[..., 1])
        return out

    def flat_position(self, t) -> np.ndarray:
        """``position`` before the ground is read under it: z is the polyline's own (a caller
        posing several walkers asks the ground once for all of them)."""
        s, _ = self._arc(t)
        cum = self._polyline[1]
        return np.stack([np.interp(s, cum, self.waypoints[:, k]) for k in range(3)], axis=-1)

    def heading(self, t) -> np.ndarray:
        """Yaw (...,) radians of the direction of travel (about +z, 0 = +x) at time(s) t."""
        s, sign = self._arc(t)
        d, cum, _ = self._polyline
        k = np.clip(np.searchsorted(cum[1:], s, side="left"), 0, len(d) - 1)
        yaw = np.arctan2(d[k, 1], d[k, 0])  # per call, on the legs asked for: as ever
        return np.where(sign > 0, yaw, yaw + np.pi)


def _yaw_quat(yaw) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _quat_mul(a, b) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, np.float64), np.asarray(b, np.float64))
    return out


_CURVED = {int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
           int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
           int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid"}


def geom_triangles(model: mujoco.MjModel, geom_id: int, segments: int = DEFAULT_SEGMENTS):
    """The triangles of one geom in the geom's own frame.

    Curved primitives (sphere, capsule, cylinder, ellipsoid) give their circumscribed proxy
    (simlidar.primitives.proxy_mesh): ray casting replaces hits on it by the exact ones.

    Parameters
    ----------
    model : mujoco.MjModel
    geom_id : int
    segments : int, segments around every circle of curved primitives

    Returns
    -------
    vertices : (V, 3) float64, metres, geom frame
    faces : (F, 3) int32, counter-clockwise seen from outside (height fields: from above)
    """
    g = mujoco.mjtGeom
    kind = int(model.geom_type[geom_id])
    size = model.geom_size[geom_id]
    if kind in _CURVED:
        return proxy_mesh(_CURVED[kind], size, segments)
    if kind == g.mjGEOM_PLANE:
        hx, hy = [s if s > 0 else INFINITE_PLANE_HALF for s in size[:2]]
        v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
        return v, np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    if kind == g.mjGEOM_BOX:
        m = trimesh.creation.box(extents=2 * size)
    elif kind == g.mjGEOM_MESH:
        mid = model.geom_dataid[geom_id]
        va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return (model.mesh_vert[va:va + vn].astype(np.float64),
                model.mesh_face[fa:fa + fn].astype(np.int32))
    elif kind == g.mjGEOM_HFIELD:
        return _hfield_triangles(model, model.geom_dataid[geom_id])
    else:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom_id)
        raise ValueError(f"geom {name!r} (id {geom_id}) has type {kind}, which simlidar cannot "
                         f"tessellate; valid: plane, hfield, sphere, capsule, ellipsoid, "
                         f"cylinder, box, mesh")
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int32)


def _hfield_triangles(model, hid):
    nrow, ncol = model.hfield_nrow[hid], model.hfield_ncol[hid]
    rx, ry, ez, _base = model.hfield_size[hid]
    adr = model.hfield_adr[hid]
    # MuJoCo stores row r at y = -ry + 2 ry r / (nrow - 1), column c at x likewise, heights
    # normalised to [0, 1] and scaled by the elevation size.
    z = model.hfield_data[adr:adr + nrow * ncol].reshape(nrow, ncol) * ez
    x = np.linspace(-rx, rx, ncol)
    y = np.linspace(-ry, ry, nrow)
    xx, yy = np.meshgrid(x, y)
    v = np.stack([xx, yy, z], axis=-1).reshape(-1, 3)
    r, c = np.meshgrid(np.arange(nrow - 1), np.arange(ncol - 1), indexing="ij")
    a = (r * ncol + c).ravel()
    b, d, e = a + 1, a + ncol, a + ncol + 1
    # Each cell split along its (r, c) -> (r+1, c+1) diagonal, as MuJoCo's own collision
    # and ray prisms are (checked against mj_ray in the tests).
    f = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, d], 1)]).astype(np.int32)
    return v.astype(np.float64), f


def _load_model(path: _FsPath) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        # MuJoCo's message already names the element and line; add the file.
        raise ValueError(f"{path}: {str(err).strip()}") from None


def load_scene(name_or_path, segments: int = DEFAULT_SEGMENTS) -> "Scene":
    """Load a scene by name (see available_scenes()) or from an MJCF path.

    Parameters
    ----------
    name_or_path : str or os.PathLike, a scene name (``"street"``) or a ``.xml`` path
    segments : int, tessellation of curved primitives (segments around a circle)
    """
    text = os.fspath(name_or_path)
    if text.endswith(".xml") or os.sep in text:
        path = _FsPath(text)
        if not path.is_file():
            raise ValueError(f"scene file {text!r} does not exist")
    else:
        names = available_scenes()
        if text not in names:
            raise ValueError(f"unknown scene {text!r}; valid: {', '.join(names)}")
        path = SCENES_DIR / f"{text}.xml"
    return Scene(_load_model(path), name=path.stem, path=path, segments=segments)


class Scene:
    """A MuJoCo model and its data, stepped in time, with labelled triangles.

    Parameters
    ----------
    model : mujoco.MjModel
    name : str
    path : pathlib.Path or None
    segments : int, tessellation of curved primitives
    """

    def __init__(self, model: mujoco.MjModel, name: str = "scene", path=None,
                 segments: int = DEFAULT_SEGMENTS):
        if segments < 3:
            raise ValueError(f"segments must be >= 3, got {segments}")
        self.model = model
        self.data = mujoco.MjData(model)
        self.name = name
        self.path = path
        self.segments = segments
        m = model
        self.sensor_sites: tuple[str, ...] = tuple(
            n for n in (self._name(mujoco.mjtObj.mjOBJ_SITE, i) for i in range(m.nsite))
            if n and n.startswith("lidar_"))
        self._numeric = {self._name(mujoco.mjtObj.mjOBJ_NUMERIC, i):
                         m.numeric_data[m.numeric_adr[i]:m.numeric_adr[i] + m.numeric_size[i]].copy()
                         for i in range(m.nnumeric)}
        self._mocap_quat0 = m.body_quat.copy()
        self.occluder_paths: dict[str, Path] = {}
        for key, val in self._numeric.items():
            if key.startswith("path_"):
                body = key[len("path_"):]
                bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
                if bid < 0 or m.body_mocapid[bid] < 0:
                    raise ValueError(f"{path}: custom numeric {key!r} names {body!r}, which is "
                                     f"not a mocap body")
                self.occluder_paths[body] = Path(body, self._waypoints(key, val, 3), float(val[0]))
        self._velocities = {}
        for key, val in self._numeric.items():
            if key.startswith("vel_"):
                body = key[len("vel_"):]
                bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
                jnt = m.body_jntadr[bid] if bid >= 0 else -1
                if jnt < 0 or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE or len(val) != 6:
                    raise ValueError(f"{path}: custom numeric {key!r} needs a body with a free "
                                     f"joint and 6 numbers (vx vy vz wx wy wz)")
                self._velocities[m.jnt_dofadr[jnt]] = val
        self._build_geometry()
        self.people_paths: tuple[Path, ...] = tuple(
            Path(key[len("person_"):], self._ground_waypoints(self._waypoints(key, val, 2)),
                 float(val[0]), ground=self.ground_height)
            for key, val in sorted(self._numeric.items()) if key.startswith("person_"))
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "subject_region")
        if sid >= 0:
            c, h = m.site_pos[sid][:2], m.site_size[sid][:2]
            self.subject_region = np.stack([c - h, c + h])
        else:
            self.subject_region = None
        self.reset()
        self._warn_sensors_inside()

    # ------------------------------------------------------------------ naming helpers
    def _name(self, obj, i) -> str:
        return mujoco.mj_id2name(self.model, obj, i) or ""

    def _waypoints(self, key, val, dim):
        pts = val[1:]
        if len(val) < 1 + 2 * dim or len(pts) % dim or val[0] < 0:
            raise ValueError(f"{self.path}: custom numeric {key!r} must be 'speed' then at "
                             f"least two points of {dim} numbers, speed >= 0")
        pts = pts.reshape(-1, dim)
        return np.concatenate([pts, np.zeros((len(pts), 3 - dim))], axis=1) if dim < 3 else pts

    def _ground_waypoints(self, pts):
        pts = pts.copy()
        pts[:, 2] = self.ground_height(pts[:, 0], pts[:, 1])
        return pts

    # ------------------------------------------------------------------ geometry
    def _geom_mesh(self, gid, rotation, translation) -> Mesh:
        v, f = geom_triangles(self.model, gid, self.segments)
        name = self._name(mujoco.mjtObj.mjOBJ_GEOM, gid)
        mat = self.model.geom_matid[gid]
        mname = self._name(mujoco.mjtObj.mjOBJ_MATERIAL, mat) if mat >= 0 else DEFAULT_MATERIAL
        kind = int(self.model.geom_type[gid])
        exact = ((Primitive(_CURVED[kind], self.model.geom_size[gid].copy(), np.asarray(rotation, float),
                            np.asarray(translation, float)),) if kind in _CURVED else ())
        return Mesh(v @ rotation.T + translation, f, geom_instance(gid),
                    int(semantic_from_name(name)), NO_PART, gid, 0, (mname or DEFAULT_MATERIAL,),
                    0 if exact else -1, exact)

    def _build_geometry(self):
        m, d = self.model, mujoco.MjData(self.model)
        mujoco.mj_forward(m, d)
        static, by_body = [], {}
        for gid in range(m.ngeom):
            if m.geom_group[gid] == LIDAR_INVISIBLE_GROUP:
                continue
            weld = m.body_weldid[m.geom_bodyid[gid]]
            gr, gt = d.geom_xmat[gid].reshape(3, 3), d.geom_xpos[gid]
            if weld == 0:
                static.append(self._geom_mesh(gid, gr, gt))
            else:
                br, bt = d.xmat[weld].reshape(3, 3), d.xpos[weld]
                # The geom's pose in its weld body's frame: constant, since they are welded.
                by_body.setdefault(weld, []).append(
                    self._geom_mesh(gid, br.T @ gr, br.T @ (gt - bt)))
        self.static_mesh: Mesh = Mesh.concatenate(static)
        self.body_meshes: dict[str, Mesh] = {
            self._name(mujoco.mjtObj.mjOBJ_BODY, b): Mesh.concatenate(ms)
            for b, ms in by_body.items()}
        self._body_ids = {self._name(mujoco.mjtObj.mjOBJ_BODY, b): b for b in by_body}
        self._static_scene = None
        self._dynamic_built: dict[str, EmbreeMesh] = {}
        ground = self.static_mesh.semantic == int(Semantic.GROUND)
        self._ground_target = None
        if ground.any():
            sm = self.static_mesh
            self._ground_target = EmbreeMesh(Mesh(sm.vertices, sm.faces[ground], 0, 0, 0, 0, 0))
            self._ground_top = float(sm.vertices[np.unique(sm.faces[ground])][:, 2].max()) + 1.0

    @property
    def dynamic_bodies(self) -> tuple[str, ...]:
        """Names of the bodies whose geoms move (mocap and jointed bodies with geoms)."""
        return tuple(self.body_meshes)

    def static_scene(self) -> EmbreeMesh:
        """The Embree scene of the static geometry, identity pose (built on first use, then cached)."""
        if self._static_scene is None:
            self._static_scene = EmbreeMesh(self.static_mesh)
        return self._static_scene

    def body_pose(self, body: str):
        """World pose of a body at the current time: rotation (3, 3), translation (3,) m."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            names = [self._name(mujoco.mjtObj.mjOBJ_BODY, i) for i in range(self.model.nbody)]
            raise ValueError(f"unknown body {body!r}; valid: {', '.join(n for n in names if n)}")
        return self.data.xmat[bid].reshape(3, 3).copy(), self.data.xpos[bid].copy()

    def dynamic_targets(self) -> list[EmbreeMesh]:
        """One EmbreeMesh per dynamic body, posed at the current time (built once each)."""
        out = []
        for name, mesh in self.body_meshes.items():
            if name not in self._dynamic_built:
                self._dynamic_built[name] = EmbreeMesh(mesh)
            out.append(self._dynamic_built[name].moved(*self.body_pose(name)))
        return out

    def world_mesh(self) -> Mesh:
        """All geometry (static and dynamic) at the current time as one Mesh, world frame."""
        parts = [self.static_mesh]
        for name, mesh in self.body_meshes.items():
            parts.append(mesh.moved(*self.body_pose(name)))
        return Mesh.concatenate(parts)

    def ground_height(self, x, y) -> np.ndarray:
        """Height (...) float64, metres, of the ground-class surface under (x, y) (...).

        The same triangles the LiDAR sees, so feet put there touch the scanned ground; nan
        where there is no ground below.
        """
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if self._ground_target is None:
            return np.full(x.shape, np.nan)
        o = np.stack([x.ravel(), y.ravel(), np.full(x.size, self._ground_top)], axis=1)
        d = np.broadcast_to([0.0, 0.0, -1.0], o.shape)
        h = cast(o, d, 1e4, self._ground_target, threads=1)
        return (self._ground_top - h.range).reshape(x.shape)

    def sample_subject_position(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform position (3,) in the subject region, z on the ground; needs the region."""
        if self.subject_region is None:
            raise ValueError(f"scene {self.name!r} has no 'subject_region' site")
        xy = rng.uniform(self.subject_region[0], self.subject_region[1])
        return np.array([xy[0], xy[1], float(self.ground_height(xy[0], xy[1]))])

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self):
        """Back to t = 0: initial state, initial velocities, mocap bodies on their paths."""
        mujoco.mj_resetData(self.model, self.data)
        for dof, vel in self._velocities.items():
            self.data.qvel[dof:dof + 6] = vel
        self._place_mocap(0.0)
        mujoco.mj_forward(self.model, self.data)

    def _place_mocap(self, t: float):
        for body, path in self.occluder_paths.items():
            bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
            k = self.model.body_mocapid[bid]
            self.data.mocap_pos[k] = path.position(t)
            self.data.mocap_quat[k] = _quat_mul(_yaw_quat(float(path.heading(t))),
                                                self._mocap_quat0[bid])

    def step_to(self, t: float):
        """Advance to time t (seconds); an earlier t resets and replays from 0."""
        if not np.isfinite(t) or t < 0:
            raise ValueError(f"t must be finite and >= 0, got {t}")
        dt = self.model.opt.timestep
        if self.model.nv == 0:
            # Nothing moves under physics (only mocap bodies on their paths): the state at t is
            # their placement at t, whatever came before, so there is nothing to step or replay.
            self.data.time = t
            self._place_mocap(t)
            mujoco.mj_forward(self.model, self.data)
            return
        if t < self.data.time - 1e-9:
            self.reset()
        while self.data.time + dt <= t + 1e-9:
            self._place_mocap(self.data.time)
            mujoco.mj_step(self.model, self.data)
        self._place_mocap(t)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ sensors
    def sensor_pose(self, site: str | None = None):
        """World pose of a sensor site now: rotation (3, 3) sensor -> world, origin (3,) m.

        site : str or None, a ``lidar_*`` site (the first one when None)
        """
        if site is None:
            if not self.sensor_sites:
                raise ValueError(f"scene {self.name!r} has no lidar_* site")
            site = self.sensor_sites[0]
        if site not in self.sensor_sites:
            raise ValueError(f"unknown sensor site {site!r}; valid: {', '.join(self.sensor_sites)}")
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
        return self.data.site_xmat[sid].reshape(3, 3).copy(), self.data.site_xpos[sid].copy()

    def sensor_on_moving_body(self, site: str) -> bool:
        """True when the site's body moves (ego-motion)."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
        return bool(self.model.body_weldid[self.model.site_bodyid[sid]] != 0)

    def _warn_sensors_inside(self):
        if not self.sensor_sites:
            return
        world = EmbreeMesh(self.world_mesh())
        rng = np.random.default_rng(0)  # fixed probe directions: a check, not a sample
        probe = rng.normal(size=(_INSIDE_PROBES, 3))
        for site in self.sensor_sites:
            _, origin = self.sensor_pose(site)
            hits = cast(origin, probe, 1e4, world, threads=1)
            if not hits.hit.any():
                continue
            raw = world.normals[hits.triangle[hits.hit]]
            unit = probe[hits.hit] / np.linalg.norm(probe[hits.hit], axis=1, keepdims=True)
            # Leaving through the back of outward-facing surfaces means starting inside.
            back = np.einsum("ij,ij->i", raw, unit) > 0
            if back.mean() > 0.5:
                geoms = sorted({self._name(mujoco.mjtObj.mjOBJ_GEOM, g)
                                for g in hits.geom[hits.hit][back] if g >= 0})
                warnings.warn(f"scene {self.name!r}: sensor site {site!r} at "
                              f"{np.round(origin, 3).tolist()} lies inside geometry "
                              f"({', '.join(geoms)})", stacklevel=3)
