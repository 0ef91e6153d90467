//! The real `aquadepth` binary: `enhance` writes a decodable file of the input's size in the
//! format named by the output's extension, refuses what it cannot do with a clear message,
//! and `bench enhance` prints one parseable JSON line.

use aquadepth::enhance::synthetic;
use std::path::Path;
use std::process::{Command, Output};

fn aquadepth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn write_input(dir: &Path) -> String {
    let path = dir.join("frame.png");
    synthetic::example_frame(96, 64).save(&path).unwrap();
    path.to_str().unwrap().to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn enhance_writes_png_and_jpeg_of_the_input_size() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path());
    for (name, format, method) in [
        ("out.png", image::ImageFormat::Png, "fusion"),
        ("out.JPG", image::ImageFormat::Jpeg, "ghe"),
        ("out.jpeg", image::ImageFormat::Jpeg, "unsharp"),
    ] {
        let out = dir.path().join(name);
        let o = aquadepth(&[
            "enhance",
            &input,
            "-o",
            out.to_str().unwrap(),
            "--method",
            method,
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(image::guess_format(&bytes).unwrap(), format, "{name}");
        let img = image::load_from_memory(&bytes).unwrap();
        assert_eq!((img.width(), img.height()), (96, 64), "{name}");
    }
}

#[test]
fn enhance_png_output_is_the_library_result() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path());
    let out = dir.path().join("o.png");
    let o = aquadepth(&[
        "enhance",
        &input,
        "-o",
        out.to_str().unwrap(),
        "--sigma",
        "1.5",
        "--alpha",
        "0.01",
        "--no-compensate-blue",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let got = image::open(&out).unwrap().to_rgb8();
    let params = aquadepth::enhance::EnhanceParams {
        sigma: 1.5,
        alpha: 0.01,
        compensate_blue: false,
        ..Default::default()
    };
    let want = aquadepth::enhance::enhance(&synthetic::example_frame(96, 64), &params).unwrap();
    assert_eq!(got, want);
}

#[test]
fn enhance_refuses_bad_requests_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path());
    let bmp = dir.path().join("out.bmp");
    let o = aquadepth(&["enhance", &input, "-o", bmp.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(".png"), "{}", stderr(&o));
    assert!(!bmp.exists());

    let png = dir.path().join("out.png");
    let o = aquadepth(&[
        "enhance",
        &input,
        "-o",
        png.to_str().unwrap(),
        "--sigma",
        "-1",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("sigma"), "{}", stderr(&o));

    let o = aquadepth(&[
        "enhance",
        &input,
        "-o",
        png.to_str().unwrap(),
        "--method",
        "sharpen",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("sharpen"), "{}", stderr(&o));

    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"not an image at all").unwrap();
    let o = aquadepth(&[
        "enhance",
        junk.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("junk.png"), "{}", stderr(&o));
    assert!(!png.exists());
}

#[test]
fn bench_enhance_prints_one_json_line_with_the_fields() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path());
    let o = aquadepth(&[
        "bench",
        "enhance",
        &input,
        "--frames",
        "3",
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "{text}");
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["width"], 96);
    assert_eq!(v["height"], 64);
    assert_eq!(v["frames"], 3);
    assert_eq!(v["threads"], 2);
    assert_eq!(v["method"], "fusion");
    for key in ["decode_ms", "enhance_ms", "encode_ms", "mpix_per_s"] {
        let x = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} missing in {text}"));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }

    let o = aquadepth(&[
        "bench", "enhance", &input, "--frames", "1", "--method", "ghe",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["method"], "ghe");
    assert_eq!(v["threads"], 1);
    if Path::new("/proc/thread-self/schedstat").exists() {
        assert!(
            v["enhance_cpu_ms"].as_f64().is_some_and(|c| c >= 0.0),
            "{v}"
        );
    }
}
