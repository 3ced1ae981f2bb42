"""What every controlled study shares: models, data, cells, scoring and output.

A study asks how each model's error moves with one factor (occlusion, speed, noise, distance,
pretraining). This module holds the parts that are the same for all of them:

Models
    ``--ckpt NAME=PATH`` (repeatable) scores trained checkpoints (any model ``bmlicap.train``
    knows; the checkpoint must be a ``train`` one). Without ``--ckpt`` the study trains the
    models named by ``--models`` itself (``bmlicap.train`` in subprocesses, all at once, for
    the size's number of epochs, with the size's per-model overrides) on a training set generated
    from fixed seeds, while a first pass of the study makes its test data (:func:`main`). Runs
    live in a cache folder (``--cache``, default ``runs/study-cache``) keyed by a hash of what
    made them (model, data configuration, seed, budget), so every study that trains on the same
    data reuses them.
Data
    :class:`DataSpec`: a ``simlidar.generate.GenerateConfig`` plus optional overrides of the
    sensor effects (``{"noise": {"scale": 2.0}}``); made through the generator's Python API into
    the cache, keyed by a hash of the spec (and of a scene file's text). A study builds every
    level's spec from one base spec by changing the studied factor only, so motions, subjects,
    paths and noise draws (seeded from (run seed, sequence)) are the same across levels. Test
    sets use run seeds ``TEST_SEED + seed``, the training set ``TRAIN_SEED``: their sequences
    never coincide.
Cells
    One (model, level, seed) evaluation is a cell; its rows are saved as JSON in the cache under
    a hash of its inputs as soon as it is done, so an interrupted study skips finished cells.
Output
    ``results/<study>/``: ``<study>.csv`` (one row per model, level, seed, metric),
    ``table.md``, ``config.json`` (configuration, versions, seeds) and PNGs of each metric
    against the factor, a line per model (mean over seeds) with a band (min to max over seeds).

Bad input (unknown model, a checkpoint of another kind, a level out of range) is a ValueError
that :func:`main` turns into one line on stderr and exit status 2, before any output is made.

Units: joints in metres, errors in mm (MPJPE, PA-MPJPE root-aligned), Accel in mm/frame^2
(LiDARCap's, ``bmlicap.metrics``).
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from simlidar.atomic import atomic_path

# glibc serves allocations over its mmap threshold (at most 32 MB by default) with fresh mappings and
# hands them back on free, so every training step faulted its activations in again: 0.15 s of system
# time a step of 4 x 64 points (93k page faults), a fifth of the step. Served from the heap and not
# trimmed, the same step takes 0.004 s of system time (2.9k faults); the memory stays with the process.
# For the training children of the studies and the benchmark (the Makefile exports the same).
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(4 << 30), "MALLOC_TRIM_THRESHOLD_": str(4 << 30)}

TRAIN_SEED = 100  # run seed of the shared training set
TEST_SEED = 1000  # test set of seed s: run seed TEST_SEED + s
ALIASES = {"base": "lidarcap-transformer"}  # the paper's "Base": LiDARCap with a transformer
METRICS = ("mpjpe", "pa_mpjpe", "accel")
METRIC_LABELS = {"mpjpe": "MPJPE (mm)", "pa_mpjpe": "PA-MPJPE (mm)", "accel": "Accel error (mm/frame²)",
                 "points": "measured points per frame (subject crop)"}
TRIVIAL_NAME = "trivial"  # the mean training pose at the point centroid (bmlicap.evaluate's)
# SMPL joints by body part, for per-part scores.
BODY_PARTS = {
    "torso": (0, 3, 6, 9, 13, 14),
    "head": (12, 15),
    "arms": (16, 17, 18, 19, 20, 21, 22, 23),
    "legs": (1, 2, 4, 5, 7, 8, 10, 11),
}


# ----------------------------------------------------------------------------- sizes

@dataclass(frozen=True)
class Sizes:
    """How big a study runs. frames: per sequence; points: per crop in the data files; seeds:
    test seeds (and training seeds when ``train_per_seed``).

    Training budget: ``epochs`` of ``samples_per_epoch`` windows (batches of ``batch_size``), so a
    run takes the same optimiser steps, and gives the same model, however busy the machine is;
    ``minutes`` only where ``epochs`` is 0 (or ``--minutes`` is given). ``train_points``: points a
    training window holds (0: the preset's 256); the pretraining study pretrains at it too.
    """

    train_sequences: int = 48
    test_sequences: int = 6
    frames: int = 48
    points: int = 256
    minutes: float = 15.0
    seeds: int = 3
    train_per_seed: bool = True
    samples_per_epoch: int = 256
    train_overrides: tuple[str, ...] = ()  # bmlicap.train --set items
    epochs: int = 0
    batch_size: int = 8
    train_points: int = 0
    model_overrides: tuple[tuple[str, tuple[str, ...]], ...] = ()  # (model, --set items) of one model only

    @property
    def window_points(self) -> int:
        return self.train_points or 256

    def overrides(self, model: str = "") -> tuple[str, ...]:
        """The bmlicap.train --set items of this size (over the small preset), with ``model``'s own."""
        out = [f"optim.batch_size={self.batch_size}"]
        if self.train_points:
            out.append(f"window.points={self.train_points}")
        own = dict(self.model_overrides).get(ALIASES.get(model, model), ())
        return tuple(out) + tuple(self.train_overrides) + tuple(own)

    @property
    def steps(self) -> int:
        return self.epochs * -(-self.samples_per_epoch // self.batch_size)


SIZES = {
    "full": Sizes(epochs=20),
    # Why these (README "What the quick numbers are"): a step of the small networks costs about
    # 1 CPU-second at batches of 4 windows of 16 frames x 64 points (2.2 s at 8 x 64, 3 s at
    # 8 x 128: the PointNet++ grouping dominates, not the point count), and the small LiDARCap
    # needs a few hundred steps to beat the mean pose on held-out data. 10 epochs of 128
    # windows: 320 steps, cosine from 1e-3 after 20 warm-up steps. A crop holds about 350
    # measured points at the lab's 6-7 m, so 64 of them still cover the body. BMLiCap peaks at
    # 3e-4: at 1e-3 its validation error rose from 222 mm at epoch 2 to 300 and stayed there
    # (README "What the quick numbers are": validation curves only, never the test sets).
    "quick": Sizes(train_sequences=16, test_sequences=3, frames=32, points=256, minutes=4.0, seeds=2,
                   train_per_seed=False, samples_per_epoch=128, epochs=10, batch_size=4, train_points=64,
                   train_overrides=("optim.warmup_steps=20",),
                   # shared_lr=0: the encoder and IK at 3e-4 too, as the committed quick results were made
                   # (before the preset trained them at 1e-3; see README "The benchmark")
                   model_overrides=(("bmlicap", ("optim.lr=3e-4", "optim.shared_lr=0")),)),
    # Seconds: the tests' size (a model barely trained; checks plumbing, not accuracy).
    "tiny": Sizes(train_sequences=3, test_sequences=1, frames=16, points=64, minutes=0.05, seeds=1,
                  train_per_seed=False, samples_per_epoch=8, epochs=1, batch_size=4, train_points=64),
}


# ----------------------------------------------------------------------------- hashing

def stable_hash(obj, n: int = 16) -> str:
    """Hex digest of a JSON-able object (keys sorted): cache keys of data, runs and cells."""
    text = json.dumps(obj, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON-able: {type(o).__name__}")


# ----------------------------------------------------------------------------- data

@dataclass(frozen=True)
class DataSpec:
    """One dataset to generate. ``generate``: GenerateConfig fields (a dict, so it hashes);
    ``effects``: {section: {field: value}} over the noise preset's effects (simlidar.effects)."""

    generate: dict
    effects: dict = field(default_factory=dict)

    def config(self):
        from simlidar.generate import config_from_mapping
        return config_from_mapping(dict(self.generate), "study data")

    def key(self) -> str:
        scene = self.generate.get("scene", "street")
        scene_text = Path(scene).read_text() if os.path.isfile(scene) else scene
        from simlidar.generate import GENERATOR_VERSION
        return stable_hash({"generate": self.config().to_dict(), "effects": self.effects,
                            "scene_text": scene_text, "version": GENERATOR_VERSION})

    def with_(self, effects: dict | None = None, **generate) -> "DataSpec":
        """This spec with some generate fields (and effects sections) replaced."""
        eff = {k: dict(v) for k, v in self.effects.items()}
        for sec, vals in (effects or {}).items():
            eff.setdefault(sec, {}).update(vals)
        return DataSpec({**self.generate, **generate}, eff)


def _generator(config, effects: dict):
    """A simlidar.generate.Generator whose effects carry ``effects`` over the preset's."""
    from simlidar.generate import Generator

    class StudyGenerator(Generator):
        def _effects(self, seed):
            cfg = super()._effects(seed)
            for section, vals in effects.items():
                cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **vals)})
            return cfg

    return StudyGenerator(config) if effects else Generator(config)


