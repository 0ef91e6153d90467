//! `seathru` (SPEC §8): the synthetic inversion recovers the water it was rendered through,
//! a fitted model applied again gives the same frame, degenerate range falls back (and says
//! so), and every range source of `aquadepth::restore` makes a map of the image's size.

use aquadepth::codec::DecodeLimits;
use aquadepth::depth::DepthMap;
use aquadepth::enhance::seathru::{self, Attenuation, Backscatter, Fallback};
use aquadepth::eval::quality::srgb_decode;
use aquadepth::restore::{self, RangeInput};
use image::RgbImage;

const W: u32 = 240;
const H: u32 = 160;
/// Coastal water: red lost first (per metre), veiling light blue-green.
const BETA: [f32; 3] = [0.45, 0.12, 0.08];
const VEIL: [f32; 3] = [0.03, 0.16, 0.24];

fn srgb_encode(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let e = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0 + 0.5).floor() as u8
}

/// Range: a floor from 8 m (top) to 1.5 m (bottom).
fn range(w: u32, h: u32) -> DepthMap {
    let data = (0..h)
        .flat_map(|y| (0..w).map(move |_| 1.5 + 6.5 * (1.0 - y as f32 / (h - 1) as f32)))
        .collect();
    DepthMap::new(w, h, data)
}

/// Linear reflectances: a checker of four colours and two greys (every slab holds all of
/// them, so its space-average colour is the same at every range), a black pebble every 29
/// pixels (the darkest pixels backscatter is read from), and a grey board column at x 40–47.
fn clean(x: u32, y: u32) -> [f32; 3] {
    if (40..48).contains(&x) {
        return [0.6, 0.6, 0.6];
    }
    if (x * 7 + y * 13).is_multiple_of(29) {
        return [0.0, 0.0, 0.0];
    }
    match (x / 8 + y / 8) % 6 {
        0 => [0.7, 0.25, 0.2],
        1 => [0.2, 0.6, 0.3],
        2 => [0.75, 0.7, 0.25],
        3 => [0.25, 0.3, 0.7],
        4 => [0.5, 0.5, 0.5],
        _ => [0.3, 0.3, 0.3],
    }
}

/// The SPEC §8 model on linear values, written as sRGB.
fn render(z: &DepthMap) -> RgbImage {
    RgbImage::from_fn(z.width, z.height, |x, y| {
        let d = z.data[(y * z.width + x) as usize];
        let j = clean(x, y);
        image::Rgb(std::array::from_fn(|c| {
            let t = (-BETA[c] * d).exp();
            srgb_encode(j[c] * t + VEIL[c] * (1.0 - t))
        }))
    })
}

fn linear(p: &image::Rgb<u8>) -> [f64; 3] {
    p.0.map(|v| srgb_decode(f64::from(v) / 255.0))
}

