"""Look at a generated sequence in 3-D over time with Rerun: ``python -m simlidar.view DIR``.

    python -m simlidar.view data/street --sequence 0              # spawn the Rerun viewer
    python -m simlidar.view data/street --sequence 0 --save seq0.rrd   # write a recording
    python -m simlidar.view data/street --sequence 0 --web        # serve the web viewer

One recording of one sequence, on two timelines: ``frame`` (the frame number) and ``time``
(seconds since the sequence start, the dataset's ``timestamp``). Everything sits in the world
frame (z up); the sensor's pose moves the ``world/sensor`` frame, under which all of the
dataset's sensor-frame data is logged unchanged. Entities:

==================================  =========================================================
``world/scene``                     the static scene's triangles, by semantic class (static)
``world/scene/<body>``              a moving body of the scene (the driving car), posed per frame
``world/sensor``                    the sensor's pose (``sensor_rotation``, ``sensor_origin``)
``world/sensor/frustum``            the beam pattern's field of view, out to 20 m (static)
``world/sensor/sweep``              the whole sweep, by semantic class
``world/sensor/crop``               the stored subject crop, by SMPL body part (24: off the body)
``world/sensor/truth/skeleton``     the subject's ground-truth joints and bones
``world/sensor/truth/mesh``         the subject's ground-truth mesh
``world/sensor/people/<k>``         the other people (instance k): skeleton and box
==================================  =========================================================

A dataset written without ``--full-scans`` holds no sweep, no other people and no car: they are
re-simulated from the configuration and seed the file records (``Generator.sweep``, about a
second a frame for the default sensor; same scene, people, motions and sensor, fresh noise
outside the subject's region). ``--stored-only`` skips that and shows what the file holds.

``bmlicap.infer --save-rrd`` logs a model's predictions into the same layout
(``world/sensor/prediction/...``, see ``bmlicap.view``), so truth and prediction sit side by
side. Needs the optional ``viewer`` extra (``pip install -e ".[viewer]"``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from simlidar.labels import Semantic
from simlidar.skeleton import NUM_JOINTS, PARENTS

SENSOR = "world/sensor"
FRUSTUM_RANGE = 20.0  # metres the drawn field of view reaches: the scale of a street scene
OFF_BODY = NUM_JOINTS  # class id of crop points that are not on the subject (body_part -1)
BONES = np.array([(j, p) for j, p in enumerate(PARENTS) if p >= 0])
TRUTH_COLOUR = (30, 30, 30)
OTHER_PEOPLE_COLOUR = (120, 120, 120)


def require_rerun():
    """The ``rerun`` module, or a ValueError saying how to install it."""
    try:
        import rerun as rr
    except ImportError:
        raise ValueError("the viewer needs rerun-sdk: pip install -e \".[viewer]\"") from None
    return rr


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4))


def semantic_classes() -> list[tuple[int, str, tuple[int, int, int]]]:
    """(class id, name, RGB) for every Semantic class: the preview's colours."""
    from simlidar.preview import SEMANTIC_COLOURS
    return [(int(s), s.name.lower(), _rgb(SEMANTIC_COLOURS[s])) for s in Semantic]


def part_classes() -> list[tuple[int, str, tuple[int, int, int]]]:
    """(class id, name, RGB) for the 24 SMPL parts (matplotlib's tab20, as the preview) and OFF_BODY."""
    from matplotlib import colormaps

    from simlidar.skeleton import JOINT_NAMES
    cmap = colormaps["tab20"]
    out = [(j, JOINT_NAMES[j], tuple(int(255 * c) for c in cmap(j / 23.0)[:3])) for j in range(NUM_JOINTS)]
    return out + [(OFF_BODY, "not the subject", (160, 160, 160))]


def _annotation(rr, classes):
    return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=name, color=rgb) for i, name, rgb in classes])


