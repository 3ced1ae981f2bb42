"""simlidar/HumanTracking-v0: the checker, seeded episodes, spaces, the reward, termination, rendering.

Short episodes and small crops keep the file quick: every sweep casts only the rays at the
subject (a few tens of milliseconds).
"""
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import simlidar.envs  # noqa: F401  (registers the environment)
from simlidar.envs import HumanTrackingEnv
from simlidar.envs.human_tracking import unicycle

SMALL = dict(points=64, max_steps=12)
# The action box is in physical units (m/s, rad/s), which the checker only advises against.
_ADVICE = "For Box action spaces, we recommend using a symmetric and normalized space"


# A bare instance has no spec from which the checker could make one per render mode.
_NO_SPEC = "Not able to test alternative render modes due to the environment not having a spec"


def _check(env, allowed=(_ADVICE,)):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    others = [str(w.message) for w in caught if not any(a in str(w.message) for a in allowed)]
    assert not others, others


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out, rewards = [obs], []
    for a in actions:
        obs, r, terminated, truncated, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if terminated or truncated:
            break
    return out, rewards


def _same(a, b) -> bool:
    return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in x) and len(a) == len(b)


def test_checker_on_the_class_and_the_registered_env():
    _check(HumanTrackingEnv(**SMALL), allowed=(_ADVICE, _NO_SPEC))
    env = gym.make("simlidar/HumanTracking-v0", **SMALL)
    assert isinstance(env.unwrapped, HumanTrackingEnv)
    _check(env.unwrapped)
    env.close()


def test_seeded_episodes_repeat_and_seeds_differ():
    actions = np.random.default_rng(0).uniform([-3, -2], [3, 2], (6, 2)).astype(np.float32)
    a, b, c = (HumanTrackingEnv(**SMALL) for _ in range(3))
    obs_a, rew_a = _rollout(a, 7, actions)
    obs_b, rew_b = _rollout(b, 7, actions)
    assert _same(obs_a, obs_b) and rew_a == rew_b
    # The same env reseeded reproduces it too (state from the last episode does not leak).
    obs_a2, rew_a2 = _rollout(a, 7, actions)
    assert _same(obs_a, obs_a2) and rew_a == rew_a2
    obs_c, rew_c = _rollout(c, 8, actions)
    assert not _same(obs_a, obs_c)


def test_spaces_hold_every_observation_and_the_documented_shapes():
    env = HumanTrackingEnv(**SMALL)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs["points"].shape == (64, 3) and obs["points"].dtype == np.float32
    assert obs["mask"].shape == (64,) and obs["base"].shape == (3,) and obs["base"].dtype == np.float32
    assert env.action_space.shape == (2,) and np.allclose(env.action_space.high, [3.0, 2.0])
    env.action_space.seed(1)
    for _ in range(5):
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        # Padding is zeros and the mask counts the real points.
        n = int(obs["mask"].sum())
        assert np.all(obs["mask"][:n] == 1) and not obs["points"][n:].any()
        assert np.isclose(r, info["reward_visibility"] + info["reward_effort"])
        assert 0.0 <= info["reward_visibility"] <= 1.0 and info["reward_effort"] <= 0.0


def test_unicycle_arc():
    x, y, yaw = unicycle(0.0, 0.0, 0.0, 1.0, np.pi / 2, 1.0)  # a quarter circle of radius 2/pi
    r = 2 / np.pi
    assert np.allclose([x, y, yaw], [r, r, np.pi / 2])
    assert np.allclose(unicycle(1.0, 2.0, np.pi / 2, 2.0, 0.0, 0.5)[:2], [1.0, 3.0])


def test_reward_is_higher_facing_the_subject_than_turned_away():
    # Half a turn in four sweeps, then hold: the forward-looking sensor ends up facing away.
    w = np.pi / (4 * 0.1)
    kw = dict(SMALL, w_max=w, lost_steps=100)
    facing, away = HumanTrackingEnv(**kw), HumanTrackingEnv(**kw)
    facing.reset(seed=5)
    away.reset(seed=5)
    r_face, r_away, vis_face, vis_away = [], [], [], []
    for k in range(7):
        _, r, _, _, info_f = facing.step(np.zeros(2, np.float32))
        r_face.append(r)
        vis_face.append(info_f["reward_visibility"])
        turn = np.array([0.0, w if k < 4 else 0.0], np.float32)
        _, r, _, _, info_a = away.step(turn)
        r_away.append(r)
        vis_away.append(info_a["reward_visibility"])
    gap = (away.unwrapped._base.yaw - facing.unwrapped._base.yaw) % (2 * np.pi)
    assert np.isclose(gap, np.pi, atol=1e-5)
    # Turned away (the last three sweeps) the subject has no returns and scores nothing.
    assert min(vis_face) > 0.5
    assert max(vis_away[4:]) == 0.0 and info_a["subject_points"] == 0
    assert np.mean(r_face[4:]) > np.mean(r_away[4:]) + 0.5
    # The effort term charged the turn: a full-rate yaw costs effort_weight.
    assert np.isclose(r_away[0] - vis_away[0], -0.05)


def test_episode_terminates_when_the_subject_is_lost_and_truncates_at_max_steps():
    w = np.pi / (4 * 0.1)
    env = HumanTrackingEnv(**dict(SMALL, w_max=w, lost_steps=3))
    env.reset(seed=5)
    lost_run, terminated, steps = 0, False, 0
    while not terminated and steps < 12:
        turn = np.array([0.0, w if steps < 4 else 0.0], np.float32)
        _, _, terminated, truncated, info = env.step(turn)
        steps += 1
        lost_run = lost_run + 1 if info["subject_points"] == 0 else 0
        assert info["lost_steps"] == lost_run
    assert terminated and not truncated and info["lost_steps"] == 3 and steps <= 8
    # Standing still facing the subject runs to the step limit instead.
    env.reset(seed=5)
    for k in range(SMALL["max_steps"]):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated and truncated == (k == SMALL["max_steps"] - 1)


