"""The body layer: SMPL semantics of the default body, the fast path against smplx, SMPL files."""
import copyreg
import pickle
import sys
import types

import numpy as np
import pytest
import trimesh

from simlidar.body import Body, BodyModelError, BodySource, load_body, read_smpl_file
from simlidar.skeleton import JOINT_INDEX as J, NUM_JOINTS


def _pose(**rotations):
    pose = np.zeros((1, NUM_JOINTS, 3), np.float32)
    for name, aa in rotations.items():
        pose[0, J[name]] = aa
    return pose


def test_documented_shapes(body):
    v, j = body.forward(np.zeros((5, 24, 3)), np.zeros((5, 10)), np.zeros((5, 3)))
    assert v.shape == (5, body.num_vertices, 3) and v.dtype == np.float32
    assert j.shape == (5, 24, 3)
    assert body.faces.shape[1] == 3 and body.faces.max() < body.num_vertices
    assert body.part_labels.shape == (body.num_vertices,)
    assert set(np.unique(body.part_labels)) == set(range(24)), "every SMPL part owns vertices"


def test_rest_pose_is_smpl_t_pose(body):
    v, j = body.rest_vertices(), body.rest_joints()
    height = v[:, 1].max() - v[:, 1].min()
    assert 1.55 < height < 1.85
    # y up: head above pelvis above ankles; left at +x; facing +z (toes ahead of ankles).
    assert j[J["head"], 1] > j[J["pelvis"], 1] > j[J["left_knee"], 1] > j[J["left_ankle"], 1]
    assert j[J["left_hip"], 0] > 0 > j[J["right_hip"], 0]
    assert j[J["left_foot"], 2] > j[J["left_ankle"], 2] + 0.08
    # T-pose: the arm chain is horizontal and runs along the lateral axis.
    arm = j[[J["left_shoulder"], J["left_elbow"], J["left_wrist"], J["left_hand"]]]
    assert np.ptp(arm[:, 1]) < 0.01 and np.ptp(arm[:, 2]) < 0.01
    assert np.all(np.diff(arm[:, 0]) > 0.05)
    # Left-right mirror symmetry of the skeleton.
    from simlidar.skeleton import MIRROR
    mirrored = j[MIRROR] * np.array([-1, 1, 1])
    assert np.abs(mirrored - j).max() < 1e-3


@pytest.mark.parametrize("betas", [np.zeros(10), np.array([2.0, -2, 1, 0, 0, 0, 0, 0, 0, 0]),
                                   np.array([-2.0, 2, -1, 1, 0, 0, 0, 0, 0, 0])])
def test_joints_inside_mesh(body, betas):
    v = body.rest_vertices(betas)
    mesh = trimesh.Trimesh(v, body.faces, process=False)
    assert mesh.is_watertight
    inside = mesh.contains(body.rest_joints(betas))
    assert inside.all(), f"joints outside the mesh: {np.flatnonzero(~inside)}"


def test_flexed_left_elbow_brings_the_forearm_forward(body):
    _, rest = body.forward(_pose())
    _, bent = body.forward(_pose(left_elbow=(0, -np.pi / 2, 0)))
    fore = bent[0, J["left_wrist"]] - bent[0, J["left_elbow"]]
    assert fore[2] > 0.2 and abs(fore[0]) < 0.03, "forearm should point forward (+z)"
    np.testing.assert_allclose(bent[0, J["right_wrist"]], rest[0, J["right_wrist"]], atol=1e-6)


def test_raised_right_arm_points_up(body):
    _, up = body.forward(_pose(right_shoulder=(0, 0, -np.pi / 2)))
    arm = up[0, J["right_wrist"]] - up[0, J["right_shoulder"]]
    assert arm[1] > 0.45 and abs(arm[0]) < 0.03
    vup, _ = body.forward(_pose(right_shoulder=(0, 0, -np.pi / 2)))
    hand = vup[0, body.part_labels == J["right_hand"]]
    assert hand[:, 1].min() > up[0, J["head"], 1], "the raised hand is above the head joint"


