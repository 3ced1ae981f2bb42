"""Run a trained checkpoint on new point clouds: SMPL parameters, joints, optional meshes.

Command line::

    python -m bmlicap.infer --ckpt runs/X/best.pt --input FILE_OR_FOLDER --out DIR
        [--meshes] [--stream] [--window 16] [--stride S] [--fps 10] [--seed 0] [--device cpu|cuda]

``--input`` is a dataset file ``bmlicap.data.read`` knows (a simlidar HDF5, LiDARCap's HDF5, ...;
one output per sequence) or a folder of per-frame ``.ply`` / ``.pcd`` files (sorted by name, one
sequence named after the folder, ``--fps`` frames per second; ``bmlicap.pointcloud_io``).

Writes ``DIR/<sequence>.npz`` (a sequence name's ``/`` becomes ``_``) holding, for T frames:

- ``pose`` (T, 24, 3) float32 axis-angle radians, global orientation first (the input's frame)
- ``betas`` (T, 10) float32: the checkpoint's mean training shape (the model predicts none)
- ``trans`` (T, 3) float32 metres: SMPL translation placing the posed body on the regressed root
- ``joints`` (T, 24, 3) float32 metres in the input's frame (forward kinematics of ``pose`` with
  ``betas``, root on the regressed root: what ``bmlicap.evaluate`` scores)
- ``fps``, ``ckpt`` (path), ``config`` (the run's TrainConfig as JSON), ``mode`` ("batch" /
  "stream"), ``window``, ``stride``

and with ``--meshes`` ``DIR/<sequence>_meshes/frame_<t:06d>.ply`` (binary PLY, vertices and
faces of ``simlidar.body.load_body()``; every file written atomically).

Points per frame. Each frame is fixed to the run's ``window.points`` once (``window.sampling``;
random choices from ``--seed``, drawn frame by frame in order), so both modes see the same points.

Normalisation, as training did (``bmlicap.data.make_windows``): each window is moved by the
centroid of *all* raw measured points of its frames (float64 mean), an empty frame's
placeholder points sit at that centre, and predictions are moved back by it. ``window.normalise
== "none"`` moves nothing; ``"trans"`` needs ground truth and is refused.

Batch mode (default): windows of ``--window`` frames every ``--stride`` (default: the window, so
non-overlapping), plus one ending at the last frame; every frame takes its prediction from the
window it sits most centrally in. A sequence shorter than the window is one short window.

Streaming (``--stream``, :class:`StreamingInference`): frames arrive one by one; each is encoded
once and only the latest frame's prediction, from the window of the last W frames ending at it,
is kept (the first W-1 frames use the shorter windows they have). To keep the window centroid
exact while encoding each frame once, the cache splits PointNet++ where its translation
dependence lies: the set-abstraction levels (FPS, ball query, relative coordinates: translation
invariant) run once per frame on the frame minus its own centroid; their centres (kept in the
raw frame) and features are buffered (ring buffer of W), together with the frame's raw points.
Per new frame the window centroid is computed from the buffered raw points, and only the global
level (an MLP over W x S centres, S = 64 in the small configuration), the temporal model and the
IK run. So a new frame costs one frame's set abstraction plus one pass of the global level and
the temporal model; the outputs equal the batch model's for the last frame of each full window
to float tolerance (not bit for bit: FPS and ball query see the points shifted by another
centre, which changes float rounding only).

``--attention OUT.png`` (bmlicap only): also draws the Time-scale Motion Transformer's attention
for the window of the run's frames starting at ``--attention-start`` of sequence
``--attention-sequence`` (``bmlicap.attention``).

``--save-rrd FILE.rrd`` / ``--view``: a Rerun recording of the input points, the predicted
skeleton and mesh and the ground truth, frame by frame (``bmlicap.view``; the viewer extra).

Bad input: one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from bmlicap import data as bdata
from bmlicap.baselines import LiDARCap, LiDARCapOutput
from bmlicap.models import max_window
from bmlicap.pointcloud_io import list_frames, read_points
from bmlicap.runconfig import load_model
from bmlicap.cli import check_out_dir, run_command, sweep_temporaries

__all__ = ["FrameInput", "prepare_frame", "window_center", "Predictor", "StreamingInference",
           "predict_sequence", "stream_sequence", "write_mesh_ply", "main"]


@dataclass
class FrameInput:
    """One frame ready for the network.

    fixed : (P, 3) float32 metres, input frame: ``P`` points (measured ones then repeats; zeros
        when the frame is empty)
    mask : (P,) bool, True for measured points
    raw : (n, 3) float32 metres, every finite measured point (for the window centroid)
    """
    fixed: np.ndarray
    mask: np.ndarray
    raw: np.ndarray

    @property
    def empty(self) -> bool:
        return not self.mask.any()


def prepare_frame(points: np.ndarray, P: int, rng: np.random.Generator, sampling: str = "random") -> FrameInput:
    """points (n, 3) metres -> :class:`FrameInput` with ``P`` points (``bmlicap.data.fix_point_count``)."""
    raw = np.asarray(points, np.float32).reshape(-1, 3)
    raw = raw[np.isfinite(raw).all(1)]
    fixed, mask = bdata.fix_point_count(raw, P, rng, sampling)
    return FrameInput(fixed, mask, raw)


def window_center(frames, mode: str = "centroid") -> np.ndarray:
    """(3,) float32 metres: what a window of :class:`FrameInput` is moved by (``bmlicap.data.normalise``:
    the float64 mean of all its raw points, zeros when it has none; zeros for mode "none")."""
    if mode not in ("centroid", "none"):
        raise ValueError(f"window.normalise is {mode!r}: inference supports 'centroid' or 'none' "
                         f"('trans' needs the ground truth)")
    raw = np.concatenate([f.raw for f in frames] + [np.zeros((0, 3), np.float32)])
    return bdata.normalise(raw, np.ones(len(raw), bool), np.zeros((1, 3)), mode)[0]


def window_points(frames, mode: str = "centroid") -> tuple[np.ndarray, np.ndarray]:
    """Frames of one window -> (points (T, P, 3) float32 centred, centre (3,)), as make_windows does."""
    c = window_center(frames, mode)
    pts = np.stack([f.fixed for f in frames]) - c
    pts[np.array([f.empty for f in frames])] = 0.0  # placeholders sit at the centre
    return pts.astype(np.float32), c


class Predictor:
    """The network with what turns its output into SMPL parameters in the input's frame.

    net : a :class:`LiDARCap` in eval mode; betas : (10,) the shape used for every frame;
    body : a ``simlidar.body.Body`` (None: the default body).
    """

    def __init__(self, net: LiDARCap, betas: np.ndarray, body=None, device="cpu"):
        if body is None:
            from simlidar.body import load_body
            body = load_body()
        self.net, self.body, self.device = net, body, torch.device(device)
        self.betas = torch.as_tensor(np.asarray(betas, np.float32).reshape(10), device=self.device)

    @torch.no_grad()
    def to_smpl(self, out: LiDARCapOutput, centre: torch.Tensor) -> dict:
        """Output for (B, T) frames and centres (B, 3) -> numpy dict of pose (B, T, 24, 3), betas
        (B, T, 10), trans (B, T, 3), joints (B, T, 24, 3), in the input's frame."""
        from bmlicap.ik import forward_kinematics

        B, T = out.pose.shape[:2]
        betas = self.betas.expand(B, T, 10)
        J = forward_kinematics(out.rotmats.float(), betas, body=self.body)  # (B, T, 24, 3), root-free
        root = out.joints[:, :, :1].float() + centre.to(J)[:, None, None]  # (B, T, 1, 3)
        joints = J - J[:, :, :1] + root
        trans = (root - J[:, :, :1])[:, :, 0]
        return {"pose": out.pose.float().cpu().numpy(), "betas": betas.cpu().numpy(),
                "trans": trans.cpu().numpy(), "joints": joints.cpu().numpy()}


