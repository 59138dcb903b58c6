"""Evaluation: scores against the simulator's truth, one module per notebook.

- :mod:`.acquisition`: notebook 02 (the Earth's part of the field alone);
- :mod:`.groundtruth`: notebook 03 (the labels and the clock map against the truth);
- :mod:`.strainnet`: notebook 04 (networks and labels against the truth, a truth-trained twin);
- :mod:`.shape`: notebook 05 (the reconstruction against the true markers and tip);
- :mod:`.inversion`: notebook 06 (the calibrated inversion against the truth);
- :mod:`.studies`: notebook 08 (marker layouts and smoothing, on takes it simulates);
- :mod:`.plot`: their figures;
- :mod:`.truth`: a take's truth file and the one lookup of it at a table's rows.

It is the only code that reads a simulated take's ``truth.npz``; no stage imports it, and
it imports nothing of the face. Each function runs on the takes of a data folder that have
a truth file and says so in one line where none has one. The notebooks call the modules
(``from hallnb.evaluation import groundtruth as truth_03``); their names are the API.
"""

__all__ = [
    "acquisition",
    "groundtruth",
    "inversion",
    "plot",
    "shape",
    "strainnet",
    "studies",
    "truth",
]
