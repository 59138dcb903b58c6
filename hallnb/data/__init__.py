"""Data: the rig's formats in, training tables out (Sections III-B and III-C of the paper).

- :mod:`hallnb.data.folder`: a data folder's rigs and takes (docs/data.md);
- :mod:`hallnb.data.mocap`: Motive CSV exports (SPEC section 5);
- :mod:`hallnb.data.baseframe`: the robot base frame from the Base and Tip bodies or the
  markers, and eq. (6) for one segment;
- :mod:`hallnb.data.markerfit`: the marker fit, eq. (7);
- :mod:`hallnb.data.layout`: eq. (7)'s conditioning and the marker-layout check;
- :mod:`hallnb.data.smoother`: the whole take's strains at once (eq. 7 with a motion
  prior) and the labels' uncertainty;
- :mod:`hallnb.data.clock`: the board-to-mocap clock map and its file;
- :mod:`hallnb.data.takes`: a take folder to its training table (docs/groundtruth.md);
- :mod:`hallnb.data.sessions`: a take's board sessions and the check that its two files
  are of one recording;
- :mod:`hallnb.data.tables`: the training table's columns and its reader.

It reads what a rig writes and never imports the simulator: real and simulated takes take
the same road. The names below are the ones notebooks and the face call, re-exported.
"""

from hallnb.data.baseframe import (
    BaseFrame,
    base_frame_from_markers,
    base_frame_from_tip,
    markers_in_rod_frame,
    strains_from_tip,
)
from hallnb.data.clock import ClockMap, estimate_clock_map, read_clock_json, write_clock_json
from hallnb.data.folder import Rig, Take, check_rigs, find_rigs
from hallnb.data.layout import check_marker_layout, conditioning_table
from hallnb.data.markerfit import MarkerFit, fit_strains
from hallnb.data.mocap import MotiveTake, read_motive
from hallnb.data.smoother import smooth_strains
from hallnb.data.tables import read_table, table_arrays
from hallnb.data.takes import (
    ProcessedTake,
    ground_truth_frame,
    process_rig_takes,
    process_take,
    resample,
    training_table,
)

__all__ = [
    "BaseFrame",
    "ClockMap",
    "MarkerFit",
    "MotiveTake",
    "ProcessedTake",
    "Rig",
    "Take",
    "base_frame_from_markers",
    "base_frame_from_tip",
    "check_marker_layout",
    "check_rigs",
    "conditioning_table",
    "estimate_clock_map",
    "find_rigs",
    "fit_strains",
    "ground_truth_frame",
    "markers_in_rod_frame",
    "process_rig_takes",
    "process_take",
    "read_clock_json",
    "read_motive",
    "read_table",
    "resample",
    "smooth_strains",
    "strains_from_tip",
    "table_arrays",
    "training_table",
    "write_clock_json",
]
