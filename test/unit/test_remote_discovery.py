"""Discovery settings and the remote-node checks (launch_scripts.config) and the ``node``
command of launch_scripts.remote (no ROS; ~1 s).

The DDS behaviour behind the rules (what Fast DDS does with each setting across two hosts)
is exercised by test/ros/test_multi_host.py."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from launch_scripts import config, remote
from launch_scripts.scenario import ScenarioError, load


def test_precedence_command_line_scenario_environment_default() -> None:
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "subnet", "ROS_STATIC_PEERS": "10.0.0.9",
           "ROS_DOMAIN_ID": "17"}
    d = config.resolve_discovery({"static_peers": ("10.0.0.2",)}, {"domain_id": 5}, env)
    assert (d.range, d.static_peers, d.domain_id) == ("SUBNET", ("10.0.0.2",), 5)
    assert d.source == "range: environment, static_peers: command line, domain_id: scenario"
    default = config.resolve_discovery(environ={})
    assert (default.range, default.static_peers, default.domain_id) == ("LOCALHOST", (), 0)
    assert default.env() == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                             "ROS_DOMAIN_ID": "0", "ROS_STATIC_PEERS": ""}
    assert "finds nodes on this machine only" in default.describe()


@pytest.mark.parametrize(("section", "key"), [
    ({"range": "LAN"}, "discovery.range"),
    ({"domain_id": 233}, "discovery.domain_id"),
    ({"domain_id": True}, "discovery.domain_id"),
    ({"static_peers": ["10.0.0.1", "bad host!"]}, "discovery.static_peers"),
    ({"static_peers": 7}, "discovery.static_peers"),
    ({"peers": ["10.0.0.1"]}, "discovery.peers"),
    ({"range": "OFF", "static_peers": ["10.0.0.1"]}, "discovery.static_peers"),
])
def test_bad_discovery_section_names_the_key(section: dict, key: str) -> None:
    with pytest.raises(ScenarioError, match=rf"^{key}: "):
        config.discovery_section(section)


def test_bad_environment_names_the_variable() -> None:
    with pytest.raises(ScenarioError, match=r"^ROS_DOMAIN_ID: 'x'"):
        config.resolve_discovery(environ={"ROS_DOMAIN_ID": "x"})
    with pytest.raises(ScenarioError, match=r"^environment ROS_\*\.range"):
        config.resolve_discovery(environ={"ROS_AUTOMATIC_DISCOVERY_RANGE": "EVERYWHERE"})
    peers = config.resolve_discovery(environ={"ROS_STATIC_PEERS": "10.0.0.1;host-b.lan;"})
    assert peers.static_peers == ("10.0.0.1", "host-b.lan")


def test_scenario_discovery_section(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("discovery: {range: subnet, static_peers: [192.168.7.20], domain_id: 12}\n")
    sc = load(path)
    assert sc.discovery == {"range": "SUBNET", "static_peers": ("192.168.7.20",),
                            "domain_id": 12}
    assert sc.as_dict()["discovery"]["static_peers"] == ["192.168.7.20"]
    path.write_text("discovery: {rnge: subnet}\n")
    with pytest.raises(ScenarioError, match=r"^discovery\.rnge: unknown setting"):
        load(path)


def test_remote_nodes_and_the_printed_command() -> None:
    sc = load("paper", {"duration_s": 2.0})
    with pytest.raises(ScenarioError, match=r"^--remote: 'plant' cannot run on another host"):
        config.check_remote_nodes(sc, ["controller", "plant"])
    assert config.check_remote_nodes(sc, ["controller", "reference", "controller"]) == [
        "controller", "reference"]
    d = config.Discovery(range="LOCALHOST", static_peers=("127.0.0.1",), domain_id=9)
    cmd = shlex.split(remote.node_command("controller", sc, "paper", {"duration_s": 2.0},
                                          "run-7", d))
    assert cmd == ["attitude-stack", "node", "controller", "paper", "--run-id", "run-7",
                   "--duration-s", "2", "--domain-id", "9", "--discovery-range", "LOCALHOST",
                   "--static-peers", "127.0.0.1"]  # this host's address towards the peer


def test_params_digest_tells_resolved_parameters_apart() -> None:
    a, b = load("paper", {"duration_s": 2.0}), load("paper", {"duration_s": 3.0})
    assert config.params_digest(a, "controller") == config.params_digest(b, "controller")
    assert config.params_digest(a, "reference") != config.params_digest(b, "reference")


def test_node_refuses_a_bad_scenario_before_any_process(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller: {k_s: -1.0}\n")
    out = tmp_path / "node"
    assert remote.main(["node", "controller", str(bad), "--out", str(out)]) == \
        remote.EXIT_REFUSED
    assert "controller.k_s" in capsys.readouterr().err
    assert not out.exists()
    assert remote.main(["node", "plant", "paper", "--out", str(out)]) == remote.EXIT_REFUSED
    assert "NODE: 'plant' cannot run on another host" in capsys.readouterr().err
    assert remote.main(["node", "controller", "paper", "--run-id", "a b",
                        "--out", str(out)]) == remote.EXIT_REFUSED
    assert "--run-id" in capsys.readouterr().err
