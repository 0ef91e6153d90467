//! Live camera sources: the service pulls a video feed itself (`serve --source
//! NAME=URL[,key=value…]`), processes the newest decoded frame whenever the previous one is
//! done, and keeps the latest result for any number of viewers (`GET /sources/{name}/watch`).
//!
//! - [`ffmpeg`]: the decoding subprocess and the reader of its raw RGB frames (shared with
//!   `aquadepth client stream --input URL`);
//! - [`hub`]: one supervisor per source (start, stall detection, restart with backoff) and
//!   one processing loop per source through the pipeline's pools, with the state `/sources`
//!   reports.
//!
//! This module knows nothing of HTTP: `crate::http::sources` serves it.

pub mod ffmpeg;
pub mod hub;

use crate::enhance::Method;
pub use ffmpeg::FeedInput;
pub use hub::{HubSettings, SourceHub, SourceState, SourceStatus};

/// What a source's frames go through.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum SourceMode {
    /// Depth, as `POST /depth` (viewers get it as an inferno colour map).
    #[default]
    Depth,
    /// Enhancement, as `POST /enhance`.
    Enhance,
}

impl SourceMode {
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// One `--source NAME=URL[,mode=depth|enhance][,fps=N][,method=M][,model=M][,width=N][,loop=true]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceSpec {
    /// `[A-Za-z0-9_-]`, at most 64 characters: it is a path segment of `/sources/{name}`.
    pub name: String,
    pub input: FeedInput,
    pub mode: SourceMode,
    /// At most this many frames processed per second (default: as fast as the pools allow).
    pub fps: Option<f64>,
    /// `mode=enhance`: the method (default `fusion`); `mode=depth`: the enhancement before
    /// the model (default `fusion`, `none` to skip it).
    pub method: Option<Method>,
    /// `mode=depth`: the model (default: the server's default model).
    pub model: Option<String>,
}

/// The option keys a `--source` value takes after its URL.
const KEYS: &[&str] = &["mode", "fps", "method", "model", "width", "loop"];

impl SourceSpec {
    /// Parse `NAME=URL[,key=value…]`. The URL ends at the first `,key=` whose key is one of
    /// the options, so a URL may itself hold commas.
    pub fn parse(s: &str) -> Result<SourceSpec, String> {
        let (name, rest) = s
            .split_once('=')
            .ok_or_else(|| format!("'{s}': expected NAME=URL[,mode=depth|enhance][,fps=N]"))?;
        let name = name.trim();
        if name.is_empty()
            || name.len() > 64
            || !name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(format!(
                "source name '{name}': use 1–64 letters, digits, '-' or '_'"
            ));
        }
        let mut url = String::new();
        let mut opts: Vec<(&str, &str)> = Vec::new();
        for (i, part) in rest.split(',').enumerate() {
            let option = part
                .split_once('=')
                .filter(|(k, _)| KEYS.contains(&k.trim()) && i > 0);
            match option {
                Some((k, v)) if !opts.is_empty() || !url.is_empty() => {
                    opts.push((k.trim(), v.trim()))
                }
                _ if opts.is_empty() => {
                    if i > 0 {
                        url.push(',');
                    }
                    url.push_str(part);
                }
                _ => {
                    return Err(format!(
                        "source '{name}': '{part}' is not an option (expected one of {})",
                        KEYS.join(", ")
                    ));
                }
            }
        }
        let url = url.trim().to_owned();
        if url.is_empty() {
            return Err(format!("source '{name}': the URL is empty"));
        }
        let mut spec = SourceSpec {
            name: name.to_owned(),
            input: FeedInput {
                url,
                looped: false,
                width: None,
            },
            mode: SourceMode::Depth,
            fps: None,
            method: None,
            model: None,
        };
        for (k, v) in opts {
            let bad = |what: &str| format!("source '{name}': {k}={v}: {what}");
            match k {
                "mode" => spec.mode = v.parse().map_err(|_| bad("expected depth or enhance"))?,
                "fps" => {
                    let f: f64 = v.parse().map_err(|_| bad("not a number"))?;
                    if !(f.is_finite() && f > 0.0 && f <= 1000.0) {
                        return Err(bad("expected a number in (0, 1000]"));
                    }
                    spec.fps = Some(f);
                }
                "method" => {
                    let m: Method = v
                        .parse()
                        .map_err(|e: crate::enhance::EnhanceError| bad(&e.to_string()))?;
                    if m.needs_range() {
                        return Err(bad(
                            "seathru needs a range per frame, which a camera feed does not carry",
                        ));
                    }
                    spec.method = Some(m);
                }
                "model" => {
                    if v.is_empty() {
                        return Err(bad("empty model name"));
                    }
                    spec.model = Some(v.to_owned());
                }
                "width" => {
                    let w: u32 = v.parse().map_err(|_| bad("not a whole number"))?;
                    if !(16..=16384).contains(&w) {
                        return Err(bad("expected 16 to 16384"));
                    }
                    spec.input.width = Some(w);
                }
                "loop" => {
                    spec.input.looped = match v {
                        "true" | "1" | "yes" => true,
                        "false" | "0" | "no" => false,
                        _ => return Err(bad("expected true or false")),
                    }
                }
                _ => unreachable!("filtered by KEYS"),
            }
        }
        if spec.mode == SourceMode::Enhance && spec.model.is_some() {
            return Err(format!(
                "source '{name}': model= is an option of mode=depth"
            ));
        }
        spec.input
            .check()
            .map_err(|e| format!("source '{name}': {e}"))?;
        Ok(spec)
    }

    /// The enhancement method (`mode=enhance`) or pre-enhancement (`mode=depth`): `fusion`
    /// unless `method=` says otherwise.
    pub fn method(&self) -> Method {
        self.method.unwrap_or(Method::Fusion)
    }

    /// The URL with any `user:password@` replaced, for logs and `/sources`.
    pub fn display_url(&self) -> String {
        redact_credentials(&self.input.url)
    }
}

