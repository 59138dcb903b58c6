"""The results report of ``hallnb reproduce``: the paper's headline numbers beside ours.

Notebooks record their headline numbers with :func:`hallnb.face.outputs.record_results`
into ``tables/results_<stage>.json``. A value is a number, a list, a nested dict, or a
*leaf* ``{"ours": ..., "paper": ..., "unit": ..., "labels": [...], "note": ...}`` (only
``ours`` is required; ``ours`` and ``paper`` may be lists of the same length, ``labels``
names their elements). Nested keys join with dots and list elements get ``[i]``:
``{"one_segment": {"strain_error_mean": {"ours": [0.9, 0.8, 0.6]}}}`` gives the keys
``one_segment.strain_error_mean[0]`` .. ``[2]`` (:func:`flatten_results`).

:data:`HEADLINES` lists every headline number of the paper under the key a notebook
should record it with (docs/reproduce.md); the report puts each beside ours, or says
which notebook should have produced it and why it is missing. Everything else that the
notebooks record is listed per stage. ``--seeds`` runs show mean, spread (sample
standard deviation) and range over the seeds (:func:`aggregate_seeds`).
"""

from __future__ import annotations

import html
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.paper import (
    DATA,
    EARTH_FIELD,
    STRAIN_ERRORS,
    TABLE2,
    TABLE3,
    THREE_SEGMENT,
    TIP_ERROR,
)

__all__ = [
    "DERIVED_PERCENT",
    "FIGURE_CAPTIONS",
    "HEADLINES",
    "STAGES",
    "Entry",
    "Headline",
    "aggregate_seeds",
    "figure_caption",
    "flatten_results",
    "gather",
    "load_results",
    "markdown_to_html",
    "rewrite_report",
    "seeds_summary_markdown",
    "write_report",
    "write_seeds_summary",
]

#: The paper's pipeline stages by notebook number (the report says which are missing).
STAGES: dict[str, str] = {
    "01": "layout design (Table II)",
    "02": "acquisition",
    "03": "ground truth",
    "04": "strain network (strain errors)",
    "05": "shape reconstruction (tip errors, Table III)",
    "06": "calibrated inversion (beyond the paper)",
    "07": "a board live (the rig check, the rod as frames arrive)",
    "08": "simulator studies (marker layouts, smoothing)",
}

_MARKERS = ("m1", "m2", "m3", "m4", "m5")
#: Table III's rows (hallnb.paper.TABLE3 order): results key and the headline's wording.
_TABLE3_KEYS = (
    "c_s_bending_y",
    "c_s_bending_yz",
    "c_bending_yz_torsion",
    "s_bending_yz_torsion",
    "combined_bending_torsion",
)
_TABLE3_WHAT = (
    "C & S bending (y)",
    "C & S bending (y & z)",
    "C bending (y & z) + torsion",
    "S bending (y & z) + torsion",
    "combined bending with torsion",
)


@dataclass(frozen=True)
class Headline:
    """One of the paper's headline numbers (or a row of them) and its results key."""

    key: str
    what: str
    paper: Any
    unit: str
    stage: str
    labels: tuple[str, ...] | None = None
    note: str | None = None

    @property
    def segments(self) -> int | None:
        """The rig the number is of (1 or 3 segments), None for one of any run."""
        if self.key.startswith("one_segment."):
            return 1
        if self.key.startswith(("three_segments", "table3.")):
            return 3
        return None


_TABLE3_NOTE = (
    "Table III: the paper's m1..m5 sit 160-240 mm along the rod; ours are the markers of the "
    "rig's manipulator.json (the simulated rig: 80, 140, 180, 210 and 240 mm), so our m1-m2 "
    "are nearer the clamped base and much smaller. Our cells are the mean Euclidean error "
    "per marker (docs/reconstruct.md; RMSE and max are in tables/05_table3_*); the paper's "
    "header says MSE, but its values read as millimetres of distance."
)

_PER_SEGMENT_NOTE = (
    "Per segment: the paper pools the three segments' errors. A sensor on segment 2 or 3 is "
    "turned by the segments below it and sees the Earth's field turn with them; the pipeline's "
    "networks remove that (hallnb.learn.earth), the paper's do not (docs/strainnet.md, "
    "'The Earth's field along the chain')."
)

