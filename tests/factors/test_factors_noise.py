"""Noise models and robust kernels."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from rfgraph.errors import ConfigError, RecordError
from rfgraph.factors import (
    DEFAULT_ROBUST_K,
    altitude_factor,
    noise_model,
    peer_range_factor,
    range_factor,
    tdoa_factor,
    tdoa_pairs_factor,
)


def test_gaussian_models_have_the_given_sigmas():
    np.testing.assert_allclose(noise_model(0.5).sigmas(), [0.5])
    np.testing.assert_allclose(noise_model([0.5, 2.0]).sigmas(), [0.5, 2.0])
    assert noise_model(3.0).whiten(np.array([6.0]))[0] == pytest.approx(2.0)


@pytest.mark.parametrize("kernel", sorted(DEFAULT_ROBUST_K))
def test_robust_kernels_downweight_big_residuals_only(kernel):
    model = noise_model(2.0, kernel)
    assert isinstance(model, gtsam.noiseModel.Robust)
    k = DEFAULT_ROBUST_K[kernel]
    est = model.robust()
    assert est.weight(0.1 * k) == pytest.approx(1.0, abs=0.02)
    assert est.weight(3.0 * k) < 0.5
    # The threshold is in sigmas (of the whitened residual): a custom k moves the knee.
    loose = noise_model(2.0, kernel, 10 * k).robust()
    assert loose.weight(3.0 * k) > est.weight(3.0 * k)


def _scene():
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3), np.zeros(3)))
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([10.0, 0.0, 0.0])))
    v.insert(X(2), gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 10.0, 0.0])))
    v.insert(L(0), np.array([30.0, 40.0, 5.0]))
    return v


def _builders(robust):
    return [
        lambda m: tdoa_factor(X(0), X(1), L(0), m, 1.0, robust=robust),
        lambda m: range_factor(X(0), L(0), m, 1.0, robust=robust),
        lambda m: range_factor(X(0), L(0), m, 1.0, robust=robust, native=False),
        lambda m: peer_range_factor(X(0), X(1), m, 1.0, robust=robust),
        lambda m: altitude_factor(X(0), m, 1.0, robust=robust),
    ]


@pytest.mark.parametrize("kernel", sorted(DEFAULT_ROBUST_K))
def test_robust_factors_weigh_outliers_less(kernel):
    v = _scene()
    for plain, robust in zip(_builders(None), _builders(kernel), strict=True):
        truth = plain(0.0).unwhitenedError(v)[-1]  # model value: a measurement of it fits
        for offset, small in ((0.2, True), (20.0, False)):
            a_plain, _ = plain(truth + offset).linearize(v).jacobian()
            a_robust, _ = robust(truth + offset).linearize(v).jacobian()
            ratio = np.linalg.norm(a_robust) / np.linalg.norm(a_plain)
            if small:
                assert ratio == pytest.approx(1.0, abs=0.02)
            else:
                assert ratio < 0.7
            assert robust(truth + offset).error(v) <= plain(truth + offset).error(v) + 1e-12


def test_pairs_factor_robustifies_each_residual_on_its_own():
    v = _scene()
    pairs = [(X(0), X(1)), (X(0), X(2))]
    plain = tdoa_pairs_factor(pairs, L(0), [0.0, 0.0], 1.0)
    model = plain.unwhitenedError(v)
    measured = model + np.array([0.1, 50.0])  # the second pair is an outlier
    plain = tdoa_pairs_factor(pairs, L(0), measured, 1.0)
    robust = tdoa_pairs_factor(pairs, L(0), measured, 1.0, robust="huber")
    w_plain = plain.linearize(v).jacobian()[0]
    w_robust = robust.linearize(v).jacobian()[0]
    row_ratio = np.linalg.norm(w_robust, axis=1) / np.linalg.norm(w_plain, axis=1)
    assert row_ratio[0] == pytest.approx(1.0)
    assert row_ratio[1] < 0.3


@pytest.mark.parametrize(
    "args, error",
    [
        ((0.0,), RecordError),
        ((float("nan"),), RecordError),
        (([1.0, -1.0],), RecordError),
        (([],), RecordError),
        ((1.0, "Huber"), ConfigError),
        ((1.0, "huber", 0.0), ConfigError),
        ((1.0, "tukey", float("inf")), ConfigError),
        ((1.0, None, -1.0), ConfigError),
    ],
)
def test_bad_noise_arguments(args, error):
    with pytest.raises(error):
        noise_model(*args)
