//! Shared helpers of the engine tests: ONNX Runtime presence, a minimal ONNX writer for
//! deliberately wrong graphs, and synthetic underwater frames.
#![allow(dead_code)]

use aquadepth::engine::runtime;

/// Loads ONNX Runtime or fails the test with the remedy (never skips silently).
pub fn require_ort() -> &'static runtime::Runtime {
    runtime::ensure().unwrap_or_else(|e| {
        panic!("this test needs ONNX Runtime: {e}\n(install it with scripts/install-ort.sh)")
    })
}

/// Protobuf encoding, just enough for ONNX ModelProto.
struct Pb(Vec<u8>);

impl Pb {
    fn new() -> Self {
        Pb(Vec::new())
    }
    fn varint(&mut self, mut v: u64) {
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.0.push(byte);
                return;
            }
            self.0.push(byte | 0x80);
        }
    }
    fn int(&mut self, field: u32, v: i64) -> &mut Self {
        self.varint(u64::from(field) << 3);
        self.varint(v as u64);
        self
    }
    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.varint((u64::from(field) << 3) | 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u32, m: &Pb) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

/// ONNX element type codes.
pub const FLOAT: i64 = 1;
pub const INT64: i64 = 7;

/// `name: elem[dims]`; a `None` dimension is symbolic (`N`).
fn value_info(name: &str, elem: i64, dims: &[Option<i64>]) -> Pb {
    let mut shape = Pb::new();
    for d in dims {
        let mut dim = Pb::new();
        match d {
            Some(v) => dim.int(1, *v),
            None => dim.str(2, "N"),
        };
        shape.msg(1, &dim);
    }
    let mut tensor = Pb::new();
    tensor.int(1, elem).msg(2, &shape);
    let mut ty = Pb::new();
    ty.msg(1, &tensor);
    let mut vi = Pb::new();
    vi.str(1, name).msg(2, &ty);
    vi
}

/// A valid ONNX model (IR 10, opset 17) whose only node is `Identity(input) -> output`, with
/// the given element type and shape on both sides: a graph that loads fine but breaks a
/// manifest's contract in a chosen way.
pub fn identity_model(input: &str, output: &str, elem: i64, dims: &[Option<i64>]) -> Vec<u8> {
    let mut node = Pb::new();
    node.str(1, input)
        .str(2, output)
        .str(3, "id")
        .str(4, "Identity");
    let mut graph = Pb::new();
    graph
        .msg(1, &node)
        .str(2, "identity")
        .msg(11, &value_info(input, elem, dims))
        .msg(12, &value_info(output, elem, dims));
    let mut opset = Pb::new();
    opset.str(1, "").int(2, 17);
    let mut model = Pb::new();
    model
        .int(1, 10)
        .msg(8, &opset)
        .str(2, "aquadepth engine tests")
        .msg(7, &graph);
    model.0
}

/// The manifest text for a model file, with the UDepth contract unless overridden.
pub fn manifest_text(name: &str, file: &str, extra: &str) -> String {
    let mut fields = vec![
        ("name", format!("{name:?}")),
        ("file", format!("{file:?}")),
        ("input", "\"input\"".to_string()),
        ("output", "\"output\"".to_string()),
        ("input_space", "\"rmi\"".to_string()),
        ("input_size", "[640, 480]".to_string()),
        ("output_size", "[320, 240]".to_string()),
        ("value_range", "[0.074784, 0.959527]".to_string()),
        ("convention", "\"inverse-relative\"".to_string()),
        ("dynamic_batch", "true".to_string()),
    ];
    for line in extra.lines().filter(|l| !l.trim().is_empty()) {
        let (k, v) = line.split_once('=').expect("key = value");
        let (k, v) = (k.trim(), v.trim().to_string());
        match fields.iter_mut().find(|(name, _)| *name == k) {
            Some(field) => field.1 = v,
            None => fields.push((Box::leak(k.to_string().into_boxed_str()), v)),
        }
    }
    fields.iter().map(|(k, v)| format!("{k} = {v}\n")).collect()
}

/// Absolute path of the committed prior model.
pub fn prior_onnx_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/prior/model.onnx")
}

/// A synthetic underwater frame rendered from a depth map (SPEC brief):
/// `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`, with a textured scene radiance `J`.
pub fn underwater_frame(width: u32, height: u32) -> image::RgbImage {
    let beta = [0.40f32, 0.12, 0.08];
    let backscatter = [0.05f32, 0.45, 0.55];
    image::RgbImage::from_fn(width, height, |x, y| {
        let (u, v) = (x as f32 / width as f32, y as f32 / height as f32);
        let z = 0.5 + 6.0 * v + 1.5 * (7.0 * u).sin().abs();
        let j = [
            0.6 + 0.4 * (13.0 * u + 5.0 * v).sin(),
            0.5 + 0.4 * (9.0 * v).cos(),
            0.4 + 0.3 * (11.0 * u * v).sin(),
        ];
        let px: Vec<u8> = (0..3)
            .map(|c| {
                let t = (-beta[c] * z).exp();
                let i = j[c].clamp(0.0, 1.0) * t + backscatter[c] * (1.0 - t);
                (i.clamp(0.0, 1.0) * 255.0).round() as u8
            })
            .collect();
        image::Rgb([px[0], px[1], px[2]])
    })
}
