//! Fixtures of the evaluation tests: synthetic underwater frames rendered from a known depth
//! map with `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`, so every frame comes with exact
//! ground truth.
#![allow(dead_code)]

use aquadepth::depth::DepthMap;
use image::RgbImage;

/// A frame and the metric depth it was rendered from.
pub struct Scene {
    pub image: RgbImage,
    pub depth: DepthMap,
}

/// A sloping sea floor (far at the top, near at the bottom) with a nearer block whose position
/// depends on `seed`, textured so that enhancement has edges to work on; `0` depth (no
/// measurement, as in FLSea) in the top-left corner.
pub fn scene(w: u32, h: u32, seed: u32) -> Scene {
    let beta = [0.55f32, 0.11, 0.08];
    let backscatter = [0.06f32, 0.42, 0.52];
    let bx = 0.2 + 0.1 * (seed % 4) as f32;
    let mut depth = Vec::with_capacity((w * h) as usize);
    let image = RgbImage::from_fn(w, h, |x, y| {
        let fx = x as f32 / w as f32;
        let fy = y as f32 / h as f32;
        let in_block = (bx..bx + 0.3).contains(&fx) && (0.45..0.85).contains(&fy);
        let z = if in_block {
            1.2 + 0.5 * fy
        } else {
            1.0 + 7.0 * (1.0 - fy)
        };
        let tex = 0.55 + 0.35 * (((x / 6) + (y / 6) + seed) % 2) as f32;
        let albedo = if in_block {
            [0.85, 0.55, 0.35]
        } else {
            [0.65 * tex, 0.6 * tex, 0.45 * tex]
        };
        let mut px = [0u8; 3];
        for c in 0..3 {
            let t = (-beta[c] * z).exp();
            px[c] = ((albedo[c] * t + backscatter[c] * (1.0 - t)).clamp(0.0, 1.0) * 255.0).round()
                as u8;
        }
        depth.push(if x < w / 8 && y < h / 8 { 0.0 } else { z });
        image::Rgb(px)
    });
    Scene {
        image,
        depth: DepthMap::new(w, h, depth),
    }
}
