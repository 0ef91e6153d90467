//! The depth mathematics on hand-made inputs: RMI, the prior, bilinear resizing, the 2×2
//! average, model input preparation, and the guided filter against a brute-force reference.

use crate::depth_support;

use aquadepth::ErrorKind;
use aquadepth::depth::guided::{GuidedParams, box_mean, guided_filter};
use aquadepth::depth::prior::{self, onnx_prior_reference, prior_of_input};
use aquadepth::depth::resize::{downsample2x2_mean, resize_map, resize_plane};
use aquadepth::depth::rmi::{luma_map, prepare_input, rmi_pixel, rmi_planes};
use aquadepth::depth::{DepthError, DepthMap, InputSpace};
use depth_support::{Rng, random_image, underwater_scene};
use image::{Rgb, RgbImage};
use proptest::prelude::*;

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn rmi_of_hand_made_pixels() {
    assert_eq!(rmi_pixel([255, 0, 0]), [1.0, 0.0, 0.299]);
    let [r, m, i] = rmi_pixel([0, 255, 0]);
    assert_eq!((r, m), (0.0, 1.0));
    assert!(close(i, 0.587, 1e-7));
    let [r, m, i] = rmi_pixel([0, 0, 255]);
    assert_eq!((r, m), (0.0, 1.0));
    assert!(close(i, 0.114, 1e-7));
    // M is the larger of G and B; I the BT.601 luma.
    let [r, m, i] = rmi_pixel([10, 200, 100]);
    assert!(close(r, 10.0 / 255.0, 1e-7));
    assert!(close(m, 200.0 / 255.0, 1e-7));
    assert!(close(
        i,
        (0.299 * 10.0 + 0.587 * 200.0 + 0.114 * 100.0) / 255.0,
        1e-6
    ));
    let [_, m, _] = rmi_pixel([10, 30, 240]);
    assert!(close(m, 240.0 / 255.0, 1e-7));
    let [r, m, i] = rmi_pixel([255, 255, 255]);
    assert_eq!((r, m), (1.0, 1.0));
    assert!(close(i, 1.0, 1e-6));
}

#[test]
fn rmi_planes_are_channel_major() {
    let img = RgbImage::from_raw(2, 1, vec![255, 0, 0, 0, 51, 102]).unwrap();
    let p = rmi_planes(&img);
    assert_eq!(p.len(), 6);
    assert_eq!(&p[0..2], &[1.0, 0.0]); // R
    assert_eq!(p[2], 0.0); // M of (255,0,0)
    assert!(close(p[3], 102.0 / 255.0, 1e-7)); // M of (0,51,102)
    assert!(close(p[4], 0.299, 1e-7)); // I
    assert!(close(p[5], (0.587 * 51.0 + 0.114 * 102.0) / 255.0, 1e-6));
}

#[test]
fn prior_of_hand_made_pixels() {
    let img = RgbImage::from_raw(4, 1, vec![255, 0, 0, 0, 255, 0, 0, 0, 0, 128, 64, 200]).unwrap();
    let d = prior::prior(&img);
    assert_eq!((d.width, d.height), (4, 1));
    // Pure red: nearest possible; pure green (or blue): farthest.
    assert!(close(d.data[0], 0.46353632 + 0.49598983, 1e-6));
    assert!(close(d.data[1], 0.46353632 - 0.38875134, 1e-6));
    assert!(close(d.data[2], 0.46353632, 1e-7));
    let expect = 0.46353632 + 0.49598983 * 128.0 / 255.0 - 0.38875134 * 200.0 / 255.0;
    assert!(close(d.data[3], expect, 1e-6));
    // The prior stays inside its documented range, below the png16 scale of 1.0.
    assert!(
        d.data
            .iter()
            .all(|&v| (0.07478..=0.95953).contains(&v) && v < prior::VALUE_MAX)
    );
}

