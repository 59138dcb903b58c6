"""Learning: the strain network (:mod:`.strainnet`), the calibrated physics inversion
(:mod:`.calibration`) and the error metrics (:mod:`.metrics`). It works on arrays and
tables.
"""
