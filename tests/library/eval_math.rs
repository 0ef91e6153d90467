//! The evaluation mathematics of SPEC §3 on tiny arrays whose answers are worked out by hand:
//! every metric, alignment in both spaces, masks, depth bounds, resizing, degenerate cases.

use aquadepth::ErrorKind;
use aquadepth::codec::Mask;
use aquadepth::depth::{Convention, DepthMap};
use aquadepth::eval::{
    Align, EvalError, EvalOptions, Evaluation, Metrics, Space, evaluate, mean, metrics,
    parse_convention,
};

fn map(w: u32, h: u32, v: &[f32]) -> DepthMap {
    DepthMap::new(w, h, v.to_vec())
}

fn row(v: &[f32]) -> DepthMap {
    map(v.len() as u32, 1, v)
}

fn opts(align: Align, convention: Convention) -> EvalOptions {
    EvalOptions {
        align,
        pred_convention: convention,
        ..EvalOptions::default()
    }
}

fn metric_none() -> EvalOptions {
    opts(Align::None, Convention::Metric)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-300) || (a - b).abs() < 1e-15
}

#[track_caller]
fn assert_close(a: f64, b: f64, rel: f64) {
    assert!(close(a, b, rel), "{a} != {b} (rel {rel})");
}

fn assert_perfect(m: &Metrics) {
    for (name, v) in aquadepth::eval::METRIC_NAMES.iter().zip(m.values()) {
        if name.starts_with("delta") {
            assert_eq!(v, 1.0, "{name}");
        } else {
            assert!(v.abs() < 1e-9, "{name} = {v}");
        }
    }
}

// --- every metric, by hand -------------------------------------------------------------------

/// g = [1, 2, 4, 1, 1], p = [2, 2, 2, 1.3, 1.8]: ratios max(g/p, p/g) = [2, 1, 2, 1.3, 1.8].
#[test]
fn every_metric_matches_the_hand_computation() {
    let g = [1.0, 2.0, 4.0, 1.0, 1.0];
    let p = [2.0, 2.0, 2.0, 1.3, 1.8];
    let m = metrics::compute(&g, &p).unwrap();
    let ln2 = 2f64.ln();
    let (l13, l18) = (1.3f64.ln(), 1.8f64.ln());

    // |g − p|/g = [1, 0, 0.5, 0.3, 0.8]
    assert_close(m.abs_rel, 2.6 / 5.0, 1e-12);
    // (g − p)²/g = [1, 0, 1, 0.09, 0.64]
    assert_close(m.sq_rel, 2.73 / 5.0, 1e-12);
    // (g − p)² = [1, 0, 4, 0.09, 0.64]
    assert_close(m.rmse, (5.73f64 / 5.0).sqrt(), 1e-12);
    // (ln g − ln p)² = [ln²2, 0, ln²2, ln²1.3, ln²1.8]
    assert_close(
        m.rmse_log,
        ((2.0 * ln2 * ln2 + l13 * l13 + l18 * l18) / 5.0).sqrt(),
        1e-12,
    );
    assert_close(
        m.log10,
        (2.0 * 2f64.log10() + 1.3f64.log10() + 1.8f64.log10()) / 5.0,
        1e-12,
    );
    // e = ln p − ln g = [ln2, 0, −ln2, ln1.3, ln1.8]
    let mean_e = (l13 + l18) / 5.0;
    let mean_e2 = (2.0 * ln2 * ln2 + l13 * l13 + l18 * l18) / 5.0;
    assert_close(m.silog, 100.0 * (mean_e2 - mean_e * mean_e).sqrt(), 1e-12);
    // < 1.25: {1}; < 1.5625: {1, 1.3}; < 1.953125: {1, 1.3, 1.8}
    assert_eq!((m.delta1, m.delta2, m.delta3), (0.2, 0.4, 0.6));
    assert_eq!(m.valid_pixels, 5);
}

#[test]
fn delta_thresholds_are_strict() {
    // Ratios exactly 1.25 and 1.5625 (exact in binary) do not count below their thresholds.
    let m = metrics::compute(&[1.0, 1.0], &[1.25, 1.5625]).unwrap();
    assert_eq!((m.delta1, m.delta2, m.delta3), (0.0, 0.5, 1.0));
}

