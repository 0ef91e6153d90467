//! Depth mathematics (SPEC §2), pure functions over buffers: the RMI input space, UDepth's
//! domain-projection prior, the guided filter, and bilinear resizing.

/// A single-channel f32 map, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl DepthMap {
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Self {
        assert_eq!(
            data.len(),
            width as usize * height as usize,
            "DepthMap size mismatch"
        );
        DepthMap {
            width,
            height,
            data,
        }
    }

    /// Smallest and largest finite value (None when there is none).
    pub fn finite_range(&self) -> Option<(f32, f32)> {
        let mut it = self.data.iter().copied().filter(|v| v.is_finite());
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
    }
}

/// Which colour space a model reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputSpace {
    Rmi,
    Rgb,
}

/// What the values of a depth map mean (SPEC §2, output convention).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Convention {
    /// Relative, unitless, larger = nearer (UDepth and the prior).
    InverseRelative,
    /// Metres, larger = farther.
    Metric,
}

impl Convention {
    pub fn name(self) -> &'static str {
        match self {
            Convention::InverseRelative => "inverse-relative",
            Convention::Metric => "metric",
        }
    }
}
