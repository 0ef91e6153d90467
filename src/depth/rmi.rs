//! The RMI input space of UDepth and the preparation of a model's input tensor.
//!
//! `R` = red, `M = max(G, B)`, `I = 0.299R + 0.587G + 0.114B`, each in [0, 1] (8-bit values
//! divided by 255). No mean/std normalisation (SPEC §2).
//!
//! Model input: the 8-bit RGB image is turned into f32 planes in [0, 1], each plane resized
//! bilinearly with half-pixel centres ([`super::resize`]) to the model's input size, and only
//! then converted to RMI (so `M` is the max of the *resized* G and B, as when a resized image
//! is fed to the authors' transform). The resize stays in f32: no re-quantisation to 8 bits.

use super::resize::resize_plane;
use super::{DepthError, DepthMap, InputSpace};
use image::RgbImage;

/// Luma weights of the `I` channel (ITU-R BT.601).
pub const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// `v / 255` for every 8-bit value, computed by division (bit-identical to `img / 255.0` in
/// f32, which multiplying by a rounded `1/255` is not).
pub static UNIT: [f32; 256] = {
    let mut t = [0.0f32; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = i as f32 / 255.0;
        i += 1;
    }
    t
};

/// An 8-bit value scaled to [0, 1].
#[inline]
pub fn unit(v: u8) -> f32 {
    UNIT[v as usize]
}

/// Luma of an RGB triple already in [0, 1].
#[inline]
pub fn luma(r: f32, g: f32, b: f32) -> f32 {
    LUMA[0] * r + LUMA[1] * g + LUMA[2] * b
}

/// RMI of an RGB triple already in [0, 1].
#[inline]
pub fn rmi(r: f32, g: f32, b: f32) -> [f32; 3] {
    [r, g.max(b), luma(r, g, b)]
}

/// RMI of one 8-bit pixel.
#[inline]
pub fn rmi_pixel(px: [u8; 3]) -> [f32; 3] {
    let [r, g, b] = px.map(unit);
    rmi(r, g, b)
}

/// Plain RGB planes in [0, 1], CHW order (`3·W·H` values).
pub fn rgb_planes(img: &RgbImage) -> Vec<f32> {
    let n = img.width() as usize * img.height() as usize;
    let mut out = vec![0.0f32; 3 * n];
    let (r, rest) = out.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
        r[i] = unit(px[0]);
        g[i] = unit(px[1]);
        b[i] = unit(px[2]);
    }
    out
}

/// Convert CHW RGB planes (each of `n` values) to CHW RMI planes in place.
pub fn rgb_planes_to_rmi(planes: &mut [f32]) {
    assert_eq!(planes.len() % 3, 0, "rgb_planes_to_rmi: not three planes");
    let n = planes.len() / 3;
    let (r, rest) = planes.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    for i in 0..n {
        let [_, m, l] = rmi(r[i], g[i], b[i]);
        g[i] = m;
        b[i] = l;
    }
}

/// RMI planes of an 8-bit image at its own size, CHW order.
pub fn rmi_planes(img: &RgbImage) -> Vec<f32> {
    let mut planes = rgb_planes(img);
    rgb_planes_to_rmi(&mut planes);
    planes
}

/// The `I` channel of an 8-bit image, at its own size.
pub fn luma_map(img: &RgbImage) -> DepthMap {
    let data = img
        .as_raw()
        .chunks_exact(3)
        .map(|px| rmi_pixel([px[0], px[1], px[2]])[2])
        .collect();
    DepthMap::new(img.width(), img.height(), data)
}

/// A model's input tensor for one image: CHW f32 planes at the model's input size.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInput {
    pub width: u32,
    pub height: u32,
    pub space: InputSpace,
    /// `3 · width · height` values, channel-major (RMI: R, M, I; RGB: R, G, B).
    pub data: Vec<f32>,
}

impl ModelInput {
    /// The `I` channel of the image the model saw (the guide of the guided filter).
    pub fn luma(&self) -> DepthMap {
        let n = self.width as usize * self.height as usize;
        let data = match self.space {
            InputSpace::Rmi => self.data[2 * n..3 * n].to_vec(),
            InputSpace::Rgb => (0..n)
                .map(|i| luma(self.data[i], self.data[n + i], self.data[2 * n + i]))
                .collect(),
        };
        DepthMap::new(self.width, self.height, data)
    }
}

/// Resize `img` bilinearly (half-pixel centres, in f32) to `width × height` and lay it out as
/// the model's CHW input in `space`.
pub fn prepare_input(
    img: &RgbImage,
    space: InputSpace,
    width: u32,
    height: u32,
) -> Result<ModelInput, DepthError> {
    if img.width() == 0 || img.height() == 0 {
        return Err(DepthError::Empty("the image has no pixels".into()));
    }
    if width == 0 || height == 0 {
        return Err(DepthError::Empty(format!(
            "model input size {width}×{height}"
        )));
    }
    let planes = rgb_planes(img);
    let (sw, sh) = (img.width() as usize, img.height() as usize);
    let (dw, dh) = (width as usize, height as usize);
    let mut data = if (sw, sh) == (dw, dh) {
        planes
    } else {
        let n = sw * sh;
        let mut out = Vec::with_capacity(3 * dw * dh);
        for c in 0..3 {
            out.extend(resize_plane(&planes[c * n..(c + 1) * n], sw, sh, dw, dh));
        }
        out
    };
    if space == InputSpace::Rmi {
        rgb_planes_to_rmi(&mut data);
    }
    Ok(ModelInput {
        width,
        height,
        space,
        data,
    })
}
