//! `refine=mask`, the UDepth authors' refinement: the pure filter against an independent
//! brute-force guided filter of the same formula (f64, direct window sums, reflected
//! borders) on synthetic maps and masks, and the pipeline applying it on both model paths —
//! the native prior at the frame's size and the ONNX prior at its 320×240 output, where the
//! mask is resized and the size change reported.

use crate::depth_support::{Rng, underwater_scene};
use aquadepth::depth::mask_guided::{DEFAULT_EPS, DEFAULT_RADIUS, mask_guided_filter};
use aquadepth::depth::{DepthMap, prior};
use aquadepth::engine::{PoolConfig, runtime};
use aquadepth::enhance::{EnhanceParams, Method};
use aquadepth::pipeline::{DepthOptions, OutputSize, Refine, Services};
use image::GrayImage;
use std::path::PathBuf;
use std::sync::Arc;

/// `BORDER_REFLECT` (`cba|abc`), written independently of the library's.
fn mirror(i: i64, n: i64) -> usize {
    let mut i = i;
    loop {
        if i < 0 {
            i = -i - 1;
        } else if i >= n {
            i = 2 * n - 1 - i;
        } else {
            return i as usize;
        }
    }
}

/// He et al.'s guided filter with the authors' scaling, in f64 with direct window sums.
fn reference(mask: &[u8], d: &DepthMap, r: i64, eps: f64) -> Vec<f64> {
    let (w, h) = (d.width as i64, d.height as i64);
    let max = d.data.iter().cloned().fold(f32::MIN, f32::max) as f64;
    let i: Vec<f64> = mask.iter().map(|&v| v as f64).collect();
    let p: Vec<f64> = d.data.iter().map(|&v| 255.0 * v as f64 / max).collect();
    let mean = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let n = ((2 * r + 1) * (2 * r + 1)) as f64;
        let mut out = vec![0.0; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for dy in -r..=r {
                    for dx in -r..=r {
                        s += f(mirror(y + dy, h) * w as usize + mirror(x + dx, w));
                    }
                }
                out[(y * w + x) as usize] = s / n;
            }
        }
        out
    };
    let mi = mean(&|k| i[k]);
    let mp = mean(&|k| p[k]);
    let mii = mean(&|k| i[k] * i[k]);
    let mip = mean(&|k| i[k] * p[k]);
    let a: Vec<f64> = (0..mi.len())
        .map(|k| (mip[k] - mi[k] * mp[k]) / (mii[k] - mi[k] * mi[k] + eps))
        .collect();
    let b: Vec<f64> = (0..mi.len()).map(|k| mp[k] - a[k] * mi[k]).collect();
    let (ma, mb) = (mean(&|k| a[k]), mean(&|k| b[k]));
    (0..mi.len())
        .map(|k| (ma[k] * i[k] + mb[k]) * max / 255.0)
        .collect()
}

/// A smooth map with a step and noise, and a mask with a soft-edged blob and speckle.
fn synthetic(w: u32, h: u32, seed: u64) -> (DepthMap, Vec<u8>) {
    let mut rng = Rng::new(seed);
    let (cx, cy) = (w as f32 * (0.3 + 0.4 * rng.f32()), h as f32 * 0.5);
    let mut data = Vec::new();
    let mut mask = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = ((x as f32 - cx) / w as f32, (y as f32 - cy) / h as f32);
            let inside = (dx * dx + dy * dy).sqrt() < 0.25;
            let base = 0.2 + 0.3 * y as f32 / h as f32 + if inside { 0.35 } else { 0.0 };
            data.push(base + 0.02 * rng.f32());
            let edge = ((0.25 - (dx * dx + dy * dy).sqrt()) * 400.0).clamp(0.0, 255.0);
            let speck = if rng.below(50) == 0 { 80.0 } else { 0.0 };
            mask.push((edge + speck).min(255.0) as u8);
        }
    }
    (DepthMap::new(w, h, data), mask)
}