def test_base_stays_on_walkable_ground():
    env = HumanTrackingEnv(**dict(SMALL, max_steps=30, w_max=np.pi / 0.1))
    obs, _ = env.reset(seed=2)
    # Turn to face north (+y) in one sweep, then drive flat out at the street's north facades
    # (y = 7.9 m on this block): the base stops short of them, base_radius away.
    turn = ((np.pi / 2 - float(obs["base"][2]) + np.pi) % (2 * np.pi) - np.pi) / 0.1
    obs, *_ = env.step(np.array([0.0, turn], np.float32))
    assert np.isclose(obs["base"][2], np.pi / 2, atol=1e-5)
    blocked = 0
    for _ in range(25):
        obs, _, _, _, info = env.step(np.array([3.0, 0.0], np.float32))
        blocked += info["blocked"]
        x, y = obs["base"][:2]
        assert np.isfinite(env.scene.ground_height(x, y)) and y < 7.9 - 0.3
        assert env.observation_space["base"].contains(obs["base"])
    assert blocked > 0 and y > 7.9 - 0.3 - 3.0 * 0.1


def test_render_rgb_array():
    env = gym.make("simlidar/HumanTracking-v0", render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and min(img.shape[:2]) > 100
    assert img.std() > 5  # something is drawn
    env.close()


def test_render_rerun_logs_each_sweep(tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is the optional 'viewer' extra")
    pytest.importorskip("datafusion", reason="reading a recording back needs rerun-sdk[catalog]")
    from simlidar.view import read_recording
    env = gym.make("simlidar/HumanTracking-v0", render_mode="rerun", **SMALL)
    rec = env.unwrapped.rerun
    rec.save(tmp_path / "episode.rrd")
    env.reset(seed=0)
    sweeps = []
    for _ in range(3):
        assert env.render() is None
        sweeps.append(env.unwrapped._scan)
        env.step(np.array([0.5, 0.0], np.float32))
    env.close()
    rec.flush()
    rec.disconnect()
    paths, df = read_recording(tmp_path / "episode.rrd", ["/world/sensor/sweep", "/world/sensor"])
    for entity in ("/world/scene", "/world/sensor/frustum", "/world/sensor/crop", "/world/sensor/truth/skeleton"):
        assert entity in paths
    assert df["frame"].tolist() == [0, 1, 2]
    for f, scan in enumerate(sweeps):
        np.testing.assert_allclose(np.stack(df["/world/sensor/sweep:Points3D:positions"][f]), scan.points, atol=1e-6)
        # The base drives forward: the logged sensor pose follows it.
        np.testing.assert_allclose(np.stack(df["/world/sensor:Transform3D:translation"][f])[0], scan.sensor_origin,
                                   atol=1e-5)


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="motions"):
        HumanTrackingEnv(motions=("moonwalk",))
    with pytest.raises(ValueError, match="effects"):
        HumanTrackingEnv(effects="noisy")
    with pytest.raises(ValueError, match="points"):
        HumanTrackingEnv(points=0)


@pytest.mark.parametrize("action,needle", [
    ([np.nan, 0.0], "finite"), ([0.0, np.inf], "finite"), ([1.0], r"shape \(1,\)"),
    ([1.0, 2.0, 3.0], "expected \\(2,\\)"), ("go", "two numbers"), (None, r"shape \(\)"),
])
def test_step_refuses_actions_that_are_not_two_finite_numbers(action, needle):
    env = HumanTrackingEnv(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=needle):
        env.step(action)
    _, reward, *_ = env.step([0.5, 0.1])  # the refused action changed nothing
    assert np.isfinite(reward)


def test_torch_threads_reach_the_capture():
    import torch
    before = torch.get_num_threads()
    seen = []
    env = HumanTrackingEnv(**dict(SMALL, torch_threads=2))
    env.reset(seed=0)
    real = env._capture._capture

    def spy(*a, **kw):
        seen.append(torch.get_num_threads())
        return real(*a, **kw)

    env._capture._capture = spy
    env.step([0.0, 0.0])
    assert seen == [2] and torch.get_num_threads() == before


def test_the_docs_sector_count_is_the_realistic_presets():
    import re

    from simlidar.effects import effects_preset
    said = {int(n) for n in re.findall(r"(\d+) sectors", HumanTrackingEnv.__doc__)}
    assert said == {effects_preset("realistic").distortion.n_sectors}  # 9, once documented as 8


def test_options_are_one_config_checked_before_anything_loads():
    import dataclasses
    import re

    from simlidar.envs.config import TrackingConfig
    # the docstring's table lists exactly the config's fields (and render_mode)
    arguments = HumanTrackingEnv.__doc__.split("## Arguments")[1].split("## ")[0]
    table = set(re.findall(r"^\s*\| ``(\w+)``(?:, ``(\w+)``)? \|", arguments, re.M))
    documented = {n for pair in table for n in pair if n} - {"render_mode"}
    assert documented == {f.name for f in dataclasses.fields(TrackingConfig)}
    # a bad value is refused before the (missing) scene is opened; an unknown option is named
    with pytest.raises(ValueError, match=r"^points is 0, expected an integer >= 1$"):
        HumanTrackingEnv(scene="no-such-scene", points=0)
    with pytest.raises(ValueError, match="^pionts is not an option of the env, expected some of scene, "):
        HumanTrackingEnv(pionts=64)
    cfg = TrackingConfig(motions="walk", start_distance=[2, 4])
    assert cfg.motions == ("walk",) and cfg.start_distance == (2.0, 4.0)
