//! The `ffmpeg` subprocess behind a live source (the server's `--source`) and behind
//! `aquadepth client stream --input URL`: it reads any input ffmpeg knows and writes every
//! decoded video frame to its stdout as a binary PPM — `P6 W H 255` and W·H·3 bytes of RGB.
//!
//! PPM is raw RGB with its size in front, so nothing has to probe the feed first, a feed that
//! changes resolution mid-stream just works, and ffmpeg's log is never parsed: it runs with
//! `-loglevel error`, and its last stderr lines are kept only as the error a source reports.
//! The reader here reads the pipe as fast as ffmpeg writes it, so ffmpeg never waits on the
//! service; what is done with a frame (the latest one wins) is the caller's business.
//!
//! How a URL is opened (the arguments are in [`ffmpeg_args`]):
//! - `udp://HOST:PORT` — MPEG-TS or RTP over UDP: [`sniff`] reads the port's first datagram
//!   and the feed is opened as what it carries (ffmpeg alone waits forever on RTP sent to a
//!   `udp://` input, and BlueOS users call their RTP/H.264 stream "UDP");
//! - `rtp://HOST:PORT` — RTP/H.264 (BlueOS, GStreamer's `rtph264pay`): ffmpeg needs an SDP
//!   description for that, written here to a temporary file with the payload type of the
//!   first datagram (96, the usual dynamic type, when none was seen);
//! - `rtsp://…` — over TCP (`-rtsp_transport tcp`: no lost packets on a lossy tether);
//! - `/dev/videoN` — a V4L2 camera;
//! - anything else ffmpeg opens (a file at its own rate, `-re`; looped with `loop=true`).
//!
//! ffmpeg never outlives the process that started it: dropping or stopping a [`Decoder`] kills
//! it, and on Linux the kernel kills it too if aquadepth itself dies without cleaning up
//! (SIGKILL, an OOM kill), see [`die_with_parent`]. Otherwise an orphaned ffmpeg waiting on a
//! silent UDP port would keep that port, and the restarted service could not bind it.

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};

use image::RgbImage;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, BufReader};
use tokio::process::{Child, ChildStdout, Command};

/// How many of ffmpeg's last stderr lines are kept for the error a source reports.
const KEPT_ERROR_LINES: usize = 4;

/// RTP payload type assumed for `rtp://` inputs when no datagram was sniffed (the dynamic type
/// BlueOS and GStreamer use).
pub const RTP_PAYLOAD_TYPE: u8 = 96;

/// What the first datagram on a UDP input's port carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sniffed {
    /// MPEG-TS packets (188 bytes each, sync byte 0x47).
    MpegTs,
    /// RTP version 2 with this payload type: dynamic types (96–127) are opened as H.264,
    /// static ones as ffmpeg knows them (33 is MPEG-TS over RTP).
    Rtp { payload_type: u8 },
    /// Neither: ffmpeg gets the URL as it is.
    Unknown,
}

/// What one UDP datagram is. MPEG-TS is checked first: its sync byte 0x47 has the top bits
/// `01`, never RTP version 2's `10`.
pub fn sniff_datagram(d: &[u8]) -> Sniffed {
    if !d.is_empty() && d.len().is_multiple_of(188) && d.iter().step_by(188).all(|&b| b == 0x47) {
        return Sniffed::MpegTs;
    }
    // RTP: version 2, and a fixed header of 12 bytes plus 4 per contributing source.
    if d.len() >= 12 && d[0] >> 6 == 2 && d.len() >= 12 + 4 * usize::from(d[0] & 0x0f) {
        let payload_type = d[1] & 0x7f;
        // 72–76 would be RTCP packet types (SR, RR, …), not media.
        if !(72..=76).contains(&payload_type) {
            return Sniffed::Rtp { payload_type };
        }
    }
    Sniffed::Unknown
}

