//! Manifest parsing and validation against a graph description (no ONNX Runtime needed).

use std::path::Path;

use aquadepth::ErrorKind;
use aquadepth::depth::{Convention, InputSpace};
use aquadepth::engine::manifest::MANIFEST_FILE;
use aquadepth::engine::registry::{EMBEDDED_PRIOR_NAME, embedded_prior_manifest};
use aquadepth::engine::{EngineError, Manifest, PoolConfig, TensorInfo};

const GOOD: &str = r#"
name = "udepth-rmi"
file = "model.onnx"
input = "input"
output = "depth"
input_space = "rmi"
input_size = [640, 480]
output_size = [320, 240]
value_range = [0.001, 1.0]
convention = "inverse-relative"
dynamic_batch = true
"#;

fn parse(text: &str) -> Result<Manifest, String> {
    Manifest::parse(text, Path::new("/models/x"))
}

fn tensor(name: &str, dims: &[i64]) -> TensorInfo {
    TensorInfo {
        name: name.into(),
        element: Some("f32".into()),
        dims: dims.to_vec(),
    }
}

#[test]
fn good_manifest_parses_with_all_fields() {
    let m = parse(GOOD).unwrap();
    assert_eq!(m.name, "udepth-rmi");
    assert_eq!(m.input_space, InputSpace::Rmi);
    assert_eq!(m.convention, Convention::InverseRelative);
    assert_eq!(m.input_size, [640, 480]);
    assert_eq!(m.output_size, [320, 240]);
    assert_eq!(m.value_range, [0.001, 1.0]);
    assert!(m.dynamic_batch);
    assert_eq!(m.model_path(), Path::new("/models/x/model.onnx"));
    assert_eq!(m.input_shape(2), [2, 3, 480, 640]);
    assert_eq!(m.input_len(), 3 * 480 * 640);
    assert_eq!(m.output_len(), 320 * 240);
    assert_eq!(m.workers, None);
}

#[test]
fn overrides_are_read_and_win_over_the_pool_config() {
    let text = format!("{GOOD}workers = 3\nintra_threads = 2\nqueue_capacity = 5\nmax_batch = 4\n");
    let m = parse(&text).unwrap();
    let config = PoolConfig {
        workers: Some(1),
        intra_threads: Some(1),
        queue_capacity: 32,
        max_batch: 1,
        ..PoolConfig::default()
    };
    let r = config.resolve(&m);
    assert_eq!(
        (r.workers, r.intra_threads, r.queue_capacity, r.max_batch),
        (3, 2, 5, 4)
    );
}

#[test]
fn default_pool_fills_the_cores_without_oversubscription() {
    let m = parse(GOOD).unwrap();
    let cores = aquadepth::config::available_cores();
    let r = PoolConfig::default().resolve(&m);
    assert_eq!(r.intra_threads, 1);
    assert_eq!(r.workers, cores);
    let r = PoolConfig {
        intra_threads: Some(cores),
        ..PoolConfig::default()
    }
    .resolve(&m);
    assert_eq!(r.workers * r.intra_threads, cores);
    // A fixed-batch model never batches, whatever the config says.
    let fixed = parse(&GOOD.replace("dynamic_batch = true", "dynamic_batch = false")).unwrap();
    let r = PoolConfig {
        max_batch: 8,
        ..PoolConfig::default()
    }
    .resolve(&fixed);
    assert_eq!(r.max_batch, 1);
}

#[test]
fn malformed_toml_is_a_clear_error() {
    let err = parse("name = \"x\"\nfile = ").unwrap_err();
    assert!(err.starts_with("malformed"), "{err}");
    let err = parse(&GOOD.replace("input_space = \"rmi\"", "input_space = \"hsv\"")).unwrap_err();
    assert!(err.contains("hsv") || err.contains("input_space"), "{err}");
    let err = parse(&GOOD.replace("convention = \"inverse-relative\"\n", "")).unwrap_err();
    assert!(err.contains("convention"), "missing field named: {err}");
    let err = parse(&format!("{GOOD}wokers = 2\n")).unwrap_err();
    assert!(err.contains("wokers"), "unknown key named: {err}");
}

