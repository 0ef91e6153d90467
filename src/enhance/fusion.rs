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
///
/// With AVX-512 (F, BW, VBMI) and a table padded to [`super::ghe::PADDED_TABLE_LEN`], 16
/// pixels at a time go through byte permutes and dword gathers (the scalar loop is three
/// dependent table loads per pixel and was a fifth of `fusion`'s time); the results are the
/// same bytes.
#[inline]
pub(crate) fn fuse_ghe_row(src: &[u8], table: &[u8], inout: &mut [u8]) {
    let done = super::ghe::simd::lookup_rows(src, table, inout, true);
    fuse_ghe_row_scalar(&src[done..], table, &mut inout[done..]);
}

fn fuse_ghe_row_scalar(src: &[u8], table: &[u8], inout: &mut [u8]) {
    for (s, o) in src.chunks_exact(3).zip(inout.chunks_exact_mut(3)) {
        let v = (s[0].max(s[1]).max(s[2]) as usize) << 8;
        o[0] = fuse(table[v | s[0] as usize], o[0]);
        o[1] = fuse(table[v | s[1] as usize], o[1]);
        o[2] = fuse(table[v | s[2] as usize], o[2]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector path (where the CPU has it) and the scalar loop give the same bytes, on
    /// rows whose lengths cover whole 16-pixel groups and a tail.
    #[test]
    fn vector_and_scalar_fusion_agree() {
        let mut lut = [0u8; 256];
        for (i, l) in lut.iter_mut().enumerate() {
            *l = (255 - i as u32 * 7 % 256) as u8;
        }
        let table = crate::enhance::ghe::padded_scale_table(&lut);
        let mut seed = 12345u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 24) as u8
        };
        for pixels in [1usize, 15, 16, 17, 33, 640] {
            let src: Vec<u8> = (0..3 * pixels).map(|_| next()).collect();
            let sharp: Vec<u8> = (0..3 * pixels).map(|_| next()).collect();
            let mut want = sharp.clone();
            fuse_ghe_row_scalar(&src, &table, &mut want);
            let mut got = sharp.clone();
            fuse_ghe_row(&src, &table, &mut got);
            assert_eq!(got, want, "{pixels} pixels");
            let mut want_ghe = vec![0u8; src.len()];
            crate::enhance::ghe::ghe_row_scalar(&src, &table, &mut want_ghe);
            let mut got_ghe = vec![0u8; src.len()];
            crate::enhance::ghe::ghe_row(&src, &table, &mut got_ghe);
            assert_eq!(got_ghe, want_ghe, "{pixels} pixels (ghe)");
        }
    }
}
