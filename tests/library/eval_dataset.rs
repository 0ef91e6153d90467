//! The dataset mode's pure parts: pairing by stem, the Table-I runner with injected loaders
//! and predictors, and the Markdown/JSON renderings.

use aquadepth::depth::{Convention, DepthMap};
use aquadepth::enhance::Method;
use aquadepth::eval::dataset::{self, DEFAULT_METHODS, Pair, Prediction, Sample, pair_by_stem};
use aquadepth::eval::{Align, EvalOptions, evaluate, table};
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::eval_support;

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

#[test]
fn pairs_flsea_usod_and_originals_by_stem() {
    let images = names(&[
        "0003.tiff",
        "0001.tiff",
        "16233051861828957.tiff",
        "usod_17.png",
        "notes.txt",
        "lonely.jpg",
    ]);
    let gts = names(&[
        "0001_depth.tif",
        "0003_depth.tif",
        "16233051861828957_SeaErra_abs_depth.tif",
        "usod_17.png",
        "0001_features.csv",
        "orphan_depth.tif",
    ]);
    let p = pair_by_stem(&images, &gts);
    let got: Vec<(&str, &str)> = p
        .pairs
        .iter()
        .map(|p| (p.image.as_str(), p.gt.as_str()))
        .collect();
    assert_eq!(
        got,
        vec![
            ("0001.tiff", "0001_depth.tif"),
            ("0003.tiff", "0003_depth.tif"),
            (
                "16233051861828957.tiff",
                "16233051861828957_SeaErra_abs_depth.tif"
            ),
            ("usod_17.png", "usod_17.png"),
        ]
    );
    assert_eq!(p.pairs[0].stem, "0001");
    // The text file is not an image; the JPEG has no ground truth and is reported.
    assert_eq!(p.unmatched.len(), 1);
    assert_eq!(p.unmatched[0].name, "lonely.jpg");
    assert_eq!(p.unmatched[0].reason, "no ground truth");
}

#[test]
fn ambiguous_ground_truth_is_reported_not_guessed() {
    let p = pair_by_stem(&names(&["7.png"]), &names(&["7.png", "7_depth.tif"]));
    assert!(p.pairs.is_empty());
    assert!(
        p.unmatched[0].reason.starts_with("ambiguous ground truth"),
        "{:?}",
        p.unmatched
    );
    assert!(p.unmatched[0].reason.contains("7_depth.tif"));
}

#[test]
fn extension_case_does_not_matter() {
    let p = pair_by_stem(&names(&["A.PNG"]), &names(&["A_depth.TIF"]));
    assert_eq!(p.pairs.len(), 1);
}

/// A synthetic "dataset": each image is just its ground truth here; the predictor maps it to an
/// inverse-relative prediction whose quality depends on the method.
fn gt_for(stem: &str) -> Result<DepthMap, String> {
    let k: f32 = stem.parse().map_err(|_| format!("cannot read {stem}"))?;
    let data = (0..64).map(|i| 1.0 + 0.1 * i as f32 + k).collect();
    Ok(DepthMap::new(8, 8, data))
}

fn pair(stem: &str) -> Pair {
    Pair {
        stem: stem.into(),
        image: format!("{stem}.png"),
        gt: format!("{stem}_depth.tif"),
    }
}

fn load(p: &Pair) -> Result<Sample<DepthMap>, String> {
    let gt = gt_for(&p.stem)?;
    Ok(Sample {
        image: gt.clone(),
        gt,
        mask: None,
    })
}