/// `rtsp://user:pass@host/…` → `rtsp://***@host/…`.
pub fn redact_credentials(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let authority_end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    match rest[..authority_end].rfind('@') {
        Some(at) => format!("{scheme}://***{}", &rest[at..]),
        None => url.to_owned(),
    }
}

/// Configuration is serialised (e.g. logged); a source shows without its credentials.
impl serde::Serialize for SourceSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("SourceSpec", 3)?;
        st.serialize_field("name", &self.name)?;
        st.serialize_field("url", &self.display_url())?;
        st.serialize_field("mode", &self.mode)?;
        st.end()
    }
}

/// The checks `serve` makes of the sources before it starts (exit 2 on failure): names are
/// unique, the stall time is a positive number of seconds.
pub fn check_config(sources: &[SourceSpec], stall_s: f64) -> Result<(), String> {
    for (i, s) in sources.iter().enumerate() {
        if sources[..i].iter().any(|o| o.name == s.name) {
            return Err(format!("two sources are named '{}'", s.name));
        }
    }
    if !(0.05..1e6).contains(&stall_s) {
        return Err(format!(
            "--source-stall-s must be a number of seconds ≥ 0.05, got {stall_s}"
        ));
    }
    Ok(())
}

/// clap's value parser for `--source`.
pub fn parse_source(s: &str) -> Result<SourceSpec, String> {
    SourceSpec::parse(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_option() {
        let s = SourceSpec::parse(
            "rov=udp://0.0.0.0:5600,mode=enhance,fps=5,method=whitebalance,width=640",
        )
        .unwrap();
        assert_eq!(s.name, "rov");
        assert_eq!(s.input.url, "udp://0.0.0.0:5600");
        assert_eq!(s.mode, SourceMode::Enhance);
        assert_eq!(s.fps, Some(5.0));
        assert_eq!(s.method, Some(Method::Whitebalance));
        assert_eq!(s.input.width, Some(640));
        let d = SourceSpec::parse("cam=/dev/video0").unwrap();
        assert_eq!(
            (d.mode, d.fps, d.method, d.model),
            (SourceMode::Depth, None, None, None)
        );
        let f = SourceSpec::parse("rec=dive.mp4,loop=true,model=udepth").unwrap();
        assert!(f.input.looped);
        assert_eq!(f.model.as_deref(), Some("udepth"));
    }

    #[test]
    fn a_url_may_hold_commas() {
        let s = SourceSpec::parse("a=rtsp://cam/live?x=1,2,mode=depth").unwrap();
        assert_eq!(s.input.url, "rtsp://cam/live?x=1,2");
    }

    #[test]
    fn refuses_bad_values_clearly() {
        for (spec, want) in [
            ("nourl", "NAME=URL"),
            ("=udp://x:1", "source name"),
            ("a b=udp://x:1", "source name"),
            ("a=", "URL is empty"),
            ("a=udp://x:1,mode=fast", "depth or enhance"),
            ("a=udp://x:1,fps=0", "(0, 1000]"),
            ("a=udp://x:1,fps=x", "not a number"),
            ("a=udp://x:1,method=seathru", "range"),
            ("a=udp://x:1,method=bogus", "bogus"),
            ("a=udp://x:1,mode=enhance,model=m", "mode=depth"),
            ("a=udp://x:1,loop=true", "for files"),
            ("a=udp://x:1,width=3", "16 to 16384"),
            ("a=udp://x:1,mode=depth,extra", "not an option"),
        ] {
            let e = SourceSpec::parse(spec).unwrap_err();
            assert!(e.contains(want), "{spec}: {e}");
        }
    }

    #[test]
    fn credentials_stay_out_of_reports() {
        assert_eq!(
            redact_credentials("rtsp://admin:secret@10.0.0.5:554/live"),
            "rtsp://***@10.0.0.5:554/live"
        );
        assert_eq!(
            redact_credentials("udp://0.0.0.0:5600"),
            "udp://0.0.0.0:5600"
        );
        assert_eq!(redact_credentials("/dev/video0"), "/dev/video0");
        let s = SourceSpec::parse("c=rtsp://u:p@cam/s").unwrap();
        let json = serde_json::to_string(&s).unwrap();
        assert!(!json.contains("u:p"), "{json}");
    }
}
