"""The body layer: the one door to SMPL.

Every body, the user's licensed SMPL file or the embedded Anny-derived default, is an SMPL-format
model loaded into ``smplx.SMPL`` and posed with smplx's own kinematics (``batch_rodrigues``,
``batch_rigid_transform``), so real SMPL poses (AMASS, LiDARHuman26M) drive both alike.

``Body.forward`` is a lean re-statement of smplx's ``lbs``: it skips the pose-corrective term
when the model has none (the default body), shapes the template once when a whole batch shares
its betas, and regresses joints from a compact (24, K) regressor. ``Body.forward_smplx`` runs
smplx's module unchanged; tests hold the two equal and the benchmark times one against the other.

Two routes, one interface: torch tensors in, torch (differentiable) out, through smplx's own
functions (what bmlicap trains through); numpy in, numpy out, through ``simlidar.skinning``, so
the simulator runs without importing torch (1.3 s of every start) or smplx. The routes agree to
float32 rounding (a test bounds it); torch is imported only by the torch route and the reference.
"""
from __future__ import annotations

import contextlib
import functools
import io
import os
import pathlib
import pickle
import sys
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from simlidar import skinning
from simlidar.skeleton import NUM_BETAS, NUM_JOINTS, PARENTS

SMPL_ENV = "SMPL_MODEL_DIR"
_SMPL_FILENAMES = ("SMPL_NEUTRAL.pkl", "SMPL_NEUTRAL.npz", "basicmodel_neutral_lbs_10_207_0_v1.1.0.pkl",
                   "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl")
_REQUIRED_KEYS = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f")


class BodyModelError(ValueError):
    """An SMPL file that is missing, unreadable or not an SMPL model."""


# ----------------------------------------------------------------------------- SMPL files

class _ChumpyStandIn:
    """Takes the place of any chumpy class while unpickling; keeps only its state."""

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        if isinstance(state, dict):
            self.__dict__.update(state)
        elif isinstance(state, tuple) and state and isinstance(state[-1], dict):
            self.__dict__.update(state[-1])


# The only globals an official SMPL pickle needs besides chumpy's: numpy arrays and scipy's
# sparse regressor. Anything else (os.system, builtins.eval, ...) is refused.
_SAFE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("scipy.sparse.csc", "csc_matrix"), ("scipy.sparse._csc", "csc_matrix"),
    ("scipy.sparse.csr", "csr_matrix"), ("scipy.sparse._csr", "csr_matrix"),
    ("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor"),
    ("__builtin__", "object"), ("builtins", "object"),
    ("_codecs", "encode"),  # protocol-2 pickles written by Python 3 carry array bytes this way
}


class _SMPLUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStandIn
        if (module, name) in _SAFE_GLOBALS:
            if module == "copy_reg":
                module = "copyreg"
            if module == "__builtin__":
                module = "builtins"
            if module.startswith("scipy.sparse"):
                import scipy.sparse
                return getattr(scipy.sparse, name)
            if module.startswith("numpy"):
                import numpy.core.multiarray  # noqa: F401  (numpy 1 and 2 both expose it)
                mod = np.core.multiarray if name in ("_reconstruct", "scalar") else np
                return getattr(mod, name)
            import importlib
            return getattr(importlib.import_module(module), name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}: not part of an SMPL model file")


def _to_array(value):
    if isinstance(value, _ChumpyStandIn):
        if "x" not in value.__dict__:
            raise BodyModelError("a chumpy object in the SMPL file holds no array ('x')")
        return np.asarray(value.__dict__["x"])
    if hasattr(value, "toarray"):
        return value.toarray()
    return value


def resolve_smpl_path(path: str | os.PathLike | None) -> pathlib.Path | None:
    """The SMPL file to use: ``path`` (a file or a folder), else ``$SMPL_MODEL_DIR``, else None."""
    if path is None:
        env = os.environ.get(SMPL_ENV)
        if not env:
            return None
        path = env
    p = pathlib.Path(path).expanduser()
    if p.is_dir():
        for name in _SMPL_FILENAMES:
            if (p / name).exists():
                return p / name
        for sub in (p / "smpl", p / "SMPL"):
            for name in _SMPL_FILENAMES:
                if (sub / name).exists():
                    return sub / name
        raise BodyModelError(f"no SMPL model in folder {p}: expected one of {', '.join(_SMPL_FILENAMES)}")
    if not p.exists():
        raise BodyModelError(f"SMPL model file {p} does not exist: expected an official SMPL .pkl or .npz")
    return p