def predict_windows(pred: Predictor, frames: list[FrameInput], starts, T: int, mode: str = "centroid",
                    batch_size: int = 8) -> dict:
    """The batch model on windows ``frames[s:s+T]`` for each start: numpy dict of (W, T, ...) arrays."""
    outs = []
    for a in range(0, len(starts), batch_size):
        ws = [window_points(frames[s:s + T], mode) for s in starts[a:a + batch_size]]
        pts = torch.from_numpy(np.stack([w[0] for w in ws])).to(pred.device)
        c = torch.from_numpy(np.stack([w[1] for w in ws])).to(pred.device)
        with torch.no_grad():
            outs.append(pred.to_smpl(pred.net(pts), c))
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


def predict_sequence(pred: Predictor, frames: list[FrameInput], T: int, stride: int | None = None,
                     mode: str = "centroid") -> dict:
    """Batch mode over a whole sequence (module docstring): numpy dict of (N, ...) per-frame arrays."""
    n = len(frames)
    if n == 0:
        raise ValueError("the input has no frames")
    T = min(T, n)
    starts = list(bdata.window_starts(n, T, stride))
    if starts[-1] + T < n:
        starts.append(n - T)
    res = predict_windows(pred, frames, starts, T, mode)
    best = np.full(n, np.inf)
    out = {k: np.zeros((n,) + v.shape[2:], v.dtype) for k, v in res.items()}
    for w, s in enumerate(starts):
        for i in range(T):
            d = abs(i - (T - 1) / 2)
            if d < best[s + i]:
                best[s + i] = d
                for k in out:
                    out[k][s + i] = res[k][w, i]
    return out


