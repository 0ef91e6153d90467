//! UDepth's domain-projection prior, the native `prior` backend (SPEC §2):
//! `d(x) = 0.46353632 + 0.49598983·R(x) − 0.38875134·M(x)` with `R`, `M` from the RMI space.
//!
//! Its values lie in [0.07478, 0.95953] (R = 0, M = 1 and R = 1, M = 0), so the png16 scale of
//! the prior is 1.0, like UDepth's [0.001, 1]. Convention: inverse-relative (larger = nearer).

use super::resize::downsample2x2_mean;
use super::rmi::{ModelInput, prepare_input, unit};
use super::{DepthError, DepthMap, InputSpace};
use image::RgbImage;

/// Intercept of the projection.
pub const C0: f32 = 0.463_536_32;
/// Weight of `R`.
pub const C_R: f32 = 0.495_989_83;
/// Weight of `M = max(G, B)` (negative: blue/green light means farther).
pub const C_M: f32 = -0.388_751_34;

/// Upper end of the prior's value range (the png16 scale, `X-Depth-Scale`).
pub const VALUE_MAX: f32 = 1.0;

/// The prior of one pixel from `R` and `M` in [0, 1].
#[inline]
pub fn prior_value(r: f32, m: f32) -> f32 {
    C0 + C_R * r + C_M * m
}

/// The prior at the image's own resolution (the native backend).
pub fn prior(img: &RgbImage) -> DepthMap {
    let data = img
        .as_raw()
        .chunks_exact(3)
        .map(|px| prior_value(unit(px[0]), unit(px[1].max(px[2]))))
        .collect();
    DepthMap::new(img.width(), img.height(), data)
}

/// The prior of a prepared RMI model input, at that input's size.
pub fn prior_of_input(input: &ModelInput) -> Result<DepthMap, DepthError> {
    if input.space != InputSpace::Rmi {
        return Err(DepthError::InvalidParameter(
            "the prior reads the RMI space, not RGB".into(),
        ));
    }
    let n = input.width as usize * input.height as usize;
    let (r, m) = (&input.data[..n], &input.data[n..2 * n]);
    let data = r.iter().zip(m).map(|(&r, &m)| prior_value(r, m)).collect();
    Ok(DepthMap::new(input.width, input.height, data))
}

/// What the repository's ONNX prior (`models/prior`) computes for `img`: the image resized to
/// 640×480 and converted to RMI (as [`prepare_input`] does for any model), the prior at
/// 480×640, then the mean of each 2×2 block → 320×240.
pub fn onnx_prior_reference(img: &RgbImage) -> Result<DepthMap, DepthError> {
    let input = prepare_input(img, InputSpace::Rmi, 640, 480)?;
    downsample2x2_mean(&prior_of_input(&input)?)
}
