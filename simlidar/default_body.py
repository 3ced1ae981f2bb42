"""The embedded default body: an SMPL-format model derived from Anny's free mesh and rig.

SMPL itself is licensed and cannot ship, so when no SMPL file is given we build an SMPL-format
model (the arrays smplx's ``data_struct`` takes) from Anny (Apache-2.0 code, CC0 MakeHuman assets):

1. Anny's rest mesh (z up, facing -y, A-pose) for its default phenotype is posed into SMPL's
   T-pose with Anny's own linear blend skinning: upper arms, forearms and hands are rotated
   so that shoulder -> elbow -> wrist -> knuckles run along the body's lateral axis.
2. Coordinates are carried into SMPL's canonical frame: (x, y, z)_smpl = (x, z, -y)_anny.
3. Anny's 104 bones are merged onto SMPL's 24 joints (`BONE_GROUPS`); a joint sits at the head
   of its group's first bone (`JOINT_ANCHORS`); skinning weights of a group are summed.
4. Many adult phenotypes are sampled and T-posed the same way; PCA of their vertices gives 10
   shape directions ordered by explained variance, scaled so that betas ~ N(0, 1) spans the
   sampled population.
5. A sparse, convex joint regressor is fitted over those samples, so joints follow shape.

The result is cached as one ``.npz`` (``cache_dir()``) and loaded in well under a second.
The pose-corrective blend shapes (``posedirs``) are zero: Anny has none.
"""
from __future__ import annotations

import os
import pathlib
import sys
import time

import numpy as np

from simlidar.skeleton import JOINT_NAMES, NUM_BETAS, NUM_JOINTS, PARENTS

# Bump when the derivation changes, so stale caches are rebuilt rather than silently reused.
BUILD_VERSION = 1
BUILD_SEED = 20261214
NUM_SHAPE_SAMPLES = 256
# Candidate vertices per joint for the regressor: enough to surround the joint on all sides.
REGRESSOR_CANDIDATES = 400
# Regressor weights below this are dropped: they move a joint by well under a millimetre.
REGRESSOR_MIN_WEIGHT = 1e-3

# Anny bones (without the side suffix where one is given) merged onto each SMPL joint.
_SIDE_GROUPS = {
    "hip": ["upperleg01", "upperleg02"],
    "knee": ["lowerleg01", "lowerleg02"],
    "ankle": ["foot"],
    "foot": [f"toe{i}-{k}" for i in range(1, 6) for k in (1, 2, 3) if not (i == 1 and k == 3)],
    "collar": ["clavicle", "shoulder01"],
    "shoulder": ["upperarm01", "upperarm02"],
    "elbow": ["lowerarm01", "lowerarm02"],
    "wrist": ["wrist"] + [f"metacarpal{i}" for i in range(1, 5)],
    "hand": [f"finger{i}-{k}" for i in range(1, 6) for k in (1, 2, 3)],
}
_CENTRE_GROUPS = {
    "pelvis": ["root", "pelvis.L", "pelvis.R", "spine05"],
    "spine1": ["spine04", "spine03"],
    "spine2": ["spine02"],
    "spine3": ["spine01"],
    "neck": ["neck01", "neck02", "neck03"],
    "head": ["head", "eye.L", "eye.R"],
}


def bone_groups() -> dict[str, list[str]]:
    """SMPL joint name -> the Anny bone labels whose skinning it inherits."""
    groups: dict[str, list[str]] = {}
    for name in JOINT_NAMES:
        if name in _CENTRE_GROUPS:
            groups[name] = list(_CENTRE_GROUPS[name])
        else:
            side, part = name.split("_", 1)
            suffix = ".L" if side == "left" else ".R"
            groups[name] = [b + suffix for b in _SIDE_GROUPS[part]]
    return groups


def _joint_anchor_bones(name: str) -> list[str]:
    """Bones whose rest heads are averaged to place an SMPL joint."""
    if name.endswith("_collar"):
        # Anny's clavicle starts at the sternum; SMPL's collar pivots half-way to the shoulder.
        return bone_groups()[name]
    sfx = ".L" if name.startswith("left") else ".R"
    if name.endswith("_foot"):
        return [f"toe{i}-1{sfx}" for i in range(1, 6)]
    if name.endswith("_hand"):
        return [f"finger{i}-1{sfx}" for i in range(2, 6)]
    return bone_groups()[name][:1]


