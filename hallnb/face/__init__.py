"""The face: what a person runs. Stages never import it.

- :mod:`.cli`: the ``hallnb`` command line;
- :mod:`.pipeline`: the one road of every rig, a data folder's rigs through ground truth,
  strain networks and shapes (a user's folder is read, never written; without one, the
  paper's rigs are simulated into one);
- :mod:`.steps_02` .. :mod:`.steps_07`: each notebook's steps on the rigs of a data folder
  (the notebooks call one function per step and draw what it returns);
- :mod:`.reproduce` (papermill), :mod:`.report`, :mod:`.outputs`, :mod:`.interactive`
  (widgets in a live notebook), :mod:`.cluster` (dask), :mod:`.plot` (the live plot).
"""
