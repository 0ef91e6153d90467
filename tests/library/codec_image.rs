//! Image decoding and encoding through the public codec API: every accepted input layout,
//! the limits, and the malformed-input corpus (zero bytes, text, truncations, a header bomb).

use std::io::Cursor;
use std::time::{Duration, Instant};

use aquadepth::ErrorKind;
use aquadepth::codec::{
    CodecError, DecodeLimits, ImageFormat, decode_mask, decode_rgb8, encode_image,
};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbImage};

fn limits() -> DecodeLimits {
    DecodeLimits::default()
}

/// A deterministic colourful test frame.
fn frame(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 7 + y) as u8,
            (y * 5 + 3 * x) as u8,
            ((x ^ y) * 3) as u8,
        ])
    })
}

fn png_bytes(data: &[u8], w: u32, h: u32, color: ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Default, FilterType::Adaptive)
        .write_image(data, w, h, color)
        .unwrap();
    out
}

/// 16-bit samples in native order, as `image` encoders take them.
fn ne16(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|s| s.to_ne_bytes()).collect()
}

fn jpeg_bytes(img: &RgbImage, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            ExtendedColorType::Rgb8,
        )
        .unwrap();
    out
}

fn unsupported(r: Result<RgbImage, CodecError>) -> String {
    match r {
        Err(e @ CodecError::Unsupported(_)) => {
            assert_eq!(e.kind(), ErrorKind::UnsupportedMedia);
            assert_eq!(e.kind().status(), 415);
            e.to_string()
        }
        Ok(img) => panic!("expected Unsupported, got a {:?} image", img.dimensions()),
        Err(other) => panic!("expected Unsupported, got {other:?}"),
    }
}

fn too_large(r: Result<RgbImage, CodecError>) -> String {
    match r {
        Err(e @ CodecError::TooLarge(_)) => {
            assert_eq!(e.kind().status(), 422);
            e.to_string()
        }
        Ok(img) => panic!("expected TooLarge, got a {:?} image", img.dimensions()),
        Err(other) => panic!("expected TooLarge, got {other:?}"),
    }
}

/// A PNG chunk with its CRC (computed here independently of the library, table-free).
fn chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in kind.iter().chain(data) {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                0xEDB8_8320 ^ (crc >> 1)
            } else {
                crc >> 1
            };
        }
    }
    let mut c = (data.len() as u32).to_be_bytes().to_vec();
    c.extend_from_slice(kind);
    c.extend_from_slice(data);
    c.extend_from_slice(&(!crc).to_be_bytes());
    c
}

/// A PNG whose IHDR claims `w`×`h` RGB8, followed by a tiny IDAT and IEND.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut p = b"\x89PNG\r\n\x1a\n".to_vec();
    p.extend(chunk(b"IHDR", &ihdr));
    // zlib stream of one empty stored block: the data a real bomb would inflate from.
    p.extend(chunk(
        b"IDAT",
        &[
            0x78, 0x01, 0x01, 0x00, 0x00, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x01,
        ],
    ));
    p.extend(chunk(b"IEND", &[]));
    p
}

/// zlib stream of `raw` in one stored block, with its Adler-32.
fn zlib_stored(raw: &[u8]) -> Vec<u8> {
    let mut z = vec![0x78, 0x01, 0x01];
    z.extend_from_slice(&(raw.len() as u16).to_le_bytes());
    z.extend_from_slice(&(!(raw.len() as u16)).to_le_bytes());
    z.extend_from_slice(raw);
    let (mut a, mut b) = (1u32, 0u32);
    for &x in raw {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    z
}

/// A hand-built PNG: IHDR(w, h, depth, color), optional PLTE, one IDAT of `rows`.
fn png_raw(w: u32, h: u32, depth: u8, color: u8, plte: Option<&[u8]>, rows: &[u8]) -> Vec<u8> {
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, color, 0, 0, 0]);
    let mut p = b"\x89PNG\r\n\x1a\n".to_vec();
    p.extend(chunk(b"IHDR", &ihdr));
    if let Some(pl) = plte {
        p.extend(chunk(b"PLTE", pl));
    }
    p.extend(chunk(b"IDAT", &zlib_stored(rows)));
    p.extend(chunk(b"IEND", &[]));
    p
}