/// The local address ffmpeg binds for a `udp://` or `rtp://` input: every interface at the
/// URL's port (ffmpeg receives unicast that way, whatever host the URL names). `None` for other
/// inputs, a URL without a port, and multicast groups (joined by ffmpeg, not sniffed).
fn udp_listen_addr(url: &str) -> Option<SocketAddr> {
    if !matches!(InputKind::of(url), InputKind::Udp | InputKind::Rtp) {
        return None;
    }
    let (host, port) = udp_host_port(url).ok()?;
    let v6 = host.contains(':');
    let ip: Option<IpAddr> = host.parse().ok();
    if ip.is_some_and(|ip| ip.is_multicast()) {
        return None;
    }
    let any = if v6 {
        IpAddr::V6(Ipv6Addr::UNSPECIFIED)
    } else {
        IpAddr::V4(Ipv4Addr::UNSPECIFIED)
    };
    Some(SocketAddr::new(any, port))
}

/// Wait for the first datagram on a UDP input's port and say what it carries, so that the
/// feed is opened as what it is. `Ok(None)` when the input is not a unicast UDP port or the
/// port cannot be bound here (ffmpeg then opens the URL as it is). The socket is closed before
/// this returns, for ffmpeg to bind; the datagrams of that moment are lost, as a live feed
/// allows. Waits as long as no datagram comes (a feed that has not started): callers race it
/// with their shutdown, and check [`require`] first, so that a missing ffmpeg is reported
/// whether or not the feed has started.
pub async fn sniff(input: &FeedInput) -> Option<Sniffed> {
    let addr = udp_listen_addr(&input.url)?;
    let socket = tokio::net::UdpSocket::bind(addr).await.ok()?;
    let mut buf = vec![0u8; 65_536];
    let n = socket.recv(&mut buf).await.ok()?;
    Some(sniff_datagram(&buf[..n]))
}

/// [`FeedError::NotInstalled`] unless `ffmpeg` names an existing file.
pub fn require(ffmpeg: &Path) -> Result<(), FeedError> {
    if installed(ffmpeg) {
        Ok(())
    } else {
        Err(FeedError::NotInstalled {
            path: ffmpeg.to_owned(),
        })
    }
}

/// Whether `ffmpeg` names an existing file: a path as it is, a bare name on `PATH`, as
/// spawning it would look it up.
fn installed(ffmpeg: &Path) -> bool {
    if ffmpeg.components().count() > 1 {
        return ffmpeg.is_file();
    }
    std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|dir| dir.join(ffmpeg).is_file()))
}

/// What ffmpeg is asked to read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FeedInput {
    /// A URL or a path ffmpeg opens.
    pub url: String,
    /// A file is read again from its start at its end (`-stream_loop -1`).
    pub looped: bool,
    /// Scale frames to this width (height keeps the aspect ratio, rounded to even) before
    /// they reach the pipe: a 4K camera need not cost 4K of memory and CPU per frame.
    pub width: Option<u32>,
}

impl FeedInput {
    /// What ffmpeg cannot be asked for: a loop of a live feed.
    pub fn check(&self) -> Result<(), FeedError> {
        if self.looped && InputKind::of(&self.url).is_live() {
            return Err(FeedError::Input(format!(
                "'{}': loop=true is for files, not live feeds",
                super::redact_credentials(&self.url)
            )));
        }
        Ok(())
    }
}

/// The kind of input a URL names, which decides ffmpeg's input options.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    Udp,
    Rtp,
    Rtsp,
    Device,
    File,
    /// Another protocol ffmpeg knows (`http://`, `srt://`, `tcp://`, …), passed as it is.
    Other,
}

impl InputKind {
    pub fn of(url: &str) -> InputKind {
        let scheme = url.split_once("://").map(|(s, _)| s.to_ascii_lowercase());
        match scheme.as_deref() {
            Some("udp") => InputKind::Udp,
            Some("rtp") => InputKind::Rtp,
            Some("rtsp") | Some("rtsps") => InputKind::Rtsp,
            Some("file") => InputKind::File,
            Some(_) => InputKind::Other,
            None if url.starts_with("/dev/video") => InputKind::Device,
            None => InputKind::File,
        }
    }

