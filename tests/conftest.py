"""Shared test settings: tolerances named once, seeded generators, and the simulated rigs
the tests share (made once per session: simulating and processing them is what costs).

The session fixtures, from the data folder to the reconstructed shapes, are those of one
run of notebooks 03-05 on a small simulated data folder (docs/data.md):

- :func:`sim_data`: a data folder, read-only, with a one-segment rig ``one`` (a 30 s
  training take ``random``; test takes ``twist-circle`` 20 s, ``rate`` 55.5 s and
  ``rotate`` 15 s) and a three-segment rig ``three`` (``random`` 30 s; ``cs-y`` 15 s),
  each one simulated device, every take with its ``take.json`` and ``truth.npz``;
- :func:`sim_gt` (notebook 03's ground truth, under :func:`sim_out`), :func:`sim_models`
  (notebook 04's networks, 8 epochs), :func:`sim_scored` and :func:`sim_shapes`
  (notebook 05's reconstruction); the warnings they gave are in :data:`SIM_WARNINGS`.

Tests read these; one that changes a file works on a copy (:func:`tests.rigs.copy_writable`).
A test that uses the processed ones is marked slow (:data:`SLOW_FIXTURES`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

#: Tolerances used across the suite, named once (tolerances that belong to one physical
#: check, e.g. 0.05 rad/m of a network's error, stay beside it with their reason).
MACHINE = 1e-15  # a few double-precision roundings of numbers of order one
ROUND_OFF = 1e-12  # two evaluations of the same formula, written differently
TIGHT = 1e-10  # closed forms and round trips in double precision
CLOSE = 1e-9  # a chain of double-precision steps (integration, solves, iterations)
FD_TOL = 1e-6  # finite-difference checks (relative)

#: The takes of the shared simulated rigs: folder name -> (role, program, seconds, seed).
SIM_ONE_TAKES = {
    "random": ("train", "train", 30.0, 0),
    "twist-circle": ("test", "twist-circle", 20.0, 101),
    "rate": ("test", "rate", 55.5, 201),  # its natural length: shorter squeezes the rests
    "rotate": ("test", "rotate", 15.0, 202),
}
SIM_THREE_TAKES = {
    "random": ("train", "train", 30.0, 0),
    "cs-y": ("test", "cs-y", 15.0, 101),
}
#: Most epochs of the shared networks (seconds of training, errors of a few rad/m).
SIM_EPOCHS = 8


#: The session fixtures whose first use costs minutes (processing and training): a test
#: that uses one is marked slow (``-m "not slow"`` leaves it out).
SLOW_FIXTURES = frozenset({"sim_gt", "sim_models", "sim_scored", "sim_shapes"})


#: Every session fixture of the shared simulated rigs: the tests that use one run on one
#: pytest-xdist worker (the group ``sim``), which makes them once.
SHARED_FIXTURES = frozenset({"sim_data", "sim_rigs", "sim_out"}) | SLOW_FIXTURES


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        used = set(getattr(item, "fixturenames", ()))
        if SLOW_FIXTURES & used:
            item.add_marker(pytest.mark.slow)
        if item.get_closest_marker("xdist_group") is not None:
            continue  # a group of its own (the notebooks')
        # a module's tests share its module-scoped fixtures: one worker runs them all
        group = "sim" if SHARED_FIXTURES & used else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def sim_data(tmp_path_factory) -> Path:
    """The shared simulated data folder (module docstring), read-only."""
    from tests.rigs import make_read_only, make_rig, make_writable

    data = tmp_path_factory.mktemp("sim") / "data"
    make_rig(data, "one", 1, SIM_ONE_TAKES, simulated=True)
    make_rig(data, "three", 3, SIM_THREE_TAKES, simulated=True)
    make_read_only(data)
    yield data
    make_writable(data)


@pytest.fixture(scope="session")
def sim_rigs(sim_data):
    """:func:`hallnb.data.folder.find_rigs` of :func:`sim_data`: ``[one, three]``."""
    from hallnb.data.folder import find_rigs

    return find_rigs(sim_data)


@pytest.fixture(scope="session")
def sim_out(tmp_path_factory) -> Path:
    """The results root of the shared run (notebook 03-05's outputs)."""
    return tmp_path_factory.mktemp("sim-out")


#: The HallnbWarnings of the session fixtures, by fixture (the takes that bend the rod in
#: one plane only leave its rigid bodies' offsets poorly determined: they warn).
SIM_WARNINGS: dict[str, list[str]] = {}


def _recording_warnings(name: str, make):
    from hallnb.errors import HallnbWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", HallnbWarning)
        out = make()
    SIM_WARNINGS[name] = [str(w.message) for w in caught if w.category is HallnbWarning]
    return out


@pytest.fixture(scope="session")
def sim_gt(sim_rigs, sim_out) -> dict:
    """:func:`hallnb.face.pipeline.ground_truth` of the shared rigs (rig -> take ->
    ProcessedTake); its warnings are in ``SIM_WARNINGS["sim_gt"]``."""
    from hallnb.face import pipeline

    return _recording_warnings("sim_gt", lambda: pipeline.ground_truth(sim_rigs, sim_out))


@pytest.fixture(scope="session")
def sim_models(sim_rigs, sim_out, sim_gt) -> dict:
    """:func:`hallnb.face.steps_04.train` of the shared rigs, :data:`SIM_EPOCHS` epochs."""
    from hallnb.face import steps_04

    return steps_04.train(sim_rigs, sim_out, epochs=SIM_EPOCHS)


@pytest.fixture(scope="session")
def sim_scored(sim_models, sim_out) -> tuple:
    """:func:`hallnb.face.steps_04.score` of :func:`sim_models`: ``(scored, errors)``."""
    from hallnb.face import steps_04

    return steps_04.score(sim_models, sim_out)


@pytest.fixture(scope="session")
def sim_shapes(sim_rigs, sim_out, sim_models) -> dict:
    """:func:`hallnb.face.steps_05.reconstruct` of the shared rigs' test takes (its
    warnings in ``SIM_WARNINGS["sim_shapes"]``)."""
    from hallnb.face import steps_05

    return _recording_warnings("sim_shapes", lambda: steps_05.reconstruct(sim_rigs, sim_out))
