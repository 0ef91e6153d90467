//! Bilinear resizing of a prediction to the ground truth's size, in f64.
//!
//! Half-pixel centres with edge clamping (`src = (dst + 0.5)·in/out − 0.5`, clamped to the
//! image), the rule of OpenCV's `INTER_LINEAR` and PyTorch's `align_corners=False`. Kept here,
//! in f64, rather than resizing the f32 map, so that no rounding enters the scores. A
//! non-finite source value makes the output pixels it touches non-finite; those pixels then
//! fail the validity test instead of being invented.

use crate::depth::DepthMap;

/// For each output index along one axis: the two source indices and the weight of the second.
fn taps(src_len: u32, dst_len: u32) -> Vec<(usize, usize, f64)> {
    let ratio = f64::from(src_len) / f64::from(dst_len);
    let last = src_len as usize - 1;
    (0..dst_len)
        .map(|d| {
            let x = ((f64::from(d) + 0.5) * ratio - 0.5).clamp(0.0, last as f64);
            let x0 = x.floor() as usize;
            let x1 = (x0 + 1).min(last);
            (x0, x1, x - x0 as f64)
        })
        .collect()
}

/// `map` resized to `width × height`, row-major. `map` must not be empty.
pub fn bilinear(map: &DepthMap, width: u32, height: u32) -> Vec<f64> {
    assert!(
        map.width > 0 && map.height > 0,
        "cannot resize an empty map"
    );
    let xs = taps(map.width, width);
    let ys = taps(map.height, height);
    let w = map.width as usize;
    let at = |x: usize, y: usize| f64::from(map.data[y * w + x]);
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            // Separable lerps `a + f·(b − a)`: exact for equal neighbours (a constant stays
            // constant), and a zero weight skips its neighbour, so a non-finite value at the
            // clamped edge that carries no weight does not poison the pixel.
            let lerp = |a: f64, b: f64, f: f64| if f == 0.0 { a } else { a + f * (b - a) };
            let top = lerp(at(x0, y0), at(x1, y0), fx);
            let acc = if fy == 0.0 {
                top
            } else {
                lerp(top, lerp(at(x0, y1), at(x1, y1), fx), fy)
            };
            out.push(acc);
        }
    }
    out
}
