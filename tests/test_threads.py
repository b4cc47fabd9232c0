"""The estimators' hot paths run at one BLAS thread, whatever the caller's setting, and
give it back; the thread count is read where the work is done, not timed."""

from __future__ import annotations

from pathlib import Path

import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import malinv
from malinv.estimation import lsq, ukf
from malinv.planning import bounds

DATA = Path(__file__).parents[1] / "data"


def _blas_threads() -> set[int]:
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


@pytest.fixture
def seen(monkeypatch):
    """The BLAS thread counts inside the solver and the filter's compiled pass."""
    counts: list[set[int]] = []

    def spy(module, name):
        real = getattr(module, name)

        def wrapped(*args, **kwargs):
            counts.append(_blas_threads())
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, wrapped)

    spy(lsq, "solve")
    spy(ukf, "run_fast")
    spy(bounds, "information_inverse")
    return counts


@pytest.mark.parametrize(
    "work",
    [
        lambda: malinv.fit(DATA / "track_5rps.csv"),
        lambda: malinv.filter(DATA / "log_hot_motor.csv"),
        lambda: malinv.design(spins=[5.0], budget_spins=[5.0]),
    ],
    ids=["fit", "filter", "design"],
)
def test_the_hot_paths_run_at_one_blas_thread_and_give_the_setting_back(work, seen):
    with threadpool_limits(2):
        before = _blas_threads()
        work()
        assert _blas_threads() == before
    assert seen and all(counts == {1} for counts in seen)
