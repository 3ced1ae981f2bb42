"""Generate labelled LiDAR scan sequences of moving people: ``python -m simlidar.generate``.

    python -m simlidar.generate --scene street                 # the default job -> data/street/
    python -m simlidar.generate --scene crowd --sequences 100 --frames 64 --noise heavy \\
        --motions walk:2,run,mix --speed 1.0,4.0 --distance 6,25 --shard 3/8 --out data/crowd

Each sequence k draws everything (subject shape, motion, speed, position, heading, which
passers-by walk, sensor noise) from a generator seeded by (run seed, k), so any sequence can be
made again alone and shards never depend on each other. The subject is instance 1; the scene's
pedestrian paths are walked by other people (``--occluders`` is the share of those paths used),
and its mocap and free bodies move as the scene says.

By default only the rays that point at the subject are cast (plus whatever stands in front of
it): that gives exactly the points a full sweep gives there. ``--full-scans`` casts and stores
whole labelled sweeps as well.

The output is a ``simlidar.dataset`` HDF5 file (LiDARCap's keys and more) holding the whole
configuration; see that module for the layout.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simlidar.threads import torch_threads
from simlidar.scenario import EFFECTS_PRESETS

# 0.2.0: the subject stands on the ground under its pelvis (simlidar.scenario.on_ground), not
# under ``trans``; crops record crop_points_num.
GENERATOR_VERSION = "0.2.0"
NOISE_LEVELS = EFFECTS_PRESETS

# Bounds checked before any work starts, so a typo (an extra zero, 1e9) is one line, not an
# out-of-memory kill or a hang hours later.
MAX_SEQUENCES = 1_000_000
MAX_FRAMES = 100_000      # per sequence; a sequence is held in memory until it is written
MAX_POINTS = 65_536       # per crop
MAX_FPS = 1_000.0         # Hz; motions are planned at max(fps, 30)
MAX_DISTORTION = 360      # sectors per sweep: one per degree; each sector poses the scene again
MAX_SEED = 2 ** 63 - 1


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that decides a generated dataset. Units: metres, seconds, m/s, Hz."""

    scene: str = "street"
    sequences: int = 8
    frames: int = 48
    fps: float | None = None  # None: the sensor's frame rate
    sensor: str = "ouster-os1-128"
    sensor_mode: str | None = None
    mount: str | None = None  # a lidar_* site; None: the scene's first
    motions: tuple[tuple[str, float], ...] = (("walk", 3.0), ("jog", 1.0), ("idle", 1.0), ("wave", 1.0),
                                              ("squat", 1.0), ("walk_curve", 1.0), ("mix", 1.0))
    speed: tuple[float, float] | None = None  # locomotion speed range; None: each action's typical
    distance: tuple[float, float] | None = None  # subject distance from the sensor; None: scene region
    occluders: float = 1.0  # share of the scene's pedestrian paths walked by other people
    noise: str = "realistic"
    distortion: int | None = None  # sectors per sweep; None: the noise preset's
    points: int = 512
    sampling: str = "fps"
    seed: int = 0
    full_scans: bool = False
    smpl: str | None = None

    def __post_init__(self):
        def bad(name, value, expected):
            return ValueError(f"{name} is {value!r}, expected {expected}")
        from simlidar.motions import ACTIONS
        from simlidar.scene import available_scenes
        from simlidar.sensors import SENSOR_NAMES

        if self.scene not in available_scenes() and not os.path.isfile(self.scene):
            raise bad("scene", self.scene, f"one of {', '.join(available_scenes())} or an MJCF file")
        if self.sensor not in SENSOR_NAMES and not os.path.isfile(self.sensor):
            raise bad("sensor", self.sensor, f"one of {', '.join(SENSOR_NAMES)} or a sensor YAML file")
        if self.sensor_mode is not None and os.path.isfile(self.sensor):
            raise bad("sensor_mode", self.sensor_mode, f"no mode with the sensor YAML file {self.sensor}, "
                      "which fixes its own columns and frame rate (modes are for catalog sensors)")
        for name, limit in (("sequences", MAX_SEQUENCES), ("frames", MAX_FRAMES), ("points", MAX_POINTS)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 1 <= v <= limit:
                raise bad(name, v, f"a whole number from 1 to {limit:,} (the limit)")
        if not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed <= MAX_SEED:
            raise bad("seed", self.seed, "a whole number from 0 to 2**63 - 1")
        if self.fps is not None and not (np.isfinite(self.fps) and 0 < self.fps <= MAX_FPS):
            raise bad("fps", self.fps, f"frames per second > 0 and at most {MAX_FPS:g} (the limit)")
        if not self.motions:
            raise bad("motions", self.motions, "at least one action")
        seen = set()
        for name, weight in self.motions:
            if name not in ACTIONS:
                raise bad("motions", name, f"actions among {', '.join(ACTIONS)}")
            if not (np.isfinite(weight) and weight > 0):
                raise bad("motions", f"{name}:{weight}", "finite positive weights")
            if name in seen:
                raise bad("motions", name, "each action once (give one weight per action)")
            seen.add(name)
        for name, lo_limit in (("speed", 0.0), ("distance", 0.0)):
            v = getattr(self, name)
            if v is not None and not (len(v) == 2 and lo_limit < v[0] <= v[1] and np.all(np.isfinite(v))):
                raise bad(name, v, f"a range LO,HI with {lo_limit:g} < LO <= HI")
        if self.speed is not None:
            self._check_speed()
        if not 0.0 <= self.occluders <= 1.0:
            raise bad("occluders", self.occluders, "a share between 0 and 1")
        if self.noise not in NOISE_LEVELS:
            raise bad("noise", self.noise, f"one of {', '.join(NOISE_LEVELS)}")
        if self.distortion is not None and not (isinstance(self.distortion, (int, np.integer))
                                                and 1 <= self.distortion <= MAX_DISTORTION):
            raise bad("distortion", self.distortion, f"a whole number of sectors from 1 to {MAX_DISTORTION} "
                      "(the limit: one per degree of the sweep)")
        if self.sampling not in ("fps", "random"):
            raise bad("sampling", self.sampling, "fps or random")

    def _check_speed(self) -> None:
        """A speed range every chosen locomotion action can walk; it is not clamped silently."""
        from simlidar import motions
        lo, hi = self.speed
        moving = [n for n, _ in self.motions if n in motions.LOCOMOTION and n != "turn_in_place"]
        if not moving:
            raise ValueError(f"speed is {lo:g},{hi:g} m/s, but no locomotion action is among the motions "
                             f"({', '.join(n for n, _ in self.motions)}): expected no --speed, or motions "
                             f"with some of {', '.join(n for n in motions.LOCOMOTION if n != 'turn_in_place')}")
        for n in moving:
            a, b = motions.gait.GAITS[n].speeds
            if hi < a or lo > b:
                raise ValueError(f"speed is {lo:g},{hi:g} m/s, outside what {n} can do ({a:g} to {b:g} m/s): "
                                 f"expected a range meeting every locomotion action's, or {n} left out of motions")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["motions"] = [[n, w] for n, w in self.motions]
        return d


# ----------------------------------------------------------------------------- parsing

def parse_motions(text: str) -> tuple[tuple[str, float], ...]:
    """"walk:2,run,mix:0.5" -> (("walk", 2.0), ("run", 1.0), ("mix", 0.5))."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, colon, weight = item.partition(":")
        try:
            if colon and not weight.strip():
                raise ValueError
            out.append((name.strip(), float(weight) if colon else 1.0))
        except ValueError:
            raise ValueError(f"motions item {item!r}: expected NAME or NAME:WEIGHT with a number") from None
    return tuple(out)


def parse_range(text: str, name: str) -> tuple[float, float]:
    parts = text.replace(":", ",").split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{name} is {text!r}, expected LO,HI numbers") from None
    if len(vals) == 1:
        vals = (vals[0], vals[0])
    if len(vals) != 2:
        raise ValueError(f"{name} is {text!r}, expected LO,HI")
    return vals


_INT_FIELDS = ("sequences", "frames", "points", "seed", "distortion")
_FLOAT_FIELDS = ("fps", "occluders")
_STR_FIELDS = ("scene", "sensor", "sensor_mode", "mount", "noise", "sampling", "smpl")


def _coerce(name: str, value, kind, source: str):
    if value is None:
        return None
    try:
        if kind is int:
            if isinstance(value, bool) or float(value) != int(float(value)):
                raise ValueError
            return int(float(value))
        if kind is float:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        if kind is bool:
            if not isinstance(value, bool):
                raise ValueError
            return value
        if not isinstance(value, (str, os.PathLike)):
            raise ValueError
        return str(value)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: {name} is {value!r}, expected {'a whole number' if kind is int else kind.__name__}") from None


def _motions(value, source: str) -> tuple[tuple[str, float], ...]:
    """Actions with weights from "walk:2,run", a {name: weight} mapping or a list of names/pairs."""
    if isinstance(value, str):
        return parse_motions(value)
    try:
        if isinstance(value, dict):
            return tuple((str(k), float(v)) for k, v in value.items())
        out = []
        for m in value:
            if isinstance(m, str):
                out.append((m, 1.0))
            else:
                name, weight = m
                out.append((str(name), float(weight)))
        return tuple(out)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: motions is {value!r}, expected names with optional weights, "
                         f"e.g. 'walk:2,run', {{walk: 2, run: 1}} or [walk, [run, 0.5]]") from None


def _range(value, name: str, source: str):
    if value is None:
        return None
    if isinstance(value, str):
        return parse_range(value, name)
    try:
        vals = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: {name} is {value!r}, expected two numbers LO, HI") from None
    if len(vals) != 2:
        raise ValueError(f"{source}: {name} is {value!r}, expected two numbers LO, HI")
    return vals


def config_from_mapping(data: dict, source: str) -> GenerateConfig:
    """A GenerateConfig from a YAML/JSON mapping; a wrong key or value is named in the error."""
    known = {f.name for f in dataclasses.fields(GenerateConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{source}: unknown keys {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
    d = dict(data)
    for name in _INT_FIELDS:
        if name in d:
            d[name] = _coerce(name, d[name], int, source)
    for name in _FLOAT_FIELDS:
        if name in d:
            d[name] = _coerce(name, d[name], float, source)
    for name in _STR_FIELDS:
        if name in d:
            d[name] = _coerce(name, d[name], str, source)
    if "full_scans" in d:
        d["full_scans"] = _coerce("full_scans", d["full_scans"], bool, source)
    if d.get("motions") is not None:
        d["motions"] = _motions(d["motions"], source)
    for name in ("speed", "distance"):
        if name in d:
            d[name] = _range(d[name], name, source)
    return GenerateConfig(**d)


# ----------------------------------------------------------------------------- one sequence

def sequence_seed(run_seed: int, index: int) -> int:
    """The seed of sequence ``index``: independent of every other sequence and of sharding."""
    return int(np.random.SeedSequence([int(run_seed), int(index)]).generate_state(1, np.uint64)[0] >> 1)


class Generator:
    """Makes sequences for one configuration; keeps the scene, sensor and body loaded."""

    def __init__(self, config: GenerateConfig, threads: int | None = None):
        from simlidar.body import load_body
        from simlidar.scene import load_scene
        from simlidar.sensors import get_sensor, load_sensor

        self.config = config
        self.body = load_body(config.smpl)
        self.scene = load_scene(config.scene)
        self.sensor = (load_sensor(config.sensor) if os.path.isfile(config.sensor)
                       else get_sensor(config.sensor, config.sensor_mode))
        self.fps = float(config.fps or self.sensor.frame_rate)
        self.threads = threads
        if not self.scene.sensor_sites:
            raise ValueError(f"scene {config.scene}: has no lidar_* site, expected at least one site named "
                             "lidar_<something> to mount the sensor on")
        self.mount = config.mount or self.scene.sensor_sites[0]
        if self.mount not in self.scene.sensor_sites:
            raise ValueError(f"mount is {self.mount!r}, expected one of {', '.join(self.scene.sensor_sites)}")
        if config.distance is not None:
            self._check_distance()
        self.timing = {"planning": 0.0, "posing": 0.0, "building": 0.0, "casting": 0.0, "effects": 0.0, "crop": 0.0}

    def _check_distance(self) -> None:
        """Refuse up front a distance range with no ground in front of the mount, which the
        per-sequence draw would only find out sequences into the run."""
        self.scene.step_to(0.0)
        r, o = self.scene.sensor_pose(self.mount)
        yaw = float(np.arctan2(r[1, 0], r[0, 0]))
        d, a = np.meshgrid(np.linspace(*self.config.distance, 33), yaw + np.radians(np.linspace(-40, 40, 33)))
        x, y = o[0] + d.ravel() * np.cos(a.ravel()), o[1] + d.ravel() * np.sin(a.ravel())
        if not np.isfinite(self.scene.ground_height(x, y)).any():
            lo, hi = self.config.distance
            raise ValueError(f"distance is {lo:g},{hi:g} m, but scene {self.scene.name} has no ground that far in "
                             f"front of {self.mount}: expected a range inside the scene")

    def memory_per_sequence(self) -> int:
        """Bytes one sequence holds in memory before it is written (an estimate, on the high side):
        the per-frame rows and their generators, and with full scans every sweep's points."""
        cfg = self.config
        per_frame = cfg.points * (3 * 8 + 2) * 2 + 4096 + 1024  # crop rows (float64 + copies), truth, rng
        if cfg.full_scans:
            per_frame += _rays_per_sweep(self.sensor) * 2 * 48  # two returns, every Scan field
        motion_frames = (cfg.frames / self.fps + 1.0) * max(self.fps, 30.0)
        return int(cfg.frames * per_frame + motion_frames * 24 * 3 * 8 * 4)

    def _effects(self, seed: int):
        from simlidar.scenario import effects_config
        # A sensor unit's beam biases are fixed: one draw per sequence (a different unit each).
        return effects_config(self.config.noise, self.config.distortion, bias_seed=seed % (2**31))

    def _subject_motion(self, rng: np.random.Generator, betas, duration: float):
        """The subject's motion, placed in the scene, and its action name."""
        from simlidar import motions
        from simlidar.motions import Motion
        from simlidar.scenario import on_ground, pelvis_rest

        names = [n for n, _ in self.config.motions]
        w = np.array([wt for _, wt in self.config.motions], float)
        name = names[rng.choice(len(names), p=w / w.sum())]
        speed = None
        if name in motions.LOCOMOTION and name != "turn_in_place" and self.config.speed is not None:
            lo, hi = motions.gait.GAITS[name].speeds
            a, b = max(lo, self.config.speed[0]), min(hi, self.config.speed[1])
            speed = float(rng.uniform(a, b)) if a <= b else float(np.clip(self.config.speed[0], lo, hi))
        centre = self._subject_position(rng)
        heading = float(rng.uniform(-np.pi, np.pi))
        # Plan at the origin, then shift so the motion's middle frame passes the chosen spot.
        m = motions.make(name, rng, fps=max(self.fps, 30.0), duration=duration + 1.0, speed=speed,
                         betas=betas, heading=heading, start=(0.0, 0.0))
        mid = m.trans[len(m.trans) // 2, :2]
        trans = m.trans.copy()
        trans[:, :2] += centre - mid
        trans = on_ground(self.scene, trans, pelvis_rest(self.body, betas))
        return Motion(pose=m.pose, trans=trans, betas=np.asarray(betas, float), fps=m.fps, name=name), name

    def _subject_position(self, rng: np.random.Generator) -> np.ndarray:
        if self.config.distance is None:
            return self.scene.sample_subject_position(rng)[:2]
        self.scene.step_to(0.0)
        r, o = self.scene.sensor_pose(self.mount)
        yaw = float(np.arctan2(r[1, 0], r[0, 0]))
        for _ in range(100):
            d = rng.uniform(*self.config.distance)
            a = yaw + rng.uniform(-np.radians(40), np.radians(40))
            p = o[:2] + d * np.array([np.cos(a), np.sin(a)])
            if np.isfinite(self.scene.ground_height(p[:1], p[1:]))[0]:
                return p
        raise ValueError(f"distance {self.config.distance}: found no ground at that distance in front of {self.mount}")

    def _prepare(self, index: int):
        """Sequence ``index``'s capture (people planned), its per-frame generators and info."""
        from simlidar.capture import Capture
        from simlidar.dataset import SequenceInfo
        from simlidar.scenario import Actor, passersby, subject_betas

        cfg = self.config
        seed = sequence_seed(cfg.seed, index)
        rng = np.random.default_rng(seed)
        duration = cfg.frames / self.fps
        betas = subject_betas(rng)
        t = time.perf_counter()
        subject, action = self._subject_motion(rng, betas, duration)
        others, other_betas = passersby(self.scene, rng, duration + 1.0, cfg.occluders)
        self.timing["planning"] += time.perf_counter() - t
        actors = [Actor(subject, 1)] + others
        cap = Capture(self.scene, self.sensor, self.body, actors, betas=np.stack([betas] + other_betas),
                      effects=self._effects(seed), mount=self.mount, start_time=0.25, threads=self.threads)
        info = SequenceInfo(index, self.scene.name, self.sensor.name, action, self.fps, seed)
        return cap, rng.spawn(cfg.frames), info

    def sweep(self, index: int, frame: int):
        """The whole labelled sweep (a capture.Scan) of one frame of sequence ``index``.

        The people, motions and sensor pose are those of the stored sequence; the noise draws of
        rays outside the subject's region are new (a stored file holds only that region).
        """
        if not 0 <= frame < self.config.frames:
            raise ValueError(f"frame is {frame}, expected 0..{self.config.frames - 1}")
        cap, frame_rngs, _ = self._prepare(index)
        return cap.capture(frame, frame_rngs[frame], roi_only=False, start=cap.start_time + frame / self.fps)

    def sequence(self, index: int, progress=None):
        """Frames (dict of (T, ...) arrays), the SequenceInfo and (optionally) the scans.

        Made with one torch thread, as a worker process makes it, so that the output does not
        depend on where the sequence was made (torch's reductions round by thread count)."""
        with torch_threads(1):
            return self._sequence(index, progress)

    def _sequence(self, index: int, progress):
        from simlidar.crop import subject_crop

        cfg = self.config
        cap, frame_rngs, info = self._prepare(index)
        rows, scans = [], []
        for f in range(cfg.frames):
            scan = cap.capture(f, frame_rngs[f], roi_only=not cfg.full_scans, roi_actors=[0], truth_actors=[0],
                               start=cap.start_time + f / self.fps)
            t = time.perf_counter()
            truth = scan.people[0]
            crop = subject_crop(scan.points, scan.instance, scan.part, truth.box, 1, cfg.points,
                                cfg.sampling, frame_rngs[f], label_offset=scan.label_offset)
            rows.append(dict(pose=truth.pose.reshape(72), shape=truth.betas, trans=truth.trans,
                             full_joints=truth.joints - truth.trans, point_clouds=crop.points,
                             points_num=crop.points_num, crop_points_num=crop.points_num,
                             body_label=crop.body_label, body_part=crop.body_part,
                             visible_share=truth.visible_share, joint_visibility=truth.part_visibility,
                             sensor_rotation=scan.sensor_rotation, sensor_origin=scan.sensor_origin,
                             timestamp=scan.timestamp - cap.start_time, frame_index=f, sequence_index=index))
            if cfg.full_scans:
                scans.append(scan)
            self.timing["crop"] += time.perf_counter() - t
            if progress is not None:
                progress(1)
        for k, v in cap.timing.items():
            self.timing[k] += v
        from simlidar.dataset import stack_frames
        return stack_frames(rows), info, (scans if cfg.full_scans else None)


# ----------------------------------------------------------------------------- the command

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m simlidar.generate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="YAML file holding any of the options below (flags override it)")
    ap.add_argument("--scene", help="street, lab, crowd, slope, or an MJCF file (default street)")
    ap.add_argument("--sequences", type=int, help="number of sequences (default 8)")
    ap.add_argument("--frames", type=int, help="frames per sequence (default 48)")
    ap.add_argument("--fps", type=float, help="frames per second (default: the sensor's rate)")
    ap.add_argument("--sensor", help="catalog name or YAML file (default ouster-os1-128)")
    ap.add_argument("--sensor-mode", help="the sensor's mode, e.g. 2048x10")
    ap.add_argument("--mount", help="lidar_* site of the scene to mount the sensor on")
    ap.add_argument("--motions", help="actions with optional weights, e.g. walk:3,run,mix:0.5")
    ap.add_argument("--speed", help="locomotion speed range LO,HI in m/s")
    ap.add_argument("--distance", help="subject distance range LO,HI in metres from the sensor")
    ap.add_argument("--occluders", type=float, help="share of the scene's pedestrian paths walked (0..1)")
    ap.add_argument("--noise", choices=NOISE_LEVELS, help="sensor effects preset (default realistic)")
    ap.add_argument("--distortion", type=int, help="sectors per sweep for motion distortion (1 = frozen)")
    ap.add_argument("--points", type=int, help="points per subject crop (default 512)")
    ap.add_argument("--sampling", choices=("fps", "random"), help="crop resampling (default fps)")
    ap.add_argument("--seed", type=int, help="run seed (default 0)")
    ap.add_argument("--full-scans", action="store_true", default=None, help="also store whole labelled sweeps")
    ap.add_argument("--smpl", help="licensed SMPL model file or folder (default: the built-in body)")
    ap.add_argument("--workers", type=int, help="processes generating sequences in parallel (default 1)")
    ap.add_argument("--shard", help="K/N: make only the sequences with index %% N == K (default 0/1); "
                    "the output is then shard-K-of-N.h5")
    ap.add_argument("--cluster", help="dask, or dask:ADDRESS: sequences as tasks of a Dask cluster (simlidar.cluster)")
    ap.add_argument("--out", help="output folder (default data/<scene>)")
    ap.add_argument("--overwrite", action="store_true", default=None, help="replace an existing output file")
    ap.add_argument("--resume", action="store_true", default=None, help="continue an interrupted run")
    ap.add_argument("--quiet", action="store_true", default=None, help="no progress bar")
    return ap


# Options of the run rather than of the data: not part of the config hash, allowed in --config.
RUN_OPTIONS = {"workers": 1, "shard": "0/1", "out": None, "overwrite": False, "resume": False, "quiet": False}


def build_job(args) -> tuple[GenerateConfig, dict]:
    """The GenerateConfig and the run options (``RUN_OPTIONS`` keys) from the flags and the
    ``--config`` YAML file; a flag given on the command line wins over the file."""
    data = {}
    if args.config:
        import yaml
        try:
            with open(args.config) as fh:
                data = yaml.safe_load(fh) or {}
        except (OSError, yaml.YAMLError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"config file {args.config}: {first}") from None
        if not isinstance(data, dict):
            raise ValueError(f"config file {args.config}: expected a mapping of options")
    source = args.config or "options"
    run = dict(RUN_OPTIONS)
    for key in RUN_OPTIONS:
        if key in data:
            value = data.pop(key)
            kind = int if key == "workers" else bool if isinstance(RUN_OPTIONS[key], bool) else str
            run[key] = _coerce(key, value, kind, source)
        if getattr(args, key) is not None:
            run[key] = getattr(args, key)
    if not isinstance(run["workers"], int) or run["workers"] < 1:
        raise ValueError(f"workers is {run['workers']}, expected a whole number >= 1")
    if run["resume"] and run["overwrite"]:
        raise ValueError("resume and overwrite were both given: expected --resume to continue the unfinished "
                         "run or --overwrite to start it again, not both")
    flags = {k: getattr(args, k) for k in ("scene", "sequences", "frames", "fps", "sensor", "sensor_mode", "mount",
                                           "occluders", "noise", "distortion", "points", "sampling", "seed",
                                           "full_scans", "smpl")}
    data.update({k: v for k, v in flags.items() if v is not None})
    if args.motions is not None:
        data["motions"] = parse_motions(args.motions)
    if args.speed is not None:
        data["speed"] = parse_range(args.speed, "speed")
    if args.distance is not None:
        data["distance"] = parse_range(args.distance, "distance")
    return config_from_mapping(data, source), run


def build_config(args) -> GenerateConfig:
    return build_job(args)[0]


def _rays_per_sweep(sensor) -> int:
    if sensor.scan == "spinning":
        return max(1, len(sensor.elevations) * sensor.columns)
    return max(1, int(sensor.points_per_second / sensor.frame_rate))


def memory_limit() -> int:
    """Bytes a run may plan to hold at once: half this machine's memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def check_memory(gen: "Generator", workers: int) -> None:
    """Refuse a run whose sequences would not fit in memory, before anything is written."""
    need = gen.memory_per_sequence() * max(1, workers)
    limit = memory_limit()
    if need > limit:
        raise ValueError(f"frames {gen.config.frames} x points {gen.config.points}"
                         f"{' with full scans' if gen.config.full_scans else ''} x workers {workers} "
                         f"needs about {need / 2**30:.1f} GiB at once, over the limit of {limit / 2**30:.1f} GiB "
                         "(half this machine's memory): expected fewer frames, points or workers")


def _worker(payload):
    config, index, threads = payload
    gen = _worker_generator(config, threads)
    frames, info, scans = gen.sequence(index)
    return index, frames, info, scans, dict(gen.timing)


_WORKER_GEN = {}


def _init_worker(parent_pid=None):
    """Pool initializer, run once in each worker process (whose global state it is)."""
    from simlidar.generate.signals import worker_signals
    worker_signals(parent_pid)
    torch = sys.modules.get("torch")  # the simulator needs none: set only if the parent loaded it
    if torch is not None:
        torch.set_num_threads(1)  # one process per core: torch's own threads would only contend


def _worker_generator(config, threads):
    key = json.dumps(config.to_dict(), sort_keys=True)
    if key not in _WORKER_GEN:
        _WORKER_GEN.clear()
        _WORKER_GEN[key] = Generator(config, threads=threads)
    gen = _WORKER_GEN[key]
    gen.threads = threads  # a forked worker inherits the parent's generator, made for all cores
    gen.timing = {k: 0.0 for k in gen.timing}
    return gen


def _start_method() -> str:
    """"fork" where a forked worker is known to be sound, else "spawn".

    A worker casts and poses in its one thread (``_worker``'s threads = 1, torch at 1), so it
    never calls on the thread pools the parent may hold: libgomp's (torch; a child that
    enters an OpenMP region with 2 threads hangs, one thread never enters one), TBB's
    (Embree's builds; the child's own thread does the work, same hits) and a
    ThreadPoolExecutor of the caster's (used only with threads > 1; its threads are idle while
    this, the main thread, runs, and a forked child starts with none: ``casting._POOLS``). What fork cannot make sound is another Python thread holding
    a lock at the fork (a progress bar's monitor, a caller's thread): then spawn. Linux only:
    macOS forbids fork after its frameworks start threads.
    """
    import multiprocessing as mp
    import threading

    from simlidar.raycast.casting import POOL_THREAD_PREFIX

    others = [t for t in threading.enumerate() if t is not threading.main_thread()]
    if (sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()
            and threading.current_thread() is threading.main_thread()
            and all(t.name.startswith(POOL_THREAD_PREFIX) for t in others)):
        return "fork"
    return "spawn"


def _worker_pool(gen: "Generator", workers: int):
    """A pool of ``workers`` processes making ``gen``'s sequences (``_worker`` payloads).

    Forked workers start with ``gen`` loaded (torch imported, scene and body built): a spawned
    one spends about 2.4 s of CPU on that before its first frame, half the default job's
    frames' worth per worker (design notes, "The generator's speed")."""
    import multiprocessing as mp
    import warnings

    method = _start_method()
    if method == "fork":
        _WORKER_GEN.clear()
        _WORKER_GEN[json.dumps(gen.config.to_dict(), sort_keys=True)] = gen
    try:
        with warnings.catch_warnings():
            # Python 3.12+ warns at any fork of a process holding native threads; the pools it
            # means are the idle ones named in _start_method, which the workers never use.
            warnings.filterwarnings("ignore", category=DeprecationWarning, message=".*fork.*")
            return mp.get_context(method).Pool(workers, initializer=_init_worker, initargs=(os.getpid(),))
    finally:
        _WORKER_GEN.clear()  # the children hold their copy; the parent keeps no reference


