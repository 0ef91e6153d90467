//! Per-step checks of the enhancement pipeline (SPEC §1) on small hand-computed images.

use aquadepth::ErrorKind;
use aquadepth::enhance::compensate::{PairHistograms, Step1Tables, compensate_f32};
use aquadepth::enhance::whitebalance::{
    OrderStatistics, WhiteBalance, gray_world_ratios, quantile_levels, quantile_sorted,
};
use aquadepth::enhance::{
    EnhanceError, EnhanceParams, Method, enhance, enhance_with_pool, fusion, ghe, synthetic,
    unsharp,
};
use image::{Rgb, RgbImage};

fn params(method: Method) -> EnhanceParams {
    EnhanceParams {
        method,
        ..Default::default()
    }
}

fn image_of(width: u32, height: u32, px: &[[u8; 3]]) -> RgbImage {
    RgbImage::from_raw(width, height, px.concat()).unwrap()
}

// ---- step 1: compensation -------------------------------------------------------------

#[test]
fn compensation_follows_the_formula() {
    // R = 0.2, 0 → mean 0.1; G = 0.8, 0.4 → mean 0.6; B = 0.4, 0.2 → mean 0.3.
    let img = image_of(2, 1, &[[51, 204, 102], [0, 102, 51]]);
    let s1 = compensate_f32(&img, true);
    // R' = R + 0.5(1 − R)G, B' = B + 0.3(1 − B)G, G unchanged.
    let want = [0.52, 0.8, 0.544, 0.2, 0.4, 0.296];
    for (got, want) in s1.iter().zip(want) {
        assert!((got - want).abs() < 1e-6, "{s1:?}");
    }
    let out = enhance(&img, &params(Method::Compensate)).unwrap();
    assert_eq!(out.as_raw(), &[133, 204, 139, 51, 102, 75]);
}

#[test]
fn blue_compensation_can_be_switched_off() {
    let img = image_of(2, 1, &[[51, 204, 102], [0, 102, 51]]);
    let p = EnhanceParams {
        method: Method::Compensate,
        compensate_blue: false,
        ..Default::default()
    };
    let out = enhance(&img, &p).unwrap();
    assert_eq!(out.as_raw(), &[133, 204, 102, 51, 102, 51]);
}

#[test]
fn compensation_clamps_to_the_unit_range() {
    // mean_R = 2/3, mean_G = 1/3: gain −1/3 drives the first red sample to −1/3 → 0.
    let img = image_of(3, 1, &[[0, 255, 0], [255, 0, 255], [255, 0, 255]]);
    let s1 = compensate_f32(&img, true);
    assert_eq!(s1[0], 0.0);
    assert_eq!(s1[3], 1.0);
    assert!(s1.iter().all(|v| (0.0..=1.0).contains(v)));
    let out = enhance(&img, &params(Method::Compensate)).unwrap();
    assert_eq!(out.get_pixel(0, 0)[0], 0);
}

#[test]
fn channel_means_are_exact() {
    let img = image_of(2, 1, &[[51, 204, 102], [0, 102, 51]]);
    let m = PairHistograms::from_pixels(img.as_raw()).means();
    assert!((m[0] - 0.1).abs() < 1e-12 && (m[1] - 0.6).abs() < 1e-12 && (m[2] - 0.3).abs() < 1e-12);
}

// ---- step 2: white balance --------------------------------------------------------------

#[test]
fn quantile_levels_are_alpha_times_ratio_and_its_complement() {
    assert_eq!(quantile_levels(0.005, 1.0), (0.005, 0.995));
    let (q1, q2) = quantile_levels(0.005, 2.0);
    assert!((q1 - 0.01).abs() < 1e-15 && (q2 - 0.99).abs() < 1e-15);
    // q1 clamps at 0.5 (so q1 ≤ q2 always).
    assert_eq!(quantile_levels(0.005, 400.0), (0.5, 0.5));
    assert_eq!(quantile_levels(0.005, f64::INFINITY), (0.5, 0.5));
    assert_eq!(gray_world_ratios([100.0, 50.0, 25.0]), [1.0, 2.0, 4.0]);
    assert_eq!(gray_world_ratios([0.0, 0.0, 0.0]), [1.0; 3]);
}

