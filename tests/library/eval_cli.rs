//! `aquadepth evaluate` end to end, on files the tests write: every ground-truth format
//! (float32 LZW TIFF as FLSea ships, OpenEXR, .npy, 16-bit PNG with a scale, 8-bit PNG), masks,
//! the error exits, and the dataset mode on a rendered FLSea-like folder.

use crate::eval_support;

use aquadepth::codec::{self, DepthFormat, Mask};
use aquadepth::depth::{Convention, DepthMap};
use aquadepth::enhance::{EnhanceParams, Method};
use aquadepth::eval::{Align, EvalOptions, METRIC_NAMES, Metrics, evaluate, mean};
use aquadepth::pipeline::{DepthOptions, Services};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_aquadepth"))
}

fn run(args: &[&str]) -> Output {
    bin()
        .arg("evaluate")
        .args(args)
        .output()
        .expect("run aquadepth")
}

fn ok_json(args: &[&str]) -> Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "aquadepth evaluate {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

fn fails_with(args: &[&str], needle: &str) {
    let out = run(args);
    assert_eq!(out.status.code(), Some(1), "{args:?} should exit 1");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "stderr of {args:?} lacks {needle:?}: {err}"
    );
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// float32 TIFF, LZW, no predictor: the layout of FLSea's depth files.
fn write_tiff_f32(path: &Path, map: &DepthMap) {
    use tiff::encoder::{Compression, TiffEncoder, colortype::Gray32Float};
    let file = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(file)
        .unwrap()
        .with_compression(Compression::Lzw);
    enc.write_image::<Gray32Float>(map.width, map.height, &map.data)
        .unwrap();
}

/// 8-bit RGB TIFF, LZW with the horizontal predictor: the layout of FLSea's images.
fn write_tiff_rgb(path: &Path, img: &image::RgbImage) {
    use tiff::encoder::{Compression, Predictor, TiffEncoder, colortype::RGB8};
    let file = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(file)
        .unwrap()
        .with_compression(Compression::Lzw)
        .with_predictor(Predictor::Horizontal);
    enc.write_image::<RGB8>(img.width(), img.height(), img.as_raw())
        .unwrap();
}

/// A metric map as aquadepth writes it (EXR with its metadata; npy bare).
fn write_depth(path: &Path, map: &DepthMap, format: DepthFormat) {
    let meta = codec::DepthMeta::metric("test");
    std::fs::write(path, codec::encode_depth(map, format, &meta).unwrap()).unwrap();
}

fn write_gray8(path: &Path, w: u32, h: u32, v: &[u8]) {
    image::GrayImage::from_raw(w, h, v.to_vec())
        .unwrap()
        .save(path)
        .unwrap();
}

/// A 40×30 metric ground truth (1..9 m) with holes, and a distorted prediction of it.
fn pair() -> (DepthMap, DepthMap) {
    let (w, h) = (40u32, 30u32);
    let gt: Vec<f32> = (0..w * h)
        .map(|i| {
            if i % 17 == 0 {
                0.0
            } else {
                1.0 + 8.0 * ((i * 7919) % 1000) as f32 / 1000.0
            }
        })
        .collect();
    let pred = gt
        .iter()
        .enumerate()
        .map(|(i, g)| 1.1 * g + 0.2 * ((i % 5) as f32 - 2.0))
        .collect();
    (DepthMap::new(w, h, gt), DepthMap::new(w, h, pred))
}