def test_bent_left_knee_sends_the_shin_back(body):
    _, bent = body.forward(_pose(left_knee=(np.pi / 2, 0, 0)))
    shin = bent[0, J["left_ankle"]] - bent[0, J["left_knee"]]
    assert shin[2] < -0.3 and abs(shin[1]) < 0.05, "flexed knee: shin points backward (-z)"


def test_betas_change_height_plausibly(body):
    heights = []
    for b0 in (-2.0, 0.0, 2.0):
        v = body.rest_vertices(np.r_[b0, np.zeros(9)])
        heights.append(np.ptp(v[:, 1]))
    assert abs(heights[2] - heights[0]) > 0.1, "the first shape direction should move stature"
    assert all(1.3 < h < 2.15 for h in heights)


def test_fast_path_equals_smplx(body, rng):
    pose = rng.normal(0, 0.4, (6, 24, 3)).astype(np.float32)
    betas = rng.normal(0, 1, (6, 10)).astype(np.float32)
    trans = rng.normal(0, 2, (6, 3)).astype(np.float32)
    for b in (betas, betas[0]):
        v, j = body.forward(pose, b, trans)
        bb = b if b.ndim == 2 else np.tile(b, (6, 1))
        v_ref, j_ref = body.forward_smplx(pose, bb, trans)
        np.testing.assert_allclose(v, v_ref, atol=2e-5)
        np.testing.assert_allclose(j, j_ref, atol=2e-5)


def test_torch_path_is_differentiable(body):
    import torch
    pose = torch.zeros(2, 24, 3, requires_grad=True)
    v, j = body.forward(pose, torch.zeros(2, 10), torch.zeros(2, 3))
    assert isinstance(v, torch.Tensor)
    j[:, J["left_wrist"], 2].sum().backward()
    assert pose.grad[:, J["left_elbow"]].abs().sum() > 0


def test_translation_and_root_rotation_are_rigid(body, rng):
    pose = rng.normal(0, 0.3, (1, 24, 3)).astype(np.float32)
    v0, j0 = body.forward(pose)
    v1, j1 = body.forward(pose, None, np.array([[1.0, 2.0, 3.0]], np.float32))
    np.testing.assert_allclose(v1 - v0, np.broadcast_to([1, 2, 3], v0.shape), atol=1e-5)
    # Edge lengths are preserved under a pure root rotation.
    p2 = pose.copy(); p2[0, 0] = (0.3, -1.2, 0.5)
    p1 = pose.copy(); p1[0, 0] = 0
    va, _ = body.forward(p1); vb, _ = body.forward(p2)
    e = body.faces[:, :2]
    la = np.linalg.norm(va[0, e[:, 0]] - va[0, e[:, 1]], axis=1)
    lb = np.linalg.norm(vb[0, e[:, 0]] - vb[0, e[:, 1]], axis=1)
    np.testing.assert_allclose(la, lb, atol=1e-5)


