//! Fuzz-style malformed input: valid files of every accepted format, then randomly cut,
//! overwritten and spliced. Every decoder must return (a value or a clean error of a
//! client-side kind), never panic out, and never report an internal fault.

use std::io::Cursor;

use aquadepth::ErrorKind;
use aquadepth::codec::{
    CodecError, DecodeLimits, DepthFormat, DepthMeta, ImageFormat, decode_depth, decode_mask,
    decode_rgb8, encode_depth, encode_image,
};
use aquadepth::depth::DepthMap;
use proptest::prelude::*;

fn seeds() -> Vec<Vec<u8>> {
    let img = image::RgbImage::from_fn(12, 9, |x, y| {
        image::Rgb([(x * 20) as u8, (y * 25) as u8, (x * y) as u8])
    });
    let mut out = vec![
        encode_image(&img, ImageFormat::Png).unwrap(),
        encode_image(&img, ImageFormat::Jpeg).unwrap(),
    ];
    for f in [image::ImageFormat::Tiff, image::ImageFormat::WebP] {
        let mut c = Cursor::new(Vec::new());
        img.write_to(&mut c, f).unwrap();
        out.push(c.into_inner());
    }
    // A simple lossy WebP (image's encoder writes only lossless): the libwebp fast path.
    out.push(lossy_webp(&img));
    // Progressive-free 16-bit RGBA PNG.
    let rgba16 = image::DynamicImage::ImageRgb8(img.clone()).into_rgba16();
    let mut c = Cursor::new(Vec::new());
    rgba16.write_to(&mut c, image::ImageFormat::Png).unwrap();
    out.push(c.into_inner());
    let m = DepthMap::new(12, 9, (0..108).map(|i| i as f32 * 0.01).collect());
    for &f in DepthFormat::ALL {
        out.push(encode_depth(&m, f, &DepthMeta::inverse_relative("test", 2.0)).unwrap());
    }
    let mut c = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut c)
        .unwrap()
        .with_compression(tiff::encoder::Compression::Lzw)
        .write_image::<tiff::encoder::colortype::Gray32Float>(12, 9, &m.data)
        .unwrap();
    out.push(c.into_inner());
    // 8-bit LZW strips with the horizontal predictor: the layout of the TIFF fast path.
    let mut c = Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut c)
        .unwrap()
        .with_predictor(tiff::tags::Predictor::Horizontal)
        .with_compression(tiff::encoder::Compression::Lzw);
    let mut strips = enc
        .new_image::<tiff::encoder::colortype::RGB8>(12, 9)
        .unwrap();
    strips.rows_per_strip(2).unwrap();
    strips.write_data(img.as_raw()).unwrap();
    out.push(c.into_inner());
    out
}

/// `img` as a lossy WebP from libwebp's own encoder (quality 75).
fn lossy_webp(img: &image::RgbImage) -> Vec<u8> {
    let (w, h) = (img.width() as i32, img.height() as i32);
    let mut out: *mut u8 = std::ptr::null_mut();
    // SAFETY: the buffer holds w×h RGB pixels at stride 3w; libwebp allocates `out`, which is
    // copied and then freed with WebPFree.
    let n =
        unsafe { libwebp_sys::WebPEncodeRGB(img.as_raw().as_ptr(), w, h, 3 * w, 75.0, &mut out) };
    assert!(n > 0 && !out.is_null());
    let v = unsafe { std::slice::from_raw_parts(out, n) }.to_vec();
    unsafe { libwebp_sys::WebPFree(out.cast()) };
    assert_eq!(&v[12..16], b"VP8 ");
    v
}

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Overwrite(usize, u8),
    Insert(usize, Vec<u8>),
    Remove(usize, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Overwrite(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Remove(i, n)),
    ]
}

fn apply(mut b: Vec<u8>, muts: &[Mutation]) -> Vec<u8> {
    for m in muts {
        if b.is_empty() {
            break;
        }
        let n = b.len();
        match m {
            Mutation::Truncate(i) => b.truncate(i % n),
            Mutation::Overwrite(i, v) => b[i % n] = *v,
            Mutation::Insert(i, v) => {
                let at = i % n;
                b.splice(at..at, v.iter().copied());
            }
            Mutation::Remove(i, k) => {
                let at = i % n;
                b.drain(at..(at + k).min(n));
            }
        }
    }
    b
}

fn client_side(e: &CodecError) -> bool {
    matches!(
        e.kind(),
        ErrorKind::UnsupportedMedia | ErrorKind::Unprocessable
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn mutated_files_never_panic(
        seed in 0usize..64,
        muts in prop::collection::vec(mutation(), 1..5),
    ) {
        let seeds = seeds();
        let bytes = apply(seeds[seed % seeds.len()].clone(), &muts);
        let limits = DecodeLimits { max_pixels: 1 << 20, max_alloc_bytes: 64 << 20 };
        if let Err(e) = decode_rgb8(&bytes, &limits) {
            prop_assert!(client_side(&e), "decode_rgb8: {e:?}");
        }
        if let Err(e) = decode_mask(&bytes, &limits) {
            prop_assert!(client_side(&e), "decode_mask: {e:?}");
        }
        if let Err(e) = decode_depth(&bytes, 1.0 / 65535.0, &limits) {
            prop_assert!(client_side(&e), "decode_depth: {e:?}");
        }
    }

    #[test]
    fn random_bytes_are_refused_cleanly(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
        let limits = DecodeLimits::default();
        if let Err(e) = decode_rgb8(&bytes, &limits) {
            prop_assert!(client_side(&e), "{e:?}");
        }
        if let Err(e) = decode_depth(&bytes, 1.0, &limits) {
            prop_assert!(client_side(&e), "{e:?}");
        }
    }
}

#[test]
fn every_seed_decodes_with_its_reader() {
    // The corpus is meaningful only if the unmutated seeds are valid.
    let seeds = seeds();
    let limits = DecodeLimits::default();
    for (i, s) in seeds.iter().enumerate() {
        let ok = decode_rgb8(s, &limits).is_ok() || decode_depth(s, 1.0, &limits).is_ok();
        assert!(ok, "seed {i} does not decode");
    }
}
