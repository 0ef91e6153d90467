//! Shared by the HTTP tests: an in-process server on 127.0.0.1:0 built from real command-line
//! flags, and fixtures rendered here (a synthetic underwater scene from a depth map
//! `I = J·exp(−β_c z) + B_c·(1 − exp(−β_c z))`, encoders for the upload formats).
#![allow(dead_code)]

use std::io::Cursor;
use std::net::SocketAddr;

use aquadepth::cli::{Cli, Command};
use aquadepth::config::ServeConfig;
use aquadepth::http::{self, AppState};
use axum::Router;
use clap::Parser;
use image::{ImageBuffer, Luma, RgbImage};

/// A running in-process server.
pub struct Server {
    pub addr: SocketAddr,
    pub base: String,
    pub client: reqwest::Client,
    pub state: AppState,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// Parse `aquadepth serve <flags>` exactly as the binary does.
pub fn config(flags: &[&str]) -> ServeConfig {
    let mut argv = vec!["aquadepth", "serve", "--addr", "127.0.0.1:0"];
    argv.extend_from_slice(flags);
    match Cli::try_parse_from(argv).expect("valid flags").command {
        Command::Serve(cfg) => cfg,
        _ => unreachable!(),
    }
}

impl Server {
    /// Start with these `serve` flags.
    pub async fn start(flags: &[&str]) -> Server {
        Server::start_with(flags, |r| r).await
    }

    /// Start with these flags and an API keys file holding `keys` (the file's text). The file
    /// is read once at start, so it lives only until the server is up.
    pub async fn start_with_keys(keys: &str, flags: &[&str]) -> Server {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(&path, keys).unwrap();
        let mut all = flags.to_vec();
        all.extend(["--api-keys-file", path.to_str().unwrap()]);
        Server::start(&all).await
    }

