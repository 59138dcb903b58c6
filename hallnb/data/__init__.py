"""Data: Motive CSV (:mod:`.mocap`), the base frame and eq. (6), the marker fit eq. (7), clock
alignment and training tables (:mod:`.groundtruth`, :mod:`.smoother`). It reads the rig's
formats and never imports the simulator.
"""
