"""One LiDAR frame, and a sequence of them, end to end.

A frame is a sweep. Its rays are cut into sectors by firing time (:func:`sector_of`); the
scene is stepped to each sector's time. A moving sensor casts each ray from its pose at the
ray's own firing time and every ray sees each moving mover (a car, a rigid body) at its pose
then (both interpolated between the sectors' poses), and people are posed in time slices of
at most ``2 * person_tolerance / speed`` (one grid from the sweep's start), so a spinning
sensor smears moving things as a real one does with no seam at the sectors' edges (one
sector is a frozen frame at mid-sweep). ``Capture._capture`` runs five named steps:

1. ``_plan``: the frame's rays, their sectors, the sectors' times and the stamp (mid-sweep);
2. ``_pose_people``: everyone at every sector time from joints alone (one batch), the
   meshes at the stamp for the truth;
3. ``_step_scene``: the MuJoCo scene at every sector time, in time order: the sensor's and
   the movers' poses, and their tracks through the sweep;
4. ``_cast_sweep``: per sector, the rays that point at each person (``RoiSelector``) and time
   slices of them; the people posed at each slice's time (one skinning batch a sweep, their
   BVHs built in a second thread while the sectors cast), one cast per slice against the static scene, the movers and the people (the nearest hit wins;
   from a still sensor the static hits are reused across sweeps,
   simlidar.raycast.static_hits, and so are the combined returns of the beams no mover or
   person can reach); each actor's visible share;
5. ``_combine`` and ``_measure``: the sub-rays combined into one return per beam, then noise,
   dropout and intensity (``effects.apply_point_effects``); the truth, then clutter.

Points are reported as a real sensor reports them: the beam's direction in the sensor frame
times the measured range, so ego-motion distorts them too. Ground truth is given for the
frame's timestamp, mid-sweep.

Frames: world is z up (MuJoCo's); the sensor frame is the mount site's (x forward, y left, z up).
"""
from __future__ import annotations

import contextlib
import copy
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from simlidar.threads import torch_threads
from simlidar import effects as fx
from simlidar import return_signal
from simlidar import rotations as rot
from simlidar.body import Body
from simlidar.effects.config import check_number
from simlidar.labels import Semantic
from simlidar.raycast import (EmbreeMesh, Mesh, MovingMesh, RoiSelector, StaticHitCache, angular_box, cast,
                              cones_near_boxes)
from simlidar.raycast.casting import nearest
from simlidar.raycast.mesh import column_bounds
# Placement lives with scenario sampling; re-exported here, where callers first found it.
from simlidar.scenario import Actor, facing_yaw, transform_smpl, world_smpl_many  # noqa: F401
from simlidar.scene import Scene
from simlidar.sensors import Sensor
from simlidar.skeleton import JOINT_INDEX, NUM_JOINTS

# Body parts whose surface is bare skin; the rest wears clothing.
SKIN_PARTS = tuple(JOINT_INDEX[n] for n in ("head", "left_hand", "right_hand", "left_wrist", "right_wrist"))
PERSON_MATERIALS = ("skin", "clothing")
# Skin and clothing reach this far beyond the box of a body's joints (the head's top is about
# 0.2 m above the head joint, the belly 0.15 m ahead of the spine, toes beyond the foot joint).
_JOINT_BOX_MARGIN = 0.3
# Fewest triangles probed per body part for its visible share: about 12 % standard error on a
# half-visible hand, enough to tell a hidden part from a seen one.
_VISIBILITY_MIN_PER_PART = 48
# Angular margin (radians) when picking the rays that point at a person's box: half a column
# of a 2048-column sensor, so a ray grazing the box edge is never left out.
_ANGLE_MARGIN = np.radians(0.1)
# Radians added to the azimuth half-width of the box holding a person's boxes at every sector
# time, before it rules a sector out: its interval holds each box's in exact arithmetic, and
# this covers the float64 rounding (~1e-15) of computing both.
_REACH_SLACK = 1e-9


# --------------------------------------------------------------------------------------------
# Sector timing: the sweep cut by firing time, each sector posed at its own time

_BOUNDARY_SLACK = 1e-5  # of a sector's width: float32 rounding of time offsets is ~1e-7


def sector_of(time_offset: np.ndarray, frame_period: float, n_sectors: int) -> np.ndarray:
    """(R,) seconds in [0, frame_period) -> (R,) int64 sector in [0, n_sectors).

    Sector s holds the rays fired in [s, s + 1) * frame_period / n_sectors (a ray within
    1e-5 of a sector's width below a boundary counts as fired on it: float32 rounding).
    """
    check_number("sector_of", "frame_period", frame_period, 0.0, lo_open=True)
    check_number("sector_of", "n_sectors", n_sectors, 1, integer=True)
    t = np.asarray(time_offset, dtype=np.float64)
    # Float32 offsets of rays fired exactly on a boundary may round just below it.
    s = np.floor(t * (n_sectors / frame_period) + _BOUNDARY_SLACK).astype(np.int64)
    return np.clip(s, 0, n_sectors - 1)


def sector_times(frame_start_time: float, frame_period: float, n_sectors: int) -> np.ndarray:
    """(S,) float64 seconds: the time at which each sector's scene is evaluated, its mid time.

    With n_sectors = 1 every ray sees the scene at frame_start_time + frame_period / 2.
    """
    check_number("sector_times", "frame_period", frame_period, 0.0, lo_open=True)
    check_number("sector_times", "n_sectors", n_sectors, 1, integer=True)
    return frame_start_time + (np.arange(n_sectors) + 0.5) * (frame_period / n_sectors)


class PerRayDraws:
    """A stand-in for a numpy Generator whose draws belong to rays, not to the order of casting.

    Each call draws for all ``total`` rays of a sweep (the leading axis) from ``rng`` and returns
    the rows ``index``. Calls are numbered; ``shared`` lets several stand-ins (one per sector)
    reuse the same full draws for their own rays. Supports what the effects use: ``spawn``,
    ``random`` and ``standard_normal``.

    ahead : a Future of ``draw_ahead``'s list (one per child), made from a copy of ``rng``:
        the children ``spawn`` hands out take their draws from it where each matches the call
        (method and shape), the very numbers they would draw; ``plan`` then gives the calls made
    """

    def __init__(self, rng: np.random.Generator, total: int, index, shared: list | None = None,
                 ahead=None):
        self.rng, self.total, self.index = rng, int(total), np.asarray(index)
        self.shared = [] if shared is None else shared
        self._private = shared is None  # nobody else reads these draws: no copy to hand out
        self.calls = 0
        self._every = None  # every ray in order (a full sweep's effects): known at the first draw
        self.ahead = ahead  # the parent's Future (spawn) or this child's drawn list (_draw)
        self.log = []  # (method, full shape) of each draw made
        self.children = None  # those spawn made, when it was called once

    def _draw(self, method: str, size):
        size = (size,) if np.isscalar(size) else tuple(size)
        if size[0] != len(self.index):
            raise ValueError(f"a draw of shape {size} for {len(self.index)} rays")
        full_size = (self.total,) + size[1:]
        if self.calls == len(self.shared):
            drawn = None
            if isinstance(self.ahead, list) and self.ahead:
                # Drawn beforehand from a copy of this generator, in this order: the same numbers
                # where the call matches; else from here on everything is drawn here, as before.
                m, shape, values, after = self.ahead.pop(0)
                if (m, shape) == (method, full_size):
                    drawn, self.rng = values, after
                else:
                    self.ahead = None
            self.shared.append(getattr(self.rng, method)(full_size) if drawn is None else drawn)
        self.log.append((method, full_size))
        full = self.shared[self.calls]
        self.calls += 1
        if self._every is None:
            self._every = len(self.index) == self.total and np.array_equal(self.index, np.arange(self.total))
        if self._every:  # as drawn: no gather; a copy only where another stand-in reads them too
            return full if self._private else full.copy()
        return full[self.index]

    def random(self, size):
        return self._draw("random", size)

    def standard_normal(self, size):
        return self._draw("standard_normal", size)

    def spawn(self, n: int) -> list["PerRayDraws"]:
        ahead = self.ahead.result() if self.ahead is not None and self.children is None else None
        if ahead is not None and len(ahead) != n:
            ahead = None
        kids = [PerRayDraws(child, self.total, self.index, ahead=None if ahead is None else list(ahead[i]))
                for i, child in enumerate(self.rng.spawn(n))]
        self.children = kids if self.children is None else []  # a second spawn: no plan
        return kids

    def plan(self) -> list | None:
        """The calls of this stand-in's children, one list of (method, full shape) a child, as
        ``draw_ahead`` takes them; None unless it drew nothing itself and spawned once."""
        if self.calls or not self.children:
            return None
        return [list(c.log) for c in self.children]


def draw_ahead(rng: np.random.Generator, plan: list) -> list:
    """The draws of ``rng.spawn(len(plan))``'s children, each child's calls in ``plan`` order,
    made from a copy of ``rng`` (itself untouched): per child, [(method, shape, values, the
    child's generator after that draw)], for PerRayDraws' ``ahead``. numpy's generators
    release the GIL while they fill an array, so this runs beside other work in a thread."""
    out = []
    for child, calls in zip(copy.deepcopy(rng).spawn(len(plan)), plan):
        made = []
        for method, shape in calls:
            values = getattr(child, method)(shape)
            made.append((method, shape, values, copy.deepcopy(child)))
        out.append(made)
    return out


# ----------------------------------------------------------------------------- results

