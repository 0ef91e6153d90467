//! Metric depth from range points (SPEC §7): parsing and frame mapping edge cases, the three
//! methods on synthetic underwater scenes with known metric depth (rendered with
//! `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`), robustness to gross outliers, the knobs, and
//! the offline CLI.

use std::sync::Arc;

use aquadepth::depth::metric::{PointsMethod, metric_depth};
use aquadepth::depth::points::{self, Frame, MapPoint, Perturb, Point, PointsError};
use aquadepth::depth::{Convention, DepthMap};
use aquadepth::engine::PoolConfig;
use aquadepth::pipeline::{DepthOptions, PointsInput, Services};
use image::RgbImage;

use crate::depth_support::Rng;

/// Depth (m) of a scene: a sea floor sloping from 6 m (top) to 1.5 m (bottom), a rock at
/// 2 m on the left and a ridge whose depth varies along x.
fn depth_at(x: u32, y: u32, w: u32, h: u32) -> f32 {
    let fx = x as f32 / w as f32;
    let fy = y as f32 / h as f32;
    if (0.15..0.4).contains(&fx) && (0.45..0.75).contains(&fy) {
        2.0
    } else if (0.6..0.9).contains(&fx) && (0.2..0.4).contains(&fy) {
        2.5 + 1.5 * fx
    } else {
        1.5 + 4.5 * (1.0 - fy)
    }
}

fn render(w: u32, h: u32) -> (RgbImage, Vec<f32>) {
    let beta = [0.55f32, 0.11, 0.08];
    let backscatter = [0.04f32, 0.42, 0.52];
    let mut rng = Rng::new(3);
    let depth: Vec<f32> = (0..h)
        .flat_map(|y| (0..w).map(move |x| depth_at(x, y, w, h)))
        .collect();
    let img = RgbImage::from_fn(w, h, |x, y| {
        let z = depth[(y * w + x) as usize];
        let tex = 0.6 + 0.3 * rng.f32();
        let albedo = [0.7 * tex, 0.6 * tex, 0.5 * tex];
        let mut px = [0u8; 3];
        for c in 0..3 {
            let t = (-beta[c] * z).exp();
            px[c] = ((albedo[c] * t + backscatter[c] * (1.0 - t)).clamp(0.0, 1.0) * 255.0).round()
                as u8;
        }
        image::Rgb(px)
    });
    (img, depth)
}

/// `n` points at random pixels with their true depth, in the image's pixels.
fn sample_points(depth: &[f32], w: u32, h: u32, n: usize, seed: u64) -> Vec<Point> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let (x, y) = (
                rng.below(u64::from(w)) as u32,
                rng.below(u64::from(h)) as u32,
            );
            Point {
                row: f64::from(y),
                column: f64::from(x),
                depth: f64::from(depth[(y * w + x) as usize]),
            }
        })
        .collect()
}

fn abs_rel(map: &DepthMap, gt: &[f32]) -> f64 {
    map.data
        .iter()
        .zip(gt)
        .map(|(&p, &g)| f64::from((p - g).abs() / g))
        .sum::<f64>()
        / gt.len() as f64
}

fn run(img: &RgbImage, input: &PointsInput) -> (DepthMap, aquadepth::pipeline::PointsReport) {
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .unwrap();
    let (p, r) = rt
        .block_on(services.predict_metric_image(
            Arc::new(img.clone()),
            &DepthOptions::default(),
            input,
        ))
        .unwrap();
    assert_eq!(p.info.convention, Convention::Metric);
    assert_eq!(p.info.range_max, 65.535);
    (p.map, r)
}