#[test]
fn silog_ignores_a_global_scale_but_rmse_log_does_not() {
    let g = [1.0, 2.0, 3.0, 7.0];
    let p: Vec<f64> = g.iter().map(|v| 3.0 * v).collect();
    let m = metrics::compute(&g, &p).unwrap();
    assert!(m.silog.abs() < 1e-9, "silog {}", m.silog);
    assert_close(m.rmse_log, 3f64.ln(), 1e-12);
    assert_eq!(m.delta3, 0.0);
}

#[test]
fn perfect_prediction_scores_perfectly() {
    let gt = row(&[0.5, 1.0, 2.5, 10.0]);
    let e = evaluate(&gt, &gt, None, &metric_none()).unwrap();
    assert_perfect(&e.metrics);
    assert_eq!(e.metrics.valid_pixels, 4);
    assert_eq!(e.resized, None);
    assert_eq!(e.alignment.method, Align::None);
    assert_eq!((e.alignment.scale, e.alignment.shift), (1.0, 0.0));
}

#[test]
fn evaluate_uses_the_same_formulas_as_compute() {
    let e = evaluate(
        &row(&[2.0, 2.0, 2.0, 1.3, 1.8]),
        &row(&[1.0, 2.0, 4.0, 1.0, 1.0]),
        None,
        &metric_none(),
    )
    .unwrap();
    // f32 inputs: 1.3 and 1.8 are not exact, hence the looser tolerance.
    assert_close(e.metrics.abs_rel, 0.52, 1e-6);
    assert_close(e.metrics.sq_rel, 0.546, 1e-6);
    assert_eq!(e.metrics.delta1, 0.2);
}

// --- mean over images --------------------------------------------------------------------------

#[test]
fn mean_over_images_is_unweighted_and_sums_valid_pixels() {
    let a = metrics::compute(&[1.0], &[2.0]).unwrap(); // abs_rel 1
    let b = metrics::compute(&[1.0, 1.0, 1.0], &[1.0, 1.0, 1.0]).unwrap(); // abs_rel 0
    let m = mean(&[a, b]).unwrap();
    assert_eq!(m.abs_rel, 0.5);
    assert_eq!(m.delta1, 0.5);
    assert_eq!(m.rmse, 0.5);
    assert_eq!(m.valid_pixels, 4);
    assert_eq!(mean(&[]), None);
}

// --- alignment -------------------------------------------------------------------------------

fn gt_ramp() -> DepthMap {
    // 1.0 .. 8.75 metres in quarter steps: exact in f32.
    map(
        8,
        4,
        &(0..32).map(|i| 1.0 + 0.25 * i as f32).collect::<Vec<_>>(),
    )
}

#[test]
fn scale_shift_recovers_a_known_scale_and_shift_in_depth_space() {
    let gt = gt_ramp();
    // p = (g − 0.5)/4 ⇒ g = 4·p + 0.5, all values exact in f32.
    let pred = map(
        8,
        4,
        &gt.data.iter().map(|g| (g - 0.5) / 4.0).collect::<Vec<_>>(),
    );
    let e = evaluate(
        &pred,
        &gt,
        None,
        &opts(Align::ScaleShift, Convention::Metric),
    )
    .unwrap();
    assert_eq!(e.alignment.space, Space::Depth);
    assert_close(e.alignment.scale, 4.0, 1e-12);
    assert_close(e.alignment.shift, 0.5, 1e-12);
    assert_perfect(&e.metrics);
}