#: Every headline number of the paper (SPEC section 8, values from :mod:`hallnb.paper`),
#: keyed as notebooks record them.
HEADLINES: tuple[Headline, ...] = (
    Headline(
        "table2.omega",
        "Table II: Omega at the cube's vertices, centroid and the chosen design",
        [r.omega for r in TABLE2],
        "1e-3 mT/(rad/m)",
        "01",
        tuple(
            r.row if r.row == "centroid" else f"h {r.h_mm:g} d {r.d_mm:g} th {r.theta_deg:g}"
            for r in TABLE2
        ),
    ),
    Headline(
        "earth_field_measured.orientation",
        "field change from orientation alone",
        EARTH_FIELD.orientation_uT,
        "uT",
        "02",
    ),
    Headline(
        "earth_field_measured.deformation",
        "field change from deformation",
        EARTH_FIELD.deformation_uT,
        "uT",
        "02",
    ),
    Headline("one_segment.samples", "one segment: samples in the take", DATA[1].samples, "", "02"),
    Headline(
        "three_segments.samples", "three segments: samples in the take", DATA[3].samples, "", "02"
    ),
    Headline(
        "one_segment.strain_error_max",
        "one segment: max strain error",
        list(STRAIN_ERRORS["one segment"].max_abs),
        "rad/m",
        "04",
        STRAIN_AXIS_LABELS,
    ),
    Headline(
        "one_segment.strain_error_mean",
        "one segment: mean absolute strain error",
        list(STRAIN_ERRORS["one segment"].mean_abs),
        "rad/m",
        "04",
        STRAIN_AXIS_LABELS,
    ),
    Headline(
        "three_segments.strain_error_max",
        "three segments: max strain error",
        list(STRAIN_ERRORS["three segments"].max_abs),
        "rad/m",
        "04",
        STRAIN_AXIS_LABELS,
    ),
    Headline(
        "three_segments.strain_error_mean",
        "three segments: mean absolute strain error",
        list(STRAIN_ERRORS["three segments"].mean_abs),
        "rad/m",
        "04",
        STRAIN_AXIS_LABELS,
    ),
    *(
        Headline(
            f"three_segments.strain_error_mean_per_segment.segment_{i}",
            f"three segments: mean absolute strain error, segment {i} (the pipeline's "
            "networks: the Earth's field along the chain removed)",
            [None, None, None],
            "rad/m",
            "04",
            STRAIN_AXIS_LABELS,
            note=_PER_SEGMENT_NOTE,
        )
        for i in (1, 2, 3)
    ),
    Headline(
        "three_segments_paper_networks.strain_error_mean",
        "three segments: mean absolute strain error, the paper's networks (no compensation)",
        list(STRAIN_ERRORS["three segments"].mean_abs),
        "rad/m",
        "04",
        STRAIN_AXIS_LABELS,
        note=_PER_SEGMENT_NOTE,
    ),
    *(
        Headline(
            f"three_segments_paper_networks.strain_error_mean_per_segment.segment_{i}",
            f"three segments: mean absolute strain error, segment {i}, the paper's networks",
            [None, None, None],
            "rad/m",
            "04",
            STRAIN_AXIS_LABELS,
            note=_PER_SEGMENT_NOTE,
        )
        for i in (1, 2, 3)
    ),
    Headline(
        "one_segment.tip_error_mean",
        "one segment: mean tip error",
        f"< {TIP_ERROR.mean_mm:g}",
        "mm",
        "05",
    ),
    Headline(
        "one_segment.tip_error_max", "one segment: max tip error", TIP_ERROR.max_mm, "mm", "05"
    ),
    *(
        Headline(
            f"table3.{key}",
            f"Table III: {what}",
            list(TABLE3[label]),
            "mm",
            "05",
            _MARKERS,
            note=_TABLE3_NOTE,
        )
        for label, key, what in zip(TABLE3, _TABLE3_KEYS, _TABLE3_WHAT)
    ),
    Headline(
        "three_segments.marker_error_max",
        "three segments: max marker error",
        THREE_SEGMENT.max_marker_mm,
        "mm",
        "05",
    ),
    Headline(
        "one_segment.tip_error_mean_percent_of_length",
        f"one segment: mean tip error, % of the rod length (abstract: less than "
        f"{TIP_ERROR.pct_of_length:g} %)",
        f"< {TIP_ERROR.pct_of_length:g}",
        "%",
        "05",
    ),
    Headline(
        "one_segment.tip_error_max_percent_of_length",
        f"one segment: max tip error, % of the rod length ({TIP_ERROR.max_mm:g} of "
        f"{TIP_ERROR.length_mm:g} mm)",
        TIP_ERROR.max_pct_of_length,
        "%",
        "05",
    ),
    Headline(
        "three_segments.marker_error_max_percent_of_length",
        f"three segments: max marker error, % of the rod length (Sec. IV-B: less than "
        f"{THREE_SEGMENT.pct_of_length:g} %)",
        f"< {THREE_SEGMENT.pct_of_length:g}",
        "%",
        "05",
    ),
    Headline(
        "earth_field_measured.orientation_percent_of_deformation",
        f"Earth field: orientation over deformation (Sec. III-A: less than "
        f"{EARTH_FIELD.pct_of_deformation:g} %)",
        f"< {EARTH_FIELD.pct_of_deformation:g}",
        "%",
        "02",
    ),
)