@contextlib.contextmanager
def folder_lock(folder: Path, ready: Callable[[], bool], log=print):
    """Hold ``folder/.lock`` (made with O_EXCL, holding our pid) while the block runs, so two
    studies sharing a cache never make the same data or run at once. Yields False when, after
    waiting for another live holder, ``ready()`` says the work is done already (skip it). A lock
    whose process is gone is taken over."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / ".lock"
    said = False
    while True:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text() or "0")
                os.kill(pid, 0)
                alive = True
            except (ValueError, ProcessLookupError, FileNotFoundError):
                alive = False
            except PermissionError:
                alive = True
            if not alive:
                lock.unlink(missing_ok=True)
                continue
            if not said:
                log(f"    waiting for process {pid}, which is making {folder}")
                said = True
            time.sleep(2.0)
            if ready():
                yield False
                return
            continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        break
    try:
        yield not ready()
    finally:
        lock.unlink(missing_ok=True)


def make_dataset(spec: DataSpec, cache: Path, log=print) -> Path:
    """The dataset file of ``spec`` in ``cache``, generated (or finished) when missing."""
    config = spec.config()
    folder = Path(cache) / "data" / spec.key()
    path = folder / "dataset.h5"
    if path.is_file():
        return path
    with folder_lock(folder, path.is_file, log) as todo:
        if todo:
            _generate(spec, config, folder, path, log)
    return path


def _generate(spec: DataSpec, config, folder: Path, path: Path, log) -> None:
    from simlidar.dataset import DatasetWriter
    from simlidar.generate import GENERATOR_VERSION

    t0 = time.perf_counter()
    writer = DatasetWriter(path, config={**config.to_dict(), "effects_overrides": spec.effects}, seed=config.seed,
                           points=config.points, generator_version=GENERATOR_VERSION, resume=True)
    gen = _generator(config, spec.effects)
    todo = [k for k in range(config.sequences) if k not in writer.done]
    for k in todo:
        frames, info, scans = gen.sequence(k)
        writer.write_sequence(info, frames, scans)
    writer.finalize(expected=range(config.sequences))
    (folder / "spec.json").write_text(json.dumps(dataclasses.asdict(spec), indent=2, default=_json_default) + "\n")
    log(f"    data {spec.key()}: {config.sequences} x {config.frames} frames ({config.scene}, {config.sensor}) "
        f"in {time.perf_counter() - t0:.0f} s")


def mean_points(path: Path) -> float:
    """Mean measured points per frame in the subject's crop before resampling (the file's
    ``crop_points_num``: ``points_num`` is capped at the crop size P), over the sequences' own
    rows (not the LiDARCap padding between them)."""
    from simlidar.dataset import open_dataset
    with open_dataset(path) as ds:
        num = np.asarray(ds.array("crop_points_num"), float)
        return float(np.concatenate([num[s.start:s.start + s.length] for s in ds.sequences]).mean())


# (The comment says distance_study.py, where it began: its text is part of the data cache key.)
FIELD_XML = """<!-- field: an open ground plane with a sensor on a pole (written by studies/distance_study.py) -->
<mujoco model="field">
  <worldbody>
    <geom name="ground_field" type="plane" size="120 120 0.1"/>
    <site name="lidar_pole" pos="0 0 1.8"/>
    <site name="subject_region" type="box" pos="20 0 0" size="2 2 0.01"/>
  </worldbody>
