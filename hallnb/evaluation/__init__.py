"""Evaluation: scores against the simulator's truth, one module per notebook.

- :mod:`.acquisition`: notebook 02 (the takes, the reader's counters, the Earth's field);
- :mod:`.groundtruth`: notebook 03 (the labels against the truth, the clock, the layouts);
- :mod:`.strainnet`: notebook 04 (the networks' errors, against labels and against truth);
- :mod:`.shape`: notebook 05 (tip and marker errors, Table III);
- :mod:`.inversion`: notebook 06 (the calibrated inversion against the network);
- :mod:`._plot`: their figures.

It is the only code that reads a simulated take's ``truth.npz``; no stage imports it, and
it imports nothing of the face. On a user's own takes (no truth) it scores against the
labels and says so.
"""
