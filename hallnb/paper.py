"""The numbers of the paper that the project compares against, each typed in once.

Adamu et al., "Hall-effect proprioception of soft robots", IEEE RA-L 2025 (SPEC section
8). Every module, test and notebook that puts one of the paper's numbers beside ours
reads it from here. The module is a leaf: it imports nothing of hallnb and no pandas at
import time; :func:`table2_frame` builds the DataFrame that the design stage uses.

Units are the paper's (mm, deg, rad/m, microtesla, 1e-3 mT per rad/m), not SI: these
are the printed values, compared with ours after converting ours.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = [
    "CHOSEN_DESIGN",
    "DATA",
    "EARTH_FIELD",
    "MAGNET",
    "STRAIN_ERRORS",
    "TABLE1_RANGES",
    "TABLE2",
    "TABLE3",
    "THREE_SEGMENT",
    "TIP_ERROR",
    "DataSizes",
    "EarthField",
    "Magnet",
    "StrainErrors",
    "Table2Row",
    "ThreeSegment",
    "TipError",
    "table2_frame",
]

#: Table I: the strain range (rad/m) and the design box (mm, mm, deg) of the grid search.
TABLE1_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "strain": (-30.0, 30.0),
        "h_mm": (1.5, 3.0),
        "d_mm": (4.0, 6.0),
        "theta_deg": (10.0, 90.0),
    }
)


@dataclass(frozen=True)
class Table2Row:
    """One row of Table II: a layout and its Omega.

    Attributes
    ----------
    row : ``"vertex"`` (a corner of Table I's box), ``"centroid"`` or ``"chosen"``.
    h_mm, d_mm, theta_deg : offset, gap and tilt of the magnet (mm, mm, deg).
    omega : Omega of eq. (5) in 1e-3 mT per rad/m (= microtesla per rad/m).
    """

    row: str
    h_mm: float
    d_mm: float
    theta_deg: float
    omega: float


#: Table II: Omega at the eight vertices of Table I's box, its centroid and the chosen
#: design (the last row), in the paper's order.
TABLE2: tuple[Table2Row, ...] = (
    Table2Row("vertex", 1.5, 4.0, 10.0, 2.6),
    Table2Row("vertex", 1.5, 4.0, 90.0, 0.44),
    Table2Row("vertex", 1.5, 6.0, 10.0, 0.33),
    Table2Row("vertex", 1.5, 6.0, 90.0, 11.3),
    Table2Row("vertex", 3.0, 4.0, 10.0, 0.311),
    Table2Row("vertex", 3.0, 4.0, 90.0, 20.6),
    Table2Row("vertex", 3.0, 6.0, 10.0, 0.15),
    Table2Row("vertex", 3.0, 6.0, 90.0, 9.6),
    Table2Row("centroid", 2.25, 5.0, 50.0, 0.92),
    Table2Row("chosen", 1.8, 4.8, 65.0, 23.6),
)

#: The chosen design of Table II (last row): h = 1.8 mm, d = 4.8 mm, theta = 65 deg.
CHOSEN_DESIGN: Table2Row = TABLE2[-1]


def table2_frame() -> Any:
    """Table II as a DataFrame (pandas imported here, not by the module).

    Returns
    -------
    pandas.DataFrame
        One row per :data:`TABLE2` entry; columns ``row``, ``h_mm``, ``d_mm``,
        ``theta_deg``, ``omega_paper_uT_per_rad_m``.
    """
    import pandas as pd

    return pd.DataFrame(
        [(r.row, r.h_mm, r.d_mm, r.theta_deg, r.omega) for r in TABLE2],
        columns=["row", "h_mm", "d_mm", "theta_deg", "omega_paper_uT_per_rad_m"],
    )


@dataclass(frozen=True)
class Magnet:
    """The cylindrical magnet of Sec. II-C: diameter and height (mm)."""

    diameter_mm: float = 6.0
    height_mm: float = 2.0


#: Sec. II-C: a 6 x 2 mm cylindrical magnet.
MAGNET = Magnet()


@dataclass(frozen=True)
class DataSizes:
    """The training data of one rig: samples and minutes recorded."""

    samples: int
    minutes: float


#: The data of the experiments: 28,450 samples in 5 min (one segment), 150,054 in 25 min
#: (three segments), keyed by the number of segments.
DATA: Mapping[int, DataSizes] = MappingProxyType(
    {1: DataSizes(samples=28450, minutes=5.0), 3: DataSizes(samples=150054, minutes=25.0)}
)


@dataclass(frozen=True)
class StrainErrors:
    """Strain errors per axis (torsion, bending y, bending z), rad/m."""

    max_abs: tuple[float, float, float]
    mean_abs: tuple[float, float, float]


#: The strain errors of the new experiments: one segment (Sec. III-C, Fig. 6) and three
#: segments (Sec. III-D, Fig. 8), keyed by case.
STRAIN_ERRORS: Mapping[str, StrainErrors] = MappingProxyType(
    {
        "one segment": StrainErrors(max_abs=(3.0, 3.4, 3.0), mean_abs=(0.89, 0.82, 0.6)),
        "three segments": StrainErrors(max_abs=(5.17, 4.61, 3.39), mean_abs=(0.73, 0.48, 0.53)),
    }
)


@dataclass(frozen=True)
class TipError:
    """Sec. IV-A: tip position error of the single segment.

    ``mean_mm`` and ``pct_of_length`` are upper bounds ("less than"; the abstract's
    "less than 2 %" of the length); ``max_mm`` is a value. ``length_mm`` is the rod.
    """

    length_mm: float = 50.0
    mean_mm: float = 1.0
    max_mm: float = 3.1
    pct_of_length: float = 2.0

    @property
    def max_pct_of_length(self) -> float:
        """The max as % of the length (6.2 %), derived from the paper's two numbers."""
        return 100 * self.max_mm / self.length_mm


#: Sec. IV-A: mean below 1 mm, max 3.1 mm, of a 50 mm rod.
TIP_ERROR = TipError()


@dataclass(frozen=True)
class ThreeSegment:
    """Sec. IV-B: the largest marker error of three segments (a value, mm) and its bound
    as % of the total length ``length_mm``."""

    length_mm: float = 240.0
    max_marker_mm: float = 11.0
    pct_of_length: float = 5.0


#: Sec. IV-B: the largest marker error is 11 mm, below 5 % of 240 mm.
THREE_SEGMENT = ThreeSegment()

#: Table III: error per marker m1..m5 (mm), three 80 mm segments, by deformation mode,
#: in the paper's row order and with its row labels.
TABLE3: Mapping[str, tuple[float, float, float, float, float]] = MappingProxyType(
    {
        "C & S bending (y-axis)": (4.3, 4.3, 3.5, 4.3, 5.5),
        "C & S bending (y & z axes)": (6.1, 5.9, 6.5, 7.0, 9.5),
        "C bending (y & z axes); Torsion": (5.7, 5.3, 5.1, 6.0, 7.8),
        "S bending (y & z axes); Torsion": (4.1, 5.1, 6.3, 7.5, 9.0),
        "Combined bending with Torsion": (3.4, 5.5, 6.5, 8.9, 11.5),
    }
)


@dataclass(frozen=True)
class EarthField:
    """Sec. III-A: the field change from the manipulator's orientation alone and, on
    average, from deformation (microtesla, as the paper rounds them), and the bound on
    their ratio (%)."""

    orientation_uT: int = 37
    deformation_uT: int = 1500
    pct_of_deformation: float = 3.0


#: Sec. III-A: about 37 uT from orientation alone against about 1500 uT from deformation
#: (less than 3 %).
EARTH_FIELD = EarthField()
