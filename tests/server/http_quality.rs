//! `POST /evaluate?kind=enhance` (enhancement quality of one upload) and `ancuti` through
//! `/enhance` and `/depth?enhance=`, against an in-process server.

use crate::http_support;

use aquadepth::enhance::{EnhanceParams, Method, enhance};
use aquadepth::eval::quality;
use http_support::{Server, png, problem, scene};
use reqwest::multipart::{Form, Part};

fn image_part(bytes: Vec<u8>) -> Part {
    Part::bytes(bytes).mime_str("image/png").unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_enhance_scores_methods_against_a_reference() {
    let s = Server::start(&[]).await;
    let (w, h) = (64u32, 48u32);
    let img = scene(w, h);
    let reference = enhance(
        &img,
        &EnhanceParams {
            method: Method::Whitebalance,
            ..Default::default()
        },
    )
    .unwrap();
    let form = Form::new()
        .part("image", image_part(png(&img)))
        .part("reference", image_part(png(&reference)));
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("kind", "enhance"), ("compare", "none,whitebalance,ancuti")])
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let text = res.text().await.unwrap();
    let body: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(body["kind"], "enhance");
    assert_eq!(
        (body["width"].clone(), body["height"].clone()),
        (w.into(), h.into())
    );
    assert_eq!(body["reference"], true);
    let results = body["results"].as_object().unwrap();
    assert_eq!(results.len(), 3);
    // Keys in the order asked for.
    let at = |k: &str| text.find(&format!("\"{k}\":{{")).unwrap();
    assert!(
        at("none") < at("whitebalance") && at("whitebalance") < at("ancuti"),
        "{text}"
    );
    // The raw row equals the library's scores; whitebalance equals its reference: PSNR
    // infinite (null), SSIM 1.
    let want = quality::score(&img, Some(&reference)).unwrap();
    assert!((results["none"]["psnr"].as_f64().unwrap() - want.psnr.unwrap()).abs() < 1e-9);
    assert!((results["none"]["ssim"].as_f64().unwrap() - want.ssim.unwrap()).abs() < 1e-9);
    assert!((results["none"]["uiqm"].as_f64().unwrap() - want.uiqm).abs() < 1e-9);
    assert!((results["none"]["uciqe"].as_f64().unwrap() - want.uciqe).abs() < 1e-9);
    assert!(results["whitebalance"]["psnr"].is_null(), "{body}");
    assert_eq!(results["whitebalance"]["ssim"], 1.0);

    // No reference, no method: the upload itself, no-reference scores only.
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("kind", "enhance")])
        .multipart(Form::new().part("image", image_part(png(&img))))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["reference"], false);
    let none = body["results"]["none"].as_object().unwrap();
    assert_eq!(none.len(), 2);
    assert!(
        none.contains_key("uiqm") && none.contains_key("uciqe"),
        "{body}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_enhance_errors() {
    let s = Server::start(&[]).await;
    let img = png(&scene(32, 24));
    let post = |query: Vec<(&'static str, &'static str)>, form: Form| {
        s.client
            .post(s.url("/evaluate"))
            .query(&query)
            .multipart(form)
            .send()
    };
    let one = || Form::new().part("image", image_part(img.clone()));

    let b = problem(post(vec![("kind", "colour")], one()).await.unwrap(), 400).await;
    assert!(b["detail"].as_str().unwrap().contains("colour"), "{b}");
    let b = problem(
        post(vec![("kind", "enhance"), ("align", "median")], one())
            .await
            .unwrap(),
        400,
    )
    .await;
    assert!(b["detail"].as_str().unwrap().contains("align"), "{b}");
    let b = problem(
        post(
            vec![("kind", "enhance"), ("compare", "none,sharpen")],
            one(),
        )
        .await
        .unwrap(),
        400,
    )
    .await;
    assert!(b["detail"].as_str().unwrap().contains("sharpen"), "{b}");
    let gt_only = Form::new().part("ground_truth", image_part(img.clone()));
    let b = problem(post(vec![("kind", "enhance")], gt_only).await.unwrap(), 400).await;
    assert!(
        b["detail"].as_str().unwrap().contains("ground_truth"),
        "{b}"
    );
    let no_image = Form::new().part("reference", image_part(img.clone()));
    let b = problem(
        post(vec![("kind", "enhance")], no_image).await.unwrap(),
        400,
    )
    .await;
    assert!(b["detail"].as_str().unwrap().contains("'image'"), "{b}");
    // A reference of another size, a reference too small for SSIM: 422.
    let mismatched = one().part("reference", image_part(png(&scene(33, 24))));
    let b = problem(
        post(vec![("kind", "enhance")], mismatched).await.unwrap(),
        422,
    )
    .await;
    assert!(b["detail"].as_str().unwrap().contains("33×24"), "{b}");
    let tiny = png(&scene(8, 8));
    let small = Form::new()
        .part("image", image_part(tiny.clone()))
        .part("reference", image_part(tiny));
    let b = problem(post(vec![("kind", "enhance")], small).await.unwrap(), 422).await;
    assert!(b["detail"].as_str().unwrap().contains("11×11"), "{b}");
    // Not an image: 415, and the server keeps answering.
    let junk = Form::new().part("image", Part::bytes(b"not an image".to_vec()));
    let b = problem(post(vec![("kind", "enhance")], junk).await.unwrap(), 415).await;
    assert!(b["detail"].as_str().unwrap().contains("image"), "{b}");
    let res = post(vec![("kind", "enhance")], one()).await.unwrap();
    assert_eq!(res.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ancuti_is_served_by_enhance_and_depth() {
    let s = Server::start(&[]).await;
    let img = scene(48, 36);
    let res = s
        .client
        .post(s.url("/enhance"))
        .query(&[("method", "ancuti")])
        .header("content-type", "image/png")
        .body(png(&img))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["x-enhance-method"], "ancuti");
    let got = image::load_from_memory(&res.bytes().await.unwrap())
        .unwrap()
        .to_rgb8();
    let want = enhance(
        &img,
        &EnhanceParams {
            method: Method::Ancuti,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(got, want);
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("enhance", "ancuti"), ("model", "prior")])
        .header("content-type", "image/png")
        .body(png(&img))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    s.stop().await;
}