#[test]
fn quantiles_interpolate_like_numpy() {
    let v: Vec<f32> = (0..=10).map(|i| i as f32).collect();
    assert_eq!(quantile_sorted(&v, 0.25), 2.5);
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.5);
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 0.0), 1.0);
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0], 1.0), 4.0);
    assert!((quantile_sorted(&[0.0, 10.0], 0.3) - 3.0).abs() < 1e-6);
    // The weighted order statistics agree with sorting the expanded multiset.
    let values = [5.5f32, 0.25, 200.0, 5.5001, 17.0];
    let counts = [3u32, 1, 2, 4, 0];
    let os = OrderStatistics::new(&values, &counts);
    let mut flat: Vec<f32> = values
        .iter()
        .zip(counts)
        .flat_map(|(&v, c)| std::iter::repeat_n(v, c as usize))
        .collect();
    flat.sort_by(f32::total_cmp);
    assert_eq!(os.len(), 10);
    for (k, want) in flat.iter().enumerate() {
        assert_eq!(os.kth(k as u64), *want);
    }
    for q in [0.0, 0.005, 0.1, 0.37, 0.5, 0.9, 0.995, 1.0] {
        assert_eq!(os.quantile(q), quantile_sorted(&flat, q), "q = {q}");
    }
}

#[test]
fn whitebalance_stretches_between_the_quantiles() {
    // A gray ramp 0..=200: no compensation, ratios 1, s1 = q(0.005) = 1, s2 = q(0.995) = 199.
    let px: Vec<[u8; 3]> = (0..=200u8).map(|i| [i, i, i]).collect();
    let img = image_of(201, 1, &px);
    let out = enhance(&img, &params(Method::Whitebalance)).unwrap();
    let at = |v: u32| out.get_pixel(v, 0).0;
    assert_eq!(at(0), [0; 3]);
    assert_eq!(at(1), [0; 3]);
    assert_eq!(at(50), [63; 3]); // (50 − 1)/198·255 = 63.1
    assert_eq!(at(150), [192; 3]); // (150 − 1)/198·255 = 191.9
    assert_eq!(at(199), [255; 3]);
    assert_eq!(at(200), [255; 3]);
}

#[test]
fn whitebalance_levels_follow_each_channels_ratio() {
    // R = G = i, B = i/2 (blue not compensated): avg_B = 10000/201, r_B = 2.01.
    let px: Vec<[u8; 3]> = (0..=200u8).map(|i| [i, i, i / 2]).collect();
    let img = image_of(201, 1, &px);
    let hist = PairHistograms::from_pixels(img.as_raw());
    let step1 = Step1Tables::new(aquadepth::enhance::compensate::Compensation::from_means(
        hist.means(),
        false,
    ));
    let wb = WhiteBalance::new(&hist, &step1, 0.005);
    assert!((wb.avg[0] - 100.0).abs() < 1e-4 && (wb.avg[2] - 10000.0 / 201.0).abs() < 1e-4);
    let r_b = 100.0 / (10000.0 / 201.0);
    assert!((wb.ratios[2] - r_b).abs() < 1e-5);
    let (q1, q2) = wb.levels[2];
    assert!((q1 - 0.005 * r_b).abs() < 1e-8 && (q2 - (1.0 - 0.005 * r_b)).abs() < 1e-8);
    // Sorted B = 0,0,1,1,…,99,99,100: pos q1·200 = 2.01 → 1; pos q2·200 = 197.99 → 98.99.
    assert!((wb.stretch[2].s1 - 1.0).abs() < 1e-3, "{:?}", wb.stretch[2]);
    assert!(
        (wb.stretch[2].s2 - 98.99).abs() < 1e-3,
        "{:?}",
        wb.stretch[2]
    );
    assert!((wb.stretch[0].s1 - 1.0).abs() < 1e-3 && (wb.stretch[0].s2 - 199.0).abs() < 1e-3);
}