#[test]
fn resize_identity_returns_the_map() {
    let m = DepthMap::new(3, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(resize_map(&m, 3, 2).unwrap(), m);
}

#[test]
fn resize_two_times_up_hand_computed() {
    // Half-pixel centres: destination x samples the source at (x + 0.5)/2 − 0.5 =
    // −0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped to the last pixel).
    assert_eq!(
        resize_plane(&[0.0, 1.0], 2, 1, 4, 1),
        vec![0.0, 0.25, 0.75, 1.0]
    );
    let m = DepthMap::new(2, 2, vec![0.0, 4.0, 8.0, 12.0]);
    let up = resize_map(&m, 4, 4).unwrap();
    let expect = [
        [0.0, 1.0, 3.0, 4.0],
        [2.0, 3.0, 5.0, 6.0],
        [6.0, 7.0, 9.0, 10.0],
        [8.0, 9.0, 11.0, 12.0],
    ];
    for (y, row) in expect.iter().enumerate() {
        for (x, &v) in row.iter().enumerate() {
            assert!(close(up.get(x as u32, y as u32), v, 1e-6), "({x},{y})");
        }
    }
}

#[test]
fn resize_two_times_down_is_the_2x2_average() {
    let mut rng = Rng::new(7);
    let data: Vec<f32> = (0..8 * 6).map(|_| rng.f32()).collect();
    let m = DepthMap::new(8, 6, data.clone());
    let down = resize_map(&m, 4, 3).unwrap();
    let avg = downsample2x2_mean(&m).unwrap();
    assert_eq!((avg.width, avg.height), (4, 3));
    for y in 0..3 {
        for x in 0..4 {
            let (x2, y2) = (2 * x as usize, 2 * y as usize);
            let block = (data[y2 * 8 + x2]
                + data[y2 * 8 + x2 + 1]
                + data[(y2 + 1) * 8 + x2]
                + data[(y2 + 1) * 8 + x2 + 1])
                / 4.0;
            assert!(close(avg.get(x, y), block, 1e-6));
            assert!(close(down.get(x, y), block, 1e-6));
        }
    }
}

#[test]
fn resize_down_by_three_samples_the_centres() {
    // Factor 3: destination x samples source 3x + 1 exactly.
    let row: Vec<f32> = (0..9).map(|v| v as f32).collect();
    assert_eq!(resize_plane(&row, 9, 1, 3, 1), vec![1.0, 4.0, 7.0]);
}

#[test]
fn downsample_refuses_odd_sizes_and_resize_refuses_zero() {
    let m = DepthMap::new(3, 2, vec![0.0; 6]);
    assert!(matches!(
        downsample2x2_mean(&m),
        Err(DepthError::SizeMismatch(_))
    ));
    let err = resize_map(&m, 0, 5).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Unprocessable);
}

#[test]
fn prepare_input_at_model_size_is_the_planes() {
    let img = random_image(4, 3, 1);
    let input = prepare_input(&img, InputSpace::Rmi, 4, 3).unwrap();
    assert_eq!(input.data, rmi_planes(&img));
    let rgb = prepare_input(&img, InputSpace::Rgb, 4, 3).unwrap();
    assert_eq!(rgb.data[0], img.get_pixel(0, 0)[0] as f32 / 255.0);
    assert_eq!(rgb.data[12], img.get_pixel(0, 0)[1] as f32 / 255.0);
    assert_eq!(rgb.data[24], img.get_pixel(0, 0)[2] as f32 / 255.0);
    // The guide of an RGB model is the luma of its planes, as for an RMI model.
    let (a, b) = (input.luma(), rgb.luma());
    for (x, y) in a.data.iter().zip(&b.data) {
        assert!(close(*x, *y, 1e-6));
    }
    assert_eq!(a.data, luma_map(&img).data);
}

#[test]
fn prepare_input_resizes_rgb_before_taking_the_max() {
    // Two pixels: green-only and blue-only. Halving the width averages G and B first, so
    // M = max(0.5, 0.5) = 0.5 (not the average of the per-pixel maxima, 1.0).
    let img = RgbImage::from_raw(2, 1, vec![0, 255, 0, 0, 0, 255]).unwrap();
    let input = prepare_input(&img, InputSpace::Rmi, 1, 1).unwrap();
    assert_eq!(input.data.len(), 3);
    assert!(close(input.data[1], 0.5, 1e-6));
    assert!(close(input.data[2], (0.587 + 0.114) / 2.0, 1e-6));
}

