"""The rig: the simulated manipulator (:mod:`.sim`) and the board over serial (:mod:`.board`:
protocol, reader, driver, recorder, ``hallsim://``, ``hallemu://``). It produces what a real
rig produces.
"""
