"""simlidar.scenario: the ground-height rule (checked with the posed body's joints), the shared
draws, the effects override."""
import dataclasses

import numpy as np
import pytest

from simlidar import effects as fx
from simlidar import scenario as sc


class _Plane:
    """A stand-in scene whose ground is the tilted plane z = 1 + 0.3 x - 0.2 y (nan for x > 50)."""

    def ground_height(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        return np.where(x > 50, np.nan, 1.0 + 0.3 * x - 0.2 * y)


def _walk(rng, n=5):
    pose = 0.2 * rng.normal(size=(n, 24, 3))
    pose[:, 0] = [np.pi / 2 * 0.9, 0.1, 0.2]  # roughly upright in the z-up world
    trans = np.c_[rng.uniform(-3, 3, (n, 2)), np.full(n, 0.9)]
    return pose.astype(np.float32), trans


def test_the_pelvis_keeps_its_planned_height_above_the_ground_right_under_it(body, rng):
    betas = np.r_[0.5, 0.3, np.zeros(8)].astype(np.float32)
    j0 = sc.pelvis_rest(body, betas)
    assert np.hypot(*j0[:2]) > 0.05  # the pelvis is not at trans: the rule matters
    pose, trans = _walk(rng)
    b = np.tile(betas, (len(pose), 1))
    _, flat = body.forward(pose, b, trans.astype(np.float32))
    placed = sc.on_ground(_Plane(), trans, j0)
    _, joints = body.forward(pose, b, placed.astype(np.float32))
    pelvis = np.asarray(joints)[:, 0]
    np.testing.assert_allclose(pelvis[:, :2], np.asarray(flat)[:, 0, :2], atol=1e-6)  # only raised
    above = pelvis[:, 2] - _Plane().ground_height(pelvis[:, 0], pelvis[:, 1])
    np.testing.assert_allclose(above, np.asarray(flat)[:, 0, 2], atol=1e-5)
    # the rule generate used before 0.2.0 (ground under trans) misses by 0.3 dx - 0.2 dy
    old = sc.on_ground(_Plane(), trans, np.zeros(3))
    np.testing.assert_allclose(placed[:, 2] - old[:, 2], 0.3 * j0[0] - 0.2 * j0[1], atol=1e-9)
    assert abs(0.3 * j0[0] - 0.2 * j0[1]) > 0.01


def test_no_ground_below_leaves_the_frame_as_planned():
    trans = np.array([[60.0, 0.0, 0.9], [0.0, 0.0, 0.9]])
    placed = sc.on_ground(_Plane(), trans, np.zeros(3))
    np.testing.assert_allclose(placed[:, 2], [0.9, 1.9])
    assert trans[1, 2] == 0.9  # the input is not changed


def test_the_generator_places_its_subject_by_the_same_rule(body, monkeypatch):
    """Generator._subject_motion on a tilted plane against flat ground, same seed: the subject is
    raised by the plane's height under its posed pelvis (not under trans)."""
    from simlidar.generate import GenerateConfig, Generator

    gen = Generator(GenerateConfig(scene="street", motions=(("walk", 1.0),), frames=4))
    betas = np.r_[0.5, 0.3, np.zeros(8)]
    assert np.hypot(*sc.pelvis_rest(gen.body, betas)[:2]) > 0.05
    runs = {}
    for name, ground in (("flat", lambda x, y: np.zeros(np.shape(x))), ("plane", _Plane().ground_height)):
        monkeypatch.setattr(gen.scene, "ground_height", ground)
        runs[name] = gen._subject_motion(np.random.default_rng(3), betas, 0.4)[0]
    flat, plane = runs["flat"], runs["plane"]
    np.testing.assert_array_equal(flat.pose, plane.pose)
    _, joints = body.forward(flat.pose.astype(np.float32), np.tile(betas, (len(flat.pose), 1)).astype(np.float32),
                             flat.trans.astype(np.float32))
    pelvis = np.asarray(joints)[:, 0]
    np.testing.assert_allclose(plane.trans[:, 2] - flat.trans[:, 2],
                               _Plane().ground_height(pelvis[:, 0], pelvis[:, 1]), atol=1e-5)


def test_the_env_places_its_subject_by_the_same_rule(body, monkeypatch):
    from simlidar.envs import HumanTrackingEnv

    env = HumanTrackingEnv(scene="street", motions=("walk",), max_steps=4)
    betas = np.r_[0.5, 0.3, np.zeros(8)]
    runs = {}
    for name, ground in (("flat", lambda x, y: np.zeros(np.shape(x))), ("plane", _Plane().ground_height)):
        monkeypatch.setattr(env.scene, "ground_height", ground)
        runs[name] = env._subject_motion(np.random.default_rng(3), betas, 0.5)[0]
    flat, plane = runs["flat"], runs["plane"]
    np.testing.assert_array_equal(flat.pose, plane.pose)
    _, joints = body.forward(flat.pose.astype(np.float32), np.tile(betas, (len(flat.pose), 1)).astype(np.float32),
                             flat.trans.astype(np.float32))
    pelvis = np.asarray(joints)[:, 0]
    np.testing.assert_allclose(plane.trans[:, 2] - flat.trans[:, 2],
                               _Plane().ground_height(pelvis[:, 0], pelvis[:, 1]), atol=1e-5)
    env.close()


def test_betas_draws_are_clipped_and_shrunk_as_documented():
    rng = np.random.default_rng(0)
    s = np.stack([sc.subject_betas(rng) for _ in range(2000)])
    p = np.stack([sc.passerby_betas(rng) for _ in range(2000)])
    assert np.abs(s[:, :2]).max() == pytest.approx(2.5) and np.abs(s[:, 2:]).max() == pytest.approx(1.5)
    assert np.abs(p[:, :2]).max() == pytest.approx(2.0) and np.abs(p[:, 2:]).max() == pytest.approx(1.0)
    # one draw of 10 normals each, so a seeded sequence is what it was before the move
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(sc.subject_betas(r1),
                                  np.clip(r2.standard_normal(10), -2.5, 2.5) * np.r_[1, 1, [0.6] * 8])
    assert r1.random() == r2.random()


@pytest.mark.parametrize("preset", sc.EFFECTS_PRESETS)
def test_effects_config_overrides_only_what_it_is_given(preset):
    base = fx.effects_preset(preset)
    assert sc.effects_config(preset) == base
    frozen = sc.effects_config(preset, 1, bias_seed=7)
    assert frozen.distortion == fx.DistortionConfig(enabled=False, n_sectors=1)
    assert frozen.noise.bias_seed == 7
    assert dataclasses.replace(frozen, distortion=base.distortion, noise=base.noise) == base
    assert sc.effects_config(preset, 9).distortion == fx.DistortionConfig(enabled=True, n_sectors=9)


def test_passersby_walk_the_paths_they_are_given():
    from simlidar.scene import load_scene

    scene = load_scene("crowd")
    paths = scene.people_paths
    assert len(paths) >= 2
    none, _ = sc.passersby(scene, np.random.default_rng(0), 1.0, 0.0)
    actors, betas = sc.passersby(scene, np.random.default_rng(0), 1.0, 1.0)
    assert none == [] and len(actors) == len(betas) == len(paths)
    assert [a.path for a in actors] == list(paths)
    assert len({a.instance for a in actors}) == len(actors) and 1 not in {a.instance for a in actors}
    again, _ = sc.passersby(scene, np.random.default_rng(0), 1.0, 1.0)
    np.testing.assert_array_equal(again[0].motion.trans, actors[0].motion.trans)
