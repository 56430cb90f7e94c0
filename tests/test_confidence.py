"""The placement confidence's logistic model: fitted as it should be, and probabilities in (0, 1)."""

from __future__ import annotations

import numpy as np

from msotool.merging.confidence import COEFFICIENTS, FEATURES, calibrated, fit


def test_fit_recovers_the_logistic_model_that_made_the_labels() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 2))
    true = (0.5, 2.0, -1.5)
    p = 1.0 / (1.0 + np.exp(-(true[0] + x @ np.array(true[1:]))))
    y = (rng.random(4000) < p).astype(np.float64)
    coef = fit(x, y, ridge=1e-6)
    assert np.allclose(coef, true, atol=0.2), coef
    # and its probabilities are calibrated: in a bin of predictions, that share is good
    pred = np.array([calibrated(tuple(row), coef) for row in x])
    sel = (pred > 0.6) & (pred < 0.8)
    assert abs(y[sel].mean() - pred[sel].mean()) < 0.05


def test_the_ridge_keeps_separable_labels_from_certainty() -> None:
    x = np.array([[0.0], [0.1], [0.2], [0.8], [0.9], [1.0]])
    y = np.array([0, 0, 0, 1, 1, 1], dtype=np.float64)
    coef = fit(x, y)
    probs = [calibrated((v,), coef) for v in x[:, 0]]
    assert all(0.02 < q < 0.98 for q in probs), probs
    assert probs == sorted(probs)  # still ordered by the feature


def test_the_stored_model_has_one_coefficient_per_feature_and_an_intercept() -> None:
    assert len(COEFFICIENTS) == len(FEATURES) + 1
    q = calibrated((0.95, 0.8, 0.1, 0.02, 0.2, 3.5))
    assert 0.0 < q < 1.0


def test_a_feature_that_varies_on_one_robot_only_gets_no_weight() -> None:
    # the one robot with a non-zero second feature is also the one bad robot: a weight fitted there is
    # that robot, and would doubt any later placement with that feature non-zero
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(size=30), np.zeros(30)])
    y = (x[:, 0] + 0.3 * rng.normal(size=30) > 0).astype(np.float64)
    x[0, 1], y[0] = 0.2, 0.0
    coef = fit(x, y)
    assert coef[2] == 0.0
    assert coef == (*fit(x[:, :1], y), 0.0)
    x[1, 1], x[2, 1] = 0.3, 0.1  # on three robots it is fitted
    assert fit(x, y)[2] != 0.0
