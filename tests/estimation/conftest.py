"""Every estimator test runs over both paths, batch and online, unless it says otherwise."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["batch", "online"])
def method(request) -> str:
    return request.param