@pytest.mark.parametrize("kwargs,msg", [
    (dict(pose=np.zeros((2, 23, 3))), "pose has shape"),
    (dict(pose=np.zeros((2, 24, 3)), betas=np.zeros((3, 10))), "betas has shape"),
    (dict(pose=np.full((1, 24, 3), np.nan)), "NaN"),
])
def test_bad_input(body, kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        body.forward(**kwargs)


# ----------------------------------------------------------------------------- SMPL files

def _tiny_smpl_arrays(body):
    """The default body's arrays in official SMPL layout (a stand-in for the licensed file)."""
    from simlidar import default_body
    d = default_body.load()
    nv = d["v_template"].shape[0]
    rng = np.random.default_rng(0)
    return dict(v_template=d["v_template"].astype(np.float64), shapedirs=d["shapedirs"].astype(np.float64),
                posedirs=rng.normal(0, 1e-3, (nv, 3, 207)), J_regressor=d["J_regressor"].astype(np.float64),
                weights=d["weights"].astype(np.float64), kintree_table=d["kintree_table"], f=d["f"].astype(np.uint32))


def test_official_pkl_with_chumpy_loads_without_chumpy(body, tmp_path, monkeypatch):
    import scipy.sparse
    arrays = _tiny_smpl_arrays(body)

    # Make a pickle that refers to chumpy.ch.Ch, as the official files do, then remove the
    # fake module so the loader must cope without chumpy installed.
    ch_mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

        def __reduce__(self):
            return (copyreg._reconstructor, (Ch, object, None), {"x": self.x})

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch_mod.Ch = Ch
    monkeypatch.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch_mod)
    obj = dict(arrays)
    for k in ("v_template", "shapedirs", "posedirs", "weights"):
        obj[k] = Ch(arrays[k])
    obj["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    obj["bs_style"] = "lbs"
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(obj, protocol=2))
    monkeypatch.delitem(sys.modules, "chumpy.ch")
    monkeypatch.delitem(sys.modules, "chumpy")

    data = read_smpl_file(path)
    np.testing.assert_allclose(data["posedirs"], arrays["posedirs"])
    smpl = Body(data, BodySource("smpl", str(path)))
    pose = np.random.default_rng(1).normal(0, 0.4, (3, 24, 3)).astype(np.float32)
    v, j = smpl.forward(pose)
    v_ref, j_ref = smpl.forward_smplx(pose)
    np.testing.assert_allclose(v, v_ref, atol=2e-5)  # with pose correctives this time
    assert np.abs(v - body.forward(pose)[0]).max() > 1e-4, "posedirs must take effect"

    monkeypatch.setenv("SMPL_MODEL_DIR", str(tmp_path))
    assert load_body().source.kind == "smpl"


def test_malicious_pickle_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            import os
            return (os.system, ("echo pwned",))
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": Evil()}))
    with pytest.raises(BodyModelError, match="refusing"):
        read_smpl_file(path)


def test_npz_and_bad_files(body, tmp_path):
    arrays = _tiny_smpl_arrays(body)
    np.savez(tmp_path / "SMPL_NEUTRAL.npz", **arrays)
    assert read_smpl_file(tmp_path / "SMPL_NEUTRAL.npz")["v_template"].shape == arrays["v_template"].shape
    np.savez(tmp_path / "wrong.npz", v_template=arrays["v_template"])
    with pytest.raises(BodyModelError, match="lacks"):
        read_smpl_file(tmp_path / "wrong.npz")
    (tmp_path / "broken.pkl").write_bytes(b"not a pickle")
    with pytest.raises(BodyModelError, match="unreadable"):
        read_smpl_file(tmp_path / "broken.pkl")
    with pytest.raises(BodyModelError, match="does not exist"):
        load_body(tmp_path / "nope.pkl")
    with pytest.raises(BodyModelError, match="no SMPL model in folder"):
        load_body(tmp_path / "empty_dir_that_exists" if (tmp_path / "empty_dir_that_exists").mkdir() is None else None)


def test_shaped_bodies_pose_as_forward_does(body, rng):
    betas = rng.normal(0, 1, (3, 10)).astype(np.float32)
    pose = rng.normal(0, 0.3, (3, 24, 3)).astype(np.float32)
    trans = rng.normal(0, 1, (3, 3)).astype(np.float32)
    shaped = body.shape(betas)
    v, j = body.forward(pose, betas, trans)
    v2, j2 = body.forward(pose, trans=trans, shaped=shaped)
    np.testing.assert_allclose(v2, v, atol=1e-6)
    np.testing.assert_allclose(body.joints(pose, trans=trans, shaped=shaped), j, atol=1e-6)
    np.testing.assert_allclose(body.joints(pose, betas, trans), j, atol=1e-6)
    sub = shaped.take([2, 0])
    v3, _ = body.forward(pose[[2, 0]], trans=trans[[2, 0]], shaped=sub)
    np.testing.assert_allclose(v3, v[[2, 0]], atol=1e-6)


