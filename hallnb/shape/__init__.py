"""Shape: reconstruction from strains (:mod:`.reconstruct`) and the live estimator
(:mod:`.live`).
"""