#[test]
fn palette_and_low_bit_depth_pngs_expand() {
    // 3×1 palette image: indices 2, 0, 1 (filter byte 0 first).
    let plte = [10, 20, 30, 40, 50, 60, 70, 80, 90];
    let png = png_raw(3, 1, 8, 3, Some(&plte), &[0, 2, 0, 1]);
    let img = decode_rgb8(&png, &limits()).unwrap();
    assert_eq!(img.as_raw(), &[70, 80, 90, 10, 20, 30, 40, 50, 60]);
    // 1-bit gray, 8×2: rows 0b10110000 and 0b01000000.
    let png = png_raw(8, 2, 1, 0, None, &[0, 0b1011_0000, 0, 0b0100_0000]);
    let img = decode_rgb8(&png, &limits()).unwrap();
    let row0: Vec<u8> = img.as_raw()[..24].chunks(3).map(|p| p[0]).collect();
    assert_eq!(row0, vec![255, 0, 255, 255, 0, 0, 0, 0]);
    assert_eq!(img.get_pixel(1, 1).0, [255, 255, 255]);
    assert_eq!(img.get_pixel(0, 1).0, [0, 0, 0]);
}

#[test]
fn interlaced_png_decodes() {
    // 2×2 RGB Adam7: passes 1 (0,0), 6 (1,0), 7 (row 1: (0,1),(1,1)).
    let rows = [0, 1, 2, 3, 0, 4, 5, 6, 0, 7, 8, 9, 10, 11, 12];
    let mut png = png_raw(2, 2, 8, 2, None, &rows);
    // Set the interlace byte and fix the IHDR CRC.
    png[28] = 1;
    let fixed = chunk(b"IHDR", &png[16..29]);
    png[8..33].copy_from_slice(&fixed);
    let img = decode_rgb8(&png, &limits()).unwrap();
    assert_eq!(img.as_raw(), &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
}

#[test]
fn rgb8_png_round_trips_exactly() {
    let img = frame(37, 23);
    let bytes = encode_image(&img, ImageFormat::Png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"));
    assert_eq!(decode_rgb8(&bytes, &limits()).unwrap(), img);
}

#[test]
fn encode_png_is_8bit_rgb_and_readable_by_the_image_crate() {
    let img = frame(16, 9);
    let bytes = encode_image(&img, ImageFormat::Png).unwrap();
    let back = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
    assert_eq!(back.color(), image::ColorType::Rgb8);
    assert_eq!(back.to_rgb8(), img);
}

#[test]
fn encode_jpeg_round_trips_closely() {
    // A smooth image, so quality-90 JPEG error is small.
    let img = RgbImage::from_fn(64, 48, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 5) as u8, 128 + (x + y) as u8 / 2])
    });
    let bytes = encode_image(&img, ImageFormat::Jpeg).unwrap();
    assert!(bytes.starts_with(&[0xFF, 0xD8, 0xFF]));
    assert!(bytes.ends_with(&[0xFF, 0xD9]));
    let back = decode_rgb8(&bytes, &limits()).unwrap();
    assert_eq!(back.dimensions(), (64, 48));
    let mad: f64 = img
        .as_raw()
        .iter()
        .zip(back.as_raw())
        .map(|(&a, &b)| (f64::from(a) - f64::from(b)).abs())
        .sum::<f64>()
        / img.as_raw().len() as f64;
    assert!(mad < 2.0, "mean absolute error {mad}");
}

#[test]
fn jpeg_quality_is_90() {
    // Quality 90 is what the module documents; a q90 encode by the image crate is identical.
    let img = frame(40, 30);
    assert_eq!(aquadepth::codec::JPEG_QUALITY, 90);
    assert_eq!(
        encode_image(&img, ImageFormat::Jpeg).unwrap(),
        jpeg_bytes(&img, 90)
    );
    assert_ne!(
        encode_image(&img, ImageFormat::Jpeg).unwrap(),
        jpeg_bytes(&img, 75)
    );
}

