"""Hypothesis settings shared by the fuzz tests (tests/test_fuzz_*.py).

Two profiles, picked by the environment variable ``HYPOTHESIS_PROFILE``:

- ``ci`` (the default): derandomised (the same examples on every run, so CI is
  deterministic), no example database, ``deadline=None`` (a loaded 2-core machine must not
  turn slowness into a failure); each test names its own example count, sized so that the
  whole fuzz set stays under a minute here.
- ``long``: random seeds and the database (a failure found is replayed first next time),
  each test's count times :data:`LONG_FACTOR`: ``HYPOTHESIS_PROFILE=long pytest
  tests/test_fuzz_*.py`` for a longer local run (docs/testing.md, "Fuzzing").

The profiles are applied per test through :func:`fuzz`, never loaded globally, so the other
hypothesis tests in the suite keep their own settings.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

#: how many times more examples a test runs under HYPOTHESIS_PROFILE=long
LONG_FACTOR = 50

_SUPPRESS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]

settings.register_profile(
    "ci", derandomize=True, database=None, deadline=None, suppress_health_check=_SUPPRESS
)
settings.register_profile("long", deadline=None, suppress_health_check=_SUPPRESS)

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
if PROFILE not in ("ci", "long"):
    raise ValueError(f"HYPOTHESIS_PROFILE = {PROFILE!r}: allowed are 'ci' and 'long'")


def fuzz(examples: int, long: int | None = None) -> settings:
    """Settings for one fuzz test: ``examples`` in CI, :data:`LONG_FACTOR` times that (or
    ``long``, when given: a test cheap enough for `make soak`'s 10 000) under ``long``."""
    if PROFILE != "long":
        return settings(settings.get_profile(PROFILE), max_examples=examples)
    n = examples * LONG_FACTOR if long is None else long
    return settings(settings.get_profile(PROFILE), max_examples=n)