def test_each_body_of_a_batch_is_its_own_arithmetic(body, rng):
    """The capture skins a whole sweep's people in one batch where it made one a sector: a
    body's vertices do not depend on the others in its batch, bit for bit (the numpy route,
    which the capture takes; torch's one thread around it, as the capture runs it)."""
    import torch

    from simlidar.threads import torch_threads
    pose = rng.normal(0.0, 0.3, (7, NUM_JOINTS, 3)).astype(np.float32)
    trans = rng.normal(0.0, 2.0, (7, 3)).astype(np.float32)
    shaped = body.shape(rng.normal(0.0, 1.0, (3, 10)).astype(np.float32))
    who = [0, 2, 1, 1, 0, 2, 2]
    with torch_threads(1), torch.inference_mode():
        v_all, _ = body.forward(pose, trans=trans, shaped=shaped.take(who))
        for rows in ([0], [3], [6], [1, 4], [5, 2, 0]):
            v, _ = body.forward(pose[rows], trans=trans[rows], shaped=shaped.take([who[i] for i in rows]))
            assert np.array_equal(v, v_all[rows]), rows


# ----------------------------------------------------------------------------- the numpy route

def test_numpy_route_is_the_torch_route_to_float32_rounding(body):
    """The numpy route (numpy in) against the torch route (tensors in) over 320 poses and shapes:
    float32 rounding apart, the same bodies. Measured: 4.8e-7 m at the origin; 1.9e-6 m, one
    float32 step, with trans up to 30 m."""
    import torch
    rng = np.random.default_rng(7)
    worst = {"origin": 0.0, "far": 0.0}
    for _ in range(20):
        pose = rng.normal(0.0, 0.8, (16, NUM_JOINTS, 3)).astype(np.float32)
        betas = rng.normal(0.0, 1.5, (16, 10)).astype(np.float32)
        trans = rng.uniform(-30.0, 30.0, (16, 3)).astype(np.float32)
        for where, t in (("origin", None), ("far", trans)):
            v, j = body.forward(pose, betas, t)
            with torch.inference_mode():
                vt, jt = body.forward(torch.from_numpy(pose), torch.from_numpy(betas),
                                      None if t is None else torch.from_numpy(t))
            assert isinstance(v, np.ndarray) and v.dtype == np.float32 and j.dtype == np.float32
            worst[where] = max(worst[where], float(np.abs(v - vt.numpy()).max()), float(np.abs(j - jt.numpy()).max()))
            np.testing.assert_array_equal(body.joints(pose, betas, t), j)
    assert worst["origin"] <= 1e-6, worst  # metres
    assert worst["far"] <= 4e-6, worst  # two float32 steps at 30 m


def test_skinning_steps_equal_smplx_in_float64(rng):
    """Each step of the numpy route against smplx's own function run in float64: the same
    arithmetic, so equal to 1e-12."""
    import torch
    from smplx.lbs import batch_rigid_transform, batch_rodrigues

    from simlidar import skinning
    from simlidar.skeleton import PARENTS
    aa = rng.normal(0.0, 1.0, (6 * NUM_JOINTS, 3))
    aa[:3] = 0.0  # the identity, through smplx's 1e-8
    aa[3] = (np.pi - 1e-6, 0.0, 0.0)  # near a half turn
    rot = skinning.rodrigues(aa)
    np.testing.assert_allclose(rot, batch_rodrigues(torch.from_numpy(aa)).numpy(), rtol=0, atol=1e-12)
    rest = rng.normal(0.0, 0.3, (6, NUM_JOINTS, 3))
    joints, rel = skinning.rigid_chain(rot.reshape(6, NUM_JOINTS, 3, 3), rest, PARENTS)
    joints_t, rel_t = batch_rigid_transform(torch.from_numpy(rot.reshape(6, NUM_JOINTS, 3, 3)),
                                            torch.from_numpy(rest), torch.from_numpy(PARENTS), dtype=torch.float64)
    np.testing.assert_allclose(joints, joints_t.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rel, rel_t.numpy()[:, :, :3], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rel_t.numpy()[:, :, 3], np.broadcast_to([0, 0, 0, 1], (6, NUM_JOINTS, 4)))