    /// Start with extra routes (e.g. one that panics) added under the same middleware.
    pub async fn start_with(
        flags: &[&str],
        extra: impl FnOnce(Router<AppState>) -> Router<AppState>,
    ) -> Server {
        let cfg = config(flags);
        let keys = cfg
            .api_keys_file
            .as_ref()
            .map(|p| http::auth::ApiKeys::load(p).expect("keys file"));
        let state =
            AppState::from_config(cfg, keys, http::metrics::install()).expect("services start");
        let router = http::with_middleware(extra(http::routes(&state)), state.clone());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let grace = std::time::Duration::from_secs(state.config().shutdown_grace_s);
        let task = tokio::spawn(http::serve_router(
            listener,
            router,
            state.clone(),
            grace,
            async move {
                let _ = rx.await;
            },
        ));
        Server {
            addr,
            base: format!("http://{addr}"),
            client: reqwest::Client::builder().no_proxy().build().unwrap(),
            state,
            stop: Some(tx),
            task: Some(task),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// `POST path` with `body` as `image/png`, no `authorization` header: the upload most tests make.
    pub async fn post_png(&self, path: &str, body: impl Into<reqwest::Body>) -> reqwest::Response {
        self.client
            .post(self.url(path))
            .header("content-type", "image/png")
            .body(body)
            .send()
            .await
            .unwrap()
    }

    /// The body of `GET path` (no credentials) as text, whatever the status.
    pub async fn get_text(&self, path: &str) -> String {
        self.client
            .get(self.url(path))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    /// `GET /models` (no credentials), which must answer 200, as JSON.
    pub async fn models(&self) -> serde_json::Value {
        let res = self.client.get(self.url("/models")).send().await.unwrap();
        assert_eq!(res.status(), 200);
        res.json().await.unwrap()
    }

    /// Trigger the graceful shutdown and wait for the server to return.
    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(task) = self.task.take() {
            task.await.unwrap().unwrap();
        }
    }
}

/// The scene's depth in metres at (x, y): a sea floor sloping from 7 m (top) to 1 m (bottom)
/// with a box at 1.5 m in the middle.
pub fn scene_depth(x: u32, y: u32, w: u32, h: u32) -> f32 {
    let fx = x as f32 / w.max(1) as f32;
    let fy = y as f32 / h.max(1) as f32;
    if (0.35..0.65).contains(&fx) && (0.4..0.8).contains(&fy) {
        1.5
    } else {
        1.0 + 6.0 * (1.0 - fy)
    }
}

/// The scene rendered through water with a blue-green cast.
pub fn scene(w: u32, h: u32) -> RgbImage {
    let beta = [0.60f32, 0.12, 0.09];
    let backscatter = [0.05f32, 0.45, 0.55];
    RgbImage::from_fn(w, h, |x, y| {
        let z = scene_depth(x, y, w, h);
        let checker = ((x / 6 + y / 6) % 2) as f32;
        let albedo = [
            0.35 + 0.4 * checker,
            0.3 + 0.35 * checker,
            0.25 + 0.3 * checker,
        ];
        let mut px = [0u8; 3];
        for c in 0..3 {
            let t = (-beta[c] * z).exp();
            px[c] = ((albedo[c] * t + backscatter[c] * (1.0 - t)).clamp(0.0, 1.0) * 255.0).round()
                as u8;
        }
        image::Rgb(px)
    })
}

pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

pub fn jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

/// The scene's ground truth as a 16-bit PNG in millimetres (`gt_scale` = 0.001).
pub fn gt_png16_mm(w: u32, h: u32) -> Vec<u8> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(w, h, |x, y| {
        Luma([(scene_depth(x, y, w, h) * 1000.0).round() as u16])
    });
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// An all-zero 16-bit ground truth: no valid pixel.
pub fn gt_png16_zero(w: u32, h: u32) -> Vec<u8> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(w, h, Luma([0u16]));
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// An 8-bit mask, all valid.
pub fn mask_png(w: u32, h: u32) -> Vec<u8> {
    let img: ImageBuffer<Luma<u8>, Vec<u8>> = ImageBuffer::from_pixel(w, h, Luma([255u8]));
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// A `.npy` float32 (H, W) file, as numpy writes it (v1.0, header padded to 64 bytes).
pub fn npy_f32(w: u32, h: u32, data: &[f32]) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({h}, {w}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Parse a float32 `.npy` (H, W): returns (h, w, values).
pub fn parse_npy_f32(bytes: &[u8]) -> (usize, usize, Vec<f32>) {
    assert_eq!(&bytes[..6], b"\x93NUMPY", "npy magic");
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + hlen]).unwrap();
    assert!(header.contains("'descr': '<f4'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    let shape = &header[header.find("'shape': (").unwrap() + 10..];
    let shape = &shape[..shape.find(')').unwrap()];
    let dims: Vec<usize> = shape
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    assert_eq!(dims.len(), 2, "{header}");
    let data: Vec<f32> = bytes[10 + hlen..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    assert_eq!(data.len(), dims[0] * dims[1]);
    (dims[0], dims[1], data)
}

/// A PNG signature + IHDR chunk (correct CRC) claiming `w × h` 8-bit RGB, and no pixel data.
pub fn png_header_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend_from_slice(&13u32.to_be_bytes());
    out.extend_from_slice(&ihdr);
    out.extend_from_slice(&crc32(&ihdr).to_be_bytes());
    out
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// The body of a problem response, checked for the RFC 9457 members and our request id.
pub async fn problem(res: reqwest::Response, status: u16) -> serde_json::Value {
    assert_eq!(res.status().as_u16(), status, "status");
    assert_eq!(
        res.headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok()),
        Some("application/problem+json"),
        "content type of a {status}"
    );
    let id = res
        .headers()
        .get("x-request-id")
        .expect("x-request-id on errors")
        .to_str()
        .unwrap()
        .to_owned();
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["status"], status, "{body}");
    assert_eq!(body["type"], "about:blank", "{body}");
    assert!(
        body["title"].as_str().is_some_and(|s| !s.is_empty()),
        "{body}"
    );
    assert!(
        body["detail"].as_str().is_some_and(|s| !s.is_empty()),
        "{body}"
    );
    assert_eq!(body["request_id"], id.as_str(), "{body}");
    body
}

/// A frame big enough that enhancing it takes a while on any machine (3000×2000: tens to
/// hundreds of milliseconds), for tests that need a job to be busy; encoded once.
pub fn slow_frame() -> Vec<u8> {
    static FRAME: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    FRAME.get_or_init(|| png(&scene(3000, 2000))).clone()
}