def _make_folder(folder: Path) -> list[Path]:
    """mkdir -p ``folder``; returns the folders it created, innermost first."""
    made, p = [], folder
    while not p.exists() and p != p.parent:
        made.append(p)
        p = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the output folder {folder}: {exc.strerror}") from None
    return made


def _remove_if_empty(folders: list[Path]) -> None:
    """Undo ``_make_folder`` after a failure, for the folders nothing was written into."""
    for p in folders:
        try:
            p.rmdir()
        except OSError:
            return


def run(config: GenerateConfig, out_dir: Path, shard=(0, 1), workers: int = 1, overwrite: bool = False,
        resume: bool = False, quiet: bool = False, cluster=None) -> dict:
    """Generate the shard's sequences into ``out_dir``; returns the summary.

    Everything is checked before the output folder is made (scene, sensor, mount, distance,
    body, memory); a second run on the same output file refuses while this one holds its lock.
    A full disk raises DiskFullError (the finished parts stay for ``resume``).

    cluster : None, or a ``simlidar.cluster.Cluster`` that makes the sequences as its tasks.
    """
    from simlidar.dataset import default_path
    from simlidar.lockfile import OutputLock

    if resume and overwrite:
        raise ValueError("resume and overwrite were both given: expected one of them")
    gen = Generator(config)
    check_memory(gen, workers)
    out_dir = Path(out_dir)
    created = _make_folder(out_dir)
    try:
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise ValueError(f"the output folder {out_dir} is not writable")
        path = default_path(out_dir, shard)
        with OutputLock(path):
            return _run_locked(gen, path, shard, workers, overwrite, resume, quiet, cluster)
    except BaseException:
        _remove_if_empty(created)
        raise