#[test]
fn sixteen_bit_png_reduces_with_rounding() {
    // Values around the rounding boundaries of v·255/65535 = v/257.
    let vals: [u16; 8] = [0, 128, 129, 257, 385, 386, 65406, 65535];
    let expect: [u8; 8] = [0, 0, 1, 1, 1, 2, 254, 255];
    // RGB16: each pixel (v, v, 65535 - v).
    let mut rgb = Vec::new();
    for &v in &vals {
        rgb.extend([v, v, 65535 - v]);
    }
    let png = png_bytes(&ne16(&rgb), 8, 1, ExtendedColorType::Rgb16);
    let img = decode_rgb8(&png, &limits()).unwrap();
    for (i, &e) in expect.iter().enumerate() {
        let p = img.get_pixel(i as u32, 0).0;
        assert_eq!(p[0], e, "R of {}", vals[i]);
        assert_eq!(p[1], e, "G of {}", vals[i]);
        assert_eq!(p[2], 255 - e, "B of {}", 65535 - vals[i]);
    }
    // L16 gray expands to three equal channels.
    let png = png_bytes(&ne16(&vals), 4, 2, ExtendedColorType::L16);
    let img = decode_rgb8(&png, &limits()).unwrap();
    assert_eq!(img.dimensions(), (4, 2));
    for (i, &e) in expect.iter().enumerate() {
        assert_eq!(img.get_pixel(i as u32 % 4, i as u32 / 4).0, [e, e, e]);
    }
}

#[test]
fn sixteen_bit_rgba_and_gray_alpha_drop_alpha() {
    let rgba16 = ne16(&[65535, 0, 32896, 0, 257, 514, 771, 65535]);
    let img = decode_rgb8(
        &png_bytes(&rgba16, 2, 1, ExtendedColorType::Rgba16),
        &limits(),
    )
    .unwrap();
    assert_eq!(img.as_raw(), &[255, 0, 128, 1, 2, 3]);
    let la16 = ne16(&[1000, 0, 60000, 65535]);
    let img = decode_rgb8(&png_bytes(&la16, 1, 2, ExtendedColorType::La16), &limits()).unwrap();
    // round(1000/257) = 4, round(60000/257) = 233
    assert_eq!(img.as_raw(), &[4, 4, 4, 233, 233, 233]);
}

#[test]
fn gray_png_expands_to_rgb() {
    let gray = [0u8, 17, 128, 255, 3, 99];
    let img = decode_rgb8(&png_bytes(&gray, 3, 2, ExtendedColorType::L8), &limits()).unwrap();
    let expect: Vec<u8> = gray.iter().flat_map(|&v| [v, v, v]).collect();
    assert_eq!(img.as_raw(), &expect);
}

#[test]
fn gray_alpha_png_drops_alpha() {
    let la = [10u8, 0, 200, 255, 77, 128];
    let img = decode_rgb8(&png_bytes(&la, 3, 1, ExtendedColorType::La8), &limits()).unwrap();
    assert_eq!(img.as_raw(), &[10, 10, 10, 200, 200, 200, 77, 77, 77]);
}

#[test]
fn rgba_png_drops_alpha_without_compositing() {
    // Fully transparent pixels keep their colour: alpha is dropped, not blended.
    let rgba = [1u8, 2, 3, 0, 250, 128, 7, 255, 9, 8, 7, 100];
    let img = decode_rgb8(&png_bytes(&rgba, 3, 1, ExtendedColorType::Rgba8), &limits()).unwrap();
    assert_eq!(img.as_raw(), &[1, 2, 3, 250, 128, 7, 9, 8, 7]);
}

