"""A Rerun recording of inference: input points, predicted skeleton and mesh, ground truth.

``python -m bmlicap.infer ... --save-rrd run.rrd`` (or ``--view`` to spawn the viewer) logs, for
each input sequence ``<name>`` on the ``frame`` and ``time`` timelines (seconds = frame / fps):

=====================================  ====================================================
``sequences/<name>/input``             the frame's points (the input's frame, metres)
``sequences/<name>/truth/skeleton``    the ground-truth joints and bones, when the input has them
``sequences/<name>/prediction/skeleton``  the predicted joints (``joints`` of infer's output)
``sequences/<name>/prediction/mesh``   the predicted body (``pose``, ``betas``, ``trans``)
``sequences/<name>/prediction/levels/<k>``  a multi-level model's coarse joints of level k
``sequences/<name>/prediction/levels/<k>/root``  level k's root trajectory over the sequence
=====================================  ====================================================

The skeletons are drawn as in ``simlidar.view`` (truth dark grey, prediction red), so a frame's
error is seen as the gap between them. The levels: any prediction carrying ``level_joints``
(T, L, 24, 3) (the per-level Bezier trajectories of BMLiCap's multi-level motion, once
``bmlicap/model.py`` returns them; LiDARCap and Base have none) is drawn one entity per level.

The recording is built in memory and written at the end, atomically (``simlidar.atomic``).
Needs the optional ``viewer`` extra.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

PREDICTION_COLOUR = (214, 39, 40)
LEVEL_COLOURS = ((255, 127, 14), (148, 103, 189), (23, 190, 207), (188, 189, 34))


class InferenceRecording:
    """Collects sequences' predictions into one Rerun recording; ``close()`` writes or shows it.

    save : a ``.rrd`` path or None; spawn : open the Rerun viewer on close; truth_from : the
    input dataset, whose ground-truth joints are drawn (read once, on the first ``add``).
    """

    def __init__(self, save: str | None = None, spawn: bool = False, truth_from=None):
        from simlidar.view import require_rerun
        rr = require_rerun()
        if save is not None and Path(save).suffix.lower() != ".rrd":
            raise ValueError(f"--save-rrd {save}: expected a file ending in .rrd")
        self.save, self.spawn, self.truth_from, self._truth = save, spawn, truth_from, None
        # No sink yet: Rerun buffers everything until close() hands it to the file or viewer.
        self.rec = rr.RecordingStream("bmlicap-infer")
        self.rec.log("sequences", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def add(self, name: str, fps: float, clouds, res: dict, truth_joints: np.ndarray | None = None, body=None):
        """Log one sequence.

        clouds : T arrays (n_t, 3) of input points; res : infer's output dict (``joints`` (T, 24, 3),
        ``pose`` (T, 24, 3), ``betas`` (T, 10), ``trans`` (T, 3), optional ``level_joints``
        (T, L, 24, 3)); truth_joints : (T, 24, 3) metres or None; body : a simlidar Body for the mesh.
        """
        from simlidar.view import log_body_mesh, log_skeleton, require_rerun, set_frame
        rr = require_rerun()
        if truth_joints is None and self.truth_from is not None:
            if self._truth is None:
                self._truth = ground_truth(self.truth_from)
            truth_joints = self._truth.get(name)
        rec, root = self.rec, f"sequences/{name.replace('/', '_')}"
        T = len(clouds)
        verts = None
        if body is not None:
            verts = np.concatenate([np.asarray(body.forward(res["pose"][a:a + 64], res["betas"][a:a + 64],
                                                            res["trans"][a:a + 64])[0]) for a in range(0, T, 64)])
        levels = res.get("level_joints")
        if levels is not None:
            levels = np.asarray(levels)
            for k in range(levels.shape[1]):
                rec.log(f"{root}/prediction/levels/{k}/root", rr.LineStrips3D([levels[:, k, 0]], radii=0.01,
                        colors=LEVEL_COLOURS[k % len(LEVEL_COLOURS)]), static=True)
        for t in range(T):
            set_frame(rec, t, t / fps)
            rec.log(f"{root}/input", rr.Points3D(np.asarray(clouds[t], np.float32).reshape(-1, 3), radii=0.012,
                                                 colors=(80, 80, 200)))
            if truth_joints is not None:
                log_skeleton(rec, f"{root}/truth/skeleton", truth_joints[t])
            log_skeleton(rec, f"{root}/prediction/skeleton", res["joints"][t], PREDICTION_COLOUR)
            if verts is not None:
                log_body_mesh(rec, f"{root}/prediction/mesh", verts[t], body.faces, (214, 39, 40, 90))
            if levels is not None:
                for k in range(levels.shape[1]):
                    log_skeleton(rec, f"{root}/prediction/levels/{k}", levels[t, k], LEVEL_COLOURS[k % len(LEVEL_COLOURS)],
                                 0.01)

    def close(self) -> str | None:
        """Write the ``.rrd`` (atomically) and/or spawn the viewer; returns the path written."""
        if self.save is not None:
            from simlidar.atomic import atomic_path
            with atomic_path(self.save) as tmp:
                self.rec.save(tmp)
                self.rec.flush()
                self.rec.disconnect()
        if self.spawn:
            self.rec.spawn()
            self.rec.flush()
        return self.save


def ground_truth(path) -> dict[str, np.ndarray]:
    """Sequence name -> (T, 24, 3) ground-truth joints of a dataset file ``bmlicap.data.read``
    knows (forward kinematics where it stores only SMPL parameters); {} for a folder of frames."""
    from bmlicap import data as bdata
    p = Path(path)
    if p.is_dir() and not (p / "labels" / "3d" / "pose").is_dir():
        return {}
    out = {}
    for s in bdata.read(p):
        out[s.name] = np.asarray(bdata.with_joints(s).joints, np.float32)
    return out
