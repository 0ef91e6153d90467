//! Fixtures shared by the depth tests: synthetic underwater scenes rendered from a depth map
//! with `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`, and a small deterministic RNG.
#![allow(dead_code)]

use image::RgbImage;

/// xorshift64*: deterministic, no dependency.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

/// A scene of `w × h`: a sloping sea floor (far at the top, near at the bottom) with a
/// nearer box in the middle, rendered through water with a blue-green cast.
pub fn underwater_scene(w: u32, h: u32, seed: u64) -> RgbImage {
    let mut rng = Rng::new(seed);
    let beta = [0.60f32, 0.12, 0.09];
    let backscatter = [0.05f32, 0.45, 0.55];
    RgbImage::from_fn(w, h, |x, y| {
        let fy = y as f32 / h.max(1) as f32;
        let fx = x as f32 / w.max(1) as f32;
        let mut z = 1.0 + 6.0 * (1.0 - fy);
        let in_box = (0.35..0.65).contains(&fx) && (0.4..0.8).contains(&fy);
        if in_box {
            z = 1.5;
        }
        // Albedo: a texture so that the scene is not flat.
        let tex = 0.5 + 0.4 * ((x / 8 + y / 8) % 2) as f32 + 0.05 * rng.f32();
        let albedo = if in_box {
            [0.9, 0.5, 0.3]
        } else {
            [0.6 * tex, 0.55 * tex, 0.4 * tex]
        };
        let mut px = [0u8; 3];
        for c in 0..3 {
            let t = (-beta[c] * z).exp();
            let v = albedo[c] * t + backscatter[c] * (1.0 - t);
            px[c] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
        image::Rgb(px)
    })
}

/// A uniformly random RGB image.
pub fn random_image(w: u32, h: u32, seed: u64) -> RgbImage {
    let mut rng = Rng::new(seed);
    RgbImage::from_fn(w, h, |_, _| {
        image::Rgb([0, 0, 0].map(|_: u8| rng.below(256) as u8))
    })
}