def _run_locked(gen: "Generator", path: Path, shard, workers, overwrite, resume, quiet, cluster=None) -> dict:
    """The body of ``run``, under the output's lock."""
    from tqdm import tqdm

    from simlidar.dataset import DatasetWriter, open_dataset, shard_indices

    config = gen.config
    t_start = time.perf_counter()
    writer = DatasetWriter(path, config=dict(config.to_dict(), shard=f"{shard[0]}/{shard[1]}"), seed=config.seed,
                           points=config.points, shard=shard, full_scans=config.full_scans,
                           generator_version=GENERATOR_VERSION, overwrite=overwrite, resume=resume)
    todo = [k for k in shard_indices(config.sequences, shard) if k not in writer.done]
    resumed = len(writer.done)
    total_frames = len(todo) * config.frames
    timing = {"planning": 0.0, "posing": 0.0, "building": 0.0, "casting": 0.0, "effects": 0.0, "crop": 0.0,
              "writing": 0.0}
    with contextlib.ExitStack() as stack:
        made = None  # (index, frames, info, scans, timing) of sequences made elsewhere
        if cluster is not None:
            made = cluster.map_sequences(_worker, config, todo)
        elif workers > 1 and len(todo) > 1:
            # before the progress bar, whose monitor thread would rule out forking the workers
            pool = stack.enter_context(_worker_pool(gen, workers))
            made = pool.imap(_worker, [(config, k, 1) for k in todo])
        bar = stack.enter_context(tqdm(total=total_frames, unit="frame", disable=quiet or not todo,
                                       desc=f"{config.scene} {len(todo)} seq", file=sys.stderr,
                                       dynamic_ncols=True))
        if made is not None:
            for index, frames, info, scans, t in made:
                t0 = time.perf_counter()
                writer.write_sequence(info, frames, scans)
                timing["writing"] += time.perf_counter() - t0
                for k_, v in t.items():
                    timing[k_] += v
                bar.update(config.frames)
        else:
            for k in todo:
                frames, info, scans = gen.sequence(k, progress=bar.update)
                t0 = time.perf_counter()
                writer.write_sequence(info, frames, scans)
                timing["writing"] += time.perf_counter() - t0
            for k_, v in gen.timing.items():
                timing[k_] += v
    t0 = time.perf_counter()
    final = writer.finalize(expected=shard_indices(config.sequences, shard))
    timing["writing"] += time.perf_counter() - t0
    elapsed = time.perf_counter() - t_start
    with open_dataset(final) as ds:
        s = ds.summary()
    made = total_frames
    fps = float(gen.fps)
    summary = dict(path=str(final), sequences=s.get("sequences"), frames=s.get("frames"),
                   mean_points=s.get("points_num_mean"), hidden_frames=s.get("hidden_frames"),
                   mean_visible_share=s.get("visible_share_mean"), seconds=elapsed, made_frames=made,
                   frames_per_second=made / elapsed if elapsed > 0 else float("nan"),
                   realtime_factor=(made / elapsed) / fps if elapsed > 0 and made else float("nan"),
                   resumed=resumed, timing=timing)
    return summary


