//! Depth mathematics (SPEC §2), pure functions over buffers: the RMI input space, UDepth's
//! domain-projection prior, the guided filter, and bilinear resizing.
//!
//! Nothing here does I/O or blocks on anything; the pipeline (`crate::pipeline`) runs these
//! functions on the bounded CPU pool.
//!
//! - [`rmi`]: RMI conversion (`R`, `M = max(G, B)`, `I = 0.299R + 0.587G + 0.114B`, in [0, 1])
//!   and model input preparation (bilinear resize to the model size, then CHW f32 planes).
//! - [`prior`]: the native `prior` backend, `d = 0.46353632 + 0.49598983·R − 0.38875134·M`.
//! - [`guided`]: He et al.'s guided filter in its O(1) box-filter form.
//! - [`resize`]: bilinear resizing with half-pixel centres and the 2×2 average downsample.
//! - [`points`]: sparse range points (parsing, frame mapping, measurement knobs) and
//!   [`metric`]: metric depth from them and the relative map (SPEC §7).

pub mod guided;
pub mod mask_guided;
pub mod metric;
pub mod points;
pub mod prior;
pub mod resize;
pub mod rmi;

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
        // Sixteen running minima and maxima compared lane by lane: `f32::min`'s NaN rule
        // kept the obvious fold scalar (it was most of a colour map's encoding time).
        // A non-finite sample enters as +∞ to the minima and −∞ to the maxima.
        const L: usize = 16;
        let (mut lo, mut hi) = ([f32::INFINITY; L], [f32::NEG_INFINITY; L]);
        let mut take = |lane: usize, v: f32| {
            let finite = v.abs() < f32::INFINITY;
            let (a, b) = if finite {
                (v, v)
            } else {
                (f32::INFINITY, f32::NEG_INFINITY)
            };
            lo[lane] = if a < lo[lane] { a } else { lo[lane] };
            hi[lane] = if b > hi[lane] { b } else { hi[lane] };
        };
        let chunks = self.data.chunks_exact(L);
        let rest = chunks.remainder();
        for c in chunks {
            for (lane, &v) in c.iter().enumerate() {
                take(lane, v);
            }
        }
        for (lane, &v) in rest.iter().enumerate() {
            take(lane, v);
        }
        let lo = lo
            .iter()
            .fold(f32::INFINITY, |m, &v| if v < m { v } else { m });
        let hi = hi
            .iter()
            .fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
        (lo <= hi).then_some((lo, hi))
    }

    /// Pixel value at (x, y); panics when out of bounds.
    pub fn get(&self, x: u32, y: u32) -> f32 {
        assert!(
            x < self.width && y < self.height,
            "DepthMap index out of bounds"
        );
        self.data[y as usize * self.width as usize + x as usize]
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
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema,
)]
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

/// Invalid arguments to the depth mathematics (sizes or filter parameters).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DepthError {
    /// A map or image with no pixels, or a target size of zero.
    #[error("empty map: {0}")]
    Empty(String),
    /// Two buffers that must have the same size do not.
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    /// A filter parameter out of range (`gf_radius`, `gf_eps`).
    #[error("{0}")]
    InvalidParameter(String),
}

impl DepthError {
    pub fn kind(&self) -> crate::ErrorKind {
        match self {
            DepthError::InvalidParameter(_) => crate::ErrorKind::BadParameter,
            DepthError::Empty(_) | DepthError::SizeMismatch(_) => crate::ErrorKind::Unprocessable,
        }
    }
}

impl From<DepthError> for crate::error::Error {
    fn from(e: DepthError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lane-wise range equals the plain fold over finite samples, whatever the length
    /// (around the 16-lane block) and wherever NaN and infinities sit.
    #[test]
    fn finite_range_is_the_min_and_max_of_the_finite_samples() {
        let naive = |d: &[f32]| {
            let mut it = d.iter().copied().filter(|v| v.is_finite());
            let first = it.next()?;
            Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
        };
        let mut x = 0.37_f32;
        for n in [0, 1, 2, 15, 16, 17, 31, 33, 1000] {
            for pattern in 0..4 {
                let data: Vec<f32> = (0..n)
                    .map(|i| {
                        x = (x * 97.0 + 0.123).fract();
                        match (pattern, i % 5) {
                            (1, 0) => f32::NAN,
                            (2, 1) => f32::INFINITY,
                            (2, 2) => f32::NEG_INFINITY,
                            (3, _) => f32::NAN,
                            _ => x * 20.0 - 10.0,
                        }
                    })
                    .collect();
                let map = DepthMap::new(n as u32, 1, data.clone());
                assert_eq!(map.finite_range(), naive(&data), "n {n}, pattern {pattern}");
            }
        }
        let one = DepthMap::new(3, 1, vec![f32::NAN, 2.5, f32::INFINITY]);
        assert_eq!(one.finite_range(), Some((2.5, 2.5)));
    }
}