def read_smpl_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read an official SMPL ``.pkl`` (chumpy inside, loaded without chumpy) or ``.npz``.

    Returns the arrays of smplx's ``data_struct``; raises BodyModelError naming what is wrong.
    """
    p = pathlib.Path(path)
    try:
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files}
        elif p.suffix == ".pkl":
            with open(p, "rb") as fh:
                raw = _SMPLUnpickler(io.BytesIO(fh.read()), encoding="latin1").load()
        else:
            raise BodyModelError(f"SMPL model {p}: unknown extension {p.suffix!r}, expected .pkl or .npz")
    except BodyModelError:
        raise
    except (pickle.UnpicklingError, EOFError, OSError, ValueError, AttributeError, TypeError) as exc:
        raise BodyModelError(f"SMPL model {p} is unreadable ({exc}): expected an official SMPL .pkl or .npz") from None
    if not isinstance(raw, dict):
        raise BodyModelError(f"SMPL model {p} holds a {type(raw).__name__}, expected a dict of arrays")
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    if missing:
        raise BodyModelError(f"SMPL model {p} lacks {', '.join(missing)}: expected keys {', '.join(_REQUIRED_KEYS)}")
    data = {k: _to_array(v) for k, v in raw.items() if k in _REQUIRED_KEYS + ("posedirs",)}
    nv = np.asarray(data["v_template"]).shape[0]
    if np.asarray(data["v_template"]).shape != (nv, 3) or np.asarray(data["J_regressor"]).shape != (NUM_JOINTS, nv):
        raise BodyModelError(f"SMPL model {p}: v_template {np.shape(data['v_template'])} and J_regressor "
                             f"{np.shape(data['J_regressor'])} do not form a 24-joint SMPL model")
    return data


# ----------------------------------------------------------------------------- the body

def _is_tensor(x) -> bool:
    """Whether x is a torch tensor, without importing torch (if torch is not loaded, it is not)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


# Bodies skinned at once on the numpy route: the blended transforms take 12 floats a vertex a
# body (0.66 MB each for the default body), so a long clip is skinned in chunks of this many.
_SKIN_CHUNK = 8


@dataclass(frozen=True)
class BodySource:
    kind: str  # "default" (Anny-derived) or "smpl"
    path: str | None


@dataclass(frozen=True)
class ShapedBodies:
    """B bodies shaped by their betas (``Body.shape``), ready to pose many times.

    v_shaped : (B, V, 3) float32, the template deformed by the betas
    joints_rest : (B, 24, 3) float32, their rest joints
        numpy arrays from ``Body.shape`` (the numpy route's), tensors from ``.torch()``; either
        route accepts either.
    """

    v_shaped: "np.ndarray | torch.Tensor"
    joints_rest: "np.ndarray | torch.Tensor"

    def take(self, index, vertices: bool = True) -> "ShapedBodies":
        """The bodies at ``index``; ``vertices=False`` keeps only the joints (for ``Body.joints``),
        sparing a copy of B meshes."""
        idx = np.asarray(index, np.int64)
        if _is_tensor(self.joints_rest):
            import torch
            idx = torch.as_tensor(idx)
            return ShapedBodies(self.v_shaped[idx] if vertices else self.v_shaped[:1].expand(len(idx), -1, -1),
                                self.joints_rest[idx])
        return ShapedBodies(self.v_shaped[idx] if vertices
                            else np.broadcast_to(self.v_shaped[:1], (len(idx),) + self.v_shaped.shape[1:]),
                            self.joints_rest[idx])

    def numpy(self) -> "ShapedBodies":
        """The same bodies as numpy arrays (a view of CPU tensors)."""
        if not _is_tensor(self.joints_rest):
            return self
        return ShapedBodies(self.v_shaped.detach().numpy(), self.joints_rest.detach().numpy())

    def torch(self) -> "ShapedBodies":
        """The same bodies as torch tensors (sharing numpy's memory)."""
        if _is_tensor(self.joints_rest):
            return self
        import torch

        def tensor(a):  # a broadcast view (``take(vertices=False)``) is read-only: copied
            return torch.from_numpy(a if a.flags.writeable else np.array(a))
        return ShapedBodies(tensor(self.v_shaped), tensor(self.joints_rest))