def cache_dir() -> pathlib.Path:
    """Where derived models are cached: ``$SIMLIDAR_CACHE_DIR``, else ``~/.cache/simlidar``."""
    return pathlib.Path(os.environ.get("SIMLIDAR_CACHE_DIR", pathlib.Path.home() / ".cache" / "simlidar"))


def cache_path() -> pathlib.Path:
    return cache_dir() / f"default_body_v{BUILD_VERSION}.npz"


def _anny_to_smpl(x: np.ndarray) -> np.ndarray:
    """(..., 3) Anny frame (z up, facing -y) -> SMPL canonical frame (y up, facing +z)."""
    return np.stack([x[..., 0], x[..., 2], -x[..., 1]], axis=-1)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:
        raise ValueError("cannot align opposite directions without a chosen axis")
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


class _AnnyRig:
    """Anny's rest geometry for a batch of phenotypes, and its linear blend skinning."""

    def __init__(self, model, phenotypes: np.ndarray):
        import torch

        self.labels = list(model.bone_labels)
        self.parents = np.asarray(model.bone_parents, dtype=np.int64)
        self.index = {n: i for i, n in enumerate(self.labels)}
        kwargs = {k: torch.as_tensor(phenotypes[:, i], dtype=torch.float32)
                  for i, k in enumerate(("gender", "age", "muscle", "weight", "height", "proportions"))}
        with torch.no_grad():
            out = model(phenotype_kwargs=kwargs)
        self.vertices = out["rest_vertices"].double().cpu().numpy()  # (N, V, 3)
        self.heads = out["rest_bone_heads"].double().cpu().numpy()  # (N, NB, 3)
        vbi = model.vertex_bone_indices.cpu().numpy().astype(np.int64)  # (V, 9)
        vbw = model.vertex_bone_weights.double().cpu().numpy()  # (V, 9)
        dense = np.zeros((vbi.shape[0], len(self.labels)))
        np.add.at(dense, (np.arange(vbi.shape[0])[:, None], vbi), vbw)
        self.weights = dense / dense.sum(1, keepdims=True)  # (V, NB)
        self.faces = model.get_triangular_faces().cpu().numpy().astype(np.int64)

    def head(self, label: str) -> np.ndarray:
        """(N, 3) rest head of one bone."""
        return self.heads[:, self.index[label]]

    def t_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Pose every sample into SMPL's T-pose (arms along the lateral axis, in Anny's frame).

        Returns vertices (N, V, 3) and bone heads (N, NB, 3), both posed.
        """
        n, nb = self.heads.shape[:2]
        rot = np.tile(np.eye(3), (n, nb, 1, 1))  # per-bone rotation about its head, world axes
        for side, lateral in ((".L", np.array([1.0, 0, 0])), (".R", np.array([-1.0, 0, 0]))):
            knuckles = np.mean([self.head(f"finger{i}-1{side}") for i in range(2, 6)], axis=0)
            chain = [
                ("upperarm01" + side, self.head("lowerarm01" + side) - self.head("upperarm01" + side)),
                ("lowerarm01" + side, self.head("wrist" + side) - self.head("lowerarm01" + side)),
                ("wrist" + side, knuckles - self.head("wrist" + side)),
            ]
            for s in range(n):
                so_far = np.eye(3)  # accumulated rotation of the chain above this bone
                for label, direction in chain:
                    posed = so_far @ direction[s]
                    world = _rotation_between(posed, lateral)
                    # Expressed in the parent's posed frame so that the chain composes.
                    rot[s, self.index[label]] = so_far.T @ world @ so_far
                    so_far = world @ so_far
        return self._skin(rot)

    def _skin(self, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, nb = self.heads.shape[:2]
        glob_r = np.zeros((n, nb, 3, 3))
        glob_t = np.zeros((n, nb, 3))
        # Anny lists parents before children, so one pass in index order suffices.
        for b in range(nb):
            h = self.heads[:, b]
            local_t = h - np.einsum("nij,nj->ni", rot[:, b], h)  # T(h) R T(-h)
            p = self.parents[b]
            if p < 0:
                glob_r[:, b], glob_t[:, b] = rot[:, b], local_t
            else:
                glob_r[:, b] = glob_r[:, p] @ rot[:, b]
                glob_t[:, b] = np.einsum("nij,nj->ni", glob_r[:, p], local_t) + glob_t[:, p]
        # Blend the transforms first (W[v,b] * R[n,b] -> M[n,v]): blending the posed points
        # per bone would need an (N, V, NB, 3) array of several GB.
        blend_r = np.einsum("vb,nbij->nvij", self.weights, glob_r)
        blend_t = np.einsum("vb,nbi->nvi", self.weights, glob_t)
        posed = np.einsum("nvij,nvj->nvi", blend_r, self.vertices) + blend_t
        heads = np.einsum("nbij,nbj->nbi", glob_r, self.heads) + glob_t
        return posed, heads


# Stature of Anny's young adults, read off its mesh: about 1.909 m at gender 0 (male) and height
# slider 0.5, 0.14 m less at gender 1 (female), and 1.09 m more per unit of the height slider.
_STATURE_AT_MID = 1.909
_STATURE_PER_GENDER = -0.14
_STATURE_PER_SLIDER = 1.09
# Adult statures (metres): men about 1.76 +- 0.07, women about 1.63 +- 0.065.
_STATURE_MALE, _STATURE_FEMALE, _STATURE_SD = 1.76, 1.63, 0.07


def _height_slider(stature: np.ndarray, gender: np.ndarray) -> np.ndarray:
    """Anny's height slider that gives the wanted stature (m) for a gender in 0..1."""
    return 0.5 + (stature - _STATURE_AT_MID - _STATURE_PER_GENDER * gender) / _STATURE_PER_SLIDER


