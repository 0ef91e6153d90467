//! Self-describing depth files (SPEC §2 Encodings, issue 12): PNG outputs carry `tEXt`
//! chunks and EXR outputs header attributes that independent readers (the `png` and `exr`
//! crates) see; `read_depth` uses them, refuses integer files whose unit nobody states, and
//! refuses parameters that contradict the file.

use std::io::Cursor;

use aquadepth::ErrorKind;
use aquadepth::codec::{
    CodecError, DecodeLimits, DepthFormat, DepthMeta, DepthReadOptions, Png16Scale, decode_depth,
    encode_depth, read_depth,
};
use aquadepth::depth::{Convention, DepthMap};
use exr::prelude::{ReadChannels, ReadLayers};

fn limits() -> DecodeLimits {
    DecodeLimits::default()
}

fn relative_map(w: u32, h: u32) -> DepthMap {
    let data = (0..w * h)
        .map(|i| 0.1 + 0.8 * ((i % w) as f32 / w as f32) * ((i / w + 1) as f32 / h as f32))
        .collect();
    DepthMap::new(w, h, data)
}

fn meta() -> DepthMeta {
    DepthMeta {
        enhance: Some("fusion".into()),
        refine: Some("guided".into()),
        ..DepthMeta::inverse_relative("prior", 1.0)
    }
}

fn opts<'a>(scale: Option<f64>, convention: Option<Convention>) -> DepthReadOptions<'a> {
    DepthReadOptions {
        scale,
        scale_param: "pred_scale",
        convention,
        convention_param: "pred_convention",
    }
}

/// The tEXt chunks as the `png` crate reads them.
fn png_text(bytes: &[u8]) -> Vec<(String, String)> {
    let reader = png::Decoder::new(Cursor::new(bytes)).read_info().unwrap();
    reader
        .info()
        .uncompressed_latin1_text
        .iter()
        .map(|c| (c.keyword.clone(), c.text.clone()))
        .collect()
}

fn get<'a>(text: &'a [(String, String)], key: &str) -> Option<&'a str> {
    text.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
}

#[test]
fn png16_states_convention_model_and_scale_in_text_chunks() {
    let m = relative_map(16, 8);
    let bytes = encode_depth(&m, DepthFormat::Png16, &meta()).unwrap();
    let text = png_text(&bytes);
    assert_eq!(get(&text, "aquadepth:convention"), Some("inverse-relative"));
    assert_eq!(get(&text, "aquadepth:model"), Some("prior"));
    assert_eq!(get(&text, "aquadepth:enhance"), Some("fusion"));
    assert_eq!(get(&text, "aquadepth:refine"), Some("guided"));
    assert_eq!(get(&text, "aquadepth:png16-max"), Some("1"));
    assert_eq!(get(&text, "aquadepth:png16-per-count"), None);
    assert_eq!(get(&text, "aquadepth:format"), Some("png16"));
    assert_eq!(
        get(&text, "Software"),
        Some(format!("aquadepth {}", env!("CARGO_PKG_VERSION")).as_str())
    );
    // Still a plain 16-bit gray PNG to other tools.
    let img = image::load_from_memory(&bytes).unwrap();
    assert_eq!(img.color(), image::ColorType::L16);

    // Read back with no parameter: the file's own scale and convention.
    let f = read_depth(&bytes, &opts(None, None), &limits()).unwrap();
    assert_eq!(f.convention, Some(Convention::InverseRelative));
    let explicit = decode_depth(&bytes, 1.0 / 65535.0, &limits()).unwrap();
    assert_eq!(f.map, explicit);
    for (a, b) in m.data.iter().zip(&f.map.data) {
        assert!((a - b).abs() <= 0.5 / 65535.0 + 1e-7);
    }
    assert_eq!(f.meta.unwrap().get("aquadepth:model"), Some("prior"));
}

