//! The pipeline on a synthetic underwater scene rendered here from a known clean image and
//! depth map with the formation model `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`: `fusion`
//! must move the mean colour of the frame toward the clean image's.

use aquadepth::enhance::{EnhanceParams, Method, enhance};
use image::{Rgb, RgbImage};

const W: u32 = 160;
const H: u32 = 120;

/// A clean, colourful scene: four tile colours with a brightness ramp.
fn clean() -> RgbImage {
    let tiles = [
        [220u8, 60, 40],
        [40, 180, 70],
        [230, 210, 60],
        [70, 90, 220],
        [200, 200, 200],
    ];
    RgbImage::from_fn(W, H, |x, y| {
        let t = tiles[((x / 20 + y / 20) % 5) as usize];
        let f = 0.7 + 0.3 * (x as f32 / W as f32);
        Rgb(t.map(|c| (f32::from(c) * f).round() as u8))
    })
}

/// Depth in metres: 1 m at the bottom of the frame to 6 m at the top.
fn depth(_x: u32, y: u32) -> f32 {
    1.0 + 5.0 * (1.0 - y as f32 / (H - 1) as f32)
}

fn render(j: &RgbImage) -> RgbImage {
    let beta = [0.55f32, 0.15, 0.10];
    let veil = [0.05f32, 0.40, 0.50];
    RgbImage::from_fn(W, H, |x, y| {
        let z = depth(x, y);
        let p = j.get_pixel(x, y).0;
        Rgb(std::array::from_fn(|c| {
            let t = (-beta[c] * z).exp();
            ((f32::from(p[c]) / 255.0 * t + veil[c] * (1.0 - t)) * 255.0).round() as u8
        }))
    })
}

fn mean_colour(img: &RgbImage) -> [f64; 3] {
    let mut s = [0.0; 3];
    for p in img.pixels() {
        for c in 0..3 {
            s[c] += f64::from(p[c]);
        }
    }
    s.map(|v| v / img.pixels().len() as f64)
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn fusion_moves_the_mean_colour_toward_the_clean_scene() {
    let j = clean();
    let i = render(&j);
    let mj = mean_colour(&j);
    let mi = mean_colour(&i);
    // The rendered frame really has a cast: red lost, blue-green veil.
    assert!(mi[0] < 0.6 * mj[0] && mi[2] > mi[0], "J {mj:?} I {mi:?}");

    let out = enhance(&i, &EnhanceParams::default()).unwrap();
    let mo = mean_colour(&out);
    let (before, after) = (distance(mi, mj), distance(mo, mj));
    let detail = format!("J {mj:.1?}, I {mi:.1?}, fusion {mo:.1?}");
    assert!(
        after < 0.9 * before,
        "distance to clean mean {before:.1} → {after:.1}: {detail}"
    );
    // The lost red comes back most, and the red/green balance moves toward the clean one.
    assert!(mo[0] > mi[0] + 15.0, "red: {detail}");
    let rg = |m: [f64; 3]| m[0] / m[1];
    assert!(
        (rg(mo) - rg(mj)).abs() < 0.8 * (rg(mi) - rg(mj)).abs(),
        "R/G: {detail}"
    );
    // Contrast grows too: the spread of V widens.
    let spread = |img: &RgbImage| {
        let v: Vec<u8> = img.pixels().map(|p| p[0].max(p[1]).max(p[2])).collect();
        f64::from(*v.iter().max().unwrap()) - f64::from(*v.iter().min().unwrap())
    };
    assert!(spread(&out) > spread(&i));
}

#[test]
fn each_step_of_the_pipeline_reduces_the_red_deficit() {
    let j = clean();
    let i = render(&j);
    let mi = mean_colour(&i);
    for m in [
        Method::Compensate,
        Method::Whitebalance,
        Method::Ghe,
        Method::Unsharp,
    ] {
        let out = enhance(
            &i,
            &EnhanceParams {
                method: m,
                ..Default::default()
            },
        )
        .unwrap();
        let mo = mean_colour(&out);
        assert!(
            mo[0] > mi[0] + 5.0,
            "{m}: red mean {:.1} → {:.1}",
            mi[0],
            mo[0]
        );
    }
}
