"""Study: the Earth's field along the chain, and its compensation (docs/strainnet.md).

A sensor on segment 2 or 3 is turned by the segments below it, so the Earth's field it
measures changes with the pose of the chain; the paper's per-sensor networks cannot see
that. This script measures it on the simulated rigs at the paper's sizes and compares
ways to remove it, all on the same takes:

- takes: the paper's two rigs simulated into a data folder as ``hallnb reproduce`` does
  (``hallnb.rig.sim.folder.write_data_folder``, docs/data.md: ``<rig>/train/random/``,
  ``<rig>/test/<program>/``, each take's ``truth.npz`` beside its files; ``--data``,
  default ``<out>/data/simulated``; takes already there are reused), their ground truth
  made by notebook 03's step with ``<out>`` as the results root
  (``hallnb.face.rig_tables``: ``<out>/data/processed/<rig>/<take>.parquet`` and the clock
  maps), where missing. Full sizes: three segments, 1500 s training take, test programs
  cs-y, cs-yz, c-torsion, s-torsion, combined; one segment, 300 s, twist-circle (the
  folder's ``rate`` and ``rotate`` takes are not scored). And the same takes simulated
  without the Earth's field (``make_device(..., earth_field=(0, 0, 0))``, same device
  seed, take seeds, lengths, motion and noise) under ``<out>/takes-noearth/<rig>/<take>``.
  The Earth-free takes reuse the labels of the processed tables (the mocap is the same
  take); only their fields differ, matched sample by sample on the board's stamps;
- methods (each trained on the training take's mocap labels, rows ``valid & label_ok``,
  time-ordered 70/15/15 split, Levenberg-Marquardt, the pipeline's epochs, seed 0):
  ``paper`` (3-10-8-6-3 per sensor), ``paper, Earth off`` (the same on the Earth-free
  takes: what a perfect compensation reaches), ``(a) chain`` (hallnb.learn.earth:
  segments in order, ``B_i - dE_i`` with ``E`` fitted on the training take),
  ``(a) chain, true E`` (diagnostic: the simulator's ``E``), ``(b) + R_b^T E`` (a
  departure from the paper: network ``i`` gets the fitted Earth field in its segment's
  base frame as 3 more inputs, 6-10-8-6-3), ``(b) + R_b`` (9 more inputs, the chain's
  rotation, no ``E`` needed, 12-10-8-6-3; trained by the project's LM through the private
  ``hallnb.learn._mlp`` and ``_training``: the public ``StrainNet`` takes 3 inputs only),
  ``(c) inversion`` (every pair calibrated from the rig's designed magnet,
  ``hallnb.learn.nominal_layouts`` and ``calibrate``, on all the training block's rows at
  most 3000 frames, the Earth in the offset; inverted by ``hallnb.learn.invert_pairs``),
  ``(c) inversion + chain`` (the Earth turned through the estimated chain,
  ``hallnb.learn.calibrate_rig``: ``sensor_arcs``, one Earth vector fitted per pair),
  ``(c) inversion + chain behind 1`` (the same for pairs 2 and 3, pair 1 with the Earth
  in its offset: the pairs of the two above, each pair being calibrated on its own) and
  ``(c) inversion, Earth off``, calibrated on the same labels;
- scores: per segment and axis, mean and largest absolute error against the simulator's
  true strains (``sensor_pcas``) and against the mocap labels, pooled over the test
  programs (and the test split); markers and tip (PCAS shape of the predictions,
  ``hallnb.shape.reconstruct``; each test take aligned with its tracking by notebook 05's
  ``hallnb.face.steps_05.reconstruct_take`` and given its truth by
  ``hallnb.evaluation.shape.with_truth``) against the tracked markers (Table III's cells, the mean
  per program and marker) and against the true markers; the share of each error
  explained by the true strains of the segments below (quadratic regression, R^2) and
  by the segment's own; how many own-rotation passes the chain needs.

Results go to ``<out>/results.json`` and ``<out>/results.md`` (default
``out/earth-study``); ``<out>`` is also the results root of the ground truth
(``<out>/tables/``, ``<out>/data/processed/``). Run from the repository root::

    PYTHONPATH=. nice -n 10 python benchmarks/study_earth_chain.py [--quick]

``--data DIR`` simulates into (or reuses the current takes of) another data folder, for
example the ``OUT/data/simulated`` that ``hallnb reproduce`` made at the same sizes; it
must be the simulator's (the study needs each take's truth and its Earth-free twin).

Time on the shared 2-core development machine (load average about 8, other work beside
it), measured before the data folder: 2 min to simulate the Earth-free takes and 4 min to
simulate and process the pipeline's takes when they are missing, then 32-44 min for the
trainings (six three-segment network sets of 25 LM epochs, 2.5-4 min each; three
one-segment sets of 150), the calibrated inversions and the scores. ``--quick`` (the
pipeline's quick sizes, 15 epochs), with the data folder: 8 min from nothing at a load
average of 5-10 (15 s to simulate the folder, 4 min to make the three-segment ground
truth and the Earth-free takes, 3 min for the three-segment trainings, inversions and
scores, 1 min for the one-segment rig); 2 min when all of those are there, with the same
numbers. The trained networks are saved under ``<out>/models``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from itertools import combinations_with_replacement
from pathlib import Path

import numpy as np
import torch

from hallnb import learn
from hallnb.data import read_clock_json, table_arrays
from hallnb.evaluation.shape import with_truth
from hallnb.evaluation.truth import truth_at
from hallnb.face import open_data, rig_outputs, rig_tables
from hallnb.face.pipeline import simulated_folder, training_budget
from hallnb.face.steps_05 import reconstruct_take
from hallnb.kernels.lie import exp_so3
from hallnb.learn import _mlp, _training  # (b)'s wider networks: no public trainer for them
from hallnb.rig import read_capture
from hallnb.rig.sim import make_device, read_truth, simulate_take, write_take
from hallnb.rig.sim.folder import RIG_NAMES, TRAIN_TAKE, take_seconds, take_seed, write_data_folder
from hallnb.shape import marker_errors, reconstruct

AXES = ("torsion", "bending_y", "bending_z")
#: The paper's test programs, which the study scores on (the data folder's ``rate`` and
#: ``rotate`` takes are not among them: Fig. 7's strain-rate check and the undeformed rod).
PROGRAMS = {1: ("twist-circle",), 3: ("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined")}


# ============================================================================ takes
def earth_free_take(
    out: Path, rig: str, segments: int, program: str, quick: bool, seed: int = 0
) -> Path:
    """The Earth-free twin of a take of the simulated data folder (same device seed,
    take seed and length: :func:`hallnb.rig.sim.folder.write_data_folder`'s), under
    ``<out>/takes-noearth/<rig>/<take>``; reused when its ``take.json`` matches."""
    name = TRAIN_TAKE if program == "train" else program
    folder = out / "takes-noearth" / rig / name
    want = {
        "program": program,
        "seconds": take_seconds(program, segments, quick),
        "seed": take_seed(seed, program),
        "device_seed": 0,
    }
    try:
        meta = json.loads((folder / "take.json").read_text())
        current = (folder / "serial.log").is_file() and all(
            meta.get(k) == v for k, v in want.items()
        )
    except (OSError, ValueError):
        current = False
    if not current:
        dev = make_device(segments, 0, earth_field=(0.0, 0.0, 0.0))
        write_take(simulate_take(dev, program, want["seconds"], want["seed"]), folder)
        print(f"simulated {rig}/{name} without the Earth's field", flush=True)
    return folder


def load_take(take, table, free: Path, segments: int) -> dict:
    """A processed take's valid rows, their truth, and the Earth-free fields of the same
    samples."""
    d = table_arrays(table)
    truth = read_truth(take.path)
    q_true = truth_at(truth, "sensor_pcas", d.t)
    cap = read_capture(free / "serial.log")
    j = np.clip(np.searchsorted(cap.t_board_s, d.t), 0, len(cap.t_board_s) - 1)
    if np.max(np.abs(cap.t_board_s[j] - d.t)) > 1e-6:
        raise RuntimeError(f"{free}: its samples are not those of {take.path}")
    E_base = truth["sensor_base_pose"][0, :3, :3].T @ make_device(segments, 0).earth_field
    return {
        "name": take.name,
        "take": take,
        "t": d.t,
        "B": d.B,
        "B_off": np.asarray(cap.B[j], dtype=float),
        "t_off_all": np.asarray(cap.t_board_s, dtype=float),
        "B_off_all": np.asarray(cap.B, dtype=float),
        "q": d.q,
        "q_true": q_true,
        "label_ok": d.label_ok,
        "E_true": E_base,
    }


# ============================================================================ (c) inversion
class CalibratedInversion:
    """(c): every pair calibrated on the training rows (all of them, at most 3000 evenly
    spaced frames, from the rig's designed magnets), then the field inverted frame by
    frame (:func:`hallnb.learn.invert_pairs`)."""

    def __init__(self, calibrations, lengths) -> None:
        self.calibrations, self.lengths = list(calibrations), lengths

    def predict(self, B: np.ndarray) -> np.ndarray:
        return learn.invert_pairs(self.calibrations, B, lengths=self.lengths).q


#: Frames per calibration, and all of the training rows' time (the former
#: ``InversionEstimator``'s defaults).
CALIBRATION = {"duration": None, "max_frames": 3000}


def calibrate_offset(man, B: np.ndarray, q: np.ndarray) -> list:
    """Every pair with the Earth's field in its constant offset (:func:`hallnb.learn.calibrate`)."""
    lays = learn.nominal_layouts(man)
    return [
        learn.calibrate(B[:, i], q[:, i], layout0=lays[i], **CALIBRATION) for i in range(B.shape[1])
    ]


def calibrate_chain(man, B: np.ndarray, q: np.ndarray) -> list:
    """Every pair with the Earth's field turned through the chain (one Earth vector
    fitted per pair; :func:`hallnb.learn.calibrate_rig`)."""
    return learn.calibrate_rig(man, B, q, **CALIBRATION)


# ============================================================================ (b) nets
class WideNet:
    """A tanh MLP with more inputs than the paper's (the field plus chain features),
    trained by the project's Levenberg-Marquardt (hallnb.learn.strainnet internals)."""

    def __init__(self, n_in: int, hidden=(10, 8, 6)) -> None:
        self.shapes = _mlp.layer_shapes(n_in, hidden, 3)

    def fit(self, x, y, xv, yv, **opts) -> WideNet:
        opt = _training.TrainOptions(**opts)
        self.xs, self.ys = _mlp.MinMaxScaler.fit(x), _mlp.MinMaxScaler.fit(y)

        def t(a):
            return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)

        theta = _mlp.init_weights(self.shapes, torch.Generator().manual_seed(int(opt.seed)))
        self.hist = _training.TrainHistory(method="lm", n_train=len(x), n_val=len(xv))
        best = _training.train(
            theta,
            self.shapes,
            t(self.xs.apply(x)),
            t(self.ys.apply(y)),
            t(self.xs.apply(xv)),
            t(self.ys.apply(yv)),
            opt,
            self.hist,
        )
        self.params = [p.numpy().copy() for p in _mlp.unflatten(best, self.shapes)]
        return self

    def predict(self, x) -> np.ndarray:
        a = self.xs.apply(np.asarray(x, dtype=float))
        n = len(self.params) // 2
        for i in range(n):
            a = a @ self.params[2 * i].T + self.params[2 * i + 1]
            if i < n - 1:
                a = np.tanh(a)
        return self.ys.reverse(a)


def chain_features(q: np.ndarray, i: int, lengths, kind: str, E: np.ndarray) -> np.ndarray:
    """Features of the chain below segment ``i`` from strains ``q`` (n, N, 3)."""
    Rb = np.broadcast_to(np.eye(3), (len(q), 3, 3))
    for j in range(i):
        Rb = Rb @ exp_so3(lengths[j] * q[:, j])
    if kind == "earth":
        return np.einsum("nji,j->ni", Rb, E) * 1e6  # uT, in segment i's base frame
    return Rb.reshape(len(q), 9)


class WideChain:
    """(b): the paper's network on segment 1, wider networks behind it, in order."""

    def __init__(self, plain, nets, lengths, kind, E) -> None:
        self.plain, self.nets, self.lengths, self.kind, self.E = plain, nets, lengths, kind, E

    def predict(self, B: np.ndarray) -> np.ndarray:
        q = np.empty_like(B)
        q[:, 0] = self.plain[0].predict(B[:, 0])
        for i, net in enumerate(self.nets, start=1):
            f = chain_features(q, i, self.lengths, self.kind, self.E)
            q[:, i] = net.predict(np.concatenate([B[:, i], f], axis=1))
        return q


def train_wide(train: dict, plain, lengths, kind, E, split, opts) -> WideChain:
    rows_ok = train["label_ok"]
    tr = np.arange(split.n)[split.train]
    va = np.arange(split.n)[split.val]
    tr, va = tr[rows_ok[tr]], va[rows_ok[va]]
    B, q = train["B"], train["q"]
    nets = []
    for i in range(1, B.shape[1]):
        f = chain_features(q, i, lengths, kind, E)
        x = np.concatenate([B[:, i], f], axis=1)
        net = WideNet(x.shape[1]).fit(x[tr], q[tr, i], x[va], q[va, i], **opts)
        print(f"  (b) {kind} net {i + 1}: {net.hist.epochs} epochs, {net.hist.seconds:.0f} s")
        nets.append(net)
    return WideChain(plain, nets, lengths, kind, E)


# ============================================================================ scores
def quad_features(x: np.ndarray) -> np.ndarray:
    cols = [np.ones(len(x))] + [x[:, k] for k in range(x.shape[1])]
    cols += [x[:, a] * x[:, b] for a, b in combinations_with_replacement(range(x.shape[1]), 2)]
    return np.stack(cols, axis=1)


def r2(y: np.ndarray, X: np.ndarray) -> float:
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
    y, X = y[ok], X[ok]
    w, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ w
    return float(1.0 - res.var() / y.var())


def regression_shares(err: np.ndarray, q_true: np.ndarray) -> dict:
    """R^2 of each error (n, N, 3) on quadratic features of the true strains of the
    segments below, and of the segment's own."""
    out = {}
    for i in range(err.shape[1]):
        for k, ax in enumerate(AXES):
            row = {"own": r2(err[:, i, k], quad_features(q_true[:, i]))}
            if i > 0:
                row["below"] = r2(err[:, i, k], quad_features(q_true[:, :i].reshape(len(err), -1)))
            out[f"{i + 1}.{ax}"] = row
    return out


def strain_table(q_ref: np.ndarray, q_pred: np.ndarray) -> dict:
    e = np.abs(q_pred - q_ref)
    ok = np.all(np.isfinite(e.reshape(len(e), -1)), axis=1)
    e = e[ok]
    return {
        "mean": e.mean(axis=0).round(4).tolist(),
        "p99": np.percentile(e, 99, axis=0).round(4).tolist(),
        "max": e.max(axis=0).round(4).tolist(),
        "n": int(ok.sum()),
    }


def with_strains(ev, q: np.ndarray):
    """The take ``ev`` (a :class:`hallnb.shape.TakeShape`) reconstructed from strains ``q``."""
    q = np.asarray(q, dtype=float)
    shape = reconstruct(ev.manipulator, q, n_points=ev.shape.s.size)
    return dataclasses.replace(ev, q_pred=q, shape=shape)


def marker_table(evs: dict, preds: dict) -> dict:
    """Per program and marker: mean and largest error of the PCAS shape of ``preds`` (mm)
    against the tracked markers and the true ones."""
    out = {}
    for prog, ev in evs.items():
        shp = with_strains(ev, preds[prog]).shape
        if shp.markers is None:
            tip_t = np.linalg.norm(shp.tip - ev.true_tip, axis=-1)
            tip_m = np.linalg.norm(shp.tip - ev.tracked_tip, axis=-1)
            out[prog] = {
                "tip_vs_tracked_mean_mm": float(np.nanmean(tip_m) * 1e3),
                "tip_vs_tracked_max_mm": float(np.nanmax(tip_m) * 1e3),
                "tip_vs_true_mean_mm": float(np.nanmean(tip_t) * 1e3),
                "tip_vs_true_max_mm": float(np.nanmax(tip_t) * 1e3),
            }
            continue
        row = {}
        for ref_name, ref in (("tracked", ev.tracked_markers), ("true", ev.true_markers)):
            me = marker_errors(shp.markers, ref, shp.marker_names, prog)
            row[f"vs_{ref_name}_mean_mm"] = me["mean_mm"].round(2).tolist()
            row[f"vs_{ref_name}_max_mm"] = me["max_mm"].round(2).tolist()
        out[prog] = row
    return out


def earth_free_fields(ev, take: dict) -> np.ndarray:
    """The Earth-free fields of the evaluation's samples (matched by board stamp)."""
    t = take["t_off_all"]
    j = np.clip(np.searchsorted(t, ev.t), 0, len(t) - 1)
    if np.max(np.abs(t[j] - ev.t)) > 1e-6:
        raise RuntimeError(f"{ev.name}: samples missing from the Earth-free take")
    return take["B_off_all"][j]


# ============================================================================ run
def run_rig(segments: int, args, rigs: list, results: dict) -> None:
    quick = args.quick
    out = Path(args.out)
    rig = next(r for r in rigs if r.name == RIG_NAMES[segments])
    man = rig.manipulator
    lengths = np.asarray(man.lengths)
    programs = PROGRAMS[segments]
    t0 = time.time()
    tables = rig_tables(rig, out)  # notebook 03's step, where its tables are missing
    takes = {"train": next(t for t in rig.train if t.name == TRAIN_TAKE)}
    takes.update({t.name: t for t in rig.test if t.name in programs})
    missing = [p for p in ("train", *programs) if p not in takes or takes[p].name not in tables]
    if missing:
        raise RuntimeError(f"{rig.path}: no take or no ground truth for {missing}")
    data = {}
    for prog, take in takes.items():
        free = earth_free_take(out, rig.name, segments, prog, quick)
        data[prog] = load_take(take, tables[take.name], free, segments)
    print(f"{segments} segment(s): takes ready in {time.time() - t0:.0f} s", flush=True)
    train = data["train"]
    E_true = train["E_true"]
    epochs = args.epochs or training_budget(segments, quick)
    opts = {"epochs": epochs, "seed": 0}
    split = learn.time_ordered_split(len(train["t"]))
    ok = train["label_ok"]
    res: dict = {
        "segments": segments,
        "train_rows": len(train["t"]),
        "epochs": epochs,
        "E_true_uT": (E_true * 1e6).round(3).tolist(),
        "label_error_vs_truth_train": strain_table(train["q_true"], train["q"]),
    }
    models: dict = {}
    timing = {}

    def timed(name, fn):
        t1 = time.time()
        models[name] = fn()
        timing[name] = round(time.time() - t1, 1)
        print(f"trained {name!r} in {timing[name]} s", flush=True)

    timed("paper", lambda: learn.train_strainnet(train["B"], train["q"], train_rows=ok, **opts)[0])
    timed(
        "paper, Earth off",
        lambda: learn.train_strainnet(train["B_off"], train["q"], train_rows=ok, **opts)[0],
    )
    timed(
        "(a) chain",
        lambda: learn.train_earth_chain(train["B"], train["q"], man, label_ok=ok, **opts)[0],
    )
    fit = models["(a) chain"].fit_info
    res["E_fit"] = fit
    print(f"  E fitted {np.array(fit['earth_T']) * 1e6} uT, true {E_true * 1e6} uT", flush=True)
    if segments > 1:
        timed(
            "(a) chain, true E",
            lambda: learn.train_earth_chain(
                train["B"], train["q"], man, label_ok=ok, earth=E_true, **opts
            )[0],
        )
        E_fit = np.asarray(fit["earth_T"])
        timed(
            "(b) + R_b^T E",
            lambda: train_wide(train, models["paper"], lengths, "earth", E_fit, split, opts),
        )
        timed(
            "(b) + R_b",
            lambda: train_wide(train, models["paper"], lengths, "rotation", E_fit, split, opts),
        )
    if not args.skip_inversion:
        fit_rows = np.zeros(len(ok), bool)
        fit_rows[split.train] = True
        fit_rows &= ok
        Bf, qf, Bf_off = train["B"][fit_rows], train["q"][fit_rows], train["B_off"][fit_rows]
        timed(
            "(c) inversion",
            lambda: CalibratedInversion(calibrate_offset(man, Bf, qf), lengths),
        )
        timed(
            "(c) inversion + chain",
            lambda: CalibratedInversion(calibrate_chain(man, Bf, qf), lengths),
        )
        if segments > 1:
            # pair 1 as in "(c) inversion", pairs 2.. as in "+ chain": each pair is
            # calibrated on its own, so no calibration is needed for it
            cals = models["(c) inversion"].calibrations[:1]
            cals += models["(c) inversion + chain"].calibrations[1:]
            models["(c) inversion + chain behind 1"] = CalibratedInversion(cals, lengths)
            timing["(c) inversion + chain behind 1"] = "pairs of the two above"
        timed(
            "(c) inversion, Earth off",
            lambda: CalibratedInversion(calibrate_offset(man, Bf_off, qf), lengths),
        )
    res["train_seconds"] = timing
    for name, m in models.items():  # the networks, for readers of the results
        if hasattr(m, "save"):
            slug = "".join(c if c.isalnum() else "-" for c in name).strip("-")
            m.save(Path(args.out) / "models" / f"{segments}seg-{slug}.npz")

    # ---------------------------------------------------------------- predictions
    def predict(name, B, B_off):
        m = models[name]
        return m.predict(B_off if "Earth off" in name else B)

    tests = [p for p in programs]
    sets = {"test programs": tests, "test split": ["train"]}
    strain = {}
    preds_all = {}
    for name in models:
        preds_all[name] = {}
        for prog in ["train", *tests]:
            d = data[prog]
            sel = slice(None) if prog != "train" else split.test
            preds_all[name][prog] = predict(name, d["B"][sel], d["B_off"][sel])
        strain[name] = {}
        for set_name, progs in sets.items():
            sel = [slice(None) if p != "train" else split.test for p in progs]
            qp = np.concatenate([preds_all[name][p] for p in progs])
            qt = np.concatenate([data[p]["q_true"][s] for p, s in zip(progs, sel)])
            ql = np.concatenate([data[p]["q"][s] for p, s in zip(progs, sel)])
            strain[name][set_name] = {
                "truth": {f"seg{i + 1}": _seg(strain_table(qt, qp), i) for i in range(segments)},
                "mocap": {f"seg{i + 1}": _seg(strain_table(ql, qp), i) for i in range(segments)},
            }
        per_prog = {}
        for p in tests:
            tb = strain_table(data[p]["q_true"], preds_all[name][p])
            per_prog[p] = {f"seg{i + 1}": _seg(tb, i) for i in range(segments)}
        strain[name]["per program (truth)"] = per_prog
        print(f"{name}: vs truth {strain[name]['test programs']['truth']}", flush=True)
    res["strain"] = strain
    qt_all = np.concatenate([data[p]["q_true"] for p in tests])
    res["label_error_vs_truth_tests"] = {
        f"seg{i + 1}": _seg(strain_table(qt_all, np.concatenate([data[p]["q"] for p in tests])), i)
        for i in range(segments)
    }
    # ---------------------------------------------------------------- regression shares
    # on the test programs the segments move together (C and S shapes), so the strains
    # below and the segment's own are nearly collinear; on the training take's test split
    # every segment moves on its own, and the two shares separate
    shares = {}
    qt_split = train["q_true"][split.test]
    for name in models:
        qp = np.concatenate([preds_all[name][p] for p in tests])
        shares[name] = {
            "test split": regression_shares(preds_all[name]["train"] - qt_split, qt_split),
            "test programs": regression_shares(qp - qt_all, qt_all),
        }
    res["regression_R2"] = shares
    # ---------------------------------------------------------------- own-rotation passes
    if segments > 1 and isinstance(models["(a) chain"], learn.EarthChainNetSet):
        chain = models["(a) chain"]
        B_all = np.concatenate([data[p]["B"] for p in tests])
        keep = chain.n_iter
        chain.n_iter = 12
        ref = chain.predict(B_all)
        conv = {}
        for k in range(0, 7):
            chain.n_iter = k
            dq = np.abs(chain.predict(B_all) - ref)
            conv[k] = {
                "p99": np.percentile(dq, 99, axis=0).max(axis=1).round(4).tolist(),
                "max": dq.max(axis=0).max(axis=1).round(4).tolist(),
                "vs_truth_mean": np.abs(chain.predict(B_all) - qt_all).mean(0).round(4).tolist(),
            }
        chain.n_iter = keep
        res["n_iter_convergence"] = conv
    # ---------------------------------------------------------------- shapes
    t1 = time.time()
    clocks = rig_outputs(rig, out).clock
    evs = {}
    for p in tests:
        take = data[p]["take"]
        clock = read_clock_json(clocks / f"{take.name}.json")
        ev = reconstruct_take(take, rig, models["paper"], clock)
        evs[p] = with_truth([rig], {(rig.name, take.name): ev})[rig.name, take.name]
    shapes = {}
    for name in models:
        preds = {}
        for p, ev in evs.items():
            Bm = earth_free_fields(ev, data[p]) if "Earth off" in name else ev.B
            preds[p] = models[name].predict(Bm)
        shapes[name] = marker_table(evs, preds)
    truth_shape = {p: ev.q_true for p, ev in evs.items()}
    shapes["true strains (PCAS floor)"] = marker_table(evs, truth_shape)
    res["shape"] = shapes
    print(f"shapes scored in {time.time() - t1:.0f} s", flush=True)
    results[f"{segments}seg"] = res


def _seg(tb: dict, i: int) -> dict:
    return {k: (v[i] if isinstance(v, list) else v) for k, v in tb.items()}


# ============================================================================ report
def fmt3(v) -> str:
    return " / ".join(f"{x:.2f}" for x in v)


def markdown(results: dict) -> str:
    lines = ["# The Earth's field along the chain: results", ""]
    for res in results.values():
        segs = res["segments"]
        lines += [
            f"## {segs} segment(s)",
            "",
            f"Training rows {res['train_rows']}, {res['epochs']} LM epochs; E true "
            f"{fmt3(res['E_true_uT'])} uT, fitted {fmt3(np.array(res['E_fit']['earth_T']) * 1e6)}"
            " uT.",
            "",
        ]
        for set_name in ("test programs", "test split"):
            for ref in ("truth", "mocap"):
                lines += [
                    f"### {set_name}, against {ref}: mean abs error (rad/m), "
                    "torsion / bending y / bending z; [largest]",
                    "",
                    "| method | " + " | ".join(f"segment {i + 1}" for i in range(segs)) + " |",
                    "|---|" + "---|" * segs,
                ]
                for name, st in res["strain"].items():
                    cells = []
                    for i in range(segs):
                        s = st[set_name][ref][f"seg{i + 1}"]
                        cells.append(f"{fmt3(s['mean'])} [{fmt3(s['max'])}]")
                    lines.append(f"| {name} | " + " | ".join(cells) + " |")
                lines.append("")
        lines += ["### Shape (mm)", ""]
        for name, sh in res["shape"].items():
            for prog, row in sh.items():
                if "vs_tracked_mean_mm" in row:
                    lines.append(
                        f"- {name}, {prog}: vs tracked mean {row['vs_tracked_mean_mm']} "
                        f"max {row['vs_tracked_max_mm']}; vs true mean {row['vs_true_mean_mm']}"
                        f" max {row['vs_true_max_mm']}"
                    )
                else:
                    lines.append(f"- {name}, {prog}: {row}")
        for where in ("test split", "test programs"):
            lines += ["", f"### Regression R^2, {where} (error on true strains: below / own)", ""]
            for name, sh in res["regression_R2"].items():
                cells = [
                    f"{k}: {v.get('below', float('nan')):.2f}/{v['own']:.2f}"
                    for k, v in sh[where].items()
                ]
                lines.append(f"- {name}: " + ", ".join(cells))
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--data",
        default=None,
        help="data folder the paper's rigs are simulated into, reused where current "
        "(default: <out>/data/simulated)",
    )
    ap.add_argument(
        "--out", default="out/earth-study", help="where results go (and the results root)"
    )
    ap.add_argument("--quick", action="store_true", help="the pipeline's quick sizes")
    ap.add_argument("--epochs", type=int, default=None, help="LM epochs (default: pipeline)")
    ap.add_argument("--segments", type=int, nargs="+", default=[3, 1])
    ap.add_argument("--skip-inversion", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    data = Path(args.data) if args.data is not None else simulated_folder(out)
    (out / "models").mkdir(parents=True, exist_ok=True)
    results: dict = {}
    t0 = time.time()
    write_data_folder(data, quick=args.quick, segments=tuple(args.segments), progress=False)
    rigs = open_data(data, out)
    print(f"data folder ready in {time.time() - t0:.0f} s", flush=True)
    for segs in args.segments:
        run_rig(segs, args, rigs, results)
        (out / "results.json").write_text(json.dumps(results, indent=1))
        (out / "results.md").write_text(markdown(results))
    print(f"done in {time.time() - t0:.0f} s: {out / 'results.md'}", flush=True)


if __name__ == "__main__":
    main()
