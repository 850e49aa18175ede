"""The same sweep on local worker processes and on a Dask LocalCluster gives the same table as
in this process (real processes, real cluster; small: a few seconds of start-up)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from twin.sweep.driver import run_sweep
from twin.sweep.runner import SweepConfig
from twin.sweep.spec import Case, build_cases, parse_range
from twin.sweep.table import read_table

CONFIG = SweepConfig("mass-release-2")


def _cases() -> list[Case]:
    return build_cases([parse_range("mass_kg=10:16:4"), parse_range("damping_scale=1,2"),
                        parse_range("duration_s=0.6")])


@pytest.fixture(scope="module")
def here(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("exec") / "here.parquet"
    run_sweep(CONFIG, _cases(), out, chunk_size=3)
    return read_table(out)


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_local_processes_give_the_same_table(tmp_path: Path, here: dict[str, Any]) -> None:
    out = tmp_path / "local.parquet"
    run_sweep(CONFIG, _cases(), out, workers=2, chunk_size=3)
    _same(read_table(out), here)
    assert here["clunk"].tolist().count(1.0) > 0  # the table has clunk and no-clunk cases
    assert here["clunk"].tolist().count(0.0) > 0


def test_a_dask_cluster_gives_the_same_table(tmp_path: Path, here: dict[str, Any]) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask.parquet"
        run_sweep(CONFIG, _cases(), out, dask=cluster.scheduler_address, chunk_size=3)
    _same(read_table(out), here)
