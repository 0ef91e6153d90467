//! The shared depth operations (src/pipeline.rs) on rendered scenes: the native prior path,
//! sizes, refinement, options and errors.

use crate::depth_support;

use aquadepth::ErrorKind;
use aquadepth::depth::guided::{GuidedParams, guided_filter};
use aquadepth::depth::prior;
use aquadepth::depth::rmi::luma_map;
use aquadepth::depth::{Convention, DepthMap};
use aquadepth::engine::PoolConfig;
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
    let services = Services::local(2, &[], PoolConfig::default()).unwrap();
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
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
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
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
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
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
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
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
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
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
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

#[tokio::test]
async fn default_options_enhance_with_fusion_before_the_prior() {
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let img = Arc::new(underwater_scene(120, 90, 7));
    let p = services
        .predict_image(img.clone(), &DepthOptions::default())
        .await
        .unwrap();
    assert_eq!(p.info.enhance, Method::Fusion);
    let seen = aquadepth::enhance::enhance(&img, &EnhanceParams::default()).unwrap();
    let expect = guided_filter(
        &luma_map(&seen),
        &prior::prior(&seen),
        GuidedParams::default(),
    )
    .unwrap();
    assert_close(&p.map, &expect, 0.0);
    // Enhancement changes the answer on a cast scene.
    let raw = services.predict_image(img, &no_enhance()).await.unwrap();
    assert!(
        p.map
            .data
            .iter()
            .zip(&raw.map.data)
            .any(|(a, b)| (a - b).abs() > 1e-3)
    );
}

#[tokio::test]
async fn depth_decodes_predicts_and_encodes_with_timings() {
    use aquadepth::codec::{self, DecodeLimits, DepthFormat, ImageFormat};
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let img = underwater_scene(80, 60, 8);
    let png = codec::encode_image(&img, ImageFormat::Png).unwrap();
    let out = services
        .depth(png.clone().into(), &no_enhance(), DepthFormat::Npy)
        .await
        .unwrap();
    assert_eq!(out.content_type, "application/x-npy");
    assert_eq!((out.info.width, out.info.height), (80, 60));
    let map = codec::decode_depth(&out.bytes, 1.0, &DecodeLimits::default()).unwrap();
    let expect = guided_filter(
        &luma_map(&img),
        &prior::prior(&img),
        GuidedParams::default(),
    )
    .unwrap();
    assert_close(&map, &expect, 0.0);
    assert!(out.timings.decode > std::time::Duration::ZERO);
    assert!(out.timings.infer > std::time::Duration::ZERO);
    assert!(out.timings.postprocess > std::time::Duration::ZERO);
    assert!(out.timings.encode > std::time::Duration::ZERO);
    assert_eq!(out.timings.preprocess, std::time::Duration::ZERO);
    let png16 = services
        .depth(png.into(), &no_enhance(), DepthFormat::Png16)
        .await
        .unwrap();
    assert_eq!(png16.content_type, "image/png");
    assert_eq!(png16.info.range_max, 1.0);
}

#[tokio::test]
async fn undecodable_bytes_are_415_and_the_next_request_still_works() {
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let err = services
        .predict(b"not an image".to_vec().into(), &no_enhance())
        .await
        .unwrap_err();
    assert_eq!(err.kind, ErrorKind::UnsupportedMedia);
    let img = underwater_scene(16, 16, 9);
    let png = aquadepth::codec::encode_image(&img, aquadepth::codec::ImageFormat::Png).unwrap();
    assert!(services.predict(png.into(), &no_enhance()).await.is_ok());
}

#[tokio::test]
async fn a_job_that_waits_past_the_queue_timeout_is_504() {
    use aquadepth::codec::DecodeLimits;
    use aquadepth::pipeline::CpuPool;
    use std::time::{Duration, Instant};
    let cpu = Arc::new(CpuPool::new("cpu-test", 1, 4).unwrap());
    let services = Services::new(
        cpu.clone(),
        DecodeLimits::default(),
        Duration::from_millis(20),
        None,
    );
    // Occupy the only worker well past the timeout.
    let busy = {
        let cpu = cpu.clone();
        tokio::spawn(async move {
            cpu.run(Instant::now() + Duration::from_secs(5), || {
                std::thread::sleep(Duration::from_millis(300))
            })
            .await
        })
    };
    tokio::time::sleep(Duration::from_millis(50)).await;
    let img = Arc::new(underwater_scene(16, 16, 10));
    let err = services
        .predict_image(img.clone(), &no_enhance())
        .await
        .unwrap_err();
    assert_eq!(err.kind, ErrorKind::Timeout);
    assert_eq!(err.kind.status(), 504);
    busy.await.unwrap().unwrap();
    assert!(services.predict_image(img, &no_enhance()).await.is_ok());
}
