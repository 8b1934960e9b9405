"""The stack engine against the core and scalar engines: the same trial, the same numbers.

A two-controller, one-trial campaign (dispersed inertia, attitude, rate, MRP noise and a
one-sample transport delay) runs through the embedded Dask cluster with the core engine;
then ``attitude-campaign rerun DIR 0 --engine stack`` flies trial 0 again as a real lockstep
run of the nodes (own processes, own DDS domain, MCAP log) for ``paper`` and
``known_inertia``. Checked: the rerun's metrics agree with the manifest's (the command's
own check, exit 0), the plant flew the J_B, σ(0), ω(0) and noise the manifest records
(read back from the parameter file the plant node was started with), and e, τ, θ̂ of every
sample in the recorded log equal the scalar loop's and the batch engine's to 1e-9.

Cost: about 20 s (two lockstep runs of 2 s at 50 Hz and a two-worker cluster).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from attitude_campaign import batch, campaign, cli, stack_engine, trial
from attitude_campaign import coordinator as runner
from attitude_campaign import manifest as mf

pytestmark = [pytest.mark.ros, pytest.mark.xdist_group("stack")]

TOL = 1e-9


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("campaign_stack")
    data = {
        "name": "stack_test", "scenario": "paper",
        "overrides": {"duration_s": 2.0, "rate_hz": 50.0, "transport_delay_samples": 1},
        "trials": 1, "seed": 5, "controllers": ["paper", "known_inertia"],
        "dispersions": {
            "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]]}},
            "plant.sigma0": {"so3_uniform": {}},
            "plant.omega0": {"normal": {"mean": 0.0, "std": 0.02}, "size": 3},
            "plant.noise_std": {"uniform": [1e-5, 1e-4]},
        },
    }
    path = tmp / "c.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    out = tmp / "results"
    summary = runner.run_campaign(campaign.load(path), out, engine="core", workers=2,
                                  progress=False)
    assert summary.counts == {"ok": 2, "diverged": 0, "failed": 0}
    return out


@pytest.mark.parametrize("controller", ["paper", "known_inertia"])
def test_stack_rerun_equals_core_and_scalar(folder: Path, controller: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["rerun", str(folder), "0", "--controller", controller,
                     "--engine", "stack"]) == 0
    err = capsys.readouterr().err
    assert "reproduces the manifest's metrics" in err, err
    (line,) = [r for r in mf.read(folder) if r["controller"] == controller]
    run = stack_engine.run_dir_of(folder / "rerun" / "logs", 0, controller)
    # what the plant node was started with is what the manifest says it flew
    plant = yaml.safe_load((run / "params" / "plant.yaml").read_text())["plant"][
        "ros__parameters"]
    d = line["dispersions"]
    assert plant["J_B"] == d["plant.J_B"] and plant["sigma0"] == d["plant.sigma0"]
    assert plant["omega0"] == d["plant.omega0"] and plant["noise_std"] == d["plant.noise_std"]
    assert plant["noise_seed"] == d["plant.noise_seed"]
    assert plant["transport_delay_samples"] == 1

    camp, _ = runner.read_resolved(folder)
    spec = trial.make_trial(camp.base, camp.parsed, camp.seed, 0)
    stack = stack_engine.result_from_log(spec, controller, run)
    scalar = trial.run_scalar(spec, controller, record=True)
    (core,) = batch.run_batch([spec], controller, record=True)
    assert stack.status == scalar.status == core.status == "ok"
    n = len(scalar.series["t_s"])
    assert n == 101 and len(stack.series["t_s"]) == n
    for name in ("e", "tau_B", "theta_hat"):
        ref = scalar.series[name]
        assert np.abs(stack.series[name] - ref).max() <= TOL, name
        assert np.abs(core.series[name][:n] - ref).max() <= TOL, name
    if controller == "known_inertia":  # no adaptation: θ̂ stays at the true inertia
        assert np.ptp(stack.series["theta_hat"], axis=0).max() <= 1e-12
    else:
        assert np.ptp(stack.series["theta_hat"], axis=0).max() > 1e-3
    assert cli.metrics_difference(json.loads(json.dumps(mf.plain(stack.metrics))),
                                  line["metrics"]) <= TOL
    assert stack.e_norm_1hz == pytest.approx(line["e_norm_1hz"], rel=TOL, abs=0)