</mujoco>
"""


def field_scene(folder: Path) -> Path:
    """The open field's MJCF file in ``folder`` (written when missing): nothing in the way, room
    to run or to stand 40 m off. Mount ``lidar_pole``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "field.xml"
    if not path.is_file() or path.read_text() != FIELD_XML:
        with atomic_path(path) as tmp:
            tmp.write_text(FIELD_XML)
    return path


def read_sequences(path: Path) -> list:
    from bmlicap import data as bdata
    return bdata.read(path)


# ----------------------------------------------------------------------------- models

def known_models() -> tuple[str, ...]:
    """Model names ``bmlicap.train`` knows, with the aliases that stand for them."""
    from bmlicap.train import MODELS
    return tuple(MODELS) + tuple(a for a, m in ALIASES.items() if m in MODELS)


def default_models() -> list[str]:
    return ["lidarcap", "base"] + (["bmlicap"] if "bmlicap" in known_models() else [])


def parse_models(text: str) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    known = known_models()
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise ValueError(f"--models: {', '.join(bad) or 'none given'} unknown, expected some of {', '.join(known)}")
    return names


def parse_ckpts(items: Sequence[str]) -> dict[str, Path]:
    """``NAME=PATH`` items -> {NAME: PATH}; each file must be a bmlicap train checkpoint."""
    from bmlicap.checkpoint import load_checkpoint

    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--ckpt {item!r}: expected NAME=PATH, e.g. lidarcap=runs/x/best.pt")
        if name in out:
            raise ValueError(f"--ckpt: the name {name!r} is given twice")
        ckpt = load_checkpoint(path, kind="train")  # ValueError naming the file
        model = ckpt.get("model_name") or ckpt.get("config", {}).get("model")
        if model not in known_models():
            raise ValueError(f"--ckpt {item}: a {model!r} model, expected one of {', '.join(known_models())}")
        out[name] = Path(path)
    return out


@dataclass(frozen=True)
class TrainSpec:
    """One training run: model, data, seed, budget. ``init_encoder``: an encoder checkpoint."""

    model: str
    data: tuple[str, ...]  # dataset keys (DataSpec.key()), for the cache key only
    seed: int
    minutes: float
    samples_per_epoch: int
    init_encoder: str = ""
    overrides: tuple[str, ...] = ()
    epochs: int = 0  # > 0: a budget of epochs (equal steps for runs compared), not minutes

    def key(self) -> str:
        # The model code is part of a run: a change to bmlicap (an IK fix) trains again.
        return stable_hash({**dataclasses.asdict(self), "code": code_hash()})


