"""The region aggregates of road readings (models.aggregates): one definition for the plant and the metrics."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from models.aggregates import AGGREGATES, aggregate_rows


def test_rows_are_aggregated_as_the_plant_aggregates_one_sample():
    rng = np.random.default_rng(0)
    values = rng.uniform(0, 100, (6, 5))
    values[1, [0, 3]] = np.nan  # roads without a reading that sample
    values[4] = np.nan  # a sample without any
    km = rng.uniform(0.01, 1.0, 5)
    for name, agg in AGGREGATES.items():
        rows = aggregate_rows(values, km, name)
        assert rows.shape == (6,) and np.isnan(rows[4])
        for t in (0, 1, 2):
            ok = np.isfinite(values[t])
            assert_allclose(rows[t], float(agg(values[t, ok], km[ok])))  # the plant's call: valid roads only
    assert_allclose(aggregate_rows(values, km, "mean")[0], values[0].mean())
    assert_allclose(aggregate_rows(values, km, "length_weighted")[1],
                    np.sum(values[1, [1, 2, 4]] * km[[1, 2, 4]]) / km[[1, 2, 4]].sum())


def test_a_connector_weighs_by_its_lane_km_not_as_one_road():
    """One car queued on a 1 m connector: 1,000 veh/km in the plain mean's count, almost nothing per lane-km."""
    values = np.array([[1000.0, 10.0, 10.0]])
    km = np.array([0.001, 0.2, 0.2])
    assert_allclose(aggregate_rows(values, km, "mean"), [340.0])
    assert_allclose(aggregate_rows(values, km, "length_weighted"), [(1.0 + 2.0 + 2.0) / 0.401])


@pytest.mark.parametrize("call, match", [
    (lambda: aggregate_rows(np.ones((2, 3)), None, "median"), "unknown aggregate 'median'"),
    (lambda: aggregate_rows(np.ones(3), None, "mean"), r"values must be \(T, n\) road readings, got shape \(3,\)"),
    (lambda: aggregate_rows(np.ones((2, 3)), None, "length_weighted"), "needs each road's lane-km"),
    (lambda: aggregate_rows(np.ones((2, 3)), np.ones(2), "length_weighted"), r"one entry per road \(3\)"),
])
def test_bad_input_is_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()
