"""Kernels: SO(3)/SE(3) (:mod:`.lie`), PCAS kinematics eq. (2), (4) (:mod:`.rod`) and the
manipulator's geometry (:mod:`.manipulator`). They import nothing else of hallnb.
"""
