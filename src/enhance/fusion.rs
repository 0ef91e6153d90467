//! Step 4 (SPEC §1): fusion, the integer mean `(I_3a + I_3b + 1) / 2` of the equalised and
//! the sharpened images (rounding halves up).

/// `(a + b + 1) / 2` in integers.
#[inline(always)]
pub fn fuse(a: u8, b: u8) -> u8 {
    ((u16::from(a) + u16::from(b) + 1) >> 1) as u8
}

/// Fuse two rows (or images) of samples into `out`.
#[inline]
pub fn fuse_into(a: &[u8], b: &[u8], out: &mut [u8]) {
    for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
        *o = fuse(a, b);
    }
}

/// Fuse two images of the same size.
pub fn fuse_images(a: &image::RgbImage, b: &image::RgbImage) -> Option<image::RgbImage> {
    if a.dimensions() != b.dimensions() {
        return None;
    }
    let mut out = vec![0u8; a.as_raw().len()];
    fuse_into(a.as_raw(), b.as_raw(), &mut out);
    image::RgbImage::from_raw(a.width(), a.height(), out)
}

/// Fusion in place: `inout` holds the step-3b row; each sample becomes its mean with the
/// step-3a value of the step-2 row `src` (`table` from [`super::ghe::scale_table`]).
#[inline]
pub(crate) fn fuse_ghe_row(src: &[u8], table: &[u8], inout: &mut [u8]) {
    for (s, o) in src.chunks_exact(3).zip(inout.chunks_exact_mut(3)) {
        let v = (s[0].max(s[1]).max(s[2]) as usize) << 8;
        o[0] = fuse(table[v | s[0] as usize], o[0]);
        o[1] = fuse(table[v | s[1] as usize], o[1]);
        o[2] = fuse(table[v | s[2] as usize], o[2]);
    }
}
