"""Campaigns on real Dask clusters: worker death, TLS, Ctrl-C and resume, loopback only.

Everything is real: a ``dask scheduler`` and two ``dask worker`` processes on localhost
speaking TLS (the ``--scheduler`` path; run as ``python -m distributed.cli.dask_...`` from
the repository, which is how an uninstalled checkout gets the package onto a worker),
``attitude-campaign`` as its own process, a CA and certificates this test makes with the
``openssl`` CLI, SIGKILL and SIGINT sent to one process id each (SIGSTOP / SIGCONT pause
workers so that the run is still going when the kill or the interrupt comes, however fast
the machine). The records are checked against the same trials flown in this process
(``worker.run_trials``): a trial's record does not depend on the worker that flew it, on a
worker dying, or on an interruption and a resume.

Cost (2 cores, core engine, 2 s trials): about 45 s in all on a quiet machine (the loopback
check ~2 s, the TLS cluster ~20 s, Ctrl-C and resume ~20 s: process starts and imports).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest
import yaml

from attitude_campaign import campaign
from attitude_campaign import coordinator as runner
from attitude_campaign import manifest as mf
from attitude_campaign import worker as campaign_worker

pytestmark = [pytest.mark.xdist_group("campaign_cluster")]

REPO = Path(__file__).resolve().parents[2]
VOLATILE = ("wall_s", "worker")  # the only fields that may differ between runs


def campaign_file(tmp: Path, trials: int, duration_s: float = 2.0,
                  controllers: tuple[str, ...] = ("paper",)) -> Path:
    data = {
        "name": "cluster_test", "scenario": "paper",
        "overrides": {"duration_s": duration_s, "rate_hz": 50.0}, "trials": trials,
        "seed": 11, "controllers": list(controllers),
        "dispersions": {
            "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]]}},
            "plant.sigma0": {"uniform": [-0.3, 0.3], "size": 3},
            "plant.omega0": {"normal": {"mean": 0.0, "std": 0.01}, "size": 3},
        },
    }
    path = tmp / "campaign.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "attitude_campaign.cli", *args]


class Procs:
    """Processes this test started; each stopped by its own pid at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        log.close()
        self.procs.append(p)
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)  # one the test paused
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop()


def wait_for(what: str, cond: Any, timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (v := cond()):
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def scheduler(procs: Procs, tls: list[str] | None = None) -> str:
    sfile = procs.tmp / "scheduler.json"
    procs.start("scheduler", [sys.executable, "-m", "distributed.cli.dask_scheduler",
                              "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sfile),
                              *(["--protocol", "tls", *tls] if tls else [])])
    wait_for("the scheduler file", sfile.is_file)
    return str(wait_for("the scheduler address",
                        lambda: json.loads(sfile.read_text() or "{}").get("address")))


def worker(procs: Procs, name: str, address: str,
           tls: list[str] | None = None) -> subprocess.Popen[bytes]:
    return procs.start(name, [sys.executable, "-m", "distributed.cli.dask_worker", address,
                              "--nthreads", "1", "--no-nanny", "--name", name,
                              "--host", "127.0.0.1", "--no-dashboard", *(tls or [])])


def n_workers(address: str, security: Any = None) -> int:
    from distributed import Client

    with Client(address, security=security, timeout=30) as c:
        return len(c.scheduler_info()["workers"])


def comparable(recs: list[dict[str, Any]]) -> dict[tuple[int, str], dict[str, Any]]:
    return {(r["index"], r["controller"]): {k: v for k, v in r.items() if k not in VOLATILE}
            for r in recs}


def in_process(camp_path: Path, keys: list[tuple[int, str]]) -> dict[tuple[int, str], Any]:
    """The same trials flown here, each alone (as ``--batch-size 1`` sends them: the batch
    engine's last bits depend on which trials share a batch), through the manifest's JSON."""
    camp = campaign.load(camp_path)
    return comparable([json.loads(mf.line_of(r)) for i, c in keys
                       for r in campaign_worker.run_trials(camp, c, [i])])


def lines(folder: Path) -> list[dict[str, Any]]:
    path = folder / mf.MANIFEST
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_bytes().split(b"\n")[:-1]]


def make_certs(d: Path) -> dict[str, Path]:
    """A CA and one certificate (SAN 127.0.0.1) it signed, with the ``openssl`` CLI."""
    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
        "ca.pem", "-days", "2", "-subj", "/CN=campaign-test-ca")
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr",
        "-subj", "/CN=127.0.0.1")
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth,"
                               "clientAuth\n")
    ssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "node.pem", "-days", "2", "-extfile", "san.ext")
    return {"ca": d / "ca.pem", "cert": d / "node.pem", "key": d / "node.key"}


