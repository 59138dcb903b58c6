"""Physics: the magnet's field at the sensor (:mod:`.magnetics`), the MLX90393
(:mod:`.mlx90393`), Omega of eq. (5) (:mod:`.omega`) and the layout design study, Table II
(:mod:`.design`); their figures in :mod:`.plot`. It knows nothing of files, ports or
notebooks, and only :mod:`.plot` imports matplotlib (it is not imported here). The names
users call are re-exported here (``from hallnb.physics import field_at_sensor``).
The names are imported on first use, so that a module of this stage (the MLX90393's
constants, say) loads without the design study's pandas.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hallnb.lazy import lazy_attributes

if TYPE_CHECKING:
    from hallnb.physics.design import Interpretation, grid_search, strain_grid, table2
    from hallnb.physics.magnetics import (
        PAPER_LAYOUT,
        RIG_LAYOUT,
        Layout,
        field_at_sensor,
        field_from_relative_pose,
        layout_from_placement,
    )
    from hallnb.physics.mlx90393 import ANALOG_RANGE_T, STATUS_ERROR, MLX90393Settings

#: Each public name and the module it lives in.
_HOME = {
    "ANALOG_RANGE_T": ".mlx90393",
    "Interpretation": ".design",
    "Layout": ".magnetics",
    "MLX90393Settings": ".mlx90393",
    "PAPER_LAYOUT": ".magnetics",
    "RIG_LAYOUT": ".magnetics",
    "STATUS_ERROR": ".mlx90393",
    "field_at_sensor": ".magnetics",
    "field_from_relative_pose": ".magnetics",
    "grid_search": ".design",
    "layout_from_placement": ".magnetics",
    "strain_grid": ".design",
    "table2": ".design",
}

__all__ = [
    "ANALOG_RANGE_T",
    "PAPER_LAYOUT",
    "RIG_LAYOUT",
    "STATUS_ERROR",
    "Interpretation",
    "Layout",
    "MLX90393Settings",
    "field_at_sensor",
    "field_from_relative_pose",
    "grid_search",
    "layout_from_placement",
    "strain_grid",
    "table2",
]


__getattr__ = lazy_attributes(__name__, _HOME)