#[test]
fn csv_and_json_parse_with_their_edge_cases() {
    let csv = "row,column,depth\n1.5,2.5,3.0\n\n4,5,nan\n";
    let p = points::parse(csv.as_bytes()).unwrap();
    assert_eq!(p.len(), 2);
    assert_eq!(
        p[0],
        Point {
            row: 1.5,
            column: 2.5,
            depth: 3.0
        }
    );
    assert!(p[1].depth.is_nan());
    // Column order and case are free; a BOM and CRLF are fine.
    let p = points::parse("\u{feff}Depth,Column,Row\r\n3,2,1\r\n".as_bytes()).unwrap();
    assert_eq!(
        p,
        vec![Point {
            row: 1.0,
            column: 2.0,
            depth: 3.0
        }]
    );
    let p = points::parse(
        br#" [{"row": 1, "column": 2, "depth": 3}, {"row": 0, "column": 0, "depth": null}]"#,
    )
    .unwrap();
    assert_eq!(p.len(), 2);
    assert!(p[1].depth.is_nan());
    assert_eq!(points::parse(b"[]").unwrap(), vec![]);

    for bad in [
        &b""[..],
        b"   \n ",
        b"row,column\n1,2\n",
        b"1,2,3\n",
        b"row,column,depth\n1,2\n",
        b"row,column,depth\n1,x,2\n",
        b"[{\"row\": 1, \"column\": 2}",
        b"[{\"row\": 1, \"column\": 2, \"depth\": 3, \"extra\": 1}]",
        b"{\"row\": 1}",
        b"\xff\xfe",
    ] {
        let e = points::parse(bad).unwrap_err();
        assert!(matches!(e, PointsError::Malformed(_)), "{bad:?}: {e}");
        assert_eq!(aquadepth::error::Error::from(e).kind.status(), 400);
    }
}

#[test]
fn frame_mapping_scales_and_drops_with_counts() {
    let pts = [
        Point {
            row: 120.0,
            column: 160.0,
            depth: 2.0,
        },
        Point {
            row: 0.0,
            column: 0.0,
            depth: 1.0,
        },
        Point {
            row: 240.0,
            column: 10.0,
            depth: 1.0,
        },
        Point {
            row: 10.0,
            column: -0.5,
            depth: 1.0,
        },
        Point {
            row: 10.0,
            column: 10.0,
            depth: 0.0,
        },
        Point {
            row: 10.0,
            column: 10.0,
            depth: -1.0,
        },
        Point {
            row: f64::INFINITY,
            column: 10.0,
            depth: 1.0,
        },
    ];
    let frame: Frame = "320x240".parse().unwrap();
    let (ok, dropped) = points::to_map(&pts, Some(frame), 968, 608);
    assert_eq!(ok.len(), 2);
    assert_eq!(
        (ok[0].x, ok[0].y),
        (160.0 * 968.0 / 320.0, 120.0 * 608.0 / 240.0)
    );
    assert_eq!((ok[1].x, ok[1].y), (0.0, 0.0));
    assert_eq!(dropped.out_of_frame, 2);
    assert_eq!(dropped.non_positive, 2);
    assert_eq!(dropped.non_finite, 1);
    assert_eq!(dropped.total(), 5);
}

#[test]
fn points_only_interpolates_and_keeps_measurements() {
    // A plane of depth (linear in x) is reproduced exactly inside the hull, and the nearest
    // point holds outside it.
    let (w, h) = (40u32, 30u32);
    let rel = DepthMap::new(w, h, vec![0.5; (w * h) as usize]);
    let pts: Vec<MapPoint> = [
        (5.0, 5.0),
        (35.0, 5.0),
        (5.0, 25.0),
        (35.0, 25.0),
        (20.0, 15.0),
    ]
    .iter()
    .map(|&(x, y)| MapPoint {
        x,
        y,
        depth: 1.0 + 0.1 * x,
    })
    .collect();
    let out = metric_depth(&rel, &rel, &pts, PointsMethod::PointsOnly).unwrap();
    assert_eq!((out.used, out.rejected), (5, 0));
    for (x, y) in [(10u32, 10u32), (30, 20), (20, 15), (5, 25)] {
        let v = out.map.get(x, y);
        assert!((v - (1.0 + 0.1 * x as f32)).abs() < 1e-4, "({x},{y}) {v}");
    }
    assert!((out.map.get(0, 0) - 1.5).abs() < 1e-6);
    assert!((out.map.get(39, 29) - 4.5).abs() < 1e-6);
    // Too few points is a 422 that says how many.
    let e = metric_depth(&rel, &rel, &pts[..2], PointsMethod::Robust).unwrap_err();
    assert!(e.to_string().contains("got 2"), "{e}");
    assert_eq!(aquadepth::error::Error::from(e).kind.status(), 422);
    // A constant relative map cannot be aligned.
    let e = metric_depth(&rel, &rel, &pts, PointsMethod::Global).unwrap_err();
    assert_eq!(aquadepth::error::Error::from(e).kind.status(), 422);
}