#[test]
fn onnx_prior_reference_is_prior_at_640x480_then_2x2_average() {
    let img = underwater_scene(1280, 960, 3);
    let reference = onnx_prior_reference(&img).unwrap();
    assert_eq!((reference.width, reference.height), (320, 240));
    let input = prepare_input(&img, InputSpace::Rmi, 640, 480).unwrap();
    let full = prior_of_input(&input).unwrap();
    let down = downsample2x2_mean(&full).unwrap();
    assert_eq!(reference, down);
    // At 640×480 already, the model input is the image itself: the prior of the planes is the
    // native prior.
    let img = underwater_scene(640, 480, 4);
    let input = prepare_input(&img, InputSpace::Rmi, 640, 480).unwrap();
    let a = prior_of_input(&input).unwrap();
    let b = prior::prior(&img);
    for (x, y) in a.data.iter().zip(&b.data) {
        assert!(close(*x, *y, 1e-6));
    }
    let rgb = prepare_input(&img, InputSpace::Rgb, 640, 480).unwrap();
    assert!(prior_of_input(&rgb).is_err());
}

/// O(r²) guided filter straight from the definition, in f64.
fn brute_force_guided(
    guide: &[f32],
    p: &[f32],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
) -> Vec<f32> {
    let boxed = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut n) = (0.0, 0.0);
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                        s += f(yy * w + xx);
                        n += 1.0;
                    }
                }
                out[y * w + x] = s / n;
            }
        }
        out
    };
    let g = |i: usize| guide[i] as f64;
    let q = |i: usize| p[i] as f64;
    let mi = boxed(&g);
    let mp = boxed(&q);
    let mip = boxed(&|i| g(i) * q(i));
    let mii = boxed(&|i| g(i) * g(i));
    let a: Vec<f64> = (0..w * h)
        .map(|i| (mip[i] - mi[i] * mp[i]) / (mii[i] - mi[i] * mi[i] + eps))
        .collect();
    let b: Vec<f64> = (0..w * h).map(|i| mp[i] - a[i] * mi[i]).collect();
    let ma = boxed(&|i| a[i]);
    let mb = boxed(&|i| b[i]);
    (0..w * h).map(|i| (ma[i] * g(i) + mb[i]) as f32).collect()
}

fn random_plane(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.f32()).collect()
}

