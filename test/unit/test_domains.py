"""attitude_common.domains: the DDS domains runs, tests and engines hold on one host.

Pure file locks (no DDS): each test moves the lock folder into its own tmp_path
(``ATTITUDE_STACK_DOMAIN_LOCKS``), so it never sees the domains of runs on this machine.
Locks are taken again from a child process where "another process" matters (flock locks
of one process's different open files exclude each other too, so in-process is real).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from attitude_common import domains


@pytest.fixture(autouse=True)
def private_locks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "locks"
    monkeypatch.setenv(domains.LOCK_DIR_VARIABLE, str(folder))
    return folder


def test_auto_leases_never_share_a_domain() -> None:
    leases = [domains.lease_run_domain(None) for _ in range(20)]
    ids = [lease.domain_id for lease in leases]
    assert len(set(ids)) == len(ids)
    assert all(lease.auto for lease in leases)
    assert 0 not in ids and all(i in domains.AUTO_DOMAIN_IDS for i in ids)
    for lease in leases:
        lease.release()


def test_a_given_domain_flown_by_another_run_is_refused_naming_it(tmp_path: Path) -> None:
    with domains.lease_run_domain(7) as first:
        first.describe(tmp_path / "runs" / "first")
        with pytest.raises(domains.DomainBusyError,
                           match=r"ROS_DOMAIN_ID 7 is in use by another run on this host "
                                 r"\(pid \d+, run .*first\).*--domain-id"):
            domains.lease_run_domain(7)
        other = domains.lease_run_domain(8)  # another domain is fine
        other.release()
    domains.lease_run_domain(7).release()  # freed with the first run


def test_auto_runs_avoid_given_and_reserved_domains() -> None:
    given = domains.lease_run_domain(domains.AUTO_DOMAIN_IDS[0])
    reserved, handle = domains.reserve_domain()
    taken = [domains.lease_run_domain(None) for _ in range(5)]
    ids = {t.domain_id for t in taken}
    assert given.domain_id not in ids and reserved not in ids
    for t in taken:
        t.release()
    handle.close()
    given.release()


def test_a_run_on_a_reserved_domain_starts_and_blocks_a_second_run() -> None:
    """What tests and the campaign's stack engine do: reserve a domain, hand it to a run
    (ROS_DOMAIN_ID); that run flies, a second run on it is refused."""
    domain, handle = domains.reserve_domain()
    try:
        run = domains.lease_run_domain(domain)
        assert run.domain_id == domain and not run.auto
        with pytest.raises(domains.DomainBusyError, match=f"ROS_DOMAIN_ID {domain} "):
            domains.lease_run_domain(domain)
        run.release()
        # no one reserves a domain a run flies on
        with domains.lease_run_domain(domain):
            others = [domains.reserve_domain() for _ in range(3)]
            assert domain not in [d for d, _h in others]
            for _d, h in others:
                h.close()
    finally:
        handle.close()


def test_a_dead_process_frees_its_domain(private_locks: Path) -> None:
    """A run that dies (here: a child that holds a lease and exits without releasing it)
    leaves its domain free; while it lives, the domain is refused."""
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from attitude_common import domains\n"
         "lease = domains.lease_run_domain(11)\n"
         "print('held', flush=True)\n"
         "sys.stdin.readline()\n"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env={**__import__("os").environ, domains.LOCK_DIR_VARIABLE: str(private_locks)})
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        with pytest.raises(domains.DomainBusyError):
            domains.lease_run_domain(11)
    finally:
        child.kill()
        child.wait()
    domains.lease_run_domain(11).release()


def test_a_process_that_inherits_the_lease_holds_the_domain_after_its_parent_let_go(
        ) -> None:
    """A run's nodes inherit its locks (``DomainLease.fds``): a launcher killed mid-run
    frees the domain only once its last node has ended."""
    lease = domains.lease_run_domain(None)
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                             stdin=subprocess.PIPE, pass_fds=lease.fds)
    try:
        lease.release()                       # the launcher is gone
        with pytest.raises(domains.DomainBusyError):
            domains.lease_run_domain(lease.domain_id)
    finally:
        assert child.stdin is not None
        child.stdin.close()                   # the last node ends
        child.wait(10)
    with domains.lease_run_domain(lease.domain_id) as again:
        assert again.domain_id == lease.domain_id


def test_run_discovery_round_trip_and_join(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    env = {"ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_STATIC_PEERS": ""}
    domains.write_run_discovery(run_dir, env, "domain_id: test", "run")
    got = domains.read_run_discovery(run_dir)
    assert (got.run_id, got.domain_id, got.env) == ("run", 42, env)
    target = {"ROS_DOMAIN_ID": "3", "ROS_STATIC_PEERS": "10.0.0.9", "OTHER": "x"}
    domains.join_run(run_dir, target)
    assert target == {"ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                      "OTHER": "x"}
    with pytest.raises(domains.RunDiscoveryError, match=r"discovery\.yaml"):
        domains.read_run_discovery(tmp_path)


def test_join_arguments_flags_over_the_run_folder(tmp_path: Path) -> None:
    import argparse

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    domains.write_run_discovery(run_dir, {"ROS_DOMAIN_ID": "42",
                                          "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "", "run")
    p = argparse.ArgumentParser()
    domains.add_join_arguments(p)
    env: dict[str, str] = {}
    domains.join_from_args(p.parse_args(["--run", str(run_dir)]), env)
    assert env["ROS_DOMAIN_ID"] == "42" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    env = {}
    domains.join_from_args(p.parse_args(["--run", str(run_dir), "--domain-id", "5",
                                         "--discovery-range", "localhost"]), env)
    assert env["ROS_DOMAIN_ID"] == "5" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    with pytest.raises(domains.JoinArgumentError, match=r"^--domain-id: 300"):
        domains.join_from_args(p.parse_args(["--domain-id", "300"]), {})
    with pytest.raises(domains.JoinArgumentError, match=r"^--run: "):
        domains.join_from_args(p.parse_args(["--run", str(tmp_path / "nothing")]), {})
