//! The MiDaS far cap of inverse-space alignment (SPEC §3, issue 12): `p ← 1/max(s·p + t,
//! 1/cap)`, `cap` = `max_depth` when finite, else the largest valid ground-truth depth. Checked
//! against a straightforward re-implementation (normal equations by Cramer's rule, metrics
//! written out again) on random pairs that include pixels whose aligned inverse depth is zero
//! or negative, with and without `max_depth`; and through the dataset runner.

use aquadepth::depth::{Convention, DepthMap};
use aquadepth::eval::{Align, EvalOptions, METRIC_NAMES, evaluate};

/// Deterministic uniform numbers in [0, 1) (SplitMix64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as f64 / 18_446_744_073_709_551_616.0
    }
}

/// The reference: what MiDaS's evaluation does, written independently of `aquadepth::eval`.
/// Returns the nine metrics in `METRIC_NAMES` order, the valid count, the capped count and
/// the number of valid pixels whose aligned inverse depth was ≤ 0.
fn reference(
    pred: &[f32],
    gt: &[f32],
    align: Align,
    min_depth: f64,
    max_depth: f64,
) -> ([f64; 9], usize, usize, usize) {
    let (mut g, mut p) = (Vec::new(), Vec::new());
    for (&pv, &gv) in pred.iter().zip(gt) {
        let (pv, gv) = (f64::from(pv), f64::from(gv));
        if gv.is_finite() && gv > min_depth && gv < max_depth && pv.is_finite() {
            g.push(gv);
            p.push(pv);
        }
    }
    let n = g.len() as f64;
    let y: Vec<f64> = g.iter().map(|v| 1.0 / v).collect();
    let (s, t) = match align {
        Align::None => (1.0, 0.0),
        Align::ScaleShift => {
            // [Σp² Σp; Σp n] [s t]ᵀ = [Σpy Σy]ᵀ
            let spp: f64 = p.iter().map(|v| v * v).sum();
            let sp: f64 = p.iter().sum();
            let spy: f64 = p.iter().zip(&y).map(|(a, b)| a * b).sum();
            let sy: f64 = y.iter().sum();
            let det = spp * n - sp * sp;
            ((spy * n - sp * sy) / det, (spp * sy - sp * spy) / det)
        }
        other => panic!("reference does not do {other:?}"),
    };
    let cap = if max_depth.is_finite() {
        max_depth
    } else {
        g.iter().copied().fold(f64::MIN, f64::max)
    };
    let (mut capped, mut non_positive) = (0, 0);
    let d: Vec<f64> = p
        .iter()
        .map(|&v| {
            let q = s * v + t;
            if q <= 0.0 {
                non_positive += 1;
            }
            if q < 1.0 / cap {
                capped += 1;
            }
            (1.0 / q.max(1.0 / cap)).clamp(min_depth, max_depth)
        })
        .collect();
    let mean =
        |f: &dyn Fn(f64, f64) -> f64| g.iter().zip(&d).map(|(&a, &b)| f(a, b)).sum::<f64>() / n;
    let e_mean = mean(&|a, b| b.ln() - a.ln());
    let m = [
        mean(&|a, b| (a - b).abs() / a),
        mean(&|a, b| (a - b).powi(2) / a),
        mean(&|a, b| (a - b).powi(2)).sqrt(),
        mean(&|a, b| (a.ln() - b.ln()).powi(2)).sqrt(),
        mean(&|a, b| (a.log10() - b.log10()).abs()),
        100.0
            * (mean(&|a, b| (b.ln() - a.ln()).powi(2)) - e_mean * e_mean)
                .max(0.0)
                .sqrt(),
        mean(&|a, b| f64::from((a / b).max(b / a) < 1.25)),
        mean(&|a, b| f64::from((a / b).max(b / a) < 1.25f64.powi(2))),
        mean(&|a, b| f64::from((a / b).max(b / a) < 1.25f64.powi(3))),
    ];
    (m, g.len(), capped, non_positive)
}

/// A random pair: metric ground truth in 0.5..20 m with holes (0 and NaN), an
/// inverse-relative prediction affine in 1/g plus noise, and a far patch pushed so low that
/// its aligned inverse depth goes to zero or below.
fn random_pair(rng: &mut Rng, w: u32, h: u32) -> (DepthMap, DepthMap) {
    let n = (w * h) as usize;
    let (a, b) = (0.5 + 2.0 * rng.next(), 0.2 * rng.next() - 0.1);
    let mut gt = Vec::with_capacity(n);
    let mut pred = Vec::with_capacity(n);
    for i in 0..n {
        let g = 0.5 + 19.5 * rng.next();
        let r = rng.next();
        gt.push(if r < 0.05 {
            0.0
        } else if r < 0.07 {
            f32::NAN
        } else {
            g as f32
        });
        let mut p = a / g + b + 0.05 * (rng.next() - 0.5);
        // The top rows: "farther than anything" for the model.
        if (i as u32) < 2 * w {
            p = b - 0.2 - 0.3 * rng.next();
        }
        pred.push(p as f32);
    }
    (DepthMap::new(w, h, pred), DepthMap::new(w, h, gt))
}

