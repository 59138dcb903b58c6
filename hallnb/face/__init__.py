"""The face: the command line (:mod:`.cli`), the wiring of stages (:mod:`.pipeline`,
:mod:`.rigdata`), the papermill run (:mod:`.reproduce`), the report, outputs and notebook
widgets. Stages never import it.
"""
