"""simlidar.rotations against scipy's independent implementation, and worked examples."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from simlidar import rotations as rot


@pytest.fixture
def aa():
    rng = np.random.default_rng(0)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, np.pi, size=(200, 1))
    # include the awkward ones: zero, tiny, exactly pi
    angle[:3, 0] = [0.0, 1e-9, np.pi]
    return axis * angle


def test_matrix_matches_scipy(aa):
    np.testing.assert_allclose(rot.axis_angle_to_matrix(aa), Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)


def test_quat_matches_scipy(aa):
    q = rot.axis_angle_to_quat(aa)
    ref = Rotation.from_rotvec(aa).as_quat()[:, [3, 0, 1, 2]]  # scipy is scalar-last
    same = np.minimum(np.abs(q - ref).max(1), np.abs(q + ref).max(1))
    assert same.max() < 1e-12


def test_round_trips(aa):
    m = rot.axis_angle_to_matrix(aa)
    back = rot.matrix_to_axis_angle(m)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(back), m, atol=1e-9)
    # away from pi the axis-angle itself comes back
    np.testing.assert_allclose(back[3:], aa[3:], atol=1e-9)
    np.testing.assert_allclose(rot.quat_to_axis_angle(rot.axis_angle_to_quat(aa[3:])), aa[3:], atol=1e-12)


def test_leading_shapes():
    x = np.zeros((2, 5, 24, 3))
    assert rot.axis_angle_to_matrix(x).shape == (2, 5, 24, 3, 3)
    assert rot.axis_angle_to_quat(x).shape == (2, 5, 24, 4)
    assert rot.matrix_to_axis_angle(np.eye(3)[None].repeat(4, 0)).shape == (4, 3)
    assert rot.rot_x(np.zeros((3, 2))).shape == (3, 2, 3, 3)


def test_axis_rotations_worked_examples():
    a = np.pi / 2
    np.testing.assert_allclose(rot.rot_x(a) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rot.rot_y(a) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rot.rot_z(a) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot.rot_x(0.3), rot.axis_angle_to_matrix([0.3, 0, 0]), atol=1e-15)


def test_quat_multiply_composes_like_matrices(aa):
    qa, qb = rot.axis_angle_to_quat(aa[:100]), rot.axis_angle_to_quat(aa[100:])
    ma, mb = rot.quat_to_matrix(qa), rot.quat_to_matrix(qb)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_multiply(qa, qb)), ma @ mb, atol=1e-12)
    ident = rot.quat_multiply(qa, rot.quat_conjugate(qa))
    np.testing.assert_allclose(np.abs(ident[:, 0]), 1.0, atol=1e-12)


def test_slerp_matches_scipy(aa):
    q0, q1 = rot.axis_angle_to_quat(aa[:100]), rot.axis_angle_to_quat(aa[100:])
    t = np.linspace(0, 1, 100)
    ours = rot.quat_to_matrix(rot.slerp(q0, q1, t))
    ref = np.stack([Slerp([0, 1], Rotation.from_rotvec([aa[i], aa[100 + i]]))(t[i]).as_matrix() for i in range(100)])
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_slerp_takes_short_arc_and_constant_speed():
    q0 = rot.axis_angle_to_quat([0.0, 0.0, 0.0])
    q1 = -rot.axis_angle_to_quat([0.0, 0.0, 1.0])  # same rotation, other hemisphere
    mid = rot.quat_to_axis_angle(rot.slerp(q0, q1, 0.25))
    np.testing.assert_allclose(mid, [0, 0, 0.25], atol=1e-12)


def test_rotation_between():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    r = rot.rotation_between(a, b)
    got = np.einsum("nij,nj->ni", r, a / np.linalg.norm(a, axis=1, keepdims=True))
    np.testing.assert_allclose(got, b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-12)
    # the turn is about a x b, so that axis is left alone
    ax = np.cross(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, ax), ax, atol=1e-9)
    opp = rot.rotation_between([0, 0, 1.0], [0, 0, -1.0])
    np.testing.assert_allclose(opp @ [0, 0, 1.0], [0, 0, -1], atol=1e-12)


def test_kept_hand_written_functions_match_scipy(aa):
    # The functions kept for speed (see the module docstring), each against scipy.
    r = Rotation.from_rotvec(aa)
    q = r.as_quat(canonical=True, scalar_first=True)
    np.testing.assert_allclose(rot.matrix_to_quat(r.as_matrix()), q, atol=1e-12)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(rot.quat_to_axis_angle(q)), r.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(rot.matrix_to_axis_angle(r.as_matrix())), r.as_matrix(),
                               atol=1e-9)
    ang = np.linspace(-np.pi, np.pi, 13)
    for f, axis in ((rot.rot_x, "x"), (rot.rot_y, "y"), (rot.rot_z, "z")):
        np.testing.assert_allclose(f(ang), Rotation.from_euler(axis, ang[:, None]).as_matrix(), atol=1e-15)


def test_quat_to_matrix_normalises_like_before():
    q = np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 3.0]])
    np.testing.assert_allclose(rot.quat_to_matrix(q), [np.eye(3), np.diag([-1.0, -1.0, 1.0])], atol=1e-15)


def test_read_only_and_broadcast_inputs():
    aa = np.broadcast_to(np.array([0.0, 0.0, 0.5]), (4, 3))
    np.testing.assert_allclose(rot.axis_angle_to_matrix(aa), np.broadcast_to(rot.rot_z(0.5), (4, 3, 3)), atol=1e-15)
    q = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), (2, 4))
    np.testing.assert_allclose(rot.quat_to_matrix(q), np.broadcast_to(np.eye(3), (2, 3, 3)))
