"""One LiDAR frame, and a sequence of them, end to end.

A frame is a sweep. Its rays are cut into sectors by firing time (``effects.sector_of``); each
sector sees the scene, the sensor's own pose and every person at the sector's own time, so a
spinning sensor smears moving people as a real one does (one sector is a frozen frame at
mid-sweep). Per sector:

1. the MuJoCo scene is stepped to the sector's time; rigid movers are placed (free of cost:
   rays go into their frame) and the sensor site gives the origin and rotation;
2. people are posed at that time with the body layer (all people and all sectors in one batch
   per frame) and become labelled dynamic meshes, built only when the sector's rays enter
   their box;
3. rays (and their beam-divergence sub-rays) are cast against the static scene, the movers and
   the people; the nearest hit wins.

Then the sub-rays are combined into one return per beam, and noise, dropout and intensity are
applied (``effects.apply_point_effects``). Points are reported as a real sensor reports them:
the beam's direction in the sensor frame times the measured range, so ego-motion distorts them
too. Clutter (noise balls near people) is added last. Ground truth is given for the frame's
timestamp, mid-sweep.

Frames: world is z up (MuJoCo's); the sensor frame is the mount site's (x forward, y left, z up).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from simlidar import effects as fx
from simlidar import rotations as rot
from simlidar.body import Body
from simlidar.labels import NO_HIT, Semantic
from simlidar.motion import Motion
from simlidar.raycast import Mesh, RoiSelector, cast
from simlidar.scene import Path, Scene
from simlidar.sensors import Sensor
from simlidar.skeleton import JOINT_INDEX, NUM_JOINTS

# Body parts whose surface is bare skin; the rest wears clothing.
SKIN_PARTS = tuple(JOINT_INDEX[n] for n in ("head", "left_hand", "right_hand", "left_wrist", "right_wrist"))
PERSON_MATERIALS = ("skin", "clothing")
# A person's box is grown by this much before testing whether a sector's rays can reach it,
# so that mixed-pixel sub-rays at the silhouette are not cut off.
_BOX_MARGIN = 0.05
# Angular margin (radians) when picking the rays that point at a person's box: half a column
# of a 2048-column sensor, so a ray grazing the box edge is never left out.
_ANGLE_MARGIN = np.radians(0.1)


# ----------------------------------------------------------------------------- placing bodies

def transform_smpl(pose, trans, pelvis_rest, rotation, translation):
    """Carry SMPL parameters through a rigid map x -> rotation @ x + translation.

    smplx places the body as ``R_root (v - J0) + J0 + trans``, so moving the body rigidly
    turns the root and moves the pelvis ``J0 + trans``, not ``trans`` itself.

    Parameters
    ----------
    pose : (N, 24, 3) axis-angle; only the root (joint 0) changes
    trans : (N, 3) metres
    pelvis_rest : (3,) J0 of the body's shape in the canonical frame (``Body.rest_joints()[0]``)
    rotation : (3, 3) or (N, 3, 3); translation : (3,) or (N, 3)

    Returns
    -------
    pose (N, 24, 3), trans (N, 3) float64
    """
    pose = np.array(pose, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    r = np.broadcast_to(np.asarray(rotation, dtype=np.float64), (len(pose), 3, 3))
    root = rot.axis_angle_to_matrix(pose[:, 0])
    pose[:, 0] = rot.matrix_to_axis_angle(r @ root)
    pelvis = np.einsum("nij,nj->ni", r, pelvis_rest + trans) + translation
    return pose, pelvis - pelvis_rest


def facing_yaw(pose_root) -> np.ndarray:
    """(N,) yaw (about world z, 0 = +x) of where a body faces; canonical +z is its front."""
    m = rot.axis_angle_to_matrix(np.asarray(pose_root, dtype=np.float64).reshape(-1, 3))
    front = m[:, :, 2]
    return np.arctan2(front[:, 1], front[:, 0])


@dataclass(frozen=True, eq=False)
class Actor:
    """A person in the scene.

    motion : the person's motion in the z-up world (ground at z = 0), time 0 at ``start``
    instance : instance id (``simlidar.labels.person_instance``); the subject is 1
    path : when given, the motion is walked along this scene path instead: its drift is
        replaced by the path's position and its heading by the path's direction of travel
        (the gait's own sway and bounce stay)
    start : scene time (s) at which the motion's first frame plays
    """

    motion: Motion
    instance: int
    path: Path | None = None
    start: float = 0.0

    def world_smpl(self, times, pelvis_rest) -> tuple[np.ndarray, np.ndarray]:
        """SMPL pose (N, 24, 3) and trans (N, 3) in the world at scene times (N,) s."""
        t = np.asarray(times, dtype=np.float64)
        pose, trans = self.motion.sample(t - self.start)
        if self.path is None:
            return pose, trans
        m = self.motion
        p0 = m.trans[0] + pelvis_rest
        drift = (m.trans[-1] - m.trans[0]) / max(m.duration, 1e-9)
        drift[2] = 0.0
        yaw0 = float(np.angle(np.exp(1j * facing_yaw(m.pose[:, 0])).mean()))
        rel = trans + pelvis_rest - (p0 + np.outer(np.clip(t - self.start, 0, m.duration), drift))
        rel[:, 2] = trans[:, 2] + pelvis_rest[2]  # height of the pelvis above the ground
        turn = rot.rot_z(self.path.heading(t) - yaw0)  # (N, 3, 3)
        pelvis = self.path.position(t) + np.einsum("nij,nj->ni", turn, rel)
        root = rot.axis_angle_to_matrix(pose[:, 0])
        pose = pose.copy()
        pose[:, 0] = rot.matrix_to_axis_angle(turn @ root)
        return pose, pelvis - pelvis_rest


# ----------------------------------------------------------------------------- results

@dataclass
class PersonTruth:
    """Ground truth of one person at a frame's timestamp, in the sensor frame.

    instance : int; betas : (10,)
    pose : (24, 3) axis-angle, the root carrying the canonical body into the sensor frame
    trans : (3,) metres, smplx's translation in the sensor frame
    joints : (24, 3) metres, sensor frame (``body.forward(pose, betas, trans)``)
    box : (2, 3) metres, sensor frame, the posed mesh's axis-aligned box
    """

    instance: int
    betas: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    box: np.ndarray


@dataclass
class Scan:
    """One labelled sweep. N returned points, all arrays (N, ...).

    points : (N, 3) float32 metres, sensor frame
    range : (N,) float32 metres, measured
    intensity : (N,) float32 in [0, 1]
    ring, column : (N,) beam and azimuth column (or shot index) of the ray
    time_offset : (N,) float32 seconds after the frame start
    instance : (N,) int32 (simlidar.labels: subject 1, people 2.., geoms 1000 + id, clutter 0)
    semantic : (N,) int16 Semantic; part : (N,) int16 body part, -1 off people
    mixed : (N,) bool, a mixed pixel blending depths at an edge
    triangle : (N,) int32, triangle of the hit surface in its mesh (people: the body's faces)
    timestamp : float seconds, the frame's time (mid-sweep)
    sensor_rotation : (3, 3) sensor -> world at the timestamp; sensor_origin : (3,) metres
    people : list of PersonTruth
    rays_cast : rays (sub-rays included) cast for this frame
    """

    points: np.ndarray
    range: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray
    column: np.ndarray
    time_offset: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    part: np.ndarray
    mixed: np.ndarray
    triangle: np.ndarray
    timestamp: float
    sensor_rotation: np.ndarray
    sensor_origin: np.ndarray
    people: list = field(default_factory=list)
    rays_cast: int = 0

    def __len__(self) -> int:
        return len(self.range)


# ----------------------------------------------------------------------------- capture

class Capture:
    """A sensor on a scene's mount, people moving through it: frames on demand.

    Parameters
    ----------
    scene : Scene
    sensor : Sensor
    body : Body
    actors : list of Actor (the subject first, by convention instance 1)
    betas : (P, 10) per actor, or None for zeros
    effects : EffectsConfig
    mount : ``lidar_*`` site, or None for the scene's first
    start_time : scene time of frame 0's start, seconds
    threads : ray-casting threads (default: all cores)
    """

    def __init__(self, scene: Scene, sensor: Sensor, body: Body, actors, betas=None,
                 effects: fx.EffectsConfig | None = None, mount: str | None = None,
                 start_time: float = 0.0, threads: int | None = None):
        self.scene = scene
        self.sensor = sensor
        self.body = body
        self.actors = list(actors)
        self.betas = (np.zeros((len(self.actors), 10), np.float32) if betas is None
                      else np.asarray(betas, np.float32).reshape(len(self.actors), 10))
        self.effects = effects or fx.EffectsConfig()
        self.mount = mount if mount is not None else (scene.sensor_sites[0] if scene.sensor_sites else None)
        if self.mount is None:
            raise ValueError(f"scene {scene.name!r} has no lidar_* site to mount the sensor on")
        self.start_time = float(start_time)
        self.threads = threads or os.cpu_count() or 1
        self._static = scene.static_scene()
        self._pelvis_rest = np.stack([body.rest_joints(b)[0] for b in self.betas]) if self.actors else np.zeros((0, 3))
        # int32 and contiguous once, so every person Mesh shares this very array and the
        # ray caster's per-faces conversion cache is hit rather than redone per frame.
        self._faces = np.ascontiguousarray(body.faces, dtype=np.int32)
        faces = self._faces
        self._tri_part = body.part_labels[faces[:, 0]].astype(np.int16)
        self._tri_material = np.where(np.isin(self._tri_part, SKIN_PARTS), 0, 1).astype(np.int16)
        self._selector_cache = (None, None, None)
        self._bias = (fx.ring_bias(sensor.n_rings, self.effects.noise.bias_sigma, self.effects.noise.bias_seed)
                      if self.effects.noise.enabled else None)

    # -- people --------------------------------------------------------------------------

    def people_smpl(self, times) -> tuple[np.ndarray, np.ndarray]:
        """World SMPL pose (P, N, 24, 3) and trans (P, N, 3) of every actor at times (N,) s."""
        out = [a.world_smpl(times, self._pelvis_rest[i]) for i, a in enumerate(self.actors)]
        n = len(np.atleast_1d(times))
        if not out:
            return np.zeros((0, n, NUM_JOINTS, 3)), np.zeros((0, n, 3))
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def _pose_people(self, times):
        """Vertices (P, N, V, 3) and joints (P, N, 24, 3), world, at times (N,)."""
        pose, trans = self.people_smpl(times)
        p, n = pose.shape[:2]
        if p == 0:
            return np.zeros((0, n, self.body.num_vertices, 3), np.float32), np.zeros((0, n, NUM_JOINTS, 3), np.float32)
        betas = np.repeat(self.betas, n, axis=0)
        v, j = self.body.forward(pose.reshape(p * n, NUM_JOINTS, 3).astype(np.float32), betas,
                                 trans.reshape(p * n, 3).astype(np.float32))
        return v.reshape(p, n, -1, 3), j.reshape(p, n, NUM_JOINTS, 3)

    def _selector(self, pattern) -> RoiSelector:
        """Azimuth-sorted rays of a pattern, made once per pattern (spinning sensors: once)."""
        key = id(pattern.directions)
        if self._selector_cache[0] != key:
            self._selector_cache = (key, RoiSelector(pattern.directions), pattern.directions)
        return self._selector_cache[1]

    def _person_mesh(self, k: int, vertices) -> Mesh:
        return Mesh.person(vertices, self._faces, self.actors[k].instance, self._tri_part,
                           self._tri_material, PERSON_MATERIALS)

    # -- frames --------------------------------------------------------------------------

    def frame_time(self, frame_index: int) -> float:
        """Scene time (s) at which frame ``frame_index`` starts."""
        return self.start_time + frame_index / self.sensor.frame_rate

    def capture(self, frame_index: int, rng: np.random.Generator, roi_only: bool = False,
                roi_actors=None) -> Scan:
        """Frame ``frame_index``: cast, combine, apply effects, label.

        roi_only : cast only the rays pointing at people (their boxes plus a margin); the points
            returned are exactly those a full sweep returns for those rays
        roi_actors : indices of the actors whose boxes make the region of interest (None: all);
            whatever stands in front of them is still hit
        """
        cfg = self.effects
        sensor = self.sensor
        period = sensor.frame_period
        t0 = self.frame_time(frame_index)
        pattern = sensor.pattern(frame_index)
        n_sec = cfg.distortion.sectors
        sector = fx.sector_of(pattern.time_offset, period, n_sec)
        times = fx.sector_times(t0, period, n_sec)
        stamp = t0 + period / 2
        # Sectors and the ground-truth stamp, posed in one batch and visited in time order,
        # since the scene steps forward cheaply but replays from the start to go back.
        verts, joints = self._pose_people(np.append(times, stamp))  # (P, S + 1, V, 3)
        order = np.argsort(np.append(times, stamp), kind="stable")
        n_sub = cfg.divergence.sub_rays
        divergence = sensor.divergence if cfg.divergence.divergence is None else cfg.divergence.divergence
        sub_rng, clutter_rng, effect_rng = rng.spawn(3)
        selector = self._selector(pattern)

        n_rays = pattern.n_rays
        rng_sub = np.full((n_rays, n_sub), np.inf)
        inc_sub = np.full((n_rays, n_sub), np.nan, np.float32)
        refl_sub = np.zeros((n_rays, n_sub), np.float32)
        ids = {k: np.full((n_rays, n_sub), fill, dtype) for k, fill, dtype in (
            ("instance", NO_HIT, np.int32), ("semantic", int(Semantic.UNLABELLED), np.int16),
            ("part", -1, np.int16), ("triangle", -1, np.int32))}
        cast_mask = np.zeros(n_rays, bool)
        rays_cast = 0
        r_gt = o_gt = None
        for s in order:
            self.scene.step_to(times[s] if s < n_sec else stamp)
            r_s, o_s = self.scene.sensor_pose(self.mount)
            if s == n_sec:
                r_gt, o_gt = r_s, o_s
                continue
            # Rays of this sector that point at each person (its box seen from the sensor,
            # widened by the beam's half-divergence): a person nobody's ray reaches is not built.
            person_rays = []
            for k in range(len(self.actors)):
                lo, hi = verts[k, s].min(0) - _BOX_MARGIN, verts[k, s].max(0) + _BOX_MARGIN
                corners = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3)
                local = (corners - o_s) @ r_s  # world -> sensor frame
                idx = selector.select(np.zeros(3), np.stack([local.min(0), local.max(0)]),
                                      margin=divergence / 2 + _ANGLE_MARGIN)
                person_rays.append(idx[sector[idx] == s])
            if roi_only:
                chosen = range(len(self.actors)) if roi_actors is None else roi_actors
                rays = np.unique(np.concatenate([person_rays[k] for k in chosen] + [np.zeros(0, np.int64)]))
                person_rays = [np.intersect1d(r, rays, assume_unique=True) for r in person_rays]
            else:
                rays = np.flatnonzero(sector == s)
            if len(rays) == 0:
                continue
            d_world = pattern.directions[rays].astype(np.float64) @ r_s.T
            cast_mask[rays] = True
            if n_sub > 1:
                d_cast = fx.subray_directions(d_world, divergence, n_sub, cfg.divergence.pattern,
                                              rng=sub_rng).reshape(-1, 3)
            else:
                d_cast = d_world
            origins = np.broadcast_to(o_s, d_cast.shape)
            people = [self._person_mesh(k, verts[k, s]) for k in range(len(self.actors)) if len(person_rays[k])]
            hits = cast(o_s, d_cast, sensor.max_range, self._static,
                        list(self.scene.dynamic_targets()) + people, threads=self.threads)
            rays_cast += len(d_cast)
            shape = (len(rays), n_sub)
            rng_sub[rays] = hits.range.reshape(shape)
            inc_sub[rays] = hits.incidence.reshape(shape)
            table = _reflectivity(hits.material_names)
            refl_sub[rays] = np.where(hits.material >= 0, table[np.maximum(hits.material, 0)], 0.0).reshape(shape)
            for k in ids:
                ids[k][rays] = getattr(hits, k).reshape(shape)

        # One return per beam.
        if n_sub > 1:
            inten_sub = fx.compute_intensity(rng_sub, np.nan_to_num(inc_sub), refl_sub, cfg.intensity)
            weight_i = inten_sub if cfg.intensity.enabled else np.where(np.isfinite(rng_sub), 1.0, 0.0)
            comb = fx.combine_returns(rng_sub, weight_i, inc_sub, refl_sub, *ids.values(),
                                      mode=cfg.divergence.mode, mixed_pixel=cfg.divergence.mixed_pixel,
                                      range_resolution=cfg.divergence.range_resolution,
                                      edge_threshold=cfg.divergence.edge_threshold)
            r_true, coverage, mixed = comb.range, comb.coverage, comb.mixed
            inc, refl = comb.ids[0], comb.ids[1]
            beam_ids = dict(zip(ids, comb.ids[2:]))
        else:
            r_true, inc, refl = rng_sub[:, 0], inc_sub[:, 0], refl_sub[:, 0]
            coverage, mixed = None, np.zeros(n_rays, bool)
            beam_ids = {k: v[:, 0] for k, v in ids.items()}
        hit = np.isfinite(r_true) & cast_mask
        eff = fx.apply_point_effects(np.where(hit, r_true, np.inf), np.nan_to_num(inc).astype(np.float32),
                                     refl.astype(np.float32), pattern.ring, cfg, effect_rng, sensor=sensor,
                                     coverage=coverage, bias=self._bias)
        keep = eff.keep & hit
        r_meas = np.asarray(eff.ranges)[keep].astype(np.float32)
        points = pattern.directions[keep] * r_meas[:, None]

        people = self._truth(stamp, r_gt, o_gt, verts[:, n_sec], joints[:, n_sec])

        scan = Scan(points=points.astype(np.float32), range=r_meas, intensity=eff.intensity[keep].astype(np.float32),
                    ring=pattern.ring[keep], column=pattern.column[keep],
                    time_offset=pattern.time_offset[keep], instance=beam_ids["instance"][keep],
                    semantic=beam_ids["semantic"][keep], part=beam_ids["part"][keep],
                    mixed=mixed[keep], triangle=beam_ids["triangle"][keep], timestamp=stamp,
                    sensor_rotation=r_gt, sensor_origin=o_gt, people=people, rays_cast=rays_cast)
        if cfg.clutter.enabled and people:
            scan = _add_clutter(scan, cfg.clutter, clutter_rng)
        return scan

    def _truth(self, stamp: float, r_gt, o_gt, verts_PV3, joints_P243) -> list[PersonTruth]:
        """Each person's ground truth at ``stamp`` in the sensor frame, from the world pose."""
        if not self.actors:
            return []
        pose_w, trans_w = self.people_smpl(np.array([stamp]))
        out = []
        for k, actor in enumerate(self.actors):
            pose, trans = transform_smpl(pose_w[k], trans_w[k], self._pelvis_rest[k], r_gt.T, -r_gt.T @ o_gt)
            v = (verts_PV3[k] - o_gt) @ r_gt  # world -> sensor: R^T (x - o), row vectors
            j = (joints_P243[k] - o_gt) @ r_gt
            out.append(PersonTruth(actor.instance, self.betas[k].copy(), pose[0].astype(np.float32),
                                   trans[0].astype(np.float32), j.astype(np.float32),
                                   np.stack([v.min(0), v.max(0)]).astype(np.float32)))
        return out


def _reflectivity(material_names) -> np.ndarray:
    """(M,) float32 reflectivity of each material name; names we do not know take concrete's."""
    default = fx.material_reflectivity("concrete")
    return np.array([fx.MATERIALS.get(str(n), default) for n in material_names], np.float32)


def _add_clutter(scan: Scan, config: fx.ClutterConfig, rng: np.random.Generator) -> Scan:
    boxes = np.stack([p.box for p in scan.people])
    cl = fx.clutter_points(boxes, config, rng, label=int(Semantic.CLUTTER))
    n = len(cl.points)
    if n == 0:
        return scan
    rng_c = np.linalg.norm(cl.points, axis=1).astype(np.float32)
    def cat(a, b):
        return np.concatenate([a, np.asarray(b, a.dtype)])
    return Scan(points=cat(scan.points, cl.points), range=cat(scan.range, rng_c),
                intensity=cat(scan.intensity, rng.uniform(0, 0.2, n)),
                ring=cat(scan.ring, np.full(n, -1)), column=cat(scan.column, np.full(n, -1)),
                time_offset=cat(scan.time_offset, np.zeros(n)), instance=cat(scan.instance, np.zeros(n)),
                semantic=cat(scan.semantic, cl.semantic), part=cat(scan.part, np.full(n, -1)),
                mixed=cat(scan.mixed, np.zeros(n, bool)), triangle=cat(scan.triangle, np.full(n, -1)),
                timestamp=scan.timestamp, sensor_rotation=scan.sensor_rotation,
                sensor_origin=scan.sensor_origin, people=scan.people, rays_cast=scan.rays_cast)
