"""Physics: the magnet's field at the sensor (:mod:`.magnetics`), the MLX90393
(:mod:`.mlx90393`), Omega of eq. (5) (:mod:`.omega`) and the layout design study, Table II
(:mod:`.design`); their figures in :mod:`.plot`. It knows nothing of files, ports or
notebooks, and only :mod:`.plot` imports matplotlib.
"""
