//! Enhancement quality: the PSNR/SSIM/UIQM/UCIQE metrics (closed-form cases, invariances, an
//! independent direct SSIM), the `ancuti` method on a rendered underwater scene, the dataset
//! runner and `aquadepth evaluate-enhance` end to end on folders the tests write.

use aquadepth::enhance::{EnhanceParams, Method, enhance, synthetic};
use aquadepth::eval::quality::{self, QualityError, QualityScores};
use aquadepth::eval::quality_dataset::{self, QualityPair};
use image::{Rgb, RgbImage};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn textured(w: u32, h: u32, seed: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let mut v = (x * 7349 + y * 1237 + seed * 9176) ^ (x * y + seed);
        v = v.wrapping_mul(2_654_435_761);
        let n = (v >> 24) as u8;
        let base = [
            (x * 255 / w.max(1)) as u8,
            (y * 255 / h.max(1)) as u8,
            128u8,
        ];
        Rgb(base.map(|b| b / 2 + n / 2))
    })
}

fn map(img: &RgbImage, f: impl Fn(u8) -> u8) -> RgbImage {
    RgbImage::from_raw(
        img.width(),
        img.height(),
        img.as_raw().iter().map(|&v| f(v)).collect(),
    )
    .unwrap()
}

// ---- PSNR ---------------------------------------------------------------------------------

#[test]
fn psnr_is_infinite_for_identical_images_and_closed_form_for_an_offset() {
    let a = textured(40, 30, 1);
    assert_eq!(quality::psnr(&a, &a).unwrap(), f64::INFINITY);
    // Every sample off by exactly 5 (no clipping): MSE 25.
    let base = map(&a, |v| v.clamp(10, 240));
    let shifted = map(&base, |v| v + 5);
    let want = 10.0 * (255.0f64 * 255.0 / 25.0).log10();
    assert!((quality::psnr(&shifted, &base).unwrap() - want).abs() < 1e-12);
    // Symmetric.
    assert_eq!(
        quality::psnr(&shifted, &base).unwrap(),
        quality::psnr(&base, &shifted).unwrap()
    );
    // One channel off by 6: MSE = 36/3.
    let mut one = base.clone();
    one.pixels_mut().for_each(|p| p[1] += 6);
    let want = 10.0 * (255.0f64 * 255.0 / 12.0).log10();
    assert!((quality::psnr(&one, &base).unwrap() - want).abs() < 1e-12);
}

// ---- SSIM ---------------------------------------------------------------------------------