def test_skinner_equals_the_dense_weighted_sum(body, rng):
    """The sparse skinning against the plain dense sum over all joints, in float64."""
    from simlidar import default_body, skinning
    weights = default_body.load()["weights"].astype(np.float64)  # (V, 24)
    tf = rng.normal(0.0, 1.0, (3, NUM_JOINTS, 3, 4))
    v = rng.normal(0.0, 0.5, (3, body.num_vertices, 3)).astype(np.float32)
    got = skinning.Skinner(weights)(tf, v)
    blended = np.einsum("vj,bjic->bvic", weights, tf.astype(np.float32).astype(np.float64))  # (B, V, 3, 4)
    want = np.einsum("bvic,bvc->bvi", blended[..., :3], v) + blended[..., 3]
    assert got.shape == (3, body.num_vertices, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5)


def test_long_batches_are_skinned_in_chunks_alike(body, rng):
    """More bodies than one chunk: each comes out as it does alone, bit for bit."""
    from simlidar.body import _SKIN_CHUNK
    n = 2 * _SKIN_CHUNK + 3
    pose = rng.normal(0.0, 0.3, (n, NUM_JOINTS, 3)).astype(np.float32)
    betas = rng.normal(0.0, 1.0, (n, 10)).astype(np.float32)
    v_all, j_all = body.forward(pose, betas)
    for i in (0, _SKIN_CHUNK - 1, _SKIN_CHUNK, n - 1):
        v, j = body.forward(pose[i:i + 1], betas[i:i + 1])
        assert np.array_equal(v[0], v_all[i]) and np.array_equal(j[0], j_all[i]), i


def test_shaped_bodies_cross_routes(body, rng):
    """Bodies shaped once (numpy) pose through either route; the torch route gives tensors."""
    import torch
    betas = rng.normal(0.0, 1.0, (2, 10)).astype(np.float32)
    pose = rng.normal(0.0, 0.3, (2, NUM_JOINTS, 3)).astype(np.float32)
    shaped = body.shape(betas)
    assert isinstance(shaped.v_shaped, np.ndarray) and shaped.joints_rest.shape == (2, NUM_JOINTS, 3)
    v, j = body.forward(pose, betas)
    vt, jt = body.forward(torch.from_numpy(pose), shaped=shaped)
    assert isinstance(vt, torch.Tensor)
    np.testing.assert_allclose(vt.detach().numpy(), v, atol=1e-6)
    jt2 = body.joints(torch.from_numpy(pose[[1, 0]]), shaped=shaped.take([1, 0], vertices=False))
    np.testing.assert_allclose(jt2.detach().numpy(), j[[1, 0]], atol=1e-6)
    back = shaped.torch().numpy()
    assert np.array_equal(back.v_shaped, shaped.v_shaped) and np.array_equal(back.joints_rest, shaped.joints_rest)


def test_the_simulator_runs_without_torch():
    """A generator's sequence, start to end, imports neither torch nor smplx (1.3 s of every
    start-up); the scoped thread count and the workers' initializer leave an unloaded torch
    unloaded."""
    import subprocess
    code = ("import sys; from simlidar.generate import GenerateConfig, Generator, _init_worker; "
            "from simlidar.threads import torch_threads; "
            "gen = Generator(GenerateConfig(sequences=1, frames=2, points=16)); gen.sequence(0); "
            "_init_worker(); torch_threads(2).__enter__().__exit__(); "
            "print(sorted(m for m in ('torch', 'smplx') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"
