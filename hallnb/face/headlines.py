"""The paper's headline numbers and the figures' captions: what the results report shows.

:data:`HEADLINES` lists every headline number of the paper under the key a notebook should
record it with (docs/reproduce.md); the report (:mod:`hallnb.face.report`) puts each beside
ours, or says which notebook should have produced it and why it is missing.
:data:`FIGURE_CAPTIONS` gives each figure of the report its caption by its file name.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Any

from hallnb.kernels.rod import STRAIN_AXIS_LABELS as AXES
from hallnb.paper import DATA, EARTH_FIELD, STRAIN_ERRORS, TABLE2, TABLE3, THREE_SEGMENT
from hallnb.paper import TIP_ERROR as TIP
from hallnb.shape.reconstruct import TABLE3_KEYS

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

    def expand(self) -> list[tuple[str, str, Any]]:
        """(key, label, paper value) of each number of the row."""
        if isinstance(self.paper, list):
            labels = self.labels or tuple(str(i) for i in range(len(self.paper)))
            return [(f"{self.key}[{i}]", labels[i], p) for i, p in enumerate(self.paper)]
        return [(self.key, "", self.paper)]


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
#: Table III's rows (hallnb.paper.TABLE3 order): the headline's wording.
_TABLE3_WHAT = (
    "C & S bending (y)", "C & S bending (y & z)", "C bending (y & z) + torsion",
    "S bending (y & z) + torsion", "combined bending with torsion",
)  # fmt: skip
_S1, _S3 = STRAIN_ERRORS["one segment"], STRAIN_ERRORS["three segments"]
_NONE3 = [None, None, None]
_PER_SEG = "three segments: mean absolute strain error, segment {i}"
_TABLE2_LABELS = tuple(
    r.row if r.row == "centroid" else f"h {r.h_mm:g} d {r.d_mm:g} th {r.theta_deg:g}"
    for r in TABLE2
)

#: Every headline number of the paper (SPEC section 8, values from :mod:`hallnb.paper`),
#: keyed as notebooks record them.
# fmt: off
HEADLINES: tuple[Headline, ...] = (
    Headline("table2.omega", "Table II: Omega at the cube's vertices, centroid and the chosen "
             "design", [r.omega for r in TABLE2], "1e-3 mT/(rad/m)", "01", _TABLE2_LABELS),
    Headline("earth_field_measured.orientation", "field change from orientation alone",
             EARTH_FIELD.orientation_uT, "uT", "02"),
    Headline("earth_field_measured.deformation", "field change from deformation",
             EARTH_FIELD.deformation_uT, "uT", "02"),
    Headline("one_segment.samples", "one segment: samples in the take", DATA[1].samples, "", "02"),
    Headline("three_segments.samples", "three segments: samples in the take", DATA[3].samples,
             "", "02"),
    *(Headline(f"{key}.strain_error_{stat}", f"{key.replace('_', ' ')}: {words} strain error",
               list(getattr(e, f"{stat}_abs")), "rad/m", "04", AXES)
      for key, e in (("one_segment", _S1), ("three_segments", _S3))
      for stat, words in (("max", "max"), ("mean", "mean absolute"))),
    *(Headline(f"three_segments.strain_error_mean_per_segment.segment_{i}",
               _PER_SEG.format(i=i) + " (the pipeline's networks: the Earth's field along the "
               "chain removed)", _NONE3, "rad/m", "04", AXES, _PER_SEGMENT_NOTE)
      for i in (1, 2, 3)),
    Headline("three_segments_paper_networks.strain_error_mean", "three segments: mean absolute "
             "strain error, the paper's networks (no compensation)", list(_S3.mean_abs), "rad/m",
             "04", AXES, _PER_SEGMENT_NOTE),
    *(Headline(f"three_segments_paper_networks.strain_error_mean_per_segment.segment_{i}",
               _PER_SEG.format(i=i) + ", the paper's networks", _NONE3, "rad/m", "04", AXES,
               _PER_SEGMENT_NOTE)
      for i in (1, 2, 3)),
    Headline("one_segment.tip_error_mean", "one segment: mean tip error", f"< {TIP.mean_mm:g}",
             "mm", "05"),
    Headline("one_segment.tip_error_max", "one segment: max tip error", TIP.max_mm, "mm", "05"),
    *(Headline(f"table3.{TABLE3_KEYS[label]}", f"Table III: {what}", list(TABLE3[label]), "mm",
               "05", ("m1", "m2", "m3", "m4", "m5"), _TABLE3_NOTE)
      for label, what in zip(TABLE3, _TABLE3_WHAT)),
    Headline("three_segments.marker_error_max", "three segments: max marker error",
             THREE_SEGMENT.max_marker_mm, "mm", "05"),
    Headline("one_segment.tip_error_mean_percent_of_length", "one segment: mean tip error, % of "
             f"the rod length (abstract: less than {TIP.pct_of_length:g} %)",
             f"< {TIP.pct_of_length:g}", "%", "05"),
    Headline("one_segment.tip_error_max_percent_of_length", "one segment: max tip error, % of "
             f"the rod length ({TIP.max_mm:g} of {TIP.length_mm:g} mm)", TIP.max_pct_of_length,
             "%", "05"),
    Headline("three_segments.marker_error_max_percent_of_length", "three segments: max marker "
             f"error, % of the rod length (Sec. IV-B: less than {THREE_SEGMENT.pct_of_length:g} "
             "%)", f"< {THREE_SEGMENT.pct_of_length:g}", "%", "05"),
    Headline("earth_field_measured.orientation_percent_of_deformation", "Earth field: "
             "orientation over deformation (Sec. III-A: less than "
             f"{EARTH_FIELD.pct_of_deformation:g} %)", f"< {EARTH_FIELD.pct_of_deformation:g}",
             "%", "02"),
)
# fmt: on

#: Headline keys the report computes from two recorded numbers: ``key -> (numerator,
#: denominator)``, in percent, when the notebooks did not record the key themselves.
DERIVED_PERCENT: dict[str, tuple[str, str]] = {
    "earth_field_measured.orientation_percent_of_deformation": (
        "earth_field_measured.orientation",
        "earth_field_measured.deformation",
    ),
}

#: Captions of the figures in the report, by file-name pattern (fnmatch, first match).
# fmt: off
FIGURE_CAPTIONS: tuple[tuple[str, str], ...] = (
    ("00_environment_rod", "A PCAS rod drawn by the installation check (notebook 00)."),
    ("01_layout", "The sensor/magnet layout: offset h, gap d and tilt theta (Sec. II-B)."),
    ("01_omega_slices", "Omega of eq. (5) over h and d at four tilts, on one shared colour scale "
     "(robust: 2nd to 98th percentile, log scale); a cross marks an infeasible design (field "
     "beyond the sensor's range)."),
    ("01_omega_vs_tilt", "Omega against the tilt at h = 1.8, d = 4.8 mm (Fig. 3f style)."),
    ("01_field_vs_strain", "Field components at the sensor against each strain alone."),
    ("01_strain_state", "One strain state: the rod and the field at its sensor (range +-50 mT)."),
    ("02_fields_recorded", "Field of a recording through the serial driver, against board time "
     "(with speed=0 the simulated board delivers as fast as it is read: more board time than wall "
     "time)."),
    ("02_fields_*", "The field each sensor recorded over a take (a training take's first 60 s), "
     "per rig and take."),
    ("03_alignment_vs_truth_*", "The estimated clock map beside the simulator's true one (board "
     "stamp to the mocap time at which the field was sampled)."),
    ("03_alignment_*", "Clock alignment of the board's stamps to Motive time: the window lags and "
     "the line."),
    ("03_labels_*", "The ground truth of a take: each segment's strains with the 1-sigma band of "
     "its labels; flagged labels (left out of training) in red."),
    ("03_strain_vs_truth_*_first20s", "Ground truth (eq. 6 / eq. 7 from the markers) and the "
     "simulator's true PCAS strains over the first 20 s of the training take."),
    ("03_strain_vs_truth_*", "Ground truth minus the simulator's true PCAS strain over the whole "
     "training take; spikes are frames where the eq. (7) fit switched to a neighbouring minimum."),
    ("08_smoothing_*", "Simulated three-segment take, distal segment: the true PCAS strain, the "
     "per-frame eq. (7) fit (dots) and the smoothed ground truth with its 1-sigma band; flagged "
     "labels shaded (default layout and two markers on the distal segment)."),
    ("04_training_curve_*", "Training and validation MSE of each strain network per epoch."),
    ("04_error_histogram_*", "Distribution of the strain-network errors on a rig's headline take."),
    ("04_timeseries_*_truth", "Predicted strains against the simulator's true strains over a test "
     "take."),
    ("04_timeseries_*", "Predicted strains against the mocap ground truth over a test take (Fig. "
     "7-8 style)."),
    ("04_earth_chain_*", "Mean error per segment and axis against the labels, with the Earth's "
     "field along the chain removed (the pipeline's networks) and without (the paper's)."),
    ("04_strain_rate_*", "Does the error grow with the speed of the motion? Network error against "
     "the period of the motion, on a take of the same motion at several periods."),
    ("05_snapshots_*", "Reconstructed rod (PCAS from the predicted strains) over the tracked "
     "markers, at four instants of a test take."),
    ("05_errors_*", "Distance between reconstructed and tracked markers (or tip) over a test "
     "take."),
    ("05_scrub", "One instant of a test take: field, predicted and true strains, and the rod."),
    ("05_animation_*", "Animation of a test take: reconstructed rod and tracked markers."),
    ("06_learning_curve_vs_truth_*", "Error against the simulator's truth against the share of "
     "the training takes used: network, calibrated inversion, hybrid, and the same learnt from "
     "the true strains."),
    ("06_learning_curve_*", "Error against the share of the training take used: network, "
     "calibrated inversion and their hybrid."),
    ("06_coverage_vs_truth_*", "How often the inversion's stated 1-sigma covers its error against "
     "the simulator's truth: noise only, the whole error, and against the mocap labels."),
    ("06_coverage_*", "How often the inversion's stated 1-sigma covers its error against the "
     "labels."),
    ("06_inversion_vs_truth_*", "Calibrated inversion against the simulator's true strains over a "
     "test take."),
    ("07_live", "The rod reconstructed from the board's field as frames arrive (the last frame of "
     "a few seconds recorded), its strains beside it."),
    ("06_inversion_*", "Calibrated inversion against the mocap labels over a test take."),
)
# fmt: on


def figure_caption(stem: str) -> str | None:
    """The caption of a figure by its file name without extension, or ``None``."""
    for pattern, caption in FIGURE_CAPTIONS:
        if fnmatch.fnmatchcase(stem, pattern):
            return caption
    return None
