"""rfgraph.blas: a solve's BLAS threads are pinned, and a user's choice is kept."""

from __future__ import annotations

import sys

import numpy as np  # noqa: F401  (loads the BLAS library threadpoolctl inspects)
import pytest
from threadpoolctl import threadpool_info

from rfgraph.blas import THREAD_ENV_VARS, blas_threads, user_chose_threads


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]


@pytest.fixture
def no_thread_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in THREAD_ENV_VARS:
        monkeypatch.delenv(name, raising=False)


def test_pins_one_thread_and_restores(no_thread_env: None) -> None:
    before = _blas_threads()
    if not before:
        pytest.skip("no BLAS pool that threadpoolctl can see")
    with blas_threads():
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_user_setting_is_kept(no_thread_env: None, monkeypatch: pytest.MonkeyPatch) -> None:
    before = _blas_threads()
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert user_chose_threads()
    with blas_threads():
        assert _blas_threads() == before


def test_empty_variable_is_no_choice(no_thread_env: None, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "")
    assert not user_chose_threads()


def test_smooth_and_replay_run_on_one_thread(
    no_thread_env: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The estimators' entry points pin BLAS themselves (benchmarks and scripts call them
    directly, not through solve_log)."""
    if not _blas_threads():
        pytest.skip("no BLAS pool that threadpoolctl can see")
    from rfgraph.datasets import preset, simulate
    from rfgraph.estimation import batch
    from rfgraph.estimation.online import replay

    records = simulate(preset("default", duration=8.0, seed=2)).records
    seen: list[list[int]] = []
    batch.smooth(records, final_graph=lambda st: seen.append(_blas_threads()))
    replay_module = sys.modules[
        "rfgraph.estimation.online.replay"
    ]  # the package's name is the function
    real = replay_module.OnlineEstimator.update

    def update(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(_blas_threads())
        return real(self, *args, **kwargs)

    monkeypatch.setattr(replay_module.OnlineEstimator, "update", update)
    replay(records)
    assert len(seen) >= 2
    assert all(threads and set(threads) == {1} for threads in seen)
