"""Embree called directly (ctypes) for meshes rebuilt every frame: people.

embreex, our Embree binding, copies a mesh into Embree element by element through Python
indexing and always builds a medium-quality BVH: 13 ms for the 27k-triangle body, which is
most of a frame's cost when people are re-posed per sweep sector. The Embree library embreex
ships (``embreex.libs/libembree4*``) can instead be handed our numpy buffers as shared
buffers (no copy) and asked for a low-quality build, the one Embree recommends for dynamic
geometry: 1.8 ms for the same body.

``DirectScene`` is a drop-in for the single-mesh embreex scene the ray caster uses: same
``run(origins, directions, dists, output=1)`` returning ``tfar`` and ``primID``. Rays are
traced in packets of 16 (``rtcIntersect16``), so Python makes one call per 16 rays; ctypes
releases the GIL during each call, so threads can split the packets.

The struct layouts below are Embree 4's ``RTCRayHit16`` (its rtcore_ray.h); the hit part is
given room for ``instPrimID`` whether or not the library was built with instance arrays.
``available()`` is False (and the caster falls back to embreex) if the library, a symbol or a
self-test is missing or wrong.
"""
from __future__ import annotations

import ctypes
import glob
import os
import threading
import types
import weakref

import numpy as np

# Embree 4 enums (rtcore_common.h / rtcore_geometry.h / rtcore_buffer.h).
_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX = 0
_RTC_BUFFER_TYPE_VERTEX = 1
_RTC_FORMAT_UINT3 = 0x5003
_RTC_FORMAT_FLOAT3 = 0x9003
_RTC_BUILD_QUALITY_LOW = 0
_RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF
# Watertight intersection: without it a ray through a shared edge can slip between the two
# triangles and hit the body's far side (seen: one return in 77 landed 18 cm deep).
_RTC_SCENE_FLAG_ROBUST = 1 << 2

# RTCRayHit16, in 4-byte words: 16 lanes per field.
_LANES = 16
_W = {name: i * _LANES for i, name in enumerate(
    ("org_x", "org_y", "org_z", "tnear", "dir_x", "dir_y", "dir_z", "time", "tfar", "mask", "id", "flags",
     "Ng_x", "Ng_y", "Ng_z", "u", "v", "primID", "geomID", "instID", "instPrimID"))}
_PACKET_WORDS = 21 * _LANES  # 1344 bytes, a multiple of the struct's 64-byte alignment
_ALIGN = 64

# The calls that let other threads run Python while Embree works.
_RELEASE_GIL = frozenset({"rtcCommitScene", "rtcIntersect16", "rtcReleaseScene"})

_lock = threading.Lock()
_state: dict = {}
# Every person's scene reads the one body's faces: their uint32 copy is made once per faces
# array (Embree only reads it), where each build copied 330 kB (the 27k-triangle body).
_FACES: dict[int, tuple] = {}


def _shared_faces(faces) -> np.ndarray:
    """(F, 3) uint32 contiguous faces, the same array for every scene built on one faces array
    (F, 3) int (kept while that array lives); a list or a fresh array is converted each time."""
    if not isinstance(faces, np.ndarray):
        return np.ascontiguousarray(faces, dtype=np.uint32)
    key = id(faces)
    with _lock:
        hit = _FACES.get(key)
        if hit is not None and hit[0]() is faces:
            return hit[1]
    u32 = np.ascontiguousarray(faces, dtype=np.uint32)
    u32.flags.writeable = False
    with _lock:
        _FACES[key] = (weakref.ref(faces, lambda _r, k=key: _FACES.pop(k, None)), u32)
    return u32


