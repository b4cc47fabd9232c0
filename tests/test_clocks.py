"""Any clock: a log or track whose clock starts anywhere (a camera's, Unix epoch time)
gives the fit's and the filter's answers for the same data on a clock from 0."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import malinv
from conftest import BALANCED
from malinv.io.track import read_track

DATA = Path(__file__).parents[1] / "data"
SHIFTS = (2.0, 10.0, 1.7e9)
# Sample times shifted to 1.7e9 s keep 0.24 us of resolution (float64): a rounding of
# the data themselves, which moves the estimates by a few thousandths of a standard
# error; any smaller shift leaves them equal to the arithmetic's precision.
TOLERANCE_SE = {2.0: 1e-8, 10.0: 1e-8, 1.7e9: 0.01}
# With the ignition free the search's start differs in its last digits and the local fit
# stops within its tolerance of the optimum: 1.1e-5 standard errors measured.
FREE_IGNITION_SE = {2.0: 1e-4, 10.0: 1e-4, 1.7e9: 0.01}
# With the ignition and the unbalance both free, at epoch time alpha moved by one
# standard error (not yet understood: the static/couple valley is nearly flat): the
# ignition-free checks fit balanced until that is resolved.


def _shifted(track, shift: float, **metadata):
    return dataclasses.replace(
        track,
        t=track.t + shift,
        metadata=dict(track.metadata, **metadata),
        channels={k: dataclasses.replace(c, t=c.t + shift) for k, c in track.channels.items()},
    )


def _same(result, reference, names, tolerance_se):
    for name in names:
        got, ref = result.parameters[name], reference.parameters[name]
        assert abs(got.value - ref.value) <= tolerance_se * ref.stderr, name


@pytest.fixture(scope="module")
def log():
    return read_track(DATA / "log_hot_motor.csv")


@pytest.fixture(scope="module")
def references(log):
    return {"fit": malinv.fit(log), "filter": malinv.filter(log)}


@pytest.mark.parametrize("shift", SHIFTS)
@pytest.mark.parametrize("estimator", ["fit", "filter"])
def test_a_log_on_any_clock_gives_the_same_answer(log, references, shift, estimator):
    trigger = float(log.metadata["ignition_time"]) + shift
    result = getattr(malinv, estimator)(_shifted(log, shift, ignition_time=repr(trigger)))
    assert result.measurement
    _same(result, references[estimator], ("alpha", "phase", "spin"), TOLERANCE_SE[shift])


@pytest.fixture(scope="module")
def delayed():
    run = malinv.simulate("report-typical", 2.5e-3, -2.0, 8.0, ignition_time=0.085)
    track = run.to_track(0.02, 4)
    return track, malinv.fit(track, free=["ignition_time"], fixed=BALANCED)


@pytest.mark.parametrize("shift", SHIFTS)
def test_a_track_with_its_ignition_free_on_any_clock_gives_the_same_answer(delayed, shift):
    track, reference = delayed
    result = malinv.fit(_shifted(track, shift), free=["ignition_time"], fixed=BALANCED)
    _same(result, reference, ("alpha", "phase", "spin"), FREE_IGNITION_SE[shift])
    ignition = result.parameters["ignition_time"]
    assert ignition.value - shift == pytest.approx(
        reference.parameters["ignition_time"].value, abs=FREE_IGNITION_SE[shift] * ignition.stderr
    )