    /// A live feed, as opposed to a file that has an end.
    pub fn is_live(self) -> bool {
        !matches!(self, InputKind::File)
    }
}

/// Why a feed gave no frame.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    #[error(
        "ffmpeg is not installed ('{}' not found): install Debian's ffmpeg package, e.g. scripts/install-ffmpeg.sh",
        path.display()
    )]
    NotInstalled { path: PathBuf },
    #[error("cannot start ffmpeg ({}): {source}", path.display())]
    Spawn {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Input(String),
    #[error("ffmpeg wrote a frame this reader cannot use: {0}")]
    BadFrame(String),
    #[error("reading ffmpeg's output: {0}")]
    Io(#[from] std::io::Error),
}

/// The host (brackets removed; `0.0.0.0` for none or `@`) and port of a `udp://` or `rtp://`
/// URL.
fn udp_host_port(url: &str) -> Result<(String, u16), FeedError> {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    let hostport = rest.split(['/', '?']).next().unwrap_or("");
    let (host, port) = hostport.rsplit_once(':').ok_or_else(|| {
        FeedError::Input(format!(
            "'{url}': an RTP input needs a port (rtp://0.0.0.0:5600)"
        ))
    })?;
    let port: u16 = port
        .parse()
        .map_err(|_| FeedError::Input(format!("'{url}': '{port}' is not a port number")))?;
    let host = if host.is_empty() || host == "@" {
        "0.0.0.0"
    } else {
        host.trim_start_matches('[').trim_end_matches(']')
    };
    Ok((host.to_owned(), port))
}

/// A UDP input carrying RTP with `payload_type` as the SDP text ffmpeg needs to receive it: a
/// dynamic type is H.264, a static one needs no mapping.
fn rtp_sdp(url: &str, payload_type: u8) -> Result<String, FeedError> {
    let (host, port) = udp_host_port(url)?;
    let family = if host.contains(':') { "IP6" } else { "IP4" };
    let pt = payload_type;
    let rtpmap = if pt >= 96 {
        format!("a=rtpmap:{pt} H264/90000\r\n")
    } else {
        String::new()
    };
    Ok(format!(
        "v=0\r\no=- 0 0 IN {family} {host}\r\ns=aquadepth\r\nc=IN {family} {host}\r\nt=0 0\r\n\
         m=video {port} RTP/AVP {pt}\r\n{rtpmap}"
    ))
}

/// ffmpeg's arguments for `input`; `sdp` is the description file of an input received as
/// RTP (an `rtp://` URL, or a `udp://` one whose datagrams are RTP).
pub fn ffmpeg_args(input: &FeedInput, sdp: Option<&Path>) -> Vec<String> {
    let mut a: Vec<String> = ["-hide_banner", "-nostdin", "-loglevel", "error"]
        .map(String::from)
        .to_vec();
    let kind = InputKind::of(&input.url);
    let source = match sdp {
        Some(sdp) => {
            a.extend(["-protocol_whitelist", "file,udp,rtp"].map(String::from));
            sdp.display().to_string()
        }
        None => input.url.clone(),
    };
    if matches!(
        kind,
        InputKind::Udp | InputKind::Rtp | InputKind::Rtsp | InputKind::Other
    ) {
        // ffmpeg's default probe reads 5 s of a feed before the first frame comes out; half a
        // second and 32 KiB identify an H.264 stream (measured: first frame after about
        // 1.2 s instead of over 5 s, on a 10 fps MPEG-TS test pattern over UDP).
        a.extend(["-probesize", "32768", "-analyzeduration", "500000"].map(String::from));
    }
    match kind {
        InputKind::Rtsp => a.extend(["-rtsp_transport", "tcp"].map(String::from)),
        InputKind::Device => a.extend(["-f", "v4l2"].map(String::from)),
        InputKind::File => {
            // A recording plays at its own frame rate, as a camera would.
            a.push("-re".into());
            if input.looped {
                a.extend(["-stream_loop", "-1"].map(String::from));
            }
        }
        _ => {}
    }
    a.extend(["-i".into(), source]);
    a.extend(["-map", "0:v:0", "-an", "-sn", "-dn"].map(String::from));
    // Every decoded frame once, with its own timestamp. ffmpeg's default for image2pipe is a
    // constant output rate taken from the probe, and half a second of probe cannot see one
    // whole frame of a camera feed joined mid-stream: it guessed thousands of frames a second
    // and filled them with duplicates (measured: 90 000 frames out of 5 s of a 10 fps
    // 640×480 feed). Needs ffmpeg ≥ 5.1.
    a.extend(["-fps_mode", "passthrough"].map(String::from));
    if let Some(w) = input.width {
        a.extend(["-vf".into(), format!("scale={w}:-2")]);
    }
    a.extend(
        [
            "-f",
            "image2pipe",
            "-c:v",
            "ppm",
            "-pix_fmt",
            "rgb24",
            "pipe:1",
        ]
        .map(String::from),
    );
    a
}

/// A running ffmpeg and the reader of its frames. Dropping it kills the subprocess.
pub struct Decoder {
    child: Child,
    frames: Option<Frames>,
    errors: Arc<Mutex<VecDeque<String>>>,
    /// The SDP file of an `rtp://` input, removed with the decoder.
    _sdp: Option<tempfile::TempPath>,
}

impl Decoder {
    /// Start `ffmpeg` (a path or a name on PATH) on `input`, opened as `sniffed` says its
    /// datagrams are (see [`sniff`]; `None` for inputs that are not UDP, or not sniffed).
    /// Frames larger than `max_pixels` are refused as the decoder limits of uploads are.
    pub fn spawn(
        ffmpeg: &Path,
        input: &FeedInput,
        max_pixels: u64,
        sniffed: Option<Sniffed>,
    ) -> Result<Decoder, FeedError> {
        input.check()?;
        let rtp = match (InputKind::of(&input.url), sniffed) {
            (InputKind::Udp | InputKind::Rtp, Some(Sniffed::Rtp { payload_type })) => {
                Some(payload_type)
            }
            (InputKind::Rtp, _) => Some(RTP_PAYLOAD_TYPE),
            _ => None,
        };
        let sdp = match rtp {
            Some(payload_type) => {
                let text = rtp_sdp(&input.url, payload_type)?;
                let mut f = tempfile::Builder::new()
                    .prefix("aquadepth-rtp-")
                    .suffix(".sdp")
                    .tempfile()?;
                std::io::Write::write_all(&mut f, text.as_bytes())?;
                Some(f.into_temp_path())
            }
            None => None,
        };
        let mut cmd = Command::new(ffmpeg);
        cmd.args(ffmpeg_args(input, sdp.as_deref()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        die_with_parent(&mut cmd);
        let mut child = cmd.spawn().map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => FeedError::NotInstalled {
                path: ffmpeg.to_owned(),
            },
            _ => FeedError::Spawn {
                path: ffmpeg.to_owned(),
                source: e,
            },
        })?;
        let out = child.stdout.take().expect("stdout is piped");
        let err = child.stderr.take().expect("stderr is piped");
        let errors = Arc::new(Mutex::new(VecDeque::new()));
        {
            let errors = errors.clone();
            tokio::spawn(async move {
                let mut lines = BufReader::new(err).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    let line = without_addresses(line.trim());
                    if line.is_empty() {
                        continue;
                    }
                    let mut e = errors.lock().expect("not poisoned");
                    if e.len() == KEPT_ERROR_LINES {
                        e.pop_front();
                    }
                    e.push_back(line);
                }
            });
        }
        Ok(Decoder {
            child,
            frames: Some(Frames {
                out: BufReader::with_capacity(1 << 20, out),
                max_pixels,
            }),
            errors,
            _sdp: sdp,
        })
    }

    /// The reader of ffmpeg's frames, to be read in a task of its own (a frame read is not
    /// cancel-safe: part of a frame read and dropped would shift every later one). `None`
    /// once taken.
    pub fn frames(&mut self) -> Option<Frames> {
        self.frames.take()
    }

    /// ffmpeg's last error lines (two at most, joined), if it wrote any.
    pub fn last_error(&self) -> Option<String> {
        let e = self.errors.lock().expect("not poisoned");
        let lines: Vec<&str> = e.iter().rev().take(2).rev().map(String::as_str).collect();
        (!lines.is_empty()).then(|| lines.join(" / "))
    }

    /// Kill ffmpeg (if it still runs) and reap it; returns why it ended: its last error line,
    /// else its exit status when that was a failure.
    pub async fn stop(mut self) -> Option<String> {
        let exited = self.child.try_wait().ok().flatten();
        if exited.is_none() {
            let _ = self.child.start_kill();
        }
        let _ = self.child.wait().await;
        // Let the stderr reader take the last lines ffmpeg wrote before it exited.
        tokio::task::yield_now().await;
        self.last_error().or_else(|| {
            exited
                .filter(|s| !s.success())
                .map(|s| format!("ffmpeg exited with {s}"))
        })
    }

    /// Wait for ffmpeg to exit by itself (after its output ended) for at most `limit`, then
    /// [`Decoder::stop`] it.
    pub async fn finish(mut self, limit: std::time::Duration) -> Option<String> {
        let _ = tokio::time::timeout(limit, self.child.wait()).await;
        // stderr is read by its own task: give it the moment it needs to drain.
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        self.stop().await
    }
}