def frustum_lines(directions: np.ndarray, reach: float = FRUSTUM_RANGE) -> list[np.ndarray]:
    """Line strips (each (K, 3), sensor frame, metres) outlining a beam pattern's field of view.

    directions : (R, 3) unit ray directions of one frame's pattern. The outline is the top and
    bottom elevation at ``reach`` metres (full circles for a 360-degree sensor, arcs otherwise)
    and the edges from the origin to the corners (for 360 degrees: eight spokes).
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    elev = np.arcsin(np.clip(d[:, 2], -1, 1))
    az = np.arctan2(d[:, 1], d[:, 0])
    lo_e, hi_e = float(elev.min()), float(elev.max())
    # The widest gap between sorted azimuths says whether the pattern wraps all the way round.
    s = np.sort(az)
    gaps = np.diff(np.r_[s, s[0] + 2 * np.pi])
    k = int(np.argmax(gaps))
    full = gaps[k] < np.radians(10)
    a0, a1 = (-np.pi, np.pi) if full else (float(s[(k + 1) % len(s)]), float(s[k]))
    if a1 < a0:
        a1 += 2 * np.pi
    arc = np.linspace(a0, a1, 73)

    def ray(a, e):
        return reach * np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.broadcast_to(np.sin(e), np.shape(a))], -1)

    strips = [ray(arc, lo_e), ray(arc, hi_e)]
    corners = np.linspace(a0, a1, 9)[:-1] if full else np.array([a0, a1])
    for a in corners:
        for e in (lo_e, hi_e):
            strips.append(np.stack([np.zeros(3), ray(a, e)]))
    return strips


def bone_strips(joints: np.ndarray) -> np.ndarray:
    """(23, 2, 3) line segments, one per bone, of (24, 3) joints."""
    j = np.asarray(joints, np.float32)
    return np.stack([j[BONES[:, 0]], j[BONES[:, 1]]], axis=1)


def log_skeleton(rec, path: str, joints: np.ndarray, colour=TRUTH_COLOUR, radius: float = 0.02) -> None:
    """Log (24, 3) joints at ``path`` (points) and their bones at ``path/bones``."""
    rr = require_rerun()
    rec.log(path, rr.Points3D(np.asarray(joints, np.float32), colors=colour, radii=radius * 1.5))
    rec.log(f"{path}/bones", rr.LineStrips3D(bone_strips(joints), colors=colour, radii=radius))


def log_body_mesh(rec, path: str, vertices: np.ndarray, faces: np.ndarray, colour) -> None:
    rr = require_rerun()
    rec.log(path, rr.Mesh3D(vertex_positions=np.asarray(vertices, np.float32),
                            triangle_indices=np.asarray(faces, np.uint32), albedo_factor=colour))


def log_static(rec, *, scene=None, directions: np.ndarray | None = None) -> None:
    """Static parts: z up, the class colours, the scene's triangles and bodies, the frustum.

    scene : a simlidar.scene.Scene or None; directions : (R, 3) beam directions or None.
    """
    rr = require_rerun()
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world", _annotation(rr, semantic_classes()), static=True)
    rec.log(f"{SENSOR}/crop", _annotation(rr, part_classes()), static=True)
    if scene is not None:
        m = scene.static_mesh
        # Unshared vertices, so every triangle takes its own class colour.
        tri = m.vertices[m.faces].reshape(-1, 3).astype(np.float32)
        rec.log("world/scene", rr.Mesh3D(vertex_positions=tri, triangle_indices=np.arange(len(tri), dtype=np.uint32).reshape(-1, 3),
                                         class_ids=np.repeat(m.semantic, 3).astype(np.uint16)), static=True)
        for name, bm in scene.body_meshes.items():
            tri = bm.vertices[bm.faces].reshape(-1, 3).astype(np.float32)
            rec.log(f"world/scene/{name}", rr.Mesh3D(
                vertex_positions=tri, triangle_indices=np.arange(len(tri), dtype=np.uint32).reshape(-1, 3),
                class_ids=np.repeat(bm.semantic, 3).astype(np.uint16)), static=True)
    if directions is not None:
        rec.log(f"{SENSOR}/frustum", rr.LineStrips3D(frustum_lines(directions), colors=(40, 110, 200), radii=0.01),
                static=True)


def set_frame(rec, frame: int, seconds: float) -> None:
    """Put what follows on frame ``frame`` of the ``frame`` timeline and at ``seconds`` on ``time``."""
    rec.set_time("frame", sequence=int(frame))
    rec.set_time("time", duration=float(seconds))


def log_sensor_pose(rec, rotation: np.ndarray, origin: np.ndarray) -> None:
    """The sensor -> world pose: rotation (3, 3), origin (3,) metres."""
    rr = require_rerun()
    rec.log(SENSOR, rr.Transform3D(translation=np.asarray(origin, np.float32),
                                   mat3x3=np.asarray(rotation, np.float32)))


def log_sweep(rec, points: np.ndarray, semantic: np.ndarray) -> None:
    """A whole sweep: (M, 3) sensor-frame points, (M,) Semantic classes."""
    rr = require_rerun()
    rec.log(f"{SENSOR}/sweep", rr.Points3D(np.asarray(points, np.float32), class_ids=np.asarray(semantic, np.uint16),
                                           radii=0.025))


def log_crop(rec, points: np.ndarray, body_part: np.ndarray, points_num: int) -> None:
    """The stored crop: (P, 3) points, (P,) body part (-1 off the body); hidden frames clear it."""
    rr = require_rerun()
    if int(points_num) == 0:
        rec.log(f"{SENSOR}/crop", rr.Points3D(np.zeros((0, 3), np.float32)))
        return
    part = np.where(np.asarray(body_part) < 0, OFF_BODY, body_part).astype(np.uint16)
    rec.log(f"{SENSOR}/crop", rr.Points3D(np.asarray(points, np.float32), class_ids=part, radii=0.012))


def log_people(rec, people, skip_instance: int = 1) -> None:
    """Other people (simlidar.capture.PersonTruth, sensor frame): skeleton and box each."""
    rr = require_rerun()
    for p in people:
        if p.instance == skip_instance:
            continue
        path = f"{SENSOR}/people/{p.instance}"
        log_skeleton(rec, path, p.joints, OTHER_PEOPLE_COLOUR, 0.015)
        box = np.asarray(p.box, np.float32)
        rec.log(f"{path}/box", rr.Boxes3D(centers=box.mean(0), half_sizes=(box[1] - box[0]) / 2,
                                          colors=OTHER_PEOPLE_COLOUR))


def log_bodies(rec, scene) -> None:
    """The scene's moving bodies at the scene's current time (world frame)."""
    rr = require_rerun()
    for name in scene.body_meshes:
        r, t = scene.body_pose(name)
        rec.log(f"world/scene/{name}", rr.Transform3D(translation=t.astype(np.float32), mat3x3=r.astype(np.float32)))


def blueprint(target: np.ndarray, sensor_origin: np.ndarray):
    """A 3-D view whose eye stands above the sensor, a little towards ``target`` (world, m), looking
    at it: behind the sensor there is often a wall (the street's facades)."""
    import rerun.blueprint as rrb
    target = np.asarray(target, np.float64)
    o = np.asarray(sensor_origin, np.float64)
    eye = o + 0.3 * (target - o) + np.array([0.0, 0.0, 4.0])
    return rrb.Blueprint(rrb.Spatial3DView(origin="world", name="world", eye_controls=rrb.EyeControls3D(
        position=eye, look_target=target, eye_up=(0.0, 0.0, 1.0))), collapse_panels=True)


def _dataset_file(path) -> Path:
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.h5"))
        if not files:
            raise ValueError(f"{p} holds no dataset (.h5) file")
        return files[0]
    if not p.is_file():
        raise ValueError(f"{p}: no such file or folder")
    return p


def record(rec, path, sequence: int = 0, resimulate: bool = True, progress=None) -> dict:
    """Log sequence position ``sequence`` of a dataset file (or folder) into recording ``rec``.

    resimulate : re-simulate each frame's people and car (and its sweep, where the file stores
        none) from the file's configuration; else only what the file holds is shown
    Returns a summary: file, sequence index, frames, whether sweeps were shown and how.
    """
    from simlidar.body import load_body
    from simlidar.dataset import open_dataset

    p = _dataset_file(path)
    with open_dataset(p) as ds:
        if not 0 <= sequence < len(ds.sequences):
            raise ValueError(f"sequence is {sequence}, expected 0..{len(ds.sequences) - 1} for {p}")
        info = ds.sequences[sequence]
        seq = ds.sequence(sequence)
        gen = None
        if resimulate:
            from simlidar.generate import Generator, config_from_mapping
            cfg = {k: v for k, v in ds.config.items() if k != "shard"}
            gen = Generator(config_from_mapping(cfg, f"{p}'s configuration"))
        body = gen.body if gen is not None else load_body(ds.config.get("smpl"))
        log_static(rec, scene=gen.scene if gen else None, directions=gen.sensor.pattern(0).directions if gen else None)
        rec.send_property("dataset", require_rerun().AnyValues(file=str(p), sequence_index=int(info.index),
                                                             scene=info.scene, sensor=info.sensor, motion=info.motion,
                                                             fps=float(info.fps), seed=int(info.seed)))
        pose = seq["pose"].reshape(-1, NUM_JOINTS, 3)
        verts, _ = body.forward(pose, seq["shape"], seq["trans"])
        verts = np.asarray(verts)
        mid = info.length // 2
        centre = seq["sensor_rotation"][mid] @ (seq["full_joints"][mid] + seq["trans"][mid]).mean(0) + seq["sensor_origin"][mid]
        rec.send_blueprint(blueprint(centre, seq["sensor_origin"][mid]))
        sweeps = "stored" if ds.has_full_scans else ("re-simulated" if gen is not None else "none")
        for f in range(info.length):
            row = info.start + f
            set_frame(rec, f, float(seq["timestamp"][f]))
            log_sensor_pose(rec, seq["sensor_rotation"][f], seq["sensor_origin"][f])
            log_crop(rec, seq["point_clouds"][f], seq["body_part"][f], seq["points_num"][f])
            joints = seq["full_joints"][f] + seq["trans"][f]
            log_skeleton(rec, f"{SENSOR}/truth/skeleton", joints)
            log_body_mesh(rec, f"{SENSOR}/truth/mesh", verts[f], body.faces, (90, 160, 90, 110))
            if ds.has_full_scans:
                s = ds.full_scan(row)
                log_sweep(rec, s["points"], s["semantic"])
            if gen is not None:
                # The people and the car are in no file: re-simulated even beside a stored sweep.
                scan = gen.sweep(info.index, f)
                if not ds.has_full_scans:
                    log_sweep(rec, scan.points, scan.semantic)
                log_people(rec, scan.people)
                gen.scene.step_to(scan.timestamp)
                log_bodies(rec, gen.scene)
            if progress is not None:
                progress(1)
    return dict(file=str(p), sequence=int(info.index), frames=int(info.length), sweeps=sweeps)


def read_recording(path, entities=("/**",), index: str | None = "frame"):
    """Read a saved ``.rrd`` back with Rerun's own query API.

    Returns (entity paths (sorted list of str), a pandas DataFrame of the rows of ``entities``
    on timeline ``index``, one row per distinct index value; None reads only static data).
    """
    rr = require_rerun()
    with rr.server.Server(host="127.0.0.1", datasets={"recording": [str(Path(path).resolve())]}) as server:
        ds = server.client().get_dataset("recording")
        paths = sorted(ds.schema().entity_paths())
        df = ds.filter_contents(list(entities)).reader(index=index).to_pandas()
    return paths, df


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m simlidar.view", description=__doc__.split("\n\n")[0])
    ap.add_argument("path", help="a dataset file, or a folder holding one")
    ap.add_argument("--sequence", type=int, default=0, help="position of the sequence in the file")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file instead of spawning a viewer")
    out.add_argument("--web", action="store_true", help="serve Rerun's web viewer (Ctrl-C ends it)")
    ap.add_argument("--web-port", type=int, default=9090, help="port of the web viewer (with --web)")
    ap.add_argument("--grpc-port", type=int, default=9876, help="port the web viewer reads the data from (with --web)")
    ap.add_argument("--stored-only", action="store_true",
                    help="do not re-simulate sweeps, people and car missing from the file")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        rr = require_rerun()
        p = _dataset_file(args.path)
        if args.save and Path(args.save).suffix.lower() != ".rrd":
            raise ValueError(f"--save {args.save}: expected a file ending in .rrd")
        for name in ("web_port", "grpc_port"):
            if not 0 < getattr(args, name) < 65536:
                raise ValueError(f"--{name.replace('_', '-')} is {getattr(args, name)}, expected a port 1..65535")
        from simlidar.dataset import open_dataset
        with open_dataset(p) as ds:
            if not 0 <= args.sequence < len(ds.sequences):
                raise ValueError(f"sequence is {args.sequence}, expected 0..{len(ds.sequences) - 1} for {p}")
            frames = ds.sequences[args.sequence].length
        rec = rr.RecordingStream("simlidar-view", recording_id=f"{p.stem}-sequence-{args.sequence}")
        from tqdm import tqdm
        bar = tqdm(total=frames, unit="frame", disable=args.quiet, file=sys.stderr, desc=f"{p.name} seq {args.sequence}")
        if args.save:
            from simlidar.atomic import atomic_path
            with atomic_path(args.save) as tmp:
                rec.save(tmp)
                summary = record(rec, p, args.sequence, not args.stored_only, bar.update)
                rec.flush()
                rec.disconnect()
            where = f"wrote {args.save} (open it with: rerun {args.save})"
        elif args.web:
            url = rec.serve_grpc(grpc_port=args.grpc_port)
            rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=url)
            summary = record(rec, p, args.sequence, not args.stored_only, bar.update)
            rec.flush()
            from urllib.parse import quote
            where = f"serving http://localhost:{args.web_port}/?url={quote(url, safe=':/')} (Ctrl-C to stop)"
        else:
            rec.spawn()
            summary = record(rec, p, args.sequence, not args.stored_only, bar.update)
            rec.flush()
            where = "sent to the Rerun viewer"
        bar.close()
    except (ValueError, OSError, KeyError) as exc:
        print(f"simlidar.view: {exc}", file=sys.stderr)
        return 2
    print(f"{summary['file']}: sequence {summary['sequence']}, {summary['frames']} frames, "
          f"sweeps {summary['sweeps']}; {where}", flush=True)
    if args.web:
        import time
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
