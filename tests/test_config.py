"""Parameters from plain dicts (the CLI's TOML): nesting, defaults, one-line errors."""

from __future__ import annotations

import pytest

from rfgraph.config import RobustParams, SmootherParams, params_from_dict
from rfgraph.errors import ConfigError


def test_nested_tables_override_only_what_they_name():
    p = params_from_dict(SmootherParams, {"robust": {"kernel": "cauchy"}, "covariances": False})
    assert p.robust.kernel == "cauchy" and p.covariances is False
    assert p.robust.gate_sigmas == RobustParams().gate_sigmas
    assert p.solver == SmootherParams().solver


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"solver": {"max_iteration": 3}}, "unknown key 'max_iteration'"),
        ({"covariances": 1}, "expected bool"),
        ({"robust": {"gate_sigmas": "five"}}, "expected float"),
        ({"robust": {"kernel": "welsch"}}, "robust kernel must be"),
        ({"robust": {"kernel": 3}}, r"params.toml.robust.kernel: expected str, got 3"),
        ({"robust": {"kernel_k": -1.0}}, "kernel_k must be positive"),
        ({"robust": "huber"}, "expected a table"),
    ],
)
def test_bad_values_are_one_line_config_errors(data, message):
    with pytest.raises(ConfigError, match=message) as err:
        params_from_dict(SmootherParams, data, where="params.toml")
    assert "\n" not in str(err.value)


def test_online_settings_come_from_the_same_file():
    p = params_from_dict(SmootherParams, {"online": {"lag_s": 60.0, "marginalise_every_s": 5.0}})
    assert p.online.lag_s == 60.0 and p.online.marginalise_every_s == 5.0
    with pytest.raises(ConfigError, match="marginalise_every_s"):
        params_from_dict(SmootherParams, {"online": {"lag_s": 10.0, "marginalise_every_s": 20.0}})


@pytest.mark.parametrize(
    "online, message",
    [
        ({"factorization": "LU"}, "factorization"),
        ({"max_insert_wait_s": -1.0}, "max_insert_wait_s"),
        ({"max_insert_wait_s": float("nan")}, "max_insert_wait_s"),
    ],
)
def test_bad_isam2_settings_are_one_line_errors(online, message):
    with pytest.raises(ConfigError, match=message) as err:
        params_from_dict(SmootherParams, {"online": online})
    assert "\n" not in str(err.value)
