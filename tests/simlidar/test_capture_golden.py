"""Golden captures: the same seed gives the same arrays, bit for bit, across refactors and
speed-ups of the capture and the ray caster.

Each case is a capture whose every Scan array (and the people's truth) is hashed. The hashes
were made by the code before a change that must not alter output; a change that is meant to
alter output (new physics) regenerates them, ``python tests/simlidar/test_capture_golden.py``,
and says why in its commit.

Bit equality holds on one platform only: Embree picks its kernels by the CPU's vector width,
and numpy, torch and MuJoCo may round differently across versions. So the hashes carry the
platform they were made on, and elsewhere the test skips with that reason (the slow-twin tests
of the capture and the caster hold the output to tolerance on every platform).
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import platform
import sys

import numpy as np
import pytest

from simlidar import effects as fx
from simlidar import motions
from simlidar.capture import Actor, Capture
from simlidar.labels import person_instance
from simlidar.scene import load_scene
from simlidar.sensors import get_sensor

FIELDS = ("points", "range", "intensity", "ring", "column", "time_offset", "instance", "semantic",
          "part", "mixed", "triangle", "label_offset", "sensor_rotation", "sensor_origin")

# case -> (scene, sensor, mode, mount, effects preset, start time, roi_only, frames)
CASES = {
    "street-tripod-realistic": ("street", "ouster-os1-64", "512x10", "lidar_tripod", "realistic", 3.0, False, 2),
    "street-tripod-roi": ("street", "ouster-os1-128", "1024x10", "lidar_tripod", "realistic", 3.0, True, 1),
    "street-roof-realistic": ("street", "ouster-os1-64", "512x10", "lidar_car_roof", "realistic", 2.0, False, 1),
    "street-tripod-heavy": ("street", "velodyne-vlp16", "1800x10", "lidar_tripod", "heavy", 3.0, False, 1),
    "lab-clean": ("lab", "ouster-os1-64", "512x10", None, "clean", 1.0, False, 1),
}

GOLDEN = {
    'lab-clean': '9c34a7c3467f0e20566453ad',
    'street-roof-realistic': 'a030a757273a0fa171b6b0bc',
    'street-tripod-heavy': 'cb94bf50118272dfd6bba0f6',
    'street-tripod-realistic': '7b153c9c7a9b20bd377b2a95',
    'street-tripod-roi': '417bb497bbbf124d1d97c100',
}


# The platforms the hashes above were made or re-checked on (print one with the regeneration
# command). mujoco is unpinned, so a fresh machine may get a newer one: 4.2.0 gave the same hashes.
GOLDEN_PLATFORMS = (
    "x86_64|AMD EPYC|avx+avx2+fma+sse4_2|numpy=2.4.6,torch=2.13.0+cpu,embreex=4.4.0.post1,mujoco=4.1.0",
    "x86_64|AMD EPYC|avx+avx2+fma+sse4_2|numpy=2.4.6,torch=2.13.0+cpu,embreex=4.4.0.post1,mujoco=4.2.0",
)


def platform_key() -> str:
    """What decides bit equality: CPU model and vector extensions, and the numeric libraries."""
    cpu, flags = platform.processor(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not cpu:
                    cpu = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    isa = "+".join(sorted(flags & {"avx", "avx2", "avx512f", "fma", "sse4_2"}))
    libs = ",".join(f"{m}={importlib.metadata.version(m)}" for m in ("numpy", "torch", "embreex", "mujoco"))
    return f"{platform.machine()}|{cpu}|{isa}|{libs}"


def digest(name: str, body) -> str:
    scene_name, sensor, mode, mount, preset, start, roi, frames = CASES[name]
    scene = load_scene(scene_name)
    rng = np.random.default_rng(0)
    walk = motions.make("walk", rng, fps=30.0, duration=2.0, speed=1.4, heading=np.pi / 2,
                        start=tuple(scene.subject_region.mean(0)[:2]))
    lift = walk.trans.copy()
    lift[:, 2] += np.nan_to_num(scene.ground_height(lift[:, 0], lift[:, 1]))
    actors = [Actor(walk.replace(trans=lift), 1)] + [
        Actor(motions.make("walk", rng, fps=30.0, duration=2.0, speed=1.3), person_instance(i + 1), path=p)
        for i, p in enumerate(scene.people_paths)]
    cap = Capture(scene, get_sensor(sensor, mode), body, actors, effects=fx.effects_preset(preset),
                  mount=mount, start_time=start)
    h = hashlib.sha256()
    for k in range(frames):
        scan = cap.capture(k, np.random.default_rng(100 + k), roi_only=roi)
        for f in FIELDS:
            h.update(np.ascontiguousarray(getattr(scan, f)).tobytes())
        for p in scan.people:
            for a in (p.pose, p.trans, p.joints, p.box, p.part_visibility, np.float64(p.visible_share)):
                h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


@pytest.mark.parametrize("name", sorted(CASES))
def test_capture_is_bit_identical_to_its_golden(name, body):
    here = platform_key()
    if here not in GOLDEN_PLATFORMS:
        pytest.skip(f"golden hashes were made on {' or '.join(GOLDEN_PLATFORMS)}, this is {here}")
    if name not in GOLDEN:
        pytest.fail(f"no golden hash for {name}: run python {__file__}")
    assert digest(name, body) == GOLDEN[name]


if __name__ == "__main__":
    from simlidar.body import load_body
    b = load_body()
    print(f"platform (for GOLDEN_PLATFORMS): {platform_key()!r}")
    for n in (sys.argv[1:] or sorted(CASES)):
        print(f"    {n!r}: {digest(n, b)!r},", flush=True)