def test_tls_cluster_killed_worker_every_trial_exactly_once(tmp_path: Path,
                                                            procs: Procs) -> None:
    from distributed import Client
    from distributed.security import Security

    certs = make_certs(tmp_path)
    tls = ["--tls-ca-file", str(certs["ca"]), "--tls-cert", str(certs["cert"]), "--tls-key",
           str(certs["key"])]
    address = scheduler(procs, tls)
    assert address.startswith("tls://127.0.0.1:")
    w1 = worker(procs, "w1", address, tls)
    w2 = worker(procs, "w2", address, tls)
    sec = Security(tls_ca_file=str(certs["ca"]), tls_client_cert=str(certs["cert"]),
                   tls_client_key=str(certs["key"]), require_encryption=True)
    n = 24
    camp = campaign_file(tmp_path, n)
    # without TLS the scheduler is out of reach, and the command says what it needs
    with pytest.raises((OSError, TimeoutError)):
        Client(address.replace("tls://", "tcp://"), timeout=2)
    no_cert = subprocess.run(cli("run", str(camp), "--out", str(tmp_path / "x"), "--scheduler",
                                 address, "--quiet"), cwd=REPO, capture_output=True, text=True,
                             timeout=60, check=False)
    assert no_cert.returncode == 2 and "--tls-ca" in no_cert.stderr   # usage
    assert not (tmp_path / "x").exists()
    wait_for("two workers", lambda: n_workers(address, sec) == 2)
    # w2 paused: the batches the scheduler hands it wait, so the run cannot end before w1
    # is killed however fast the machine is
    w2.send_signal(signal.SIGSTOP)
    out = tmp_path / "results"
    run = procs.start("campaign", cli(
        "run", str(camp), "--out", str(out), "--scheduler", address, "--tls-ca",
        str(certs["ca"]), "--tls-cert", str(certs["cert"]), "--tls-key", str(certs["key"]),
        "--batch-size", "1", "--no-report"))
    # w1 has flown some trials and holds more: kill it in the middle of the run
    wait_for("w1's first results", lambda: sum(r["worker"] == "w1" for r in lines(out)) >= 2)
    w1.send_signal(signal.SIGKILL)
    w1.wait(10)
    assert len(lines(out)) < n, "the run ended before the worker was killed"
    w2.send_signal(signal.SIGCONT)
    assert run.wait(120) == 0, procs.log("campaign")
    recs = lines(out)
    keys = [(r["index"], r["controller"]) for r in recs]
    assert len(keys) == len(set(keys)) == n  # complete, each key once
    assert {r["status"] for r in recs} == {"ok"}
    assert {r["worker"] for r in recs} == {"w1", "w2"}
    assert comparable(recs) == in_process(camp, keys)
    rows = (out / mf.CSV_NAME).read_text().splitlines()
    assert len(rows) == n + 1


def test_embedded_cluster_listens_on_loopback_only() -> None:
    with runner.cluster_client(2, None) as (client, n):
        assert n == 2
        pids = {os.getpid(), *client.run(os.getpid).values()}
        assert len(pids) == 3  # this process (scheduler, nannies) and two worker processes
        assert [w["nthreads"] for w in client.scheduler_info()["workers"].values()] == [1, 1]
        listening = [c.laddr for pid in pids for c in psutil.Process(pid).net_connections("inet")
                     if c.status == psutil.CONN_LISTEN]
    assert listening and {a.ip for a in listening} == {"127.0.0.1"}, listening


def test_ctrl_c_then_resume_flies_only_what_is_missing(tmp_path: Path, procs: Procs) -> None:
    n = 20
    camp = campaign_file(tmp_path, n // 2, controllers=("paper", "known_inertia"))
    out = tmp_path / "results"
    run = procs.start("campaign", cli("run", str(camp), "--out", str(out), "--workers", "2",
                                      "--batch-size", "1", "--no-report"))
    wait_for("the first results", lambda: len(lines(out)) >= 2)
    # both workers paused: no trial ends between here and Ctrl-C, however fast the machine
    workers = [c for c in psutil.Process(run.pid).children(recursive=True)
               if "spawn_main" in " ".join(c.cmdline())]
    assert len(workers) == 2
    for w in workers:
        w.send_signal(signal.SIGSTOP)
    assert len(lines(out)) < n, "the run ended before Ctrl-C"
    run.send_signal(signal.SIGINT)
    for w in workers:
        w.send_signal(signal.SIGCONT)
    assert run.wait(60) == 130, procs.log("campaign")
    log = procs.log("campaign")
    assert "resume" in log
    for shown in ("done=", "failed=", "diverged=", "<"):  # counts and elapsed<ETA
        assert shown in log, (shown, log[-2000:])
    assert "trial/s" in log or "s/trial" in log, log[-2000:]  # the rate, either way up
    before = lines(out)  # every line complete (json.loads of each), each key once
    keys_before = {(r["index"], r["controller"]) for r in before}
    assert len(keys_before) == len(before) < n
    res = subprocess.run(cli("resume", str(out), "--workers", "2", "--batch-size", "1",
                             "--quiet"), cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert f"{n - len(before)} of {n - len(before)} (trial, controller) written" in res.stderr
    after = lines(out)
    assert after[:len(before)] == before  # resume appends, never rewrites
    keys = [(r["index"], r["controller"]) for r in after]
    assert len(keys) == len(set(keys)) == n
    assert comparable(after) == in_process(camp, keys)  # as if never interrupted
    assert (out / "report" / "summary.json").is_file()
    assert (out / "report" / "envelopes.png").stat().st_size > 1000
