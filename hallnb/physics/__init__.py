"""Physics: the magnet's field at the sensor (:mod:`.magnetics`), the MLX90393
(:mod:`.mlx90393`), and the layout design study, eq. (5) and Table II (:mod:`.design`). It
knows nothing of files, ports or notebooks.
"""