class StreamingInference:
    """Sliding-window inference, one frame at a time, each frame encoded once (module docstring).

    ``push(points)`` with points (n, 3) float metres in the sensor frame returns the latest frame's
    prediction: dict of pose (24, 3) axis-angle radians, betas (10,), trans (3,) metres, joints
    (24, 3) metres, in the input's frame. ``window`` W frames are buffered; ``reset()`` starts over.
    """

    def __init__(self, pred: Predictor, window: int = 16, points: int = 256, sampling: str = "random",
                 normalise: str = "centroid", seed: int = 0):
        if window < 1:
            raise ValueError(f"window is {window}, expected >= 1")
        longest = max_window(pred.net.cfg)
        if longest is not None and window > longest:
            raise ValueError(f"window is {window}, the network takes at most {longest} frames")
        window_center([], normalise)  # check the mode
        self.pred, self.W, self.P, self.sampling, self.normalise = pred, window, points, sampling, normalise
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        # each entry: (FrameInput, centres (S, 3) raw frame tensor, features (S, C) tensor)
        self.buffer: deque = deque(maxlen=self.W)

    @torch.no_grad()
    def encode_frame(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        """The set-abstraction levels on one frame: centres (S, 3) in the raw frame, features (S, C)."""
        anchor = frame.raw.astype(np.float64).mean(0).astype(np.float32) if len(frame.raw) else np.zeros(3, np.float32)
        xyz = torch.from_numpy(frame.fixed - anchor)[None].to(self.pred.device)  # (1, P, 3)
        feats = None
        for level in self.pred.net.encoder.levels:
            xyz, feats = level(xyz, feats)
        return xyz[0] + torch.from_numpy(anchor).to(xyz), feats[0]

    def push_frame(self, frame: FrameInput) -> dict:
        """:meth:`push` for a frame already fixed to P points."""
        centres, feats = self.encode_frame(frame)
        self.buffer.append((frame, centres, feats))
        return self._latest()

    def push(self, points: np.ndarray) -> dict:
        return self.push_frame(prepare_frame(points, self.P, self.rng, self.sampling))

    @torch.no_grad()
    def _latest(self) -> dict:
        frames = [b[0] for b in self.buffer]
        c = torch.from_numpy(window_center(frames, self.normalise)).to(self.pred.device)  # (3,)
        xyz = torch.stack([b[1] for b in self.buffer]) - c  # (W, S, 3) centred
        empty = torch.tensor([f.empty for f in frames], device=xyz.device)
        xyz[empty] = 0.0  # a placeholder frame's centres sit at the window centre, as in batch mode
        f = self.pred.net.encoder.head(xyz, torch.stack([b[2] for b in self.buffer]))  # (W, D)
        out = self.pred.net.decode(f[None])  # (1, W, ...)
        last = LiDARCapOutput(*(x[:, -1:] for x in out[:5]))  # bmlicap's output has more fields
        res = self.pred.to_smpl(last, c[None])
        return {k: v[0, 0] for k, v in res.items()}


def stream_sequence(stream: StreamingInference, frames: list[FrameInput]) -> dict:
    """Feed ``frames`` through ``stream``: numpy dict of (N, ...) latest-frame predictions."""
    stream.reset()
    res = [stream.push_frame(f) for f in frames]
    return {k: np.stack([r[k] for r in res]) for k in res[0]}


# ----------------------------------------------------------------------------- files

def _atomic(path: pathlib.Path, write) -> pathlib.Path:
    """Write ``path`` through ``write(binary file)`` with ``simlidar.atomic.atomic_path``."""
    from simlidar.atomic import atomic_path
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write(fh)
    return path


def write_mesh_ply(path, vertices: np.ndarray, faces: np.ndarray) -> pathlib.Path:
    """Binary little-endian PLY of vertices (V, 3) metres and triangles (F, 3) vertex indices, atomically."""
    v = np.ascontiguousarray(vertices, "<f4").reshape(-1, 3)
    f = np.asarray(faces).reshape(-1, 3)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment bmlicap.infer\nelement vertex {len(v)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode("ascii")
    rec = np.zeros(len(f), np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    rec["n"], rec["i"] = 3, f
    return _atomic(pathlib.Path(path), lambda fh: (fh.write(header), fh.write(v.tobytes()), fh.write(rec.tobytes())))


def _read_input(path: str, fps: float) -> list[tuple[str, float, list[np.ndarray]]]:
    """[(sequence name, fps, per-frame (n, 3) clouds)] from a dataset file or a folder of frames."""
    p = pathlib.Path(path)
    if not p.exists():
        raise ValueError(f"--input {p}: no such file or folder")
    if p.is_dir() and not (p / "labels" / "3d" / "pose").is_dir() and bdata.dataset_in_folder(p) is None:
        return [(p.name, fps, [read_points(f) for f in list_frames(p)])]
    return [(s.name, float(s.fps), list(s.points)) for s in bdata.read(p)]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bmlicap.infer", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a training checkpoint (best.pt / last.pt)")
    p.add_argument("--input", required=True, help="a dataset file (HDF5, ...) or a folder of .ply/.pcd frames")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--meshes", action="store_true", help="also write one PLY mesh per frame")
    p.add_argument("--stream", action="store_true", help="streaming sliding-window mode")
    p.add_argument("--window", type=int, default=None, help="frames per window (default: the run's)")
    p.add_argument("--stride", type=int, default=None, help="batch mode: frames between windows (default: window)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of a folder of frames (default 10)")
    p.add_argument("--seed", type=int, default=0, help="point sampling seed")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None)
    p.add_argument("--attention", default=None, metavar="OUT.png",
                   help="bmlicap: also draw the TMT's attention for one window (the paper's Fig. 8)")
    p.add_argument("--attention-sequence", type=int, default=0, help="which sequence of --input (index, default 0)")
    p.add_argument("--attention-start", type=int, default=0, help="first frame of that window (default 0)")
    p.add_argument("--save-rrd", metavar="FILE.rrd", help="also write a Rerun recording of input, prediction "
                   "and ground truth (bmlicap.view; the viewer extra)")
    p.add_argument("--view", action="store_true", help="also show them in the Rerun viewer (the viewer extra)")
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> list[pathlib.Path]:
    from simlidar.body import load_body

    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed is {args.seed}, expected a whole number in [0, 2**63)")
    if not args.fps > 0:
        raise ValueError(f"--fps is {args.fps}, expected > 0")
    viewer = None
    if args.save_rrd or args.view:
        from bmlicap.view import InferenceRecording
        viewer = InferenceRecording(args.save_rrd, args.view, truth_from=args.input)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    out_dir = check_out_dir(args.out)
    net, cfg, ckpt = load_model(args.ckpt, device)
    T = cfg.window.frames if args.window is None else args.window
    if T < 1:
        raise ValueError(f"--window is {T}, expected >= 1")
    if args.stride is not None and args.stride < 1:
        raise ValueError(f"--stride is {args.stride}, expected >= 1")
    longest = max_window(cfg.net)
    if longest is not None and T > longest:
        raise ValueError(f"--window is {T}, the {cfg.model} network takes at most {longest} frames")
    window_center([], cfg.window.normalise)
    if args.attention is not None:
        if cfg.model != "bmlicap":
            raise ValueError(f"--attention: the checkpoint is a {cfg.model} run; only bmlicap has a TMT to draw")
        if not str(args.attention).lower().endswith(".png"):
            raise ValueError(f"--attention {args.attention}: expected a .png file name")
    seqs = _read_input(args.input, args.fps)
    if args.attention is not None:
        _draw_attention(args, net, cfg, seqs, device)
    body = load_body()
    pred = Predictor(net, ckpt["mean_betas"].float().numpy(), body, device)
    written = []
    swept = False
    for name, fps, clouds in seqs:
        if not clouds:
            raise ValueError(f"--input {args.input}: sequence {name!r} has no frames")
        rng = np.random.default_rng(args.seed)
        frames = [prepare_frame(c, cfg.window.points, rng, cfg.window.sampling) for c in clouds]
        if args.stream:
            stream = StreamingInference(pred, T, cfg.window.points, cfg.window.sampling, cfg.window.normalise, args.seed)
            res = stream_sequence(stream, frames)
        else:
            res = predict_sequence(pred, frames, T, args.stride, cfg.window.normalise)
        for key in ("pose", "trans", "joints"):
            bad = ~np.isfinite(res[key]).reshape(len(res[key]), -1).all(1)
            if bad.any():
                raise ValueError(f"--input {args.input}: sequence {name!r}: the model gave non-finite {key} in "
                                 f"{int(bad.sum())} of {len(bad)} frames (first {int(np.argmax(bad))}); "
                                 f"nothing written for it")
        if not swept:
            out_dir.mkdir(parents=True, exist_ok=True)
            sweep_temporaries(out_dir)  # what a killed run's writers left
            swept = True
        stem = name.replace("/", "_").replace(os.sep, "_")
        meta = {"fps": np.float64(fps), "ckpt": np.str_(str(args.ckpt)), "config": np.str_(json.dumps(ckpt["config"])),
                "mode": np.str_("stream" if args.stream else "batch"), "window": np.int64(T),
                "stride": np.int64(1 if args.stream else (args.stride or T))}
        path = _atomic(out_dir / f"{stem}.npz", lambda fh: np.savez(fh, **res, **meta))
        written.append(path)
        if viewer is not None:
            viewer.add(name, fps, clouds, res, body=body)
        if args.meshes:
            faces = np.asarray(body.faces)
            for a in range(0, len(frames), 64):
                verts, _ = body.forward(res["pose"][a:a + 64], res["betas"][a:a + 64], res["trans"][a:a + 64])
                for i, v in enumerate(np.asarray(verts)):
                    write_mesh_ply(out_dir / f"{stem}_meshes" / f"frame_{a + i:06d}.ply", v, faces)
        if not args.quiet:
            print(f"{name}: {len(frames)} frames -> {path}" + (f" (+ meshes in {out_dir / (stem + '_meshes')})"
                                                              if args.meshes else ""), file=sys.stderr)
    if viewer is not None:
        viewer.close()
    return written


def _draw_attention(args, net, cfg, seqs, device) -> None:
    """``--attention``: the TMT's attention on the window of ``cfg.net.frames`` frames from
    ``--attention-start`` of sequence ``--attention-sequence`` (points drawn as batch mode draws them)."""
    from bmlicap.attention import draw_attention

    k, a, T = args.attention_sequence, args.attention_start, cfg.net.frames
    if not 0 <= k < len(seqs):
        raise ValueError(f"--attention-sequence is {k}, expected 0..{len(seqs) - 1}")
    name, _, clouds = seqs[k]
    if not 0 <= a <= len(clouds) - T:
        raise ValueError(f"--attention-start is {a}, expected 0..{len(clouds) - T} (sequence {name!r} has "
                         f"{len(clouds)} frames, the window {T})")
    rng = np.random.default_rng(args.seed)
    frames = [prepare_frame(c, cfg.window.points, rng, cfg.window.sampling) for c in clouds][a:a + T]
    pts, _ = window_points(frames, cfg.window.normalise)
    maps = net.attention_maps(torch.from_numpy(pts)[None].to(device))[:, 0].cpu()  # (layers, H, N, N)
    seen = np.mean([not f.empty for f in frames])
    draw_attention(maps, T, cfg.net.schedule, args.attention,
                   title=f"{name}, frames {a}-{a + T - 1}, {np.mean([len(f.raw) for f in frames]):.0f} points/frame, "
                         f"{seen:.0%} of frames observed")
    if not args.quiet:
        print(f"attention of {name} frames {a}-{a + T - 1} -> {args.attention}", file=sys.stderr)


def main(argv=None) -> int:
    return run_command(_parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