#[test]
fn one_by_one_images_decode() {
    let px = RgbImage::from_pixel(1, 1, image::Rgb([12, 200, 99]));
    let png = encode_image(&px, ImageFormat::Png).unwrap();
    assert_eq!(decode_rgb8(&png, &limits()).unwrap(), px);
    let jpg = encode_image(&px, ImageFormat::Jpeg).unwrap();
    let back = decode_rgb8(&jpg, &limits()).unwrap();
    assert_eq!(back.dimensions(), (1, 1));
    let mut tif = Cursor::new(Vec::new());
    px.write_to(&mut tif, image::ImageFormat::Tiff).unwrap();
    assert_eq!(decode_rgb8(tif.get_ref(), &limits()).unwrap(), px);
    let mut webp = Cursor::new(Vec::new());
    px.write_to(&mut webp, image::ImageFormat::WebP).unwrap();
    assert_eq!(decode_rgb8(webp.get_ref(), &limits()).unwrap(), px);
}

#[test]
fn tiff_inputs_decode() {
    let img = frame(31, 17);
    let mut tif = Cursor::new(Vec::new());
    img.write_to(&mut tif, image::ImageFormat::Tiff).unwrap();
    assert!(tif.get_ref().starts_with(b"II*\0") || tif.get_ref().starts_with(b"MM\0*"));
    assert_eq!(decode_rgb8(tif.get_ref(), &limits()).unwrap(), img);
    // 16-bit gray TIFF reduces like PNG does.
    let g16 =
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![129u16, 65535]).unwrap();
    let mut tif = Cursor::new(Vec::new());
    g16.write_to(&mut tif, image::ImageFormat::Tiff).unwrap();
    assert_eq!(
        decode_rgb8(tif.get_ref(), &limits()).unwrap().as_raw(),
        &[1, 1, 1, 255, 255, 255]
    );
}

#[test]
fn webp_inputs_decode() {
    let img = frame(29, 13);
    let mut webp = Cursor::new(Vec::new());
    img.write_to(&mut webp, image::ImageFormat::WebP).unwrap(); // lossless
    assert!(webp.get_ref().starts_with(b"RIFF"));
    assert_eq!(decode_rgb8(webp.get_ref(), &limits()).unwrap(), img);
}

#[test]
fn jpeg_inputs_decode() {
    let img = frame(48, 32);
    let back = decode_rgb8(&jpeg_bytes(&img, 95), &limits()).unwrap();
    assert_eq!(back.dimensions(), (48, 32));
}

#[test]
fn exif_orientation_is_applied() {
    // A minimal big-endian TIFF/EXIF block with Orientation = 6 (rotate 90° clockwise).
    let exif = [
        b'M', b'M', 0, 42, 0, 0, 0, 8, // header, IFD at 8
        0, 1, // one entry
        0x01, 0x12, 0, 3, 0, 0, 0, 1, 0, 6, 0, 0, // Orientation SHORT 6
        0, 0, 0, 0, // no next IFD
    ];
    let img = frame(3, 2);
    let mut out = Vec::new();
    let mut enc = PngEncoder::new(&mut out);
    enc.set_exif_metadata(exif.to_vec()).unwrap();
    enc.write_image(img.as_raw(), 3, 2, ExtendedColorType::Rgb8)
        .unwrap();
    let back = decode_rgb8(&out, &limits()).unwrap();
    assert_eq!(back.dimensions(), (2, 3));
    // Rotating 90° clockwise puts the bottom-left source pixel at the top-left.
    assert_eq!(back.get_pixel(0, 0), img.get_pixel(0, 1));
    assert_eq!(back.get_pixel(1, 0), img.get_pixel(0, 0));
}

#[test]
fn zero_bytes_are_unsupported() {
    let msg = unsupported(decode_rgb8(&[], &limits()));
    assert!(msg.contains("zero bytes"), "{msg}");
}