@dataclass
class PersonTruth:
    """Ground truth of one person at a frame's timestamp, in the sensor frame.

    instance : int; betas : (10,)
    pose : (24, 3) axis-angle, the root carrying the canonical body into the sensor frame
    trans : (3,) metres, smplx's translation in the sensor frame
    joints : (24, 3) metres, sensor frame (``body.forward(pose, betas, trans)``)
    box : (2, 3) metres, sensor frame, the posed mesh's axis-aligned box
    visible_share : share of the body's surface area in direct line of sight of the sensor
        (front-facing and unoccluded), whatever the beam pattern, when the sweep passes the
        person (the sector holding most of its rays); nan when not computed
    part_visibility : (24,) the same share for each SMPL part's surface; nan when not computed
    """

    instance: int
    betas: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    box: np.ndarray
    visible_share: float = float("nan")
    part_visibility: np.ndarray = field(default_factory=lambda: np.full(NUM_JOINTS, np.nan, np.float32))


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
    label_offset : (N,) float32 metres between the return and the surface it is labelled with,
        along the beam: range noise, and the blend of a mixed pixel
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
    label_offset: np.ndarray | None = None

    # The (N, ...) fields: one row per returned point.
    POINT_FIELDS = ("points", "range", "intensity", "ring", "column", "time_offset", "instance", "semantic",
                    "part", "mixed", "triangle", "label_offset")

    def __post_init__(self):
        if self.label_offset is None:
            self.label_offset = np.zeros(len(self.range), np.float32)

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
    visibility_samples : triangles probed for the visible share (0: every triangle)
    torch_threads : torch's intra-op threads while capturing (restored after each frame);
        None leaves torch alone
    reuse_static_hits : a still sensor casts the static scene once per ray and reuses the
        hits in later full sweeps (simlidar.raycast.static_hits), and keeps the combined
        return of every beam whose divergence cone meets no mover's or person's box
        (simlidar.raycast.cones_near_boxes); the output is the same bit for bit
    """

    def __init__(self, scene: Scene, sensor: Sensor, body: Body, actors, betas=None,
                 effects: fx.EffectsConfig | None = None, mount: str | None = None,
                 start_time: float = 0.0, threads: int | None = None, visibility_samples: int = 4096,
                 torch_threads: int | None = 1, reuse_static_hits: bool = True):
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
        # Everyone's shape is fixed for the sequence: shaped once, posed every sector.
        self._shaped = body.shape(self.betas) if self.actors else None
        self._pelvis_rest = (np.asarray(self._shaped.joints_rest[:, 0], np.float64) if self.actors
                             else np.zeros((0, 3)))
        # int32 and contiguous once, so every person Mesh shares this very array and the
        # ray caster's per-faces conversion cache is hit rather than redone per frame.
        self._faces = np.ascontiguousarray(body.faces, dtype=np.int32)
        faces = self._faces
        self._tri_part = body.part_labels[faces[:, 0]].astype(np.int16)
        self._tri_material = np.where(np.isin(self._tri_part, SKIN_PARTS), 0, 1).astype(np.int16)
        self._person_templates = {}  # actor -> its labelled Mesh, re-posed by _person_mesh
        self._selector_cache = (None, None, None)
        self._sector_selectors = (None, None)  # (key, [(rays (K,), RoiSelector) a sector])
        self._firing_memo = {}  # id(rays) -> (rays, offsets, n_sub, distinct offsets, sub-ray slots, last answer)
        self.visibility_samples = int(visibility_samples)
        self.torch_threads = torch_threads
        self.reuse_static_hits = bool(reuse_static_hits)
        self._still_cache = None  # (key, StaticHitCache) of a still sensor's rays
        self._still_beams = None  # (key, _BeamCache) of a still sensor's static-only beams
        self._axes = None  # (key, (R, 3) world beam axes) of a still sensor
        self._sweep_rays = None  # (key, (R, S, 3) world sub-ray directions) of a still sensor
        self._vis_sample = None
        self._draw_plan = None  # the last sweep's effects draws (PerRayDraws.plan), made ahead next
        # Seconds spent per stage, summed over frames (the generator reports the shares).
        self.timing = {"posing": 0.0, "building": 0.0, "casting": 0.0, "effects": 0.0}
        self.builds = 0  # person meshes built into Embree scenes, over all frames
        self._bias = (fx.ring_bias(sensor.n_rings, self.effects.noise.bias_sigma, self.effects.noise.bias_seed)
                      if self.effects.noise.enabled else None)

    # -- people --------------------------------------------------------------------------

    def people_smpl(self, times) -> tuple[np.ndarray, np.ndarray]:
        """World SMPL pose (P, N, 24, 3) and trans (P, N, 3) of every actor at times (N,) s."""
        n = len(np.atleast_1d(times))
        out = world_smpl_many(self.actors, [times] * len(self.actors), self._pelvis_rest)
        if not out:
            return np.zeros((0, n, NUM_JOINTS, 3)), np.zeros((0, n, 3))
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def _skin(self, k_list, pose, trans) -> np.ndarray:
        """Vertices (len(k_list), V, 3), world, of actors k_list at the given SMPL parameters."""
        k_list = list(k_list)
        if len(k_list) == 0:
            return np.zeros((0, self.body.num_vertices, 3), np.float32)
        v, _ = self.body.forward(np.asarray(pose, np.float32), trans=np.asarray(trans, np.float32),
                                 shaped=self._shaped.take(k_list))
        return v

    def _selector(self, pattern) -> RoiSelector:
        """Azimuth-sorted rays of a pattern, made once per pattern (spinning sensors: once)."""
        key = id(pattern.directions)
        if self._selector_cache[0] != key:
            self._selector_cache = (key, RoiSelector(pattern.directions), pattern.directions)
        return self._selector_cache[1]

    def _sector_selector(self, sweep: "_Sweep", s: int) -> tuple[np.ndarray, RoiSelector]:
        """Sector s's rays (K,) ascending and a selector of their directions, made once per
        pattern and sector count: a person's box is looked up among the sector's rays only
        (the same rays as selecting among all and keeping the sector's; the test is per ray)."""
        p = sweep.pattern
        key = (p.directions, p.time_offset, sweep.period, sweep.n_sec)
        old = self._sector_selectors[0]
        if old is None or not (old[0] is key[0] and old[1] is key[1] and old[2:] == key[2:]):
            per = []
            for q in range(sweep.n_sec):
                rays = np.flatnonzero(sweep.sector == q)
                per.append((rays, RoiSelector(p.directions[rays])))
            self._sector_selectors = (key, per)
        return self._sector_selectors[1][s]

    def _person_mesh(self, k: int, vertices) -> Mesh:
        """Actor k's labelled mesh on vertices (V, 3), world: its labels made and checked once
        (a template) and re-posed with ``Mesh.with_vertices``."""
        template = self._person_templates.get(k)
        if template is None:
            template = self._person_templates[k] = Mesh.person(
                np.zeros((self.body.num_vertices, 3)), self._faces, self.actors[k].instance, self._tri_part,
                self._tri_material, PERSON_MATERIALS)
        return template.with_vertices(vertices)

    # -- frames --------------------------------------------------------------------------

    def frame_time(self, frame_index: int) -> float:
        """Scene time (s) at which frame ``frame_index`` starts."""
        return self.start_time + frame_index / self.sensor.frame_rate

    def capture(self, frame_index: int, rng: np.random.Generator, roi_only: bool = False,
                roi_actors=None, visibility_actors=(0,), start: float | None = None,
                sensor_pose=None, truth_actors=None) -> Scan:
        """Frame ``frame_index``: cast, combine, apply effects, label.

        roi_only : cast only the rays pointing at people (their boxes plus a margin); the points
            returned are exactly those a full sweep returns for those rays
        roi_actors : indices of the actors whose boxes make the region of interest (None: all);
            whatever stands in front of them is still hit
        visibility_actors : indices of the actors whose visible surface share is computed
            (``visibility_samples`` rays each, at the sector that sees most of them)
        start : scene time (s) of the sweep's start; default ``frame_time(frame_index)``.
            The ray pattern is always frame ``frame_index``'s (Livox patterns change per frame).
        truth_actors : indices of the actors whose ground truth ``Scan.people`` holds (None: all;
            each costs a skinned mesh at the timestamp)
        sensor_pose : None (the mount site's pose), or a callable ``t -> (rotation (3, 3) sensor
            -> world, origin (3,) metres)`` giving the sensor's pose at scene time t, for a sensor
            carried by something outside the scene (a robot's base driven by a controller)
        """
        # A frame poses a handful of bodies: torch's own threads would only spin against the
        # ray caster's (posing took 90 ms a frame with two torch threads, 11 ms with one).
        with torch_threads(self.torch_threads or None):
            return self._capture(frame_index, rng, roi_only, roi_actors, visibility_actors, start,
                                 sensor_pose, truth_actors)

    def _capture(self, frame_index: int, rng: np.random.Generator, roi_only: bool = False,
                 roi_actors=None, visibility_actors=(0,), start: float | None = None,
                 sensor_pose=None, truth_actors=None) -> Scan:
        """The frame in five named steps: plan the sweep, pose the people, step the scene,
        cast the sectors, then combine the sub-rays and measure (effects, truth, clutter)."""
        sweep = self._plan(frame_index, start)
        n_act = len(self.actors)
        truth = list(range(n_act)) if truth_actors is None else list(truth_actors)
        bodies = self._pose_people(sweep, truth if truth_actors is None
                                   else sorted(set(truth_actors) | set(visibility_actors)))
        sub_rng, clutter_rng, effect_rng = rng.spawn(3)
        states = self._step_scene(sweep, sensor_pose, roi_only)
        cast = self._cast_sweep(sweep, bodies, states, sub_rng, roi_only, roi_actors, visibility_actors,
                                effect_rng)
        tic = time.perf_counter()
        combined = [self._combine(cast.pieces)] if cast.pieces or not cast.cached else []
        if cast.cached:
            # The kept beams carry their effects' terms: this sweep's beams join them with theirs.
            for b in combined:
                b.terms = self._terms(sweep, b)
        beams = (self._still_beams[1].merged(np.concatenate(cast.cached), combined, cast.store_ahead) if cast.cached
                 else combined[0])
        scan = self._measure(sweep, beams, effect_rng, cast.rays_cast, states.stamp_pose, cast.draws_ahead)
        scan.people = self._truth(bodies.pose_w[:, sweep.n_sec], bodies.trans_w[:, sweep.n_sec],
                                  *states.stamp_pose, bodies.verts_stamp, bodies.joints[:, sweep.n_sec], truth)
        for k, (share, parts) in cast.seen.items():
            if k in truth:
                scan.people[truth.index(k)].visible_share = share
                scan.people[truth.index(k)].part_visibility = parts
        if self.effects.clutter.enabled and scan.people:
            scan = _add_clutter(scan, self.effects.clutter, clutter_rng)
        self._tick("effects", tic)
        return scan

    # -- the capture's steps -------------------------------------------------------------

    def _plan(self, frame_index: int, start: float | None) -> "_Sweep":
        """Step 1: the frame's rays, their sectors, the sectors' times and the stamp."""
        period = self.sensor.frame_period
        t0 = self.frame_time(frame_index) if start is None else float(start)
        pattern = self.sensor.pattern(frame_index)
        n_sec = self.effects.distortion.sectors
        return _Sweep(pattern=pattern, t0=t0, period=period, n_sec=n_sec,
                      sector=sector_of(pattern.time_offset, period, n_sec),
                      times=sector_times(t0, period, n_sec), stamp=t0 + period / 2)

    def _pose_people(self, sweep: "_Sweep", stamp_actors) -> "_Bodies":
        """Step 2: everyone at each sector's time and at the stamp, from joints alone (one
        batch); meshes only at the stamp, for ``stamp_actors`` (truth and visibility), skinned
        with the sweep's people (Capture._pose_sweep)."""
        tic = time.perf_counter()
        n_act, n_sec = len(self.actors), sweep.n_sec
        pose_w, trans_w = self.people_smpl(np.append(sweep.times, sweep.stamp))  # (P, S + 1, 24, 3), (P, S + 1, 3)
        joints = (self.body.joints(pose_w.reshape(-1, NUM_JOINTS, 3).astype(np.float32),
                                   trans=trans_w.reshape(-1, 3).astype(np.float32),
                                   shaped=self._shaped.take(np.repeat(np.arange(n_act), n_sec + 1), vertices=False)
                                   ).reshape(n_act, n_sec + 1, NUM_JOINTS, 3)
                  if n_act else np.zeros((0, n_sec + 1, NUM_JOINTS, 3), np.float32))
        # Each person's fastest joint over the sweep (m/s), from the sector times' joints:
        # it sets how finely the rays that reach the person are sliced in time.
        speed = (np.linalg.norm(np.diff(joints[:, :n_sec], axis=1), axis=-1).max(axis=(1, 2))
                 / (sweep.period / n_sec) if n_sec > 1 else np.zeros(n_act))
        self._tick("posing", tic)
        return _Bodies(pose_w=pose_w, trans_w=trans_w, joints=joints, speed=speed,
                       lo=joints.min(axis=2) - _JOINT_BOX_MARGIN, hi=joints.max(axis=2) + _JOINT_BOX_MARGIN,
                       verts_stamp={}, stamp_actors=list(stamp_actors))

    def _step_scene(self, sweep: "_Sweep", sensor_pose, roi_only: bool = False) -> "_SceneStates":
        """Step 3: the scene at every sector time and the stamp, stepped once in time order
        (it steps forward cheaply but replays from the start to go back): the sensor's pose
        and the movers'. With distortion, tracks through the sectors' poses give the sensor
        (when it moves) and each moving mover a pose at every ray's own firing time."""
        tic = time.perf_counter()
        cfg, n_sec = self.effects.distortion, sweep.n_sec
        poses, movers = {}, {}
        for s in sweep.order:
            t_s = sweep.times[s] if s < n_sec else sweep.stamp
            self.scene.step_to(t_s)
            r_s, o_s = self.scene.sensor_pose(self.mount) if sensor_pose is None else sensor_pose(t_s)
            poses[s] = (np.asarray(r_s, np.float64), np.asarray(o_s, np.float64))
            movers[s] = list(self.scene.dynamic_targets())
        ego, tracks = None, []
        if cfg.enabled and n_sec > 1:
            if cfg.per_ray_sensor_pose:
                ego = _track(sweep.times, [poses[s] for s in range(n_sec)])
            if cfg.per_ray_movers:
                tracks = [_track(sweep.times, [(movers[s][j].rotation, movers[s][j].translation)
                                               for s in range(n_sec)]) for j in range(len(movers[0]))]
        # A sensor that stands still sees the static scene the same way every sweep: its
        # static hits are kept (spinning sensors cast the same rays each sweep; a jittered
        # sub-ray pattern does not). Full sweeps only: a region of interest casts a few
        # hundred rays a frame, and the default job (regions of interest) ran at 0.18x real
        # time with the cache against 0.19-0.20x without (load 11-12).
        still = (self.reuse_static_hits and not roi_only and ego is None and sensor_pose is None
                 and self.sensor.scan == "spinning"
                 and not self.scene.sensor_on_moving_body(self.mount)
                 and (self.effects.divergence.sub_rays == 1 or self.effects.divergence.pattern != "jitter"))
        self._tick("posing", tic)  # posing the scene: its movers and the sensor
        return _SceneStates(poses=poses, movers=movers, ego=ego, mover_tracks=tracks,
                            stamp_pose=poses[n_sec], still=still)

    def _cast_sweep(self, sweep: "_Sweep", bodies: "_Bodies", states: "_SceneStates", sub_rng,
                    roi_only: bool, roi_actors, visibility_actors, effect_rng=None) -> "_SweepHits":
        """Step 4: every sector's rays cast against the scene, its movers and the people.

        Per sector: the rays that point at each person (their box seen from the sensor,
        widened by the beam's half-divergence) and time slices of those rays; then the people
        posed at every slice's time of the sweep (one skinning batch), and one cast per slice.
        Each actor's visible share is measured at the sector holding most of its rays. With a
        builder thread, it also makes the effects' draws from ``effect_rng`` (``draw_ahead``,
        as the last sweep's effects asked for them) and the copy of the kept beams that the
        merge starts from (``_BeamCache.copied``) once the builds are queued.
        """
        n_sec = sweep.n_sec
        # Random draws are made for every ray of the sweep and taken at the rays cast, so a ray's
        # noise, dropout and jitter do not depend on how many others were cast: a region of
        # interest gives what a full sweep gives for its rays, with effects on too.
        draws = _SubRayDraws(sub_rng)
        selector = self._selector(sweep.pattern)
        out = _SweepHits()
        r_0, o_0 = states.poses[sweep.order[0]]
        # actor -> the sector whose time its visibility is measured at
        look = self._look_sectors(visibility_actors, bodies.lo[:, n_sec], bodies.hi[:, n_sec], r_0, o_0,
                                  selector, sweep.sector)
        # Every sector's rays, slices and people first, so that the people's BVHs build in a
        # second thread while the sectors cast: a build releases the GIL (ctypes) and the
        # casts' Python leaves the other core mostly idle. Only when a cast that needs people
        # has another to overlap with: one (a frozen sweep) waits for its builds at once, and
        # the thread's handover then cost 2 ms a frame (clean preset, 42.4 -> 46.1 ms).
        plans = {s: self._plan_sector(s, sweep, bodies, states, selector, roi_only, roi_actors)
                 for s in sweep.order if s < n_sec}
        tic = time.perf_counter()
        states.mover_poses = self._mover_poses(plans, sweep, states.mover_tracks,
                                               states.movers[sweep.order[0]])
        self._tick("casting", tic)  # where each sector posed its movers before
        casts = [g for p in plans.values() if p is not None for g in p.groups]
        overlap = len(casts) > 1 and any(g[2] for g in casts)
        # The groups whose people the visible share is measured among: all of them are built.
        seen_in = {(look[k], plans[look[k]].main) for k in visibility_actors
                   if look[k] is not None and plans.get(look[k]) is not None}
        with ThreadPoolExecutor(max_workers=1) if overlap else contextlib.nullcontext() as pool:
            self._pose_sweep(plans, sweep, bodies, out, pool, states if states.still else None, seen_in)
            if pool is not None and effect_rng is not None and self._draw_plan is not None:
                # 131k normals and as many uniforms a sweep: numpy fills them without the GIL,
                # so the thread draws them beside the casts, behind the builds they wait for.
                out.draws_ahead = pool.submit(draw_ahead, effect_rng, self._draw_plan)
            if pool is not None and self._still_beams is not None and not roi_only:
                # And the copy of the kept beams a full sweep's merge starts from.
                out.store_ahead = pool.submit(self._still_beams[1].copied)
            for s in sweep.order:
                if s == n_sec:
                    tic = time.perf_counter()
                    _, o_s = states.poses[s]
                    for k in visibility_actors:
                        if look[k] is None:  # nobody's rays reach it: judge it at the stamp
                            mesh = EmbreeMesh(self._person_mesh(k, bodies.verts_stamp[k]), deforming=True)
                            out.seen[k] = self._visibility(bodies.verts_stamp[k], mesh, [mesh], o_s,
                                                           states.movers[s])
                    self._tick("casting", tic)
                elif plans[s] is not None:
                    self._cast_sector(s, plans[s], sweep, states, draws, visibility_actors, look, out)
        return out

    def _sector_rays(self, s: int, sweep: "_Sweep", bodies: "_Bodies", pose, selector, roi_only: bool,
                     roi_actors) -> tuple[np.ndarray, list]:
        """A sector's rays to cast (K,) and, per actor, those of them that point at it."""
        n_act = len(self.actors)
        r_s, o_s = pose
        margin = max(self._divergence()) / 2 + _ANGLE_MARGIN
        rays_s, sel_s = self._sector_selector(sweep, s)
        chosen = list(range(n_act) if roi_actors is None else roi_actors)

        def box_of(k):
            return np.stack([bodies.lo[k, s], bodies.hi[k, s]])

        def pointing_at(k):
            # (One sector holds every azimuth: nothing to rule out there.)
            if sweep.n_sec > 1 and not self._may_point_at(k, sel_s, bodies, pose, margin, sweep.n_sec):
                return rays_s[:0]  # what select gives: none of the sector's rays can
            return rays_s[sel_s.select(o_s, box_of(k), margin=margin, rotation=r_s)]

        if not roi_only:
            return rays_s, [pointing_at(k) for k in range(n_act)]  # rays_s: the sector's, ascending
        # The region of interest first: most sectors of a sweep hold none of it, and then
        # nobody else's rays are looked for (they would all be dropped below).
        person_rays = dict((k, pointing_at(k)) for k in chosen)
        rays = np.unique(np.concatenate(list(person_rays.values()) + [np.zeros(0, np.int64)]))
        if len(rays) == 0:
            return rays, [np.zeros(0, np.int64)] * n_act
        roi_boxes = [angular_box(o_s, box_of(k)) for k in chosen]
        for k in range(n_act):
            if k in person_rays:
                continue
            a_k = angular_box(o_s, box_of(k))  # once, not once per box of the region of interest
            person_rays[k] = (pointing_at(k) if any(_overlap(b, a_k) for b in roi_boxes)
                              else np.zeros(0, np.int64))  # nowhere near the region of interest
        return rays, [np.intersect1d(person_rays[k], rays, assume_unique=True) for k in range(n_act)]

    @staticmethod
    def _may_point_at(k: int, sel_s: RoiSelector, bodies: "_Bodies", pose, margin: float, n_sec: int) -> bool:
        """Whether any ray of a sector's selector may point at actor k's box at its time: False
        only when none lies in the azimuths of the box holding k's boxes at every sector time
        (that box's angular interval holds each one's; padded for rounding), so that
        ``select`` would pick none. The interval is made once a sweep per actor and pose."""
        key = (k, pose[0].tobytes(), pose[1].tobytes())
        span = bodies.reach.get(key)
        if span is None:
            r, o = pose
            lo, hi = bodies.lo[k, :n_sec].min(axis=0), bodies.hi[k, :n_sec].max(axis=0)
            corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
            local = (corners - o) @ r  # as select takes a box into the selector's frame
            c, half, _, _ = angular_box(np.zeros(3), np.stack([local.min(0), local.max(0)]), margin)
            span = bodies.reach[key] = (c, half + _REACH_SLACK)
        c, half = span
        if half >= np.pi:
            return True
        a, b = c - half, c + half
        spans = ([(-np.pi, b), (a + 2 * np.pi, np.pi)] if a < -np.pi else
                 [(a, np.pi), (-np.pi, b - 2 * np.pi)] if b > np.pi else [(a, b)])
        az = sel_s.az_sorted
        return any(np.searchsorted(az, e, "right") > np.searchsorted(az, s0, "left") for s0, e in spans)

    def _slice_smpl(self, sweep: "_Sweep", plans: dict) -> dict:
        """(actor, scene time) -> world SMPL pose (24, 3) and trans (3,) of every person a
        sweep's slices pose away from their sector's time: one ``world_smpl_many`` for
        all of them (each time's and each actor's row is its own arithmetic, the same as one call
        an actor and a time)."""
        times = {}
        for s, plan in plans.items():
            if plan is not None:
                for _, t_g, needed in plan.groups:
                    if t_g != sweep.times[s]:
                        for k in needed:
                            times.setdefault(k, {})[t_g] = None
        ks = list(times)
        smpl = world_smpl_many([self.actors[k] for k in ks], [np.array(list(times[k])) for k in ks],
                               [self._pelvis_rest[k] for k in ks])
        out = {}
        for k, (pose, trans) in zip(ks, smpl):
            out.update(((k, t), (pose[i], trans[i])) for i, t in enumerate(times[k]))
        return out

    def _pose_sweep(self, plans: dict, sweep: "_Sweep", bodies: "_Bodies", out: "_SweepHits", pool,
                    still: "_SceneStates | None" = None, seen_in=frozenset()) -> None:
        """Every person the sweep's casts need: their vertices in one skinning batch (each
        body's rows are its own arithmetic) into each plan's ``verts``, then their meshes
        handed to ``pool`` to build, in sector order, into its ``meshes``. At a sector's own
        time the sector's poses are reused, at a slice's the sweep's ``_slice_smpl``.

        still : a still sensor's scene states: each person's mesh is built only for the groups
        with a beam whose cone meets its box (``plan.reach``, the cone test the cast makes
        anyway), or whose (sector, group) is in ``seen_in`` (a visible share is measured
        there, among all of the group's people); elsewhere its ``meshes`` entry is None."""
        tic = time.perf_counter()
        smpl = self._slice_smpl(sweep, plans)
        # The stamp's bodies (truth, visibility) first, in the same batch.
        keys = [(None, None, k) for k in bodies.stamp_actors]
        ks = list(bodies.stamp_actors)
        pose_b = [bodies.pose_w[k, sweep.n_sec] for k in ks]
        trans_b = [bodies.trans_w[k, sweep.n_sec] for k in ks]
        for s, plan in plans.items():
            if plan is None:
                continue
            for gi, (_, t_g, needed) in enumerate(plan.groups):
                for k in needed:
                    at_s = t_g == sweep.times[s]
                    keys.append((s, gi, k))
                    ks.append(k)
                    pose_b.append(bodies.pose_w[k, s] if at_s else smpl[k, t_g][0])
                    trans_b.append(bodies.trans_w[k, s] if at_s else smpl[k, t_g][1])
        if not keys:
            self._tick("posing", tic)
            return
        # A person posed the same in two places (a slice across a sector's edge, the stamp at a
        # slice's time) is skinned once: the skinning's float32 inputs are bit-equal, and a row
        # is its own arithmetic (tests/simlidar/test_body.py).
        pose32, trans32 = np.stack(pose_b).astype(np.float32), np.stack(trans_b).astype(np.float32)
        sig = [(k, p.tobytes(), t.tobytes()) for k, p, t in zip(ks, pose32, trans32)]
        row, once = {}, []  # signature -> its row in the batch; each row's first entry
        for i, key in enumerate(sig):
            if key not in row:
                row[key] = len(once)
                once.append(i)
        skinned = self._skin([ks[i] for i in once], pose32[once], trans32[once])
        verts = [skinned[row[key]] for key in sig]
        tic = self._tick("posing", tic)
        for (s, gi, k), v in zip(keys, verts):
            if s is None:
                bodies.verts_stamp[k] = v
                continue
            plan = plans[s]
            plan.verts[gi, k] = v
            if still is not None:
                plan.reach[gi, k] = self._cones_near(sweep, still.poses[s], plan, gi, [column_bounds(v)])
                if not plan.reach[gi, k].any() and (s, gi) not in seen_in:
                    plan.meshes[gi, k] = None  # no ray of the group can hit it: not built
                    continue
            plan.meshes[gi, k] = fut = self._person_built(out.built, k, plan.groups[gi][1], v, pool)
            out.users[fut] = out.users.get(fut, 0) + 1
        self._tick("building", tic)

    def _plan_sector(self, s: int, sweep: "_Sweep", bodies: "_Bodies", states: "_SceneStates", selector,
                     roi_only: bool, roi_actors) -> "_SectorPlan | None":
        """One sector's rays and its casts' groups; None when it casts nothing."""
        t_s = sweep.times[s]
        rays, person_rays = self._sector_rays(s, sweep, bodies, states.poses[s], selector, roi_only, roi_actors)
        if len(rays) == 0:
            return None
        # Rays that may reach people are cast in time slices of the sweep, the people posed
        # at each slice's own time (the sector's scene, sensor pose and movers otherwise):
        # a return's person is where it was within half a slice of its firing time, and
        # the slices run on one grid from the sweep's start, so no sector seam cuts a body.
        groups = self._slice_groups(rays, person_rays, sweep.pattern.time_offset, sweep.t0, t_s,
                                    self._slice_length(person_rays, bodies.speed, sweep.period, sweep.n_sec))
        main = int(np.argmin([abs(g[1] - t_s) if g[2] else np.inf for g in groups])) if groups else -1
        return _SectorPlan(rays, groups, main)

    def _cast_sector(self, s: int, plan: "_SectorPlan", sweep: "_Sweep", states: "_SceneStates",
                     draws: "_SubRayDraws", visibility_actors, look, out: "_SweepHits") -> None:
        """One sector's casts, appended to ``out`` (see _cast_sweep)."""
        pose, dyn = states.poses[s], states.movers[s]
        rays, groups, main, verts_all = plan.rays, plan.groups, plan.main, plan.verts
        tic = time.perf_counter()
        n_sub = self.effects.divergence.sub_rays
        # The movers at every firing time of the sector, once; each cast takes its rays' poses
        # (a pose depends on its own time alone, so the same numbers as posing them per cast).
        movers_s = self._movers_at(rays, sweep, dyn, states.mover_tracks, states.mover_poses)
        self._tick("casting", tic)
        for gi, (rays_g, t_g, needed) in enumerate(groups):
            tic = time.perf_counter()
            if len(groups) == 1:
                movers = movers_s
            else:
                at = np.searchsorted(rays, rays_g)  # rays is ascending and holds every group's
                rows = (at[:, None] * n_sub + np.arange(n_sub)).ravel()
                movers = [m.take(rows) if m.per_ray else m for m in movers_s]
            if not states.still:
                o_cast, d_c = self._rays_of(rays_g, sweep, pose, states.ego, draws)
            tic = self._tick("casting", tic)
            verts_s = [verts_all[gi, k] for k in needed]
            built = [k for k in needed if plan.meshes[gi, k] is not None]  # (a still sensor's: see _pose_sweep)
            people = [plan.meshes[gi, k].result() for k in built]  # built meanwhile; waited for here
            tic = self._tick("building", tic)
            rays_c, movers_c = rays_g, movers
            if states.still:
                # A beam whose cone meets no mover's or person's box returns what the static
                # scene alone gives it, the same every sweep: its combined return is kept
                # (exact: the cast, the combining and the labels are per beam). A box's flags
                # are its own (the test runs box by box), so the people's, made when their
                # builds were decided, join the movers' by or.
                if plan.reach:
                    near = self._cones_near(sweep, pose, plan, gi, [t.world_bounds() for t in movers])
                    for k in built:
                        near |= plan.reach[gi, k]
                else:
                    near = self._cones_near(sweep, pose, plan, gi, [t.world_bounds() for t in movers + people])
                if not near.all():
                    out.cached.append(self._static_beams(rays_g[~near], sweep, pose, draws, states))
                    rows = (np.flatnonzero(near)[:, None] * n_sub + np.arange(n_sub)).ravel()
                    rays_c = rays_g[near]
                    movers_c = [m.take(rows) if m.per_ray else m for m in movers]
                o_cast, d_c = self._rays_of(rays_c, sweep, pose, states.ego, draws, True)
            hits = self._cast(rays_c, sweep, states, o_cast, d_c, movers_c + people) if len(rays_c) else None
            for k in visibility_actors:
                if look[k] == s and gi == main:
                    if k in needed:
                        v_k, mesh_k, others = verts_s[needed.index(k)], people[built.index(k)], people
                    else:
                        v_k = self._skin([k], *self._smpl_at([k], t_g))[0]
                        mesh_k = self._person_built(out.built, k, t_g, v_k).result()
                        others = people + [mesh_k]
                    out.seen[k] = self._visibility(v_k, mesh_k, others, pose[1], dyn)
            self._tick("casting", tic)
            out.rays_cast += len(rays_g) * n_sub  # the beams kept from earlier sweeps count as cast
            if hits is not None:
                out.pieces.append(_Piece.of(rays_c, hits, n_sub))
            people = others = mesh_k = None  # this function's last hold on the group's meshes
            self._done_with(plan, gi, out)

    @staticmethod
    def _done_with(plan: "_SectorPlan", gi: int, out: "_SweepHits") -> None:
        """Let go of group gi's person meshes that no later cast of the sweep uses, so that each
        Embree scene is freed right after its last cast. The next builds then reuse its memory;
        a sweep's scenes freed all at once at its end were handed back to the system, and every
        build of the next sweep faulted its BVH's pages in again (768 page faults, 3 MB: a
        build took 4-7 ms where one that reuses memory takes 2)."""
        t_g = plan.groups[gi][1]
        for k in plan.groups[gi][2]:
            fut = plan.meshes.pop((gi, k))
            if fut is None:  # not built (see _pose_sweep)
                continue
            left = out.users.pop(fut) - 1
            if left:
                out.users[fut] = left
            elif out.built.get((k, t_g), (None, None))[1] is fut:
                del out.built[(k, t_g)]

    def _person_built(self, built: dict, k: int, t: float, verts, pool=None) -> Future:
        """Actor k's mesh at scene time t, vertices (V, 3), built into Embree (in ``pool``, or
        now when None), as a Future: the one built earlier in the sweep when its vertices are
        bit for bit these (a time slice that straddles a sector's edge poses its people at one
        time in both sectors), so the same mesh, not merely an equal one.
        ``built`` : (k, t) -> (vertices, Future of the mesh), a sweep's."""
        old = built.get((k, t))
        if old is not None and np.array_equal(old[0], verts):
            return old[1]
        mesh = self._person_mesh(k, verts)
        if pool is None:
            done = Future()
            done.set_result(EmbreeMesh(mesh, deforming=True))
        else:
            done = pool.submit(EmbreeMesh, mesh, deforming=True)
        built[(k, t)] = (verts, done)
        self.builds += 1
        return done

    def _cones_near(self, sweep: "_Sweep", pose, plan: "_SectorPlan", gi: int, boxes) -> np.ndarray:
        """(K_g,) bool: which of a still sensor's beams of group gi of a sector's plan have a
        divergence cone that may meet one of boxes ((2, 3) world AABBs): cones_near_boxes on
        their world axes, taken once a group (its people's tests and its movers' share them)."""
        axes = plan.axes.get(gi)
        if axes is None:
            # take: a sector's rows, 3x faster
            axes = plan.axes[gi] = self._beam_axes(sweep, pose).take(plan.groups[gi][0], axis=0)
        return cones_near_boxes(pose[1], axes, max(self._divergence()) / 2, boxes, unit=True)

    def _beam_axes(self, sweep: "_Sweep", pose) -> np.ndarray:
        """(R, 3) float64 unit world axes of a still sensor's beams, made once per pose."""
        key = (id(sweep.pattern.directions), pose[0].tobytes())
        if self._axes is None or self._axes[0] != key:
            d = sweep.pattern.directions.astype(np.float64) @ pose[0].T
            self._axes = (key, d / np.linalg.norm(d, axis=1, keepdims=True))
        return self._axes[1]

    def _static_beams(self, rays, sweep: "_Sweep", pose, draws: "_SubRayDraws", states: "_SceneStates"):
        """rays (K,), their combined returns (one a beam) against the static scene alone kept
        in ``self._still_beams`` for a still sensor: made once per ray (their sub-rays through
        the static-hit cache, then _combine, as any cast's), so a later sweep takes them as
        they are."""
        key = (id(sweep.pattern.directions), pose[0].tobytes(), pose[1].tobytes(), self._divergence(),
               self.effects.divergence, self.effects.intensity, self.effects.noise, self.effects.dropout,
               None if self._bias is None else self._bias.tobytes(), self.sensor.max_range)
        if self._still_beams is None or self._still_beams[0] != key:
            self._still_beams = (key, _BeamCache(sweep.pattern.n_rays))
        store = self._still_beams[1]
        fresh = rays[~store.known[rays]]
        if len(fresh):
            # Every beam not kept yet, not only these: as people move, beams they covered turn
            # static-only a few dozen a sweep, and each sweep's fill of those cost 1-3 ms. The
            # first sweep casts every ray anyway; a beam's return is its own arithmetic.
            fresh = np.flatnonzero(~store.known)
            o_f, d_f = self._rays_of(fresh, sweep, pose, None, draws, states.still)
            beams = self._combine([_Piece.of(fresh, self._cast(fresh, sweep, states, o_f, d_f, []),
                                             self.effects.divergence.sub_rays)])
            # Their effects' terms too: only the noise and dropout draws change between sweeps.
            beams.terms = self._terms(sweep, beams)
            store.put(beams)
        return rays

    def _cast(self, rays_g, sweep: "_Sweep", states: "_SceneStates", origins, directions, dynamic):
        """cast() of a group's sub-rays against the scene; from a still sensor through the
        static-hit cache (simlidar.static_hits: the same hits, the static scene cast once)."""
        if not states.still:
            return cast(origins, directions, self.sensor.max_range, self._static, dynamic, threads=self.threads)
        n_sub = self.effects.divergence.sub_rays
        key = (id(sweep.pattern.directions), np.asarray(origins, np.float64).tobytes(), n_sub)
        if self._still_cache is None or self._still_cache[0] != key:
            self._still_cache = (key, StaticHitCache(self._static, origins, self.sensor.max_range,
                                                     sweep.pattern.n_rays * n_sub))
        rows = (np.asarray(rays_g, np.intp)[:, None] * n_sub + np.arange(n_sub)).ravel()
        return self._still_cache[1].cast(rows, directions, dynamic, threads=self.threads)

    def _divergence(self) -> tuple[float, float]:
        """(horizontal, vertical) full angles: the sensor's elliptical beam, or a circular one."""
        d = self.effects.divergence.divergence
        return self.sensor.divergence_axes if d is None else (d, d)

    def _rays_of(self, rays_g, sweep: "_Sweep", pose, ego, draws: "_SubRayDraws", still: bool = False):
        """World origins ((3,) or (K * S, 3)) and directions (K * S, 3) of rays_g's sub-rays.

        still : the sensor stands still; its sweep's sub-rays (not jittered) are the same every
            sweep, so they are made once for all rays and each cast takes its rows: the same
            numbers, row by row, as making them per cast (one row's arithmetic does not
            depend on the others')
        """
        cfg = self.effects.divergence
        pattern = sweep.pattern
        if still and ego is None and (cfg.sub_rays == 1 or cfg.pattern != "jitter"):
            key = (id(pattern.directions), pose[0].tobytes(), self._divergence(), cfg.sub_rays, cfg.pattern)
            if self._sweep_rays is None or self._sweep_rays[0] != key:
                every = np.arange(pattern.n_rays)
                _, d_all = self._rays_of(every, sweep, pose, None, draws)
                self._sweep_rays = (key, d_all.reshape(pattern.n_rays, cfg.sub_rays, 3))
            return pose[1], self._sweep_rays[1][rays_g].reshape(-1, 3)
        if cfg.sub_rays > 1:
            # Spread in the sensor frame, where each beam's footprint axes are defined
            # (horizontal = the scan's azimuth direction), then carried into the world.
            d_sensor = fx.subray_directions(pattern.directions[rays_g], self._divergence(), cfg.sub_rays,
                                            cfg.pattern, rng=draws.of(pattern.n_rays, rays_g)
                                            ).astype(np.float64)  # (K, S, 3)
        else:
            d_sensor = pattern.directions[rays_g].astype(np.float64)[:, None, :]
        r_s, o_s = pose
        if ego is None:
            return o_s, d_sensor.reshape(-1, 3) @ r_s.T
        # each ray from the sensor's pose when it fired
        r_ray, o_ray = ego.at(sweep.t0 + pattern.time_offset[rays_g].astype(np.float64))
        return (np.repeat(o_ray, cfg.sub_rays, axis=0),
                np.einsum("kij,ksj->ksi", r_ray, d_sensor).reshape(-1, 3))

    def _movers_at(self, rays_g, sweep: "_Sweep", movers, tracks, poses=None) -> list:
        """The sector's movers, each that moves seen by every ray at its pose when the ray fired.

        poses : ``_SceneStates.mover_poses`` (None or empty: posed here), whose rows are taken
        """
        if not any(t is not None for t in tracks):
            return list(movers)
        # Rays fire at a few distinct times (a column's beams together): one pose each.
        times, slot = self._firing_times(rays_g, sweep)
        out = []
        for j, (m, track) in enumerate(zip(movers, tracks)):
            if track is None:
                out.append(m)
            elif poses:
                t_all, swept = poses[j]
                at = np.searchsorted(t_all, times)  # times is a subset of t_all: exact places
                out.append(swept.at_poses(at, slot))
            else:
                out.append(MovingMesh(m, *track.at(times), slot, checked=True))
        return out

    def _mover_poses(self, plans: dict, sweep: "_Sweep", tracks, movers) -> dict:
        """Each moving mover's poses at every firing time of the sweep's plans, in one
        ``_PoseTrack.at`` a mover where it made one a sector (a pose is its own time's
        arithmetic, so each sector takes the same numbers): j -> (times (T,), a MovingMesh of
        movers[j]'s built scene at those T poses, whose rows each sector takes with at_poses)."""
        if not any(t is not None for t in tracks):
            return {}
        per = [self._firing_times(p.rays, sweep)[0] for p in plans.values() if p is not None]
        if not per:
            return {}
        t_all = np.unique(np.concatenate(per))
        return {j: (t_all, MovingMesh(movers[j], *track.at(t_all), np.zeros(0, np.intp)))
                for j, track in enumerate(tracks) if track is not None}

    def _firing_times(self, rays, sweep: "_Sweep") -> tuple[np.ndarray, np.ndarray]:
        """The distinct firing times (T,) s of rays (K,) and each sub-ray's (K * S,) among them:
        ``np.unique(t0 + offsets[rays], return_inverse=True)``, sub-rays repeated. The sort
        is of the offsets, once per ray set (a sector's rays are the same array every sweep);
        adding t0 keeps their order and can only merge neighbours, so the T sums' unique is
        where they change (times) and a running count of the changes (slots): what a second
        unique gives. The last t0's answer is kept (the sweep's movers and each sector ask)."""
        offsets, n_sub = sweep.pattern.time_offset, self.effects.divergence.sub_rays
        memo = self._firing_memo.get(id(rays))  # the memo holds rays: its id is not reused
        if memo is None or memo[0] is not rays or memo[1] is not offsets or memo[2] != n_sub:
            u, inv = np.unique(offsets[rays].astype(np.float64), return_inverse=True)
            memo = (rays, offsets, n_sub, u, np.repeat(inv, n_sub), None)
            if len(self._firing_memo) >= 16:  # a region of interest's ray sets come and go
                self._firing_memo.clear()
            self._firing_memo[id(rays)] = memo
        if memo[5] is not None and memo[5][0] == sweep.t0:
            return memo[5][1], memo[5][2]
        x = sweep.t0 + memo[3]  # ascending
        new = np.ones(len(x), bool)
        np.not_equal(x[1:], x[:-1], out=new[1:])
        times = x[new]
        slots = memo[4] if len(times) == len(x) else (np.cumsum(new) - 1)[memo[4]]
        self._firing_memo[id(rays)] = memo[:5] + ((sweep.t0, times, slots),)
        return times, slots

    def _combine(self, pieces) -> "_Beams":
        """Step 5a: one return per beam from its sub-rays, over the beams actually cast (a
        region of interest is a few hundred of a sweep's 131k), in ray order."""
        cfg = self.effects
        n_sub = cfg.divergence.sub_rays
        if pieces:
            cast_idx = np.concatenate([p.rays for p in pieces])
            order_r = np.argsort(cast_idx, kind="stable")  # ray order, whatever the sectors' order
            cast_idx = cast_idx[order_r]
            joined = {}
            if np.array_equal(order_r, np.arange(len(order_r))):  # the casts came in ray order
                joined = {k: np.concatenate([p.values[k] for p in pieces]) for k in pieces[0].values}
            else:
                # Each cast's rows written straight to their places in ray order: one pass
                # over the sub-ray arrays, where joining then reordering took two.
                pos = np.empty(len(order_r), np.intp)
                pos[order_r] = np.arange(len(order_r))
                bounds = np.cumsum([0] + [len(p.rays) for p in pieces])
                for k, first in pieces[0].values.items():
                    out = np.empty((len(pos),) + first.shape[1:], first.dtype)
                    for p, a, b in zip(pieces, bounds[:-1], bounds[1:]):
                        out[pos[a:b]] = p.values[k]
                    joined[k] = out
        else:
            cast_idx = np.zeros(0, np.int64)
            joined = _Piece.empty(n_sub)
        rng_c = joined.pop("range")
        if n_sub > 1:
            inten_sub = fx.compute_intensity(rng_c, np.nan_to_num(joined["incidence"]), joined["reflectivity"],
                                             cfg.intensity, range_exponent=return_signal.range_exponent(self.sensor))
            weight_i = inten_sub if cfg.intensity.enabled else np.where(np.isfinite(rng_c), 1.0, 0.0)
            comb = fx.combine_returns(rng_c, weight_i, *joined.values(),
                                      mode=cfg.divergence.mode, mixed_pixel=cfg.divergence.mixed_pixel,
                                      range_resolution=cfg.divergence.range_resolution,
                                      edge_threshold=cfg.divergence.edge_threshold)
            # The true range of the surface a return is labelled with (its strongest sub-ray):
            # a mixed pixel can sit well off it.
            r_label = np.where(comb.subray >= 0, rng_c[np.arange(len(rng_c)), np.maximum(comb.subray, 0)], np.inf)
            return _Beams(cast_idx, comb.range, r_label, comb.coverage, comb.mixed, dict(zip(joined, comb.ids)))
        return _Beams(cast_idx, rng_c[:, 0], rng_c[:, 0], None, np.zeros(len(cast_idx), bool),
                      {k: v[:, 0] for k, v in joined.items()})

    def _measure(self, sweep: "_Sweep", beams: "_Beams", effect_rng, rays_cast: int, stamp_pose,
                 ahead=None) -> Scan:
        """Step 5b: noise, detection and intensity on every beam's return; the kept ones become
        the Scan's points, reported along the beam's direction in the sensor frame.
        ahead : a Future of ``draw_ahead(effect_rng, ...)``, the draws made beforehand, or None"""
        pattern = sweep.pattern
        hit = np.isfinite(beams.range)
        terms = beams.terms if beams.terms is not None else self._terms(sweep, beams)
        draws = PerRayDraws(effect_rng, pattern.n_rays, beams.rays, ahead=ahead)
        eff = fx.draw_point_effects(np.where(hit, beams.range, np.inf), terms, self.effects, draws,
                                    sensor=self.sensor)
        self._draw_plan = draws.plan()  # what the next sweep's thread draws ahead
        keep_c = np.flatnonzero(eff.keep & hit)  # one index for a dozen gathers, not a mask each
        keep = beams.rays.take(keep_c)  # indices into the pattern's rays
        # take, not [], for the 120k rows a sweep keeps: the same elements, and the (R, 3)
        # directions' rows 4x faster (1.5 -> 0.4 ms); no astype copies of float32 arrays.
        r_meas = np.asarray(eff.ranges).take(keep_c).astype(np.float32, copy=False)
        points = pattern.directions.take(keep, axis=0)
        points *= r_meas[:, None]  # as float32 directions * float32 ranges made a new array
        r_gt, o_gt = stamp_pose
        ids = beams.ids
        return Scan(points=points.astype(np.float32, copy=False), range=r_meas,
                    intensity=eff.intensity.take(keep_c).astype(np.float32, copy=False),
                    ring=pattern.ring.take(keep), column=pattern.column.take(keep),
                    time_offset=pattern.time_offset.take(keep),
                    instance=ids["instance"].take(keep_c), semantic=ids["semantic"].take(keep_c),
                    part=ids["part"].take(keep_c), mixed=beams.mixed.take(keep_c),
                    triangle=ids["triangle"].take(keep_c),
                    label_offset=np.abs(r_meas - beams.label_range.take(keep_c)).astype(np.float32),
                    timestamp=sweep.stamp, sensor_rotation=r_gt, sensor_origin=o_gt, rays_cast=rays_cast)

    def _terms(self, sweep: "_Sweep", beams: "_Beams") -> "fx.PointTerms":
        """The effects' deterministic terms of beams' returns (fx.point_terms), (N,) each."""
        hit = np.isfinite(beams.range)
        return fx.point_terms(np.where(hit, beams.range, np.inf),
                              np.nan_to_num(beams.ids["incidence"]).astype(np.float32),
                              np.nan_to_num(beams.ids["reflectivity"]).astype(np.float32),
                              sweep.pattern.ring[beams.rays], self.effects, sensor=self.sensor,
                              coverage=beams.coverage, bias=self._bias)

    def _smpl_at(self, actors, t: float) -> tuple[np.ndarray, np.ndarray]:
        """World SMPL pose (K, 24, 3) and trans (K, 3) of the given actors at scene time t."""
        if not len(actors):
            return np.zeros((0, NUM_JOINTS, 3)), np.zeros((0, 3))
        out = world_smpl_many([self.actors[k] for k in actors], [np.array([t])] * len(actors),
                              [self._pelvis_rest[k] for k in actors])
        return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])

    def _slice_length(self, person_rays, speed, period: float, n_sec: int) -> float:
        """Seconds per slice of the rays reaching people in a sector (0: no slicing)."""
        tol = self.effects.distortion.person_tolerance
        moving = [speed[k] for k in range(len(person_rays)) if len(person_rays[k])]
        if not self.effects.distortion.enabled or tol <= 0 or not moving:
            return 0.0
        column = period / max(self.sensor.points_per_frame // max(self.sensor.n_rings, 1), 1)
        fastest = max(moving)
        return float(np.clip(2.0 * tol / fastest if fastest > 0 else np.inf, column, period / n_sec))

    @staticmethod
    def _slice_groups(rays, person_rays, time_offset, t0: float, t_s: float, slice_s: float):
        """The casts of one sector: [(rays (K,), scene time of the people, people to build)].

        Without slices (slice_s = 0): one cast at the sector's time. With them: the rays
        that point at someone grouped by the slice of the sweep they fire in,
        ``floor(time_offset / slice_s)``, posed at that slice's mid time; the rays that point
        at nobody join the slice nearest the sector's time.
        """
        n_act = len(person_rays)
        if slice_s <= 0 or not any(len(r) for r in person_rays):
            return [(rays, t_s, [k for k in range(n_act) if len(person_rays[k])])]
        near = np.unique(np.concatenate([r for r in person_rays if len(r)]))
        # rays is ascending and distinct: the near rays' places in it (those in it), so that
        # the rays left over are a mask, not a set difference of the sector's rays.
        pos = np.searchsorted(rays, near)
        on = pos < len(rays)
        on[on] = rays[pos[on]] == near[on]
        near, pos = near[on], pos[on]
        groups, places = [], []
        # A ray a hair below a slice's edge (float32 rounding) counts as on it, as in sector_of.
        slot = np.floor(time_offset[near].astype(np.float64) / slice_s + _BOUNDARY_SLACK).astype(np.int64)
        # The slices each person has a ray in: one membership test a person, not one a slice.
        slots_of = [set(np.unique(slot[np.isin(near, r, assume_unique=True)]).tolist()) if len(r) else set()
                    for r in person_rays]
        for q in np.unique(slot):
            in_q = slot == q
            needed = [k for k in range(n_act) if q in slots_of[k]]
            groups.append((near[in_q], t0 + (q + 0.5) * slice_s, needed))
            places.append(pos[in_q])
        far_mask = np.ones(len(rays), bool)
        far_mask[pos] = False
        far = rays[far_mask]
        if len(far) and groups:
            # The rays that point at nobody ride along with the slice nearest the sector's
            # time: its people lie outside their boxes, so no result changes, one cast less.
            j = int(np.argmin([abs(g[1] - t_s) for g in groups]))
            far_mask[places[j]] = True  # the group's rays and the far ones, ascending
            groups[j] = (rays[far_mask], groups[j][1], groups[j][2])
        elif len(far):
            groups.append((far, t_s, []))
        return groups

    def _tick(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.timing[stage] += now - since
        return now

    def _visibility_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Triangles probed for visibility and the weight of each (areas scale it later).

        Every part keeps at least ``_VISIBILITY_MIN_PER_PART`` triangles, the rest are spread in
        proportion to the parts' triangle counts; a stratified estimate of the visible area
        (standard error about 1 % of the surface at 4096 probes) at a sixth of the rays.
        """
        if self._vis_sample is None:
            n_tri = len(self._faces)
            budget = self.visibility_samples
            if not budget or budget >= n_tri:
                self._vis_sample = (np.arange(n_tri), np.ones(n_tri))
            else:
                rng = np.random.default_rng(0)  # a fixed probe set, not a random draw per frame
                counts = np.bincount(self._tri_part, minlength=NUM_JOINTS)
                want = np.maximum(_VISIBILITY_MIN_PER_PART, np.round(budget * counts / n_tri)).astype(int)
                idx, weight = [], []
                for part in range(NUM_JOINTS):
                    members = np.flatnonzero(self._tri_part == part)
                    take = min(len(members), int(want[part]))
                    if take == 0:
                        continue
                    idx.append(np.sort(rng.choice(members, take, replace=False)))
                    weight.append(np.full(take, len(members) / take))
                self._vis_sample = (np.concatenate(idx), np.concatenate(weight))
        return self._vis_sample

    def _look_sectors(self, actors, lo, hi, r_s, o_s, selector, sector) -> dict:
        """For each actor, the sector holding most of the rays that point at it (None: none).

        Its visibility is measured at that sector's time with the meshes built for it, which
        saves building the bodies once more for the frame's timestamp.
        """
        look = {}
        for k in actors:
            idx = selector.select(o_s, np.stack([lo[k], hi[k]]), margin=_ANGLE_MARGIN, rotation=r_s)
            look[k] = int(np.bincount(sector[idx]).argmax()) if len(idx) else None
        return look

    def _visibility(self, verts_V3, mesh: EmbreeMesh, people, origin, movers) -> tuple[float, np.ndarray]:
        """Visible share of one person's surface, total and per part, seen from ``origin``.

        One ray from the sensor to each probed triangle's centroid: the triangle is seen when
        that ray's first hit is the triangle itself (the body's own far side and anything in
        between hide it). ``mesh`` is the person's built mesh, ``people`` every person mesh that
        may stand in the way (``mesh`` among them), ``movers`` the scene's movers at that time.
        """
        probe, weight = self._visibility_sample()
        tri = verts_V3[self._faces[probe]].astype(np.float64)  # (F', 3, 3)
        centroid = tri.mean(1)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) * weight
        d = centroid - origin
        dist = np.linalg.norm(d, axis=1)
        movers = list(movers)
        # Only the first hit's source and triangle are read: no labels (a third of a cast).
        source, triangle = nearest(origin, d / dist[:, None], float(dist.max()) + 1.0, self._static,
                                   movers + list(people), threads=self.threads)
        own_source = len(movers) + 1 + [id(m) for m in people].index(id(mesh))
        seen = (source == own_source) & (triangle == probe)
        parts = self._tri_part[probe]
        total = float(area.sum())
        share = float(area[seen].sum() / total) if total > 0 else 0.0
        per_part = np.bincount(parts, weights=area * seen, minlength=NUM_JOINTS)
        part_area = np.bincount(parts, weights=area, minlength=NUM_JOINTS)
        return share, (per_part / np.maximum(part_area, 1e-12)).astype(np.float32)

    def _truth(self, pose_P243, trans_P3, r_gt, o_gt, verts_stamp: dict, joints_P243, actors) -> list[PersonTruth]:
        """Ground truth of the given actors at the stamp in the sensor frame, from the world pose."""
        out = []
        for k in actors:
            pose, trans = transform_smpl(pose_P243[k][None], trans_P3[k][None], self._pelvis_rest[k], r_gt.T,
                                         -r_gt.T @ o_gt)
            v = (verts_stamp[k] - o_gt) @ r_gt  # world -> sensor: R^T (x - o), row vectors
            j = (joints_P243[k] - o_gt) @ r_gt
            out.append(PersonTruth(self.actors[k].instance, self.betas[k].copy(), pose[0].astype(np.float32),
                                   trans[0].astype(np.float32), j.astype(np.float32),
                                   column_bounds(v).astype(np.float32)))
        return out


class _PoseTrack:
    """The sensor's pose between sector times: positions linear, rotations along the
    relative rotation's axis (second order in the time step for a smooth motion);
    extrapolated along the end segments before the first and after the last sector time.

    times : (S,) seconds, rising; rotations : (S, 3, 3) sensor -> world; origins : (S, 3)
    """

    def __init__(self, times, rotations, origins):
        self.times = np.asarray(times, np.float64)
        self.rotations = np.asarray(rotations, np.float64)
        self.origins = np.asarray(origins, np.float64)
        # Each segment's relative rotation as an axis-angle, so R(t) = R_j exp(u [w_j]x).
        rel = np.einsum("sji,sjk->sik", self.rotations[:-1], self.rotations[1:])
        self.steps = rot.matrix_to_axis_angle(rel)  # (S - 1, 3)

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(K,) seconds -> rotations (K, 3, 3) and origins (K, 3) metres."""
        t = np.asarray(t, np.float64)
        j = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        u = (t - self.times[j]) / (self.times[j + 1] - self.times[j])  # < 0 or > 1 outside
        o = self.origins[j] + u[:, None] * (self.origins[j + 1] - self.origins[j])
        r = self.rotations[j] @ rot.axis_angle_to_matrix(u[:, None] * self.steps[j])
        return r, o


# ----------------------------------------------------------------------------- the steps' data

@dataclass
class _Sweep:
    """One frame's sweep: its ray pattern, the rays' sectors, the sectors' times (s)."""

    pattern: object  # simlidar.sensors pattern of the frame
    t0: float  # scene time of the sweep's start
    period: float
    n_sec: int
    sector: np.ndarray  # (R,) sector of each ray
    times: np.ndarray  # (n_sec,) scene time each sector is posed at
    stamp: float  # the frame's timestamp, mid-sweep

    @property
    def order(self) -> np.ndarray:
        """The sectors and the stamp (index n_sec) in time order."""
        return np.argsort(np.append(self.times, self.stamp), kind="stable")


@dataclass
class _Bodies:
    """Everyone over a sweep: (P, S + 1, ...) at the sector times then the stamp."""

    pose_w: np.ndarray  # (P, S + 1, 24, 3) world SMPL pose
    trans_w: np.ndarray  # (P, S + 1, 3)
    joints: np.ndarray  # (P, S + 1, 24, 3) metres, world
    speed: np.ndarray  # (P,) m/s, the fastest joint
    lo: np.ndarray  # (P, S + 1, 3) the joints' box grown to hold the mesh
    hi: np.ndarray
    verts_stamp: dict  # actor -> (V, 3) world vertices at the stamp (made by _pose_sweep)
    stamp_actors: list = field(default_factory=list)  # the actors verts_stamp holds
    reach: dict = field(default_factory=dict)  # (actor, pose) -> azimuth interval of all its boxes


@dataclass
class _SceneStates:
    """The scene at every sector time and the stamp (index n_sec)."""

    poses: dict  # s -> (rotation (3, 3) sensor -> world, origin (3,))
    movers: dict  # s -> list of EmbreeMesh posed at that time
    ego: "_PoseTrack | None"  # the sensor's pose at any time of the sweep, when it moves
    mover_tracks: list  # per mover, its _PoseTrack when it moves (None: still); [] when frozen
    stamp_pose: tuple
    still: bool = False  # the sensor stands still: static hits are reused across sweeps
    # per moving mover, its poses at every firing time the sweep casts: (times (T,), a
    # MovingMesh at those T poses), made once a sweep (Capture._mover_poses)
    mover_poses: dict = field(default_factory=dict)


@dataclass
class _SectorPlan:
    """One sector's casts before they are cast (Capture._plan_sector)."""

    rays: np.ndarray  # (K,) ascending, the sector's rays to cast
    groups: list  # [(rays (K_g,), scene time of its people, actors to build)] a cast
    main: int  # the group whose people are posed nearest the sector's time
    verts: dict = field(default_factory=dict)  # (group, actor) -> (V, 3) world vertices
    meshes: dict = field(default_factory=dict)  # (group, actor) -> Future of its EmbreeMesh, or None
    reach: dict = field(default_factory=dict)  # (group, actor) -> (K_g,) bool: beams whose cone meets its box
    axes: dict = field(default_factory=dict)  # group -> (K_g, 3) its beams' world axes (a still sensor's)


@dataclass
class _Piece:
    """One cast's rays (K,) and their sub-rays' results (K, S), by name."""

    rays: np.ndarray
    values: dict  # range (float64), incidence, reflectivity, instance, semantic, part, triangle

    @staticmethod
    def of(rays, hits, n_sub: int) -> "_Piece":
        shape = (len(rays), n_sub)
        table = fx.reflectivity_table(hits.material_names)
        refl = np.where(hits.material >= 0, table[np.maximum(hits.material, 0)], 0.0).astype(np.float32)
        values = {"range": hits.range.astype(np.float64).reshape(shape), "incidence": hits.incidence.reshape(shape),
                  "reflectivity": refl.reshape(shape)}
        values.update((k, getattr(hits, k).reshape(shape)) for k in _ID_KEYS)
        return _Piece(rays, values)

    @staticmethod
    def empty(n_sub: int) -> dict:
        values = {"range": np.zeros((0, n_sub)), "incidence": np.zeros((0, n_sub), np.float32),
                  "reflectivity": np.zeros((0, n_sub), np.float32)}
        values.update((k, np.zeros((0, n_sub), np.int32)) for k in _ID_KEYS)
        return values


# The labels a return carries from its hit, beside its range, incidence and reflectivity.
_ID_KEYS = ("instance", "semantic", "part", "triangle")


@dataclass
class _SweepHits:
    pieces: list = field(default_factory=list)  # _Piece per cast, in casting order
    cached: list = field(default_factory=list)  # rays (K,) whose beams are kept (a still sensor's)
    seen: dict = field(default_factory=dict)  # actor -> (visible share, (24,) per part)
    built: dict = field(default_factory=dict)  # (actor, scene time) -> (vertices, Future of EmbreeMesh)
    users: dict = field(default_factory=dict)  # Future of a person's EmbreeMesh -> casts yet to use it
    rays_cast: int = 0
    draws_ahead: Future | None = None  # the effects' draws made in the builder thread (draw_ahead)
    store_ahead: Future | None = None  # the kept beams' copy made there (_BeamCache.copied)


@dataclass
class _Beams:
    """One return per beam cast, in ray order."""

    rays: np.ndarray  # (N,) indices into the pattern's rays
    range: np.ndarray  # (N,) true metres, inf where nothing returned
    label_range: np.ndarray  # (N,) true range of the surface the return is labelled with
    coverage: np.ndarray | None  # (N,) beam energy share of the return (sub-rays) or None
    mixed: np.ndarray  # (N,) bool
    ids: dict  # incidence, reflectivity and _ID_KEYS, (N,) each
    terms: "fx.PointTerms | None" = None  # the effects' deterministic terms, when made


class _BeamCache:
    """Combined returns of a sweep's rays, kept by ray index (a still sensor's static-only
    beams); ``put`` a _Beams, ``get`` those of rays (K,) back, every field as it was put."""

    def __init__(self, n_rays: int):
        self.known = np.zeros(n_rays, bool)
        self.fields: dict | None = None
        self.served = 0  # beams handed back, over all sweeps
        self.version = 0  # puts so far: a copy of the fields made at one holds while it does

    def put(self, beams: "_Beams") -> None:
        flat = _beam_fields(beams)
        if self.fields is None:
            self.fields = {k: (None if v is None else np.zeros((len(self.known),) + v.shape[1:], v.dtype))
                           for k, v in flat.items()}
        for k, v in flat.items():
            if v is not None:
                self.fields[k][beams.rays] = v
        self.known[beams.rays] = True
        self.version += 1  # after the writes: a copy made meanwhile is dropped (merged)

    def copied(self) -> tuple | None:
        """(this store, its version, a copy of every field) for ``merged`` to start a full
        sweep from, made ahead in a thread (15 copies of 131k rows, 0.6 ms, without the GIL);
        None while the store is empty."""
        version = self.version
        if self.fields is None:
            return None
        return self, version, {k: None if v is None else v.copy() for k, v in self.fields.items()}

    def get(self, rays) -> "_Beams":
        rays = np.asarray(rays, np.intp)
        self.served += len(rays)
        return _beams_of(rays, {k: None if v is None else v[rays] for k, v in self.fields.items()})

    def merged(self, kept, combined: list, ahead=None) -> "_Beams":
        """One _Beams in ray order: the kept beams of rays ``kept`` (K,) and those ``combined``
        this sweep (a list of _Beams). A full sweep (every ray once) starts from a copy of the
        store and writes the combined ones over it, sparing a sort and a gather a field.
        ahead : a Future of ``copied()``, used where it is this store's at its present version"""
        if len(kept) + sum(len(b.rays) for b in combined) != len(self.known):
            return _merge_beams(combined + [self.get(kept)])
        self.served += len(kept)
        made = ahead.result() if ahead is not None else None
        if made is not None and made[0] is self and made[1] == self.version:
            flat = made[2]  # no put since: the store's fields as they are now
        else:
            flat = {k: None if v is None else v.copy() for k, v in self.fields.items()}
        for b in combined:
            for k, v in _beam_fields(b).items():
                if v is not None:
                    flat[k][b.rays] = v
        return _beams_of(np.arange(len(self.known)), flat)


def _beam_fields(beams: "_Beams") -> dict:
    """A _Beams' per-beam arrays by name (ids under "id:" names), coverage None when it is."""
    flat = {"range": beams.range, "label_range": beams.label_range, "coverage": beams.coverage,
            "mixed": beams.mixed}
    flat.update((f"id:{k}", v) for k, v in beams.ids.items())
    if beams.terms is not None:
        flat.update((f"fx:{k}", v) for k, v in beams.terms._asdict().items())
    return flat


def _beams_of(rays, flat: dict) -> "_Beams":
    terms = {k[3:]: v for k, v in flat.items() if k.startswith("fx:")}
    return _Beams(rays, flat["range"], flat["label_range"], flat["coverage"], flat["mixed"],
                  {k[3:]: v for k, v in flat.items() if k.startswith("id:")},
                  fx.PointTerms(**terms) if terms else None)


def _merge_beams(parts: list) -> "_Beams":
    """One _Beams in ray order from several (1 or more; the beams combined this sweep and those
    kept from earlier ones), each beam's values as they came: what one combine of all gives."""
    if len(parts) == 1:
        return parts[0]
    rays = np.concatenate([b.rays for b in parts])
    order = np.argsort(rays, kind="stable")
    flats = [_beam_fields(b) for b in parts]
    joined = {k: None if flats[0][k] is None else np.concatenate([f[k] for f in flats])[order] for k in flats[0]}
    return _beams_of(rays[order], joined)


class _SubRayDraws:
    """The sub-ray jitter's draws of a frame, shared by its casts (see PerRayDraws)."""

    def __init__(self, rng: np.random.Generator):
        self.rng, self.shared = rng, []

    def of(self, total: int, rays) -> PerRayDraws:
        return PerRayDraws(self.rng, total, rays, self.shared)


def _track(times, poses) -> "_PoseTrack | None":
    """A _PoseTrack through (rotation, translation) poses at times, None when they are all one."""
    r = np.stack([np.asarray(p[0], np.float64) for p in poses])
    o = np.stack([np.asarray(p[1], np.float64) for p in poses])
    if np.ptp(o, axis=0).max() > 0 or np.ptp(r, axis=0).max() > 0:
        return _PoseTrack(times, r, o)
    return None


def _overlap(a, b) -> bool:
    """Whether two angular boxes (az_centre, az_half, el_lo, el_hi) overlap."""
    gap = abs((a[0] - b[0] + np.pi) % (2 * np.pi) - np.pi)
    return gap <= a[1] + b[1] and a[2] <= b[3] and b[2] <= a[3]


def _add_clutter(scan: Scan, config: fx.ClutterConfig, rng: np.random.Generator) -> Scan:
    """The scan with clutter points (noise balls, random points near people) appended."""
    boxes = np.stack([p.box for p in scan.people])
    cl = fx.clutter_points(boxes, config, rng, label=int(Semantic.CLUTTER))
    n = len(cl.points)
    if n == 0:
        return scan
    # What a clutter point carries; every other per-point field takes its "none" value.
    extra = {"points": cl.points, "range": np.linalg.norm(cl.points, axis=1).astype(np.float32),
             "intensity": rng.uniform(0, 0.2, n), "semantic": cl.label}
    none = {"ring": -1, "column": -1, "part": -1, "triangle": -1}
    return replace(scan, **{f: np.concatenate([getattr(scan, f), np.asarray(
        extra[f] if f in extra else np.full(n, none.get(f, 0)), getattr(scan, f).dtype)])
        for f in Scan.POINT_FIELDS})
