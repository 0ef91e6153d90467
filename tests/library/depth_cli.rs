//! The real `aquadepth depth` and `aquadepth bench depth` binaries on a rendered scene: every
//! format is written, read back with the project's readers and compared with the pipeline run
//! in process; bad invocations fail with a message and write nothing.

use crate::depth_support;

use aquadepth::codec::{self, DecodeLimits, DepthFormat, ImageFormat};
use aquadepth::depth::DepthMap;
use aquadepth::engine::PoolConfig;
use aquadepth::pipeline::{DepthOptions, Services};
use depth_support::underwater_scene;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_aquadepth"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn scene_file(dir: &Path, w: u32, h: u32) -> PathBuf {
    let img = underwater_scene(w, h, 21);
    let path = dir.join("scene.png");
    std::fs::write(&path, codec::encode_image(&img, ImageFormat::Png).unwrap()).unwrap();
    path
}

/// The map the pipeline computes in process for the same file and options.
fn in_process(path: &Path, opts: DepthOptions) -> DepthMap {
    let services = Services::local(1, &[], PoolConfig::default()).unwrap();
    let bytes = std::fs::read(path).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    rt.block_on(services.predict(bytes.into(), &opts))
        .unwrap()
        .map
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn worst(a: &DepthMap, b: &DepthMap) -> f32 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn depth_writes_every_format_and_each_decodes_to_the_pipelines_map() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_file(dir.path(), 96, 72);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let expect = in_process(&input, DepthOptions::default());
    let limits = DecodeLimits::default();

    // .npy and .exr carry the raw values: equal to the in-process map.
    for name in ["d.npy", "d.exr"] {
        let out_path = dir.path().join(name);
        ok(&run(&["depth", &s(&input), "-o", &s(&out_path)]));
        let map = codec::read_depth_file(&out_path, codec::DEFAULT_GT_SCALE, &limits).unwrap();
        assert_eq!(worst(&map, &expect), 0.0, "{name}");
    }
    // .png → png16 with the prior's scale of 1.0: within half a quantisation step.
    let png = dir.path().join("d.png");
    let out = run(&["depth", &s(&input), "-o", &s(&png)]);
    ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("prior") && stderr.contains("inverse-relative"),
        "{stderr}"
    );
    let map = codec::read_depth_file(&png, codec::DEFAULT_GT_SCALE, &limits).unwrap();
    assert!(worst(&map, &expect) <= 0.5 / 65535.0 + 1e-7);
    // --format wins over the extension: a colour-mapped PNG is 8-bit RGB of the same size.
    let cm = dir.path().join("c.png");
    ok(&run(&[
        "depth",
        &s(&input),
        "-o",
        &s(&cm),
        "--format",
        "colormap",
    ]));
    let rgb = codec::decode_rgb8(&std::fs::read(&cm).unwrap(), &limits).unwrap();
    assert_eq!(rgb.dimensions(), (96, 72));
    assert_ne!(std::fs::read(&cm).unwrap(), std::fs::read(&png).unwrap());
    // An explicit png16 into a .npy name writes a PNG.
    let odd = dir.path().join("odd.npy");
    ok(&run(&[
        "depth",
        &s(&input),
        "-o",
        &s(&odd),
        "--format",
        "png16",
    ]));
    assert_eq!(&std::fs::read(&odd).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn depth_options_reach_the_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_file(dir.path(), 64, 48);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out_path = dir.path().join("raw.npy");
    ok(&run(&[
        "depth",
        &s(&input),
        "-o",
        &s(&out_path),
        "--enhance",
        "none",
        "--refine",
        "none",
        "--size",
        "model",
    ]));
    let map = codec::read_depth_file(&out_path, 1.0, &DecodeLimits::default()).unwrap();
    let img =
        codec::decode_rgb8(&std::fs::read(&input).unwrap(), &DecodeLimits::default()).unwrap();
    assert_eq!(map, aquadepth::depth::prior::prior(&img));
}

#[test]
fn depth_with_the_onnx_prior_writes_its_native_size() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_file(dir.path(), 80, 60);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    for model in ["models/prior", "prior-onnx"] {
        let out_path = dir.path().join("m.npy");
        let out = run(&[
            "depth",
            &s(&input),
            "-o",
            &s(&out_path),
            "--model",
            model,
            "--size",
            "model",
        ]);
        assert!(
            out.status.success(),
            "needs ONNX Runtime (scripts/install-ort.sh): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let map = codec::read_depth_file(&out_path, 1.0, &DecodeLimits::default()).unwrap();
        assert_eq!((map.width, map.height), (320, 240), "{model}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("prior-onnx"));
    }
}

#[test]
fn bad_invocations_fail_clearly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_file(dir.path(), 16, 16);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let target = dir.path().join("out.png");
    let cases: [(&[&str], &str); 6] = [
        (&["--model", "no-such-model"], "no-such-model"),
        (&["--refine", "sharp"], "refine"),
        (&["--size", "huge"], "size"),
        (&["--format", "jpeg"], "png16"),
        (&["--enhance", "magic"], "enhance"),
        (&["--gf-eps", "0"], "gf_eps"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["depth".to_string(), s(&input), "-o".into(), s(&target)];
        args.extend(extra.iter().map(|a| a.to_string()));
        let out = bin().args(&args).output().unwrap();
        assert!(!out.status.success(), "{extra:?} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{extra:?}: {stderr}");
        assert!(!target.exists(), "{extra:?} wrote a file");
    }
    // No format can be inferred from .tif; a missing input names the file; text is not an image.
    let out = run(&["depth", &s(&input), "-o", &s(&dir.path().join("x.tif"))]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--format"));
    let out = run(&["depth", "/nonexistent/in.png", "-o", &s(&target)]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/in.png"));
    let text = dir.path().join("text.png");
    std::fs::write(&text, "not an image at all").unwrap();
    let out = run(&["depth", &s(&text), "-o", &s(&target)]);
    assert!(!out.status.success());
    assert!(!target.exists());
}

#[test]
fn bench_depth_prints_one_json_line_of_medians() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_file(dir.path(), 64, 48);
    let out = run(&[
        "bench",
        "depth",
        input.to_str().unwrap(),
        "--frames",
        "3",
        "--warmup",
        "1",
    ]);
    ok(&out);
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    for key in [
        "decode_ms",
        "preprocess_ms",
        "queue_ms",
        "infer_ms",
        "postprocess_ms",
        "total_ms",
        "enhance_ms",
        "encode_ms",
    ] {
        let x = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} missing in {v}"));
        assert!(x.is_finite() && x >= 0.0, "{key} = {x}");
    }
    assert_eq!(v["width"], 64);
    assert_eq!(v["height"], 48);
    assert_eq!(v["model"], "prior");
    assert_eq!(v["frames"], 3);
    assert_eq!(v["enhance"], "fusion");
    assert!(v["total_ms"].as_f64().unwrap() >= v["infer_ms"].as_f64().unwrap());
    // Zero frames is refused.
    let out = run(&["bench", "depth", input.to_str().unwrap(), "--frames", "0"]);
    assert!(!out.status.success());
}

#[test]
fn depth_format_names_parse() {
    assert_eq!("npy".parse::<DepthFormat>().unwrap(), DepthFormat::Npy);
    assert!("tiff".parse::<DepthFormat>().is_err());
}