#[test]
fn scale_shift_recovers_a_known_scale_and_shift_in_inverse_space() {
    let gt = gt_ramp();
    // An inverse-relative map: 1/g = 0.2·p + 0.05  ⇒  p = (1/g − 0.05)/0.2, larger = nearer.
    let pred_f64: Vec<f64> = gt
        .data
        .iter()
        .map(|&g| (1.0 / f64::from(g) - 0.05) / 0.2)
        .collect();
    let pred = map(
        8,
        4,
        &pred_f64.iter().map(|&v| v as f32).collect::<Vec<_>>(),
    );
    let e = evaluate(
        &pred,
        &gt,
        None,
        &opts(Align::ScaleShift, Convention::InverseRelative),
    )
    .unwrap();
    assert_eq!(e.alignment.space, Space::Inverse);
    // f32 storage of p limits the recovery to about 1e-7.
    assert_close(e.alignment.scale, 0.2, 1e-6);
    assert_close(e.alignment.shift, 0.05, 1e-5);
    assert!(e.metrics.abs_rel < 1e-6, "{:?}", e.metrics);
    assert_eq!(e.metrics.delta1, 1.0);
    assert_eq!(e.alignment.clipped_low + e.alignment.clipped_high, 0);
}

#[test]
fn auto_is_none_for_metric_and_inverse_scale_shift_for_inverse_relative() {
    let gt = gt_ramp();
    let metric = evaluate(&gt, &gt, None, &opts(Align::Auto, Convention::Metric)).unwrap();
    assert_eq!(
        (metric.alignment.method, metric.alignment.space),
        (Align::None, Space::Depth)
    );

    let inv = map(8, 4, &gt.data.iter().map(|g| 3.0 / g).collect::<Vec<_>>());
    let e = evaluate(
        &inv,
        &gt,
        None,
        &opts(Align::Auto, Convention::InverseRelative),
    )
    .unwrap();
    assert_eq!(
        (e.alignment.method, e.alignment.space),
        (Align::ScaleShift, Space::Inverse)
    );
    assert_close(e.alignment.scale, 1.0 / 3.0, 1e-6);
    assert!(e.alignment.shift.abs() < 1e-6);
    assert!(e.metrics.abs_rel < 1e-6);
    assert_eq!(e.pred_convention, Convention::InverseRelative);
}

#[test]
fn median_alignment_in_depth_space_uses_numpy_median() {
    // Even count: median(g) = (2 + 3)/2 = 2.5; median(p) = 2 ⇒ scale 1.25.
    let e = evaluate(
        &row(&[2.0, 2.0, 2.0, 2.0]),
        &row(&[1.0, 2.0, 3.0, 4.0]),
        None,
        &opts(Align::Median, Convention::Metric),
    )
    .unwrap();
    assert_eq!(e.alignment.scale, 1.25);
    assert_eq!(e.alignment.shift, 0.0);
    // p = 2.5 everywhere: |g − p|/g = [1.5, 0.25, 1/6, 0.375]
    assert_close(
        e.metrics.abs_rel,
        (1.5 + 0.25 + 1.0 / 6.0 + 0.375) / 4.0,
        1e-12,
    );
}

#[test]
fn median_alignment_in_inverse_space_scales_then_inverts() {
    let gt = row(&[1.0, 2.0, 4.0]);
    // p = 10/g: median(1/g) = 0.5, median(p) = 5 ⇒ scale 0.1, then p ← 1/(0.1·p) = g.
    let pred = row(&[10.0, 5.0, 2.5]);
    let e = evaluate(
        &pred,
        &gt,
        None,
        &opts(Align::Median, Convention::InverseRelative),
    )
    .unwrap();
    assert_eq!(e.alignment.space, Space::Inverse);
    assert_close(e.alignment.scale, 0.1, 1e-12);
    assert_perfect(&e.metrics);
}

#[test]
fn none_on_an_inverse_relative_prediction_only_inverts() {
    let e = evaluate(
        &row(&[1.0, 0.5, 0.25]),
        &row(&[1.0, 2.0, 4.0]),
        None,
        &opts(Align::None, Convention::InverseRelative),
    )
    .unwrap();
    assert_eq!((e.alignment.scale, e.alignment.shift), (1.0, 0.0));
    assert_perfect(&e.metrics);
}

