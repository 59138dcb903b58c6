"""Shape: reconstruction from strains (:mod:`.reconstruct`: eq. (2), (4), (7) and the
errors of Sec. IV) and the live estimator (:mod:`.live`: protocol lines in, strains and
the backbone out, per frame or per take). Figures are in :mod:`.plot`.

The live estimator's names are imported on first use: :mod:`.live` evaluates the strain
network and brings in :mod:`hallnb.learn` (and torch), which reconstruction does not need.
"""

from hallnb.lazy import lazy_attributes
from hallnb.shape.reconstruct import (
    Reconstruction,
    TakeShape,
    marker_distances,
    marker_error_summary,
    marker_errors,
    marker_positions,
    reconstruct,
    table_iii,
    takes_table_iii,
    tip_error_summary,
    tip_errors,
)

__all__ = [
    "LiveEstimator",
    "LiveStream",
    "Reconstruction",
    "TakeShape",
    "marker_distances",
    "marker_error_summary",
    "marker_errors",
    "marker_positions",
    "reconstruct",
    "table_iii",
    "takes_table_iii",
    "tip_error_summary",
    "tip_errors",
]


__getattr__ = lazy_attributes(__name__, {"LiveEstimator": ".live", "LiveStream": ".live"})
