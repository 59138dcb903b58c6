"""Learning: the strain network (:mod:`.strainnet`), the calibrated physics inversion
(:mod:`.calibration`) and the error metrics (:mod:`.metrics`); their figures in
:mod:`._plot`. It works on arrays and tables, and only :mod:`._plot` imports matplotlib.
"""