#[test]
fn out_of_range_fields_are_rejected() {
    for (from, to, needle) in [
        ("name = \"udepth-rmi\"", "name = \"bad name!\"", "name"),
        (
            "input_size = [640, 480]",
            "input_size = [0, 480]",
            "input_size",
        ),
        (
            "output_size = [320, 240]",
            "output_size = [320, 99999]",
            "output_size",
        ),
        (
            "value_range = [0.001, 1.0]",
            "value_range = [1.0, 0.5]",
            "value_range",
        ),
        ("file = \"model.onnx\"", "file = \"\"", "file"),
        ("output = \"depth\"", "output = \"\"", "output"),
    ] {
        let err = parse(&GOOD.replace(from, to)).unwrap_err();
        assert!(err.contains(needle), "{to}: {err}");
    }
    let err = parse(&format!("{GOOD}workers = 0\n")).unwrap_err();
    assert!(err.contains("workers must be at least 1"), "{err}");
    let fixed = GOOD.replace("dynamic_batch = true", "dynamic_batch = false");
    let err = parse(&format!("{fixed}max_batch = 4\n")).unwrap_err();
    assert!(err.contains("dynamic_batch"), "{err}");
}

#[test]
fn load_accepts_a_file_or_its_folder_and_reports_the_path() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(MANIFEST_FILE), GOOD).unwrap();
    let from_dir = Manifest::load(dir.path()).unwrap();
    let from_file = Manifest::load(&dir.path().join(MANIFEST_FILE)).unwrap();
    assert_eq!(from_dir, from_file);
    assert_eq!(from_dir.model_path(), dir.path().join("model.onnx"));

    let empty = tempfile::tempdir().unwrap();
    let err = Manifest::load(empty.path()).unwrap_err();
    assert!(matches!(err, EngineError::Manifest { .. }), "{err:?}");
    assert!(err.to_string().contains("manifest.toml"), "{err}");
    assert!(err.to_string().contains("cannot read"), "{err}");

    std::fs::write(dir.path().join("broken.toml"), "this is = = not toml").unwrap();
    let err = Manifest::load(&dir.path().join("broken.toml")).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::BadParameter);
    assert!(err.to_string().contains("broken.toml") && err.to_string().contains("malformed"));

    let big = dir.path().join("huge.toml");
    std::fs::write(&big, vec![b'#'; 100_000]).unwrap();
    let err = Manifest::load(&big).unwrap_err();
    assert!(err.to_string().contains("too large"), "{err}");
}

#[test]
fn graph_check_accepts_the_udepth_contract() {
    let m = parse(GOOD).unwrap();
    let inputs = [tensor("input", &[-1, 3, 480, 640])];
    let outputs = [
        tensor("bin_edges", &[-1, 81]),
        tensor("depth", &[-1, 1, 240, 320]),
    ];
    m.check_graph(&inputs, &outputs).unwrap();
    // Dynamic spatial dimensions are fine: the manifest fixes them.
    m.check_graph(
        &[tensor("input", &[-1, 3, -1, -1])],
        &[tensor("depth", &[-1, 1, -1, -1])],
    )
    .unwrap();
}