/// `fusion` predicts the exact inverse depth (perfect after alignment); `none` adds a
/// pixel-dependent distortion; `ghe` fails on image "2"; others return a prediction at half
/// the resolution.
fn predict(img: &DepthMap, m: Method) -> Result<Prediction, String> {
    let inv: Vec<f32> = img.data.iter().map(|g| 1.0 / g).collect();
    let map = match m {
        Method::Fusion => DepthMap::new(8, 8, inv),
        Method::None => DepthMap::new(
            8,
            8,
            inv.iter()
                .enumerate()
                .map(|(i, v)| v * (1.0 + 0.3 * ((i % 3) as f32)))
                .collect(),
        ),
        Method::Ghe if img.data[0] == 3.0 => return Err("model failed".into()),
        _ => DepthMap::new(
            4,
            4,
            (0..16).map(|i| inv[(i / 4) * 16 + (i % 4) * 2]).collect(),
        ),
    };
    Ok(Prediction {
        map,
        convention: Convention::InverseRelative,
    })
}

#[test]
fn runner_scores_every_method_and_means_over_images() {
    let pairs: Vec<Pair> = ["0", "1", "2"].iter().map(|s| pair(s)).collect();
    let opts = EvalOptions {
        align: Align::Auto,
        ..EvalOptions::default()
    };
    let done = AtomicUsize::new(0);
    let methods = [Method::None, Method::Fusion];
    let report = dataset::run(&pairs, &methods, &opts, load, predict, || {
        done.fetch_add(1, Ordering::Relaxed);
    });
    assert_eq!(done.load(Ordering::Relaxed), 3);
    assert_eq!(report.pairs, 3);
    assert!(report.skipped.is_empty());
    assert_eq!(
        report.results.iter().map(|r| r.0).collect::<Vec<_>>(),
        methods
    );
    let fusion = report.results[1].1;
    assert!(fusion.abs_rel < 1e-6 && fusion.delta1 == 1.0, "{fusion:?}");
    assert_eq!(fusion.valid_pixels, 3 * 64);

    // The `none` row is the mean of the three per-image evaluations.
    let per_image: Vec<f64> = pairs
        .iter()
        .map(|p| {
            let s = load(p).unwrap();
            let pr = predict(&s.image, Method::None).unwrap();
            let o = EvalOptions {
                pred_convention: pr.convention,
                ..opts
            };
            evaluate(&pr.map, &s.gt, None, &o).unwrap().metrics.abs_rel
        })
        .collect();
    let expect = per_image.iter().sum::<f64>() / 3.0;
    let none = report.results[0].1;
    assert!(
        (none.abs_rel - expect).abs() < 1e-15,
        "{} vs {expect}",
        none.abs_rel
    );
    assert!(
        none.abs_rel > 0.01,
        "the distorted method must score worse: {none:?}"
    );
}

#[test]
fn unreadable_and_failing_pairs_are_skipped_for_every_method() {
    let pairs = vec![pair("0"), pair("x"), pair("2"), pair("1")];
    let report = dataset::run(
        &pairs,
        &DEFAULT_METHODS,
        &EvalOptions::default(),
        load,
        predict,
        || {},
    );
    // "x" cannot load, "2" fails for ghe: both are left out of every row.
    assert_eq!(report.pairs, 2);
    let skipped: Vec<(&str, &str)> = report
        .skipped
        .iter()
        .map(|s| (s.name.as_str(), s.reason.as_str()))
        .collect();
    assert_eq!(
        skipped,
        vec![("x.png", "cannot read x"), ("2.png", "ghe: model failed")]
    );
    assert_eq!(report.results.len(), DEFAULT_METHODS.len());
    for (_, m) in &report.results {
        assert_eq!(m.valid_pixels, 2 * 64);
    }
}

#[test]
fn ground_truth_without_valid_pixels_skips_the_pair_with_the_reason() {
    let pairs = vec![pair("0"), pair("1")];
    let load = |p: &Pair| -> Result<Sample<DepthMap>, String> {
        let mut s = load(p)?;
        if p.stem == "1" {
            s.gt.data.iter_mut().for_each(|v| *v = 0.0);
        }
        Ok(s)
    };
    let report = dataset::run(
        &pairs,
        &[Method::Fusion],
        &EvalOptions::default(),
        load,
        predict,
        || {},
    );
    assert_eq!(report.pairs, 1);
    assert_eq!(report.skipped[0].name, "1.png");
    assert!(
        report.skipped[0]
            .reason
            .starts_with("fusion: no valid pixel"),
        "{:?}",
        report.skipped
    );
}

