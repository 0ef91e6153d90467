//! Decompression bombs are refused before their pixel buffer is allocated: this test binary
//! counts every allocation (a wrapping global allocator) and checks that refusing files
//! whose headers claim 60000×60000 never allocates anything near that size.
//!
//! It holds a single test so that no other test's allocations run concurrently.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Cursor;
use std::sync::atomic::{AtomicUsize, Ordering};

use aquadepth::codec::{CodecError, DecodeLimits, DepthFormat, decode_depth, decode_rgb8};

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn crc(kind: &[u8], data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in kind.iter().chain(data) {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    out.extend_from_slice(&crc(kind, data).to_be_bytes());
}

/// A PNG whose IHDR claims `w`×`h` at `depth` bits and `color` type, with a real (if short)
/// zlib stream of zero rows behind it, as a bomb would have.
fn png_bomb(w: u32, h: u32, depth: u8, color: u8) -> Vec<u8> {
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, color, 0, 0, 0]);
    let mut p = b"\x89PNG\r\n\x1a\n".to_vec();
    chunk(&mut p, b"IHDR", &ihdr);
    // zlib: header, one stored block of 1000 zero bytes (filter 0 + zero samples).
    let mut z = vec![0x78, 0x01, 0x01];
    z.extend_from_slice(&1000u16.to_le_bytes());
    z.extend_from_slice(&(!1000u16).to_le_bytes());
    z.extend(std::iter::repeat_n(0u8, 1000));
    chunk(&mut p, b"IDAT", &z);
    chunk(&mut p, b"IEND", &[]);
    p
}

fn jpeg_bomb() -> Vec<u8> {
    let img = image::RgbImage::from_pixel(16, 16, image::Rgb([10, 20, 30]));
    let mut jpg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 90)
        .encode_image(&img)
        .unwrap();
    let sof = jpg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    jpg[sof + 5..sof + 7].copy_from_slice(&60000u16.to_be_bytes());
    jpg[sof + 7..sof + 9].copy_from_slice(&60000u16.to_be_bytes());
    jpg
}

/// A lossless WebP whose VP8L header is patched to the format's maximum, 16384×16384.
fn webp_bomb() -> Vec<u8> {
    let img = image::RgbImage::from_pixel(16, 16, image::Rgb([10, 20, 30]));
    let mut c = Cursor::new(Vec::new());
    img.write_to(&mut c, image::ImageFormat::WebP).unwrap();
    let mut b = c.into_inner();
    let at = b.windows(4).position(|w| w == b"VP8L").unwrap() + 8;
    assert_eq!(b[at], 0x2F);
    // 14-bit (width-1), 14-bit (height-1), alpha bit, 3-bit version; keep the last 4 bits.
    let bits: u32 = 0x3FFF | (0x3FFF << 14) | (u32::from(b[at + 4] >> 4) << 28);
    b[at + 1..at + 5].copy_from_slice(&bits.to_le_bytes());
    b
}

fn tiff_bomb() -> Vec<u8> {
    let mut c = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut c)
        .unwrap()
        .write_image::<tiff::encoder::colortype::RGB8>(2, 2, &[0u8; 12])
        .unwrap();
    let mut b = c.into_inner();
    let ifd = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes([b[ifd], b[ifd + 1]]) as usize;
    for i in 0..n {
        let e = ifd + 2 + 12 * i;
        let tag = u16::from_le_bytes([b[e], b[e + 1]]);
        if tag == 256 || tag == 257 {
            let ty = u16::from_le_bytes([b[e + 2], b[e + 3]]);
            match ty {
                3 => b[e + 8..e + 10].copy_from_slice(&60000u16.to_le_bytes()),
                _ => b[e + 8..e + 12].copy_from_slice(&60000u32.to_le_bytes()),
            }
        }
    }
    b
}

#[test]
fn bombs_are_refused_without_allocating_their_pixels() {
    let limits = DecodeLimits::default(); // 7680×4320 px, 1 GiB
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("png rgb8", png_bomb(60000, 60000, 8, 2)),
        ("png rgba16", png_bomb(60000, 60000, 16, 6)),
        ("png gray16 tall", png_bomb(1, 2_000_000_000, 16, 0)),
        ("jpeg", jpeg_bomb()),
        ("webp", webp_bomb()),
        ("tiff", tiff_bomb()),
    ];
    let bomb_depth = {
        let mut e = aquadepth::codec::encode_depth(
            &aquadepth::depth::DepthMap::new(4, 4, vec![1.0; 16]),
            DepthFormat::Exr,
            &aquadepth::codec::DepthMeta::inverse_relative("test", 1.0),
        )
        .unwrap();
        let key = b"dataWindow\0box2i\0";
        let at = e.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
        e[at + 8..at + 12].copy_from_slice(&59999i32.to_le_bytes());
        e[at + 12..at + 16].copy_from_slice(&59999i32.to_le_bytes());
        e
    };
    let png16_bomb = png_bomb(60000, 60000, 16, 0);
    LARGEST.store(0, Ordering::Relaxed);
    for (name, bytes) in &cases {
        let r = decode_rgb8(bytes, &limits).map(|i| i.dimensions());
        assert!(matches!(r, Err(CodecError::TooLarge(_))), "{name}: {r:?}");
    }
    for (name, bytes) in [("exr", &bomb_depth), ("png16 depth", &png16_bomb)] {
        let r = decode_depth(bytes, 1.0, &limits).map(|d| (d.width, d.height));
        assert!(matches!(r, Err(CodecError::TooLarge(_))), "{name}: {r:?}");
    }
    let largest = LARGEST.load(Ordering::Relaxed);
    eprintln!("largest allocation while refusing bombs: {largest} bytes");
    // The JPEG decoder copies its (small) input; nothing comes near a pixel buffer
    // (60000² × 3 bytes = 10.8 GB; even the 8K limit's buffer is 100 MB).
    assert!(
        largest < 4 << 20,
        "largest allocation while refusing bombs: {largest} bytes"
    );
}