#[test]
fn text_is_unsupported() {
    let msg = unsupported(decode_rgb8(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", &limits()));
    assert!(msg.contains("not a PNG/JPEG/TIFF/WebP image"), "{msg}");
    assert!(msg.contains("text"), "{msg}");
    let msg = unsupported(decode_rgb8(&[0x00, 0x13, 0x37, 0xFE, 0x01], &limits()));
    assert!(msg.contains("not a PNG/JPEG/TIFF/WebP image"), "{msg}");
    let msg = unsupported(decode_rgb8(b"GIF89a\x01\x00\x01\x00", &limits()));
    assert!(msg.contains("GIF"), "{msg}");
}

#[test]
fn truncated_png_is_unsupported() {
    let png = encode_image(&frame(64, 64), ImageFormat::Png).unwrap();
    for cut in [9, 20, 32, 40, png.len() / 2, png.len() - 13, png.len() - 1] {
        let msg = unsupported(decode_rgb8(&png[..cut], &limits()));
        assert!(msg.contains("truncated PNG"), "cut {cut}: {msg}");
    }
}

#[test]
fn truncated_jpeg_is_unsupported() {
    let jpg = jpeg_bytes(&frame(64, 64), 90);
    for cut in [3, 10, 100, jpg.len() / 2, jpg.len() - 2, jpg.len() - 1] {
        let msg = unsupported(decode_rgb8(&jpg[..cut], &limits()));
        assert!(msg.contains("truncated JPEG"), "cut {cut}: {msg}");
    }
}

#[test]
fn truncated_webp_and_tiff_are_unsupported() {
    let img = frame(40, 40);
    for fmt in [image::ImageFormat::WebP, image::ImageFormat::Tiff] {
        let mut c = Cursor::new(Vec::new());
        img.write_to(&mut c, fmt).unwrap();
        let b = c.into_inner();
        for cut in [5, 16, b.len() / 2, b.len() - 1] {
            let r = decode_rgb8(&b[..cut], &limits()).map(|i| i.dimensions());
            assert!(
                matches!(r, Err(CodecError::Unsupported(_))),
                "{fmt:?} cut {cut}: {r:?}"
            );
        }
    }
}

#[test]
fn bytes_after_png_iend_are_ignored() {
    let img = frame(5, 4);
    let mut png = encode_image(&img, ImageFormat::Png).unwrap();
    png.extend_from_slice(b"trailing junk");
    assert_eq!(decode_rgb8(&png, &limits()).unwrap(), img);
}

#[test]
fn corrupt_png_checksum_is_unsupported() {
    let mut png = encode_image(&frame(8, 8), ImageFormat::Png).unwrap();
    png[20] ^= 0x40; // IHDR height byte: CRC no longer matches
    let msg = unsupported(decode_rgb8(&png, &limits()));
    assert!(msg.contains("corrupt PNG"), "{msg}");
}

#[test]
fn png_header_bomb_is_refused_quickly() {
    let bomb = png_claiming(60000, 60000);
    let t = Instant::now();
    let msg = too_large(decode_rgb8(&bomb, &limits()));
    assert!(t.elapsed() < Duration::from_secs(2));
    assert!(msg.contains("60000×60000"), "{msg}");
    // The header alone (file cut right after IHDR) is refused the same way.
    let msg = too_large(decode_rgb8(&bomb[..33], &limits()));
    assert!(msg.contains("pixels"), "{msg}");
}

#[test]
fn zero_size_png_is_unsupported() {
    let msg = unsupported(decode_rgb8(&png_claiming(0, 10), &limits()));
    assert!(msg.contains("zero size"), "{msg}");
}

#[test]
fn pixel_and_memory_limits_are_enforced() {
    let img = frame(100, 100);
    let png = encode_image(&img, ImageFormat::Png).unwrap();
    let tight = DecodeLimits {
        max_pixels: 9_999,
        ..limits()
    };
    too_large(decode_rgb8(&png, &tight));
    let exact = DecodeLimits {
        max_pixels: 10_000,
        ..limits()
    };
    assert_eq!(decode_rgb8(&png, &exact).unwrap(), img);
    let small_alloc = DecodeLimits {
        max_alloc_bytes: 20_000,
        ..limits()
    };
    too_large(decode_rgb8(&png, &small_alloc));
    for fmt in [
        image::ImageFormat::Tiff,
        image::ImageFormat::WebP,
        image::ImageFormat::Jpeg,
    ] {
        let mut c = Cursor::new(Vec::new());
        img.write_to(&mut c, fmt).unwrap();
        let r = decode_rgb8(c.get_ref(), &tight).map(|i| i.dimensions());
        assert!(matches!(r, Err(CodecError::TooLarge(_))), "{fmt:?}: {r:?}");
        assert_eq!(
            decode_rgb8(c.get_ref(), &exact).unwrap().dimensions(),
            (100, 100)
        );
    }
}

#[test]
fn jpeg_header_bomb_is_refused() {
    // A real JPEG whose SOF is patched to claim 60000×60000.
    let mut jpg = jpeg_bytes(&frame(16, 16), 90);
    let sof = jpg
        .windows(2)
        .position(|w| w == [0xFF, 0xC0])
        .expect("baseline SOF");
    jpg[sof + 5..sof + 7].copy_from_slice(&60000u16.to_be_bytes());
    jpg[sof + 7..sof + 9].copy_from_slice(&60000u16.to_be_bytes());
    let msg = too_large(decode_rgb8(&jpg, &limits()));
    assert!(msg.contains("60000×60000"), "{msg}");
}

#[test]
fn masks_mark_nonzero_pixels_valid() {
    let gray = [0u8, 1, 255, 0, 0, 7];
    let m = decode_mask(&png_bytes(&gray, 3, 2, ExtendedColorType::L8), &limits()).unwrap();
    assert_eq!((m.width, m.height), (3, 2));
    assert_eq!(m.valid, vec![false, true, true, false, false, true]);
    // RGB: any colour channel non-zero; RGBA: alpha ignored.
    let rgba = [0u8, 0, 0, 255, 0, 0, 1, 0, 0, 0, 0, 0];
    let m = decode_mask(&png_bytes(&rgba, 3, 1, ExtendedColorType::Rgba8), &limits()).unwrap();
    assert_eq!(m.valid, vec![false, true, false]);
    let g16 = ne16(&[0, 256, 1]);
    let m = decode_mask(&png_bytes(&g16, 3, 1, ExtendedColorType::L16), &limits()).unwrap();
    assert_eq!(m.valid, vec![false, true, true]);
    assert!(matches!(
        decode_mask(b"nope", &limits()),
        Err(CodecError::Unsupported(_))
    ));
    let tight = DecodeLimits {
        max_pixels: 5,
        ..limits()
    };
    let r = decode_mask(&png_bytes(&gray, 3, 2, ExtendedColorType::L8), &tight);
    assert!(matches!(r, Err(CodecError::TooLarge(_))), "{r:?}");
}

#[test]
fn format_names_parse_and_map() {
    assert_eq!("png".parse::<ImageFormat>().unwrap(), ImageFormat::Png);
    assert_eq!("JPG".parse::<ImageFormat>().unwrap(), ImageFormat::Jpeg);
    assert_eq!("jpeg".parse::<ImageFormat>().unwrap(), ImageFormat::Jpeg);
    let e = "gif".parse::<ImageFormat>().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::BadParameter);
    assert!(e.to_string().contains("png, jpeg"), "{e}");
    assert_eq!(ImageFormat::Jpeg.content_type(), "image/jpeg");
    assert_eq!(ImageFormat::Png.content_type(), "image/png");
    assert_eq!(
        ImageFormat::from_extension("out/x.JPEG"),
        Some(ImageFormat::Jpeg)
    );
    assert_eq!(ImageFormat::from_extension("x.png"), Some(ImageFormat::Png));
    assert_eq!(ImageFormat::from_extension("x.tif"), None);
    assert_eq!(
        ImageFormat::from_content_type("image/png; q=1"),
        Some(ImageFormat::Png)
    );
    assert_eq!(ImageFormat::from_content_type("text/html"), None);
}
