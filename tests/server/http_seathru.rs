//! `POST /enhance?method=seathru` (SPEC §8) over HTTP: each range source answers the restored
//! frame with `X-Restore-Source` and a parseable `X-Restore-Fit`; a request with no range,
//! with two, or with range for another method is refused with problem+json naming what to
//! send; and the CLI writes the same bytes as the server.

use crate::http_support::{Server, npy_f32, png, problem, scene, scene_depth};
use reqwest::multipart::{Form, Part};

const W: u32 = 96;
const H: u32 = 72;

fn depth_npy(w: u32, h: u32) -> Vec<u8> {
    let data: Vec<f32> = (0..h)
        .flat_map(|y| (0..w).map(move |x| scene_depth(x, y, w, h)))
        .collect();
    npy_f32(w, h, &data)
}

fn points_csv() -> String {
    let mut s = String::from("row,column,depth\n");
    for y in (3..H).step_by(8) {
        for x in (3..W).step_by(9) {
            s.push_str(&format!("{y},{x},{}\n", scene_depth(x, y, W, H)));
        }
    }
    s
}

fn form(extra: &[(&str, Vec<u8>)]) -> Form {
    let mut f = Form::new().part(
        "image",
        Part::bytes(png(&scene(W, H)))
            .file_name("scene.png")
            .mime_str("image/png")
            .unwrap(),
    );
    for (name, bytes) in extra {
        f = f.part(name.to_string(), Part::bytes(bytes.clone()));
    }
    f
}

async fn post(s: &Server, query: &[(&str, &str)], form: Form) -> reqwest::Response {
    s.client
        .post(s.url("/enhance"))
        .query(query)
        .multipart(form)
        .send()
        .await
        .unwrap()
}

fn fit_of(res: &reqwest::Response) -> serde_json::Value {
    let h = res.headers().get("x-restore-fit").expect("X-Restore-Fit");
    serde_json::from_str(h.to_str().unwrap()).expect("X-Restore-Fit is JSON")
}

async fn image_of(res: reqwest::Response) -> image::RgbImage {
    let bytes = res.bytes().await.unwrap();
    image::load_from_memory(&bytes).unwrap().to_rgb8()
}