#[test]
fn robust_recovers_a_rendered_scene_and_beats_global_under_outliers() {
    let (w, h) = (160u32, 120u32);
    let (img, depth) = render(w, h);
    let clean = sample_points(&depth, w, h, 300, 11);
    let input = |pts: Vec<Point>, method| PointsInput {
        points: pts,
        frame: None,
        method,
    };
    let (map, r) = run(&img, &input(clean.clone(), PointsMethod::Robust));
    let clean_err = abs_rel(&map, &depth);
    assert!(clean_err < 0.05, "clean robust AbsRel {clean_err}");
    assert!(r.rejected <= 6, "clean points rejected: {}", r.rejected);
    assert_eq!(r.used + r.rejected, 300);

    // 20 % gross outliers (depth × U(0.3, 3)).
    let noisy = Perturb {
        outliers: 0.2,
        seed: 5,
        ..Perturb::default()
    }
    .apply(&clean, 0);
    let (robust, r) = run(&img, &input(noisy.clone(), PointsMethod::Robust));
    let (global, _) = run(&img, &input(noisy.clone(), PointsMethod::Global));
    let (only, _) = run(&img, &input(noisy, PointsMethod::PointsOnly));
    let (er, eg, eo) = (
        abs_rel(&robust, &depth),
        abs_rel(&global, &depth),
        abs_rel(&only, &depth),
    );
    assert!(er < 0.08, "robust AbsRel with outliers {er}");
    assert!(er < eg, "robust {er} vs global {eg}");
    assert!(er < eo, "robust {er} vs points-only {eo}");
    assert!(r.rejected >= 30, "rejected {}", r.rejected);
}

/// Outliers on a steep ramp, with a real depth step at x = 100. The ramp rises 0.12 in log
/// depth per grid column, so an outlier ×e^±0.24 equals the clean points two columns away and
/// is within the threshold (0.15) of the next column: agreement by value alone, or with points
/// two rings away, would shield it. Each neighbour's own plane carried to the suspect does
/// not, so all of them go; the points on both sides of the step, which agree with their own
/// side, all stay.
#[test]
fn robust_rejects_outliers_on_a_ramp_and_keeps_a_real_step() {
    let (w, h) = (200u32, 100u32);
    let flat = DepthMap::new(w, h, vec![0.5; (w * h) as usize]);
    let truth = |x: f64| (2.0f64.ln() + 0.012 * x + if x > 100.0 { 0.7 } else { 0.0 }).exp();
    let mut pts = Vec::new();
    let mut outliers = 0;
    for r in 0..10 {
        for c in 0..20 {
            let (x, y) = (5.0 + 10.0 * f64::from(c), 5.0 + 10.0 * f64::from(r));
            let mut depth = truth(x);
            // Isolated outliers (no two adjacent, none in the columns beside the step),
            // alternately too far and too near.
            if c % 4 == 1 && c != 9 && r % 3 == 1 {
                depth *= if (c + r) % 2 == 1 {
                    0.24f64.exp()
                } else {
                    (-0.24f64).exp()
                };
                outliers += 1;
            }
            pts.push(MapPoint { x, y, depth });
        }
    }
    let out = metric_depth(&flat, &flat, &pts, PointsMethod::Robust).unwrap();
    // Exactly the outliers: the clean points 5 px either side of the step are kept.
    assert_eq!(out.rejected, outliers);
    // Away from the step (which a flat guide cannot place between two grid columns) every
    // grid point, outlier or not, reads its true depth.
    for p in pts.iter().filter(|p| (p.x - 100.0).abs() > 10.0) {
        let (v, t) = (f64::from(out.map.get(p.x as u32, p.y as u32)), truth(p.x));
        assert!((v - t).abs() / t < 0.03, "({}, {}): {v} vs {t}", p.x, p.y);
    }
}

