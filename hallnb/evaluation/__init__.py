"""Evaluation: the only code that reads the simulator's truth; one module per notebook. No
stage imports it.
"""