def _frame_rate(config: GenerateConfig) -> float:
    """Frames per second of the data: the option, else the sensor's rate (the real-time yardstick)."""
    if config.fps:
        return float(config.fps)
    from simlidar.sensors import get_sensor, load_sensor
    sensor = load_sensor(config.sensor) if os.path.isfile(config.sensor) else get_sensor(config.sensor, config.sensor_mode)
    return float(sensor.frame_rate)


def main(argv=None) -> int:
    from simlidar.generate.signals import Terminated, sigterm_as_interrupt

    args = _parser().parse_args(argv)
    try:
        from simlidar.dataset import parse_shard
        config, job = build_job(args)
        shard = parse_shard(job["shard"])
        out = Path(job["out"]) if job["out"] else Path("data") / Path(config.scene).stem
        with sigterm_as_interrupt():
            if args.cluster:
                from simlidar.cluster import Cluster
                with Cluster(args.cluster, job["workers"]) as cluster:
                    summary = run(config, out, shard, job["workers"], job["overwrite"], job["resume"],
                                  job["quiet"], cluster)
            else:
                summary = run(config, out, shard, job["workers"], job["overwrite"], job["resume"], job["quiet"])
    except (ValueError, OSError) as exc:
        print(f"simlidar.generate: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("simlidar.generate: terminated (SIGTERM); run again with --resume to continue", file=sys.stderr)
        return 128 + 15
    except KeyboardInterrupt:
        print("simlidar.generate: interrupted; run again with --resume to continue", file=sys.stderr)
        return 130
    t = summary["timing"]
    total = sum(t.values()) or 1.0
    print(f"wrote {summary['path']}")
    print(f"  sequences {summary['sequences']}, frames {summary['frames']}, "
          f"points per frame {summary['mean_points']:.0f} (hidden frames {summary['hidden_frames']}), "
          f"visible share of the body {summary['mean_visible_share']:.2f}")
    if not summary["made_frames"]:
        print(f"  nothing was left to generate: all {summary['resumed']} sequences were written by the earlier "
              f"run; assembled them in {summary['seconds']:.1f} s")
        return 0
    print(f"  {summary['seconds']:.1f} s, {summary['frames_per_second']:.1f} frames/s, "
          f"{summary['realtime_factor']:.1f}x real time" + (f" ({summary['resumed']} sequences resumed)" if summary['resumed'] else ""))
    print("  time: " + ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in t.items()))
    return 0