#[test]
fn metric_png16_is_millimetres_per_count() {
    let m = DepthMap::new(4, 1, vec![0.5, 1.25, 12.0, 70.0]);
    let bytes = encode_depth(&m, DepthFormat::Png16, &DepthMeta::metric("points")).unwrap();
    let text = png_text(&bytes);
    assert_eq!(get(&text, "aquadepth:convention"), Some("metric"));
    assert_eq!(get(&text, "aquadepth:unit"), Some("m"));
    assert_eq!(get(&text, "aquadepth:png16-per-count"), Some("0.001"));
    let levels = image::load_from_memory(&bytes)
        .unwrap()
        .into_luma16()
        .into_raw();
    assert_eq!(levels, vec![500, 1250, 12000, 65535]); // 70 m clamps at 65.535 m
    let f = read_depth(&bytes, &opts(None, None), &limits()).unwrap();
    assert_eq!(f.convention, Some(Convention::Metric));
    assert_eq!(f.map.data, vec![0.5, 1.25, 12.0, 65.535]);
    // Another full scale is honoured too.
    let half = DepthMeta {
        png16: Png16Scale::FullScale(2.0),
        ..meta()
    };
    let bytes = encode_depth(&relative_map(8, 2), DepthFormat::Png16, &half).unwrap();
    let f = read_depth(&bytes, &opts(None, None), &limits()).unwrap();
    assert_eq!(
        f.map,
        decode_depth(&bytes, 2.0 / 65535.0, &limits()).unwrap()
    );
}

#[test]
fn exr_carries_the_same_description_as_header_attributes() {
    let m = relative_map(9, 7);
    let bytes = encode_depth(&m, DepthFormat::Exr, &meta()).unwrap();
    let img = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(&bytes))
        .unwrap();
    let attrs = &img.layer_data.attributes;
    let text = |k: &str| match attrs.other.get(&exr::prelude::Text::from(k)) {
        Some(exr::prelude::AttributeValue::Text(t)) => Some(t.to_string()),
        _ => None,
    };
    assert_eq!(
        text("aquadepth:convention").as_deref(),
        Some("inverse-relative")
    );
    assert_eq!(text("aquadepth:model").as_deref(), Some("prior"));
    assert_eq!(text("aquadepth:format").as_deref(), Some("exr"));
    assert!(
        attrs
            .software_name
            .as_ref()
            .unwrap()
            .to_string()
            .starts_with("aquadepth ")
    );
    let f = read_depth(&bytes, &opts(None, None), &limits()).unwrap();
    assert_eq!(f.convention, Some(Convention::InverseRelative));
    assert_eq!(f.map, m);
}

#[test]
fn colormap_states_its_colour_scale_and_is_not_read_as_depth() {
    let m = DepthMap::new(3, 1, vec![2.0, 3.0, 5.5]);
    let bytes = encode_depth(&m, DepthFormat::Colormap, &DepthMeta::metric("points")).unwrap();
    let text = png_text(&bytes);
    assert_eq!(get(&text, "aquadepth:colormap"), Some("inferno"));
    assert_eq!(get(&text, "aquadepth:colormap-min"), Some("2"));
    assert_eq!(get(&text, "aquadepth:colormap-max"), Some("5.5"));
    assert_eq!(get(&text, "aquadepth:unit"), Some("m"));
    let e = read_depth(&bytes, &opts(None, None), &limits()).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::UnsupportedMedia);
    assert!(e.to_string().contains("colormap"), "{e}");
}

/// A 16-bit gray PNG of millimetres written by another tool (no aquadepth metadata).
fn foreign_mm_png() -> Vec<u8> {
    let mm: Vec<u16> = vec![1000, 1500, 2250, 4000];
    let mut out = Cursor::new(Vec::new());
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(4, 1, mm)
        .unwrap()
        .write_to(&mut out, image::ImageFormat::Png)
        .unwrap();
    out.into_inner()
}

