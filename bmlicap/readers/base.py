"""The sequence record every reader returns, and helpers the readers share.

A :class:`Sequence` is one capture as its file holds it, before windowing: per-frame point
clouds of any size and the SMPL ground truth. ``bmlicap.data`` turns it into fixed-size windows.
"""
from __future__ import annotations

import io
import os
import pickle
from dataclasses import dataclass, field

import numpy as np

from simlidar.skeleton import NUM_BETAS, NUM_JOINTS

__all__ = ["Sequence", "DatasetFormatError", "BETAS_CONVENTIONS", "safe_pickle_load", "clean_points",
           "require_finite"]

# "file": the betas stored per frame; "zero": SMPL's mean shape (what LiDARCap's full_joints use).
BETAS_CONVENTIONS = ("file", "zero")


class DatasetFormatError(ValueError):
    """A dataset file that is missing, unreadable, or not in the format its reader expects."""


@dataclass
class Sequence:
    """One capture, frames in order.

    Attributes
    ----------
    name : the sequence's name (file stem, sequence folder, or motion id)
    source : the format it came from ("lidarhuman26m", "sloper4d", "freemotion", ...)
    fps : frames per second
    pose : (N, 24, 3) float32 axis-angle radians, global orientation first
    betas : (N, 10) float32
    trans : (N, 3) float32 metres, same frame as the points
    points : list of N (n_t, 3) float32 arrays, metres; n_t may be 0 (no human seen)
    joints : (N, 24, 3) float32 metres including ``trans`` (the frame of the points), or None
        when the file has none (``bmlicap.data.with_joints`` fills them by forward kinematics)
    extras : per-frame arrays a format carries besides these (name -> (N, ...))
    betas_convention : how the file's authors scored it: "file" (through the file's betas) or
        "zero" (SMPL with zero betas on both sides, LiDARCap's packer and metrics); see
        :data:`BETAS_CONVENTIONS`
    joints_body : the body file ``joints`` were posed with when the format's authors use their
        own (SLOPER4D's gendered SMPL), else None; scoring keeps such joints as they are
    """
    name: str
    source: str
    fps: float
    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    points: list
    joints: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    betas_convention: str = "file"
    joints_body: str | None = None

    def __post_init__(self):
        if self.betas_convention not in BETAS_CONVENTIONS:
            raise ValueError(f"betas_convention is {self.betas_convention!r}, expected one of {BETAS_CONVENTIONS}")
        n = len(self.points)
        self.pose = np.asarray(self.pose, np.float32).reshape(-1, NUM_JOINTS, 3)
        self.betas = np.asarray(self.betas, np.float32)
        if self.betas.ndim == 1:
            self.betas = np.broadcast_to(self.betas, (len(self.pose), self.betas.shape[0])).copy()
        if self.betas.shape[-1] > NUM_BETAS:
            self.betas = self.betas[:, :NUM_BETAS]
        elif self.betas.shape[-1] < NUM_BETAS:
            self.betas = np.pad(self.betas, ((0, 0), (0, NUM_BETAS - self.betas.shape[-1])))
        self.trans = np.asarray(self.trans, np.float32).reshape(-1, 3)
        for key, arr in (("pose", self.pose), ("betas", self.betas), ("trans", self.trans)):
            if len(arr) != n:
                raise DatasetFormatError(f"sequence {self.name!r}: {key} has {len(arr)} frames but "
                                         f"there are {n} point clouds")
        if self.joints is not None:
            self.joints = np.asarray(self.joints, np.float32).reshape(n, NUM_JOINTS, 3)
        if not self.fps > 0:
            raise DatasetFormatError(f"sequence {self.name!r}: fps is {self.fps}, expected > 0")

    def __len__(self) -> int:
        return len(self.points)


def clean_points(points) -> np.ndarray:
    """(n, 3) float -> (m, 3) float32 without the rows holding NaN or inf."""
    p = np.asarray(points, np.float32).reshape(-1, 3)
    return p[np.isfinite(p).all(1)]


def require_finite(where: str, key: str, arr) -> None:
    """Refuse per-frame data holding NaN or inf: DatasetFormatError naming ``where`` (file and
    sequence), ``key`` and the first bad frame. ``arr`` is (N, ...) with frames first."""
    a = np.asarray(arr)
    if a.dtype.kind not in "fc" or a.size == 0:
        return
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(1)
    if bad.any():
        raise DatasetFormatError(f"{where}: {key} holds NaN or inf at frame {int(np.argmax(bad))} "
                                 f"({int(bad.sum())} of {len(a)} frames); expected finite numbers")


# Globals a dataset pickle may need: numpy arrays and scalars. Anything else is refused, so
# opening a downloaded pickle cannot run code.
_SAFE = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy", "float32"), ("numpy", "float64"),
    ("numpy", "int64"), ("numpy", "int32"), ("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor"),
    ("builtins", "object"), ("__builtin__", "object"), ("_codecs", "encode"),
    ("collections", "OrderedDict"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),  # protocol 5
}


class _DataUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) not in _SAFE:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a dataset pickle")
        module = {"copy_reg": "copyreg", "__builtin__": "builtins"}.get(module, module)
        if module.startswith("numpy.core") and hasattr(np, "_core"):
            module = "numpy._core" + module[len("numpy.core"):]  # numpy 2 renamed the package
        elif module.startswith("numpy._core") and not hasattr(np, "_core"):
            module = "numpy.core" + module[len("numpy._core"):]
        import importlib
        return getattr(importlib.import_module(module), name)


def safe_pickle_load(path: str | os.PathLike):
    """Load a dataset pickle allowing only numpy and plain Python objects (Python 2 pickles too)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise DatasetFormatError(f"{path}: cannot read ({e.strerror or e})") from e
    try:
        return _DataUnpickler(io.BytesIO(data), encoding="latin1").load()
    except Exception as e:  # noqa: BLE001  (any unpickling failure means a corrupt or foreign file)
        raise DatasetFormatError(f"{path}: not a readable dataset pickle ({type(e).__name__}: {e})") from e