def code_hash() -> str:
    """Hash of the bmlicap package's Python sources."""
    import bmlicap
    root = Path(bmlicap.__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


class _Children:
    """The command lines a study runs right now (``run_child``), so that a stop reaches them.

    Ctrl-C reaches a study's children through the process group, but SIGTERM (a batch
    scheduler's stop) reaches the study alone: its trainings and generators went on as orphans.
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.live: set[subprocess.Popen] = set()
        self.stopping = False


_CHILDREN = _Children()
# How long a stopped child may take to save its place (a training finishes its step).
STOP_GRACE_S = 120.0


def run_child(argv: list[str], **popen) -> subprocess.CompletedProcess:
    """``subprocess.run(argv, capture_output=True, text=True, **popen)`` that ``stopping_children``
    can stop; refuses (KeyboardInterrupt) to start one while the study is stopping."""
    with _CHILDREN.lock:
        if _CHILDREN.stopping:
            raise KeyboardInterrupt
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
        _CHILDREN.live.add(proc)
    try:
        out, err = proc.communicate()
    finally:
        with _CHILDREN.lock:
            _CHILDREN.live.discard(proc)
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@contextlib.contextmanager
def stopping_children(grace_s: float | None = None):
    """On a KeyboardInterrupt (Ctrl-C, or SIGTERM under ``sigterm_as_interrupt``) leaving this
    scope, SIGTERM every live ``run_child`` process and wait for it (trainings save ``last.pt``,
    generators keep their parts), killing what outlives the grace; then re-raise. Put it
    inside a thread pool's ``with``, whose exit waits for the threads that wait for children."""
    with _CHILDREN.lock:
        _CHILDREN.stopping = False  # a new scope (a study called again in one process) starts afresh
    try:
        yield
    except KeyboardInterrupt:
        # Stays set: the pool's queued tasks, which run once this scope is left, start nothing.
        with _CHILDREN.lock:
            _CHILDREN.stopping = True
            live = list(_CHILDREN.live)
        for proc in live:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + (STOP_GRACE_S if grace_s is None else grace_s)
        for proc in live:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        raise


def run_command(cmd: list[str], failure: str, progress: str, log=print) -> None:
    """Run a bmlicap command line on one thread; log its last line starting with ``progress``, or
    raise RuntimeError("<failure>: <its last line>") when it fails."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **MALLOC_ENV)
    proc = run_child(cmd, env=env)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"{failure}: {tail[0]}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(progress)]
    if lines:
        log(f"      {lines[-1]}")


def train_model(spec: TrainSpec, data_paths: Sequence[Path], cache: Path, log=print) -> Path:
    """The checkpoint of ``spec`` (``best.pt``, else ``last.pt``), training it when missing.

    ``bmlicap.train`` runs in a subprocess (one thread): its global seeding and thread settings
    stay out of this process. A run stopped part-way is resumed; ``done.json`` marks a run that
    used its whole budget. A budget of epochs follows the preset's cosine schedule; a budget of
    minutes runs at a constant learning rate.
    """
    run = Path(cache) / "runs" / f"{ALIASES.get(spec.model, spec.model)}-{spec.key()}"
    done = run / "done.json"
    if not done.is_file():
        with folder_lock(run, done.is_file, log) as todo:
            if todo:
                _train(spec, data_paths, run, done, log)
    for name in ("best.pt", "last.pt"):
        if (run / name).is_file():
            return run / name
    raise RuntimeError(f"{run}: training left no checkpoint")


def train_models(specs: dict[str, TrainSpec], data_paths: Sequence[Path], cache: Path, log=print,
                 jobs: int | None = None) -> dict[str, Path]:
    """{name: checkpoint} of each spec (:func:`train_model`), up to ``jobs`` trainings at once
    (default ``STUDY_JOBS`` from the environment, else all of them: each run is one thread, and
    three runs on two cores end together in 1.5 runs' time, where two then one take two)."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = jobs or int(os.environ.get("STUDY_JOBS", "0")) or len(specs)
    with ThreadPoolExecutor(max(1, min(jobs, len(specs) or 1))) as pool:
        futures = {name: pool.submit(train_model, spec, data_paths, cache, log) for name, spec in specs.items()}
        return {name: f.result() for name, f in futures.items()}


def _train(spec: TrainSpec, data_paths, run: Path, done: Path, log) -> None:
    """Run (or resume) ``bmlicap.train`` for ``spec`` into ``run``; ``done`` marks it finished."""
    model = ALIASES.get(spec.model, spec.model)
    budget = ["--epochs", str(spec.epochs)] if spec.epochs else ["--epochs", "100000", "--max-minutes",
                                                                 str(spec.minutes)]
    cmd = [sys.executable, "-m", "bmlicap.train", "--model", model, "--out", str(run), "--quiet",
           "--seed", str(spec.seed), *budget]
    if (run / "last.pt").is_file():
        cmd = [sys.executable, "-m", "bmlicap.train", "--out", str(run), "--resume", "--quiet"]
        if not spec.epochs:
            cmd += ["--max-minutes", str(spec.minutes)]
    else:
        for p in data_paths:
            cmd += ["--data", str(p)]
        # A budget of epochs is a known number of steps, so the rate can follow the preset's
        # cosine over them; a budget of minutes has no known end, so it runs at a constant rate.
        schedule = () if spec.epochs else ("optim.schedule=none",)
        for s in (*schedule, f"samples_per_epoch={spec.samples_per_epoch}", "val_fraction=0.2", *spec.overrides):
            cmd += ["--set", s]
        if spec.init_encoder:
            cmd += ["--init-encoder", spec.init_encoder]
    log(f"    training {spec.model} (seed {spec.seed}, "
        f"{f'{spec.epochs} epochs' if spec.epochs else f'{spec.minutes:g} min'}) -> {run}")
    run_command(cmd, f"bmlicap.train failed for {spec.model}", "epoch", log)
    done.write_text(json.dumps(dataclasses.asdict(spec), indent=2) + "\n")


@dataclass
class LoadedModel:
    name: str
    path: Path
    net: object
    cfg: object
    ckpt: dict

    @property
    def window(self):
        from dataclasses import replace
        return replace(self.cfg.window, stride=None)


def load_model(name: str, path: Path) -> LoadedModel:
    from bmlicap.evaluate import load_model as _load
    net, cfg, ckpt = _load(path)
    return LoadedModel(name, Path(path), net, cfg, ckpt)


# ----------------------------------------------------------------------------- windows and scoring

@dataclass
class WindowSet:
    """Test windows with their per-frame extras: ``windows`` list of bmlicap.data.Window;
    ``joint_visibility`` (W, T, 24) and ``visible_share`` (W, T) from the dataset (nan when
    absent); ``points_num`` (W, T) measured points per frame."""

    windows: list
    joint_visibility: np.ndarray
    visible_share: np.ndarray
    points_num: np.ndarray

    def __len__(self):
        return len(self.windows)

    def window(self, i):
        return self.windows[i]


def cut_windows(seqs: list, window_cfg, seed: int = 0) -> WindowSet:
    """Non-overlapping windows of ``window_cfg`` from ``seqs`` (point sampling seeded by ``seed``)."""
    from bmlicap import data as bdata

    ds = bdata.WindowDataset(seqs, window_cfg, augment=None, seed=seed)
    T = window_cfg.frames
    ws, jv, vs, pn = [], [], [], []
    for i in range(len(ds)):
        q, s = ds.index[i]
        seq = ds.sequences[q]
        ws.append(ds.window(i))
        ex = seq.extras
        jv.append(ex["joint_visibility"][s:s + T] if "joint_visibility" in ex else np.full((T, 24), np.nan))
        vs.append(ex["visible_share"][s:s + T] if "visible_share" in ex else np.full(T, np.nan))
        pn.append([len(p) for p in seq.points[s:s + T]])
    if not ws:
        raise ValueError(f"no window of {T} frames in the test data (sequences too short)")
    return WindowSet(ws, np.asarray(jv, np.float32), np.asarray(vs, np.float32), np.asarray(pn, np.int64))


def predict(model: LoadedModel, windows, body=None) -> dict[str, np.ndarray]:
    """{model.name: joints (W, T, 24, 3), "trivial": ..., "gt": ...} metres, window frame."""
    from bmlicap.evaluate import TRIVIAL, predict as _predict

    res = _predict(model.net, model.cfg, model.ckpt, windows, batch_size=8, body=body, with_pve=False)
    return {model.name: res[model.cfg.model]["joints"], TRIVIAL_NAME: res[TRIVIAL]["joints"], "gt": res["gt"]}


def joint_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(W, T, 24) mm: per-joint error after aligning both roots (the terms of MPJPE)."""
    p = pred - pred[..., :1, :]
    g = gt - gt[..., :1, :]
    return np.linalg.norm(p - g, axis=-1) * 1000.0


def score(pred: np.ndarray, gt: np.ndarray, fps: float | None = None) -> dict[str, float]:
    """MPJPE, PA-MPJPE (mm) and Accel (mm/frame^2) over all windows (``bmlicap.metrics``)."""
    from bmlicap import metrics
    r = metrics.evaluate(pred, gt)
    return {k: float(r[k]) for k in METRICS}


def part_scores(err: np.ndarray) -> dict[str, float]:
    """Mean per-joint error (mm) of each body part from :func:`joint_errors`' (W, T, 24)."""
    return {f"mpjpe_{part}": float(err[..., list(j)].mean()) for part, j in BODY_PARTS.items()}


VIS_BINS = (0.0, 0.05, 0.2, 0.4, 1.01)
VIS_LABELS = ("hidden (<5%)", "5-20%", "20-40%", ">40%")


def visibility_bins(err: np.ndarray, vis: np.ndarray) -> dict[str, float]:
    """Mean joint error (mm) binned by the joint's measured visible share (dataset
    ``joint_visibility``: the share of that part's surface in line of sight), and the share of
    joints in each bin. Root joint (0) excluded: its aligned error is 0 by construction."""
    e, v = err[..., 1:].reshape(-1), vis[..., 1:].reshape(-1)
    out = {}
    for k, label in enumerate(VIS_LABELS):
        sel = np.isfinite(v) & (v >= VIS_BINS[k]) & (v < VIS_BINS[k + 1])
        out[f"mpjpe_vis{k}"] = float(e[sel].mean()) if sel.any() else float("nan")
        out[f"share_vis{k}"] = float(sel.mean())
    return out


# ----------------------------------------------------------------------------- cells

class Cells:
    """Finished cells of a study, one JSON file each under ``<cache>/cells/<study>/``."""

    def __init__(self, cache: Path, study: str):
        self.dir = Path(cache) / "cells" / study

    def get(self, key_obj) -> list[dict] | None:
        p = self.dir / f"{stable_hash(key_obj)}.json"
        if p.is_file():
            return json.loads(p.read_text())["rows"]
        return None

    def put(self, key_obj, rows: list[dict]) -> None:
        p = self.dir / f"{stable_hash(key_obj)}.json"
        with atomic_path(p) as tmp:
            tmp.write_text(json.dumps({"key": key_obj, "rows": rows}, default=_json_default))

    def run(self, key_obj, compute: Callable[[], list[dict]]) -> tuple[list[dict], bool]:
        """(rows, was_cached): the cell's rows, computing and saving them when missing."""
        rows = self.get(key_obj)
        if rows is not None:
            return rows, True
        rows = compute()
        self.put(key_obj, rows)
        return rows, False


def evaluate_level(ctx: "Context", cells: "Cells", spec: DataSpec, seed: int, fields: dict,
                   models: dict[str, Path] | None = None, body=None) -> list[dict]:
    """Long rows of every model (and the trivial baseline, from the first one) on ``spec``'s data.

    Each row holds ``fields`` (the level), ``model``, ``seed``, ``metric``, ``value``. Metrics:
    MPJPE, PA-MPJPE, Accel, per body part (``mpjpe_<part>``), per joint-visibility bin
    (``mpjpe_vis<k>``, ``share_vis<k>``), and of the data: ``points`` (measured points per frame
    in the crop) and ``visible_share`` (of the body surface).
    """
    path = ctx.data(spec)
    models = ctx.model_paths(seed) if models is None else models
    if not models:
        return []
    npts = mean_points(path)
    seqs: list = []
    rows = []
    for i, (name, ckpt) in enumerate(models.items()):
        key = {"data": spec.key(), "ckpt": str(ckpt), "ckpt_mtime": Path(ckpt).stat().st_mtime, "name": name,
               "seed": seed, "fields": fields, "trivial": i == 0}

        def compute():
            if not seqs:
                seqs.extend(read_sequences(path))
            model = load_model(name, ckpt)
            ws = cut_windows(seqs, model.window, seed)
            res = predict(model, ws, body)
            out = []
            for method in ((name, TRIVIAL_NAME) if i == 0 else (name,)):
                err = joint_errors(res[method], res["gt"])
                vals = {**score(res[method], res["gt"]), **part_scores(err), **visibility_bins(err, ws.joint_visibility),
                        "visible_share": float(np.nanmean(ws.visible_share)), "points": npts}
                out += long_rows({**fields, "model": method, "seed": seed, "checkpoint": name}, vals)
            return out

        got, cached = cells.run(key, compute)
        m = next(r["value"] for r in got if r["metric"] == "mpjpe" and r["model"] == name)
        ctx.log(f"  {fields} seed {seed} {name}: MPJPE {m:.0f} mm, {npts:.0f} points" + (" (cached)" if cached else ""))
        rows += got
    return rows


# ----------------------------------------------------------------------------- the study run

@dataclass
class Context:
    """What a study's run needs besides its own levels: sizes, seeds, paths, models."""

    study: str
    sizes: Sizes
    seeds: tuple[int, ...]
    out: Path
    cache: Path
    models: list[str]  # to train when no checkpoints
    ckpts: dict[str, Path]
    args: dict
    data_only: bool = False
    t0: float = field(default_factory=time.perf_counter)
    ahead: bool = False  # with data_only: train the models in the background while the data are made
    _ahead: object = field(default=None, init=False, repr=False)
    _ahead_error: list = field(default_factory=list, init=False, repr=False)

    def log(self, msg: str) -> None:
        print(f"[{time.perf_counter() - self.t0:7.1f}s] {msg}", flush=True)

    def _train_ahead(self) -> None:
        """Start training every seed's models in a thread (the trainings are subprocesses), so the
        test data are made on the cores the trainings leave; :meth:`join_ahead` waits for them."""
        import threading
        real = dataclasses.replace(self, data_only=False, ahead=False)
        # The training set first, here: two threads making data would share one interpreter lock.
        real.data(real.train_spec())

        def work():
            try:
                for seed in self.seeds:
                    real.model_paths(seed)
            except BaseException as e:  # re-raised in the main thread by join_ahead
                self._ahead_error.append(e)

        self._ahead = threading.Thread(target=work, name="train-ahead", daemon=True)
        self._ahead.start()

    def join_ahead(self) -> None:
        if self._ahead is not None:
            self._ahead.join()
            if self._ahead_error:
                raise self._ahead_error[0]

    def base_spec(self, **generate) -> DataSpec:
        """The data every study starts from (the training set's settings); override fields."""
        s = self.sizes
        base = dict(scene="lab", sequences=s.test_sequences, frames=s.frames, points=s.points, sensor="ouster-os1-128",
                    occluders=0.0, noise="realistic", motions=[["walk", 2.0], ["jog", 1.0], ["wave", 1.0],
                                                               ["squat", 1.0], ["walk_curve", 1.0]])
        base.update(generate)
        return DataSpec(base)

    def train_spec(self) -> DataSpec:
        return self.base_spec(sequences=self.sizes.train_sequences, seed=TRAIN_SEED)

    def test_spec(self, seed: int, **generate) -> DataSpec:
        return self.base_spec(seed=TEST_SEED + seed, **generate)

    def data(self, spec: DataSpec) -> Path:
        # The first data a study asks for comes after all its input is checked: bad input has
        # stopped the study before any training starts.
        if self.ahead and self._ahead is None and not self.ckpts:
            self._train_ahead()
        return make_dataset(spec, self.cache, self.log)

    def model_paths(self, seed: int, train: DataSpec | None = None, init_encoder: str = "",
                    tag: str = "") -> dict[str, Path]:
        """{name: checkpoint} for test seed ``seed``: the --ckpt ones, else trained (cached);
        none with ``--data-only``."""
        if self.data_only:
            return {}
        if self.ckpts:
            return dict(self.ckpts)
        train = train or self.train_spec()
        path = self.data(train)
        tseed = seed if self.sizes.train_per_seed else 0
        out = {}
        for m in self.models:
            spec = TrainSpec(m, (train.key(),), tseed, self.sizes.minutes, self.sizes.samples_per_epoch, init_encoder,
                             self.sizes.overrides(m), epochs=self.sizes.epochs)
            out[(m + tag) if tag else m] = spec
        return train_models(out, [path], self.cache, self.log)


def add_common_args(p: argparse.ArgumentParser, study: str) -> None:
    p.add_argument("--quick", action="store_true", help="small sizes: the whole study in minutes on 2 CPU cores")
    p.add_argument("--size", choices=tuple(SIZES), default=None, help="full | quick | tiny (tests); --quick is quick")
    p.add_argument("--ckpt", action="append", default=[], metavar="NAME=PATH",
                   help="a trained checkpoint to score (repeatable); without any, models are trained")
    p.add_argument("--models", default=None,
                   help="models to train when no --ckpt is given (comma list; default lidarcap,base and "
                        "bmlicap where bmlicap.train knows it)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the size's)")
    p.add_argument("--minutes", type=float, default=None,
                   help="training budget per model in minutes, in place of the size's epochs (quick 10 x 128 "
                        "windows, full 20 x 256): a minute budget gives fewer steps on a busier machine")
    p.add_argument("--out", default=f"results/{study}", help=f"output folder (default results/{study})")
    p.add_argument("--cache", default="runs/study-cache", help="cache of data, runs and cells (shared by studies)")
    p.add_argument("--data-only", action="store_true", help="only make every level's data (warm the cache), then stop")


def context_from_args(args, study: str) -> Context:
    """Validate the common options (before anything is written) into a Context."""
    size = args.size or ("quick" if args.quick else "full")
    sizes = SIZES[size]
    if args.seeds is not None:
        if args.seeds < 1:
            raise ValueError(f"--seeds is {args.seeds}, expected a whole number >= 1")
        sizes = dataclasses.replace(sizes, seeds=args.seeds)
    if args.minutes is not None:
        if not args.minutes > 0:
            raise ValueError(f"--minutes is {args.minutes}, expected a positive training budget")
        sizes = dataclasses.replace(sizes, minutes=args.minutes, epochs=0)
    ckpts = parse_ckpts(args.ckpt)
    models = parse_models(args.models or ",".join(default_models()))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, expected a folder")
    args_d = {k: v for k, v in vars(args).items()}
    ahead = bool(args_d.pop("train_ahead", False))
    return Context(study, sizes, tuple(range(sizes.seeds)), out, Path(args.cache), models, ckpts,
                   dict(args_d, size=size), data_only=bool(getattr(args, "data_only", False)) or ahead, ahead=ahead)


def parse_levels(text: str | None, default: Sequence[float], name: str, lo: float, hi: float,
                 closed_hi: bool = True) -> tuple[float, ...]:
    """Comma list of numbers within [lo, hi] (or [lo, hi)), or ``default``."""
    if text is None:
        return tuple(default)
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"--{name} {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise ValueError(f"--{name}: no levels given")
    for v in vals:
        if not (np.isfinite(v) and lo <= v and (v <= hi if closed_hi else v < hi)):
            raise ValueError(f"--{name}: level {v:g} out of range, expected {lo:g} <= level "
                             f"{'<=' if closed_hi else '<'} {hi:g}")
    return vals


# ----------------------------------------------------------------------------- output

def summarise(rows: list[dict], keys: Sequence[str], metric: str) -> list[dict]:
    """Mean, min, max and count over seeds of ``metric`` per group of ``keys``, in first-seen order."""
    groups: dict = {}
    for r in rows:
        if r["metric"] != metric:
            continue
        groups.setdefault(tuple(r[k] for k in keys), []).append(r["value"])
    out = []
    for k, vals in groups.items():
        v = np.asarray(vals, float)
        f = v[np.isfinite(v)]
        out.append({**dict(zip(keys, k)), "mean": float(f.mean()) if f.size else float("nan"),
                    "min": float(f.min()) if f.size else float("nan"),
                    "max": float(f.max()) if f.size else float("nan"),
                    "std": float(f.std()) if f.size else float("nan"), "n": int(f.size)})
    return out


def markdown_table(rows: list[dict], row_key: str, col_key: str, metric: str, fmt: str = "{:.1f}",
                   filt: Callable[[dict], bool] = lambda r: True, col_fmt: Callable = str) -> str:
    """A markdown table: a row per ``row_key`` value, a column per ``col_key``, cells
    "mean ± std (n seeds)" of ``metric``."""
    sub = [r for r in rows if filt(r)]
    summ = summarise(sub, (row_key, col_key), metric)
    rows_v = list(dict.fromkeys(s[row_key] for s in summ))
    cols_v = list(dict.fromkeys(s[col_key] for s in summ))
    look = {(s[row_key], s[col_key]): s for s in summ}
    out = io.StringIO()
    out.write(f"| {row_key} | " + " | ".join(col_fmt(c) for c in cols_v) + " |\n")
    out.write("|---|" + "---:|" * len(cols_v) + "\n")
    for rv in rows_v:
        cells = []
        for cv in cols_v:
            s = look.get((rv, cv))
            if s is None or not np.isfinite(s["mean"]):
                cells.append("–")
            else:
                cells.append(fmt.format(s["mean"]) + (f" ± {fmt.format(s['std'])}" if s["n"] > 1 else ""))
        out.write(f"| {rv} | " + " | ".join(cells) + " |\n")
    return out.getvalue()


def plot_panels(rows: list[dict], path: Path, x: str, metrics: Sequence[str], xlabel: str,
                panels: Sequence[tuple] = (("", lambda r: True),),
                title: str = "", xscale: str = "linear", line_key: str = "model", invert_x: bool = False,
                ylabel: str | None = None) -> None:
    """PNG: a row of panels per metric and a column per ``panels`` entry ``(title, filter)`` or
    ``(title, filter, xlabel)``; a line per ``line_key`` value (mean over seeds) with a band from
    the lowest to the highest seed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(metrics), len(panels), figsize=(5.2 * len(panels), 3.6 * len(metrics)),
                             squeeze=False)
    names = list(dict.fromkeys(r[line_key] for r in rows))
    colors = {n: plt.cm.tab10(i % 10) for i, n in enumerate(names)}
    for i, metric in enumerate(metrics):
        for j, panel in enumerate(panels):
            ptitle, filt = panel[:2]
            ax = axes[i][j]
            sub = [r for r in rows if filt(r)]
            for n in names:
                s = [q for q in summarise([r for r in sub if r[line_key] == n], (x,), metric) if np.isfinite(q["mean"])]
                if not s:
                    continue
                s.sort(key=lambda q: q[x])
                xs = np.array([q[x] for q in s], float)
                ax.plot(xs, [q["mean"] for q in s], marker="o", color=colors[n], label=n,
                        ls="--" if n == TRIVIAL_NAME else "-", ms=4)
                ax.fill_between(xs, [q["min"] for q in s], [q["max"] for q in s], color=colors[n], alpha=0.2)
            ax.set_xscale(xscale)
            if xscale == "log":  # ticks at the levels, written plainly (10, 30, 100 rather than 10^1)
                xs_all = sorted({float(r[x]) for r in sub if r["metric"] == metric})
                ax.minorticks_off()
                ax.set_xticks(xs_all, [f"{v:g}" for v in xs_all])
            if invert_x:
                ax.invert_xaxis()
            ax.set_xlabel(panel[2] if len(panel) > 2 else xlabel)
            ax.set_ylabel(ylabel or METRIC_LABELS.get(metric, metric))
            if ptitle:
                ax.set_title(ptitle)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
    if title:
        fig.suptitle(title + "\n(line: mean over seeds; band: min-max over seeds)", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def versions() -> dict:
    import torch

    from simlidar.generate import GENERATOR_VERSION
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    except OSError:
        commit = ""
    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "simlidar_generator": GENERATOR_VERSION, "git_commit": commit}


class DataOnly(Exception):
    """Raised by a study after ``--data-only`` has made its data: nothing to score or write."""


def seed_note(ctx: Context) -> str:
    """What the spread over seeds covers, for a table's header."""
    if ctx.ckpts:
        return "the spread is over test-data seeds (the checkpoints given)"
    if ctx.sizes.train_per_seed:
        return "each seed trains its models and makes its test data anew"
    return "the spread is over test-data seeds only (this size trains one set of models, seed 0)"


def stop_if_data_only(ctx: Context) -> None:
    if ctx.data_only:
        if ctx.ahead:
            ctx.log("every level's data made; waiting for the trainings")
            ctx.join_ahead()
        else:
            ctx.log("--data-only: stopping before scoring")
        raise DataOnly()


def write_results(ctx: Context, rows: list[dict], config: dict, table: str) -> None:
    """``<study>.csv``, ``table.md`` and ``config.json`` into ``ctx.out`` (atomically)."""
    ctx.out.mkdir(parents=True, exist_ok=True)
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_path(ctx.out / f"{ctx.study}.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    with atomic_path(ctx.out / "table.md") as tmp:
        tmp.write_text(table)
    full = {"study": ctx.study, "size": ctx.args.get("size"), "sizes": dataclasses.asdict(ctx.sizes),
            "seeds": list(ctx.seeds), "train_seed": TRAIN_SEED, "test_seed_base": TEST_SEED,
            "models": {k: str(v) for k, v in ctx.ckpts.items()} or ctx.models, "args": ctx.args,
            "versions": versions(), **config}
    with atomic_path(ctx.out / "config.json") as tmp:
        tmp.write_text(json.dumps(full, indent=2, default=_json_default) + "\n")


def data_rows(rows: list[dict]) -> list[dict]:
    """The rows of one method only (the trivial baseline's, present once per data set), named
    "data": for the metrics of the data (points, visible share) that every model shares."""
    return [{**r, "model": "data"} for r in rows if r["model"] == TRIVIAL_NAME]


def long_rows(base: dict, values: dict[str, float]) -> list[dict]:
    """One row per metric: ``{**base, "metric": k, "value": v}``."""
    return [{**base, "metric": k, "value": float(v)} for k, v in values.items()]


def main(parser: argparse.ArgumentParser, run: Callable, argv=None, train_ahead: bool = True) -> int:
    """Parse, run; a ValueError is one line ``error: ...`` on stderr and exit 2.

    When the study trains its models (no ``--ckpt``, no ``--data-only``) and ``train_ahead``, it
    runs twice: a first pass makes every level's data while the models train in the background,
    then the real pass scores them (the data, runs and cells all cached: nothing is made twice).
    """
    from simlidar.generate.signals import sigterm_as_interrupt

    args = parser.parse_args(argv)
    try:
        with sigterm_as_interrupt(), stopping_children():
            if train_ahead and not args.ckpt and not args.data_only:
                try:
                    run(argparse.Namespace(**vars(args), train_ahead=True))
                except DataOnly:
                    pass
            run(args)
    except DataOnly:
        print("--data-only: every level's data is in the cache", flush=True)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        return stopped_line(e)
    return 0


def stopped_line(interrupt: KeyboardInterrupt, kept: str = "finished cells are kept") -> int:
    """Print a stopped study's one line; its exit status (130 Ctrl-C, 143 SIGTERM)."""
    from simlidar.generate.signals import Terminated
    how = "terminated (SIGTERM)" if isinstance(interrupt, Terminated) else "interrupted"
    print(f"{how}: run the same command again to continue ({kept})", file=sys.stderr)
    return 128 + (signal.SIGTERM if isinstance(interrupt, Terminated) else signal.SIGINT)