#[test]
fn a_non_positive_inverse_is_scored_at_the_far_cap_and_counted() {
    // s·p + t = p here (align none), and p = −1 at the third pixel: "beyond infinity", so it
    // is scored at the cap (the largest valid ground truth, 4 m), not at min_depth.
    let o = EvalOptions {
        min_depth: 0.5,
        ..opts(Align::None, Convention::InverseRelative)
    };
    let e = evaluate(&row(&[1.0, 0.5, -1.0]), &row(&[1.0, 2.0, 4.0]), None, &o).unwrap();
    assert_eq!((e.alignment.capped, e.alignment.clipped_low), (1, 0));
    assert_eq!(e.alignment.cap, Some(4.0));
    assert_perfect(&e.metrics);
}

// --- validity: mask, bounds, non-finite values ---------------------------------------------

#[test]
fn mask_excludes_pixels() {
    let gt = row(&[1.0, 2.0, 4.0, 8.0]);
    let pred = row(&[1.0, 2.0, 100.0, 8.0]);
    let mask = Mask {
        width: 4,
        height: 1,
        valid: vec![true, true, false, true],
    };
    let e = evaluate(&pred, &gt, Some(&mask), &metric_none()).unwrap();
    assert_eq!(e.metrics.valid_pixels, 3);
    assert_perfect(&e.metrics);
    let unmasked = evaluate(&pred, &gt, None, &metric_none()).unwrap();
    assert_close(unmasked.metrics.abs_rel, 24.0 / 4.0, 1e-12);
}

#[test]
fn mask_of_another_size_is_unprocessable() {
    let gt = map(2, 2, &[1.0; 4]);
    let mask = Mask {
        width: 4,
        height: 1,
        valid: vec![true; 4],
    };
    let err = evaluate(&gt, &gt, Some(&mask), &metric_none()).unwrap_err();
    assert!(matches!(
        err,
        EvalError::MaskSize {
            mask_w: 4,
            mask_h: 1,
            gt_w: 2,
            gt_h: 2
        }
    ));
    assert_eq!(err.kind(), ErrorKind::Unprocessable);
    assert_eq!(err.to_string(), "mask is 4×1 but the ground truth is 2×2");
}

#[test]
fn min_and_max_depth_bound_the_ground_truth_and_clip_the_prediction() {
    // gt 0 (no measurement), 1, 2, 3 (≥ max), NaN: only 1 and 2 are valid.
    let gt = row(&[0.0, 1.0, 2.0, 3.0, f32::NAN]);
    // The valid pixels' predictions, 0.1 and 50, are clipped to 0.5 and 2.5.
    let pred = row(&[7.0, 0.1, 50.0, 3.0, 1.0]);
    let o = EvalOptions {
        min_depth: 0.5,
        max_depth: 2.5,
        ..metric_none()
    };
    let e = evaluate(&pred, &gt, None, &o).unwrap();
    assert_eq!(e.metrics.valid_pixels, 2);
    assert_eq!((e.alignment.clipped_low, e.alignment.clipped_high), (1, 1));
    // |1 − 0.5|/1 = 0.5, |2 − 2.5|/2 = 0.25
    assert_close(e.metrics.abs_rel, 0.375, 1e-12);
    // gt exactly at the bound is invalid (strict inequalities).
    let o = EvalOptions {
        min_depth: 1.0,
        max_depth: 2.0,
        ..metric_none()
    };
    let err = evaluate(&pred, &gt, None, &o).unwrap_err();
    assert!(matches!(err, EvalError::NoValidPixels(_)), "{err}");
}

#[test]
fn non_finite_predictions_are_not_valid_pixels() {
    let gt = row(&[1.0, 2.0, 3.0]);
    let pred = row(&[1.0, f32::INFINITY, f32::NAN]);
    let e = evaluate(&pred, &gt, None, &metric_none()).unwrap();
    assert_eq!(e.metrics.valid_pixels, 1);
    assert_perfect(&e.metrics);
}

// --- resizing --------------------------------------------------------------------------------

