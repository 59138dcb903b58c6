"""Kernels: SO(3)/SE(3) (:mod:`.lie`), PCAS kinematics eq. (2), (4) (:mod:`.rod`), the
manipulator's geometry (:mod:`.manipulator`) and the batched Levenberg-Marquardt core
(:mod:`.lm`). They import nothing else of hallnb.
"""
