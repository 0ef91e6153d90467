//! Property tests of the enhancement pipeline: outputs stay in range and keep the frame's
//! size, gray stays gray, pooled equals sequential, and nothing panics on any valid input.

use aquadepth::enhance::compensate::compensate_f32;
use aquadepth::enhance::{EnhanceParams, Method, enhance, enhance_with_pool};
use image::RgbImage;
use proptest::prelude::*;

fn any_image() -> impl Strategy<Value = RgbImage> {
    (1u32..14, 1u32..14).prop_flat_map(|(w, h)| {
        proptest::collection::vec(any::<u8>(), (3 * w * h) as usize)
            .prop_map(move |px| RgbImage::from_raw(w, h, px).unwrap())
    })
}

fn gray_image() -> impl Strategy<Value = RgbImage> {
    (1u32..14, 1u32..14).prop_flat_map(|(w, h)| {
        proptest::collection::vec(any::<u8>(), (w * h) as usize).prop_map(move |v| {
            RgbImage::from_raw(w, h, v.iter().flat_map(|&g| [g, g, g]).collect()).unwrap()
        })
    })
}

fn any_params() -> impl Strategy<Value = EnhanceParams> {
    (
        0usize..Method::GLOBAL.len(),
        0.0f32..6.0,
        0.0001f32..0.4999,
        any::<bool>(),
    )
        .prop_map(|(m, sigma, alpha, b)| EnhanceParams {
            method: Method::GLOBAL[m],
            sigma,
            alpha,
            compensate_blue: b,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(160))]

    #[test]
    fn step1_stays_in_the_unit_range(img in any_image(), blue in any::<bool>()) {
        let s1 = compensate_f32(&img, blue);
        prop_assert_eq!(s1.len(), img.as_raw().len());
        prop_assert!(s1.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    }

    #[test]
    fn every_method_keeps_size_and_never_panics(img in any_image(), p in any_params()) {
        let out = enhance(&img, &p).unwrap();
        prop_assert_eq!(out.dimensions(), img.dimensions());
        prop_assert_eq!(out.as_raw().len(), img.as_raw().len());
    }

    #[test]
    fn whitebalance_is_monotone_in_the_step1_values(img in any_image(), blue in any::<bool>()) {
        // Clip, stretch and rounding are all non-decreasing, channel by channel.
        let s1 = compensate_f32(&img, blue);
        let p = EnhanceParams { method: Method::Whitebalance, compensate_blue: blue, ..Default::default() };
        let out = enhance(&img, &p).unwrap();
        let out = out.as_raw();
        for c in 0..3 {
            for a in (c..s1.len()).step_by(3) {
                for b in (c..s1.len()).step_by(3) {
                    if s1[a] < s1[b] {
                        prop_assert!(out[a] <= out[b], "channel {}: {} < {} but {} > {}", c, s1[a], s1[b], out[a], out[b]);
                    }
                }
            }
        }
    }

    #[test]
    fn gray_stays_gray(img in gray_image(), sigma in 0.0f32..4.0) {
        for m in [Method::Compensate, Method::Whitebalance, Method::Ghe, Method::Unsharp, Method::Fusion, Method::Ancuti] {
            let p = EnhanceParams { method: m, sigma, ..Default::default() };
            let out = enhance(&img, &p).unwrap();
            for px in out.pixels() {
                prop_assert!(px[0] == px[1] && px[1] == px[2], "{} gave {:?}", m, px);
            }
        }
    }

    #[test]
    fn pooled_equals_sequential(img in any_image(), p in any_params()) {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        prop_assert_eq!(enhance_with_pool(&img, &p, &pool).unwrap(), enhance(&img, &p).unwrap());
    }
}