/// Ask the kernel to SIGKILL the child when its parent goes (`PR_SET_PDEATHSIG`).
///
/// The kernel ties this to the *thread* that forked, not the process. Decoders are spawned
/// from tokio's runtime threads (or a CLI's main thread), which live as long as the runtime,
/// and aquadepth never uses `block_in_place`, whose thread could retire early. A parent that
/// died between the fork and the `prctl` is caught by comparing the parent's pid.
#[cfg(target_os = "linux")]
fn die_with_parent(cmd: &mut Command) {
    let parent = std::process::id();
    // SAFETY: between fork and exec the closure makes only async-signal-safe calls (prctl,
    // getppid, _exit) and allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() as u32 != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
fn die_with_parent(_cmd: &mut Command) {}

/// `[h264 @ 0x55d0c1a2b3c0] no frame!` → `[h264] no frame!`: the address means nothing to
/// an operator and would make every report of the same error look different.
fn without_addresses(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut rest = line;
    while let Some(at) = rest.find(" @ 0x") {
        out.push_str(&rest[..at]);
        let after = &rest[at + 5..];
        let hex = after.bytes().take_while(u8::is_ascii_hexdigit).count();
        rest = &after[hex..];
    }
    out.push_str(rest);
    out
}

/// ffmpeg's stdout, frame by frame.
pub struct Frames {
    out: BufReader<ChildStdout>,
    max_pixels: u64,
}

impl Frames {
    /// The next frame; `None` when ffmpeg closed its output (the feed ended or ffmpeg exited).
    pub async fn next(&mut self) -> Result<Option<RgbImage>, FeedError> {
        read_ppm(&mut self.out, self.max_pixels).await
    }
}

/// Read one ASCII unsigned number of a PPM header, skipping whitespace and `#` comments.
async fn header_number<R: tokio::io::AsyncBufRead + Unpin>(r: &mut R) -> Result<u64, FeedError> {
    let mut value: Option<u64> = None;
    loop {
        let b = r.read_u8().await?;
        match b {
            b'0'..=b'9' => {
                let v = value.unwrap_or(0) * 10 + u64::from(b - b'0');
                if v > u64::from(u32::MAX) {
                    return Err(FeedError::BadFrame("a PPM header number overflows".into()));
                }
                value = Some(v);
            }
            b'#' if value.is_none() => {
                let mut skipped = Vec::new();
                r.read_until(b'\n', &mut skipped).await?;
            }
            b' ' | b'\t' | b'\n' | b'\r' | 0x0b | 0x0c => {
                if let Some(v) = value {
                    return Ok(v);
                }
            }
            other => {
                return Err(FeedError::BadFrame(format!(
                    "byte 0x{other:02x} in a PPM header"
                )));
            }
        }
    }
}

/// One binary PPM frame (`P6`, max value 255) from `r`; `None` at a clean end of stream.
pub async fn read_ppm<R: tokio::io::AsyncBufRead + Unpin>(
    r: &mut R,
    max_pixels: u64,
) -> Result<Option<RgbImage>, FeedError> {
    if r.fill_buf().await?.is_empty() {
        return Ok(None);
    }
    let mut magic = [0u8; 2];
    r.read_exact(&mut magic).await?;
    if &magic != b"P6" {
        return Err(FeedError::BadFrame(format!(
            "expected a binary PPM (P6), got {magic:02x?}"
        )));
    }
    let width = header_number(r).await?;
    let height = header_number(r).await?;
    let maxval = header_number(r).await?;
    if maxval != 255 {
        return Err(FeedError::BadFrame(format!(
            "PPM max value {maxval}, expected 255 (rgb24)"
        )));
    }
    if width == 0 || height == 0 {
        return Err(FeedError::BadFrame(format!("a {width}×{height} frame")));
    }
    if width * height > max_pixels {
        return Err(FeedError::BadFrame(format!(
            "a {width}×{height} frame is over the limit of {max_pixels} pixels \
             (--max-pixels; a source can scale its frames down with width=N)"
        )));
    }
    let mut data = vec![0u8; (width * height * 3) as usize];
    r.read_exact(&mut data).await?;
    Ok(RgbImage::from_raw(width as u32, height as u32, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ppm(w: u32, h: u32, header: &str) -> Vec<u8> {
        let mut v = header.as_bytes().to_vec();
        v.extend((0..w * h * 3).map(|i| (i % 251) as u8));
        v
    }

    #[tokio::test]
    async fn reads_consecutive_frames_and_a_clean_end() {
        let mut bytes = ppm(3, 2, "P6\n3 2\n255\n");
        bytes.extend(ppm(1, 1, "P6 # a comment\n1\t1 255 "));
        let mut r = BufReader::new(&bytes[..]);
        let a = read_ppm(&mut r, 100).await.unwrap().unwrap();
        assert_eq!(a.dimensions(), (3, 2));
        assert_eq!(a.get_pixel(1, 0).0, [3, 4, 5]);
        let b = read_ppm(&mut r, 100).await.unwrap().unwrap();
        assert_eq!(b.dimensions(), (1, 1));
        assert!(read_ppm(&mut r, 100).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn refuses_what_is_not_an_rgb24_frame() {
        for (bytes, want) in [
            (b"P5\n1 1\n255\n\0".to_vec(), "P6"),
            (b"P6\n1 1\n65535\n\0\0\0\0\0\0".to_vec(), "max value"),
            (ppm(20, 20, "P6\n20 20\n255\n"), "over the limit"),
            (b"P6\n0 4\n255\n".to_vec(), "0×4"),
            (b"P6\nx".to_vec(), "0x78"),
        ] {
            let mut r = BufReader::new(&bytes[..]);
            let e = read_ppm(&mut r, 100).await.unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
        // a frame cut short is an I/O error, not a short image
        let bytes = b"P6\n2 2\n255\n\x01\x02".to_vec();
        let mut r = BufReader::new(&bytes[..]);
        assert!(matches!(read_ppm(&mut r, 100).await, Err(FeedError::Io(_))));
    }

    #[test]
    fn kinds_and_arguments() {
        assert_eq!(InputKind::of("udp://127.0.0.1:5600"), InputKind::Udp);
        assert_eq!(InputKind::of("RTSP://cam/stream"), InputKind::Rtsp);
        assert_eq!(InputKind::of("rtp://0.0.0.0:5600"), InputKind::Rtp);
        assert_eq!(InputKind::of("/dev/video0"), InputKind::Device);
        assert_eq!(InputKind::of("dive.mp4"), InputKind::File);
        assert_eq!(InputKind::of("srt://host:9000"), InputKind::Other);

        let file = FeedInput {
            url: "dive.mp4".into(),
            looped: true,
            width: Some(640),
        };
        let a = ffmpeg_args(&file, None).join(" ");
        assert!(a.contains("-re -stream_loop -1 -i dive.mp4"), "{a}");
        assert!(a.contains("-vf scale=640:-2"), "{a}");
        assert!(a.contains("-dn -fps_mode passthrough "), "{a}");
        assert!(
            a.ends_with("-f image2pipe -c:v ppm -pix_fmt rgb24 pipe:1"),
            "{a}"
        );
        let rtsp = FeedInput {
            url: "rtsp://cam/s".into(),
            looped: false,
            width: None,
        };
        let a = ffmpeg_args(&rtsp, None).join(" ");
        assert!(a.contains("-rtsp_transport tcp -i rtsp://cam/s"), "{a}");
        assert!(!a.contains("-re") && !a.contains("scale"), "{a}");
        let rtp = FeedInput {
            url: "rtp://0.0.0.0:5600".into(),
            looped: false,
            width: None,
        };
        let a = ffmpeg_args(&rtp, Some(Path::new("/tmp/x.sdp"))).join(" ");
        assert!(a.contains("-protocol_whitelist file,udp,rtp "), "{a}");
        assert!(
            a.contains("-probesize 32768 -analyzeduration 500000 -i /tmp/x.sdp"),
            "{a}"
        );
    }

    #[test]
    fn error_lines_lose_their_addresses() {
        assert_eq!(
            without_addresses("[h264 @ 0x55d0c1a2b3c0] no frame!"),
            "[h264] no frame!"
        );
        assert_eq!(without_addresses("plain"), "plain");
    }

    #[test]
    fn rtp_sdp_names_the_port_and_payload() {
        let sdp = rtp_sdp("rtp://0.0.0.0:5600", 96).unwrap();
        assert!(sdp.contains("m=video 5600 RTP/AVP 96\r\n"), "{sdp}");
        assert!(sdp.contains("a=rtpmap:96 H264/90000"), "{sdp}");
        assert!(sdp.contains("c=IN IP4 0.0.0.0"), "{sdp}");
        assert!(rtp_sdp("rtp://@:5600", 96).unwrap().contains("IP4 0.0.0.0"));
        let sdp = rtp_sdp("udp://[::1]:5600?pkt_size=1316", 102).unwrap();
        assert!(sdp.contains("c=IN IP6 ::1\r\n"), "{sdp}");
        assert!(
            sdp.contains("m=video 5600 RTP/AVP 102\r\na=rtpmap:102 H264/90000"),
            "{sdp}"
        );
        // A static payload type (33: MPEG-TS over RTP) is ffmpeg's to know: no mapping line.
        let sdp = rtp_sdp("udp://0.0.0.0:5600", 33).unwrap();
        assert!(sdp.ends_with("m=video 5600 RTP/AVP 33\r\n"), "{sdp}");
        assert!(rtp_sdp("rtp://host", 96).is_err());
        assert!(rtp_sdp("rtp://host:port", 96).is_err());
    }

    #[test]
    fn datagrams_are_told_apart() {
        let mut ts = vec![0u8; 188 * 7];
        for p in ts.chunks_mut(188) {
            p[0] = 0x47;
        }
        assert_eq!(sniff_datagram(&ts), Sniffed::MpegTs);
        ts[188] = 0;
        assert_eq!(sniff_datagram(&ts), Sniffed::Unknown, "a lost sync byte");
        // RTP v2, marker set, payload type 96 / 97, then the H.264 payload.
        let mut rtp = vec![0x80, 0x80 | 96, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0x65];
        assert_eq!(sniff_datagram(&rtp), Sniffed::Rtp { payload_type: 96 });
        rtp[1] = 97;
        assert_eq!(sniff_datagram(&rtp), Sniffed::Rtp { payload_type: 97 });
        rtp[1] = 200; // RTCP sender report
        assert_eq!(sniff_datagram(&rtp), Sniffed::Unknown);
        rtp[1] = 96;
        rtp[0] = 0x8f; // 15 contributing sources announced, none there
        assert_eq!(sniff_datagram(&rtp), Sniffed::Unknown);
        assert_eq!(sniff_datagram(b"hello"), Sniffed::Unknown);
        assert_eq!(sniff_datagram(&[]), Sniffed::Unknown);
    }

    #[test]
    fn only_unicast_udp_ports_are_sniffed() {
        let any4: SocketAddr = "0.0.0.0:5600".parse().unwrap();
        assert_eq!(udp_listen_addr("udp://127.0.0.1:5600"), Some(any4));
        assert_eq!(udp_listen_addr("rtp://0.0.0.0:5600"), Some(any4));
        assert_eq!(udp_listen_addr("udp://@:5600?fifo_size=100"), Some(any4));
        assert_eq!(
            udp_listen_addr("udp://[::1]:5600"),
            Some("[::]:5600".parse().unwrap())
        );
        assert_eq!(udp_listen_addr("udp://239.1.1.1:5600"), None, "multicast");
        assert_eq!(udp_listen_addr("udp://host"), None, "no port");
        assert_eq!(udp_listen_addr("rtsp://cam:554/s"), None);
        assert_eq!(udp_listen_addr("/dev/video0"), None);
    }

    #[tokio::test]
    async fn sniff_reads_the_first_datagram_then_frees_the_port() {
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let input = FeedInput {
            url: format!("udp://127.0.0.1:{port}"),
            looped: false,
            width: None,
        };
        let sniffing = tokio::spawn(async move { sniff(&input).await });
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let rtp = [0x80u8, 96, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0x67];
        // Until the sniffer has bound, datagrams are lost: send until it answers.
        let got = loop {
            tx.send_to(&rtp, ("127.0.0.1", port)).unwrap();
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
            if sniffing.is_finished() {
                break sniffing.await.unwrap();
            }
        };
        assert_eq!(got, Some(Sniffed::Rtp { payload_type: 96 }));
        std::net::UdpSocket::bind(("0.0.0.0", port)).expect("the port is free again");
    }

    #[tokio::test]
    async fn a_missing_ffmpeg_says_so() {
        let input = FeedInput {
            url: "udp://127.0.0.1:9".into(),
            looped: false,
            width: None,
        };
        let e = Decoder::spawn(Path::new("/nonexistent/ffmpeg"), &input, 100, None)
            .err()
            .expect("no such program");
        assert!(matches!(e, FeedError::NotInstalled { .. }));
        assert!(e.to_string().contains("not installed"), "{e}");
        // Checked on its own, before waiting for a feed's first datagram.
        let e = require(Path::new("/nonexistent/ffmpeg")).expect_err("no such program");
        assert!(matches!(e, FeedError::NotInstalled { .. }));
        assert!(installed(Path::new("sh")) && !installed(Path::new("no-such-program-here")));
        let looped_live = FeedInput {
            looped: true,
            ..input
        };
        let e = Decoder::spawn(Path::new("ffmpeg"), &looped_live, 100, None)
            .err()
            .expect("loop on a live feed");
        assert!(e.to_string().contains("loop=true is for files"), "{e}");
    }
}