#[tokio::test]
async fn each_range_source_restores_and_describes_its_fit() {
    let s = Server::start(&[]).await;

    let res = post(
        &s,
        &[("method", "seathru")],
        form(&[("depth", depth_npy(W, H))]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["x-enhance-method"], "seathru");
    assert_eq!(res.headers()["x-restore-source"], "depth");
    let fit = fit_of(&res);
    assert_eq!(fit["source"]["approximate"], false);
    assert_eq!(fit["source"]["resized_from"], serde_json::Value::Null);
    for key in ["b_inf", "gains", "beta_d", "range"] {
        assert!(fit[key].is_array(), "{key} in {fit}");
    }
    let r = fit["range"].as_array().unwrap();
    assert!(
        r[0].as_f64().unwrap() >= 1.0 && r[1].as_f64().unwrap() <= 7.0,
        "{fit}"
    );
    assert_eq!(image_of(res).await.dimensions(), (W, H));

    // A depth map at half the size is resized and says so.
    let res = post(
        &s,
        &[("method", "seathru")],
        form(&[("depth", depth_npy(W / 2, H / 2))]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert_eq!(
        fit_of(&res)["source"]["resized_from"],
        serde_json::json!([W / 2, H / 2])
    );

    let res = post(
        &s,
        &[("method", "seathru")],
        form(&[("points", points_csv().into_bytes())]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["x-restore-source"], "points");
    let fit = fit_of(&res);
    assert!(
        fit["source"]["points"]["used"].as_u64().unwrap() >= 50,
        "{fit}"
    );

    // The relative map needs no part: a raw body does.
    let res = s
        .client
        .post(s.url("/enhance?method=seathru&range_min=1&range_max=7&format=jpeg"))
        .header("content-type", "image/png")
        .body(png(&scene(W, H)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["content-type"], "image/jpeg");
    assert_eq!(res.headers()["x-restore-source"], "relative");
    assert_eq!(fit_of(&res)["source"]["approximate"], true);
    s.stop().await;
}

#[tokio::test]
async fn refusals_name_what_to_send() {
    let s = Server::start(&[]).await;
    // No range at all.
    let p = problem(post(&s, &[("method", "seathru")], form(&[])).await, 422).await;
    let detail = p["detail"].as_str().unwrap();
    for word in ["depth", "points", "range_min", "range_max"] {
        assert!(detail.contains(word), "{detail}");
    }
    // Two sources.
    let p = problem(
        post(
            &s,
            &[
                ("method", "seathru"),
                ("range_min", "1"),
                ("range_max", "5"),
            ],
            form(&[("depth", depth_npy(W, H))]),
        )
        .await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("exactly one"), "{p}");
    // Half a pair, a reversed pair.
    for q in [
        vec![("method", "seathru"), ("range_min", "1")],
        vec![
            ("method", "seathru"),
            ("range_min", "5"),
            ("range_max", "1"),
        ],
    ] {
        let p = problem(post(&s, &q, form(&[])).await, 400).await;
        assert!(p["detail"].as_str().unwrap().contains("range_min"), "{p}");
    }
    // Range with a method that takes none.
    let p = problem(
        post(
            &s,
            &[("method", "fusion")],
            form(&[("depth", depth_npy(W, H))]),
        )
        .await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("seathru"), "{p}");
    // A relative map (aquadepth's own png16 from /depth) is not metres.
    let rel = s.post_png("/depth?format=png16", png(&scene(W, H))).await;
    assert_eq!(rel.status(), 200);
    let rel = rel.bytes().await.unwrap().to_vec();
    let p = problem(
        post(&s, &[("method", "seathru")], form(&[("depth", rel)])).await,
        422,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("relative"), "{p}");
    // Not a depth file.
    problem(
        post(
            &s,
            &[("method", "seathru")],
            form(&[("depth", b"not a map".to_vec())]),
        )
        .await,
        415,
    )
    .await;
    // seathru is not a pre-enhancement of /depth.
    let p = problem(
        s.post_png("/depth?enhance=seathru", png(&scene(W, H)))
            .await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("/enhance"), "{p}");
    // The server still serves.
    assert_eq!(
        s.post_png("/enhance", png(&scene(W, H))).await.status(),
        200
    );
    s.stop().await;
}

#[tokio::test]
async fn the_cli_writes_the_bytes_the_server_answers() {
    let s = Server::start(&[]).await;
    let dir = tempfile::tempdir().unwrap();
    let (img, depth, out) = (
        dir.path().join("f.png"),
        dir.path().join("f.npy"),
        dir.path().join("o.png"),
    );
    std::fs::write(&img, png(&scene(W, H))).unwrap();
    std::fs::write(&depth, depth_npy(W, H)).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args([
            "enhance",
            img.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .args(["--method", "seathru", "--depth", depth.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let res = post(
        &s,
        &[("method", "seathru")],
        form(&[("depth", depth_npy(W, H))]),
    )
    .await;
    assert_eq!(res.status(), 200);
    assert_eq!(
        res.bytes().await.unwrap().to_vec(),
        std::fs::read(&out).unwrap()
    );

    // Without a range source the CLI exits 2 and names the flags.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args([
            "enhance",
            img.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .args(["--method", "seathru"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    for flag in ["--depth", "--points", "--range-min", "--range-max"] {
        assert!(err.contains(flag), "{err}");
    }
    s.stop().await;
}

#[tokio::test]
async fn the_client_sends_each_frames_range_file_by_stem() {
    let s = Server::start(&[]).await;
    let dir = tempfile::tempdir().unwrap();
    let (frames, depth, out) = (
        dir.path().join("frames"),
        dir.path().join("depth"),
        dir.path().join("out"),
    );
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::create_dir_all(&depth).unwrap();
    for stem in ["a", "b"] {
        std::fs::write(frames.join(format!("{stem}.png")), png(&scene(W, H))).unwrap();
    }
    // Only `a` has a map (FLSea's naming): `b` fails and is listed, `a` is written.
    std::fs::write(depth.join("a_depth.npy"), depth_npy(W, H)).unwrap();
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["client", "enhance", "--server", &s.url("")])
        .args(["--method", "seathru", "--depth", depth.to_str().unwrap()])
        .args(["-o", out.to_str().unwrap(), frames.to_str().unwrap()])
        .output()
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["done"], 1, "{summary}");
    let failed = summary["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1, "{summary}");
    assert!(failed[0].to_string().contains("no range file"), "{summary}");
    // The written frame is what the server answers for the same pair.
    let res = post(
        &s,
        &[("method", "seathru")],
        form(&[("depth", depth_npy(W, H))]),
    )
    .await;
    assert_eq!(
        res.bytes().await.unwrap().to_vec(),
        std::fs::read(out.join("a.png")).unwrap()
    );
    // seathru without a range folder is a usage error.
    let o = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["client", "enhance", "--server", &s.url("")])
        .args([
            "--method",
            "seathru",
            "-o",
            out.to_str().unwrap(),
            frames.to_str().unwrap(),
        ])
        .output()
        .await
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--depth"));
    s.stop().await;
}