#[test]
fn guided_filter_matches_brute_force_on_fixed_cases() {
    let mut rng = Rng::new(42);
    for &(w, h, r, eps) in &[
        (1, 1, 4, 0.01),
        (7, 5, 1, 0.01),
        (16, 12, 4, 0.01),
        (13, 29, 3, 0.1),
        (31, 9, 8, 0.001),
        (5, 6, 20, 0.01), // window larger than the image
        (10, 10, 0, 0.01),
    ] {
        let g = random_plane(&mut rng, w * h);
        let p = random_plane(&mut rng, w * h);
        let expect = brute_force_guided(&g, &p, w, h, r, eps as f64);
        let got = guided_filter(
            &DepthMap::new(w as u32, h as u32, g),
            &DepthMap::new(w as u32, h as u32, p),
            GuidedParams {
                radius: r as u32,
                eps,
            },
        )
        .unwrap();
        for (i, (a, b)) in got.data.iter().zip(&expect).enumerate() {
            assert!(
                close(*a, *b, 1e-4),
                "{w}×{h} r={r} eps={eps} at {i}: {a} vs {b}"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn guided_filter_matches_brute_force(
        w in 1usize..24, h in 1usize..24, r in 0usize..7, eps in 1e-3f32..1.0, seed in any::<u64>()
    ) {
        let mut rng = Rng::new(seed);
        let g = random_plane(&mut rng, w * h);
        let p = random_plane(&mut rng, w * h);
        let expect = brute_force_guided(&g, &p, w, h, r, eps as f64);
        let got = guided_filter(
            &DepthMap::new(w as u32, h as u32, g),
            &DepthMap::new(w as u32, h as u32, p),
            GuidedParams { radius: r as u32, eps },
        ).unwrap();
        for (a, b) in got.data.iter().zip(&expect) {
            prop_assert!(close(*a, *b, 1e-4), "{} vs {}", a, b);
        }
    }
}

#[test]
fn guided_filter_matches_brute_force_on_a_frame_sized_scene() {
    // Real-sized rows (long running sums) on a rendered scene and its prior.
    let img = underwater_scene(160, 120, 9);
    let guide = luma_map(&img);
    let p = prior::prior(&img);
    let got = guided_filter(&guide, &p, GuidedParams::default()).unwrap();
    let expect = brute_force_guided(&guide.data, &p.data, 160, 120, 4, 0.01);
    let worst = got
        .data
        .iter()
        .zip(&expect)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "worst difference {worst}");
}

#[test]
fn guided_filter_keeps_a_step_edge_of_the_guide() {
    let (w, h) = (32usize, 16usize);
    let guide: Vec<f32> = (0..w * h)
        .map(|i| if i % w < 16 { 0.1 } else { 0.9 })
        .collect();
    // The map shares the edge and carries noise on both sides.
    let mut rng = Rng::new(5);
    let p: Vec<f32> = guide
        .iter()
        .map(|&g| g + 0.05 * (rng.f32() - 0.5))
        .collect();
    let q = guided_filter(
        &DepthMap::new(w as u32, h as u32, guide.clone()),
        &DepthMap::new(w as u32, h as u32, p.clone()),
        GuidedParams::default(),
    )
    .unwrap();
    let blurred = box_mean(&p, w, h, 4);
    for y in 0..h {
        let jump = q.data[y * w + 16] - q.data[y * w + 15];
        let box_jump = blurred[y * w + 16] - blurred[y * w + 15];
        // The edge stays one pixel wide (a box filter would spread it over 9 pixels).
        assert!(jump > 0.7, "row {y}: jump {jump}");
        assert!(box_jump < 0.2, "row {y}: box jump {box_jump}");
        // Away from the edge both sides keep their level.
        assert!(close(q.data[y * w + 3], 0.1, 0.03));
        assert!(close(q.data[y * w + 28], 0.9, 0.03));
    }
}

#[test]
fn guided_filter_keeps_a_constant_map_constant() {
    let img = random_image(37, 23, 11);
    let guide = luma_map(&img);
    let p = DepthMap::new(37, 23, vec![0.37; 37 * 23]);
    for radius in [0, 1, 4, 30] {
        let q = guided_filter(&guide, &p, GuidedParams { radius, eps: 0.01 }).unwrap();
        assert!(
            q.data.iter().all(|&v| close(v, 0.37, 1e-6)),
            "radius {radius}"
        );
    }
}

#[test]
fn guided_filter_refuses_bad_parameters_and_sizes() {
    let a = DepthMap::new(4, 4, vec![0.5; 16]);
    let b = DepthMap::new(4, 3, vec![0.5; 12]);
    assert_eq!(
        guided_filter(&a, &b, GuidedParams::default())
            .unwrap_err()
            .kind(),
        ErrorKind::Unprocessable
    );
    for eps in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let err = guided_filter(&a, &a, GuidedParams { radius: 4, eps }).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::BadParameter, "eps {eps}");
        assert!(err.to_string().contains("gf_eps"));
    }
    let err = guided_filter(
        &a,
        &a,
        GuidedParams {
            radius: 5000,
            eps: 0.01,
        },
    )
    .unwrap_err();
    assert_eq!(err.kind(), ErrorKind::BadParameter);
    assert!(err.to_string().contains("gf_radius"));
}

#[test]
fn luma_map_is_the_i_channel() {
    let img = RgbImage::from_pixel(3, 2, Rgb([100, 150, 200]));
    let l = luma_map(&img);
    let expect = (0.299 * 100.0 + 0.587 * 150.0 + 0.114 * 200.0) / 255.0;
    assert!(l.data.iter().all(|&v| close(v, expect, 1e-6)));
}

#[test]
fn prior_and_luma_in_one_pass_equal_the_separate_functions() {
    let img = random_image(31, 17, 12);
    let (d, l) = prior::prior_and_luma(&img);
    assert_eq!(d, prior::prior(&img));
    assert_eq!(l, luma_map(&img));
}
