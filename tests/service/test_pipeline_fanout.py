"""POST /pipelines with seeds × rig instances: one reproduce per combination in a worker, aggregated with CIs."""

from __future__ import annotations

import httpx
import pytest

from .conftest import Server, wait_job
from .test_api import _problem


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"seeds": []}, "seeds"),
        ({"seeds": [1, 1]}, "seeds"),
        ({"seeds": [-1]}, "seeds"),
        ({"instance_seeds": [3, 3]}, "instance_seeds"),
        ({"seeds": [0, 1], "hardware": {"transport": {"kind": "udp", "port": 47800}}}, "seeds"),
        ({"instance_seeds": [3], "rig": {"instance_seed": 7}}, "instance_seeds"),
    ],
)
def test_bad_fanouts_are_422_naming_the_field(api: httpx.Client, body: dict, field: str) -> None:
    before = api.get("/pipelines").json()["total"]
    _problem(api.post("/pipelines", json={"preset": "smoke", **body}), 422, field)
    assert api.get("/pipelines").json()["total"] == before  # nothing was created


def test_a_pipeline_fans_out_over_seeds_and_instances(server: Server, api: httpx.Client) -> None:
    body = {"preset": "smoke", "seeds": [0], "instance_seeds": [None, 3], "name": "fan-out"}
    r = api.post("/pipelines", json=body)
    assert r.status_code == 202, r.text
    rec = r.json()
    assert rec["params"]["seeds"] == [0] and rec["params"]["instance_seeds"] == [None, 3]
    job = wait_job(api, rec["job_id"], timeout=400)
    assert job["status"] == "succeeded", job
    rec = api.get(f"/pipelines/{rec['id']}").json()
    assert rec["metrics"]["combinations"] == 2
    # two combinations: too few for an interval (core.experiments.stats)
    assert rec["metrics"]["improvement.itae.ci95"] == [None, None]
    assert isinstance(rec["metrics"]["improvement.itae"], float)
    agg = api.get(f"/pipelines/{rec['id']}/artifacts/aggregate.json").json()
    assert [c["dir"] for c in agg["combinations"]] == ["seed-0_instance-default", "seed-0_instance-3"]
    per_run = [c["experiments"]["rig_combined"]["itae"] for c in agg["combinations"]]
    assert agg["experiments"]["rig_combined"]["itae"]["mean"] == pytest.approx(sum(per_run) / 2)
    assert per_run[0] != per_run[1]  # another robot, another result
    # every combination's experiments are child records, tagged with their combination
    for combo in ("seed-0_instance-default", "seed-0_instance-3"):
        kids = api.get("/experiments", params={"tag": combo, "limit": 100}).json()["items"]
        assert {"rig_surrogate", "rig_combined"} <= {k["name"] for k in kids}
        assert all(k["pipeline_id"] == rec["id"] for k in kids)
