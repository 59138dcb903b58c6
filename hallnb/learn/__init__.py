"""Learning: strains from the measured field, by a network or by the calibrated physics.

- :mod:`.strainnet`: the paper's strain network (Sec. III-A), one per sensor/magnet pair
  (:class:`StrainNet`, :class:`StrainNetSet`, :func:`train_strainnet`), over private
  modules for the MLP and its scaling (``_mlp``), the trainers (``_training``), the model
  file (``_model_file``), the exports (``_export``), the time split (``_split``) and
  provenance (``_provenance``);
- :mod:`.earth`: the networks with the Earth's field of the chain removed, over
  :mod:`.earth_field` (the part of that field the chain turns, and its fit);
- :mod:`.numpy_net`: the networks evaluated with numpy for the live path;
- :mod:`.field_model`, :mod:`.calibration`, :mod:`.inversion`, :mod:`.estimators`: the
  reading model, the fabrication fit, the per-frame inversion with its covariance, and the
  estimators' learning curve (docs/calibration.md);
- :mod:`.metrics`: the error tables; :mod:`.plot`: the figures.

It works on arrays and tables, and only :mod:`.plot` imports matplotlib. The names below
are what the notebooks, the command line and users call
(``from hallnb.learn import train_strainnet``).
"""

from hallnb.learn._model_file import ModelFileError
from hallnb.learn._provenance import same_device, training_source
from hallnb.learn._split import time_ordered_split, training_row_counts, training_rows_text
from hallnb.learn._training import TrainOptions
from hallnb.learn.calibration import (
    calibrate,
    calibrate_rig,
    calibration_tables,
    nominal_layouts,
)
from hallnb.learn.earth import EarthChainNetSet, sensor_arcs, train_earth_chain
from hallnb.learn.estimators import (
    curve_errors,
    curve_results,
    learning_curve,
    learning_curve_summary,
    winners,
)
from hallnb.learn.field_model import measurement_sigma
from hallnb.learn.inversion import coverage_table, invert, invert_pairs
from hallnb.learn.metrics import compare_with_paper, error_rows, rate_check, strain_errors
from hallnb.learn.numpy_net import NumpyMLP, fast_model
from hallnb.learn.strainnet import StrainNet, StrainNetSet, read_strainnet, train_strainnet

__all__ = [
    "EarthChainNetSet",
    "ModelFileError",
    "NumpyMLP",
    "StrainNet",
    "StrainNetSet",
    "TrainOptions",
    "calibrate",
    "calibrate_rig",
    "calibration_tables",
    "compare_with_paper",
    "coverage_table",
    "curve_errors",
    "curve_results",
    "error_rows",
    "fast_model",
    "invert",
    "invert_pairs",
    "learning_curve",
    "learning_curve_summary",
    "measurement_sigma",
    "nominal_layouts",
    "rate_check",
    "read_strainnet",
    "same_device",
    "sensor_arcs",
    "strain_errors",
    "time_ordered_split",
    "train_earth_chain",
    "train_strainnet",
    "training_row_counts",
    "training_rows_text",
    "training_source",
    "winners",
]
