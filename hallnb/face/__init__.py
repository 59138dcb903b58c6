"""The face: what a person runs. Stages never import it.

- :mod:`.cli`: the ``hallnb`` command line;
- :mod:`.pipeline` and :mod:`.rigdata`: the wiring of the stages, on simulated takes and on
  a user's own rigs (read, never written);
- :mod:`.steps_02` .. :mod:`.steps_07`: each notebook's steps that make, find or save
  things (the notebooks call one function per step);
- :mod:`.reproduce` (papermill), :mod:`.report`, :mod:`.outputs`, :mod:`.interactive`
  (widgets in a live notebook), :mod:`.cluster` (dask), :mod:`._plot` (the live plot).
"""
