"""The suite's own settings: property tests draw the same examples on every run unless asked not to."""

import os

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def test_the_profile_named_by_the_environment_is_loaded_and_ci_is_the_default():
    name = os.environ.get("HYPOTHESIS_PROFILE", "ci")
    loaded = settings.default
    assert loaded.derandomize == settings.get_profile(name).derandomize
    ci = settings.get_profile("ci")
    assert ci.derandomize and ci.database is None
    # nothing timed: a loaded machine draws the same examples and reaches the same verdict
    assert ci.deadline is None and HealthCheck.too_slow in ci.suppress_health_check
    assert not settings.get_profile("dev").derandomize


def test_the_ci_profile_draws_the_same_examples_on_every_run():
    drawn: list[list[float]] = []

    @settings(settings.get_profile("ci"), max_examples=25)
    @given(st.floats(-1e6, 1e6), st.integers(0, 10**9))
    def record(x, n):
        drawn[-1].append((x, n))

    for _ in range(2):
        drawn.append([])
        record()
    assert drawn[0] == drawn[1]
    assert len(set(drawn[0])) > 10  # and they are examples, not one value repeated
