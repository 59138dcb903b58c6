"""Study: can the clock map tell a take's own serial.log / motive.csv pair from a mismatched one?

For simulated takes of one device (1 and 3 segments; the training program at 10 .. 300 s,
several seeds; the test programs at their own lengths) it processes every take's mocap
side once (eq. (6) / eq. (7) strains, as ``process_take`` does) and reads every
``serial.log`` once, then estimates the clock map of right pairs (a take's own files) and
of wrong pairs (the ``serial.log`` of one take with the ``motive.csv`` of another take of
the same device, same program and length; for the test programs also of another
program) exactly as ``process_take`` does (``hallnb.data.takes._estimate_take_clock``),
and records, at the map it finds,

- ``correlation``: ``ClockMap.correlation``, the field against its polynomial model in
  the strains, fitted on the whole take (in-sample);
- ``holdout``: ``ClockMap.holdout_misfit`` (docs/groundtruth.md), the same as
  ``holdout_d1k3``;
- ``holdout_d<degree>k<blocks>``: the field's variance that a polynomial model of that
  degree, fitted on the rest of the take, leaves unexplained in each of that many
  contiguous blocks (median over the blocks); the study chose the affine model and three
  blocks (``d1k3``) from these;
- ``contrast``: the misfit at the map over the median misfit of the coarse lag grid.

One JSON line per pair goes to ``--out`` (default ``benchmarks/out/clock_mismatch.jsonl``);
``--summary`` prints the distributions per case from that file. Takes are cached under
``--cache``.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python benchmarks/study_clock_mismatch.py
    PYTHONPATH=. python benchmarks/study_clock_mismatch.py --summary
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from hallnb.data import _lags as C
from hallnb.data import _take_strains as T
from hallnb.data import sessions as S
from hallnb.data.mocap import read_motive
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import simulate

#: (segments, program, seconds, seeds) of the takes compared with each other.
CASES = [
    *[(s, "train", L, tuple(range(1, 9))) for s in (1, 3) for L in (3, 5, 8, 10, 20, 40, 80)],
    *[(s, "train", L, tuple(range(1, 7))) for s in (1, 3) for L in (150, 300)],
    *[(1, p, None, (1, 2, 3)) for p in ("twist-circle", "rate")],
    *[(3, p, None, (1, 2, 3)) for p in ("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined")],
]


def _take(cache: Path, seg: int, program: str, secs, seed: int) -> Path:
    d = cache / f"{seg}seg-{program}-{secs or 'natural'}-seed{seed}"
    if not (d / "take.json").exists():
        simulate(seg, program, secs, seed, 0, d)
    return d


def _mocap_side(d: Path):
    man = Manipulator.load(d / "manipulator.json")
    mo = read_motive(d / "motive.csv")
    g_base = T._base_poses(mo, man.base_body, "tracked")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if man.markers is None:
            st = T._tip_body_strains(mo, man, g_base, None, d)
        else:
            st = T._marker_strains(mo, man, g_base, None, d, None, "smoothed", None)
    return man, mo, st


def _board_side(d: Path):
    cap = read_capture(d / "serial.log")
    return np.asarray(cap.t_board_s, float), np.asarray(cap.B, float)


def _extras(man, mo, st, ts, B, cm) -> dict:
    """At the map ``cm``: the contrast, and the hold-out misfit of field models of degree
    1, 2 and 3 with 3 and 5 blocks (``holdout_d<degree>k<blocks>``)."""
    seg_of_sensor, _ = man.rod.segment_of(np.asarray(man.sensor_s, dtype=float))
    feats = st.q.reshape(st.q.shape[0], -1).copy()
    feats[np.any(np.abs(feats) > 60.0, axis=1)] = np.nan
    groups_in = [[3 * j, 3 * j + 1, 3 * j + 2] for j in seg_of_sensor]
    tm = mo.time
    fv, Bm, groups = C._model_streams(ts, B, tm, feats, groups_in, 0.04)
    Y = Bm.reshape(Bm.shape[0], -1)
    Y = (Y - np.nanmean(Y, axis=0)) / (np.nanstd(Y, axis=0) + 1e-300)
    out = {}
    for degree in (1, 2, 3):
        model = C._FieldModel(tm, fv, degree, groups)
        fit = C._ModelLagFit(ts, Y, tm, model, 5.0, 16000)
        a = cm.offset + cm.drift * fit.tc
        b = cm.drift
        tq = fit.tsub + a + b * (fit.tsub - fit.tc)
        for k in (3, 5):
            blocks = C._holdout_blocks(model, tq, fit.Ysub, k)
            ok = np.isfinite(blocks[:, 0])
            v = float(np.median(blocks[ok, 0] / blocks[ok, 1])) if ok.any() else float("nan")
            out[f"holdout_d{degree}k{k}"] = v
        if degree == 3:
            n_sub = max(1, fit.tsub.size // 1000)
            half = min(0.5 * (ts[-1] - ts[0]), 60.0)
            step = 0.1 if half <= 20 else 0.2
            grid = float(tm[0] - ts[0]) + np.arange(-half, half + 0.5 * step, step)
            cg, ng = np.array([fit.cost(v, b, n_sub, with_rows=True) for v in grid]).T
            cg[ng < 0.7 * np.max(ng)] = np.nan
            out["contrast"] = float(fit.cost(a, b, n_sub) / np.nanmedian(cg))
    return out


def _pairs(n: int) -> list[tuple[int, int]]:
    """Right pairs (i, i) and wrong pairs (i, i + 1), (i, i + 3) (mod n, distinct)."""
    out = [(i, i) for i in range(n)]
    for k in (1, 3):
        if k < n:
            out += [(i, (i + k) % n) for i in range(n)]
    return out


def run(cache: Path, out: Path, only: str | None) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["segments"], r["program"], r["seconds"], r["serial_seed"], r["motive"]))
    for seg, program, secs, seeds in CASES:
        if only is not None and only not in f"{seg}seg-{program}-{secs}":
            continue
        keys = [
            (seg, program, secs, seeds[i], f"{program} seed {seeds[j]}")
            for i, j in _pairs(len(seeds))
        ]
        if program == "train" and all(k in done for k in keys):
            continue
        dirs = [_take(cache, seg, program, secs, s) for s in seeds]
        ms = [_mocap_side(d) for d in dirs]
        bs = [_board_side(d) for d in dirs]
        for i, j in _pairs(len(seeds)):
            key = (seg, program, secs, seeds[i], f"{program} seed {seeds[j]}")
            if key not in done:
                _one(out, seg, program, secs, seeds[i], f"{program} seed {seeds[j]}", ms[j], bs[i])
        if program != "train":  # the serial.log of this program with another program's mocap
            others = [c for c in CASES if c[0] == seg and c[1] not in ("train", program)]
            for oseg, oprog, osecs, oseeds in others[:2]:
                d = _take(cache, oseg, oprog, osecs, oseeds[0])
                key = (seg, program, secs, seeds[0], f"{oprog} seed {oseeds[0]}")
                if key not in done:
                    _one(out, seg, program, secs, seeds[0], key[-1], _mocap_side(d), bs[0])


def _one(out: Path, seg, program, secs, serial_seed, motive: str, m, b) -> None:
    man, mo, st = m
    ts, B = b
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            cm = S._estimate_take_clock(man, st, ts, B, mo.time, 60.0, None, None, None)
        except Exception as exc:
            rec = {"error": f"{type(exc).__name__}: {exc}"}
        else:
            rec = {
                "correlation": cm.correlation,
                "holdout": cm.holdout_misfit,
                **_extras(man, mo, st, ts, B, cm),
            }
    rec = {
        "segments": seg,
        "program": program,
        "seconds": secs,
        "span_s": float(ts[-1] - ts[0]),
        "serial_seed": serial_seed,
        "motive": motive,
        "right": motive == f"{program} seed {serial_seed}",
        "wall_s": round(time.perf_counter() - t0, 2),
        **rec,
    }
    with out.open("a") as fh:
        fh.write(json.dumps(rec) + "\n")
    print(json.dumps(rec), flush=True)


def _q(v: list[float]) -> str:
    """``min / median / max`` of the finite values, and how many were NaN."""
    v = np.asarray(v, float)
    n_nan = int(np.sum(~np.isfinite(v)))
    v = np.sort(v[np.isfinite(v)])
    nan = f" ({n_nan} NaN)" if n_nan else ""
    if v.size == 0:
        return "-" + nan
    return f"{v[0]:.3g} / {np.median(v):.3g} / {v[-1]:.3g}{nan}"


def _kind(r: dict) -> str:
    """``right``, ``other seed`` (same program) or ``other program``."""
    if r["right"]:
        return "right"
    return "other seed" if r["motive"].split()[0] == r["program"] else "other program"


def summary(out: Path) -> None:
    """Per case: min / median / max of the correlation and of the hold-out misfit
    (``holdout_d1k3``, what ``ClockMap.holdout_misfit`` is) of right and wrong pairs."""
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    keys = sorted(
        {(r["segments"], r["program"], r["seconds"] or 0) for r in rows},
        key=lambda k: (k[0], k[1] != "train", k[1], k[2]),
    )
    print(
        "| segments | program | s | pairs | n | correlation (min / median / max) "
        "| hold-out misfit (min / median / max) |"
    )
    print("|---|---|---|---|---|---|---|")
    for seg, prog, secs in keys:
        sel = [
            r
            for r in rows
            if (r["segments"], r["program"], r["seconds"] or 0) == (seg, prog, secs)
            and "error" not in r
        ]
        for kind in ("right", "other seed", "other program"):
            g = [r for r in sel if _kind(r) == kind]
            if g:
                print(
                    f"| {seg} | {prog} | {secs or 'natural'} | {kind} | {len(g)} | "
                    f"{_q([r['correlation'] for r in g])} | {_q([r['holdout_d1k3'] for r in g])} |"
                )
    for r in (r for r in rows if "error" in r):
        print(
            "error:",
            r["segments"],
            r["program"],
            r["seconds"],
            r["serial_seed"],
            r["motive"],
            r["error"],
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/hallnb-clock-study"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/clock_mismatch.jsonl"))
    ap.add_argument("--only", help="only the cases whose '<n>seg-<program>-<s>' contains this")
    ap.add_argument("--summary", action="store_true", help="print the distributions and stop")
    args = ap.parse_args()
    if args.summary:
        summary(args.out)
    else:
        run(args.cache, args.out, args.only)


if __name__ == "__main__":
    main()