/// Angle (degrees) between a colour and the grey axis.
fn angle_to_grey(c: [f64; 3]) -> f64 {
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    ((c[0] + c[1] + c[2]) / (n * 3f64.sqrt()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn synthetic_inversion_recovers_backscatter_and_attenuation() {
    let z = range(W, H);
    let img = render(&z);
    let m = seathru::fit(&img, &z).unwrap();
    assert_eq!(m.fallback, None);
    // Backscatter within 0.02 (linear) of the truth across the span.
    let Backscatter::Fitted(_) = m.backscatter else {
        panic!("expected a fitted backscatter, got {:?}", m.backscatter)
    };
    for zz in [2.0f32, 4.0, 6.0, 7.5] {
        for c in 0..3 {
            let truth = VEIL[c] * (1.0 - (-BETA[c] * zz).exp());
            let got = m.backscatter.at(c, zz);
            assert!(
                (got - truth).abs() < 0.02,
                "B_{c}({zz}) = {got}, truth {truth}"
            );
        }
    }
    // The chromatic part of β^D: red minus green and blue minus green within 0.08 per metre.
    let Attenuation::Curve { .. } = m.attenuation else {
        panic!("expected a fitted attenuation")
    };
    for zz in [2.5f32, 5.0, 7.0] {
        let b = |c| m.attenuation.beta_d(c, zz);
        let (rg, bg) = (b(0) - b(1), b(2) - b(1));
        assert!(
            (rg - (BETA[0] - BETA[1])).abs() < 0.08,
            "βR−βG at {zz}: {rg}"
        );
        assert!(
            (bg - (BETA[2] - BETA[1])).abs() < 0.08,
            "βB−βG at {zz}: {bg}"
        );
    }
    // The grey board comes out grey at every range (raw: tens of degrees off).
    let out = seathru::apply(&m, &img, &z).unwrap();
    for y in [10u32, 60, 110, 150] {
        let raw = angle_to_grey(linear(img.get_pixel(44, y)));
        let got = angle_to_grey(linear(out.get_pixel(44, y)));
        assert!(got < 4.0, "board at row {y}: {got}° (raw {raw}°)");
        assert!(raw > 10.0, "the raw board should be cast: {raw}°");
    }
}

#[test]
fn fit_reuse_gives_the_frame_a_refit_gives() {
    let z = range(W, H);
    let img = render(&z);
    let (restored, model) = seathru::restore(&img, &z).unwrap();
    assert_eq!(seathru::apply(&model, &img, &z).unwrap(), restored);
    let again = seathru::fit(&img, &z).unwrap();
    assert_eq!(again, model, "the fit is deterministic");
    // A later frame of the same scene, a little brighter: the stored model applies to it.
    let later = RgbImage::from_fn(W, H, |x, y| {
        image::Rgb(img.get_pixel(x, y).0.map(|v| v.saturating_add(3)))
    });
    let out = seathru::apply(&model, &later, &z).unwrap();
    assert_eq!(out.dimensions(), (W, H));
}

#[test]
fn flat_sparse_or_missing_range_falls_back_and_says_so() {
    let img = render(&range(W, H));
    let n = (W * H) as usize;
    let cases = [
        (vec![4.0f32; n], Fallback::FlatRange),
        (vec![f32::NAN; n], Fallback::FewValidRange),
        (
            (0..n)
                .map(|i| if i % 150 == 0 { 3.0 } else { 0.0 })
                .collect(),
            Fallback::FewValidRange,
        ),
        (vec![f32::INFINITY; n], Fallback::FewValidRange),
    ];
    for (data, expected) in cases {
        let z = DepthMap::new(W, H, data);
        let (out, m) = seathru::restore(&img, &z).unwrap();
        assert_eq!(m.fallback, Some(expected));
        assert!(matches!(m.backscatter, Backscatter::Constant(_)));
        assert!(
            m.gains.iter().all(|g| g.is_finite() && *g > 0.0),
            "{:?}",
            m.gains
        );
        // The global white balance still takes the cast off the board.
        let raw = angle_to_grey(linear(img.get_pixel(44, 80)));
        let got = angle_to_grey(linear(out.get_pixel(44, 80)));
        assert!(got < raw, "{expected:?}: {got}° vs raw {raw}°");
    }
}

#[test]
fn every_range_source_gives_a_map_of_the_image_size() {
    let z = range(W, H);
    let img = render(&z);
    let limits = DecodeLimits::default();
    // A depth map at half size: resized and reported.
    let half = DepthMap::new(W / 2, H / 2, {
        let r = range(W / 2, H / 2);
        r.data
    });
    let npy = {
        let mut header = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}), }}",
            H / 2,
            W / 2
        );
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for v in &half.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    };
    let depth = RangeInput::Depth {
        bytes: npy.into(),
        scale: None,
    };
    let (map, report) = restore::range_map(&img, &depth, &limits).unwrap();
    assert_eq!((map.width, map.height), (W, H));
    assert_eq!(report.resized_from, Some([W / 2, H / 2]));
    assert!((map.data[(80 * W + 10) as usize] - z.data[(80 * W + 10) as usize]).abs() < 0.1);

    let mut csv = String::from("row,column,depth\n");
    for y in (5..H).step_by(15) {
        for x in (5..W).step_by(20) {
            csv.push_str(&format!("{y},{x},{}\n", z.data[(y * W + x) as usize]));
        }
    }
    let points = RangeInput::Points(aquadepth::pipeline::PointsInput {
        points: aquadepth::depth::points::parse(csv.as_bytes()).unwrap(),
        frame: None,
        method: Default::default(),
    });
    let r = restore::restore(&img, &points, &limits).unwrap();
    assert_eq!(r.range.source, "points");
    assert!(r.range.points.unwrap().used >= 50);
    assert!(
        r.model.range[0] > 1.0 && r.model.range[1] < 9.0,
        "{:?}",
        r.model.range
    );

    let rel = RangeInput::Relative { min: 1.5, max: 8.0 };
    let r = restore::restore(&img, &rel, &limits).unwrap();
    assert!(r.range.approximate);
    assert!(
        r.model.range[0] >= 1.5 && r.model.range[1] <= 8.0,
        "{:?}",
        r.model.range
    );
    let fit = r.fit_json();
    assert_eq!(fit["source"]["source"], "relative");
    assert_eq!(fit["b_inf"].as_array().unwrap().len(), 3);
}
