"""Kernels: SO(3)/SE(3) (:mod:`.lie`), PCAS kinematics eq. (2), (4) (:mod:`.rod`, the
reference, and its fast twins for the marker fit and the live path, :mod:`.lanes`), the
manipulator's geometry (:mod:`.manipulator`) and the batched Levenberg-Marquardt core
(:mod:`.lm`). They import nothing of hallnb but :mod:`hallnb.errors` and each other.
"""