#[track_caller]
fn assert_metrics(v: &Value, m: &Metrics, rel: f64) {
    for (k, want) in METRIC_NAMES.iter().zip(m.values()) {
        let got = v[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {v}"));
        assert!(
            (got - want).abs() <= rel * want.abs().max(1e-12),
            "{k}: {got} vs {want}"
        );
    }
    assert_eq!(v["valid_pixels"], m.valid_pixels, "{v}");
}

fn lib(pred: &DepthMap, gt: &DepthMap, mask: Option<&Mask>, o: &EvalOptions) -> Metrics {
    evaluate(pred, gt, mask, o).unwrap().metrics
}

#[test]
fn one_pair_reads_tiff_exr_npy_ground_truth_and_matches_the_library() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, pred) = pair();
    let pred_path = dir.path().join("pred.npy");
    write_depth(&pred_path, &pred, DepthFormat::Npy);
    let tif = dir.path().join("gt_depth.tif");
    write_tiff_f32(&tif, &gt);
    let exr = dir.path().join("gt.exr");
    write_depth(&exr, &gt, DepthFormat::Exr);
    let npy = dir.path().join("gt.npy");
    write_depth(&npy, &gt, DepthFormat::Npy);

    for align in [Align::None, Align::Median, Align::ScaleShift] {
        let want = lib(
            &pred,
            &gt,
            None,
            &EvalOptions {
                align,
                ..EvalOptions::default()
            },
        );
        for gt_path in [&tif, &exr, &npy] {
            let v = ok_json(&[
                "--pred",
                p(&pred_path),
                "--gt",
                p(gt_path),
                "--align",
                align.name(),
            ]);
            assert_metrics(&v, &want, 1e-12);
            assert_eq!(v["alignment"]["method"], align.name());
            assert_eq!(v["alignment"]["space"], "depth");
            assert_eq!(v["resized"], Value::Null);
            assert_eq!(v["pred_convention"], "metric");
            assert_eq!(v["gt"], p(gt_path));
            assert!(
                v.get("max_depth").is_none(),
                "unbounded max_depth is omitted: {v}"
            );
        }
    }
    // 966 of 1200 pixels are measured (every 17th is 0 = no measurement).
    let v = ok_json(&["--pred", p(&pred_path), "--gt", p(&tif)]);
    assert_eq!(v["valid_pixels"], 1200 - 71);
}

