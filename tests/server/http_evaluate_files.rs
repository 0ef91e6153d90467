//! `/depth` outputs fed back to `/evaluate` (issue 12): png16 and exr state their convention
//! and scale, so they score with no parameter exactly like the same values sent as `.npy`
//! with explicit parameters; unitless ground truth and contradicting parameters are 422s
//! that name the parameter.

use crate::http_support::{Server, gt_png16_mm, npy_f32, png, problem, scene};
use reqwest::multipart::{Form, Part};

const METRICS: [&str; 10] = [
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "log10",
    "silog",
    "delta1",
    "delta2",
    "delta3",
    "valid_pixels",
];

async fn depth_of(s: &Server, img: &[u8], format: &str) -> Vec<u8> {
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("format", format)])
        .header("content-type", "image/png")
        .body(img.to_vec())
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    res.bytes().await.unwrap().to_vec()
}

async fn evaluate(
    s: &Server,
    gt: &[u8],
    pred: Vec<u8>,
    query: &[(&str, &str)],
) -> reqwest::Response {
    let form = Form::new()
        .part("ground_truth", Part::bytes(gt.to_vec()))
        .part("prediction", Part::bytes(pred));
    s.client
        .post(s.url("/evaluate"))
        .query(query)
        .multipart(form)
        .send()
        .await
        .unwrap()
}

async fn ok(res: reqwest::Response) -> serde_json::Value {
    assert_eq!(res.status(), 200);
    res.json().await.unwrap()
}

fn same_scores(a: &serde_json::Value, b: &serde_json::Value) {
    for k in METRICS {
        assert_eq!(a[k], b[k], "{k}: {a} vs {b}");
    }
    assert_eq!(a["alignment"], b["alignment"]);
    assert_eq!(a["pred_convention"], b["pred_convention"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn depth_outputs_evaluate_with_no_parameters() {
    let s = Server::start(&[]).await;
    let (w, h) = (64u32, 48u32);
    let img = png(&scene(w, h));
    let gt = gt_png16_mm(w, h);
    let mm = [("gt_scale", "0.001")];

    // png16: no pred_scale, no pred_convention.
    let png16 = depth_of(&s, &img, "png16").await;
    let got = ok(evaluate(&s, &gt, png16.clone(), &mm).await).await;
    assert_eq!(got["pred_convention"], "inverse-relative");
    assert_eq!(got["alignment"]["space"], "inverse");
    assert!(got["alignment"]["cap"].as_f64().is_some(), "{got}");
    // Its npy twin: the png16 values (level / 65535), explicit convention.
    let levels = image::load_from_memory(&png16)
        .unwrap()
        .into_luma16()
        .into_raw();
    let twin: Vec<f32> = levels
        .iter()
        .map(|&v| (f64::from(v) * (1.0 / 65535.0)) as f32)
        .collect();
    let want = ok(evaluate(
        &s,
        &gt,
        npy_f32(w, h, &twin),
        &[
            ("gt_scale", "0.001"),
            ("pred_convention", "inverse-relative"),
        ],
    )
    .await)
    .await;
    same_scores(&got, &want);
    // The same png16 with the parameters spelled out agrees too.
    let spelled = ok(evaluate(
        &s,
        &gt,
        png16.clone(),
        &[
            ("gt_scale", "0.001"),
            ("pred_scale", "1.5259e-5"),
            ("pred_convention", "inverse-relative"),
        ],
    )
    .await)
    .await;
    same_scores(&spelled, &want);

    // exr (lossless): exactly the npy output with an explicit convention.
    let exr = depth_of(&s, &img, "exr").await;
    let npy = depth_of(&s, &img, "npy").await;
    let got = ok(evaluate(&s, &gt, exr, &mm).await).await;
    let want = ok(evaluate(
        &s,
        &gt,
        npy,
        &[
            ("gt_scale", "0.001"),
            ("pred_convention", "inverse-relative"),
        ],
    )
    .await)
    .await;
    same_scores(&got, &want);

    // A png16 output as ground truth is refused: it is not metric.
    let body = problem(evaluate(&s, &png16, png16.clone(), &[]).await, 422).await;
    assert!(
        body["detail"].as_str().unwrap().contains("ground_truth"),
        "{body}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unitless_ground_truth_and_contradictions_are_422() {
    let s = Server::start(&[]).await;
    let (w, h) = (32u32, 24u32);
    let img = png(&scene(w, h));
    let gt = gt_png16_mm(w, h);
    let png16 = depth_of(&s, &img, "png16").await;

    // A 16-bit PNG of millimetres with no gt_scale: no guess.
    let body = problem(evaluate(&s, &gt, png16.clone(), &[]).await, 422).await;
    let detail = body["detail"].as_str().unwrap();
    assert!(
        detail.contains("gt_scale") && detail.contains("0.001"),
        "{body}"
    );
    // pred_scale 1000× off, or the wrong convention: the file says otherwise.
    let body = problem(
        evaluate(
            &s,
            &gt,
            png16.clone(),
            &[("gt_scale", "0.001"), ("pred_scale", "0.001")],
        )
        .await,
        422,
    )
    .await;
    assert!(
        body["detail"].as_str().unwrap().contains("pred_scale"),
        "{body}"
    );
    let body = problem(
        evaluate(
            &s,
            &gt,
            png16.clone(),
            &[("gt_scale", "0.001"), ("pred_convention", "metric")],
        )
        .await,
        422,
    )
    .await;
    assert!(
        body["detail"].as_str().unwrap().contains("pred_convention"),
        "{body}"
    );
    // A foreign integer prediction needs pred_scale.
    let body = problem(
        evaluate(&s, &gt, gt.clone(), &[("gt_scale", "0.001")]).await,
        422,
    )
    .await;
    assert!(
        body["detail"].as_str().unwrap().contains("pred_scale"),
        "{body}"
    );
    // And the service is fine afterwards.
    let v = ok(evaluate(
        &s,
        &gt,
        gt.clone(),
        &[("gt_scale", "0.001"), ("pred_scale", "0.001")],
    )
    .await)
    .await;
    assert_eq!(v["abs_rel"], 0.0);
    s.stop().await;
}
