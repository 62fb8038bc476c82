import math

import numpy as np
import pytest

from gvdepth_core.metrics import compute_metrics, garg_crop_mask


def test_metrics_match_hand_computed_values():
    gt = np.array([[2.0, 4.0], [10.0, 0.0]])  # the 0 is invalid GT
    pred = np.array([[1.1, 5.0], [10.0, 3.0]])
    m = compute_metrics(pred, gt)
    # valid pairs (pred, gt): (1.1, 2), (5, 4), (10, 10)
    assert m.count == 3
    assert m.abs_rel == pytest.approx((0.45 + 0.25 + 0.0) / 3)
    assert m.sq_rel == pytest.approx((0.81 / 2 + 1 / 4 + 0) / 3)
    assert m.rmse == pytest.approx(math.sqrt((0.81 + 1 + 0) / 3))
    e = np.log([0.55, 1.25, 1.0])
    assert m.rmse_log == pytest.approx(math.sqrt(np.mean(e ** 2)))
    assert m.silog == pytest.approx(100 * math.sqrt(np.mean(e ** 2) - np.mean(e) ** 2))
    # ratios max(p/g, g/p): 1.818, 1.25, 1 -> δ<1.25: only the exact one (1.25 is not < 1.25);
    # δ<1.5625: two; δ<1.953: all three
    assert m.a1 == pytest.approx(1 / 3)
    assert m.a2 == pytest.approx(2 / 3)
    assert m.a3 == pytest.approx(1.0)


def test_range_nan_predictions_and_empty_input():
    gt = np.array([0.0005, 5.0, 90.0, np.nan])
    pred = np.array([1.0, np.nan, 90.0, 1.0])
    m = compute_metrics(pred, gt)
    assert m.count == 1  # only the 5 m pixel is in [1e-3, 80]
    assert m.abs_rel == pytest.approx(abs(80.0 - 5.0) / 5.0), "a NaN prediction counts at max depth"
    empty = compute_metrics(np.ones(3), np.zeros(3))
    assert empty.count == 0 and math.isnan(empty.abs_rel)
    with pytest.raises(ValueError, match="differ in shape"):
        compute_metrics(np.ones(3), np.ones(4))


def test_garg_crop_keeps_the_standard_window():
    mask = garg_crop_mask(375, 1242)
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1) == (153, 371)
    assert (cols.min(), cols.max() + 1) == (44, 1197)
    gt = np.full((375, 1242), 10.0)
    assert compute_metrics(gt, gt, garg_crop=True).count == mask.sum()