#[test]
fn prediction_of_another_size_is_resized_bilinearly_and_reported() {
    // [1, 3] at half-pixel centres onto 4 pixels: x = −0.25, 0.25, 0.75, 1.25 → clamp →
    // [1, 1.5, 2.5, 3].
    let pred = row(&[1.0, 3.0]);
    let e = evaluate(&pred, &row(&[1.0, 1.5, 2.5, 3.0]), None, &metric_none()).unwrap();
    assert_perfect(&e.metrics);
    let r = e.resized.expect("resized");
    assert_eq!(
        (r.from.width, r.from.height, r.to.width, r.to.height),
        (2, 1, 4, 1)
    );

    let e = evaluate(&pred, &row(&[2.0; 4]), None, &metric_none()).unwrap();
    assert_close(e.metrics.abs_rel, (0.5 + 0.25 + 0.25 + 0.5) / 4.0, 1e-12);
}

#[test]
fn resizing_works_in_both_axes_and_downwards() {
    // 2×2 block averages: a 4×4 map halved samples at x = 0.5 between pairs.
    let big: Vec<f32> = (0..16)
        .map(|i| (i % 4 + 4 * (i / 4)) as f32 + 1.0)
        .collect();
    let small = aquadepth::eval::resize::bilinear(&map(4, 4, &big), 2, 2);
    // top-left block: (1 + 2 + 5 + 6)/4
    assert_eq!(small, vec![3.5, 5.5, 11.5, 13.5]);
    // Upscaling a constant stays constant.
    let up = aquadepth::eval::resize::bilinear(&map(3, 2, &[2.5; 6]), 7, 5);
    assert!(up.iter().all(|&v| v == 2.5));
}

// --- degenerate cases --------------------------------------------------------------------------

#[test]
fn ground_truth_with_no_valid_pixel_is_unprocessable() {
    let err = evaluate(
        &row(&[1.0, 1.0]),
        &row(&[0.0, f32::NAN]),
        None,
        &metric_none(),
    )
    .unwrap_err();
    assert!(matches!(err, EvalError::NoValidPixels(_)));
    assert_eq!(err.kind(), ErrorKind::Unprocessable);
    assert!(err.to_string().starts_with("no valid pixel"), "{err}");
    let e: aquadepth::error::Error = err.into();
    assert_eq!(e.kind.status(), 422);
}

