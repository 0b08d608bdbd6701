"""Names sort naturally (issue 18): "run 9" before "run 10", case ignored, in the record lists' ``sort=name`` and
``order_by=attributes.name`` (the runs table's header click), over pages, against a real service and its SQLite
file; the collation itself (app.db.engine.natural_compare)."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from app.db.engine import natural_compare, natural_key
from tests.service.conftest import Server

TAG = "natural-sort-test"
#: Inserted in this (shuffled) order; their natural order is NATURAL.
NAMES = ["run 10", "Run 2", "run 1", "run 9", "run 100", "run 9b", "alpha", "run 11"]
NATURAL = ["alpha", "run 1", "Run 2", "run 9", "run 9b", "run 10", "run 11", "run 100"]


def test_the_collation_orders_digit_runs_as_numbers() -> None:
    assert sorted(NAMES, key=natural_key) == NATURAL
    assert natural_compare("run 9", "run 10") == -1
    assert natural_compare("run 10", "run 9") == 1
    assert natural_compare("run 10", "run 10") == 0
    assert natural_compare("Run 10", "run 10") != 0  # only equal strings are equal (a stable, total order)
    assert natural_compare("experiment 007", "experiment 8") == -1


@pytest.fixture(scope="module")
def named(server: Server) -> list[int]:
    from app.db.base import utcnow
    from app.db.engine import Database
    from app.db.models import Experiment

    db = Database(f"sqlite:///{server.data_dir / 'softmpc.db'}")
    ids = []
    try:
        with db.write() as s:
            for name in NAMES:
                e = Experiment(
                    name=name, status="succeeded", plant="analytical", params={}, tags=[TAG],
                    created_at=utcnow(), finished_at=utcnow(),
                )  # fmt: skip
                s.add(e)
                s.flush()
                ids.append(e.id)
    finally:
        db.dispose()
    return ids


def _names(api: httpx.Client, limit: int, **params: Any) -> list[str]:
    """All names of the tagged experiments, fetched ``limit`` at a time."""
    out: list[str] = []
    while True:
        r = api.get("/experiments", params={"tag": TAG, "limit": limit, "offset": len(out), **params})
        assert r.status_code == 200, r.text
        items = r.json()["items"]
        out += [x["name"] for x in items]
        if len(items) < limit:
            return out


def test_sort_by_name_is_natural_over_pages(api: httpx.Client, named: list[int]) -> None:
    assert _names(api, 3, sort="name") == NATURAL
    assert _names(api, 3, sort="-name") == NATURAL[::-1]


def test_order_by_the_name_attribute_is_natural(api: httpx.Client, named: list[int]) -> None:
    assert _names(api, 5, order_by="attributes.name ASC") == NATURAL
    assert _names(api, 5, order_by="attributes.name DESC") == NATURAL[::-1]
    # the filter on names still compares exactly
    r = api.get("/experiments", params={"filter": f"tags = '{TAG}' and attributes.name = 'run 9'"})
    assert [x["name"] for x in r.json()["items"]] == ["run 9"]
