"""Pretraining benefit: a pretrained encoder, fine-tuned, against the same network from scratch.

    python studies/pretraining_benefit.py --quick
    python studies/pretraining_benefit.py --fractions 10,30,100 --real LiDARHuman26M/test.hdf5

The design card's third use. ``bmlicap.pretrain`` pretrains the PointNet++ encoder on simulated
single frames of one domain (the lab and the street, Ouster OS1-128); the model is then
fine-tuned on another (the crowd and the slope), from that encoder or from scratch, with equal
budgets (the same epochs of the same number of windows: equal optimiser steps), on 10, 30 and
100 % of a fine-tuning set (the first sequences of it: the smaller sets are subsets of the
larger; at least 2 sequences a scene, as bmlicap.train holds one out to validate), and both are tested on held-out crowd and slope sequences. Each seed pretrains,
fine-tunes and tests anew where the size trains per seed (full); quick shares one pretraining.

``--real FILE`` (a LiDARHuman26M or SLOPER4D file, anything ``bmlicap.data.read`` reads) fine-tunes
and tests on that instead: its sequences (or, for a single capture, its frames) are split 70/30
in order into a fine-tuning pool and a test part; the pool's fractions are written as frame-list
pickles (``bmlicap.readers.livehps``'s layout) in the cache for ``bmlicap.train``.

The gain is scratch minus pretrained MPJPE per seed; it is reported as a gain only when its mean
exceeds its spread (the standard deviation over seeds; with one seed, never).

Writes results/pretraining_benefit/: pretraining_benefit.csv, table.md, config.json,
pretraining.png (error against the fine-tuning share, a line per arm) and gain.png.
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402

import numpy as np  # noqa: E402

from studies import common  # noqa: E402

STUDY = "pretraining_benefit"
FRACTIONS = (10.0, 30.0, 100.0)
PRETRAIN_SCENES = ("lab", "street")
TARGET_SCENES = ("crowd", "slope")
# (pretrain epochs, fine-tune epochs, windows per fine-tune epoch, pool sequences per target
# scene, default fractions) per size. bmlicap.train holds out a sequence of each file for
# validation: a subset has at least 2. Quick fine-tunes 6 epochs of 64 windows (96 steps at
# the quick batch of 4, a third of what the other studies' quick models get): few enough that
# the scratch arm is short of data and steps, which is where pretraining should show.
BUDGETS = {"full": (10, 20, 256, 40, FRACTIONS), "quick": (4, 6, 64, 20, (10.0, 100.0)),
           "tiny": (1, 1, 8, 2, FRACTIONS)}


def pretrain(ctx: common.Context, paths: list[Path], seed: int, epochs: int, points: int) -> Path:
    """The encoder checkpoint pretrained on ``paths`` (cached by its inputs)."""
    key = common.stable_hash({"data": [str(p) for p in paths], "seed": seed, "epochs": epochs, "points": points,
                              "code": common.code_hash()})
    run = ctx.cache / "pretrain" / key
    enc = run / "encoder.pt"
    if not enc.is_file():
        ctx.log(f"    pretraining the encoder ({epochs} epochs, seed {seed}) -> {run}")
        cmd = [sys.executable, "-m", "bmlicap.pretrain", "--out", str(run), "--encoder", "small", "--points",
               str(points), "--epochs", str(epochs), "--seed", str(seed), "--quiet"]
        for p in paths:
            cmd += ["--data", str(p)]
        common.run_command(cmd, "bmlicap.pretrain failed", "pretrain epoch", ctx.log)
    return enc


def write_frames_pickle(seqs: list, path: Path) -> Path:
    """Sequences as a frame-list pickle (``bmlicap.readers.livehps``' keys), for bmlicap.train."""
    from simlidar.body import load_body
    body = load_body()
    frames = []
    for s in seqs:
        # LiveHPS's T is the pelvis position, not SMPL's translation (bmlicap.readers.livehps)
        _, joints = body.forward(np.asarray(s.pose).reshape(-1, 24, 3), np.asarray(s.betas), np.asarray(s.trans))
        pelvis = np.asarray(joints, np.float32)[:, 0]
        for t in range(len(s.points)):
            frames.append({"motion_id": s.name, "pc": np.asarray(s.points[t], np.float32),
                           "T_1": pelvis[t], "gt": np.asarray(s.pose[t], np.float32).reshape(72),
                           "shape": np.asarray(s.betas[t], np.float32)})
    from simlidar.atomic import atomic_path
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump(frames, f)
    return path


def split_real(seqs: list, window: int) -> tuple[list, list]:
    """(pool, test): the first 70 % of the sequences and the rest; one sequence is split by frames."""
    from dataclasses import replace
    if len(seqs) >= 2:
        k = max(1, min(len(seqs) - 1, int(round(0.7 * len(seqs)))))
        return seqs[:k], seqs[k:]
    s = seqs[0]
    n = len(s.points)
    k = int(round(0.7 * n))
    if k < 2 * window or n - k < window:
        raise ValueError(f"--real: {s.name} has {n} frames, expected at least {int(np.ceil(3 * window / 0.7))} "
                         f"to split into fine-tuning and test windows of {window}")

    def part(a, b, tag):
        return replace(s, name=f"{s.name}#{tag}", pose=s.pose[a:b], betas=s.betas[a:b], trans=s.trans[a:b],
                       points=s.points[a:b], joints=None if s.joints is None else s.joints[a:b],
                       extras={k_: v[a:b] for k_, v in s.extras.items()})
    return [part(0, k, "pool")], [part(k, n, "test")]


def subset(seqs: list, fraction: float) -> list:
    """The first ``fraction`` of the pool: whole sequences, or the first frames of a single one."""
    from dataclasses import replace
    if len(seqs) >= 2:
        return seqs[:max(1, int(round(fraction * len(seqs))))]
    s = seqs[0]
    n = max(1, int(round(fraction * len(s.points))))
    return [replace(s, pose=s.pose[:n], betas=s.betas[:n], trans=s.trans[:n], points=s.points[:n],
                    joints=None if s.joints is None else s.joints[:n], extras={})]


def run(args) -> dict:
    fractions = common.parse_levels(args.fractions, (1.0,), "fractions", 1.0, 100.0)  # validated here
    if args.ckpt:
        raise ValueError("--ckpt: this study trains its own pairs (pretrained and scratch); "
                         "give --encoder PATH to use an encoder pretrained elsewhere")
    if args.real and not Path(args.real).exists():
        raise ValueError(f"--real {args.real}: no such file or folder")
    if args.encoder:
        from bmlicap.checkpoint import load_checkpoint
        load_checkpoint(args.encoder, kind="encoder")
    ctx = common.context_from_args(args, STUDY)
    model = ctx.models[0]
    pre_epochs, ft_epochs, ft_samples, pool_n, default_fractions = BUDGETS[ctx.args["size"]]
    if args.fractions is None:
        fractions = default_fractions
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError(f"--epochs is {args.epochs}, expected >= 1")
        ft_epochs = args.epochs
    real = None
    if args.real:
        from bmlicap import data as bdata
        real = bdata.read(args.real)  # DatasetFormatError is a ValueError: one line, exit 2
    cells = common.Cells(ctx.cache, STUDY)
    ctx.log(f"{STUDY}: size {ctx.args['size']}, seeds {list(ctx.seeds)}, model {model}, fractions {list(fractions)} %, "
            f"pretrain {pre_epochs} epochs, fine-tune {ft_epochs} epochs x {ft_samples} windows"
            + (f", real data {args.real}" if real else ""))
    from simlidar.body import load_body
    body = load_body()
    rows: list = []
    for seed in ctx.seeds:
        tseed = seed if ctx.sizes.train_per_seed else 0
        if args.encoder:
            enc = Path(args.encoder)
        else:
            pre = [ctx.data(ctx.base_spec(scene=s, sequences=ctx.sizes.train_sequences, seed=common.TRAIN_SEED))
                   for s in PRETRAIN_SCENES]
            enc = None if ctx.data_only else pretrain(ctx, pre, tseed, pre_epochs, ctx.sizes.window_points)
        if real is None:
            pools = [ctx.base_spec(scene=s, sequences=pool_n, seed=common.TRAIN_SEED + 1, occluders=1.0)
                     for s in TARGET_SCENES]
            tests = [ctx.test_spec(seed, scene=s, occluders=1.0) for s in TARGET_SCENES]
            test_seqs = [q for t in tests for q in common.read_sequences(ctx.data(t))]
            test_key = [t.key() for t in tests]
        else:
            pool, test_seqs = split_real(real, 16)
            test_key = [str(Path(args.real).resolve()), "test"]
        for f in fractions:
            if real is None:
                specs = [p.with_(sequences=max(2, int(round(f / 100 * pool_n)))) for p in pools]
                paths = [ctx.data(s) for s in specs]
                data_keys = tuple(s.key() for s in specs)
            else:
                folder = ctx.cache / "real" / common.stable_hash([str(Path(args.real).resolve()), f])
                folder.mkdir(parents=True, exist_ok=True)
                paths = [write_frames_pickle(subset(pool, f / 100), folder / "finetune.pkl")]
                data_keys = (str(Path(args.real).resolve()), f"{f:g}%")
            if ctx.data_only:
                continue
            runs = {arm: common.TrainSpec(model, data_keys, tseed, ctx.sizes.minutes, ft_samples, init_encoder=init,
                                          overrides=ctx.sizes.overrides(model), epochs=ft_epochs)
                    for arm, init in (("pretrained", str(enc)), ("scratch", ""))}
            ckpts = common.train_models(runs, paths, ctx.cache, ctx.log)  # both arms at once
            for arm, ckpt in ckpts.items():
                # The trivial baseline (the fine-tuning set's mean pose at the point centroid) is
                # the same for both arms: scored once, with the scratch arm.
                trivial = arm == "scratch"
                # the fraction is part of the key: two fractions may give one data set (tiny sizes)
                key = {"test": test_key, "ckpt": str(ckpt), "mtime": ckpt.stat().st_mtime, "seed": seed,
                       "trivial": trivial, "level": f}

                def compute():
                    m = common.load_model(arm, ckpt)
                    ws = common.cut_windows(test_seqs, m.window, seed)
                    res = common.predict(m, ws, body)
                    nseq = sum(len(common.read_sequences(p)) for p in paths)
                    return [r for method in ((arm, common.TRIVIAL_NAME) if trivial else (arm,))
                            for r in common.long_rows({"model": method, "level": f, "seed": seed, "mode": "finetune",
                                                       "finetune_sequences": nseq}, common.score(res[method], res["gt"]))]

                got, cached = cells.run(key, compute)
                mp = next(r["value"] for r in got if r["metric"] == "mpjpe" and r["model"] == arm)
                ctx.log(f"  {f:g} % {arm} seed {seed}: MPJPE {mp:.0f} mm" + (" (cached)" if cached else ""))
                rows += got
    common.stop_if_data_only(ctx)
    gains = []
    look = {(r["model"], r["level"], r["seed"], r["metric"]): r["value"] for r in rows}
    for (arm, f, seed, metric), v in list(look.items()):
        if arm == "scratch" and ("pretrained", f, seed, metric) in look:
            gains.append({"model": "gain (scratch - pretrained)", "level": f, "seed": seed, "mode": "gain",
                          "metric": metric, "value": v - look[("pretrained", f, seed, metric)]})
    md = ["# Pretraining benefit\n\n",
          f"Size **{ctx.args['size']}**, seeds {list(ctx.seeds)} (mean ± std over seeds; "
          + ("an encoder given, " if args.encoder else "")
          + f"{common.seed_note(ctx)}), model {model}. "
          + (f"Fine-tuned and tested on {args.real}." if real else
             f"Pretrained on {' + '.join(PRETRAIN_SCENES)}; fine-tuned ({ft_epochs} epochs x "
             f"{ft_samples} windows, both arms) and tested on {' + '.join(TARGET_SCENES)}.")
          + f" `{common.TRIVIAL_NAME}` is the fine-tuning set's mean pose at the point centroid."
          + " Errors in mm (Accel mm/frame^2) against the share of the fine-tuning set used (%).\n"]
    for metric in common.METRICS:
        md.append(f"\n## {common.METRIC_LABELS[metric]}\n\n")
        md.append(common.markdown_table(rows + gains, "model", "level", metric, col_fmt=lambda c: f"{c:g} %"))
    nseq = {r["level"]: r.get("finetune_sequences") for r in rows}
    md.append("\nFine-tuning sequences (all target scenes): " + ", ".join(f"{k:g} %: {v}" for k, v in nseq.items())
              + ".\n")
    md.append("\n## Verdict (MPJPE gain = scratch - pretrained, mean ± std over seeds)\n\n")
    for s in common.summarise(gains, ("level",), "mpjpe"):
        verdict = ("gain" if s["mean"] > s["std"] and s["n"] > 1 else
                   "loss" if s["mean"] < -s["std"] and s["n"] > 1 else "no gain (within the spread)")
        md.append(f"- {s['level']:g} %: {s['mean']:+.1f} ± {s['std']:.1f} mm over {s['n']} seed(s): **{verdict}**\n")
    md = "".join(md)
    common.write_results(ctx, rows + gains, {"fractions_pct": fractions, "pretrain_scenes": PRETRAIN_SCENES,
                                             "target_scenes": TARGET_SCENES, "pretrain_epochs": pre_epochs,
                                             "finetune_epochs": ft_epochs, "finetune_windows_per_epoch": ft_samples,
                                             "pool_sequences": pool_n,
                                             "real": args.real, "encoder": args.encoder, "model": model}, md)
    common.plot_panels(rows, ctx.out / "pretraining.png", "level", common.METRICS,
                       "fine-tuning data used (% of the set)", title="Pretrained encoder vs scratch", xscale="log")
    common.plot_panels(gains, ctx.out / "gain.png", "level", ("mpjpe",), "fine-tuning data used (% of the set)",
                       title="MPJPE gain of pretraining (scratch - pretrained; > 0 helps)", xscale="log",
                       ylabel="MPJPE gain (mm), scratch - pretrained")
    ctx.log(f"wrote {ctx.out}/{STUDY}.csv, table.md, config.json, pretraining.png, gain.png")
    print(md)
    from simlidar.atomic import atomic_path
    with atomic_path(ctx.out / "verdict.json") as tmp:
        tmp.write_text(json.dumps(common.summarise(gains, ("level",), "mpjpe"), indent=2) + "\n")
    return {"rows": rows, "gains": gains, "out": ctx.out}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/pretraining_benefit.py", description=__doc__.split("\n")[0])
    common.add_common_args(p, STUDY)
    p.add_argument("--fractions", default=None, help="shares of the fine-tuning set in %% (1..100; default 10,30,100; "
                                                     "quick 10,100)")
    p.add_argument("--real", default=None, help="a real dataset file to fine-tune and test on instead")
    p.add_argument("--encoder", default=None, help="a pretrained encoder checkpoint (bmlicap.pretrain) to use")
    p.add_argument("--epochs", type=int, default=None, help="fine-tuning epochs (both arms)")
    return p


def main(argv=None) -> int:
    # Its trainings need the pretrained encoder first: no background training of shared models.
    return common.main(parser(), run, argv, train_ahead=False)


if __name__ == "__main__":
    sys.exit(main())
