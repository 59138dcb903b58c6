"""Shape: reconstruction from strains (:mod:`.reconstruct`: eq. (2), (4), (7) and the
errors of Sec. IV) and the live estimator (:mod:`.live`: protocol lines in, strains and
the backbone out, per frame or per take). Figures are in :mod:`.plot`.
"""