#[test]
fn knobs_are_deterministic_and_do_what_they_say() {
    let pts: Vec<Point> = (0..200)
        .map(|i| Point {
            row: f64::from(i),
            column: 0.0,
            depth: 2.0,
        })
        .collect();
    let k = Perturb {
        keep: Some(20),
        seed: 1,
        ..Perturb::default()
    };
    let kept = k.apply(&pts, 9);
    assert_eq!(kept.len(), 20);
    assert_eq!(kept, k.apply(&pts, 9));
    let n = Perturb {
        noise: 0.05,
        seed: 2,
        ..Perturb::default()
    }
    .apply(&pts, 0);
    let logs: Vec<f64> = n.iter().map(|p| (p.depth / 2.0).ln()).collect();
    let sd = (logs.iter().map(|l| l * l).sum::<f64>() / logs.len() as f64).sqrt();
    assert!((0.035..0.065).contains(&sd), "noise sd {sd}");
    let o = Perturb {
        outliers: 0.25,
        seed: 3,
        ..Perturb::default()
    }
    .apply(&pts, 0);
    let changed: Vec<f64> = o
        .iter()
        .filter(|p| p.depth != 2.0)
        .map(|p| p.depth / 2.0)
        .collect();
    assert_eq!(changed.len(), 50);
    assert!(changed.iter().all(|f| (0.3..=3.0).contains(f)));
    assert!(
        Perturb {
            outliers: 1.5,
            ..Perturb::default()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn cli_depth_with_points_writes_metres() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (80u32, 60u32);
    let (img, depth) = render(w, h);
    img.save(dir.path().join("scene.png")).unwrap();
    // Points in a 40×30 frame.
    let mut csv = String::from("row,column,depth\n");
    for p in sample_points(&depth, w, h, 120, 4) {
        csv.push_str(&format!("{},{},{}\n", p.row / 2.0, p.column / 2.0, p.depth));
    }
    std::fs::write(dir.path().join("pts.csv"), csv).unwrap();
    let out = dir.path().join("d.npy");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["depth"])
        .arg(dir.path().join("scene.png"))
        .args(["--points"])
        .arg(dir.path().join("pts.csv"))
        .args(["--points-frame", "40x30", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let bytes = std::fs::read(&out).unwrap();
    let map = aquadepth::codec::decode_depth(&bytes, 1.0, &Default::default()).unwrap();
    assert_eq!((map.width, map.height), (w, h));
    let err = abs_rel(&map, &depth);
    assert!(err < 0.08, "CLI AbsRel {err}");

    // A points file with no usable point fails with the count.
    std::fs::write(dir.path().join("bad.csv"), "row,column,depth\n1,1,-2\n").unwrap();
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["depth"])
        .arg(dir.path().join("scene.png"))
        .arg("--points")
        .arg(dir.path().join("bad.csv"))
        .arg("-o")
        .arg(dir.path().join("x.npy"))
        .output()
        .unwrap();
    assert!(!status.status.success());
    let err = String::from_utf8_lossy(&status.stderr);
    assert!(err.contains("got 0 of 1"), "{err}");
}
