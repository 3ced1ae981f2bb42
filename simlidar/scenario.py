"""Scenarios: who is in the scene, what they look like, how they are placed, which effects apply.

The dataset generator (``simlidar.generate``) and the tracking env (``simlidar.envs``) both draw
their people here, so the two cannot drift apart again: body shapes (``subject_betas``,
``passerby_betas``), the passers-by on the scene's pedestrian paths (``passersby``), the effects
preset with an optional distortion override (``effects_config``), and the placement of a motion
planned on flat ground onto the scene (``transform_smpl``, ``on_ground``, ``Actor``). What each
application chooses on its own (the generator's distance and speed ranges, the env's search for
a clear heading) stays with it.

Placement. smplx poses a body as ``R_root (v - J0) + J0 + trans``, with ``J0`` the rest pelvis
of the body's shape (``Body.rest_joints(betas)[0]``, in the canonical y-up frame). So the pelvis
stands at ``trans + J0``, not at ``trans``: a rigid move turns the root about the pelvis
(``transform_smpl``), and the offset ``J0`` is 8 cm in world y for the built-in body and about
24 cm for SMPL's.

Ground rule. Motions are planned on flat ground at z = 0. ``on_ground`` raises each frame by the
scene's ground height under the pelvis, at the xy of ``trans + J0`` (joint 0 of the posed body),
so the pelvis keeps its planned height above the ground right under it on any terrain. (Until
generator 0.2.0 the generator read the ground under ``trans``, ``J0`` away from the pelvis; on a
slope of gradient g that put the body g * |J0_xy| too high or too low.)

Randomness comes only from the numpy Generator passed in; the order of the draws is part of
what makes a seeded dataset or episode reproducible, so it is kept as it was.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from simlidar import rotations as rot
from simlidar.effects import EFFECTS_PRESETS
from simlidar.motions.record import Motion, sample_many

if TYPE_CHECKING:
    from simlidar.body import Body
    from simlidar.effects import EffectsConfig
    from simlidar.scene import Path, Scene

__all__ = ["EFFECTS_PRESETS", "Actor", "world_smpl_many", "transform_smpl", "facing_yaw", "pelvis_rest",
           "on_ground", "subject_betas", "passerby_betas", "passersby", "effects_config"]

# Body shapes: standard-normal betas clipped, the higher components shrunk, so a draw stays a
# plausible adult; the subject spans a wider range than the passers-by around it.
_SUBJECT_BETAS = (2.5, 0.6)   # (clip, scale of betas 2..9)
_PASSERBY_BETAS = (2.0, 0.5)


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


def pelvis_rest(body: "Body", betas) -> np.ndarray:
    """(3,) float64 J0, the rest pelvis of shape ``betas`` (10,) in the canonical frame, metres."""
    return body.rest_joints(np.asarray(betas, np.float32))[0].astype(np.float64)


def on_ground(scene: "Scene", trans, pelvis_rest) -> np.ndarray:
    """``trans`` (N, 3) planned on flat ground (z = 0) raised onto the scene's ground.

    Each frame is raised by the ground height under its pelvis, at the xy of
    ``trans + pelvis_rest`` (the posed body's joint 0); where no ground lies below, it stays
    as planned. Returns a new (N, 3) float64 array.
    """
    trans = np.array(trans, dtype=np.float64)
    pelvis = trans + np.asarray(pelvis_rest, np.float64)
    ground = scene.ground_height(pelvis[:, 0], pelvis[:, 1])
    trans[:, 2] += np.nan_to_num(ground, nan=0.0)
    return trans


@dataclass(frozen=True, eq=False)
class Actor:
    """A person in the scene.

    motion : the person's motion in the z-up world (ground at z = 0), time 0 at ``start``
    instance : instance id (``simlidar.labels.person_instance``); the subject is 1
    path : when given, the motion is walked along this scene path instead: its drift is
        replaced by the path's position and its heading by the path's direction of travel
        (the gait's own sway and bounce stay)
    start : scene time (s) at which the motion's first frame plays
    path_offset : seconds added to the scene time when reading the path, so that people
        sharing a path are spread along it
    """

    motion: Motion
    instance: int
    path: "Path | None" = None
    start: float = 0.0
    path_offset: float = 0.0

    @functools.cached_property
    def _drift_and_facing(self) -> tuple[np.ndarray, float]:
        """The motion's mean horizontal velocity (3,) m/s and mean facing yaw, computed once."""
        m = self.motion
        drift = (m.trans[-1] - m.trans[0]) / max(m.duration, 1e-9)
        drift[2] = 0.0
        return drift, float(np.angle(np.exp(1j * facing_yaw(m.pose[:, 0])).mean()))

    def world_smpl(self, times, pelvis_rest) -> tuple[np.ndarray, np.ndarray]:
        """SMPL pose (N, 24, 3) and trans (N, 3) in the world at scene times (N,) s."""
        return world_smpl_many([self], [times], [pelvis_rest])[0]


def world_smpl_many(actors, times, pelvis_rests) -> list[tuple[np.ndarray, np.ndarray]]:
    """``Actor.world_smpl`` of several actors in one go: [(pose (N_k, 24, 3), trans (N_k, 3))]
    for actor k at its scene times ``times[k]`` (N_k,) s, with ``pelvis_rests[k]`` (3,).

    The motions are sampled in one batch (``sample_many``), and the walkers on paths share
    one ground query per ground function and one rotation conversion for all their rows (a
    capture poses five people several times a sweep, and each call's fixed cost was most of it). Each row is its own arithmetic, so every actor's
    result equals a call of its own bit for bit (tests/simlidar/test_capture.py).
    """
    out: list = [None] * len(actors)
    walk = []  # (k, pose, turn (N, 3, 3), pelvis offset (N, 3), path position (N, 3)) on paths
    times = [np.asarray(t, dtype=np.float64) for t in times]
    sampled = sample_many([a.motion for a in actors], [t - a.start for a, t in zip(actors, times)])
    for k, (a, t, pelvis_rest) in enumerate(zip(actors, times, pelvis_rests)):
        pose, trans = sampled[k]
        if a.path is None:
            out[k] = (pose, trans)
            continue
        m = a.motion
        p0 = m.trans[0] + pelvis_rest
        drift, yaw0 = a._drift_and_facing
        rel = trans + pelvis_rest - (p0 + np.outer(np.clip(t - a.start, 0, m.duration), drift))
        rel[:, 2] = trans[:, 2] + pelvis_rest[2]  # height of the pelvis above the ground
        tp = t + a.path_offset
        turn = rot.rot_z(a.path.heading(tp) - yaw0)  # (N, 3, 3)
        walk.append((k, pose, turn, rel, a.path.flat_position(tp)))
    if not walk:
        return out
    by_ground: dict = {}  # ground function -> walkers: the paths of one scene share their scene's
    for j, (k, *_) in enumerate(walk):
        if actors[k].path.ground is not None:
            by_ground.setdefault(actors[k].path.ground, []).append(j)
    for ground, js in by_ground.items():
        xy = np.concatenate([walk[j][4][:, :2] for j in js])
        z = np.split(ground(xy[:, 0], xy[:, 1]), np.cumsum([len(walk[j][4]) for j in js])[:-1])
        for j, z_j in zip(js, z):
            walk[j][4][:, 2] = z_j
    root = rot.axis_angle_to_matrix(np.concatenate([w[1][:, 0] for w in walk]))
    turned = rot.matrix_to_axis_angle(np.concatenate([w[2] for w in walk]) @ root)
    at = 0
    for k, pose, turn, rel, position in walk:
        n = len(pose)
        pelvis = position + np.einsum("nij,nj->ni", turn, rel)
        pose = pose.copy()
        pose[:, 0] = turned[at:at + n]
        at += n
        out[k] = (pose, pelvis - pelvis_rests[k])
    return out


# ----------------------------------------------------------------------------- sampling

def _betas(rng: np.random.Generator, clip: float, scale: float) -> np.ndarray:
    return np.clip(rng.standard_normal(10), -clip, clip) * np.r_[1.0, 1.0, np.full(8, scale)]


def subject_betas(rng: np.random.Generator) -> np.ndarray:
    """(10,) betas of a subject: one draw of 10 standard normals, clipped to +-2.5."""
    return _betas(rng, *_SUBJECT_BETAS)


def passerby_betas(rng: np.random.Generator) -> np.ndarray:
    """(10,) betas of a passer-by: one draw of 10 standard normals, clipped to +-2."""
    return _betas(rng, *_PASSERBY_BETAS)


def passersby(scene: "Scene", rng: np.random.Generator, duration: float, share: float,
              fps: float = 30.0) -> tuple[list[Actor], list[np.ndarray]]:
    """People walking the scene's pedestrian paths, each path walked with chance ``share``.

    Each walks a planned gait of ``duration`` s at ``fps`` Hz, retimed to its path's speed and
    started at a random point of the path's there-and-back loop. Instances are
    ``person_instance(1..)`` in path order (the subject, 1, comes first in a capture).

    Returns the actors and their betas (10,) each.
    """
    from simlidar import motions
    from simlidar.labels import person_instance

    actors, betas = [], []
    for path in scene.people_paths:
        if rng.random() >= share:
            continue
        b = passerby_betas(rng)
        speed = float(np.clip(path.speed, *motions.gait.GAITS["walk"].speeds))
        m = motions.make("walk", rng, fps=fps, duration=duration, speed=speed, betas=b)
        offset = float(rng.uniform(0, 2 * path.length / max(path.speed, 1e-6)))
        actors.append(Actor(m.with_speed(path.speed / speed) if path.speed > 0 else m,
                            person_instance(len(actors) + 1), path=path, path_offset=offset))
        betas.append(b)
    return actors, betas


def effects_config(preset: str, distortion: int | None = None, bias_seed: int | None = None) -> "EffectsConfig":
    """The effects preset (one of ``EFFECTS_PRESETS``) with the sweep cut into ``distortion``
    sectors when given (1 = a frozen frame) and the beam biases drawn from ``bias_seed``
    when given (one sensor unit)."""
    from simlidar import effects as fx

    cfg = fx.effects_preset(preset)
    if bias_seed is not None:
        cfg = dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, bias_seed=int(bias_seed)))
    if distortion is not None:
        cfg = dataclasses.replace(cfg, distortion=fx.DistortionConfig(
            enabled=distortion > 1, n_sectors=int(distortion)))
    return cfg
