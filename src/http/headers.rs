//! The response headers of `/depth` and `/enhance` as one typed definition: the handlers
//! write them with [`DepthHeaders::write`], the client ([`crate::client`]) reads them back
//! with [`DepthHeaders::read`], and both serialise them as JSON (a client's `--sidecar`, a
//! stream's per-frame message) under the same names.

use axum::http::{HeaderMap, HeaderValue};
use serde::{Deserialize, Serialize};

use crate::codec::DepthFormat;
use crate::depth::Convention;
use crate::pipeline::DepthInfo;

pub const X_MODEL: &str = "x-model";
pub const X_DEPTH_CONVENTION: &str = "x-depth-convention";
pub const X_DEPTH_MIN: &str = "x-depth-min";
pub const X_DEPTH_MAX: &str = "x-depth-max";
pub const X_DEPTH_SCALE: &str = "x-depth-scale";
pub const X_DEPTH_WIDTH: &str = "x-depth-width";
pub const X_DEPTH_HEIGHT: &str = "x-depth-height";
pub const X_ENHANCE_METHOD: &str = "x-enhance-method";
pub const SERVER_TIMING: &str = "server-timing";

/// What a depth response says about its map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthHeaders {
    /// `X-Model`.
    pub model: String,
    /// `X-Depth-Convention`.
    pub convention: Convention,
    /// `X-Depth-Min`, `X-Depth-Max`: the map's finite range.
    pub min: f32,
    pub max: f32,
    /// `X-Depth-Scale` (png16 only): the value that maps to 65535.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    /// `X-Depth-Width`, `X-Depth-Height`.
    pub width: u32,
    pub height: u32,
}

fn num(v: f32) -> HeaderValue {
    HeaderValue::from_str(&v.to_string()).unwrap_or_else(|_| HeaderValue::from_static("NaN"))
}

impl DepthHeaders {
    /// The headers of a map encoded as `format`.
    pub fn of(info: &DepthInfo, format: DepthFormat) -> DepthHeaders {
        DepthHeaders {
            model: info.model.clone(),
            convention: info.convention,
            min: info.min,
            max: info.max,
            scale: (format == DepthFormat::Png16).then_some(info.range_max),
            width: info.width,
            height: info.height,
        }
    }

    pub fn write(&self, h: &mut HeaderMap) {
        h.insert(
            X_MODEL,
            HeaderValue::from_str(&self.model)
                .unwrap_or_else(|_| HeaderValue::from_static("unknown")),
        );
        h.insert(
            X_DEPTH_CONVENTION,
            HeaderValue::from_static(self.convention.name()),
        );
        h.insert(X_DEPTH_MIN, num(self.min));
        h.insert(X_DEPTH_MAX, num(self.max));
        if let Some(s) = self.scale {
            h.insert(X_DEPTH_SCALE, num(s));
        }
        h.insert(X_DEPTH_WIDTH, HeaderValue::from(self.width));
        h.insert(X_DEPTH_HEIGHT, HeaderValue::from(self.height));
    }

    /// Parse a response's headers; the error names the missing or malformed header.
    pub fn read(h: &HeaderMap) -> Result<DepthHeaders, String> {
        fn text<'a>(h: &'a HeaderMap, name: &str) -> Result<&'a str, String> {
            h.get(name)
                .ok_or_else(|| format!("the response has no {name} header"))?
                .to_str()
                .map_err(|_| format!("the {name} header is not text"))
        }
        fn parse<T: std::str::FromStr>(h: &HeaderMap, name: &str) -> Result<T, String> {
            let v = text(h, name)?;
            v.trim()
                .parse()
                .map_err(|_| format!("the {name} header is malformed: {v:?}"))
        }
        let convention = match text(h, X_DEPTH_CONVENTION)? {
            "inverse-relative" => Convention::InverseRelative,
            "metric" => Convention::Metric,
            other => return Err(format!("unknown {X_DEPTH_CONVENTION} {other:?}")),
        };
        Ok(DepthHeaders {
            model: text(h, X_MODEL)?.to_owned(),
            convention,
            min: parse(h, X_DEPTH_MIN)?,
            max: parse(h, X_DEPTH_MAX)?,
            scale: match h.get(X_DEPTH_SCALE) {
                Some(_) => Some(parse(h, X_DEPTH_SCALE)?),
                None => None,
            },
            width: parse(h, X_DEPTH_WIDTH)?,
            height: parse(h, X_DEPTH_HEIGHT)?,
        })
    }
}

/// The `Server-Timing` writer lives with `/enhance`, the first endpoint that sent it.
pub use super::enhance::server_timing;

/// The stages of a `Server-Timing` value, as (name, milliseconds); entries without a `dur`
/// are left out.
pub fn parse_server_timing(value: &str) -> Vec<(String, f64)> {
    value
        .split(',')
        .filter_map(|entry| {
            let mut it = entry.split(';').map(str::trim);
            let name = it.next().filter(|n| !n.is_empty())?;
            let dur = it.find_map(|p| p.strip_prefix("dur="))?.parse().ok()?;
            Some((name.to_owned(), dur))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_headers_round_trip_through_a_header_map() {
        let d = DepthHeaders {
            model: "prior".into(),
            convention: Convention::InverseRelative,
            min: 0.125,
            max: 0.75,
            scale: Some(1.0),
            width: 64,
            height: 48,
        };
        let mut h = HeaderMap::new();
        d.write(&mut h);
        assert_eq!(h[X_DEPTH_SCALE], "1");
        assert_eq!(DepthHeaders::read(&h).unwrap(), d);
        h.remove(X_DEPTH_SCALE);
        assert_eq!(DepthHeaders::read(&h).unwrap().scale, None);
        h.remove(X_MODEL);
        assert!(DepthHeaders::read(&h).unwrap_err().contains("x-model"));
    }

    #[test]
    fn server_timing_parses_what_the_server_writes() {
        let t = crate::pipeline::Timings {
            decode: std::time::Duration::from_micros(1500),
            ..Default::default()
        };
        let parsed = parse_server_timing(server_timing(&t).to_str().unwrap());
        assert_eq!(parsed.len(), 7);
        assert_eq!(parsed[0], ("decode".to_owned(), 1.5));
        assert_eq!(
            parse_server_timing("a;desc=x, b;dur=2"),
            [("b".into(), 2.0)]
        );
    }
}