// ---- step 3a: equalisation ----------------------------------------------------------------

#[test]
fn equalisation_lut_follows_the_classic_rule() {
    let mut h = [0u64; 256];
    h[10] = 2;
    h[20] = 3;
    h[30] = 5;
    let lut = ghe::equalisation_lut(&h);
    assert_eq!(lut[10], 0);
    assert_eq!(lut[15], 0);
    assert_eq!(lut[20], 96); // round(255·3/8) = round(95.625)
    assert_eq!(lut[25], 96);
    assert_eq!(lut[30], 255);
    assert_eq!(lut[255], 255);
    // A single occupied bin: identity, so a constant image maps to itself.
    let mut c = [0u64; 256];
    c[77] = 9;
    assert_eq!(ghe::equalisation_lut(&c)[77], 77);
}

#[test]
fn ghe_scales_every_channel_by_the_value_ratio() {
    let img = image_of(
        10,
        1,
        &[
            [10, 5, 0],
            [10, 5, 0],
            [20, 10, 5],
            [20, 10, 5],
            [20, 7, 3],
            [30, 30, 30],
            [30, 30, 30],
            [30, 0, 30],
            [0, 0, 30],
            [30, 30, 30],
        ],
    );
    let out = ghe::ghe(&img);
    assert_eq!(out.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(out.get_pixel(2, 0).0, [96, 48, 24]);
    assert_eq!(out.get_pixel(4, 0).0, [96, 34, 14]); // 7·96/20 = 33.6, 3·96/20 = 14.4
    assert_eq!(out.get_pixel(7, 0).0, [255, 0, 255]);
    assert_eq!(out.get_pixel(8, 0).0, [0, 0, 255]);
    assert_eq!(ghe::scale_channel(9, 0, 0), 0);
}

#[test]
fn a_constant_image_maps_to_itself_through_ghe() {
    let img = RgbImage::from_pixel(7, 5, Rgb([90, 40, 20]));
    assert_eq!(ghe::ghe(&img), img);
}

// ---- step 3b: unsharp -------------------------------------------------------------------

#[test]
fn gaussian_radius_and_weights() {
    assert_eq!(unsharp::radius(2.0), 8);
    assert_eq!(unsharp::radius(0.3), 2);
    assert_eq!(unsharp::radius(0.25), 1);
    assert_eq!(unsharp::radius(0.0), 0);
    assert_eq!(unsharp::gaussian_kernel(0.0), vec![1.0]);
    let k = unsharp::gaussian_kernel(2.0);
    assert_eq!(k.len(), 17);
    let sum: f64 = k.iter().map(|&w| f64::from(w)).sum();
    assert!((sum - 1.0).abs() < 1e-6, "sum {sum}");
    for x in 0..=8 {
        assert_eq!(k[8 - x], k[8 + x]);
        let want = (-((x * x) as f64) / 8.0).exp() * f64::from(k[8]);
        assert!((f64::from(k[8 + x]) - want).abs() < 1e-7);
    }
}

#[test]
fn reflect101_mirrors_without_repeating_the_edge() {
    assert_eq!(unsharp::reflect101(-1, 5), 1);
    assert_eq!(unsharp::reflect101(-2, 5), 2);
    assert_eq!(unsharp::reflect101(5, 5), 3);
    assert_eq!(unsharp::reflect101(6, 5), 2);
    assert_eq!(unsharp::reflect101(-7, 5), 1);
    assert_eq!(unsharp::reflect101(3, 5), 3);
    assert_eq!(unsharp::reflect101(-3, 2), 1);
    assert_eq!(unsharp::reflect101(-9, 1), 0);
}

/// An independent 1-D unsharp mask in f64 with reflect-101 borders.
fn unsharp_1d(row: &[f64], sigma: f64) -> Vec<u8> {
    let r = (4.0 * sigma).ceil() as isize;
    let w: Vec<f64> = (-r..=r)
        .map(|x| (-((x * x) as f64) / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f64 = w.iter().sum();
    let n = row.len() as isize;
    let refl = |mut i: isize| {
        while i < 0 || i >= n {
            i = if i < 0 { -i } else { 2 * n - 2 - i };
        }
        i as usize
    };
    (0..n)
        .map(|x| {
            let b: f64 = (-r..=r)
                .map(|k| w[(k + r) as usize] / s * row[refl(x + k)])
                .sum();
            (2.0 * row[x as usize] - b).clamp(0.0, 255.0).round() as u8
        })
        .collect()
}

#[test]
fn unsharp_matches_a_hand_computed_row_with_reflect101_borders() {
    let row = [100u8, 200, 100, 100, 100, 60, 250];
    let img = RgbImage::from_fn(7, 1, |x, _| Rgb([row[x as usize]; 3]));
    let out = unsharp::unsharp(&img, 0.5);
    let want = unsharp_1d(&row.map(f64::from), 0.5);
    let got: Vec<u8> = out.pixels().map(|p| p[0]).collect();
    assert_eq!(got, want);
    // At x = 0 reflect-101 sees 200 on both sides: 2·100 − 121.3 = 78.7 (reflect/replicate: 89).
    assert_eq!(got[0], 79);
    // The same along a column: the filter is separable and direction-blind.
    let col = RgbImage::from_fn(1, 7, |_, y| Rgb([row[y as usize]; 3]));
    let got_col: Vec<u8> = unsharp::unsharp(&col, 0.5).pixels().map(|p| p[0]).collect();
    assert_eq!(got_col, want);
}

#[test]
fn unsharp_with_sigma_zero_is_the_identity() {
    let img = synthetic::example_frame(23, 17);
    assert_eq!(unsharp::unsharp(&img, 0.0), img);
    let wb = enhance(&img, &params(Method::Whitebalance)).unwrap();
    let p = EnhanceParams {
        method: Method::Unsharp,
        sigma: 0.0,
        ..Default::default()
    };
    assert_eq!(enhance(&img, &p).unwrap(), wb);
}

#[test]
fn unsharp_handles_a_radius_larger_than_the_image() {
    let row = [10u8, 240, 90];
    let img = RgbImage::from_fn(3, 2, |x, _| Rgb([row[x as usize]; 3]));
    let out = unsharp::unsharp(&img, 3.0); // radius 12 > width 3
    let want = unsharp_1d(&row.map(f64::from), 3.0);
    for y in 0..2 {
        let got: Vec<u8> = (0..3).map(|x| out.get_pixel(x, y)[0]).collect();
        assert_eq!(got, want);
    }
}

// ---- step 4: fusion and composition -----------------------------------------------------

#[test]
fn fusion_rounds_half_up() {
    assert_eq!(fusion::fuse(0, 0), 0);
    assert_eq!(fusion::fuse(0, 1), 1);
    assert_eq!(fusion::fuse(1, 2), 2);
    assert_eq!(fusion::fuse(3, 4), 4);
    assert_eq!(fusion::fuse(10, 20), 15);
    assert_eq!(fusion::fuse(254, 255), 255);
    assert_eq!(fusion::fuse(255, 255), 255);
}

#[test]
fn methods_compose_as_the_table_says() {
    let img = synthetic::example_frame(61, 47);
    let wb = enhance(&img, &params(Method::Whitebalance)).unwrap();
    let g = enhance(&img, &params(Method::Ghe)).unwrap();
    let u = enhance(&img, &params(Method::Unsharp)).unwrap();
    assert_eq!(g, ghe::ghe(&wb));
    assert_eq!(u, unsharp::unsharp(&wb, 2.0));
    assert_eq!(
        enhance(&img, &params(Method::Fusion)).unwrap(),
        fusion::fuse_images(&g, &u).unwrap()
    );
    assert_eq!(enhance(&img, &params(Method::None)).unwrap(), img);
    assert_eq!(EnhanceParams::default().method, Method::Fusion);
}

#[test]
fn pooled_runs_are_identical_to_single_threaded_ones() {
    let img = synthetic::example_frame(257, 131);
    for threads in [2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        for &m in Method::GLOBAL {
            for sigma in [0.0, 1.3, 2.0] {
                let p = EnhanceParams {
                    method: m,
                    sigma,
                    ..Default::default()
                };
                assert_eq!(
                    enhance_with_pool(&img, &p, &pool).unwrap(),
                    enhance(&img, &p).unwrap()
                );
            }
        }
    }
}

// ---- parameters and degenerate images ---------------------------------------------------

#[test]
fn invalid_parameters_are_errors() {
    let img = RgbImage::from_pixel(4, 4, Rgb([1, 2, 3]));
    for sigma in [-0.5, f32::NAN, f32::INFINITY, 64.5] {
        let p = EnhanceParams {
            sigma,
            ..Default::default()
        };
        let err = enhance(&img, &p).unwrap_err();
        assert!(matches!(err, EnhanceError::InvalidSigma(_)), "{err}");
        assert_eq!(err.kind(), ErrorKind::BadParameter);
        assert!(err.to_string().contains("sigma"));
    }
    for alpha in [0.0, 0.5, -0.1, 0.7, f32::NAN] {
        let p = EnhanceParams {
            alpha,
            ..Default::default()
        };
        let err = enhance(&img, &p).unwrap_err();
        assert!(matches!(err, EnhanceError::InvalidAlpha(_)), "{err}");
        assert!(err.to_string().contains("alpha"));
    }
    // The limits themselves are valid.
    for sigma in [0.0, 64.0] {
        assert!(
            enhance(
                &img,
                &EnhanceParams {
                    sigma,
                    ..Default::default()
                }
            )
            .is_ok()
        );
    }
    let err = "sharpen".parse::<Method>().unwrap_err();
    assert!(err.to_string().contains("sharpen") && err.to_string().contains("fusion"));
    for &m in Method::ALL {
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
}

#[test]
fn tiny_and_empty_images_work() {
    for (w, h) in [(1, 1), (1, 9), (9, 1), (2, 2)] {
        let img = RgbImage::from_fn(w, h, |x, y| {
            Rgb([(40 * x + 7) as u8, (30 * y + 90) as u8, 200])
        });
        for &m in Method::GLOBAL {
            let out = enhance(&img, &params(m)).unwrap();
            assert_eq!(out.dimensions(), (w, h), "{m}");
        }
        // seathru needs a range: enhance() says so instead of guessing one.
        let err = enhance(&img, &params(Method::Seathru)).unwrap_err();
        assert!(err.to_string().contains("range_min"), "{err}");
    }
    // One pixel: a constant image, so whitebalance/ghe/unsharp leave the compensated pixel.
    let one = RgbImage::from_pixel(1, 1, Rgb([12, 200, 99]));
    let c = enhance(&one, &params(Method::Compensate)).unwrap();
    assert_eq!(enhance(&one, &params(Method::Fusion)).unwrap(), c);
    let empty = RgbImage::new(0, 0);
    assert_eq!(
        enhance(&empty, &params(Method::Fusion))
            .unwrap()
            .dimensions(),
        (0, 0)
    );
}

#[test]
fn ghe_scale_table_agrees_with_the_per_pixel_rule() {
    let lut: [u8; 256] = std::array::from_fn(|i| ((i * 7 + 13) % 256) as u8);
    let t = ghe::scale_table(&lut);
    for v in 0..=255u8 {
        for c in 0..=v {
            let want = ghe::scale_channel(c, v, lut[v as usize]);
            assert_eq!(t[((v as usize) << 8) | c as usize], want, "c {c} v {v}");
        }
    }
}
