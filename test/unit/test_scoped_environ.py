"""``ros_util.scoped_environ``: how the launcher's and the remote supervisor's rclpy contexts
join a run's discovery without changing the process's environment. <1 s."""

from __future__ import annotations

import os

import pytest

from attitude_common.ros_util import scoped_environ


def test_the_variables_hold_for_the_block_only_and_empty_unsets(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    monkeypatch.setenv("ROS_STATIC_PEERS", "10.0.0.2")
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    with scoped_environ({"ROS_DOMAIN_ID": "42", "ROS_STATIC_PEERS": "",
                         "FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"}):
        assert os.environ["ROS_DOMAIN_ID"] == "42"
        assert "ROS_STATIC_PEERS" not in os.environ
        assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/x.xml"
    assert os.environ["ROS_DOMAIN_ID"] == "7" and os.environ["ROS_STATIC_PEERS"] == "10.0.0.2"
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ


def test_a_block_that_raises_restores_them_too(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    with pytest.raises(RuntimeError), scoped_environ({"ROS_DOMAIN_ID": "9"}):
        raise RuntimeError("boom")
    assert os.environ["ROS_DOMAIN_ID"] == "7"
    with scoped_environ(None):
        assert os.environ["ROS_DOMAIN_ID"] == "7"
