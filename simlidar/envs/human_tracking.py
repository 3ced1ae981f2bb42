"""A LiDAR on a mobile base that has to keep a walking person in view.

The environment is specified in :class:`HumanTrackingEnv`'s docstring. The world is z up
(MuJoCo's); the sensor frame is x forward, y left, z up; metres, seconds, radians.
"""
from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from simlidar.threads import torch_threads
from simlidar import rotations as rot
from simlidar.envs.config import TrackingConfig
from simlidar.labels import Semantic
from simlidar.raycast import cast
from simlidar.skeleton import NUM_JOINTS

# Motions the subject may be given: the procedural library's locomotion that carries a
# person through the scene (a standing gesture would make following trivial).
# The subject is planned at this frame rate, whatever the sensor's: the gait solver's rate.
_MOTION_FPS = 30.0
# Extra motion planned past the episode's last sweep (s), so the subject never freezes.
_MOTION_MARGIN = 1.0
# Heights (m, above the ground) of the horizontal rays that test a straight move for
# obstacles: a kerb-high box at the first, a car's body or a wall at the second.
_CLEARANCE_HEIGHTS = (0.3, 1.0)
# Seconds between the subject's planned positions when its path is tested for obstacles.
_PATH_CHECK_STEP = 0.25
# Headings tried for the subject's walk (evenly spread from a random first one) before the
# least obstructed one is kept.
_HEADING_TRIES = 12
# Base positions tried at reset (the first half behind the subject's direction of travel).
_PLACEMENT_TRIES = 64
# Sensor-frame points lie within the sensor's range; range noise and clutter balls reach a
# little past it, so the observation box is this much wider (m) and points are clipped to it.
_POINT_BOUND_MARGIN = 1.0


@dataclasses.dataclass
class _Base:
    """The base's planar pose: x, y (m, world) and yaw (rad, 0 = +x, counter-clockwise)."""

    x: float
    y: float
    yaw: float

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, _wrap(self.yaw)], np.float32)