#[test]
fn a_mask_that_excludes_everything_says_so() {
    let mask = Mask {
        width: 2,
        height: 1,
        valid: vec![false, false],
    };
    let err = evaluate(
        &row(&[1.0, 1.0]),
        &row(&[1.0, 2.0]),
        Some(&mask),
        &metric_none(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("mask excludes"), "{err}");
}

#[test]
fn an_all_nan_prediction_is_unprocessable() {
    let err = evaluate(
        &row(&[f32::NAN, f32::NAN]),
        &row(&[1.0, 2.0]),
        None,
        &metric_none(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("not finite"), "{err}");
    assert_eq!(err.kind(), ErrorKind::Unprocessable);
}

#[test]
fn constant_prediction_makes_scale_shift_singular() {
    for convention in [Convention::Metric, Convention::InverseRelative] {
        let err = evaluate(
            &row(&[0.3; 5]),
            &row(&[1.0, 2.0, 3.0, 4.0, 5.0]),
            None,
            &opts(Align::ScaleShift, convention),
        )
        .unwrap_err();
        assert!(matches!(err, EvalError::DegenerateFit(_)), "{err}");
        assert!(err.to_string().contains("singular"), "{err}");
        assert_eq!(err.kind(), ErrorKind::Unprocessable);
    }
    // A single valid pixel cannot fix two unknowns either.
    let err = evaluate(
        &row(&[0.3, 0.4]),
        &row(&[1.0, 0.0]),
        None,
        &opts(Align::ScaleShift, Convention::Metric),
    )
    .unwrap_err();
    assert!(matches!(err, EvalError::DegenerateFit(_)));
}

#[test]
fn median_of_a_non_positive_prediction_is_a_degenerate_fit() {
    let err = evaluate(
        &row(&[-1.0, 0.0, -2.0]),
        &row(&[1.0, 2.0, 3.0]),
        None,
        &opts(Align::Median, Convention::Metric),
    )
    .unwrap_err();
    assert!(matches!(err, EvalError::DegenerateFit(_)), "{err}");
    assert!(err.to_string().contains("median"), "{err}");
}

#[test]
fn bad_options_are_bad_parameters() {
    let gt = row(&[1.0]);
    for (min, max) in [
        (0.0, 10.0),
        (-1.0, 10.0),
        (f64::NAN, 10.0),
        (2.0, 1.0),
        (1.0, 1.0),
        (1e-3, f64::NAN),
    ] {
        let o = EvalOptions {
            min_depth: min,
            max_depth: max,
            ..metric_none()
        };
        let err = evaluate(&gt, &gt, None, &o).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::BadParameter, "{min} {max}: {err}");
    }
    assert_eq!("scale-shift".parse::<Align>().unwrap(), Align::ScaleShift);
    assert_eq!("auto".parse::<Align>().unwrap(), Align::Auto);
    assert_eq!(
        "bogus".parse::<Align>().unwrap_err().kind(),
        ErrorKind::BadParameter
    );
    assert_eq!(
        parse_convention("inverse-relative").unwrap(),
        Convention::InverseRelative
    );
    assert!(parse_convention("relative").is_err());
}

#[test]
fn empty_maps_are_unprocessable() {
    let empty = map(0, 0, &[]);
    let one = row(&[1.0]);
    assert!(matches!(
        evaluate(&one, &empty, None, &metric_none()),
        Err(EvalError::Empty(_))
    ));
    assert!(matches!(
        evaluate(&empty, &one, None, &metric_none()),
        Err(EvalError::Empty(_))
    ));
}

// --- output shape ------------------------------------------------------------------------------

#[test]
fn evaluation_serialises_metric_keys_at_the_top_level() {
    let gt = gt_ramp();
    let pred = map(4, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
    let e: Evaluation =
        evaluate(&pred, &gt, None, &opts(Align::Median, Convention::Metric)).unwrap();
    let v = serde_json::to_value(e).unwrap();
    for k in aquadepth::eval::METRIC_NAMES {
        assert!(v[k].is_f64(), "{k} in {v}");
    }
    assert_eq!(v["valid_pixels"], 32);
    assert_eq!(v["resized"]["from"]["width"], 4);
    assert_eq!(v["resized"]["to"]["height"], 4);
    assert_eq!(v["alignment"]["method"], "median");
    assert_eq!(v["alignment"]["space"], "depth");
    assert_eq!(v["pred_convention"], "metric");
}

// --- properties --------------------------------------------------------------------------------

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Any affine distortion of the truth (s > 0) is undone by scale-shift in depth space.
        #[test]
        fn scale_shift_undoes_any_affine_map(
            gt in proptest::collection::vec(0.5f32..50.0, 3..40),
            s in 0.05f64..20.0,
            t in -2.0f64..2.0,
        ) {
            prop_assume!(gt.iter().any(|&v| v != gt[0]));
            let pred: Vec<f32> = gt.iter().map(|&g| ((f64::from(g) - t) / s) as f32).collect();
            let e = evaluate(&row(&pred), &row(&gt), None, &opts(Align::ScaleShift, Convention::Metric)).unwrap();
            prop_assert!(e.metrics.abs_rel < 1e-4, "{:?}", e);
        }

        /// Metrics never come out NaN: either finite numbers or an error.
        #[test]
        fn never_nan(
            gt in proptest::collection::vec(prop_oneof![Just(f32::NAN), Just(0.0f32), -1.0f32..100.0], 1..20),
            pred in proptest::collection::vec(prop_oneof![Just(f32::NAN), Just(f32::INFINITY), -5.0f32..100.0], 1..20),
            align in prop_oneof![Just(Align::None), Just(Align::Median), Just(Align::ScaleShift), Just(Align::Auto)],
            inverse in any::<bool>(),
        ) {
            let convention = if inverse { Convention::InverseRelative } else { Convention::Metric };
            let (n, m) = (gt.len() as u32, pred.len() as u32);
            if let Ok(e) = evaluate(&row(&pred), &row(&gt), None, &opts(align, convention)) {
                prop_assert!(e.metrics.values().iter().all(|v| v.is_finite()), "{:?}", e);
                prop_assert!(e.metrics.valid_pixels >= 1);
                prop_assert_eq!(e.resized.is_some(), n != m);
            }
        }
    }
}