#[test]
fn png_ground_truth_uses_its_scale_and_predictions_their_convention() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (16u32, 8u32);
    // 16-bit PNG at 1 mm per unit: 1.000 .. 8.999 m.
    let mm: Vec<u16> = (0..w * h).map(|i| 1000 + (i * 63) as u16).collect();
    let png16 = dir.path().join("gt16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, mm.clone())
        .unwrap()
        .save(&png16)
        .unwrap();
    let gt = DepthMap::new(
        w,
        h,
        mm.iter().map(|&u| (f64::from(u) * 0.001) as f32).collect(),
    );

    // An inverse-relative prediction, 8-bit PNG at 1/255 per count: 1/g affinely mapped into
    // (0, 1].
    let inv8: Vec<u8> = gt
        .data
        .iter()
        .map(|g| (255.0 * (1.0 / g - 0.1) / 0.9).round() as u8)
        .collect();
    let pred_png = dir.path().join("pred8.png");
    write_gray8(&pred_png, w, h, &inv8);
    let pred = DepthMap::new(w, h, inv8.iter().map(|&u| f32::from(u) / 255.0).collect());
    let per_255 = (1.0f64 / 255.0).to_string();

    let v = ok_json(&[
        "--pred",
        p(&pred_png),
        "--gt",
        p(&png16),
        "--gt-scale",
        "0.001",
        "--pred-scale",
        &per_255,
        "--pred-convention",
        "inverse-relative",
    ]);
    let o = EvalOptions {
        pred_convention: Convention::InverseRelative,
        ..EvalOptions::default()
    };
    // gt is read as u16 × 0.001 in f64 then stored as f32, as here: agreement to rounding.
    assert_metrics(&v, &lib(&pred, &gt, None, &o), 1e-6);
    assert_eq!(v["alignment"]["method"], "scale-shift");
    assert_eq!(v["alignment"]["space"], "inverse");
    assert_eq!(v["pred_convention"], "inverse-relative");
    // The 8-bit quantisation of the prediction is the only error left after the fit.
    assert!(v["abs_rel"].as_f64().unwrap() < 0.05, "{v}");

    // An integer file says nothing about its unit: no guess, exit 2 naming the flag.
    let no_gt_scale = [
        "--pred",
        p(&pred_png),
        "--gt",
        p(&png16),
        "--pred-scale",
        &per_255,
        "--pred-convention",
        "inverse-relative",
    ];
    let out = run(&no_gt_scale);
    assert_eq!(out.status.code(), Some(2), "{no_gt_scale:?} should exit 2");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--gt-scale") && err.contains("0.001") && err.contains("16-bit PNG"),
        "{err}"
    );
    assert!(out.stdout.is_empty());
    let out = run(&[
        "--pred",
        p(&pred_png),
        "--gt",
        p(&png16),
        "--gt-scale",
        "0.001",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--pred-scale"));

    let bounded = ok_json(&[
        "--pred",
        p(&pred_png),
        "--gt",
        p(&png16),
        "--gt-scale",
        "0.001",
        "--pred-scale",
        &per_255,
        "--pred-convention",
        "inverse-relative",
        "--max-depth",
        "5",
    ]);
    assert!(bounded["valid_pixels"].as_u64().unwrap() < u64::from(w * h));
    assert_eq!(bounded["max_depth"], 5.0);
    assert_eq!(bounded["alignment"]["cap"], 5.0);
}

#[test]
fn mask_and_resizing_from_files() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, pred) = pair();
    let gt_path = dir.path().join("gt.tif");
    write_tiff_f32(&gt_path, &gt);
    // Mask: the left half valid.
    let m: Vec<u8> = (0..40 * 30)
        .map(|i| if i % 40 < 20 { 255 } else { 0 })
        .collect();
    let mask_path = dir.path().join("mask.png");
    write_gray8(&mask_path, 40, 30, &m);
    let pred_path = dir.path().join("pred.npy");
    write_depth(&pred_path, &pred, DepthFormat::Npy);
    let mask = Mask {
        width: 40,
        height: 30,
        valid: m.iter().map(|&v| v != 0).collect(),
    };
    let v = ok_json(&[
        "--pred",
        p(&pred_path),
        "--gt",
        p(&gt_path),
        "--mask",
        p(&mask_path),
    ]);
    assert_metrics(
        &v,
        &lib(&pred, &gt, Some(&mask), &EvalOptions::default()),
        1e-12,
    );
    assert_eq!(v["mask"], p(&mask_path));

    // A half-size prediction is resized and the reply says so.
    let small = DepthMap::new(
        20,
        15,
        (0..300).map(|i| 2.0 + (i % 20) as f32 * 0.1).collect(),
    );
    let small_path = dir.path().join("small.exr");
    write_depth(&small_path, &small, DepthFormat::Exr);
    let v = ok_json(&[
        "--pred",
        p(&small_path),
        "--gt",
        p(&gt_path),
        "--align",
        "median",
    ]);
    assert_eq!(
        v["resized"]["from"],
        serde_json::json!({"width": 20, "height": 15})
    );
    assert_eq!(
        v["resized"]["to"],
        serde_json::json!({"width": 40, "height": 30})
    );
    let o = EvalOptions {
        align: Align::Median,
        ..EvalOptions::default()
    };
    assert_metrics(&v, &lib(&small, &gt, None, &o), 1e-12);

    // A mask of another size is refused.
    let bad_mask = dir.path().join("bad_mask.png");
    write_gray8(&bad_mask, 4, 3, &[255; 12]);
    fails_with(
        &[
            "--pred",
            p(&pred_path),
            "--gt",
            p(&gt_path),
            "--mask",
            p(&bad_mask),
        ],
        "mask is 4×3 but the ground truth is 40×30",
    );
}

