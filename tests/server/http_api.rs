//! The inference endpoints end to end against an in-process server: every input form and
//! output format, decoded and checked, with the headers SPEC §4 names.

use crate::http_support;

use http_support::{
    Server, gt_png16_mm, jpeg, mask_png, npy_f32, parse_npy_f32, png, problem, scene,
};
use reqwest::multipart::{Form, Part};

fn decode(bytes: &[u8]) -> image::DynamicImage {
    image::load_from_memory(bytes).expect("the response decodes as an image")
}

fn header<'a>(res: &'a reqwest::Response, name: &str) -> &'a str {
    res.headers()
        .get(name)
        .unwrap_or_else(|| panic!("missing header {name}"))
        .to_str()
        .unwrap()
}

/// `name;dur=ms` entries of a Server-Timing header.
fn timing(value: &str) -> Vec<(String, f64)> {
    value
        .split(',')
        .map(|e| {
            let (name, dur) = e.trim().split_once(";dur=").expect("name;dur=ms");
            (name.to_owned(), dur.parse::<f64>().expect("a number"))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn enhance_png_jpeg_and_multipart() {
    let s = Server::start(&[]).await;
    let img = scene(64, 48);

    // Raw PNG in, PNG out (default).
    let res = s.post_png("/enhance", png(&img)).await;
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "image/png");
    assert_eq!(header(&res, "x-enhance-method"), "fusion");
    let stages: Vec<String> = timing(header(&res, "server-timing"))
        .into_iter()
        .map(|(n, d)| {
            assert!(d >= 0.0);
            n
        })
        .collect();
    for stage in ["decode", "enhance", "queue", "encode"] {
        assert!(stages.iter().any(|s| s == stage), "{stages:?}");
    }
    let out = decode(&res.bytes().await.unwrap()).to_rgb8();
    assert_eq!(out.dimensions(), (64, 48));
    assert_ne!(out.as_raw(), img.as_raw(), "fusion changes the image");

    // JPEG in, JPEG out via Accept; method none keeps the pixels (up to JPEG loss).
    let res = s
        .client
        .post(s.url("/enhance"))
        .query(&[("method", "none")])
        .header("content-type", "image/jpeg")
        .header("accept", "image/jpeg")
        .body(jpeg(&img))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "image/jpeg");
    let bytes = res.bytes().await.unwrap();
    assert_eq!(&bytes[..2], b"\xff\xd8", "JPEG SOI");
    assert_eq!(decode(&bytes).to_rgb8().dimensions(), (64, 48));

    // format= beats Accept; multipart field `image`; every method answers.
    for method in [
        "none",
        "compensate",
        "whitebalance",
        "ghe",
        "unsharp",
        "fusion",
    ] {
        let form = Form::new().part(
            "image",
            Part::bytes(png(&img))
                .file_name("f.png")
                .mime_str("image/png")
                .unwrap(),
        );
        let res = s
            .client
            .post(s.url("/enhance"))
            .query(&[
                ("method", method),
                ("format", "png"),
                ("sigma", "1.5"),
                ("compensate_blue", "false"),
            ])
            .header("accept", "image/jpeg")
            .multipart(form)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200, "{method}");
        assert_eq!(header(&res, "x-enhance-method"), method);
        assert_eq!(header(&res, "content-type"), "image/png");
        let out = decode(&res.bytes().await.unwrap()).to_rgb8();
        assert_eq!(out.dimensions(), (64, 48));
        if method == "none" {
            assert_eq!(
                out.as_raw(),
                img.as_raw(),
                "method none is lossless through PNG"
            );
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn depth_every_format_with_consistent_headers() {
    let s = Server::start(&[]).await;
    let (w, h) = (80u32, 60u32);
    let img = png(&scene(w, h));
    let post = |format: &'static str| {
        s.client
            .post(s.url("/depth"))
            .query(&[("format", format)])
            .header("content-type", "image/png")
            .body(img.clone())
            .send()
    };

    // png16 (default scale 1.0 for the prior).
    let res = post("png16").await.unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "image/png");
    assert_eq!(header(&res, "x-model"), "prior");
    assert_eq!(header(&res, "x-depth-convention"), "inverse-relative");
    let min: f32 = header(&res, "x-depth-min").parse().unwrap();
    let max: f32 = header(&res, "x-depth-max").parse().unwrap();
    let scale: f32 = header(&res, "x-depth-scale").parse().unwrap();
    assert!(
        min.is_finite() && max.is_finite() && min < max,
        "{min} {max}"
    );
    assert_eq!(scale, 1.0);
    let stages: Vec<String> = timing(header(&res, "server-timing"))
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    for stage in ["decode", "enhance", "queue", "infer", "encode"] {
        assert!(stages.iter().any(|s| s == stage), "{stages:?}");
    }
    let png16 = decode(&res.bytes().await.unwrap());
    let png16 = png16.as_luma16().expect("16-bit gray PNG");
    assert_eq!(png16.dimensions(), (w, h));
    let lo = *png16.as_raw().iter().min().unwrap() as f32 / 65535.0 * scale;
    let hi = *png16.as_raw().iter().max().unwrap() as f32 / 65535.0 * scale;
    assert!((lo - min.clamp(0.0, scale)).abs() < 1e-4, "{lo} vs {min}");
    assert!((hi - max.clamp(0.0, scale)).abs() < 1e-4, "{hi} vs {max}");

    // npy: raw float32 values whose range is the headers' range.
    let res = post("npy").await.unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "application/x-npy");
    assert!(
        res.headers().get("x-depth-scale").is_none(),
        "X-Depth-Scale is png16 only"
    );
    let (hmin, hmax): (f32, f32) = (
        header(&res, "x-depth-min").parse().unwrap(),
        header(&res, "x-depth-max").parse().unwrap(),
    );
    let (nh, nw, values) = parse_npy_f32(&res.bytes().await.unwrap());
    assert_eq!((nw as u32, nh as u32), (w, h));
    let vmin = values.iter().copied().fold(f32::INFINITY, f32::min);
    let vmax = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    assert_eq!((vmin, vmax), (hmin, hmax));
    assert_eq!(
        (hmin, hmax),
        (min, max),
        "the same request gives the same map"
    );
    // The scene is nearer at the bottom: inverse-relative ⇒ larger values at the bottom.
    let row_mean = |y: usize| values[y * nw..(y + 1) * nw].iter().sum::<f32>() / nw as f32;
    assert!(row_mean(nh - 2) > row_mean(1), "larger = nearer");

    // exr: one float32 channel Z with the same values.
    let res = post("exr").await.unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "image/x-exr");
    let exr = res.bytes().await.unwrap();
    let map = aquadepth::codec::decode_depth(&exr, 1.0, &Default::default()).expect("EXR decodes");
    assert_eq!((map.width, map.height), (w, h));
    for (a, b) in map.data.iter().zip(&values) {
        assert!((a - b).abs() < 1e-6);
    }

    // colormap: 8-bit RGB PNG.
    let res = post("colormap").await.unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "image/png");
    let cm = decode(&res.bytes().await.unwrap());
    assert!(cm.as_rgb8().is_some(), "8-bit RGB");
    assert_eq!((cm.width(), cm.height()), (w, h));

    // Accept negotiation without format=.
    let res = s
        .client
        .post(s.url("/depth"))
        .header("content-type", "image/png")
        .header("accept", "application/x-npy")
        .body(img.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(header(&res, "content-type"), "application/x-npy");

    // Options: size=model, refine=none, enhance=none, multipart input.
    let form = Form::new().part(
        "image",
        Part::bytes(img.clone()).mime_str("image/png").unwrap(),
    );
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[
            ("format", "npy"),
            ("size", "model"),
            ("refine", "none"),
            ("enhance", "none"),
            ("model", "prior"),
        ])
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let (nh, nw, raw) = parse_npy_f32(&res.bytes().await.unwrap());
    assert_eq!(
        (nw as u32, nh as u32),
        (w, h),
        "the native prior's resolution is the input's"
    );
    // Unrefined, unenhanced: exactly UDepth's domain projection of the uploaded pixels.
    let sc = scene(w, h);
    for (i, px) in sc.pixels().enumerate().step_by(97) {
        let [r, g, b] = px.0.map(|v| v as f32 / 255.0);
        let d = 0.463_536_32 + 0.495_989_83 * r - 0.388_751_34 * g.max(b);
        assert!((raw[i] - d).abs() < 1e-5, "pixel {i}: {} vs {d}", raw[i]);
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_uploaded_prediction_image_and_compare() {
    let s = Server::start(&[]).await;
    let (w, h) = (64u32, 48u32);
    let gt = gt_png16_mm(w, h);
    // A metric prediction: the truth × 1.1, as .npy at half resolution (resized by the service).
    let (pw, ph) = (w / 2, h / 2);
    let pred: Vec<f32> = (0..ph)
        .flat_map(|y| (0..pw).map(move |x| http_support::scene_depth(2 * x, 2 * y, w, h) * 1.1))
        .collect();
    let form = Form::new()
        .part(
            "ground_truth",
            Part::bytes(gt.clone()).mime_str("image/png").unwrap(),
        )
        .part("prediction", Part::bytes(npy_f32(pw, ph, &pred)))
        .part("mask", Part::bytes(mask_png(w, h)));
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("gt_scale", "0.001"), ("align", "median")])
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "content-type"), "application/json");
    let body: serde_json::Value = res.json().await.unwrap();
    for key in aquadepth::eval::METRIC_NAMES {
        assert!(
            body[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {body}"
        );
    }
    assert_eq!(body["valid_pixels"], (w * h) as u64);
    assert_eq!(body["resized"]["from"]["width"], pw);
    assert_eq!(body["resized"]["to"]["width"], w);
    // Median alignment removes a pure scale error almost entirely.
    assert!(body["abs_rel"].as_f64().unwrap() < 0.05, "{body}");
    assert!(body["delta1"].as_f64().unwrap() > 0.9, "{body}");

    // With an image: the service predicts; compare gives one object per method, in order.
    let methods = ["none", "ghe", "unsharp", "fusion"];
    let form = Form::new()
        .part("ground_truth", Part::bytes(gt.clone()))
        .part(
            "image",
            Part::bytes(png(&scene(w, h)))
                .mime_str("image/png")
                .unwrap(),
        );
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("gt_scale", "0.001"), ("compare", &methods.join(","))])
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["model"], "prior");
    let results = body["results"].as_array().unwrap();
    assert_eq!(results.len(), methods.len());
    for (r, m) in results.iter().zip(methods) {
        assert_eq!(r["method"], m);
        assert_eq!(r["pred_convention"], "inverse-relative");
        for key in aquadepth::eval::METRIC_NAMES {
            assert!(
                r[key].as_f64().is_some_and(f64::is_finite),
                "{m} {key}: {r}"
            );
        }
        assert_eq!(r["valid_pixels"], (w * h) as u64);
    }

    // Single prediction from an image (default enhancement fusion).
    let form = Form::new()
        .part("ground_truth", Part::bytes(gt))
        .part("image", Part::bytes(png(&scene(w, h))));
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("gt_scale", "0.001")])
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["method"], "fusion");
    assert!(body["rmse"].as_f64().is_some_and(f64::is_finite));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_errors_then_success() {
    let s = Server::start(&[]).await;
    let (w, h) = (32u32, 24u32);
    let ok = || {
        Form::new()
            .part("ground_truth", Part::bytes(gt_png16_mm(w, h)))
            .part("image", Part::bytes(png(&scene(w, h))))
    };
    let send = |form: Form, query: Vec<(&'static str, &'static str)>| {
        s.client
            .post(s.url("/evaluate"))
            .query(&query)
            .multipart(form)
            .send()
    };

    // Mask of another size than the ground truth → 422.
    let form = ok().part("mask", Part::bytes(mask_png(w + 1, h)));
    let body = problem(send(form, vec![("gt_scale", "0.001")]).await.unwrap(), 422).await;
    assert!(body["detail"].as_str().unwrap().contains("mask"), "{body}");
    // Ground truth with no valid pixel → 422.
    let form = Form::new()
        .part(
            "ground_truth",
            Part::bytes(http_support::gt_png16_zero(w, h)),
        )
        .part("image", Part::bytes(png(&scene(w, h))));
    let body = problem(send(form, vec![("gt_scale", "0.001")]).await.unwrap(), 422).await;
    assert!(body["detail"].as_str().unwrap().contains("valid"), "{body}");
    // Missing parts, unknown parts, both sources → 400.
    let form = Form::new().part("image", Part::bytes(png(&scene(w, h))));
    problem(send(form, vec![]).await.unwrap(), 400).await;
    let form = ok().part("groundtruth", Part::bytes(vec![1, 2, 3]));
    problem(send(form, vec![]).await.unwrap(), 400).await;
    let form = ok().part("prediction", Part::bytes(npy_f32(1, 1, &[1.0])));
    problem(send(form, vec![]).await.unwrap(), 400).await;
    // Bad options → 400; unknown model → 404.
    problem(send(ok(), vec![("align", "sideways")]).await.unwrap(), 400).await;
    problem(
        send(ok(), vec![("compare", "none,nope")]).await.unwrap(),
        400,
    )
    .await;
    problem(send(ok(), vec![("min_depth", "-1")]).await.unwrap(), 400).await;
    let body = problem(
        send(
            ok(),
            vec![("model", "no-such-model"), ("gt_scale", "0.001")],
        )
        .await
        .unwrap(),
        404,
    )
    .await;
    assert_eq!(body["code"], "not-found");
    // Not multipart → 415; ground truth that is not a depth file → 415.
    let res = s.post_png("/evaluate", png(&scene(w, h))).await;
    problem(res, 415).await;
    let form = Form::new()
        .part("ground_truth", Part::bytes(b"not a depth file".to_vec()))
        .part("image", Part::bytes(png(&scene(w, h))));
    problem(send(form, vec![]).await.unwrap(), 415).await;
    // And a valid request still succeeds.
    let res = send(ok(), vec![("gt_scale", "0.001")]).await.unwrap();
    assert_eq!(res.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn depth_through_the_embedded_onnx_prior() {
    let s = Server::start(&["--workers", "1"]).await;
    let models = s.models().await;
    let onnx = models["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "prior-onnx")
        .expect("prior-onnx is listed")
        .clone();
    assert_eq!(
        onnx["status"], "ready",
        "the embedded ONNX prior needs ONNX Runtime: run scripts/install-ort.sh (or set ORT_DYLIB_PATH): {onnx}"
    );
    assert_eq!(onnx["backend"], "onnx");
    assert_eq!(
        onnx["manifest"]["input_size"],
        serde_json::json!([640, 480])
    );
    assert_eq!(onnx["workers"], 1);

    let (w, h) = (100u32, 70u32);
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[
            ("model", "prior-onnx"),
            ("format", "npy"),
            ("enhance", "none"),
            ("refine", "none"),
            ("size", "model"),
        ])
        .header("content-type", "image/png")
        .body(png(&scene(w, h)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "x-model"), "prior-onnx");
    assert_eq!(header(&res, "x-depth-convention"), "inverse-relative");
    let infer = timing(header(&res, "server-timing"))
        .into_iter()
        .find(|(n, _)| n == "infer")
        .unwrap()
        .1;
    assert!(infer > 0.0, "the session ran");
    let (nh, nw, values) = parse_npy_f32(&res.bytes().await.unwrap());
    assert_eq!(
        (nw, nh),
        (320, 240),
        "size=model is the model's native output"
    );
    assert!(values.iter().all(|v| v.is_finite()));

    // size=input (default) brings it back to the upload's size, and png16 carries the scale.
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("model", "prior-onnx")])
        .header("content-type", "image/png")
        .body(png(&scene(w, h)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert!(res.headers().get("x-depth-scale").is_some());
    let img = decode(&res.bytes().await.unwrap());
    assert_eq!((img.width(), img.height()), (w, h));
    s.stop().await;
}
