//! `refine=mask` (the UDepth authors' refinement) over HTTP and from the CLI: `/depth` with
//! parts `image` + `mask` answers the same bytes as `aquadepth depth --refine mask --mask`
//! and `aquadepth client depth --masks`; the mask actually steers the map; another size is
//! resized and reported; `/evaluate` takes the guide as `refine_mask`; every refusal names
//! what to send.

use crate::http_support::{Server, gt_png16_mm, npy_f32, parse_npy_f32, png, problem, scene};
use image::{GrayImage, ImageBuffer, Luma, Rgb};
use reqwest::multipart::{Form, Part};
use std::io::Cursor;

const W: u32 = 64;
const H: u32 = 48;

/// A salient blob: 255 inside an ellipse, 0 outside.
fn blob(w: u32, h: u32) -> GrayImage {
    ImageBuffer::from_fn(w, h, |x, y| {
        let (dx, dy) = (
            (x as f32 + 0.5) / w as f32 - 0.5,
            (y as f32 + 0.5) / h as f32 - 0.5,
        );
        Luma([if dx * dx / 0.09 + dy * dy / 0.06 < 1.0 {
            255
        } else {
            0
        }])
    })
}

fn gray_png(m: &GrayImage) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    m.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn form(parts: &[(&str, Vec<u8>)]) -> Form {
    let mut f = Form::new();
    for (name, bytes) in parts {
        f = f.part(
            name.to_string(),
            Part::bytes(bytes.clone()).file_name(name.to_string()),
        );
    }
    f
}

async fn depth(s: &Server, query: &[(&str, &str)], form: Form) -> reqwest::Response {
    s.client
        .post(s.url("/depth"))
        .query(query)
        .multipart(form)
        .send()
        .await
        .unwrap()
}

const MASKED: &[(&str, &str)] = &[("refine", "mask"), ("format", "npy"), ("enhance", "none")];

#[tokio::test]
async fn the_mask_guides_the_map_and_http_equals_cli_and_client() {
    let s = Server::start(&[]).await;
    let image = png(&scene(W, H));
    let mask = gray_png(&blob(W, H));

    let res = depth(
        &s,
        MASKED,
        form(&[("image", image.clone()), ("mask", mask.clone())]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert!(res.headers().get("x-mask-resized-from").is_none());
    let masked = res.bytes().await.unwrap().to_vec();

    // The same frame without the mask's guidance differs: the mask is really used.
    let res = depth(
        &s,
        &[("refine", "none"), ("format", "npy"), ("enhance", "none")],
        form(&[("image", image.clone())]),
    )
    .await;
    assert_eq!(res.status(), 200);
    let (_, _, raw) = parse_npy_f32(&res.bytes().await.unwrap());
    let (h, w, refined) = parse_npy_f32(&masked);
    assert_eq!((w, h), (W as usize, H as usize));
    let moved = raw
        .iter()
        .zip(&refined)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(moved > 1e-3, "refine=mask left the map unchanged ({moved})");

    // The CLI with the same files writes the same bytes.
    let dir = tempfile::tempdir().unwrap();
    let (img_path, mask_path, out) = (
        dir.path().join("f.png"),
        dir.path().join("f_mask.png"),
        dir.path().join("cli.npy"),
    );
    std::fs::write(&img_path, &image).unwrap();
    std::fs::write(&mask_path, &mask).unwrap();
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .arg("depth")
        .arg(&img_path)
        .args(["--enhance", "none", "--refine", "mask", "--mask"])
        .arg(&mask_path)
        .arg("-o")
        .arg(&out)
        .output()
        .await
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&out).unwrap(), masked);

    // The client pairs the mask by stem (`f_mask.png` for `f.png`) and writes them too.
    let (frames, masks, outdir) = (
        dir.path().join("frames"),
        dir.path().join("masks"),
        dir.path().join("out"),
    );
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::create_dir_all(&masks).unwrap();
    std::fs::write(frames.join("f.png"), &image).unwrap();
    std::fs::write(frames.join("g.png"), &image).unwrap();
    std::fs::write(masks.join("f_mask.png"), &mask).unwrap();
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["client", "depth", "--server", &s.url("")])
        .args(["--enhance", "none", "--refine", "mask", "--format", "npy"])
        .arg("--masks")
        .arg(&masks)
        .arg("-o")
        .arg(&outdir)
        .arg(&frames)
        .output()
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["done"], 1, "{summary}");
    assert!(
        summary["failed"].to_string().contains("no mask for g"),
        "{summary}"
    );
    assert_eq!(std::fs::read(outdir.join("f.npy")).unwrap(), masked);

    // --refine mask without --masks is a usage error naming it.
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["client", "depth", "--server", &s.url("")])
        .args(["--refine", "mask", "-o"])
        .arg(&outdir)
        .arg(&frames)
        .output()
        .await
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--masks"));
    s.stop().await;
}