def _library():
    """The loaded libembree4 and a device, or None. Loaded once per process."""
    with _lock:
        if "lib" in _state:
            return _state["lib"]
        _state["lib"] = None
        try:
            import embreex
            root = os.path.join(os.path.dirname(embreex.__file__), os.pardir, "embreex.libs")
            paths = sorted(glob.glob(os.path.join(root, "libembree4*")))
            if not paths:
                return None
            lib = ctypes.CDLL(paths[0])
            vp = ctypes.c_void_p
            sig = {
                "rtcNewDevice": (vp, [ctypes.c_char_p]),
                "rtcNewScene": (vp, [vp]),
                "rtcReleaseScene": (None, [vp]),
                "rtcSetSceneBuildQuality": (None, [vp, ctypes.c_int]),
                "rtcSetSceneFlags": (None, [vp, ctypes.c_int]),
                "rtcNewGeometry": (vp, [vp, ctypes.c_int]),
                "rtcSetGeometryBuildQuality": (None, [vp, ctypes.c_int]),
                "rtcSetSharedGeometryBuffer": (None, [vp, ctypes.c_int, ctypes.c_uint, ctypes.c_int, vp,
                                                      ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t]),
                "rtcCommitGeometry": (None, [vp]),
                "rtcAttachGeometry": (ctypes.c_uint, [vp, vp]),
                "rtcReleaseGeometry": (None, [vp]),
                "rtcCommitScene": (None, [vp]),
                "rtcGetDeviceError": (ctypes.c_int, [vp]),
                "rtcIntersect16": (None, [vp, vp, vp, vp]),
            }
            # ctypes lets go of the GIL around every call of a CDLL and takes it back after,
            # which a thread may have to wait for while the other runs Python: a build's dozen
            # calls took 2-12 ms of wall for 0.5-2 ms of CPU beside the casts (sweep4). Only
            # the calls that work (the BVH build, a packet's traversal) let it go; the
            # set-up calls of a few microseconds keep it (a PyDLL of the same library).
            held = ctypes.PyDLL(paths[0])
            calls = types.SimpleNamespace()
            for name, (res, args) in sig.items():
                fn = getattr(lib if name in _RELEASE_GIL else held, name)
                fn.restype, fn.argtypes = res, args
                setattr(calls, name, fn)
            lib = calls
            # One builder thread: the frame's own threads already use the cores, and Embree's
            # thread pool would only compete with them.
            device = lib.rtcNewDevice(b"threads=1")
            if not device:
                return None
            _state["lib"] = (lib, device)
        except (OSError, AttributeError, ImportError):
            _state["lib"] = None
        return _state["lib"]