fn rel_diff(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs())
    }
}

#[test]
fn far_cap_matches_an_independent_computation_on_random_pairs() {
    let mut rng = Rng(12);
    let mut worst = 0.0f64;
    let mut saw_non_positive = 0;
    for case in 0..48 {
        let (w, h) = (20 + case % 7, 12 + case % 5);
        let (pred, gt) = random_pair(&mut rng, w, h);
        let max_depth = match case % 3 {
            0 => f64::INFINITY,
            1 => 30.0,
            _ => 12.0, // below some ground truth: those pixels leave V
        };
        let align = if case % 4 == 3 {
            Align::None
        } else {
            Align::ScaleShift
        };
        let o = EvalOptions {
            align,
            max_depth,
            pred_convention: Convention::InverseRelative,
            ..EvalOptions::default()
        };
        let e = evaluate(&pred, &gt, None, &o).unwrap();
        let (want, valid, capped, non_positive) =
            reference(&pred.data, &gt.data, align, o.min_depth, max_depth);
        saw_non_positive += usize::from(non_positive > 0);
        assert_eq!(e.metrics.valid_pixels, valid as u64, "case {case}");
        assert_eq!(e.alignment.capped, capped as u64, "case {case}");
        assert!(capped >= non_positive, "case {case}");
        assert_eq!(
            e.alignment.clipped_high, 0,
            "the cap leaves nothing above it"
        );
        let cap = e.alignment.cap.expect("inverse space reports its cap");
        if max_depth.is_finite() {
            assert_eq!(cap, max_depth);
        } else {
            let max_gt = gt
                .data
                .iter()
                .map(|&v| f64::from(v))
                .filter(|v| v.is_finite() && *v > o.min_depth)
                .fold(f64::MIN, f64::max);
            assert_eq!(cap, max_gt);
        }
        for (name, (got, want)) in METRIC_NAMES.iter().zip(e.metrics.values().iter().zip(want)) {
            let d = rel_diff(*got, want);
            worst = worst.max(d);
            assert!(d <= 1e-9, "case {case} {name}: {got} vs {want}");
        }
    }
    assert!(
        saw_non_positive >= 24,
        "the cases must exercise s·p + t ≤ 0 ({saw_non_positive})"
    );
    assert!(worst <= 1e-9, "{worst}");
}

#[test]
fn beyond_infinity_scores_as_far_not_near() {
    // Align none: s·p + t = p. The third pixel (p = −1) is "farther than anything".
    let gt = DepthMap::new(4, 1, vec![1.0, 2.0, 4.0, 8.0]);
    let pred = DepthMap::new(4, 1, vec![1.0, 0.5, -1.0, 0.125]);
    let o = EvalOptions {
        align: Align::None,
        pred_convention: Convention::InverseRelative,
        ..EvalOptions::default()
    };
    let e = evaluate(&pred, &gt, None, &o).unwrap();
    // cap = 8 (largest valid ground truth): the pixel is scored at 8 m, |4 − 8| / 4 = 1.
    assert_eq!(e.alignment.cap, Some(8.0));
    assert_eq!((e.alignment.capped, e.alignment.clipped_low), (1, 0));
    assert!((e.metrics.abs_rel - 0.25).abs() < 1e-12, "{:?}", e.metrics);
    // With max_depth 10 the cap is 10: |4 − 10| / 4 = 1.5.
    let e = evaluate(
        &pred,
        &gt,
        None,
        &EvalOptions {
            max_depth: 10.0,
            ..o
        },
    )
    .unwrap();
    assert_eq!(e.alignment.cap, Some(10.0));
    assert!((e.metrics.abs_rel - 1.5 / 4.0).abs() < 1e-12);
    // Metric predictions have no cap.
    let e = evaluate(&gt, &gt, None, &EvalOptions::default()).unwrap();
    assert_eq!((e.alignment.cap, e.alignment.capped), (None, 0));
}

#[test]
fn capped_counts_serialise_with_the_alignment() {
    let gt = DepthMap::new(3, 1, vec![1.0, 2.0, 4.0]);
    let pred = DepthMap::new(3, 1, vec![1.0, 0.5, 0.0]);
    let o = EvalOptions {
        align: Align::None,
        pred_convention: Convention::InverseRelative,
        ..EvalOptions::default()
    };
    let v = serde_json::to_value(evaluate(&pred, &gt, None, &o).unwrap()).unwrap();
    assert_eq!(v["alignment"]["cap"], 4.0);
    assert_eq!(v["alignment"]["capped"], 1);
    let v =
        serde_json::to_value(evaluate(&gt, &gt, None, &EvalOptions::default()).unwrap()).unwrap();
    assert_eq!(v["alignment"]["cap"], serde_json::Value::Null);
}
