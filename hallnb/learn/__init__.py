"""Learning: the strain network (:mod:`.strainnet`, its numpy evaluator :mod:`.numpy_net`,
the Earth's field of the chain removed in :mod:`.earth`),
the calibrated physics inversion (:mod:`.calibration`) and the error metrics
(:mod:`.metrics`); their figures in :mod:`.plot`. It works on arrays and tables, and only
:mod:`.plot` imports matplotlib.
"""
