"""rfgraph.blas: a solve's BLAS threads are pinned, and a user's choice is kept."""

from __future__ import annotations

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