#[test]
fn degenerate_and_unreadable_inputs_exit_1_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let zeros = DepthMap::new(8, 8, vec![0.0; 64]);
    let z = dir.path().join("zeros.tif");
    write_tiff_f32(&z, &zeros);
    let (gt, _) = pair();
    let g = dir.path().join("gt.tif");
    write_tiff_f32(&g, &gt);
    let constant = dir.path().join("const.npy");
    write_depth(
        &constant,
        &DepthMap::new(40, 30, vec![0.5; 1200]),
        DepthFormat::Npy,
    );
    let garbage = dir.path().join("garbage.npy");
    std::fs::write(&garbage, b"definitely not a depth map").unwrap();

    fails_with(&["--pred", p(&z), "--gt", p(&z)], "no valid pixel");
    fails_with(
        &[
            "--pred",
            p(&constant),
            "--gt",
            p(&g),
            "--pred-convention",
            "inverse-relative",
        ],
        "singular",
    );
    fails_with(&["--pred", p(&garbage), "--gt", p(&g)], "prediction");
    fails_with(
        &["--pred", p(&dir.path().join("missing.npy")), "--gt", p(&g)],
        "cannot read prediction",
    );
    fails_with(
        &["--pred", p(&g), "--gt", p(&g), "--min-depth", "0"],
        "min_depth",
    );
    // clap rejects unknown values before anything runs (exit 2).
    let out = run(&["--pred", p(&g), "--gt", p(&g), "--align", "sideways"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown align 'sideways'"));
}

/// A FLSea-like folder: `rgb/NNNN.tiff` and `depth/NNNN_depth.tif`, plus one corrupt image and
/// one image with no ground truth.
fn flsea_like(root: &Path, frames: u32) -> (PathBuf, PathBuf, Vec<eval_support::Scene>) {
    let (rgb, depth) = (root.join("rgb"), root.join("depth"));
    std::fs::create_dir_all(&rgb).unwrap();
    std::fs::create_dir_all(&depth).unwrap();
    let scenes: Vec<_> = (0..frames)
        .map(|i| eval_support::scene(72, 48, i))
        .collect();
    for (i, s) in scenes.iter().enumerate() {
        write_tiff_rgb(&rgb.join(format!("{i:04}.tiff")), &s.image);
        write_tiff_f32(&depth.join(format!("{i:04}_depth.tif")), &s.depth);
    }
    std::fs::write(rgb.join("0100.tiff"), b"II*\0 truncated").unwrap();
    write_tiff_f32(&depth.join("0100_depth.tif"), &scenes[0].depth);
    write_tiff_rgb(&rgb.join("0200.tiff"), &scenes[0].image);
    std::fs::write(depth.join("0000_features.csv"), "row,column,depth\n").unwrap();
    (rgb, depth, scenes)
}

/// What the dataset mode must print, computed in-process: shared pipeline + evaluate + mean.
fn expected_rows(
    scenes: &[eval_support::Scene],
    methods: &[Method],
    onnx: Option<&Path>,
) -> Vec<Metrics> {
    let models: Vec<PathBuf> = onnx.into_iter().map(Path::to_path_buf).collect();
    let services = Services::local(1, &models, Default::default()).unwrap();
    let model = onnx.map(|_| services.models().names()[0].clone());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    methods
        .iter()
        .map(|&method| {
            let per: Vec<Metrics> = scenes
                .iter()
                .map(|s| {
                    let o = DepthOptions {
                        model: model.clone(),
                        enhance: EnhanceParams {
                            method,
                            ..EnhanceParams::default()
                        },
                        ..DepthOptions::default()
                    };
                    let pr = rt
                        .block_on(services.predict_image(Arc::new(s.image.clone()), &o))
                        .unwrap();
                    let eo = EvalOptions {
                        pred_convention: pr.info.convention,
                        ..EvalOptions::default()
                    };
                    evaluate(&pr.map, &s.depth, None, &eo).unwrap().metrics
                })
                .collect();
            mean(&per).unwrap()
        })
        .collect()
}

#[test]
fn dataset_mode_prints_table_one_for_a_rendered_flsea_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (rgb, depth, scenes) = flsea_like(dir.path(), 3);

    let v = ok_json(&[
        "--images",
        p(&rgb),
        "--gt",
        p(&depth),
        "--format",
        "json",
        "--workers",
        "2",
    ]);
    assert_eq!(v["pairs"], 3, "{v}");
    let skipped: Vec<(&str, &str)> = v["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap(), s["reason"].as_str().unwrap()))
        .collect();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert_eq!(skipped[0], ("0200.tiff", "no ground truth"));
    assert_eq!(skipped[1].0, "0100.tiff");
    assert!(skipped[1].1.starts_with("image 0100.tiff"), "{skipped:?}");

    let methods = [
        Method::None,
        Method::Whitebalance,
        Method::Ghe,
        Method::Unsharp,
        Method::Fusion,
    ];
    let results = v["results"].as_object().unwrap();
    assert_eq!(results.len(), 5);
    for (method, want) in methods.iter().zip(expected_rows(&scenes, &methods, None)) {
        assert_metrics(&results[method.name()], &want, 1e-12);
    }

    // Markdown, two methods: header, separator, a row each, then the summary.
    let out = run(&[
        "--images",
        p(&rgb),
        "--gt",
        p(&depth),
        "--compare",
        "fusion,none",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let md = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = md.lines().collect();
    assert!(
        lines[0].starts_with("| method | abs_rel | sq_rel | rmse |"),
        "{md}"
    );
    assert!(
        lines[2].starts_with("| fusion |") && lines[3].starts_with("| none |"),
        "{md}"
    );
    assert!(
        md.contains("3 pairs evaluated (means over images), 2 skipped"),
        "{md}"
    );
    // Not a terminal: no progress bar on stderr.
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains("pairs"),
        "progress bar drawn off a TTY"
    );

    // Datasets linked in rather than copied: symbolic links are followed.
    let (lrgb, ldepth) = (
        dir.path().join("linked/rgb"),
        dir.path().join("linked/depth"),
    );
    std::fs::create_dir_all(&lrgb).unwrap();
    std::fs::create_dir_all(&ldepth).unwrap();
    std::os::unix::fs::symlink(rgb.join("0001.tiff"), lrgb.join("0001.tiff")).unwrap();
    std::os::unix::fs::symlink(depth.join("0001_depth.tif"), ldepth.join("0001_depth.tif"))
        .unwrap();
    let v = ok_json(&[
        "--images",
        p(&lrgb),
        "--gt",
        p(&ldepth),
        "--format",
        "json",
        "--compare",
        "none",
    ]);
    assert_eq!(v["pairs"], 1, "{v}");

    // One folder holding both: the `_depth` files are ground truth, not images.
    let mixed = dir.path().join("mixed");
    std::fs::create_dir_all(&mixed).unwrap();
    std::fs::copy(rgb.join("0002.tiff"), mixed.join("0002.tiff")).unwrap();
    std::fs::copy(depth.join("0002_depth.tif"), mixed.join("0002_depth.tif")).unwrap();
    let v = ok_json(&[
        "--images",
        p(&mixed),
        "--gt",
        p(&mixed),
        "--format",
        "json",
        "--compare",
        "none",
    ]);
    assert_eq!(
        (v["pairs"].as_u64(), v["skipped"].as_array().map(Vec::len)),
        (Some(1), Some(0)),
        "{v}"
    );

    // Nothing pairs: exit 1 with the expected layouts named.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_with(
        &["--images", p(&rgb), "--gt", p(&empty)],
        "has ground truth",
    );
    let out = run(&[
        "--images",
        p(&rgb),
        "--gt",
        p(&depth),
        "--compare",
        "none,sharpen",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown enhancement method 'sharpen'"));
}

/// `--model` with the repository's ONNX prior (`models/prior`, the UDepth contract: 640×480 in,
/// 320×240 out, resized back): the rows equal the in-process pipeline with that model. Needs
/// ONNX Runtime (scripts/install-ort.sh), as every ONNX test of the project.
#[test]
fn dataset_mode_runs_an_onnx_model_folder() {
    aquadepth::engine::runtime::ensure().unwrap_or_else(|e| {
        panic!("this test needs ONNX Runtime: {e}\n(install it with scripts/install-ort.sh)")
    });
    let dir = tempfile::tempdir().unwrap();
    let (rgb, depth, scenes) = flsea_like(dir.path(), 2);
    let model_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/prior");
    let methods = [Method::None, Method::Fusion];
    let v = ok_json(&[
        "--images",
        p(&rgb),
        "--gt",
        p(&depth),
        "--format",
        "json",
        "--compare",
        "none,fusion",
        "--model",
        p(&model_dir),
    ]);
    assert_eq!(v["pairs"], 2, "{v}");
    let want = expected_rows(&scenes, &methods, Some(&model_dir));
    for (method, want) in methods.iter().zip(&want) {
        assert_metrics(&v["results"][method.name()], want, 1e-12);
    }
    // The ONNX graph sees the frame at 640×480 and answers at 320×240: not the native prior's
    // numbers, though close to them.
    let native = expected_rows(&scenes, &methods[..1], None);
    assert_ne!(want[0].abs_rel, native[0].abs_rel);

    fails_with(
        &[
            "--images",
            p(&rgb),
            "--gt",
            p(&depth),
            "--model",
            "no-such-model",
        ],
        "neither \"prior\", \"prior-onnx\" nor an existing model folder",
    );
}

/// `aquadepth depth` output of every lossless format, fed back with no parameter.
#[test]
fn depth_outputs_evaluate_with_no_parameters_and_contradictions_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let s = eval_support::scene(48, 32, 3);
    let img = dir.path().join("frame.png");
    s.image.save(&img).unwrap();
    let gt = dir.path().join("gt.tif");
    write_tiff_f32(&gt, &s.depth);
    let mut out = std::collections::BTreeMap::new();
    for ext in ["png", "exr", "npy"] {
        let o = dir.path().join(format!("d.{ext}"));
        let st = bin()
            .args(["depth", p(&img), "-o", p(&o)])
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        out.insert(ext, o);
    }
    let drop_paths = |mut v: Value| {
        let o = v.as_object_mut().unwrap();
        o.remove("pred");
        v
    };
    // exr: no parameter, the same scores as the npy twin with an explicit convention.
    let exr = drop_paths(ok_json(&["--pred", p(&out["exr"]), "--gt", p(&gt)]));
    assert_eq!(exr["pred_convention"], "inverse-relative");
    let npy = drop_paths(ok_json(&[
        "--pred",
        p(&out["npy"]),
        "--gt",
        p(&gt),
        "--pred-convention",
        "inverse-relative",
    ]));
    assert_eq!(exr, npy);
    // png16: no parameter, the same scores as its own values (level / 65535) as npy.
    let png16 = drop_paths(ok_json(&["--pred", p(&out["png"]), "--gt", p(&gt)]));
    assert_eq!(png16["pred_convention"], "inverse-relative");
    let levels = image::open(&out["png"]).unwrap().into_luma16().into_raw();
    let twin = DepthMap::new(
        48,
        32,
        levels
            .iter()
            .map(|&v| (f64::from(v) * (1.0 / 65535.0)) as f32)
            .collect(),
    );
    let twin_path = dir.path().join("twin.npy");
    write_depth(&twin_path, &twin, DepthFormat::Npy);
    let twin = drop_paths(ok_json(&[
        "--pred",
        p(&twin_path),
        "--gt",
        p(&gt),
        "--pred-convention",
        "inverse-relative",
    ]));
    assert_eq!(png16, twin);
    // Contradicting the file is a usage error (exit 2) naming the flag.
    for (flag, value) in [("--pred-convention", "metric"), ("--pred-scale", "0.001")] {
        let o = run(&["--pred", p(&out["png"]), "--gt", p(&gt), flag, value]);
        assert_eq!(o.status.code(), Some(2), "{flag}");
        assert!(String::from_utf8_lossy(&o.stderr).contains(flag), "{flag}");
    }
}