#: Headline keys the report computes from two recorded numbers: ``key -> (numerator,
#: denominator)``, in percent, when the notebooks did not record the key themselves.
DERIVED_PERCENT: dict[str, tuple[str, str]] = {
    "earth_field_measured.orientation_percent_of_deformation": (
        "earth_field_measured.orientation",
        "earth_field_measured.deformation",
    ),
}

#: Captions of the figures in the report, by file-name pattern (fnmatch, first match).
#: ``{n}`` is the number of segments and ``{take}`` the take named in the file, when the
#: pattern has them.
FIGURE_CAPTIONS: tuple[tuple[str, str], ...] = (
    ("00_environment_rod", "A PCAS rod drawn by the installation check (notebook 00)."),
    ("01_layout", "The sensor/magnet layout: offset h, gap d and tilt theta (Sec. II-B)."),
    (
        "01_omega_slices",
        "Omega of eq. (5) over h and d at four tilts, on one shared colour scale (robust: "
        "2nd to 98th percentile, log scale); a cross marks an infeasible design (field "
        "beyond the sensor's range).",
    ),
    ("01_omega_vs_tilt", "Omega against the tilt at h = 1.8, d = 4.8 mm (Fig. 3f style)."),
    ("01_field_vs_strain", "Field components at the sensor against each strain alone."),
    ("01_strain_state", "One strain state: the rod and the field at its sensor (range +-50 mT)."),
    (
        "02_fields_recorded",
        "Field of a recording through the serial driver, against board time (with speed=0 "
        "the simulated board delivers as fast as it is read: more board time than wall time).",
    ),
    (
        "02_fields_*",
        "The field each sensor recorded over a take (a training take's first 60 s), per rig "
        "and take.",
    ),
    (
        "03_alignment_vs_truth_*",
        "The estimated clock map beside the simulator's true one (board stamp to the mocap "
        "time at which the field was sampled).",
    ),
    (
        "03_alignment_*",
        "Clock alignment of the board's stamps to Motive time: the window lags and the line.",
    ),
    (
        "03_labels_*",
        "The ground truth of a take: each segment's strains with the 1-sigma band of its "
        "labels; flagged labels (left out of training) in red.",
    ),
    (
        "03_strain_vs_truth_*_first20s",
        "Ground truth (eq. 6 / eq. 7 from the markers) and the simulator's true PCAS strains "
        "over the first 20 s of the training take.",
    ),
    (
        "03_strain_vs_truth_*",
        "Ground truth minus the simulator's true PCAS strain over the whole training take; "
        "spikes are frames where the eq. (7) fit switched to a neighbouring minimum.",
    ),
    (
        "08_smoothing_*",
        "Simulated three-segment take, distal segment: the true PCAS strain, the per-frame "
        "eq. (7) fit (dots) and the smoothed ground truth with its 1-sigma band; flagged "
        "labels shaded (default layout and two markers on the distal segment).",
    ),
    ("04_training_curve_*", "Training and validation MSE of each strain network per epoch."),
    ("04_error_histogram_*", "Distribution of the strain-network errors on a rig's headline take."),
    (
        "04_timeseries_*_truth",
        "Predicted strains against the simulator's true strains over a test take.",
    ),
    (
        "04_timeseries_*",
        "Predicted strains against the mocap ground truth over a test take (Fig. 7-8 style).",
    ),
    (
        "04_earth_chain_*",
        "Mean error per segment and axis against the labels, with the Earth's field along the "
        "chain removed (the pipeline's networks) and without (the paper's).",
    ),
    (
        "04_strain_rate_*",
        "Does the error grow with the speed of the motion? Network error against the period "
        "of the motion, on a take of the same motion at several periods.",
    ),
    (
        "05_snapshots_*",
        "Reconstructed rod (PCAS from the predicted strains) over the tracked "
        "markers, at four instants of a test take.",
    ),
    (
        "05_errors_*",
        "Distance between reconstructed and tracked markers (or tip) over a test take.",
    ),
    ("05_scrub", "One instant of a test take: field, predicted and true strains, and the rod."),
    ("05_animation_*", "Animation of a test take: reconstructed rod and tracked markers."),
    (
        "06_learning_curve_vs_truth_*",
        "Error against the simulator's truth against the share of the training takes used: "
        "network, calibrated inversion, hybrid, and the same learnt from the true strains.",
    ),
    (
        "06_learning_curve_*",
        "Error against the share of the training take used: network, calibrated inversion "
        "and their hybrid.",
    ),
    (
        "06_coverage_vs_truth_*",
        "How often the inversion's stated 1-sigma covers its error against the simulator's "
        "truth: noise only, the whole error, and against the mocap labels.",
    ),
    (
        "06_coverage_*",
        "How often the inversion's stated 1-sigma covers its error against the labels.",
    ),
    (
        "06_inversion_vs_truth_*",
        "Calibrated inversion against the simulator's true strains over a test take.",
    ),
    (
        "07_live",
        "The rod reconstructed from the board's field as frames arrive (the last frame of a "
        "few seconds recorded), its strains beside it.",
    ),
    ("06_inversion_*", "Calibrated inversion against the mocap labels over a test take."),
)


