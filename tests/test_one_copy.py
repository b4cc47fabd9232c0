"""Code that existed twice, now once: the checks of numbers given as numbers, the
callers named in errors, the fuzzing's option list, the progress bar."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv.errors import InputError
from malinv.estimation.fitting import local_fit
from malinv.io import tdms
from malinv.io.track import read_track
from malinv.reproduction.listing import listing_steps

ROOT = Path(__file__).parents[1]
TRACK = ROOT / "data" / "track_5rps.csv"


@pytest.mark.parametrize("value", ["1.7051", None, True, math.inf])
def test_the_listing_takes_its_coefficient_as_a_number(value):
    """Parsing is the parser's: the API takes numbers, not text (it took "1.7051")."""
    with pytest.raises(InputError, match="listing: m1_segment2_coefficient: "):
        next(listing_steps(0.005, 0.0, value))


def test_a_waveform_property_is_a_number_or_a_plain_decimal():
    assert tdms._finite(np.float64(1e-3), "f.tdms", "x", "wf_increment") == 1e-3
    assert tdms._finite(" 2e-3 ", "f.tdms", "x", "wf_increment") == 2e-3
    with pytest.raises(InputError, match=r"f.tdms: x: wf_increment = '1_0' is not a number"):
        tdms._finite("1_0", "f.tdms", "x", "wf_increment")
    with pytest.raises(InputError, match=r"f.tdms: x, wf_increment: inf is not a finite number"):
        tdms._finite(np.inf, "f.tdms", "x", "wf_increment")


def test_a_local_fit_names_its_caller():
    track = read_track(TRACK)
    with pytest.raises(InputError, match=r"^design: free: "):
        local_fit(track, {}, free=["nosuch"], caller="design")
    with pytest.raises(InputError, match=r"^local_fit: free: thrust_scale cannot be both"):
        local_fit(track, {}, free=["thrust_scale"], fixed={"thrust_scale": 1.0})


def test_the_filter_names_itself_in_its_errors():
    with pytest.raises(InputError, match=r"^filter: free: "):
        malinv.filter(TRACK, free=["nosuch"])
    with pytest.raises(InputError, match=r"^filter: spin_range: expected LO < HI"):
        malinv.filter(TRACK, spin_range=(6.0, 4.0))


def test_a_design_checks_its_progress_flag():
    with pytest.raises(InputError, match=r"^design: progress: expected True or False"):
        malinv.design(spins=[5.0], progress="yes")


def test_the_long_fuzz_run_uses_the_suites_option_list():
    spec = importlib.util.spec_from_file_location("fuzz_bench", ROOT / "benchmarks" / "fuzz.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    import fuzz_options

    assert bench.OPTIONS is fuzz_options.COMMAND_OPTIONS
    assert bench.VALUES is fuzz_options.HOSTILE_VALUES