/// SSIM computed directly: for each interior pixel, the 11×11 Gaussian-weighted moments
/// summed in two dimensions (no separable passes), then the mean of the SSIM map.
fn direct_ssim(a: &RgbImage, b: &RgbImage) -> f64 {
    let (w, h) = (a.width() as i64, a.height() as i64);
    let luma = |img: &RgbImage, x: i64, y: i64| {
        let p = img.get_pixel(x as u32, y as u32);
        0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])
    };
    let g: Vec<f64> = (-5..=5)
        .map(|i: i64| (-((i * i) as f64) / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    let norm: f64 = g.iter().sum::<f64>().powi(2);
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let mut total = 0.0;
    let mut count = 0usize;
    for y in 5..h - 5 {
        for x in 5..w - 5 {
            let (mut mx, mut my, mut mxx, mut myy, mut mxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for dy in -5..=5i64 {
                for dx in -5..=5i64 {
                    let wgt = g[(dy + 5) as usize] * g[(dx + 5) as usize] / norm;
                    let (p, q) = (luma(a, x + dx, y + dy), luma(b, x + dx, y + dy));
                    mx += wgt * p;
                    my += wgt * q;
                    mxx += wgt * p * p;
                    myy += wgt * q * q;
                    mxy += wgt * p * q;
                }
            }
            let (vx, vy, vxy) = (mxx - mx * mx, myy - my * my, mxy - mx * my);
            total += ((2.0 * mx * my + c1) * (2.0 * vxy + c2))
                / ((mx * mx + my * my + c1) * (vx + vy + c2));
            count += 1;
        }
    }
    total / count as f64
}

#[test]
fn ssim_agrees_with_a_direct_two_dimensional_computation() {
    let a = textured(37, 29, 2);
    for b in [
        textured(37, 29, 3),
        map(&a, |v| v / 2 + 40),
        map(&a, |v| 255 - v),
    ] {
        let got = quality::ssim(&a, &b).unwrap();
        let want = direct_ssim(&a, &b);
        assert!((got - want).abs() < 1e-10, "{got} vs {want}");
    }
}

#[test]
fn ssim_properties_and_closed_forms() {
    let a = textured(30, 24, 4);
    assert!((quality::ssim(&a, &a).unwrap() - 1.0).abs() < 1e-12);
    let b = textured(30, 24, 5);
    assert!((quality::ssim(&a, &b).unwrap() - quality::ssim(&b, &a).unwrap()).abs() < 1e-12);
    assert!(quality::ssim(&a, &b).unwrap() < 0.9);
    // Two constant images: only the luminance term is left, (2μxμy + C1)/(μx² + μy² + C1).
    let (x, y) = (100.0f64, 150.0f64);
    let ca = RgbImage::from_pixel(16, 16, Rgb([100, 100, 100]));
    let cb = RgbImage::from_pixel(16, 16, Rgb([150, 150, 150]));
    let c1 = (0.01f64 * 255.0).powi(2);
    let want = (2.0 * x * y + c1) / (x * x + y * y + c1);
    assert!((quality::ssim(&ca, &cb).unwrap() - want).abs() < 1e-12);
}

#[test]
fn bad_pairs_are_errors() {
    let a = textured(20, 20, 1);
    let b = textured(21, 20, 1);
    let e = quality::psnr(&a, &b).unwrap_err();
    assert!(matches!(e, QualityError::SizeMismatch { .. }), "{e}");
    assert!(e.to_string().contains("21×20"), "{e}");
    assert_eq!(e.kind(), aquadepth::ErrorKind::Unprocessable);
    assert!(quality::ssim(&a, &b).is_err());
    let small = textured(10, 40, 1);
    let e = quality::ssim(&small, &small).unwrap_err();
    assert_eq!(e, QualityError::TooSmall(10, 40));
    let empty = RgbImage::new(0, 0);
    assert!(matches!(
        quality::psnr(&empty, &empty),
        Err(QualityError::Empty(_))
    ));
    assert!(quality::uiqm(&empty).is_err() && quality::uciqe(&empty).is_err());
    // PSNR itself has no window: a 1×1 pair scores.
    let one = RgbImage::from_pixel(1, 1, Rgb([1, 2, 3]));
    assert_eq!(quality::psnr(&one, &one).unwrap(), f64::INFINITY);
}

// ---- UIQM / UCIQE -------------------------------------------------------------------------

#[test]
fn uiqm_of_flat_images_is_closed_form() {
    // Gray: no colour, no edges, no contrast → 0.
    let gray = RgbImage::from_pixel(24, 16, Rgb([90, 90, 90]));
    assert_eq!(quality::uiqm(&gray).unwrap(), 0.0);
    // One colour: UICM = −0.0268·|(RG, YB)|, the rest 0.
    let c = RgbImage::from_pixel(24, 16, Rgb([200, 100, 50]));
    let [uicm, uism, uiconm] = quality::uiqm_parts(&c);
    let want = -0.0268 * (100.0f64 * 100.0 + 100.0 * 100.0).sqrt();
    assert!((uicm - want).abs() < 1e-12, "{uicm}");
    assert_eq!((uism, uiconm), (0.0, 0.0));
    assert!((quality::uiqm(&c).unwrap() - 0.0282 * want).abs() < 1e-12);
    // Signed differences: a green cast (R < G) is not wrapped around to a red one.
    let green = RgbImage::from_pixel(8, 8, Rgb([50, 150, 100]));
    let [g_uicm, _, _] = quality::uiqm_parts(&green);
    let want = -0.0268 * (100.0f64.powi(2) + 0.0f64.powi(2)).sqrt();
    assert!((g_uicm - want).abs() < 1e-12, "{g_uicm}");
}

#[test]
fn uciqe_closed_forms() {
    // Constant gray: no chroma, no luminance contrast.
    let gray = RgbImage::from_pixel(20, 20, Rgb([128, 128, 128]));
    assert!(quality::uciqe(&gray).unwrap().abs() < 1e-3);
    // Half black, half white: con_l = 100 − 0, chroma ≈ 0.
    let half = RgbImage::from_fn(20, 20, |x, _| {
        if x < 10 {
            Rgb([0, 0, 0])
        } else {
            Rgb([255, 255, 255])
        }
    });
    let v = quality::uciqe(&half).unwrap();
    assert!((v - 0.2745 * 100.0).abs() < 1e-2, "{v}");
}

#[test]
fn no_reference_scores_are_invariant_under_mirroring() {
    // Width and height multiples of the 8-px blocks, so the blocks mirror onto blocks.
    let a = textured(64, 48, 7);
    let mut m = a.clone();
    image::imageops::flip_horizontal_in_place(&mut m);
    let (ua, um) = (quality::uiqm(&a).unwrap(), quality::uiqm(&m).unwrap());
    assert!((ua - um).abs() < 1e-9, "{ua} vs {um}");
    let (ca, cm) = (quality::uciqe(&a).unwrap(), quality::uciqe(&m).unwrap());
    assert!((ca - cm).abs() < 1e-9, "{ca} vs {cm}");
    // A more contrasty version of the frame scores higher on both.
    let flat = map(&a, |v| v / 4 + 96);
    assert!(quality::uiqm(&flat).unwrap() < ua);
    assert!(quality::uciqe(&flat).unwrap() < ca);
}

#[test]
fn scores_and_their_mean() {
    let a = textured(32, 32, 8);
    let b = textured(32, 32, 9);
    let s = quality::score(&a, Some(&b)).unwrap();
    assert!(s.psnr.is_some() && s.ssim.is_some());
    let n = quality::score(&a, None).unwrap();
    assert_eq!((n.psnr, n.ssim), (None, None));
    assert_eq!((n.uiqm, n.uciqe), (s.uiqm, s.uciqe));
    let json = serde_json::to_value(n).unwrap();
    assert_eq!(json.as_object().unwrap().len(), 2, "{json}");
    // An identical pair: PSNR +∞, written as null.
    let same = quality::score(&a, Some(&a)).unwrap();
    assert_eq!(same.psnr, Some(f64::INFINITY));
    assert_eq!(serde_json::to_value(same).unwrap()["psnr"], Value::Null);
    let m = quality::mean(&[s, s]).unwrap();
    assert!((m.psnr.unwrap() - s.psnr.unwrap()).abs() < 1e-12);
    assert_eq!(quality::mean(&[s, n]).unwrap().psnr, None);
    assert!(quality::mean(&[] as &[QualityScores]).is_none());
}

// ---- ancuti -------------------------------------------------------------------------------

#[test]
fn ancuti2018_restores_a_known_colour_cast_better_than_whitebalance() {
    let (w, h) = (160, 120);
    let clean = synthetic::clean_scene(w, h);
    let depth = synthetic::depth_map(w, h);
    let frame = synthetic::underwater(&clean, &depth, synthetic::Water::default());
    let run = |m: Method| {
        enhance(
            &frame,
            &EnhanceParams {
                method: m,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let raw = quality::psnr(&frame, &clean).unwrap();
    let wb = quality::psnr(&run(Method::Whitebalance), &clean).unwrap();
    let anc = quality::psnr(&run(Method::Ancuti2018), &clean).unwrap();
    let fus = quality::psnr(&run(Method::Fusion), &clean).unwrap();
    assert!(
        anc > wb && wb > raw,
        "raw {raw:.2}, whitebalance {wb:.2}, ancuti2018 {anc:.2}"
    );
    assert!(anc > fus, "fusion {fus:.2}, ancuti2018 {anc:.2}");
    let ssim = |m| quality::ssim(&run(m), &clean).unwrap();
    assert!(ssim(Method::Ancuti2018) > ssim(Method::Fusion));
}

/// `ancuti` is Ancuti et al. 2018's colour balance with its own constants: exactly the white
/// balance after red-only compensation with saturation 0.003, whatever the request's
/// `compensate_blue` and `alpha` say.
#[test]
fn ancuti_is_the_colour_balance_with_its_own_constants() {
    use aquadepth::enhance::ancuti::{BALANCE_ALPHA, BALANCE_COMPENSATE_BLUE};
    assert_eq!((BALANCE_ALPHA, BALANCE_COMPENSATE_BLUE), (0.003, false));
    let (w, h) = (160, 120);
    let frame = synthetic::underwater(
        &synthetic::clean_scene(w, h),
        &synthetic::depth_map(w, h),
        synthetic::Water::default(),
    );
    let wb = enhance(
        &frame,
        &EnhanceParams {
            method: Method::Whitebalance,
            compensate_blue: false,
            alpha: 0.003,
            ..Default::default()
        },
    )
    .unwrap();
    for (compensate_blue, alpha) in [(true, 0.005), (false, 0.01), (true, 0.2)] {
        let anc = enhance(
            &frame,
            &EnhanceParams {
                method: Method::Ancuti,
                compensate_blue,
                alpha,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(anc, wb, "compensate_blue {compensate_blue}, alpha {alpha}");
    }
    // and it is not the default white balance, nor the fusion
    let default_wb = enhance(
        &frame,
        &EnhanceParams {
            method: Method::Whitebalance,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(wb, default_wb);
    let fused = enhance(
        &frame,
        &EnhanceParams {
            method: Method::Ancuti2018,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(wb, fused);
}

#[test]
fn ancuti_is_a_method_everywhere_names_are_parsed() {
    assert_eq!("ancuti".parse::<Method>().unwrap(), Method::Ancuti);
    assert_eq!("ancuti2018".parse::<Method>().unwrap(), Method::Ancuti2018);
    assert!(Method::ALL.contains(&Method::Ancuti) && Method::GLOBAL.contains(&Method::Ancuti2018));
    let err = "ancuti2".parse::<Method>().unwrap_err().to_string();
    assert!(err.contains("ancuti"), "{err}");
    // Small and degenerate frames keep their size and never panic.
    for method in [Method::Ancuti, Method::Ancuti2018] {
        for (w, h) in [(1, 1), (2, 1), (1, 5), (3, 3), (17, 9)] {
            let img = textured(w, h, 3);
            let out = enhance(
                &img,
                &EnhanceParams {
                    method,
                    ..Default::default()
                },
            )
            .unwrap();
            assert_eq!(out.dimensions(), (w, h));
        }
        // A flat frame stays flat (nothing to sharpen, one colour to balance).
        let flat = RgbImage::from_pixel(20, 20, Rgb([40, 120, 160]));
        let out = enhance(
            &flat,
            &EnhanceParams {
                method,
                ..Default::default()
            },
        )
        .unwrap();
        let first = *out.get_pixel(0, 0);
        assert!(out.pixels().all(|p| *p == first), "{method:?} {first:?}");
    }
}

// ---- dataset runner and CLI ---------------------------------------------------------------

#[test]
fn pairing_by_stem_with_any_extension() {
    let images: Vec<String> = ["b.png", "a.jpg", "c.webp", "notes.txt", "d.png"]
        .map(String::from)
        .to_vec();
    let refs: Vec<String> = ["a.png", "b.JPG", "c.png", "c.jpg"]
        .map(String::from)
        .to_vec();
    let (pairs, skipped) = quality_dataset::pair(&images, Some(&refs));
    let got: Vec<(&str, Option<&str>)> = pairs
        .iter()
        .map(|p| (p.image.as_str(), p.reference.as_deref()))
        .collect();
    assert_eq!(
        got,
        vec![("a.jpg", Some("a.png")), ("b.png", Some("b.JPG"))]
    );
    let why: Vec<(&str, &str)> = skipped
        .iter()
        .map(|s| (s.name.as_str(), s.reason.as_str()))
        .collect();
    assert_eq!(why[0].0, "c.webp");
    assert!(why[0].1.contains("ambiguous"));
    assert_eq!(why[1], ("d.png", "no reference"));
    let (alone, none) = quality_dataset::pair(&images, None);
    assert_eq!(alone.len(), 4);
    assert!(none.is_empty() && alone.iter().all(|p| p.reference.is_none()));
}

#[test]
fn the_runner_skips_unscorable_pairs_and_averages_the_rest() {
    let pairs = vec![
        QualityPair {
            stem: "a".into(),
            image: "a.png".into(),
            reference: Some("a.png".into()),
        },
        QualityPair {
            stem: "b".into(),
            image: "b.png".into(),
            reference: Some("b.png".into()),
        },
    ];
    let load = |p: &QualityPair| {
        let img = textured(32, 24, 1);
        let reference = if p.stem == "a" {
            textured(32, 24, 2)
        } else {
            textured(16, 24, 2)
        };
        Ok((img, Some(reference)))
    };
    let report = quality_dataset::run(
        &pairs,
        &[Method::None, Method::Ancuti],
        load,
        |_, img, m| {
            enhance(
                img,
                &EnhanceParams {
                    method: m,
                    ..Default::default()
                },
            )
            .map_err(|e| e.to_string())
        },
        || {},
    );
    assert_eq!(report.pairs, 1);
    assert_eq!(report.skipped.len(), 1);
    assert!(
        report.skipped[0].reason.contains("16×24"),
        "{:?}",
        report.skipped
    );
    let want = quality::psnr(&textured(32, 24, 1), &textured(32, 24, 2)).unwrap();
    assert!((report.results[0].1.psnr.unwrap() - want).abs() < 1e-12);
    let md = quality_dataset::markdown(&report);
    assert!(
        md.starts_with("| method | psnr | ssim | uiqm | uciqe |"),
        "{md}"
    );
    assert!(md.contains("| none |") && md.contains("| ancuti |"), "{md}");
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_aquadepth"))
}

fn save(dir: &Path, name: &str, img: &RgbImage) {
    img.save(dir.join(name)).unwrap();
}

#[test]
fn evaluate_enhance_cli_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let (imgs, refs) = (tmp.path().join("in"), tmp.path().join("ref"));
    std::fs::create_dir_all(&imgs).unwrap();
    std::fs::create_dir_all(&refs).unwrap();
    let (w, h) = (64, 48);
    let clean = synthetic::clean_scene(w, h);
    let frame = synthetic::underwater(&clean, &synthetic::depth_map(w, h), Default::default());
    save(&imgs, "0001.png", &frame);
    save(&refs, "0001.png", &clean);
    save(&imgs, "0002.png", &textured(w, h, 5));
    save(&refs, "0002.png", &textured(w, h, 6));
    save(&imgs, "0003.png", &textured(w, h, 7)); // no reference

    let out = bin()
        .args(["evaluate-enhance", "--images"])
        .arg(&imgs)
        .arg("--references")
        .arg(&refs)
        .args(["--compare", "none,ancuti", "--format", "json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["pairs"], 2);
    assert_eq!(v["skipped"][0]["name"], "0003.png");
    let results = v["results"].as_object().unwrap();
    assert_eq!(results.len(), 2);
    // Rows in the order asked for.
    assert!(
        text.find("\"none\"").unwrap() < text.find("\"ancuti\"").unwrap(),
        "{text}"
    );
    // The raw row is the mean of the per-image library scores.
    let raw: Vec<QualityScores> = [(frame, clean), (textured(w, h, 5), textured(w, h, 6))]
        .iter()
        .map(|(a, b)| quality::score(a, Some(b)).unwrap())
        .collect();
    let mean = quality::mean(&raw).unwrap();
    for (key, want) in [
        ("psnr", mean.psnr.unwrap()),
        ("ssim", mean.ssim.unwrap()),
        ("uiqm", mean.uiqm),
        ("uciqe", mean.uciqe),
    ] {
        let got = results["none"][key].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "{key}: {got} vs {want}");
    }

    // No references: only the no-reference columns; Markdown by default, every default method.
    let out = bin()
        .args(["evaluate-enhance", "--images"])
        .arg(&imgs)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let md = String::from_utf8(out.stdout).unwrap();
    assert!(md.starts_with("| method | uiqm | uciqe |"), "{md}");
    for m in ["none", "whitebalance", "ghe", "unsharp", "fusion", "ancuti"] {
        assert!(md.contains(&format!("| {m} |")), "{m}: {md}");
    }
    assert!(md.contains("3 images scored"), "{md}");

    // Errors exit 1 with a message.
    // Exit 1 for run-time errors, 2 for arguments clap rejects (an unknown method).
    let fail = |args: &[&str], needle: &str| {
        let out = bin().arg("evaluate-enhance").args(args).output().unwrap();
        assert!(matches!(out.status.code(), Some(1 | 2)), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    let imgs_s = imgs.to_str().unwrap();
    fail(&["--images", "/nonexistent/dir"], "cannot list");
    fail(
        &["--images", imgs_s, "--compare", "none,sharpen"],
        "sharpen",
    );
    fail(&["--images", imgs_s, "--compare", "none,none"], "twice");
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fail(
        &["--images", imgs_s, "--references", empty.to_str().unwrap()],
        "no image",
    );
}