#[test]
fn renders_table_one_as_markdown_and_json() {
    let pairs: Vec<Pair> = ["0", "1", "x"].iter().map(|s| pair(s)).collect();
    let methods = [Method::None, Method::Unsharp, Method::Fusion];
    let report = dataset::run(
        &pairs,
        &methods,
        &EvalOptions::default(),
        load,
        predict,
        || {},
    );

    let md = table::markdown(&report);
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(
        lines[0],
        "| method | abs_rel | sq_rel | rmse | rmse_log | log10 | silog | delta1 | delta2 | delta3 |"
    );
    assert_eq!(
        lines[1],
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    assert!(lines[2].starts_with("| none | "), "{md}");
    assert!(lines[3].starts_with("| unsharp | "), "{md}");
    // fusion is perfect: best (bold) in every column.
    assert!(lines[4].starts_with("| fusion | **0.0000** |"), "{md}");
    assert!(lines[4].ends_with("**1.0000** |"), "{md}");
    assert!(
        md.contains("2 pairs evaluated (means over images), 1 skipped"),
        "{md}"
    );
    assert!(md.contains("- skipped x.png: cannot read x"), "{md}");

    let v: serde_json::Value = serde_json::from_str(&table::json(&report)).unwrap();
    assert_eq!(v["pairs"], 2);
    assert_eq!(v["skipped"][0]["name"], "x.png");
    assert_eq!(v["skipped"][0]["reason"], "cannot read x");
    let keys: Vec<&String> = v["results"].as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 3);
    assert_eq!(v["results"]["fusion"]["delta1"], 1.0);
    assert_eq!(v["results"]["none"]["valid_pixels"], 128);
    // The method order is kept in the text.
    let text = table::json(&report);
    let (a, b, c) = (
        text.find("\"none\"").unwrap(),
        text.find("\"unsharp\"").unwrap(),
        text.find("\"fusion\"").unwrap(),
    );
    assert!(a < b && b < c);
}

/// The runner on the real shared pipeline (native prior, every default enhancement) over
/// rendered frames, through the library: the same wiring as `aquadepth evaluate --images`.
#[test]
fn runner_on_the_real_prior_pipeline_over_rendered_frames() {
    use aquadepth::enhance::EnhanceParams;
    use aquadepth::pipeline::{DepthOptions, Services};
    use std::sync::Arc;

    let services = Services::local(2, &[], Default::default()).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let scenes: Vec<eval_support::Scene> = (0..3).map(|i| eval_support::scene(96, 64, i)).collect();
    let pairs: Vec<Pair> = (0..3).map(|i| pair(&i.to_string())).collect();
    let load = |p: &Pair| -> Result<Sample<Arc<image::RgbImage>>, String> {
        let s = &scenes[p.stem.parse::<usize>().unwrap()];
        Ok(Sample {
            image: Arc::new(s.image.clone()),
            gt: s.depth.clone(),
            mask: None,
        })
    };
    let predict = |img: &Arc<image::RgbImage>, method: Method| -> Result<Prediction, String> {
        let o = DepthOptions {
            enhance: EnhanceParams {
                method,
                ..EnhanceParams::default()
            },
            ..DepthOptions::default()
        };
        let p = rt
            .block_on(services.predict_image(img.clone(), &o))
            .map_err(|e| e.to_string())?;
        Ok(Prediction {
            map: p.map,
            convention: p.info.convention,
        })
    };
    let report = dataset::run(
        &pairs,
        &DEFAULT_METHODS,
        &EvalOptions::default(),
        load,
        predict,
        || {},
    );
    assert!(report.skipped.is_empty(), "{:?}", report.skipped);
    assert_eq!(report.pairs, 3);
    assert_eq!(report.results.len(), 5);
    // The zero corner (no measurement) is excluded: 96·64 − 12·8 valid pixels per frame.
    let valid = 3 * (96 * 64 - 12 * 8);
    for (method, m) in &report.results {
        assert_eq!(m.valid_pixels, valid, "{method}");
        assert!(m.values().iter().all(|v| v.is_finite()), "{method}: {m:?}");
        assert!(m.delta3 > 0.0 && m.delta3 <= 1.0, "{method}: {m:?}");
    }
    // On a raw rendered frame the prior is monotone in depth, so after the inverse-space fit
    // it must rank and scale the scene well; a flipped convention would not.
    let raw = report.results[0].1;
    eprintln!("raw prior on rendered frames: {raw:?}");
    assert!(raw.abs_rel < 0.25 && raw.delta1 > 0.6, "{raw:?}");
}