#[tokio::test]
async fn a_mask_of_another_size_is_resized_and_reported_and_rgb_is_reduced_to_luma() {
    let s = Server::start(&[]).await;
    let image = png(&scene(W, H));
    let res = depth(
        &s,
        MASKED,
        form(&[
            ("image", image.clone()),
            ("mask", gray_png(&blob(2 * W, 2 * H))),
        ]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["x-mask-resized-from"], "128x96");
    let (h, w, _) = parse_npy_f32(&res.bytes().await.unwrap());
    assert_eq!((w, h), (W as usize, H as usize));

    // A grey mask saved as RGB (R = G = B) is the same guide.
    let grey = blob(W, H);
    let rgb = image::RgbImage::from_fn(W, H, |x, y| {
        let v = grey.get_pixel(x, y)[0];
        image::Rgb([v, v, v])
    });
    let a = depth(
        &s,
        MASKED,
        form(&[("image", image.clone()), ("mask", gray_png(&grey))]),
    )
    .await
    .bytes()
    .await
    .unwrap();
    let b = depth(
        &s,
        MASKED,
        form(&[("image", image.clone()), ("mask", png(&rgb))]),
    )
    .await
    .bytes()
    .await
    .unwrap();
    assert_eq!(a, b);
    s.stop().await;
}

#[tokio::test]
async fn refusals_name_the_mask() {
    let s = Server::start(&[]).await;
    let image = png(&scene(W, H));
    let mask = gray_png(&blob(W, H));

    // refine=mask without a mask part: 400 naming `mask`, multipart or raw body.
    let res = depth(&s, MASKED, form(&[("image", image.clone())])).await;
    let p = problem(res, 400).await;
    assert!(p["detail"].as_str().unwrap().contains("'mask'"), "{p}");
    let res = s
        .client
        .post(s.url("/depth?refine=mask"))
        .header("content-type", "image/png")
        .body(image.clone())
        .send()
        .await
        .unwrap();
    let p = problem(res, 400).await;
    assert!(p["detail"].as_str().unwrap().contains("mask"), "{p}");

    // A mask without refine=mask would be silently ignored: 400.
    let res = depth(
        &s,
        &[("format", "npy")],
        form(&[("image", image.clone()), ("mask", mask.clone())]),
    )
    .await;
    let p = problem(res, 400).await;
    assert!(p["detail"].as_str().unwrap().contains("refine=mask"), "{p}");

    // A 16-bit mask: 422 saying it must be 8-bit; bytes that are no image: 415.
    let m16: ImageBuffer<Rgb<u16>, Vec<u16>> = ImageBuffer::from_pixel(W, H, Rgb([65535, 0, 0]));
    let mut buf = Cursor::new(Vec::new());
    m16.write_to(&mut buf, image::ImageFormat::Png).unwrap();
    let res = depth(
        &s,
        MASKED,
        form(&[("image", image.clone()), ("mask", buf.into_inner())]),
    )
    .await;
    let p = problem(res, 422).await;
    assert!(p["detail"].as_str().unwrap().contains("8-bit"), "{p}");
    let res = depth(
        &s,
        MASKED,
        form(&[("image", image.clone()), ("mask", b"not an image".to_vec())]),
    )
    .await;
    let p = problem(res, 415).await;
    assert!(p["detail"].as_str().unwrap().starts_with("mask:"), "{p}");

    // The CLI: --refine mask without --mask exits 2 naming it.
    let dir = tempfile::tempdir().unwrap();
    let img_path = dir.path().join("f.png");
    std::fs::write(&img_path, &image).unwrap();
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .arg("depth")
        .arg(&img_path)
        .args(["--refine", "mask", "-o"])
        .arg(dir.path().join("o.npy"))
        .output()
        .await
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--mask"));
    s.stop().await;
}

#[tokio::test]
async fn evaluate_takes_the_guide_as_refine_mask() {
    let s = Server::start(&[]).await;
    let image = png(&scene(W, H));
    let mask = gray_png(&blob(W, H));
    let post = |query: &'static [(&'static str, &'static str)],
                parts: Vec<(&'static str, Vec<u8>)>| {
        let s = &s;
        async move {
            s.client
                .post(s.url("/evaluate"))
                .query(query)
                .multipart(form(&parts))
                .send()
                .await
                .unwrap()
        }
    };
    let gt = gt_png16_mm(W, H);
    let q: &[(&str, &str)] = &[
        ("refine", "mask"),
        ("enhance", "none"),
        ("gt_scale", "0.001"),
    ];
    let res = post(
        q,
        vec![
            ("image", image.clone()),
            ("ground_truth", gt.clone()),
            ("refine_mask", mask.clone()),
        ],
    )
    .await;
    assert_eq!(res.status(), 200);
    let masked: serde_json::Value = res.json().await.unwrap();
    let res = post(
        &[
            ("refine", "none"),
            ("enhance", "none"),
            ("gt_scale", "0.001"),
        ],
        vec![("image", image.clone()), ("ground_truth", gt.clone())],
    )
    .await;
    let plain: serde_json::Value = res.json().await.unwrap();
    assert!(masked["abs_rel"].is_number(), "{masked}");
    assert_ne!(
        masked["abs_rel"], plain["abs_rel"],
        "the mask changed nothing"
    );

    // No guide with refine=mask; a guide without it; refine with an uploaded prediction.
    let res = post(
        q,
        vec![("image", image.clone()), ("ground_truth", gt.clone())],
    )
    .await;
    let p = problem(res, 400).await;
    assert!(
        p["detail"].as_str().unwrap().contains("'refine_mask'"),
        "{p}"
    );
    let res = post(
        &[("gt_scale", "0.001")],
        vec![
            ("image", image.clone()),
            ("ground_truth", gt.clone()),
            ("refine_mask", mask.clone()),
        ],
    )
    .await;
    problem(res, 400).await;
    let pred = npy_f32(W, H, &vec![1.0; (W * H) as usize]);
    let res = post(
        &[("refine", "mask"), ("gt_scale", "0.001")],
        vec![("prediction", pred), ("ground_truth", gt)],
    )
    .await;
    let p = problem(res, 400).await;
    assert!(p["detail"].as_str().unwrap().contains("refine"), "{p}");
    s.stop().await;
}
