//! Model manifests: the TOML file beside each `.onnx` that says what the graph expects and what
//! its output means (SPEC §2), and its validation against the graph ONNX Runtime actually loaded.
//!
//! ```toml
//! name = "udepth-rmi"          # letters, digits, '.', '_', '-'; `prior` is reserved
//! file = "model.onnx"          # relative to the manifest's folder
//! input = "input"              # input tensor name, [N, 3, H, W] f32
//! output = "depth"             # output tensor name, [N, 1, h, w] f32
//! input_space = "rmi"          # rmi | rgb
//! input_size = [640, 480]      # [width, height]
//! output_size = [320, 240]     # [width, height]
//! value_range = [0.001, 1.0]   # [lo, hi] of the output values
//! convention = "inverse-relative"  # inverse-relative | metric
//! dynamic_batch = true         # the graph's batch dimension is symbolic
//! # optional per-model overrides of the pool configuration:
//! # workers = 2, intra_threads = 1, queue_capacity = 32, max_batch = 4
//! ```
//!
//! Unknown keys are errors (a misspelt override must not be silently ignored).

use std::path::{Path, PathBuf};

use crate::depth::{Convention, InputSpace};

use super::EngineError;

/// File name looked up when [`Manifest::load`] is given a folder.
pub const MANIFEST_FILE: &str = "manifest.toml";

/// Manifests larger than this are not manifests (protects against pointing at the .onnx).
const MAX_MANIFEST_BYTES: u64 = 64 * 1024;

/// Largest accepted width or height of a model tensor.
const MAX_SIDE: u32 = 16_384;

/// A parsed and checked model manifest.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub name: String,
    pub file: String,
    pub input: String,
    pub output: String,
    /// `rmi` or `rgb`.
    #[schema(value_type = String, example = "rmi")]
    pub input_space: InputSpace,
    /// `[width, height]` of the input tensor's spatial dimensions.
    pub input_size: [u32; 2],
    /// `[width, height]` of the output tensor's spatial dimensions.
    pub output_size: [u32; 2],
    /// `[lo, hi]` the output values lie in.
    pub value_range: [f32; 2],
    /// `inverse-relative` or `metric`.
    #[schema(value_type = String, example = "inverse-relative")]
    pub convention: Convention,
    pub dynamic_batch: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workers: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intra_threads: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue_capacity: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_batch: Option<usize>,
    /// Execution providers to try in order for this model (overrides the server's
    /// `--execution-providers`), e.g. `["cuda", "cpu"]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Vec<String>>)]
    pub execution_providers: Option<Vec<super::providers::Provider>>,
    /// GPU device of `cuda`/`tensorrt` for this model (overrides `--device-id`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device_id: Option<i32>,
    /// Folder the manifest was read from; `file` is resolved against it.
    #[serde(skip)]
    #[schema(ignore)]
    pub base_dir: PathBuf,
}

/// A graph input or output as ONNX Runtime reports it: dimension `-1` is symbolic/dynamic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    /// Element type, e.g. `f32`; `None` when the value is not a tensor.
    pub element: Option<String>,
    pub dims: Vec<i64>,
}

impl TensorInfo {
    fn describe(&self) -> String {
        let dims: Vec<String> = self
            .dims
            .iter()
            .map(|&d| {
                if d < 0 {
                    "?".to_string()
                } else {
                    d.to_string()
                }
            })
            .collect();
        format!(
            "{} {} [{}]",
            self.name,
            self.element.as_deref().unwrap_or("non-tensor"),
            dims.join(", ")
        )
    }
}

impl Manifest {
    /// Reads a manifest from a `.toml` file, or from `manifest.toml` inside a folder.
    pub fn load(path: &Path) -> Result<Manifest, EngineError> {
        let file = if path.is_dir() {
            path.join(MANIFEST_FILE)
        } else {
            path.to_path_buf()
        };
        let err = |detail: String| EngineError::Manifest {
            path: file.display().to_string(),
            detail,
        };
        let meta = std::fs::metadata(&file).map_err(|e| err(format!("cannot read it: {e}")))?;
        if meta.len() > MAX_MANIFEST_BYTES {
            return Err(err(format!(
                "{} bytes is too large for a manifest (limit {MAX_MANIFEST_BYTES}); \
                 point at the manifest, not at the model",
                meta.len()
            )));
        }
        let text =
            std::fs::read_to_string(&file).map_err(|e| err(format!("cannot read it: {e}")))?;
        let base_dir = file
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        Manifest::parse(&text, &base_dir).map_err(err)
    }

    /// Parses and checks manifest text; `file` will be resolved against `base_dir`.
    /// The error is a plain description (callers add the path).
    pub fn parse(text: &str, base_dir: &Path) -> Result<Manifest, String> {
        let mut manifest: Manifest =
            toml::from_str(text).map_err(|e| format!("malformed: {}", e.to_string().trim()))?;
        manifest.base_dir = base_dir.to_path_buf();
        manifest.check()?;
        Ok(manifest)
    }

    /// The `.onnx` file this manifest describes.
    pub fn model_path(&self) -> PathBuf {
        self.base_dir.join(&self.file)
    }