def figure_caption(stem: str) -> str | None:
    """The caption of a figure by its file name without extension, or ``None``."""
    import fnmatch

    for pattern, caption in FIGURE_CAPTIONS:
        if fnmatch.fnmatchcase(stem, pattern):
            return caption
    return None


# --------------------------------------------------------------------- reading results


@dataclass(frozen=True)
class Entry:
    """One recorded number (or text) with what the paper says, if the notebook said it."""

    ours: Any
    paper: Any = None
    unit: str | None = None
    label: str | None = None
    note: str | None = None
    source: str | None = None


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def flatten_results(results: Mapping[str, Any], prefix: str = "") -> dict[str, Entry]:
    """Flatten a results dict into ``dotted.key[i] -> Entry`` (see the module docstring)."""
    out: dict[str, Entry] = {}

    def leaf(key: str, d: Mapping[str, Any]) -> None:
        ours, paper = d.get("ours"), d.get("paper")
        unit, note, labels, src = d.get("unit"), d.get("note"), d.get("labels"), d.get("source")
        if isinstance(ours, (list, tuple)):
            for i, v in enumerate(ours):
                p = paper[i] if isinstance(paper, (list, tuple)) and i < len(paper) else paper
                lab = labels[i] if isinstance(labels, (list, tuple)) and i < len(labels) else None
                out[f"{key}[{i}]"] = Entry(v, p, unit, lab, note, src)
        else:
            out[key] = Entry(ours, paper, unit, None, note, src)

    def walk(key: str, v: Any) -> None:
        if isinstance(v, Mapping):
            if "ours" in v:
                leaf(key, v)
            else:
                for k, x in v.items():
                    walk(f"{key}.{k}" if key else str(k), x)
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(f"{key}[{i}]", x)
        else:
            out[key] = Entry(v)

    walk(prefix, results)
    return out


def _expand(h: Headline) -> list[tuple[str, str, Any]]:
    """(key, label, paper value) of each number of a headline row."""
    if isinstance(h.paper, list):
        labels = h.labels or tuple(str(i) for i in range(len(h.paper)))
        return [(f"{h.key}[{i}]", labels[i], p) for i, p in enumerate(h.paper)]
    return [(h.key, "", h.paper)]


def load_results(results_root: str | Path) -> dict[str, dict[str, Any]]:
    """``stage -> results dict`` from ``<results_root>/tables/results_<stage>.json``, by stage."""
    tables = Path(results_root) / "tables"
    out = {}
    for path in sorted(tables.glob("results_*.json")):
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a JSON object, got {type(data).__name__}")
        out[path.stem.removeprefix("results_")] = data
    return out


# --------------------------------------------------------------------- seeds