def _wrap(angle: float) -> float:
    """Angle in radians to [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def unicycle(x: float, y: float, yaw: float, v: float, w: float, tau) -> tuple:
    """Pose after driving at forward speed v (m/s) and yaw rate w (rad/s) for tau (...) s.

    The exact arc of a unicycle (a differential-drive base) from (x, y, yaw); returns
    x (...), y (...), yaw (...) (not wrapped).
    """
    tau = np.asarray(tau, np.float64)
    yaw_t = yaw + w * tau
    if abs(w) < 1e-9:
        return x + v * tau * np.cos(yaw), y + v * tau * np.sin(yaw), yaw_t
    r = v / w
    return x + r * (np.sin(yaw_t) - np.sin(yaw)), y - r * (np.cos(yaw_t) - np.cos(yaw)), yaw_t


class HumanTrackingEnv(gym.Env):
    """## Description

    A LiDAR rides on a planar mobile base (a differential-drive robot) in one of simlidar's
    MuJoCo scenes and has to keep a moving person, the *subject*, in view. At every reset the
    subject gets a fresh body shape and a procedural motion (by default a walk, a jog or a
    curving walk, at a typical speed for it) planned for the whole episode, starting in the
    scene's subject region and heading where the scene's static geometry leaves it room;
    other people may walk the scene's pedestrian paths (``occluders``) and get in the way.
    The base starts 3 to 6 m from the subject, mostly behind it, facing it.

    The sensor sits ``mount_height`` above the ground under the base, level, looking along the
    base's heading. Each step is one sensor sweep (the sensor's frame rate, 10 Hz for every
    catalogued sensor): the action is held for the sweep, the base drives the arc it gives
    while the sweep is cast, so a moving base distorts its own scan as a real one does. Only
    the rays that point at the subject are cast (``Capture.capture(roi_only=True,
    roi_actors=[0])``), which gives exactly the points a full sweep has there.

    The default sensor, a Livox Avia, sees a 70 x 77 degree window ahead: turning away from the
    subject loses it. With a spinning sensor (``sensor="ouster-os1-128"``) the heading only
    matters through occlusion and range.

    ## Action Space

    ``Box(low=[-v_max, -w_max], high=[v_max, w_max], dtype=float32)``:

    | index | action | unit | default range |
    |---|---|---|---|
    | 0 | forward velocity of the base (negative: backwards) | m/s | [-3, 3] |
    | 1 | yaw rate of the base (positive: counter-clockwise) | rad/s | [-2, 2] |

    Actions outside the box are clipped to it. A move that would leave the scene's bounds,
    leave the ground (no ground below, or a step up or down of more than ``max_step_height``)
    or run into the static geometry (within ``base_radius``) is not made: the base turns on
    the spot instead (``info["blocked"]``). People, the driving car and other moving bodies do
    not block it.

    ## Observation Space

    ``Dict``:

    | key | shape, dtype | meaning | unit |
    |---|---|---|---|
    | ``points`` | (P, 3) float32 | the subject crop: the sweep's points inside the subject's box (its own returns, ground under the feet, whatever stands in it), at most P of them (resampled by ``sampling`` when more), zeros after; sensor frame (x forward, y left, z up) at the sweep's mid-time | m |
    | ``mask`` | (P,) int8, ``MultiBinary(P)`` | 1 where ``points`` holds a measured point, 0 for padding; all 0 when the subject has no returns | - |
    | ``base`` | (3,) float32 | the base's world pose after the step: x, y, yaw (0 = world +x, counter-clockwise, in [-pi, pi)) | m, m, rad |

    P is ``points`` (default 256). The crop's box is the subject's ground-truth box, the
    segmentation a real tracker would have to provide. Points are clipped to the sensor's
    maximum range (plus a metre of slack for noise).

    ## Rewards

    ``reward = reward_visibility + reward_effort``:

    - *reward_visibility*: the share of the 24 SMPL body parts that are seen: part j counts when
      its visible surface share (``PersonTruth.part_visibility``, line of sight from the sensor,
      front-facing and unoccluded) exceeds ``visibility_threshold`` and the sweep has at least
      ``min_part_returns`` points on it. The visible share alone ignores the beam pattern (a
      sensor looking away still has line of sight), so the returns test is what makes the
      field of view count; ``min_part_returns=0`` gives the pure line-of-sight term. In [0, 1].
    - *reward_effort*: ``-effort_weight * ||a / a_max||^2`` for the clipped action a, with
      a_max = (v_max, w_max). In [-2 effort_weight, 0].

    ``info`` holds both terms, and ``visible_share`` (of the whole surface), ``subject_points``
    (returns on the subject), ``lost_steps`` (consecutive sweeps without them), ``distance``
    (m, sensor to the subject's pelvis), ``blocked``, ``motion`` (the subject's action),
    and ``time`` (s, the scene time after the step). The wall time of the last sweep and crop
    is ``env.unwrapped.last_sweep_ms`` (kept out of ``info``, which a seed reproduces).

    ## Starting State

    See the description: the subject's shape, motion, start and heading, the other people
    and the base's start pose are all drawn from ``self.np_random``, then a first sweep is
    cast with the base at rest; that sweep is the first observation.

    ## Episode End

    - Termination: the subject is lost, no return on it for ``lost_steps`` consecutive sweeps
      (default 10, one second); the first observation does not count.
    - Truncation: ``max_steps`` steps (default 200, 20 s). The registered
      ``simlidar/HumanTracking-v0`` adds no ``TimeLimit``; this is the limit.

    ## Arguments

    Keyword arguments only; all but ``render_mode`` are the fields of
    ``simlidar.envs.config.TrackingConfig`` (``env.unwrapped.config``), checked before anything is loaded.

    | argument | default | meaning |
    |---|---|---|
    | ``scene`` | ``"street"`` | street, lab, crowd, slope (``simlidar.scene.load_scene``) |
    | ``sensor`` | ``"livox-avia"`` | a catalogued sensor (``simlidar.sensors.get_sensor``) |
    | ``effects`` | ``"clean"`` | ``"clean"``, ``"realistic"`` or ``"heavy"`` (``simlidar.effects.effects_preset``) |
    | ``distortion_sectors`` | None | sectors per sweep for motion distortion (None: the preset's; 1 is cheapest) |
    | ``points`` | 256 | P, points in the crop |
    | ``sampling`` | ``"random"`` | ``"random"`` or ``"fps"`` (farthest point) when the crop has more than P |
    | ``motions`` | walk, jog, walk_curve | the subject's possible actions (``simlidar.motions.ACTIONS``), drawn uniformly |
    | ``occluders`` | 0.0 | share of the scene's pedestrian paths walked by other people |
    | ``max_steps`` | 200 | truncation, in steps |
    | ``lost_steps`` | 10 | termination after this many sweeps without subject returns |
    | ``v_max``, ``w_max`` | 3.0, 2.0 | m/s and rad/s, the action's bounds |
    | ``effort_weight`` | 0.05 | the effort penalty's weight |
    | ``visibility_threshold`` | 0.1 | a part's visible surface share above which it counts |
    | ``min_part_returns`` | 1 | returns a part needs to count |
    | ``mount_height`` | 1.2 | m, the sensor above the ground |
    | ``start_distance`` | (3.0, 6.0) | m, range of the base's start distance from the subject |
    | ``base_radius`` | 0.3 | m, clearance the base keeps from static geometry |
    | ``max_step_height`` | 0.2 | m, largest step in the ground the base drives over |
    | ``smpl`` | None | a licensed SMPL file (``simlidar.body.load_body``); None: the default body |
    | ``threads`` | 1 | ray-casting threads |
    | ``torch_threads`` | 1 | torch threads while posing bodies (set for each step, then restored; one is much faster for a single body on a busy machine); None leaves torch alone |
    | ``render_mode`` | None | None, ``"rgb_array"`` or ``"rerun"`` |

    ## Cost

    On a shared 2-core machine (torch on one thread) a step of the defaults takes about 50 ms:
    posing and building the subject's mesh, casting its few thousand rays, its visible share
    (4096 probe rays) and the crop. Every other person is posed each sweep (``occluders=1`` on
    the street: about 60 ms). ``effects="realistic"`` splits a sweep into 9 sectors; a Livox
    pattern covers its whole window in every sector, so the subject is built 9 times (about
    250 ms); ``distortion_sectors=1`` keeps the rest of the preset at about 50 ms.

    ## Rendering

    ``render_mode="rgb_array"``: an (H, W, 3) uint8 image of the last sweep: a world
    bird's-eye view around the base (static geometry, the base and its heading, the subject's
    path so far and skeleton, the sweep's points), then ``simlidar.preview.draw_frame``'s
    views in the sensor frame (the cast points, the subject close up from above and from the
    side with its ground-truth skeleton, the crop by body part).

    ``render_mode="rerun"`` (the optional ``viewer`` extra): each ``render()`` logs the last
    sweep into the Rerun recording ``env.unwrapped.rerun`` in ``simlidar.view``'s layout (the
    base's sensor pose, the cast points by class, the crop by body part, the subject's and the
    other people's truth, the scene once) at the next frame of the ``frame`` timeline and the
    episode's time on ``time``, and returns None. Give the recording a sink before the first
    render, e.g. ``env.unwrapped.rerun.save("run.rrd")`` or ``.spawn()``; until then Rerun
    buffers what is logged.

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array", "rerun"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **options):
        """``options``: the keyword arguments of the table above (``TrackingConfig``'s fields),
        checked before anything is loaded; ``self.config`` keeps them."""
        from simlidar.body import load_body
        from simlidar.scenario import effects_config
        from simlidar.scene import load_scene
        from simlidar.sensors import get_sensor

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode is {render_mode!r}, expected None or one of {self.metadata['render_modes']}")
        cfg = self.config = TrackingConfig.from_options(options)

        self.render_mode = render_mode
        self.rerun = None
        if render_mode == "rerun":
            from simlidar.view import require_rerun
            self.rerun = require_rerun().RecordingStream("simlidar-human-tracking")
        self._rendered = 0
        self.scene = load_scene(cfg.scene)
        self.sensor = get_sensor(cfg.sensor)
        self.body = load_body(cfg.smpl)
        self.effects = effects_config(cfg.effects, cfg.distortion_sectors)
        self.effects_name = cfg.effects
        self.size = int(cfg.points)
        self.sampling = cfg.sampling
        self.motions = cfg.motions
        self.occluders = float(cfg.occluders)
        self.max_steps = int(cfg.max_steps)
        self.lost_limit = int(cfg.lost_steps)
        self.action_max = np.array([cfg.v_max, cfg.w_max], np.float64)
        self.effort_weight = float(cfg.effort_weight)
        self.visibility_threshold = float(cfg.visibility_threshold)
        self.min_part_returns = int(cfg.min_part_returns)
        self.mount_height = float(cfg.mount_height)
        self.start_distance = cfg.start_distance
        self.base_radius = float(cfg.base_radius)
        self.max_step_height = float(cfg.max_step_height)
        self.threads = int(cfg.threads)
        self.torch_threads = cfg.torch_threads
        self.dt = 1.0 / self.sensor.frame_rate  # one step is one sweep

        # The scene's bounds: the box of its ground, where the base may drive.
        sm = self.scene.static_mesh
        ground = sm.semantic == int(Semantic.GROUND)
        gv = sm.vertices[np.unique(sm.faces[ground if ground.any() else slice(None)])]
        self.bounds = np.stack([gv[:, :2].min(0), gv[:, :2].max(0)]).astype(np.float64)  # (2, 2) xy
        # Static triangles that stand on the ground (not the ground): the map the renderer draws.
        self._obstacles_T32 = sm.vertices[sm.faces[~ground]][..., :2] if (~ground).any() else np.zeros((0, 3, 2))

        self.action_space = spaces.Box(low=-self.action_max.astype(np.float32),
                                       high=self.action_max.astype(np.float32), dtype=np.float32)
        bound = float(self.sensor.max_range) + _POINT_BOUND_MARGIN
        self._point_bound = bound
        lo = np.array([*self.bounds[0], -np.pi], np.float32)
        hi = np.array([*self.bounds[1], np.pi], np.float32)
        self.observation_space = spaces.Dict({
            "points": spaces.Box(-bound, bound, (self.size, 3), np.float32),
            "mask": spaces.MultiBinary(self.size),
            "base": spaces.Box(lo, hi, (3,), np.float32),
        })

        self._capture = None
        self._scan = None
        self._crop = None
        self._base = _Base(0.0, 0.0, 0.0)
        self._steps = 0
        self._lost = 0
        self._trail = []
        self._motion_name = ""
        self._time = 0.0
        self.last_sweep_ms = float("nan")

    # ----------------------------------------------------------------------------- episode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a subject, its motion, other people and the base's start; cast the first sweep."""
        from simlidar.capture import Capture
        from simlidar.scenario import Actor, passersby, subject_betas

        super().reset(seed=seed)
        rng = self.np_random
        self.scene.reset()
        duration = (self.max_steps + 2) * self.dt + _MOTION_MARGIN
        betas = subject_betas(rng)
        subject, self._motion_name = self._subject_motion(rng, betas, duration)
        others, other_betas = passersby(self.scene, rng, duration, self.occluders, fps=_MOTION_FPS)
        self._capture = Capture(self.scene, self.sensor, self.body, [Actor(subject, 1)] + others,
                                betas=np.stack([betas] + other_betas), effects=self.effects,
                                threads=self.threads, torch_threads=self.torch_threads)
        pelvis = subject.trans + self._capture._pelvis_rest[0]
        self._base = self._place_base(rng, pelvis)
        self._steps = 0
        self._lost = 0
        self._trail = []
        self._sweep(0, self._base, 0.0, 0.0, rng)
        return self._get_obs(), self._get_info(blocked=False, effort=0.0)

    def step(self, action):
        if self._capture is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        v, w = float(a[0]), float(a[1])
        start = self._base
        end = _Base(*unicycle(start.x, start.y, start.yaw, v, w, self.dt))
        blocked = not self._can_move(start, end)
        if blocked:  # turn on the spot instead
            v = 0.0
            end = _Base(start.x, start.y, start.yaw + w * self.dt)
        end.yaw = _wrap(end.yaw)
        self._sweep(self._steps + 1, start, v, w, self.np_random)
        self._base = end
        self._steps += 1
        effort = float(np.sum((a / self.action_max) ** 2))
        reward, terms = self._get_rew(effort)
        self._lost = self._lost + 1 if self._subject_points == 0 else 0
        terminated = self._lost >= self.lost_limit
        truncated = self._steps >= self.max_steps
        info = self._get_info(blocked=blocked, effort=effort)
        info.update(terms)
        return self._get_obs(), reward, terminated, truncated, info

    def _check_action(self, action) -> np.ndarray:
        """(2,) float64 (v m/s, w rad/s) clipped to the action space; ValueError naming what is
        wrong for anything that is not two finite numbers (a NaN would reach the reward and the
        ray caster)."""
        try:
            a = np.asarray(action, np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action is {action!r}, expected two numbers (v m/s, w rad/s)") from None
        if a.size != 2:
            raise ValueError(f"action has shape {a.shape}, expected (2,): (v m/s, w rad/s)")
        a = a.reshape(2)
        if not np.isfinite(a).all():
            raise ValueError(f"action is {a.tolist()}, expected finite numbers (v m/s, w rad/s)")
        return np.clip(a, -self.action_max, self.action_max)

    # ----------------------------------------------------------------------------- sweeps

    def _sweep(self, frame: int, start: _Base, v: float, w: float, rng: np.random.Generator):
        """Cast sweep ``frame``, scene time [frame dt, (frame + 1) dt], the base driving (v, w) from ``start``."""
        import time as _time

        from simlidar.crop import subject_crop

        t0 = frame * self.dt
        z0 = self._ground(start.x, start.y)
        x1, y1, _ = unicycle(start.x, start.y, start.yaw, v, w, self.dt)
        z1 = self._ground(x1, y1)

        def sensor_pose(t):
            tau = float(np.clip(t - t0, 0.0, self.dt))
            x, y, yaw = unicycle(start.x, start.y, start.yaw, v, w, tau)
            z = z0 + (z1 - z0) * tau / self.dt + self.mount_height
            return rot.rot_z(float(yaw)), np.array([float(x), float(y), z])

        capture_rng = np.random.default_rng(int(rng.integers(2**63)))
        crop_rng = np.random.default_rng(int(rng.integers(2**63)))
        tic = _time.perf_counter()
        with torch_threads(self.torch_threads):
            scan = self._capture.capture(frame, capture_rng, roi_only=True, roi_actors=[0],
                                         visibility_actors=(0,), start=t0, sensor_pose=sensor_pose)
        truth = scan.people[0]
        crop = subject_crop(scan.points, scan.instance, scan.part, truth.box, 1, self.size, self.sampling, crop_rng)
        self.last_sweep_ms = 1000.0 * (_time.perf_counter() - tic)
        self._scan, self._crop = scan, crop
        on_subject = scan.instance == 1
        self._subject_points = int(on_subject.sum())
        self._part_returns = np.bincount(scan.part[on_subject].astype(np.int64), minlength=NUM_JOINTS)[:NUM_JOINTS]
        self._time = (frame + 1) * self.dt
        self._trail.append(scan.sensor_origin[:2] + scan.sensor_rotation[:2] @ truth.joints[0])

    def _get_obs(self) -> dict:
        crop = self._crop
        n = min(crop.points_num, self.size)
        # subject_crop puts every real point first and fills short crops with repeats of them:
        # keep the real ones and pad with zeros, so that the mask is informative.
        pts = np.zeros((self.size, 3), np.float32)
        pts[:n] = np.clip(crop.points[:n], -self._point_bound, self._point_bound)
        mask = np.zeros(self.size, np.int8)
        mask[:n] = 1
        return {"points": pts, "mask": mask, "base": self._base.array()}

    def _get_rew(self, effort: float) -> tuple[float, dict]:
        vis = np.nan_to_num(self._scan.people[0].part_visibility, nan=0.0)  # (24,)
        seen = (vis > self.visibility_threshold) & (self._part_returns >= self.min_part_returns)
        reward_visibility = float(seen.mean())
        reward_effort = -self.effort_weight * effort
        return reward_visibility + reward_effort, {"reward_visibility": reward_visibility,
                                                   "reward_effort": reward_effort}

    def _get_info(self, blocked: bool, effort: float) -> dict:
        truth = self._scan.people[0]
        return {"visible_share": float(np.nan_to_num(truth.visible_share)), "subject_points": self._subject_points,
                "lost_steps": self._lost, "distance": float(np.linalg.norm(truth.joints[0])),
                "blocked": bool(blocked), "motion": self._motion_name, "time": self._time}

    # ----------------------------------------------------------------------------- placing

    def _ground(self, x: float, y: float) -> float:
        return float(self.scene.ground_height(np.array([x]), np.array([y]))[0])

    def _in_bounds(self, xy) -> np.ndarray:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return np.all((xy >= self.bounds[0]) & (xy <= self.bounds[1]), axis=1)

    def _free_segments(self, a_N2, b_N2, radius: float) -> np.ndarray:
        """(N,) bool: whether straight moves a -> b (xy, metres) meet no static geometry.

        Horizontal rays at ``_CLEARANCE_HEIGHTS`` above the ground at a, reaching ``radius``
        past b; a move of zero length is free.
        """
        a, b = np.asarray(a_N2, np.float64).reshape(-1, 2), np.asarray(b_N2, np.float64).reshape(-1, 2)
        d = b - a
        length = np.linalg.norm(d, axis=1)
        moving = length > 1e-9
        free = np.ones(len(a), bool)
        if not moving.any():
            return free
        a, d, length = a[moving], d[moving] / length[moving, None], length[moving]
        z = np.nan_to_num(self.scene.ground_height(a[:, 0], a[:, 1]))
        origins = np.concatenate([np.c_[a, z + h] for h in _CLEARANCE_HEIGHTS])
        dirs = np.tile(np.c_[d, np.zeros(len(d))], (len(_CLEARANCE_HEIGHTS), 1))
        hits = cast(origins, dirs, float(length.max() + radius) + 1e-3, self.scene.static_scene(), threads=1)
        reach = np.tile(length + radius, len(_CLEARANCE_HEIGHTS))
        ok = ~(hits.range < reach).reshape(len(_CLEARANCE_HEIGHTS), -1).any(0)
        free[moving] = ok
        return free

    def _can_move(self, start: _Base, end: _Base) -> bool:
        """Whether the base may drive from ``start`` to ``end`` (bounds, ground, obstacles)."""
        if not self._in_bounds([end.x, end.y])[0]:
            return False
        z0, z1 = self._ground(start.x, start.y), self._ground(end.x, end.y)
        if not np.isfinite(z1) or (np.isfinite(z0) and abs(z1 - z0) > self.max_step_height):
            return False
        return bool(self._free_segments([start.x, start.y], [end.x, end.y], self.base_radius)[0])

    def _subject_motion(self, rng: np.random.Generator, betas, duration: float):
        """The subject's motion placed on the scene: start in the subject region, a clear heading.

        Planned once facing heading 0 at the origin, then turned about z and moved; of
        ``_HEADING_TRIES`` headings the first whose path stays on the ground and meets no static
        geometry is kept (else the one that goes furthest before it does). Feet follow the
        ground under the pelvis (``simlidar.scenario.on_ground``), as the generator places them.
        """
        from simlidar import motions as motion_library
        from simlidar.motions import Motion
        from simlidar import scenario

        name = self.motions[int(rng.integers(len(self.motions)))]
        m = motion_library.make(name, rng, fps=_MOTION_FPS, duration=duration, betas=betas,
                                heading=0.0, start=(0.0, 0.0))
        pelvis_rest = scenario.pelvis_rest(self.body, betas)
        centre = self.scene.sample_subject_position(rng)[:2]
        stride = max(1, int(round(_PATH_CHECK_STEP * m.fps)))
        path0 = (m.trans + pelvis_rest)[::stride, :2]  # (K, 2) pelvis xy from the origin
        path0 = np.vstack([path0, (m.trans[-1] + pelvis_rest)[:2]])
        first = float(rng.uniform(-np.pi, np.pi))
        best, best_free = None, -1
        for k in range(_HEADING_TRIES):
            yaw = first + 2 * np.pi * k / _HEADING_TRIES
            path = path0 @ rot.rot_z(yaw)[:2, :2].T + centre - path0[0] @ rot.rot_z(yaw)[:2, :2].T
            ok = self._in_bounds(path) & np.isfinite(self.scene.ground_height(path[:, 0], path[:, 1]))
            ok[1:] &= self._free_segments(path[:-1], path[1:], 0.3)
            n_free = len(ok) if ok.all() else int(np.argmin(ok))
            if n_free > best_free:
                best, best_free = yaw, n_free
            if ok.all():
                break
        turn = rot.rot_z(best)
        shift = np.r_[centre, 0.0] - turn @ np.r_[path0[0], 0.0]
        pose, trans = scenario.transform_smpl(m.pose, m.trans, pelvis_rest, turn, shift)
        trans = scenario.on_ground(self.scene, trans, pelvis_rest)
        return Motion(pose=pose, trans=trans, betas=np.asarray(betas, float), fps=m.fps, name=name), name

    def _place_base(self, rng: np.random.Generator, pelvis_T3) -> _Base:
        """A start pose facing the subject, ``start_distance`` away, on the ground, in clear sight.

        The first half of the tries lie behind the subject's direction of travel (within 90
        degrees), the rest anywhere around it.
        """
        p = pelvis_T3[0, :2]
        travel = pelvis_T3[min(len(pelvis_T3) - 1, int(_MOTION_FPS)), :2] - p
        behind = float(np.arctan2(-travel[1], -travel[0])) if np.linalg.norm(travel) > 0.1 else None
        z_subject = self._ground(*p)
        for k in range(_PLACEMENT_TRIES):
            d = rng.uniform(*self.start_distance)
            if behind is not None and k < _PLACEMENT_TRIES // 2:
                a = behind + rng.uniform(-np.pi / 2, np.pi / 2)
            else:
                a = rng.uniform(-np.pi, np.pi)
            q = p + d * np.array([np.cos(a), np.sin(a)])
            z = self._ground(*q)
            if not (self._in_bounds(q)[0] and np.isfinite(z)):
                continue
            if np.isfinite(z_subject) and abs(z - z_subject) > 1.5:
                continue
            # Sight of the subject and room around the base: rays from the base to the subject,
            # and a short one each way across it.
            towards = p - q
            if not self._free_segments(q, p - 0.3 * towards / np.linalg.norm(towards), 0.0)[0]:
                continue
            normal = np.array([-towards[1], towards[0]]) / np.linalg.norm(towards)
            around = np.stack([q + self.base_radius * s for s in (normal, -normal, -towards / d)])
            if not self._free_segments(np.repeat(q[None], 3, 0), around, 0.05).all():
                continue
            return _Base(float(q[0]), float(q[1]), _wrap(float(np.arctan2(towards[1], towards[0]))))
        raise RuntimeError(f"scene {self.scene.name!r}: found no clear start for the base within "
                           f"{self.start_distance} m of the subject at {p.round(2).tolist()}")

    # ----------------------------------------------------------------------------- rendering

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode None; pass render_mode='rgb_array'")
            return None
        if self._scan is None:
            raise RuntimeError("call reset() before render()")
        if self.render_mode == "rerun":
            return self._render_rerun()
        return self._render_rgb()

    def _render_rerun(self) -> None:
        """Log the last sweep into ``self.rerun`` (see the class docstring)."""
        from simlidar import view

        rec, scan, crop = self.rerun, self._scan, self._crop
        if self._rendered == 0:
            view.log_static(rec, scene=self.scene, directions=self.sensor.pattern(0).directions)
        view.set_frame(rec, self._rendered, self._time)
        self._rendered += 1
        view.log_sensor_pose(rec, scan.sensor_rotation, scan.sensor_origin)
        view.log_sweep(rec, scan.points, scan.semantic)
        view.log_crop(rec, crop.points, crop.body_part, crop.points_num)
        view.log_skeleton(rec, f"{view.SENSOR}/truth/skeleton", scan.people[0].joints)
        view.log_people(rec, scan.people)
        view.log_bodies(rec, self.scene)
        return None

    def _render_rgb(self) -> np.ndarray:
        """(H, W, 3) uint8: ``simlidar.preview.draw_tracking`` of the last sweep."""
        from simlidar.preview import draw_tracking

        return draw_tracking(self._scan, self._crop, obstacles=self._obstacles_T32,
                             base=(self._base.x, self._base.y, self._base.yaw), trail=np.array(self._trail),
                             title=f"world from above, t = {self._time:.1f} s, step {self._steps}",
                             frame_title=f"{self.scene.name}, {self.sensor.name}, {self._motion_name}: "
                                         f"sensor frame (rays cast at the subject only)")

    def close(self):
        self._capture = None
