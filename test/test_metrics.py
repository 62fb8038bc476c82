import math

import numpy as np
import pytest

from gvdepth_core.evaluation.metrics import compute_metrics, garg_crop_mask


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


def test_sparsification_has_the_known_answer_on_a_constructed_case():
    """Errors 0..1 spread evenly (A.Rel against GT 1): removing a fraction f of the worst leaves mean (1 - f)/2,
    so the oracle's area over [0, 0.99] is 0.2525 and random removal stays at 0.5. An uncertainty that orders
    pixels as the error does has AUSE 0 and AURG 0.2475; the reversed one AURG -0.2475; a constant error 0."""
    from gvdepth_core.evaluation.metrics import sparsification

    gt = np.ones(10_000)
    pred = 1.0 + np.linspace(0.0, 1.0, 10_000)
    perfect = sparsification(pred, gt, np.linspace(0.0, 1.0, 10_000))
    assert perfect["ause"] == pytest.approx(0.0, abs=1e-12)
    assert perfect["aurg"] == pytest.approx(0.2475, abs=1e-3)
    assert perfect["random"] == pytest.approx(0.5)
    reversed_ = sparsification(pred, gt, -np.linspace(0.0, 1.0, 10_000))
    assert reversed_["aurg"] == pytest.approx(-0.2475, abs=1e-3)
    assert reversed_["ause"] == pytest.approx(0.2475 * 2, abs=2e-3)
    flat = sparsification(np.full(100, 2.0), np.ones(100), np.random.default_rng(0).random(100))
    assert flat["ause"] == pytest.approx(0.0) and flat["aurg"] == pytest.approx(0.0)
    # RMS curves take the root of the remaining mean square
    rms = sparsification(pred, gt, np.linspace(0.0, 1.0, 10_000), "rmse")
    assert rms["curve"][0] == pytest.approx(np.sqrt(np.mean(np.linspace(0, 1, 10_000) ** 2)))
    with np.errstate(invalid="ignore"):
        assert sparsification([1.0, np.nan, 2.0], [1.0, 1.0, 1.0], [0.1, 0.2, np.nan])["pixels"] == 1
    with pytest.raises(ValueError, match="metric"):
        sparsification(pred, gt, gt, "a1")


def test_gate_table_reports_the_share_kept_and_the_error_each_side():
    from gvdepth_core.evaluation.metrics import gate_table

    gt = np.ones(4)
    pred = np.array([1.1, 1.2, 2.0, 3.0])
    [row] = gate_table(pred, gt, np.array([0.05, 0.1, 0.4, 0.6]), thresholds=(0.2,))
    assert row["kept"] == 0.5
    assert row["abs_rel_kept"] == pytest.approx(0.15) and row["abs_rel_removed"] == pytest.approx(1.5)
    assert row["abs_rel_all"] == pytest.approx(0.825)


def test_binned_sparsification_matches_the_exact_curves():
    from gvdepth_core.evaluation.metrics import PixelHistogram, binned_sparsification, sparsification

    rng = np.random.default_rng(5)
    gt = rng.uniform(2, 70, 200_000)
    sigma = rng.lognormal(0.0, 1.0, gt.size)
    pred = gt + rng.normal(0, 1, gt.size) * sigma * 0.5  # errors that grow with sigma: a useful uncertainty
    pred = np.clip(pred, 0.5, 80)
    abs_rel, sq_err = np.abs(pred - gt) / gt, (pred - gt) ** 2
    by_sigma = PixelHistogram(-4, 5, 128, ("abs_rel", "sq_err"))
    by_sigma.accumulate(sigma, abs_rel=abs_rel, sq_err=sq_err)
    for metric, name, error in (("abs_rel", "abs_rel", abs_rel), ("rmse", "sq_err", sq_err)):
        oracle = PixelHistogram(-9, 6, 128, (name,))
        oracle.accumulate(error, **{name: error})
        binned, exact = binned_sparsification(by_sigma, oracle, metric), sparsification(pred, gt, sigma, metric)
        assert binned["pixels"] == exact["pixels"]
        assert binned["random"] == pytest.approx(exact["random"], rel=1e-6)
        assert np.allclose(binned["curve"], exact["curve"], rtol=2e-2)  # worst at 99% removed: 2000 pixels left
        assert np.allclose(binned["oracle"], exact["oracle"], rtol=2e-2)
        assert binned["ause"] == pytest.approx(exact["ause"], rel=1e-3)
        assert binned["aurg"] == pytest.approx(exact["aurg"], rel=1e-3)


def test_pooled_histograms_are_identical_in_any_grouping():
    from gvdepth_core.evaluation.metrics import PixelHistogram

    rng = np.random.default_rng(1)
    key, value = rng.lognormal(0, 2, 30_000), rng.random(30_000) * 10
    whole = PixelHistogram(-4, 5, 128, ("v",))
    whole.accumulate(key, v=value)
    parts = PixelHistogram(-4, 5, 128, ("v",))
    for chunk in np.array_split(np.arange(key.size), 7):
        piece = PixelHistogram(-4, 5, 128, ("v",))
        piece.accumulate(key[chunk], v=value[chunk])
        parts.add(piece)
    assert np.array_equal(whole.counts, parts.counts) and np.array_equal(whole.sums["v"], parts.sums["v"])
    assert whole.total("v") == pytest.approx(value.sum(), rel=1e-9)
    assert whole.index(np.array([0.0, 1e-9]))[[0, 1]].tolist() == [0, 0]  # underflow bin
    assert whole.index(np.array([1e9]))[0] == whole.bins - 1