#[test]
fn unitless_integer_files_need_a_stated_scale() {
    let png = foreign_mm_png();
    let gt = DepthReadOptions {
        scale: None,
        scale_param: "gt_scale",
        convention: Some(Convention::Metric),
        convention_param: "ground truth",
    };
    let e = read_depth(&png, &gt, &limits()).unwrap_err();
    assert!(matches!(e, CodecError::NeedsParameter(_)), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Unprocessable);
    let msg = e.to_string();
    for needle in ["gt_scale", "0.001", "millimetres", "1/256", "16-bit PNG"] {
        assert!(msg.contains(needle), "{needle:?} missing: {msg}");
    }
    let f = read_depth(
        &png,
        &DepthReadOptions {
            scale: Some(0.001),
            ..gt
        },
        &limits(),
    )
    .unwrap();
    assert_eq!(f.map.data, vec![1.0, 1.5, 2.25, 4.0]);
    assert_eq!(f.convention, Some(Convention::Metric));
    assert!(f.meta.is_none());

    // The same for 8-bit PNGs, integer TIFFs and integer .npy files.
    let mut g8 = Cursor::new(Vec::new());
    image::GrayImage::from_raw(2, 1, vec![10, 20])
        .unwrap()
        .write_to(&mut g8, image::ImageFormat::Png)
        .unwrap();
    let mut t16 = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut t16)
        .unwrap()
        .write_image::<tiff::encoder::colortype::Gray16>(2, 1, &[10, 20])
        .unwrap();
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    let dict = "{'descr': '<u2', 'fortran_order': False, 'shape': (1, 2), }\n";
    npy.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    npy.extend_from_slice(dict.as_bytes());
    npy.extend_from_slice(&[10, 0, 20, 0]);
    for (name, bytes) in [
        ("8-bit PNG", g8.into_inner()),
        ("16-bit TIFF", t16.into_inner()),
        (".npy of uint16", npy),
    ] {
        let e = read_depth(&bytes, &opts(None, None), &limits()).unwrap_err();
        assert!(matches!(e, CodecError::NeedsParameter(_)), "{name}: {e:?}");
        assert!(
            e.to_string().contains(name) && e.to_string().contains("pred_scale"),
            "{e}"
        );
        let f = read_depth(&bytes, &opts(Some(0.01), None), &limits()).unwrap();
        assert_eq!(f.map.data, vec![0.1, 0.2], "{name}");
    }
}

#[test]
fn parameters_that_contradict_the_file_are_refused() {
    let bytes = encode_depth(&relative_map(8, 4), DepthFormat::Png16, &meta()).unwrap();
    // A scale off by 1000×.
    let e = read_depth(&bytes, &opts(Some(0.001), None), &limits()).unwrap_err();
    assert!(matches!(e, CodecError::Contradicts(_)), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Unprocessable);
    assert!(e.to_string().contains("pred_scale"), "{e}");
    // The rounded value people type agrees, and the file's exact scale is used.
    let f = read_depth(&bytes, &opts(Some(1.5259e-5), None), &limits()).unwrap();
    assert_eq!(
        f.map,
        read_depth(&bytes, &opts(None, None), &limits())
            .unwrap()
            .map
    );
    // A contradicting convention, in PNG and EXR.
    let exr = encode_depth(&relative_map(8, 4), DepthFormat::Exr, &meta()).unwrap();
    for b in [&bytes, &exr] {
        let e = read_depth(b, &opts(None, Some(Convention::Metric)), &limits()).unwrap_err();
        assert!(matches!(e, CodecError::Contradicts(_)), "{e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("pred_convention") && msg.contains("inverse-relative"),
            "{msg}"
        );
        let ok = read_depth(b, &opts(None, Some(Convention::InverseRelative)), &limits());
        assert_eq!(ok.unwrap().convention, Some(Convention::InverseRelative));
    }
    // Files without metadata take what the caller says.
    let npy = encode_depth(&relative_map(8, 4), DepthFormat::Npy, &meta()).unwrap();
    let f = read_depth(&npy, &opts(None, Some(Convention::Metric)), &limits()).unwrap();
    assert_eq!(f.convention, Some(Convention::Metric));
    assert!(f.meta.is_none());
}
