"""Fixtures every test gets."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _fresh_process_caches():
    """Each test builds what it uses: the plant's flow tables and ``Protocol.shared`` are
    per-process caches (a sweep's speed), and a table that an earlier test (or, under
    mutmut, the clean run a mutant's process forks from) built would let code under test
    go unexecuted."""
    from drivers.protocol import _shared
    from plant_emulator import integrate

    integrate._TABLES.clear()
    _shared.cache_clear()
    yield