#[test]
fn one_folder_holding_images_and_ground_truth() {
    let files = names(&[
        "0001.png",
        "0001_depth.png",
        "0002.tiff",
        "0002_depth.tif",
        "0003.png",
        "x.csv",
    ]);
    let p = dataset::pair_in_one_folder(&files);
    let got: Vec<(&str, &str)> = p
        .pairs
        .iter()
        .map(|p| (p.image.as_str(), p.gt.as_str()))
        .collect();
    assert_eq!(
        got,
        vec![
            ("0001.png", "0001_depth.png"),
            ("0002.tiff", "0002_depth.tif")
        ]
    );
    // The ground-truth files are not reported as images without ground truth; 0003 is.
    let unmatched: Vec<&str> = p.unmatched.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(unmatched, vec!["0003.png"]);
}

#[test]
fn far_capped_pixels_are_summed_per_method_and_reported() {
    let pairs = vec![pair("0"), pair("1")];
    // `none`: the first two pixels "beyond infinity" (zero or negative inverse depth) under
    // align none; otherwise 0.1 % nearer than the truth, so nothing else reaches the cap.
    let predict = |img: &DepthMap, m: Method| -> Result<Prediction, String> {
        let mut inv: Vec<f32> = img.data.iter().map(|g| 1.001 / g).collect();
        if m == Method::None {
            inv[0] = -1.0;
            inv[1] = 0.0;
        }
        Ok(Prediction {
            map: DepthMap::new(8, 8, inv),
            convention: Convention::InverseRelative,
        })
    };
    let opts = EvalOptions {
        align: Align::None,
        ..EvalOptions::default()
    };
    let report = dataset::run(
        &pairs,
        &[Method::None, Method::Fusion],
        &opts,
        load,
        predict,
        || {},
    );
    assert_eq!(report.capped, vec![4, 0]);
    // Scored at the cap (the largest ground truth, 7.3 m for image 0), not at min_depth.
    let one = evaluate(
        &predict(&gt_for("0").unwrap(), Method::None).unwrap().map,
        &gt_for("0").unwrap(),
        None,
        &EvalOptions {
            pred_convention: Convention::InverseRelative,
            ..opts
        },
    )
    .unwrap();
    let g: Vec<f64> = gt_for("0")
        .unwrap()
        .data
        .iter()
        .map(|&v| f64::from(v))
        .collect();
    let cap = g.iter().copied().fold(f64::MIN, f64::max);
    assert_eq!(one.alignment.cap, Some(cap));
    // The two capped pixels are off by |g − cap| / g, the others by 0.1 %.
    let want = ((cap - g[0]) / g[0] + (cap - g[1]) / g[1] + 62.0 * (1.0 - 1.0 / 1.001)) / 64.0;
    assert!(
        (one.metrics.abs_rel - want).abs() < 1e-6,
        "{} vs {want}",
        one.metrics.abs_rel
    );
    let md = table::markdown(&report);
    assert!(md.contains("summed over pairs: none 4, fusion 0"), "{md}");
    let v: serde_json::Value = serde_json::from_str(&table::json(&report)).unwrap();
    assert_eq!(v["capped"], serde_json::json!({"none": 4, "fusion": 0}));
}