#[test]
fn graph_check_names_what_does_not_match() {
    let m = parse(GOOD).unwrap();
    let out = [tensor("depth", &[-1, 1, 240, 320])];
    let cases: Vec<(Vec<TensorInfo>, Vec<TensorInfo>, &str)> = vec![
        (
            vec![tensor("image", &[-1, 3, 480, 640])],
            out.to_vec(),
            "no input named \"input\"",
        ),
        (
            vec![tensor("input", &[-1, 3, 480, 640])],
            vec![tensor("out", &[-1, 1, 240, 320])],
            "no output named \"depth\"",
        ),
        (vec![tensor("input", &[-1, 3, 480])], out.to_vec(), "rank 4"),
        (
            vec![tensor("input", &[-1, 3, 240, 320])],
            out.to_vec(),
            "height is 240",
        ),
        (
            vec![tensor("input", &[-1, 1, 480, 640])],
            out.to_vec(),
            "channels is 1",
        ),
        (
            vec![tensor("input", &[1, 3, 480, 640])],
            out.to_vec(),
            "fixed at 1",
        ),
        (
            vec![tensor("input", &[-1, 3, 480, 640])],
            vec![tensor("depth", &[-1, 1, 480, 640])],
            "output depth",
        ),
        (
            vec![tensor("input", &[-1, 3, 480, 640]), tensor("scale", &[1])],
            out.to_vec(),
            "exactly one",
        ),
        (
            vec![TensorInfo {
                element: Some("i64".into()),
                ..tensor("input", &[-1, 3, 480, 640])
            }],
            out.to_vec(),
            "f32",
        ),
    ];
    for (inputs, outputs, needle) in cases {
        let err = m.check_graph(&inputs, &outputs).unwrap_err();
        assert!(err.contains(needle), "expected {needle:?} in: {err}");
    }
    let fixed = parse(&GOOD.replace("dynamic_batch = true", "dynamic_batch = false")).unwrap();
    let err = fixed
        .check_graph(&[tensor("input", &[-1, 3, 480, 640])], &out)
        .unwrap_err();
    assert!(err.contains("set dynamic_batch = true"), "{err}");
    let err = fixed
        .check_graph(
            &[tensor("input", &[4, 3, 480, 640])],
            &[tensor("depth", &[4, 1, 240, 320])],
        )
        .unwrap_err();
    assert!(err.contains("must be 1"), "{err}");
    fixed
        .check_graph(
            &[tensor("input", &[1, 3, 480, 640])],
            &[tensor("depth", &[1, 1, 240, 320])],
        )
        .unwrap();
}

#[test]
fn the_embedded_prior_manifest_has_the_udepth_contract() {
    let m = embedded_prior_manifest();
    assert_eq!(m.name, EMBEDDED_PRIOR_NAME);
    assert_eq!(m.input_size, [640, 480]);
    assert_eq!(m.output_size, [320, 240]);
    assert_eq!(m.input_space, InputSpace::Rmi);
    assert_eq!(m.convention, Convention::InverseRelative);
    assert!(m.dynamic_batch);
    // The prior's values lie in [a - c, a + b] for R, M in [0, 1].
    let (a, b, c) = (0.463_536_32f32, 0.495_989_83f32, 0.388_751_34f32);
    assert!(m.value_range[0] <= a - c && a - c - m.value_range[0] < 1e-5);
    assert!(m.value_range[1] >= a + b && m.value_range[1] - (a + b) < 1e-5);
    // And the committed folder says the same as what is compiled in.
    let on_disk = Manifest::load(Path::new("models/prior")).unwrap();
    assert_eq!(
        Manifest {
            base_dir: m.base_dir.clone(),
            ..on_disk
        },
        m
    );
}

#[test]
fn model_info_has_an_openapi_schema_without_internal_fields() {
    use utoipa::PartialSchema;
    let manifest = serde_json::to_value(Manifest::schema()).unwrap();
    let props = manifest["properties"].as_object().unwrap();
    for key in [
        "name",
        "input_size",
        "value_range",
        "convention",
        "dynamic_batch",
        "max_batch",
    ] {
        assert!(props.contains_key(key), "{key} missing from {props:?}");
    }
    assert!(!props.contains_key("base_dir"));
    let info = serde_json::to_value(aquadepth::engine::ModelInfo::schema()).unwrap();
    let props = info["properties"].as_object().unwrap();
    for key in [
        "name", "source", "status", "error", "required", "manifest", "pool",
    ] {
        assert!(props.contains_key(key), "{key} missing from {props:?}");
    }
    // And what is serialised matches: no base_dir in the JSON either.
    let json = serde_json::to_value(embedded_prior_manifest()).unwrap();
    assert!(json.get("base_dir").is_none());
    assert_eq!(json["name"], EMBEDDED_PRIOR_NAME);
}
