"""Where the real Motive exports used by the tests are (``shared/fixtures/motive``).

They are other people's recordings and live beside the checkout, not in it: the folder
``shared/fixtures/motive`` in the checkout's parent (or any folder above the tests), or
the folder named by ``HALLNB_FIXTURES``. Without it, the tests that read real exports are
skipped with :data:`SKIP_REASON`.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "HALLNB_FIXTURES"


def motive_fixtures_dir() -> Path | None:
    """The folder of real Motive CSV exports, or ``None`` when there is none."""
    given = os.environ.get(ENV)
    if given:
        return Path(given) if Path(given).is_dir() else None
    for p in Path(__file__).resolve().parents:
        d = p / "shared" / "fixtures" / "motive"
        if d.is_dir():
            return d
    return None


SKIP_REASON = (
    "real Motive exports not found: expected shared/fixtures/motive beside the checkout "
    f"(or in a folder above it), or ${ENV}=DIR; see README, Tests"
)
