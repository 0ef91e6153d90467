//! Synthetic underwater frames, rendered by the project itself for examples and benchmarks:
//! a clean colourful scene `J`, a depth map `z` (metres), and the underwater image of the
//! formation model `I_c = J_c·exp(−β_c z) + B_c·(1 − exp(−β_c z))`.
//! Deterministic (no randomness source), so figures are reproducible.

use image::RgbImage;

/// Water: attenuation `β_c` per metre and veiling light `B_c` in [0, 1], per channel R, G, B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Water {
    pub beta: [f32; 3],
    pub veil: [f32; 3],
}

impl Default for Water {
    /// Green-blue coastal water: red is lost first.
    fn default() -> Self {
        Water {
            beta: [0.60, 0.18, 0.12],
            veil: [0.08, 0.42, 0.52],
        }
    }
}

/// Integer hash → [0, 1): texture without a random-number crate.
fn hash01(x: u32, y: u32) -> f32 {
    let mut h = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// A clean scene: colour gradients, a checkerboard of coloured tiles and fine texture.
pub fn clean_scene(width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        let u = x as f32 / width.max(1) as f32;
        let v = y as f32 / height.max(1) as f32;
        let tile = ((x * 8 / width.max(1)) + (y * 6 / height.max(1))) % 4;
        let base = match tile {
            0 => [0.85, 0.30, 0.20],
            1 => [0.25, 0.70, 0.35],
            2 => [0.90, 0.80, 0.30],
            _ => [0.30, 0.40, 0.85],
        };
        let n = hash01(x / 2, y / 2) * 0.2 - 0.1;
        let shade = 0.6 + 0.4 * (1.0 - v) * (0.5 + 0.5 * u);
        let px = base.map(|c: f32| ((c * shade + n).clamp(0.0, 1.0) * 255.0).round() as u8);
        image::Rgb(px)
    })
}

/// A depth map in metres: a floor rising towards the top of the frame, with two rocks nearer.
pub fn depth_map(width: u32, height: u32) -> Vec<f32> {
    let (w, h) = (width as f32, height as f32);
    let mut z = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (x as f32 / w, y as f32 / h);
            let floor = 1.5 + 6.0 * (1.0 - v);
            let rock = |cx: f32, cy: f32, r: f32, d: f32| {
                let q = ((u - cx).powi(2) + (v - cy).powi(2)) / (r * r);
                if q < 1.0 { d + q } else { f32::INFINITY }
            };
            z.push(
                floor
                    .min(rock(0.3, 0.6, 0.15, 1.2))
                    .min(rock(0.72, 0.45, 0.12, 2.0)),
            );
        }
    }
    z
}

/// Render `clean` through the formation model at depths `depth` (one per pixel).
pub fn underwater(clean: &RgbImage, depth: &[f32], water: Water) -> RgbImage {
    assert_eq!(
        depth.len(),
        (clean.width() * clean.height()) as usize,
        "one depth per pixel"
    );
    let mut out = clean.clone();
    for (p, &z) in out.pixels_mut().zip(depth) {
        for c in 0..3 {
            let t = (-water.beta[c] * z).exp();
            let j = f32::from(p.0[c]) / 255.0;
            p.0[c] = ((j * t + water.veil[c] * (1.0 - t)) * 255.0).round() as u8;
        }
    }
    out
}

/// The example frame: [`clean_scene`] seen through [`Water::default`] at [`depth_map`].
pub fn example_frame(width: u32, height: u32) -> RgbImage {
    underwater(
        &clean_scene(width, height),
        &depth_map(width, height),
        Water::default(),
    )
}
