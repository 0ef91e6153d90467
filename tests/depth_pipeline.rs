//! The shared depth operations (src/pipeline.rs) on rendered scenes: the native prior path,
//! sizes, refinement, options and errors.

mod depth_support;

use aquadepth::ErrorKind;
use aquadepth::depth::guided::{GuidedParams, guided_filter};
use aquadepth::depth::prior;
use aquadepth::depth::rmi::luma_map;
use aquadepth::depth::{Convention, DepthMap};
use aquadepth::enhance::{EnhanceParams, Method};
use aquadepth::pipeline::{DepthOptions, OutputSize, Refine, Services};
use depth_support::underwater_scene;
use std::sync::Arc;

fn no_enhance() -> DepthOptions {
    DepthOptions {
        enhance: EnhanceParams {
            method: Method::None,
            ..EnhanceParams::default()
        },
        ..DepthOptions::default()
    }
}

fn assert_close(a: &DepthMap, b: &DepthMap, tol: f32) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let worst = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= tol, "worst difference {worst}");
}

#[tokio::test]
async fn prior_depth_has_the_input_size_and_is_the_guided_prior() {
    let services = Services::local(2, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(200, 150, 1));
    let p = services
        .predict_image(img.clone(), &no_enhance())
        .await
        .unwrap();
    assert_eq!((p.map.width, p.map.height), (200, 150));
    assert_eq!(p.info.model, "prior");
    assert_eq!(p.info.convention, Convention::InverseRelative);
    assert_eq!(p.info.range_max, 1.0);
    assert_eq!((p.info.input_width, p.info.input_height), (200, 150));
    assert_eq!((p.info.model_width, p.info.model_height), (200, 150));
    assert_eq!(p.info.refine, Refine::Guided);
    let expect = guided_filter(
        &luma_map(&img),
        &prior::prior(&img),
        GuidedParams::default(),
    )
    .unwrap();
    assert_close(&p.map, &expect, 0.0);
    let (lo, hi) = expect.finite_range().unwrap();
    assert_eq!((p.info.min, p.info.max), (lo, hi));
    // Nearer (the box in the middle, less water) is larger than the far top of the scene.
    assert!(p.map.get(100, 90) > p.map.get(100, 5));
}

#[tokio::test]
async fn prior_size_model_is_its_native_input_resolution() {
    let services = Services::local(1, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(64, 48, 2));
    let opts = DepthOptions {
        size: OutputSize::Model,
        ..no_enhance()
    };
    let p = services.predict_image(img, &opts).await.unwrap();
    assert_eq!((p.map.width, p.map.height), (64, 48));
}

#[tokio::test]
async fn refine_none_returns_the_raw_prior() {
    let services = Services::local(1, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(50, 40, 3));
    let opts = DepthOptions {
        refine: Refine::None,
        ..no_enhance()
    };
    let p = services.predict_image(img.clone(), &opts).await.unwrap();
    assert_eq!(p.map, prior::prior(&img));
    assert_eq!(p.info.refine, Refine::None);
}

#[tokio::test]
async fn guided_parameters_reach_the_filter() {
    let services = Services::local(1, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(50, 40, 4));
    let gp = GuidedParams {
        radius: 2,
        eps: 0.1,
    };
    let opts = DepthOptions {
        guided: gp,
        ..no_enhance()
    };
    let p = services.predict_image(img.clone(), &opts).await.unwrap();
    let expect = guided_filter(&luma_map(&img), &prior::prior(&img), gp).unwrap();
    assert_close(&p.map, &expect, 0.0);
}

#[tokio::test]
async fn unknown_model_is_not_found() {
    let services = Services::local(1, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(8, 8, 5));
    let opts = DepthOptions {
        model: Some("no-such-model".into()),
        ..no_enhance()
    };
    let err = services.predict_image(img, &opts).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::NotFound);
    assert_eq!(err.kind.status(), 404);
    assert!(err.detail.contains("no-such-model"), "{}", err.detail);
}

#[tokio::test]
async fn bad_parameters_are_400_before_any_work() {
    let services = Services::local(1, &[], Default::default()).unwrap();
    let img = Arc::new(underwater_scene(8, 8, 6));
    let opts = DepthOptions {
        guided: GuidedParams {
            radius: 4,
            eps: -1.0,
        },
        ..no_enhance()
    };
    let err = services
        .predict_image(img.clone(), &opts)
        .await
        .unwrap_err();
    assert_eq!(err.kind, ErrorKind::BadParameter);
    let opts = DepthOptions {
        model: Some(String::new()),
        ..no_enhance()
    };
    assert_eq!(
        services.predict_image(img, &opts).await.unwrap_err().kind,
        ErrorKind::BadParameter
    );
    assert_eq!(
        "sharp".parse::<Refine>().unwrap_err().kind,
        ErrorKind::BadParameter
    );
    assert_eq!(
        "huge".parse::<OutputSize>().unwrap_err().kind,
        ErrorKind::BadParameter
    );
    assert_eq!("none".parse::<Refine>().unwrap(), Refine::None);
    assert_eq!("model".parse::<OutputSize>().unwrap(), OutputSize::Model);
}