class Body:
    """An SMPL-format body: shapes, skinning and kinematics.

    Attributes
    ----------
    faces : (F, 3) int64 numpy
    part_labels : (V,) int64 numpy, the SMPL joint (0..23) dominating each vertex's skinning
    num_vertices : V
    source : where the model came from
    smplx_model : smplx's own ``SMPL`` module (built on first use: it imports torch)
    """

    def __init__(self, data: dict[str, np.ndarray], source: BodySource):
        self.source = source
        v_template = np.asarray(data["v_template"], np.float32)
        nv = v_template.shape[0]
        shapedirs = np.asarray(data["shapedirs"], np.float32)[:, :, :NUM_BETAS]
        weights = np.asarray(data["weights"], np.float32)
        posedirs = data.get("posedirs")
        posedirs = (np.zeros((nv, 3, 9 * (NUM_JOINTS - 1)), np.float32) if posedirs is None
                    else np.asarray(posedirs, np.float32))
        j_reg = np.asarray(data["J_regressor"], np.float32)
        self._data = dict(v_template=v_template, shapedirs=shapedirs, posedirs=posedirs, J_regressor=j_reg,
                          weights=weights, kintree_table=np.asarray(data["kintree_table"]), f=np.asarray(data["f"]))
        self.faces = np.asarray(data["f"], np.int64)
        self.num_vertices = nv
        self.part_labels = (np.asarray(data["part_labels"], np.int64) if "part_labels" in data
                            else weights.argmax(1).astype(np.int64))
        # The numpy route's arrays.
        self._v_template = v_template  # (V, 3)
        self._shapedirs = np.ascontiguousarray(shapedirs.reshape(nv * 3, NUM_BETAS).T)  # (10, V*3)
        self._posedirs = (None if not np.any(posedirs)
                          else np.ascontiguousarray(posedirs.reshape(nv * 3, -1).T))  # (207, V*3)
        self._skinner = skinning.Skinner(weights)
        # Compact regressor: each joint depends on a few vertices in the default body, and on
        # a few hundred in SMPL's; gathering those beats a (24, V) dense product.
        k = int((j_reg != 0).sum(1).max())
        idx = np.argsort(-np.abs(j_reg), axis=1)[:, :k]
        self._jreg_idx = idx.astype(np.int64)  # (24, K)
        self._jreg_w = np.take_along_axis(j_reg, idx, 1)  # (24, K)

    @functools.cached_property
    def smplx_model(self):
        """smplx's own module, kept as the reference the fast paths are held equal to."""
        import smplx
        from smplx.utils import Struct

        # smplx prints a notice about having only 10 betas; that is what SMPL has.
        with contextlib.redirect_stdout(io.StringIO()):
            return smplx.SMPL(model_path=None, data_struct=Struct(**self._data), num_betas=NUM_BETAS,
                              create_global_orient=False, create_body_pose=False,
                              create_betas=False, create_transl=False)

    @functools.cached_property
    def _t(self) -> SimpleNamespace:
        """The torch route's tensors (made on its first use, sharing the numpy arrays' memory)."""
        import torch
        d = self._data
        nv = self.num_vertices
        return SimpleNamespace(
            v_template=torch.from_numpy(d["v_template"]),
            shapedirs=torch.from_numpy(d["shapedirs"].reshape(nv * 3, NUM_BETAS)),  # (V*3, 10)
            weights=torch.from_numpy(d["weights"]),  # (V, 24)
            posedirs=None if self._posedirs is None else torch.from_numpy(self._posedirs),  # (207, V*3)
            jreg_idx=torch.from_numpy(self._jreg_idx), jreg_w=torch.from_numpy(self._jreg_w),
            parents=torch.from_numpy(PARENTS.copy()))

    # -- helpers -------------------------------------------------------------------------

    @staticmethod
    def _check_batch(pose_shape, betas_shape, trans_shape):
        """Shapes (tuples) of pose, betas and trans (None: not given) -> B; one line naming the bad one."""
        if len(pose_shape) != 3 or pose_shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"pose has shape {tuple(pose_shape)}, expected (B, 24, 3) or (B, 72) axis-angle")
        b = pose_shape[0]
        if betas_shape is not None and (len(betas_shape) != 2 or betas_shape[0] != b or betas_shape[1] > NUM_BETAS):
            raise ValueError(f"betas has shape {tuple(betas_shape)}, expected ({b}, <=10) or (<=10,)")
        if trans_shape is not None and tuple(trans_shape) != (b, 3):
            raise ValueError(f"trans has shape {tuple(trans_shape)}, expected ({b}, 3)")
        return b

    @staticmethod
    def _as_arrays(pose, betas, trans):
        """The numpy route's batch: pose (B, 24, 3), betas (B, 10), trans (B, 3), all float32."""
        pose = np.asarray(pose, np.float32)
        if pose.ndim == 2 and pose.shape[1] == NUM_JOINTS * 3:
            pose = pose.reshape(-1, NUM_JOINTS, 3)
        if pose.ndim != 3 or pose.shape[1:] != (NUM_JOINTS, 3):
            Body._check_batch(pose.shape, None, None)
        b = pose.shape[0]
        betas = np.zeros((b, NUM_BETAS), np.float32) if betas is None else np.asarray(betas, np.float32)
        if betas.ndim == 1:
            betas = np.broadcast_to(betas, (b, betas.shape[0]))
        trans = np.zeros((b, 3), np.float32) if trans is None else np.asarray(trans, np.float32)
        Body._check_batch(pose.shape, betas.shape, trans.shape)
        if betas.shape[1] < NUM_BETAS:
            betas = np.pad(betas, ((0, 0), (0, NUM_BETAS - betas.shape[1])))
        for name, a in (("pose", pose), ("betas", betas), ("trans", trans)):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds NaN or infinite values")
        return pose, betas, trans

    @staticmethod
    def _as_batch(pose, betas, trans):
        """The torch route's batch: pose (B, 24, 3), betas (B, 10), trans (B, 3), float32 tensors."""
        import torch
        pose_t = torch.as_tensor(pose, dtype=torch.float32)
        if pose_t.ndim == 2 and pose_t.shape[1] == NUM_JOINTS * 3:
            pose_t = pose_t.reshape(-1, NUM_JOINTS, 3)
        if pose_t.ndim != 3 or pose_t.shape[1:] != (NUM_JOINTS, 3):
            Body._check_batch(tuple(pose_t.shape), None, None)
        b = pose_t.shape[0]
        betas_t = torch.zeros(b, NUM_BETAS) if betas is None else torch.as_tensor(betas, dtype=torch.float32)
        if betas_t.ndim == 1:
            betas_t = betas_t.expand(b, -1)
        trans_t = torch.zeros(b, 3) if trans is None else torch.as_tensor(trans, dtype=torch.float32)
        Body._check_batch(tuple(pose_t.shape), tuple(betas_t.shape), tuple(trans_t.shape))
        if betas_t.shape[1] < NUM_BETAS:
            betas_t = torch.nn.functional.pad(betas_t, (0, NUM_BETAS - betas_t.shape[1]))
        for name, t in (("pose", pose_t), ("betas", betas_t), ("trans", trans_t)):
            if not torch.isfinite(t).all():
                raise ValueError(f"{name} holds NaN or infinite values")
        return pose_t, betas_t, trans_t

    def _shaped(self, betas_B10):
        """(B, V, 3) the template deformed by betas; computed once when all rows agree."""
        if _is_tensor(betas_B10):
            t = self._t
            if betas_B10.shape[0] > 1 and bool((betas_B10 == betas_B10[:1]).all()):
                one = t.v_template + (t.shapedirs @ betas_B10[0]).view(-1, 3)
                return one.unsqueeze(0).expand(betas_B10.shape[0], -1, -1)
            return t.v_template + (betas_B10 @ t.shapedirs.T).view(betas_B10.shape[0], -1, 3)
        b = betas_B10.shape[0]
        rows = betas_B10[:1] if b > 1 and (betas_B10 == betas_B10[:1]).all() else betas_B10
        # Each direction added in turn, elementwise: a row's sum is its own whatever the batch.
        v = np.broadcast_to(self._v_template.reshape(1, -1), (len(rows), self._shapedirs.shape[1])).copy()
        for k in range(NUM_BETAS):
            v += rows[:, k, None] * self._shapedirs[k]
        v = v.reshape(len(rows), -1, 3)
        return np.broadcast_to(v, (b,) + v.shape[1:]) if len(rows) < b else v

    def _rest(self, shaped, betas_B10, B: int, as_torch: bool):
        """Either route's rest bodies: v_shaped (B, V, 3) and joints_rest (B, 24, 3), from
        ``shaped`` (checked to hold B bodies) or else from betas (one regression when all B rows
        share a shape, ``_shaped``'s zero-stride batch)."""
        if shaped is not None:
            shaped = shaped.torch() if as_torch else shaped.numpy()
            if shaped.v_shaped.shape[0] != B:
                raise ValueError(f"shaped holds {shaped.v_shaped.shape[0]} bodies, pose {B}")
            return shaped.v_shaped, shaped.joints_rest
        v_shaped = self._shaped(betas_B10)
        if B > 1 and (v_shaped.stride(0) if as_torch else v_shaped.strides[0]) == 0:
            one = self._regress(v_shaped[:1])
            return v_shaped, one.expand(B, -1, -1) if as_torch else np.broadcast_to(one, (B, NUM_JOINTS, 3))
        return v_shaped, self._regress(v_shaped)

    def _regress(self, v_BV3):
        # v[b, idx[j,k]] * w[j,k] -> J[b, j]
        if _is_tensor(v_BV3):
            import torch
            return torch.einsum("bjkc,jk->bjc", v_BV3[:, self._t.jreg_idx], self._t.jreg_w)
        return (v_BV3[:, self._jreg_idx] * self._jreg_w[None, :, :, None]).sum(axis=2)

    # -- public --------------------------------------------------------------------------

    def shape(self, betas) -> "ShapedBodies":
        """Shape B bodies once, to pose them many times: betas (B, 10) -> ShapedBodies (numpy;
        the torch route takes them too)."""
        betas = np.atleast_2d(np.asarray(betas, np.float32))
        _, betas_B10, _ = self._as_arrays(np.zeros((len(betas), NUM_JOINTS, 3), np.float32), betas, None)
        v_shaped = np.ascontiguousarray(self._shaped(betas_B10))
        return ShapedBodies(v_shaped, self._regress(v_shaped))

    def forward(self, pose, betas=None, trans=None, shaped: "ShapedBodies | None" = None):
        """Pose the body.

        Parameters
        ----------
        pose : (B, 24, 3) or (B, 72) float, axis-angle radians, global orientation first
        betas : (B, 10) or (10,) float, or None for zeros
        trans : (B, 3) float metres, or None for zeros
        shaped : the bodies already shaped by ``shape`` (B of them; ``betas`` is then ignored)

        Returns
        -------
        vertices : (B, V, 3) float32 metres
        joints : (B, 24, 3) float32 metres
            numpy when ``pose`` is numpy, torch (differentiable) when it is a tensor.
        """
        return self._pose(pose, betas, trans, shaped, skin=True)

    def joints(self, pose, betas=None, trans=None, shaped: "ShapedBodies | None" = None):
        """Posed joints (B, 24, 3) only, as ``forward`` gives them, without skinning the mesh.

        Far cheaper than ``forward``: the capture uses it to find where people are before
        deciding whose mesh a sweep sector needs.
        """
        return self._pose(pose, betas, trans, shaped, skin=False)

    def _pose(self, pose, betas, trans, shaped, skin: bool):
        if _is_tensor(pose):
            return self._pose_torch(pose, betas, trans, shaped, skin)
        pose_B243, betas_B10, trans_B3 = self._as_arrays(pose, None if shaped is not None else betas, trans)
        B = pose_B243.shape[0]
        v_shaped, joints_rest = self._rest(shaped, betas_B10, B, as_torch=False)
        rot = skinning.rodrigues(pose_B243.reshape(-1, 3)).reshape(B, NUM_JOINTS, 3, 3)  # float64
        joints, rel = skinning.rigid_chain(rot, joints_rest, PARENTS)  # (B, 24, 3), (B, 24, 3, 4)
        joints = (joints + trans_B3[:, None]).astype(np.float32)
        if not skin:
            return joints
        verts = np.empty((B, self.num_vertices, 3), np.float32)
        for lo in range(0, B, _SKIN_CHUNK):
            rows = slice(lo, lo + _SKIN_CHUNK)
            v_posed = v_shaped[rows]
            if self._posedirs is not None:
                feat = (rot[rows, 1:] - np.eye(3)).astype(np.float32).reshape(len(v_posed), -1)  # (b, 207)
                # einsum, not BLAS: a row's sum in a fixed order, whatever the batch and threads
                v_posed = v_posed + np.einsum("bk,kn->bn", feat, self._posedirs).reshape(len(v_posed), -1, 3)
            self._skinner(rel[rows], v_posed, trans_B3[rows], out=verts[rows])
        return verts, joints

    def _pose_torch(self, pose, betas, trans, shaped, skin: bool):
        """The torch route: smplx's kinematics, differentiable (bmlicap trains through it)."""
        import torch
        from smplx.lbs import batch_rigid_transform, batch_rodrigues

        t = self._t
        pose_B243, betas_B10, trans_B3 = self._as_batch(pose, None if shaped is not None else betas, trans)
        B = pose_B243.shape[0]
        with torch.inference_mode(False):
            v_shaped, joints_rest = self._rest(shaped, betas_B10, B, as_torch=True)
            rot = batch_rodrigues(pose_B243.reshape(-1, 3)).view(B, NUM_JOINTS, 3, 3)
            joints, rel = batch_rigid_transform(rot, joints_rest.contiguous(), t.parents)
            joints = joints + trans_B3[:, None]
            if not skin:
                return joints
            v_posed = v_shaped
            if t.posedirs is not None:
                feat = (rot[:, 1:] - torch.eye(3)).reshape(B, -1)  # (B, 207)
                v_posed = v_shaped + (feat @ t.posedirs).view(B, -1, 3)
            # W[v,j] * A[b,j,4,4] -> T[b,v,3,4]: only the top three rows are needed
            tf = (t.weights @ rel[:, :, :3, :].reshape(B, NUM_JOINTS, 12)).view(B, -1, 3, 4)
            verts = torch.einsum("bvij,bvj->bvi", tf[..., :3], v_posed) + tf[..., 3]
            verts = verts + trans_B3[:, None]
        return verts, joints

    __call__ = forward

    def forward_smplx(self, pose, betas=None, trans=None):
        """The same as ``forward`` through smplx's ``SMPL.forward`` unchanged (the reference);
        numpy in, numpy out, or tensors in, tensors out."""
        import torch
        is_numpy = not _is_tensor(pose)
        if is_numpy:
            pose, betas, trans = (torch.from_numpy(np.array(a)) for a in self._as_arrays(pose, betas, trans))
        pose_B243, betas_B10, trans_B3 = self._as_batch(pose, betas, trans)
        with torch.inference_mode(is_numpy):
            out = self.smplx_model(betas=betas_B10, global_orient=pose_B243[:, 0],
                                   body_pose=pose_B243[:, 1:].reshape(-1, 69), transl=trans_B3)
            verts, joints = out.vertices, out.joints[:, :NUM_JOINTS]
        if is_numpy:
            return verts.numpy(), joints.numpy()
        return verts, joints

    def rest_joints(self, betas=None) -> np.ndarray:
        """(24, 3) float32 joints of the unposed body in the canonical frame (y up, facing +z)."""
        b = np.zeros((1, NUM_BETAS), np.float32) if betas is None else np.asarray(betas, np.float32).reshape(1, -1)
        _, betas_B10, _ = self._as_arrays(np.zeros((1, NUM_JOINTS, 3), np.float32), b, None)
        return np.ascontiguousarray(self._regress(self._shaped(betas_B10))[0])

    def rest_vertices(self, betas=None) -> np.ndarray:
        """(V, 3) float32 vertices of the unposed body in the canonical frame."""
        verts, _ = self.forward(np.zeros((1, NUM_JOINTS, 3), np.float32),
                                None if betas is None else np.asarray(betas, np.float32).reshape(1, -1))
        return verts[0]


@functools.lru_cache(maxsize=4)
def _load_cached(path: str | None) -> Body:
    if path is None:
        from simlidar import default_body
        return Body(default_body.load(), BodySource("default", None))
    return Body(read_smpl_file(path), BodySource("smpl", path))


def load_body(smpl_path: str | os.PathLike | None = None) -> Body:
    """The body to simulate: a licensed SMPL file (``smpl_path``, else ``$SMPL_MODEL_DIR``), else
    the embedded Anny-derived default (built on first use, then cached). Memoised per process.
    """
    p = resolve_smpl_path(smpl_path)
    return _load_cached(None if p is None else str(p.resolve()))
