//! The ONNX path of the shared depth operations, on the repository's `models/prior`
//! (`prior-onnx`): it must agree with the native prior computed the same way, refine with the
//! right guide, resize to the requested size, and report failed models as 503.
//!
//! Needs ONNX Runtime (scripts/install-ort.sh); without it these tests fail with that remedy.

use crate::depth_support;

use aquadepth::ErrorKind;
use aquadepth::depth::guided::{GuidedParams, guided_filter};
use aquadepth::depth::prior::onnx_prior_reference;
use aquadepth::depth::resize::{downsample2x2_mean, resize_map};
use aquadepth::depth::rmi::prepare_input;
use aquadepth::depth::{Convention, DepthMap, InputSpace};
use aquadepth::engine::{PoolConfig, runtime};
use aquadepth::enhance::{EnhanceParams, Method};
use aquadepth::pipeline::{DepthOptions, OutputSize, Refine, Services};
use depth_support::underwater_scene;
use std::path::PathBuf;
use std::sync::Arc;

fn require_ort() {
    if let Err(e) = runtime::ensure() {
        panic!("this test needs ONNX Runtime: {e}\n(install it with scripts/install-ort.sh)");
    }
}

fn repo_prior() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/prior")
}

fn services() -> Services {
    require_ort();
    let pool = PoolConfig {
        workers: Some(1),
        ..PoolConfig::default()
    };
    let s = Services::local(1, &[repo_prior()], pool).unwrap();
    assert!(s.models().ready().is_ok(), "{:?}", s.models().ready());
    s
}

fn opts(refine: Refine, size: OutputSize) -> DepthOptions {
    DepthOptions {
        model: Some("prior-onnx".into()),
        enhance: EnhanceParams {
            method: Method::None,
            ..EnhanceParams::default()
        },
        refine,
        size,
        ..DepthOptions::default()
    }
}

fn worst(a: &DepthMap, b: &DepthMap) -> f32 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[tokio::test]
async fn onnx_prior_raw_output_equals_the_native_prior_computed_the_same_way() {
    let s = services();
    for (w, h) in [(640, 480), (800, 600), (333, 251)] {
        let img = Arc::new(underwater_scene(w, h, u64::from(w)));
        let p = s
            .predict_image(img.clone(), &opts(Refine::None, OutputSize::Model))
            .await
            .unwrap();
        assert_eq!((p.map.width, p.map.height), (320, 240));
        assert_eq!(p.info.model, "prior-onnx");
        assert_eq!(p.info.convention, Convention::InverseRelative);
        assert_eq!((p.info.model_width, p.info.model_height), (320, 240));
        assert_eq!((p.info.input_width, p.info.input_height), (w, h));
        // The png16 scale is the manifest's value_range max.
        assert!((p.info.range_max - 0.959527).abs() < 1e-6);
        let reference = onnx_prior_reference(&img).unwrap();
        let d = worst(&p.map, &reference);
        assert!(d <= 1e-5, "{w}×{h}: worst difference {d}");
        assert!(p.timings.infer > std::time::Duration::ZERO);
    }
}

#[tokio::test]
async fn onnx_refinement_uses_the_model_inputs_luma_at_output_resolution() {
    let s = services();
    let img = Arc::new(underwater_scene(700, 500, 8));
    let p = s
        .predict_image(img.clone(), &opts(Refine::Guided, OutputSize::Model))
        .await
        .unwrap();
    let input = prepare_input(&img, InputSpace::Rmi, 640, 480).unwrap();
    let guide = downsample2x2_mean(&input.luma()).unwrap();
    let expect = guided_filter(
        &guide,
        &onnx_prior_reference(&img).unwrap(),
        GuidedParams::default(),
    )
    .unwrap();
    let d = worst(&p.map, &expect);
    assert!(d <= 1e-4, "worst difference {d}");
    // Refinement changed the map (it is not a no-op on a textured scene).
    let raw = onnx_prior_reference(&img).unwrap();
    assert!(worst(&p.map, &raw) > 1e-3);
}

#[tokio::test]
async fn onnx_size_input_resizes_to_the_upload() {
    let s = services();
    let img = Arc::new(underwater_scene(500, 375, 9));
    let p = s
        .predict_image(img.clone(), &opts(Refine::None, OutputSize::Input))
        .await
        .unwrap();
    assert_eq!((p.map.width, p.map.height), (500, 375));
    assert_eq!((p.info.width, p.info.height), (500, 375));
    let expect = resize_map(&onnx_prior_reference(&img).unwrap(), 500, 375).unwrap();
    assert!(worst(&p.map, &expect) <= 1e-5);
    let (lo, hi) = p.map.finite_range().unwrap();
    assert_eq!((p.info.min, p.info.max), (lo, hi));
}

#[tokio::test]
async fn a_model_that_failed_to_load_is_unavailable_and_others_still_serve() {
    require_ort();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("manifest.toml"),
        r#"name = "broken"
file = "missing.onnx"
input = "input"
output = "output"
input_space = "rmi"
input_size = [640, 480]
output_size = [320, 240]
value_range = [0.0, 1.0]
convention = "inverse-relative"
dynamic_batch = true
"#,
    )
    .unwrap();
    let pool = PoolConfig {
        workers: Some(1),
        ..PoolConfig::default()
    };
    let s = Services::local(1, &[dir.path().to_path_buf(), repo_prior()], pool).unwrap();
    let img = Arc::new(underwater_scene(64, 48, 1));
    let mut o = opts(Refine::None, OutputSize::Model);
    o.model = Some("broken".into());
    let err = s.predict_image(img.clone(), &o).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::Unavailable);
    assert_eq!(err.kind.status(), 503);
    assert!(err.detail.contains("missing.onnx"), "{}", err.detail);
    o.model = Some("prior-onnx".into());
    assert!(s.predict_image(img.clone(), &o).await.is_ok());
    o.model = Some("prior".into());
    assert!(s.predict_image(img, &o).await.is_ok());
}
