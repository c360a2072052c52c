"""Suite-wide pytest settings.

``slow``: tests that take more than a few seconds (training runs, whole benchmarks, Ray
studies, subprocess installs). ``pytest -m "not slow"`` is the quick loop; CI runs everything.
A test is slow when it carries the marker or uses a fixture listed in :data:`SLOW_FIXTURES`
(a module-scoped training run, say): every test that waits for one is as slow as it.
"""

from __future__ import annotations

import pytest

SLOW_FIXTURES = ("smoke_run",)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if any(name in getattr(item, "fixturenames", ()) for name in SLOW_FIXTURES):
            item.add_marker(pytest.mark.slow)
