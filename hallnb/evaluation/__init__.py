"""Evaluation: scores against the simulator's truth, one module per notebook.

- :mod:`.acquisition`: notebook 02 (the Earth's part of the field alone);
- :mod:`.groundtruth`: notebook 03 (the labels and the clock map against the truth);
- :mod:`.strainnet`: notebook 04 (networks and labels against the truth, a truth-trained twin);
- :mod:`.shape`: notebook 05 (the reconstruction against the true markers and tip);
- :mod:`.inversion`: notebook 06 (the calibrated inversion against the truth);
- :mod:`.studies`: notebook 08 (marker layouts and smoothing, on takes it simulates);
- :mod:`.plot`: their figures.

It is the only code that reads a simulated take's ``truth.npz``; no stage imports it, and
it imports nothing of the face. Each function runs on the takes of a data folder that have
a truth file and says so in one line where none has one.
"""
