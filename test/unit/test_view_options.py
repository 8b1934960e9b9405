"""Where the launcher's live view reads (launch_scripts.config.ViewOptions.params): the
recorder's display feed when the run records, the loop's topics otherwise, or what
--view-source says; a feed asked of a run that does not record is refused, naming the flag.
No ROS: the launcher's parameter files only."""

from __future__ import annotations

import dataclasses

import pytest

from launch_scripts.config import LaunchError, ViewOptions
from launch_scripts.scenario import load


def test_a_recording_run_views_the_feed_and_one_without_a_recorder_the_topics() -> None:
    sc = load("paper")
    assert sc.record
    assert ViewOptions("web").params(sc)["viewer"]["source"] == "recorder"
    quiet = dataclasses.replace(sc, record=False)
    assert ViewOptions("web").params(quiet)["viewer"]["source"] == "stack"


def test_view_source_overrides_and_a_feed_without_a_recorder_is_refused() -> None:
    sc = load("paper")
    assert ViewOptions("web", source="stack").params(sc)["viewer"]["source"] == "stack"
    quiet = dataclasses.replace(sc, record=False)
    with pytest.raises(LaunchError, match="--view-source recorder"):
        ViewOptions("web", source="recorder").params(quiet)


def test_no_view_starts_no_viewer() -> None:
    assert "viewer" not in ViewOptions(None).params(load("paper"))


def test_view_rate_goes_to_the_viewer_and_is_checked() -> None:
    sc = load("paper")
    assert ViewOptions("web", rate_hz=10.0).params(sc)["viewer"]["display_rate_hz"] == 10.0
    for bad in (0.0, 31.0):
        with pytest.raises(LaunchError, match="--view-rate"):
            ViewOptions("web", rate_hz=bad).check_ports()
