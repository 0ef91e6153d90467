//! ONNX Runtime execution providers: which hardware a model's sessions run on (see
//! docs/engine.md, "Execution providers").
//!
//! A model is given an ordered list (`--execution-providers cuda,cpu`, or its manifest's
//! `execution_providers`). Its first session tries each entry in turn: a provider the loaded
//! library does not contain (a CPU-only `libonnxruntime`), or one that cannot start (no
//! driver, no device, a missing CUDA/cuDNN library), is skipped with one log line naming the
//! reason when a later entry exists; when it was the last entry the model fails to load and
//! `/models` and `/readyz` give the reasons. The provider that worked is what the pool runs on
//! (its other sessions use it directly) and what `/models` and the metrics report.
//!
//! `cpu` is ONNX Runtime's default provider and always present; `cuda` and `tensorrt` are
//! registered through the `ort` crate's provider API with `error_on_failure`, so a provider
//! that does not register is an error here rather than a silent fall back inside ONNX Runtime.

use std::fmt;
use std::str::FromStr;

use ort::ep::ExecutionProvider as _;
use ort::session::builder::SessionBuilder;

/// One execution provider by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// ONNX Runtime's CPU provider (the default; always available).
    Cpu,
    /// NVIDIA CUDA (needs the GPU library: `scripts/install-ort.sh --gpu`).
    Cuda,
    /// NVIDIA TensorRT (needs the GPU library and TensorRT's own libraries).
    Tensorrt,
}

impl Provider {
    pub const ALL: [Provider; 3] = [Provider::Cpu, Provider::Cuda, Provider::Tensorrt];

    pub fn name(self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::Cuda => "cuda",
            Provider::Tensorrt => "tensorrt",
        }
    }
}

impl fmt::Display for Provider {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Provider {
    type Err = String;

    fn from_str(s: &str) -> Result<Provider, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            "tensorrt" | "trt" => Ok(Provider::Tensorrt),
            other => Err(format!(
                "unknown execution provider '{other}' (expected cpu, cuda or tensorrt)"
            )),
        }
    }
}

/// An ordered list of providers, as one setting (`cuda,cpu`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(transparent)]
pub struct ProviderList(pub Vec<Provider>);

impl FromStr for ProviderList {
    type Err = String;

    fn from_str(s: &str) -> Result<ProviderList, String> {
        parse_list(s).map(ProviderList)
    }
}

impl fmt::Display for ProviderList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.0.iter().map(|p| p.name()).collect();
        f.write_str(&names.join(","))
    }
}

/// Parse an ordered, comma-separated list (`cuda,cpu`): non-empty, no name twice.
pub fn parse_list(s: &str) -> Result<Vec<Provider>, String> {
    let mut out = Vec::new();
    for name in s.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let p: Provider = name.parse()?;
        if out.contains(&p) {
            return Err(format!("execution provider '{p}' is listed twice"));
        }
        out.push(p);
    }
    if out.is_empty() {
        return Err("the execution provider list is empty".into());
    }
    Ok(out)
}

/// Add `provider` to `builder` (nothing to add for the CPU provider). `Err` says why it
/// cannot be used: not in this library, or refused when registered.
pub fn register(
    provider: Provider,
    device_id: i32,
    builder: SessionBuilder,
) -> Result<SessionBuilder, String> {
    let not_built = |what: &str| {
        format!(
            "this ONNX Runtime library was built without the {what} provider (a CPU-only \
             library; scripts/install-ort.sh --gpu installs the GPU one into .ort-gpu/)"
        )
    };
    let dispatch = match provider {
        Provider::Cpu => return Ok(builder),
        Provider::Cuda => {
            let ep = ort::ep::CUDA::default().with_device_id(device_id);
            if !ort::ep::CUDA::is_available().map_err(|e| e.to_string())? {
                return Err(not_built("CUDA"));
            }
            ep.build().error_on_failure()
        }
        Provider::Tensorrt => {
            let ep = ort::ep::TensorRT::default().with_device_id(device_id);
            if !ort::ep::TensorRT::is_available().map_err(|e| e.to_string())? {
                return Err(not_built("TensorRT"));
            }
            ep.build().error_on_failure()
        }
    };
    builder
        .with_execution_providers([dispatch])
        .map_err(|e| format!("registering it failed: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_in_order_and_refuse_unknown_or_repeated_names() {
        assert_eq!(
            parse_list("cuda, cpu").unwrap(),
            [Provider::Cuda, Provider::Cpu]
        );
        assert_eq!(parse_list("TensorRT,cuda,cpu").unwrap().len(), 3);
        assert!(
            parse_list("gpu")
                .unwrap_err()
                .contains("unknown execution provider 'gpu'")
        );
        assert!(parse_list("cpu,cpu").unwrap_err().contains("twice"));
        assert!(parse_list(" , ").unwrap_err().contains("empty"));
        for p in Provider::ALL {
            assert_eq!(p.name().parse::<Provider>().unwrap(), p);
        }
    }
}