    /// Input tensor shape for a batch of `n`: `[n, 3, height, width]`.
    pub fn input_shape(&self, n: usize) -> [usize; 4] {
        [
            n,
            3,
            self.input_size[1] as usize,
            self.input_size[0] as usize,
        ]
    }

    /// Number of f32 values of one input image (CHW).
    pub fn input_len(&self) -> usize {
        3 * self.input_size[0] as usize * self.input_size[1] as usize
    }

    /// Number of f32 values of one output map.
    pub fn output_len(&self) -> usize {
        self.output_size[0] as usize * self.output_size[1] as usize
    }

    /// Field-level checks that need no graph.
    fn check(&self) -> Result<(), String> {
        let name_ok = !self.name.is_empty()
            && self.name.len() <= 64
            && !self.name.starts_with('.')
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
        if !name_ok {
            return Err(format!(
                "name {:?} must be 1-64 characters of letters, digits, '.', '_', '-' \
                 (not starting with '.')",
                self.name
            ));
        }
        if self.file.trim().is_empty() {
            return Err("file must name the .onnx model".into());
        }
        for (what, value) in [("input", &self.input), ("output", &self.output)] {
            if value.is_empty() {
                return Err(format!("{what} must name a tensor of the graph"));
            }
        }
        for (what, [w, h]) in [
            ("input_size", self.input_size),
            ("output_size", self.output_size),
        ] {
            if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
                return Err(format!(
                    "{what} [{w}, {h}] must be [width, height] with each side in 1..={MAX_SIDE}"
                ));
            }
        }
        let [lo, hi] = self.value_range;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(format!(
                "value_range [{lo}, {hi}] must be two finite numbers with lo < hi"
            ));
        }
        for (what, value) in [
            ("workers", self.workers),
            ("intra_threads", self.intra_threads),
            ("queue_capacity", self.queue_capacity),
            ("max_batch", self.max_batch),
        ] {
            if value == Some(0) {
                return Err(format!("{what} must be at least 1"));
            }
        }
        if self.max_batch.is_some_and(|b| b > 1) && !self.dynamic_batch {
            return Err("max_batch > 1 needs dynamic_batch = true".into());
        }
        Ok(())
    }

    /// Validates the manifest against the graph's real inputs and outputs: the named tensors
    /// exist, are f32 of rank 4, fixed dimensions equal the manifest's sizes (`[N, 3, H, W]` in,
    /// `[N, 1, h, w]` out), and the batch dimension is dynamic iff `dynamic_batch`.
    pub fn check_graph(&self, inputs: &[TensorInfo], outputs: &[TensorInfo]) -> Result<(), String> {
        let list = |ts: &[TensorInfo]| {
            ts.iter()
                .map(TensorInfo::describe)
                .collect::<Vec<_>>()
                .join("; ")
        };
        let input = inputs
            .iter()
            .find(|t| t.name == self.input)
            .ok_or_else(|| {
                format!(
                    "the graph has no input named {:?}; its inputs are: {}",
                    self.input,
                    list(inputs)
                )
            })?;
        if inputs.len() != 1 {
            return Err(format!(
                "the graph has {} inputs ({}); the engine feeds exactly one",
                inputs.len(),
                list(inputs)
            ));
        }
        let output = outputs
            .iter()
            .find(|t| t.name == self.output)
            .ok_or_else(|| {
                format!(
                    "the graph has no output named {:?}; its outputs are: {}",
                    self.output,
                    list(outputs)
                )
            })?;
        let [iw, ih] = self.input_size;
        let [ow, oh] = self.output_size;
        self.check_tensor("input", input, [3, ih as i64, iw as i64], "[N, 3, H, W]")?;
        self.check_tensor("output", output, [1, oh as i64, ow as i64], "[N, 1, h, w]")
    }

    fn check_tensor(
        &self,
        role: &str,
        t: &TensorInfo,
        expected: [i64; 3],
        layout: &str,
    ) -> Result<(), String> {
        if t.element.as_deref() != Some("f32") {
            return Err(format!("{role} {} must be an f32 tensor", t.describe()));
        }
        if t.dims.len() != 4 {
            return Err(format!(
                "{role} {} must have rank 4 ({layout}), not {}",
                t.describe(),
                t.dims.len()
            ));
        }
        let batch = t.dims[0];
        match (self.dynamic_batch, batch < 0) {
            (true, false) => {
                return Err(format!(
                    "{role} {}: the manifest says dynamic_batch = true but the graph's batch \
                     dimension is fixed at {batch}",
                    t.describe()
                ));
            }
            (false, true) => {
                return Err(format!(
                    "{role} {}: the graph's batch dimension is dynamic; set dynamic_batch = true",
                    t.describe()
                ));
            }
            (false, false) if batch != 1 => {
                return Err(format!(
                    "{role} {}: a fixed batch dimension must be 1, not {batch}",
                    t.describe()
                ));
            }
            _ => {}
        }
        let names = ["channels", "height", "width"];
        for ((&got, want), what) in t.dims[1..].iter().zip(expected).zip(names) {
            if got >= 0 && got != want {
                return Err(format!(
                    "{role} {}: {what} is {got} in the graph but the manifest implies {want} \
                     ({layout} with {}_size = [width, height])",
                    t.describe(),
                    role
                ));
            }
        }
        Ok(())
    }
}