#[test]
fn the_filter_agrees_with_a_brute_force_guided_filter_on_synthetic_maps() {
    for (seed, (w, h), r, eps) in [
        (1, (40, 30), DEFAULT_RADIUS, DEFAULT_EPS),
        (2, (33, 21), 1, DEFAULT_EPS),
        (3, (25, 37), 7, 5.0),
        (4, (12, 9), 8, DEFAULT_EPS), // windows wider than the map
    ] {
        let (d, mask) = synthetic(w, h, seed);
        let got = mask_guided_filter(&mask, &d, r, eps).unwrap();
        let want = reference(&mask, &d, r as i64, eps as f64);
        let (lo, hi) = d.finite_range().unwrap();
        let worst = got
            .data
            .iter()
            .zip(&want)
            .map(|(g, w)| (*g as f64 - w).abs())
            .fold(0.0, f64::max)
            / (hi - lo) as f64;
        // f32 per-pixel arithmetic (as cv2) against exact: well under the 1e-4 gate.
        assert!(worst < 5e-5, "seed {seed}, r {r}: {worst:.2e} of the range");
    }
}

fn no_enhance(refine: Refine, mask: Option<GrayImage>) -> DepthOptions {
    DepthOptions {
        enhance: EnhanceParams {
            method: Method::None,
            ..EnhanceParams::default()
        },
        refine,
        guided: refine.default_params(),
        mask: mask.map(Arc::new),
        ..DepthOptions::default()
    }
}

fn blob(w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| {
        let (dx, dy) = (x as f32 / w as f32 - 0.5, y as f32 / h as f32 - 0.6);
        image::Luma([if dx * dx + dy * dy < 0.04 { 255 } else { 0 }])
    })
}

#[tokio::test]
async fn the_native_prior_path_filters_its_map_with_the_mask() {
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let img = Arc::new(underwater_scene(80, 60, 5));
    let mask = blob(80, 60);
    let p = services
        .predict_image(img.clone(), &no_enhance(Refine::Mask, Some(mask.clone())))
        .await
        .unwrap();
    let expect = mask_guided_filter(mask.as_raw(), &prior::prior(&img), 4, 0.2).unwrap();
    assert_eq!(p.map, expect);
    assert_eq!(p.info.refine, Refine::Mask);
    assert_eq!(p.info.mask_resized_from, None);

    // A mask of twice the size is resized to the map and reported.
    let p = services
        .predict_image(img.clone(), &no_enhance(Refine::Mask, Some(blob(160, 120))))
        .await
        .unwrap();
    assert_eq!((p.map.width, p.map.height), (80, 60));
    assert_eq!(p.info.mask_resized_from, Some([160, 120]));

    // refine=mask with no mask, or a mask with another refinement: refused, not ignored.
    for opts in [
        no_enhance(Refine::Mask, None),
        no_enhance(Refine::Guided, Some(mask.clone())),
    ] {
        let e = services
            .predict_image(img.clone(), &opts)
            .await
            .unwrap_err();
        assert_eq!(e.kind, aquadepth::ErrorKind::BadParameter, "{e}");
        assert!(e.detail.contains("mask"), "{e}");
    }
}

#[tokio::test]
async fn the_onnx_path_resizes_the_mask_to_the_models_output() {
    if let Err(e) = runtime::ensure() {
        panic!("this test needs ONNX Runtime: {e}\n(install it with scripts/install-ort.sh)");
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/prior");
    let pool = PoolConfig {
        workers: Some(1),
        ..PoolConfig::default()
    };
    let services = Services::local(1, &[dir], pool).unwrap();
    let img = Arc::new(underwater_scene(200, 150, 6));
    let opts = |refine, mask| DepthOptions {
        model: Some("prior-onnx".into()),
        size: OutputSize::Model,
        ..no_enhance(refine, mask)
    };
    let raw = services
        .predict_image(img.clone(), &opts(Refine::None, None))
        .await
        .unwrap();
    assert_eq!((raw.map.width, raw.map.height), (320, 240));
    let p = services
        .predict_image(img.clone(), &opts(Refine::Mask, Some(blob(200, 150))))
        .await
        .unwrap();
    assert_eq!(p.info.mask_resized_from, Some([200, 150]));
    let resized = image::imageops::resize(
        &blob(200, 150),
        320,
        240,
        image::imageops::FilterType::Triangle,
    );
    let expect = mask_guided_filter(resized.as_raw(), &raw.map, 4, 0.2).unwrap();
    assert_eq!(p.map, expect);
}