def aggregate_seeds(per_seed: Mapping[int, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """Mean and spread of every recorded number over seeds.

    Parameters
    ----------
    per_seed : ``seed -> stage -> results dict`` (as :func:`load_results` returns).

    Returns
    -------
    dict
        ``"<stage>:<key>" -> {"mean", "std", "min", "max", "n", "seeds", "values",
        "paper", "unit", "label"}``; ``std`` is the sample standard deviation
        (``ddof=1``), ``None`` for one seed. Only numbers are aggregated; a key that a
        seed lacks is counted over the seeds that have it (``n``).
    """
    collected: dict[str, dict[str, Any]] = {}
    for seed in sorted(per_seed):
        for stage, results in per_seed[seed].items():
            for key, e in flatten_results(results).items():
                if not _is_number(e.ours):
                    continue
                slot = collected.setdefault(
                    f"{stage}:{key}",
                    {
                        "seeds": [],
                        "values": [],
                        "paper": e.paper,
                        "unit": e.unit,
                        "label": e.label,
                        "source": e.source,
                    },
                )
                slot["seeds"].append(int(seed))
                slot["values"].append(float(e.ours))
    for slot in collected.values():
        v = np.asarray(slot["values"])
        slot.update(
            n=int(v.size),
            mean=float(v.mean()),
            std=float(v.std(ddof=1)) if v.size > 1 else None,
            min=float(v.min()),
            max=float(v.max()),
        )
    return collected


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool) or not _is_number(v):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if not math.isfinite(v):
        return str(v)
    return format(v, ".3g")


def _fmt_stats(s: Mapping[str, Any]) -> str:
    if s["std"] is None:
        return f"{_fmt(s['mean'])} (n=1)"
    return f"{_fmt(s['mean'])} ± {_fmt(s['std'])} (n={s['n']})"


def seeds_summary_markdown(summary: Mapping[str, Any]) -> str:
    """The seeds summary as a Markdown table."""
    rows = [
        "| stage:key | mean ± std (n) | min | max | paper | unit |",
        "|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        name = f"{key} ({s['label']})" if s.get("label") else key
        rows.append(
            f"| {name} | {_fmt_stats(s)} | {_fmt(s['min'])} | {_fmt(s['max'])} | "
            f"{_fmt(s['paper'])} | {s['unit'] or ''} |"
        )
    if len(rows) == 2:
        rows.append("| (no numbers recorded) | | | | | |")
    return "\n".join(rows)


def write_seeds_summary(summary: Mapping[str, Any], run_dir: str | Path) -> Path:
    """Write ``seeds_summary.json`` and ``seeds_summary.md`` into ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "seeds_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (run_dir / "seeds_summary.md").write_text(seeds_summary_markdown(summary) + "\n")
    return run_dir / "seeds_summary.json"


# --------------------------------------------------------------------- the report


def _cell(text: Any, width: int = 120) -> str:
    """Text safe inside a Markdown table cell."""
    t = " ".join(str(text).split()).replace("|", "/")
    return t if len(t) <= width else t[: width - 3] + "..."


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def _lookup(
    key: str,
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
) -> tuple[str, str, Any, str | None] | None:
    """(ours as text, stage, the notebook's paper value, its source) for a flattened key."""
    for name, s in summary.items():
        stage, _, k = name.partition(":")
        if k == key:
            return _fmt_stats(s), stage, s.get("paper"), s.get("source")
    for stage, flat in results.items():
        if key in flat:
            e = flat[key]
            return _fmt(e.ours), stage, e.paper, e.source
    return None


def _disagrees(theirs: Any, paper: Any) -> bool:
    """Whether a notebook's "paper" number differs from the paper's (beyond rounding)."""
    if not (_is_number(theirs) and _is_number(paper)):
        return False
    return not math.isclose(float(theirs), float(paper), rel_tol=1e-6)


def _missing_reason(
    stage: str,
    manifest: Mapping[str, Any],
    key: str = "",
    results: Mapping[str, Mapping[str, Entry]] | None = None,
) -> str:
    for flat in (results or {}).values():  # a notebook said why (``not_recorded``)
        for k, e in flat.items():
            if k.startswith("not_recorded.") and key.startswith(k.removeprefix("not_recorded.")):
                return str(e.ours)
    stems = [nb["stem"] for nb in manifest.get("notebooks", [])]
    runs = manifest.get("runs", [])
    mine = [s for s in stems if s.startswith(stage + "_")]
    if not mine:
        return f"notebook {stage} ({STAGES.get(stage, '?')}) was not run"
    failed = [r for r in runs if r["notebook"] in mine and not r["ok"]]
    if failed:
        return f"{failed[0]['notebook']} failed"
    done = [r for r in runs if r["notebook"] in mine]
    if not done:
        return f"{mine[0]} was skipped after an earlier failure"
    return f"{mine[0]} ran but did not record it"


def _stage_source(
    stage: str, results: Mapping[str, Mapping[str, Entry]], manifest: Mapping[str, Any]
) -> str:
    """What a notebook's numbers were computed on where a number does not say: its
    recorded ``source``, the magnetic model (the design stage), or the studies' own
    simulated takes."""
    flat = results.get(stage, {})
    if "source" in flat and isinstance(flat["source"].ours, str):
        return flat["source"].ours
    if stage.startswith("01"):
        return "the magnetic model (Magpylib), no takes"
    if stage.startswith("08"):
        return "takes the studies simulated themselves"
    return "(the notebook did not record it)"


def _derived(
    key: str,
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
) -> tuple[str, str, Any, str | None] | None:
    """A :data:`DERIVED_PERCENT` key computed from its two recorded numbers (one run)."""
    if key not in DERIVED_PERCENT or summary:
        return None
    num_key, den_key = DERIVED_PERCENT[key]
    for stage, flat in results.items():
        num, den = flat.get(num_key), flat.get(den_key)
        if num is not None and den is not None and _is_number(num.ours) and _is_number(den.ours):
            if den.ours:
                return _fmt(100 * float(num.ours) / float(den.ours)), stage, None, num.source
    return None


@dataclass
class Gathered:
    """What a run left: seeds summary, single-run results, problems, output folders."""

    summary: dict[str, Any]
    results: dict[str, dict[str, Entry]]
    problems: list[str]
    #: (results root, notebook numbers whose files count there or None for all)
    output_roots: list[tuple[Path, set[str] | None]]
    #: The rigs of the run's data folder (``run.json``'s ``rigs``).
    rigs: list[dict[str, Any]] = field(default_factory=list)


def _outputs(root: Path, kind: str, pattern: str, keep: set[str] | None) -> list[Path]:
    files = sorted((root / kind).glob(pattern))
    return [p for p in files if keep is None or p.name[:2] in keep]


def gather(manifest: Mapping[str, Any]) -> Gathered:
    """Collect a run's results as its manifest (``run.json``) describes them.

    A one-seed run reads every results file of its results root. A several-seed run
    aggregates the per-seed notebooks over the seed folders and reads the notebooks that
    ran once from the results root; files there of notebooks that did not run once (left
    from earlier runs) are ignored.
    """
    seeds = list(manifest.get("seeds", [0]))
    roots = {int(k): Path(v) for k, v in manifest.get("results_dirs", {}).items()}
    notebooks = manifest.get("notebooks", [])
    shared = {nb["stem"] for nb in notebooks if not nb.get("seeded")}
    seeded = {nb["stem"] for nb in notebooks if nb.get("seeded")}
    results_root = Path(manifest.get("results_root", next(iter(roots.values()), Path("."))))
    problems: list[str] = []

    def load(root: Path, keep: set[str] | None) -> dict[str, dict[str, Any]]:
        try:
            found = load_results(root)
        except InputError as exc:
            problems.append(str(exc))
            return {}
        return {k: v for k, v in found.items() if keep is None or k in keep}

    if len(seeds) > 1:
        summary = aggregate_seeds({s: load(r, seeded) for s, r in roots.items()})
        results = {k: flatten_results(v) for k, v in load(results_root, shared).items()}
        first = [(roots[seeds[0]], None)] if seeds[0] in roots else []
        output_roots = [(results_root, {s[:2] for s in shared}), *first]
    else:
        summary = {}
        results = {k: flatten_results(v) for k, v in load(results_root, None).items()}
        output_roots = [(results_root, None)]
    return Gathered(summary, results, problems, output_roots, list(manifest.get("rigs") or []))


def write_report(run_dir: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``report.md`` (and ``report.html``) into ``run_dir`` from a run's manifest.

    Missing stages, results and figures are named in the report, never fatal.

    Parameters
    ----------
    run_dir : str or Path
        The run's output folder (created if missing); the report's links are relative to it.
    manifest : Mapping
        What :func:`hallnb.face.reproduce.reproduce` writes to ``run.json``.

    Returns
    -------
    Path
        The written ``report.md``.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    gathered = gather(manifest)
    summary, results = gathered.summary, gathered.results
    md: list[str] = _report_header(manifest)
    headlines, missing, catalogued = _headlines_section(results, summary, manifest)
    md += headlines
    md += _warnings_section(results, manifest)
    md += _missing_section(missing)
    md += _others_section(summary, results, catalogued)
    md += _notebooks_section(manifest, run_dir)
    md += _figures_section(gathered, run_dir)
    md += _tables_section(gathered, run_dir)
    md += _problems_section(gathered.problems)
    md += _environment_section(manifest)
    text = "\n".join(md)
    path = run_dir / "report.md"
    path.write_text(text)
    (run_dir / "report.html").write_text(markdown_to_html(text, title="hallnb results report"))
    return path


def _report_header(manifest: Mapping[str, Any]) -> list[str]:
    """The report's title and the run's facts (when, command, sizes, seeds, data, time)."""
    seeds = list(manifest.get("seeds", [0]))
    md: list[str] = ["# hallnb results report", ""]
    sizes = (
        "quick (each notebook's small sizes)"
        if manifest.get("quick")
        else "full (the paper's sizes)"
    )
    data = manifest.get("data_dir") or "the paper's two rigs, simulated into a data folder"
    kinds = [
        f"{r['name']}: {r['segments']} segment(s), "
        + ("simulated" if r["simulated"] else "recorded")
        for r in manifest.get("rigs") or []
    ]
    if kinds:
        data += f" ({'; '.join(kinds)})"
    md += [
        f"- finished: {manifest.get('finished', '?')}",
        f"- command: `{manifest.get('command') or 'hallnb reproduce'}`",
        f"- sizes: {sizes}",
        f"- seeds: {', '.join(map(str, seeds))}"
        + (" (mean ± sample standard deviation over seeds)" if len(seeds) > 1 else ""),
        f"- data: {data}",
        f"- extra parameters: {manifest.get('params') or 'none'}",
        f"- total wall time: {manifest.get('wall_s', 0):.1f} s",
        "",
    ]
    return md


def _headlines_section(
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
    manifest: Mapping[str, Any],
) -> tuple[list[str], list[str], set[str]]:
    """The table of :data:`HEADLINES` beside ours with its notes; also the missing
    headlines (one line each) and every key the table shows."""
    source = (
        f"the takes in {manifest['data_dir']}"
        if manifest.get("data_dir")
        else "the paper's two rigs, simulated"
    )
    rigs = manifest.get("rigs")
    kinds = None if rigs is None else {r["segments"] for r in rigs}
    md = ["## Headline numbers: the paper beside ours", ""]
    md += [
        "*from* names the notebook that recorded a number and *source* the takes it was "
        f"computed on, simulated or recorded (this run's data: {source}).",
        "",
    ]
    for n, what in ((1, "one-segment"), (3, "three-segment")):
        if kinds is not None and n not in kinds:
            md += [f"No {what} rig in this run's data: its rows of the paper are left out.", ""]
    md += ["| what | | paper | ours | unit | from | source |", "|---|---|---|---|---|---|---|"]
    missing: list[str] = []
    notes: list[str] = []
    catalogued: set[str] = set()
    for h in HEADLINES:
        if kinds is not None and h.segments is not None and h.segments not in kinds:
            catalogued.update(key for key, _, _ in _expand(h))
            continue
        mark = ""
        if h.note:
            if h.note not in notes:
                notes.append(h.note)
            mark = f" [{notes.index(h.note) + 1}]"
        rows, absent = _headline_rows(h, mark, results, summary, manifest)
        md += rows
        catalogued.update(key for key, _, _ in _expand(h))
        if absent:
            which = "all" if len(absent) == len(_expand(h)) else ", ".join(absent)
            why = _missing_reason(h.stage, manifest, h.key, results)
            missing.append(f"{h.what} (`{h.key}`, {which}): {why}")
    md.append("")
    md += [f"[{i}] {n}" for i, n in enumerate(notes, 1)]
    if notes:
        md.append("")
    return md, missing, catalogued


def _headline_rows(
    h: Headline,
    mark: str,
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
    manifest: Mapping[str, Any],
) -> tuple[list[str], list[str]]:
    """The table rows of one headline and the labels (or keys) of its missing numbers."""
    rows: list[str] = []
    absent: list[str] = []
    for j, (key, label, paper) in enumerate(_expand(h)):
        found = _lookup(key, results, summary) or _derived(key, results, summary)
        if found is None:
            absent.append(label or key)
        ours, src, theirs, origin = found if found is not None else ("missing", "", None, None)
        if _disagrees(theirs, paper):
            ours += f" (its paper value {_fmt(theirs)} differs)"
        what = h.what + mark if j == 0 else ""
        where = (origin or _stage_source(src, results, manifest)) if src else ""
        rows.append(f"| {what} | {label} | {_fmt(paper)} | {ours} | {h.unit} | {src} | {where} |")
    return rows, absent


def _warnings_section(
    results: Mapping[str, Mapping[str, Entry]], manifest: Mapping[str, Any]
) -> list[str]:
    """What each notebook warned about: the warnings its cells printed (``run.json``'s
    ``warnings``) and those it recorded (``...warnings[i]`` texts, e.g. a marker layout's)."""
    by_stage: dict[str, list[str]] = {}
    for r in manifest.get("runs", []):
        by_stage.setdefault(f"{r['notebook']} (seed {r['seed']})", []).extend(r.get("warnings", []))
    for stage, flat in results.items():
        for key, e in flat.items():
            if re.search(r"(^|\.)warnings\[\d+\]$", key) and isinstance(e.ours, str):
                by_stage.setdefault(stage, []).append(f"{key.split('.warnings')[0]}: {e.ours}")
    by_stage = {k: v for k, v in by_stage.items() if v}
    if not by_stage:
        return []
    md = ["## Warnings", ""]
    for stage, texts in by_stage.items():
        md += [f"### {stage}", "", *(f"- {_cell(w, 400)}" for w in texts), ""]
    return md


def _missing_section(missing: list[str]) -> list[str]:
    """The headlines no notebook recorded, with the reason, if any."""
    if not missing:
        return []
    return ["### Missing", "", *(f"- {m}" for m in missing), ""]


def _others_section(
    summary: Mapping[str, Any],
    results: Mapping[str, Mapping[str, Entry]],
    catalogued: set[str],
) -> list[str]:
    """Every recorded number that is not a headline, folded per notebook."""
    md = ["## Everything else the notebooks recorded", ""]
    md += [
        "Every other number, per notebook, folded (click to open). Keys are the notebooks' "
        "own names (`a.b[i]`: element i of the list b in a); the unit column says what each "
        "one measures.",
        "",
    ]
    others: dict[str, list[str]] = {}
    for name, s in summary.items():
        stage, _, key = name.partition(":")
        if key not in catalogued:
            others.setdefault(stage, []).append(
                f"| {key} | {s.get('label') or ''} | {_fmt_stats(s)} | {_fmt(s['paper'])} | "
                f"{s['unit'] or ''} |"
            )
    for stage, flat in results.items():
        for key, e in flat.items():
            if key not in catalogued:
                row = f"| {key} | {e.label or ''} | {_fmt(e.ours)} | {_fmt(e.paper)} |"
                others.setdefault(stage, []).append(f"{row} {e.unit or ''} |")
    if not others:
        md += ["(nothing)", ""]
    for stage in sorted(others):
        title = f"{stage} ({len(others[stage])} numbers)"
        md += [f'<details markdown="1"><summary>{html.escape(title)}</summary>', ""]
        md += ["| key | label | ours | paper | unit |", "|---|---|---|---|---|"]
        md += others[stage] + ["", "</details>", ""]
    return md


def _notebooks_section(manifest: Mapping[str, Any], run_dir: Path) -> list[str]:
    """The table of notebook runs (status, time, executed copy) and the absent stages."""
    md = ["## Notebooks", ""]
    md += ["| notebook | seed | status | wall time | executed copy | parameters |"]
    md += ["|---|---|---|---|---|---|"]
    for r in manifest.get("runs", []):
        status = "ok" if r["ok"] else "FAILED"
        if r.get("failure"):
            f = r["failure"]
            status += f" in cell {f['cell']}: {f['ename']}: {_cell(f['evalue'])}"
        params = ", ".join(f"{k}={v!r}" for k, v in r["parameters"].items() if k != "out_dir")
        link = f"[{Path(r['executed']).name}]({_rel(Path(r['executed']), run_dir)})"
        md.append(
            f"| {r['notebook']} | {r['seed']} | {status} | {r['wall_s']:.1f} s | {link} | "
            f"{params} |"
        )
    stems = [nb["stem"] for nb in manifest.get("notebooks", [])]
    absent = [
        f"{n} {w}" for n, w in STAGES.items() if not any(s.startswith(n + "_") for s in stems)
    ]
    md.append("")
    if absent:
        md += ["Stages without a notebook in this run: " + "; ".join(absent) + ".", ""]
    return md


def _figures_section(gathered: Gathered, run_dir: Path) -> list[str]:
    """Every figure of the run's output folders, by name, with its caption."""
    md = ["## Figures", ""]
    figs = sorted(
        (
            p
            for root, keep in gathered.output_roots
            for pattern in ("*.png", "*.gif")
            for p in _outputs(root, "figures", pattern, keep)
        ),
        key=lambda p: p.name,
    )
    if not figs:
        md += ["(no figures were written)", ""]
    rigs = sorted((r["name"] for r in gathered.rigs), key=len, reverse=True)
    groups: dict[str, list[Path]] = {}
    for p in figs:
        rig = next((r for r in rigs if f"_{r}_" in f"{p.stem}_"), "")
        groups.setdefault(rig, []).append(p)
    for rig in sorted(groups, key=lambda r: (r != "", r)):
        md += [f"### {'rig ' + rig if rig else 'Not of one rig'}", ""]
        for p in groups[rig]:
            caption = figure_caption(p.stem) or "(no caption)"
            md += [f"#### {p.stem}", "", f"![{p.stem}]({_rel(p, run_dir)})", "", f"*{caption}*", ""]
    return md


def _tables_section(gathered: Gathered, run_dir: Path) -> list[str]:
    """Links to the Markdown tables of the run's output folders."""
    md = ["## Tables", ""]
    tables = [
        p for root, keep in gathered.output_roots for p in _outputs(root, "tables", "*.md", keep)
    ]
    md += [f"- [{p.stem}]({_rel(p, run_dir)})" for p in tables] or ["(no tables were written)"]
    md.append("")
    return md


def _problems_section(problems: list[str]) -> list[str]:
    """The results files that could not be read, if any."""
    if not problems:
        return []
    return ["## Problems reading results", "", *(f"- {p}" for p in problems), ""]


def _environment_section(manifest: Mapping[str, Any]) -> list[str]:
    """The table of package versions the run recorded."""
    md = ["## Environment", "", "| package | version |", "|---|---|"]
    md += [f"| {k} | {v} |" for k, v in manifest.get("versions", {}).items()]
    md.append("")
    return md


def rewrite_report(run_dir: str | Path) -> Path:
    """Rewrite ``report.md`` / ``.html`` of an earlier run from its ``run.json``."""
    manifest_path = Path(run_dir) / "run.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError:
        raise InputError(f"{manifest_path}: no such file; run hallnb reproduce first") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{manifest_path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
    return write_report(run_dir, manifest)


# --------------------------------------------------------------------- Markdown to HTML


def markdown_to_html(text: str, title: str = "report") -> str:
    """HTML of the report's Markdown (the ``markdown`` package, with tables and folds).

    Parameters
    ----------
    text : str
        Markdown.
    title : str
        The page's title.

    Returns
    -------
    str
        A whole HTML page.
    """
    import markdown

    body = markdown.markdown(text, extensions=["tables", "md_in_html"])
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        "</title><style>body{font-family:sans-serif;max-width:70em;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
        f"</style></head><body>\n{body}\n</body></html>\n"
    )