class DirectScene:
    """One triangle mesh in its own Embree scene, built from shared buffers (low quality BVH).

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int, vertex indices
    """

    def __init__(self, vertices, faces):
        loaded = _library()
        if loaded is None:
            raise RuntimeError("Embree's library could not be loaded from embreex")
        self._lib, device = loaded
        lib = self._lib
        nv, nf = len(vertices), len(faces)
        # Embree reads vertices with 16-byte loads: one spare vertex past the end.
        self._v = np.zeros((nv + 1, 3), np.float32)
        self._v[:nv] = vertices
        self._f = _shared_faces(faces)
        self._scene = lib.rtcNewScene(device)
        lib.rtcSetSceneBuildQuality(self._scene, _RTC_BUILD_QUALITY_LOW)
        lib.rtcSetSceneFlags(self._scene, _RTC_SCENE_FLAG_ROBUST)
        geom = lib.rtcNewGeometry(device, _RTC_GEOMETRY_TYPE_TRIANGLE)
        lib.rtcSetGeometryBuildQuality(geom, _RTC_BUILD_QUALITY_LOW)
        lib.rtcSetSharedGeometryBuffer(geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3,
                                       self._v.ctypes.data, 0, 12, nv)
        lib.rtcSetSharedGeometryBuffer(geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3,
                                       self._f.ctypes.data, 0, 12, nf)
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self._scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(device)
        if err:
            raise RuntimeError(f"Embree reported error {err} while building a mesh")

    def __del__(self):
        scene = getattr(self, "_scene", None)
        if scene:
            self._lib.rtcReleaseScene(scene)
            self._scene = None

    def run(self, origins, directions, dists=None, output=1):
        """Nearest hits, as embreex's ``EmbreeScene.run(..., output=1)`` gives them.

        origins, directions : (R, 3) float32; dists : (R,) float32 tfar per ray (None: inf)
        Returns {"tfar": (R,) float32 (unchanged where nothing is hit), "primID": (R,) int32,
        -1 where nothing is hit}.
        """
        o = np.asarray(origins, np.float32)
        d = np.asarray(directions, np.float32)
        n = len(d)
        tfar = (np.full(n, np.inf, np.float32) if dists is None
                else np.array(np.broadcast_to(dists, (n,)), np.float32))
        if n == 0:
            return {"tfar": tfar, "primID": np.zeros(0, np.int32)}
        o = np.broadcast_to(o, d.shape)
        packets = -(-n // _LANES)
        raw = np.empty(packets * _PACKET_WORDS * 4 + _ALIGN, np.uint8)
        start = (-raw.ctypes.data) % _ALIGN
        buf = raw[start:start + packets * _PACKET_WORDS * 4].view(np.float32).reshape(packets, _PACKET_WORDS)
        ubuf = buf.view(np.uint32)
        pad = packets * _LANES - n

        def lanes(values):
            v = np.asarray(values)
            return np.concatenate([v, np.zeros(pad, v.dtype)]).reshape(packets, _LANES) if pad else v.reshape(packets, _LANES)

        for k, name in enumerate(("org_x", "org_y", "org_z")):
            buf[:, _W[name]:_W[name] + _LANES] = lanes(o[:, k])
        for k, name in enumerate(("dir_x", "dir_y", "dir_z")):
            buf[:, _W[name]:_W[name] + _LANES] = lanes(d[:, k])
        buf[:, _W["tnear"]:_W["tnear"] + _LANES] = 0.0
        buf[:, _W["time"]:_W["time"] + _LANES] = 0.0
        buf[:, _W["tfar"]:_W["tfar"] + _LANES] = lanes(tfar)
        ubuf[:, _W["mask"]:_W["mask"] + _LANES] = 0xFFFFFFFF
        ubuf[:, _W["id"]:_W["id"] + _LANES] = 0
        ubuf[:, _W["flags"]:_W["flags"] + _LANES] = 0
        ubuf[:, _W["geomID"]:_W["geomID"] + _LANES] = _RTC_INVALID_GEOMETRY_ID
        ubuf[:, _W["instID"]:_W["instID"] + _LANES] = _RTC_INVALID_GEOMETRY_ID
        # Embree wants the lane mask 64-byte aligned too.
        raw_valid = np.empty(packets * _LANES * 4 + _ALIGN, np.uint8)
        vstart = (-raw_valid.ctypes.data) % _ALIGN
        valid = raw_valid[vstart:vstart + packets * _LANES * 4].view(np.int32).reshape(packets, _LANES)
        valid[:] = -1
        if pad:
            valid[-1, _LANES - pad:] = 0
        fn, scene = self._lib.rtcIntersect16, self._scene
        vbase, bbase = valid.ctypes.data, buf.ctypes.data
        vstride, bstride = _LANES * 4, _PACKET_WORDS * 4
        for p in range(packets):
            fn(vbase + p * vstride, scene, bbase + p * bstride, None)
        hit_t = buf[:, _W["tfar"]:_W["tfar"] + _LANES].reshape(-1)[:n]
        geom = ubuf[:, _W["geomID"]:_W["geomID"] + _LANES].reshape(-1)[:n]
        prim = ubuf[:, _W["primID"]:_W["primID"] + _LANES].reshape(-1)[:n].astype(np.int64)
        hit = geom != _RTC_INVALID_GEOMETRY_ID
        return {"tfar": np.where(hit, hit_t, tfar).astype(np.float32),
                "primID": np.where(hit, prim, -1).astype(np.int32)}


def available() -> bool:
    """True when Embree can be called directly here and agrees with itself on a test mesh."""
    if "ok" in _state:
        return _state["ok"]
    ok = False
    if _library() is not None:
        try:
            # A unit square at z = 1, two triangles: one ray hits each, one misses.
            v = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float32)
            f = np.array([[0, 1, 2], [0, 2, 3]])
            s = DirectScene(v, f)
            o = np.array([[0.8, 0.2, 0], [0.2, 0.8, 0], [2, 2, 0]], np.float32)
            out = s.run(o, np.tile(np.float32([0, 0, 1]), (3, 1)), np.full(3, 10, np.float32))
            ok = (np.allclose(out["tfar"], [1, 1, 10]) and out["primID"].tolist() == [0, 1, -1])
        except (RuntimeError, OSError, ValueError):
            ok = False
    _state["ok"] = ok
    return ok