def _sample_phenotypes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 6) adult phenotypes: gender, age, muscle, weight, height, proportions in Anny's 0..1.

    Anny's age anchors are newborn -1/3, baby 0, child 1/3, young 2/3, old 1: adults are 2/3..0.9.
    Stature is drawn from adult statistics rather than a uniform slider, which would span
    1.4-2.2 m; girth sliders are trimmed, since their extremes reach caricatures.
    """
    ph = np.empty((n, 6))
    gender = rng.uniform(0.0, 1.0, n)
    mean = _STATURE_MALE + (_STATURE_FEMALE - _STATURE_MALE) * gender
    stature = mean + _STATURE_SD * np.clip(rng.standard_normal(n), -2.5, 2.5)
    ph[:, 0] = gender
    ph[:, 1] = rng.uniform(2 / 3, 0.9, n)
    ph[:, 2] = rng.uniform(0.15, 0.85, n)  # muscle
    ph[:, 3] = rng.uniform(0.15, 0.85, n)  # weight
    ph[:, 4] = _height_slider(stature, gender)
    ph[:, 5] = rng.uniform(0.15, 0.85, n)  # proportions
    return ph


# The template: a young adult midway between Anny's male and female anchors, 1.70 m tall.
TEMPLATE_PHENOTYPE = np.array([0.5, 2 / 3, 0.5, 0.5, float(_height_slider(np.array(1.70), np.array(0.5))), 0.5])


def _fit_joint_regressor(verts: np.ndarray, joints: np.ndarray, template: np.ndarray,
                         template_joints: np.ndarray) -> np.ndarray:
    """Sparse convex weights over vertices reproducing each joint across shapes.

    verts (N, V, 3), joints (N, 24, 3) -> regressor (24, V), rows summing to 1, non-negative.
    """
    from scipy.optimize import nnls

    n, v = verts.shape[:2]
    reg = np.zeros((NUM_JOINTS, v))
    for j in range(NUM_JOINTS):
        dist = np.linalg.norm(template - template_joints[j], axis=1)
        cand = np.argsort(dist)[:REGRESSOR_CANDIDATES]
        a = verts[:, cand].transpose(0, 2, 1).reshape(n * 3, -1)  # (N*3, K)
        b = joints[:, j].reshape(n * 3)
        # A heavily weighted row enforces sum(w) = 1, which makes the regressor move with the body.
        lam = 100.0
        a = np.vstack([a, lam * np.ones((1, cand.size))])
        b = np.concatenate([b, [lam]])
        w, _ = nnls(a, b, maxiter=50 * cand.size)
        w[w < REGRESSOR_MIN_WEIGHT] = 0
        reg[j, cand] = w / w.sum()
    return reg


def build(log=None) -> dict[str, np.ndarray]:
    """Derive the SMPL-format default body from Anny. Deterministic; takes about a minute or two.

    Returns the arrays of smplx's ``data_struct`` (``v_template`` (V,3), ``shapedirs`` (V,3,10),
    ``J_regressor`` (24,V), ``weights`` (V,24), ``kintree_table`` (2,24), ``f`` (F,3)) plus
    ``part_labels`` (V,), ``explained_variance`` (10,) and provenance fields.
    """
    log = log or (lambda msg: print(f"[simlidar.default_body] {msg}", file=sys.stderr, flush=True))
    t0 = time.time()
    log("building the default body from Anny (once; cached afterwards) ...")
    import anny
    import torch

    # Anny's forward passes need no graph; the scope keeps the caller's grad mode intact, because
    # a global switch here broke every later backward pass on a machine with no cache.
    with torch.no_grad():
        log("loading Anny's mesh and rig (its first start takes about a minute) ...")
        model = anny.Anny()
        rng = np.random.default_rng(BUILD_SEED)
        phenotypes = np.vstack([TEMPLATE_PHENOTYPE, _sample_phenotypes(rng, NUM_SHAPE_SAMPLES)])
        log(f"posing the template and {NUM_SHAPE_SAMPLES} sampled adult shapes into SMPL's T-pose ...")
        rig = _AnnyRig(model, phenotypes)
        posed, heads = rig.t_pose()
        posed = _anny_to_smpl(posed)
        heads = _anny_to_smpl(heads)

        joints = np.zeros((len(phenotypes), NUM_JOINTS, 3))
        for j, name in enumerate(JOINT_NAMES):
            joints[:, j] = np.mean([heads[:, rig.index[b]] for b in _joint_anchor_bones(name)], axis=0)

        log("merging 104 bones' skinning onto SMPL's 24 joints ...")
        weights = np.zeros((rig.weights.shape[0], NUM_JOINTS))
        covered = set()
        for j, (name, bones) in enumerate(bone_groups().items()):
            for b in bones:
                weights[:, j] += rig.weights[:, rig.index[b]]
                covered.add(b)
        missing = [b for b in rig.labels if b not in covered]
        if missing:
            raise RuntimeError(f"Anny bones not mapped onto SMPL joints: {missing}")

        log("shape space: PCA over the sampled shapes ...")
        template = posed[0]
        samples = posed[1:]
        diff = (samples - template).reshape(NUM_SHAPE_SAMPLES, -1)
        _, sing, vt = np.linalg.svd(diff, full_matrices=False)
        total = float((sing**2).sum())
        scale = sing[:NUM_BETAS] / np.sqrt(NUM_SHAPE_SAMPLES)
        shapedirs = (vt[:NUM_BETAS] * scale[:, None]).reshape(NUM_BETAS, -1, 3).transpose(1, 2, 0)
        explained = sing[:NUM_BETAS] ** 2 / total

        log("fitting a sparse joint regressor over the sampled shapes ...")
        regressor = _fit_joint_regressor(posed, joints, template, joints[0])

        kintree = np.stack([PARENTS, np.arange(NUM_JOINTS)]).astype(np.int64)
        kintree[0, 0] = -1
        data = {
            "v_template": template.astype(np.float32),
            "shapedirs": shapedirs.astype(np.float32),
            "J_regressor": regressor.astype(np.float32),
            "weights": weights.astype(np.float32),
            "kintree_table": kintree,
            "f": rig.faces.astype(np.int64),
            "part_labels": weights.argmax(1).astype(np.int64),
            "explained_variance": explained.astype(np.float32),
            "template_joints": joints[0].astype(np.float32),
            "build_version": np.array(BUILD_VERSION),
            "build_seed": np.array(BUILD_SEED),
            "anny_version": np.array(getattr(anny, "__version__", "unknown")),
        }
    log(f"built in {time.time() - t0:.0f} s: {template.shape[0]} vertices, {rig.faces.shape[0]} triangles, "
        f"10 shape directions explaining {100 * explained.sum():.1f} % of the sampled variance")
    return data


def load(rebuild: bool = False) -> dict[str, np.ndarray]:
    """The default body's arrays, from the cache or built (and cached) when missing or stale."""
    path = cache_path()
    if path.exists() and not rebuild:
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError) as exc:
            print(f"[simlidar.default_body] cache {path} unreadable ({exc}); rebuilding", file=sys.stderr)
    data = build()
    from simlidar.atomic import atomic_path
    with atomic_path(path) as tmp:
        np.savez(tmp, **data)
    print(f"[simlidar.default_body] cached at {path}", file=sys.stderr)
    return data
