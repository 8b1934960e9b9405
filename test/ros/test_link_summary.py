"""The HIL link's rejections reach the run's summary: a real HIL stack (launcher, hil_bridge,
hw_emulator over UDP, recorder), lockstep, with the emulator flipping bits in 5 % of the
device's frames. The recorded /hil/link_health reports, the report's summary.json and the
launcher's final "rejected:" line must tell the same numbers.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from stack_util import messages, run_stack

from attitude_common import interfaces as itf
from launch_scripts.scenario import SCENARIO_DIR

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("hil")]

DURATION_S = 3.0  # sim time [s]: 301 device frames, ~15 of them corrupted


def test_hil_summary_counts_the_link_rejections(
        tmp_path: Path, domain_env_factory: Callable[[], dict[str, str]]) -> None:
    raw = yaml.safe_load((SCENARIO_DIR / "hil_udp.yaml").read_text())
    raw["hil"].setdefault("emulator", {}).update(corrupt=0.05, seed=11)
    scenario = tmp_path / "corrupt.yaml"
    scenario.write_text(yaml.safe_dump(raw))
    run = tmp_path / "run"
    proc = run_stack(domain_env_factory(), run, str(scenario), "--mode", "lockstep",
                     "--duration-s", str(DURATION_S), timeout_s=DURATION_S * 20 + 120)
    health = messages(run / "bag", itf.LINK_HEALTH.name)
    assert health, "no LinkHealth recorded"
    last = health[-1]
    causes = (last.auth_failures, last.replays, last.crc_failures, last.malformed)
    assert sum(causes) > 0, "the corrupted frames were not counted"  # P(none) ~ 2e-7
    # summary.json: the recorded totals (the counters are cumulative: the last report)
    summary = json.loads((run / "report" / "summary.json").read_text())
    link = summary["link"]
    for name in ("frames_in", "frames_out", "crc_failures", "auth_failures", "replays",
                 "malformed", "gaps"):
        assert link[name] == getattr(last, name), name
    assert summary["n_rejected_link"] == link["rejected"] == sum(causes)
    assert link["reports"] == len(health)
    assert summary["n_rejected_attitude"] == 0  # the bridge dropped them: never seen
    # the launcher's final line: the counters of one recorded report (the last it got)
    lines = [ln for ln in proc.stderr.splitlines() if "rejected: controller" in ln]
    assert lines, proc.stderr
    m = re.search(r"controller (\d+) attitude samples; link (\d+) frames \(auth (\d+), "
                  r"replay (\d+), crc (\d+), malformed (\d+)", lines[-1])
    assert m, lines[-1]
    ctrl, total, *shown = (int(x) for x in m.groups())
    assert ctrl == 0
    recorded = {(h.auth_failures, h.replays, h.crc_failures, h.malformed) for h in health}
    assert tuple(shown) in recorded and total == sum(shown)
    print(f"link: {dict(zip(('auth', 'replay', 'crc', 'malformed'), causes, strict=True))}, "
          f"{len(health)} reports; launcher: {lines[-1]}")
