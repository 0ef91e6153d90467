//! Request bodies: an image as the raw body (with an image `Content-Type`) or as the
//! multipart field `image`; named multipart parts for `/evaluate`; content negotiation; the
//! query-string helpers shared by the handlers.

use std::collections::BTreeMap;

use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{HeaderMap, header};
use bytes::Bytes;

use super::problem::ApiError;

/// Raw-body media types accepted as an image. The format itself is sniffed from the bytes;
/// `application/octet-stream` is accepted for clients that cannot label their upload, and
/// `application/x-www-form-urlencoded` because it is what `curl --data-binary @frame.jpg`
/// sends unless told otherwise. A body with no `Content-Type` at all is sniffed the same way.
/// Bytes that are not a supported image are a 415 from the decoder either way.
pub const IMAGE_TYPES: &[&str] = &[
    "image/png",
    "image/jpeg",
    "image/tiff",
    "image/webp",
    "application/octet-stream",
    "application/x-www-form-urlencoded",
];

/// The media type of a `Content-Type` header, lower-cased, without parameters.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let v = headers.get(header::CONTENT_TYPE)?.to_str().ok()?;
    Some(
        v.split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase(),
    )
}

fn unsupported_type(got: &str) -> ApiError {
    ApiError::unsupported_media(format!(
        "Content-Type '{got}' is not accepted: send the image as the raw body with Content-Type image/png, image/jpeg, image/tiff or image/webp, \
         or as multipart/form-data with a field named 'image'"
    ))
}

/// An axum multipart/body rejection as a problem with the rejection's own status (400 for a
/// malformed body, 413 over the body limit).
fn rejection(status: axum::http::StatusCode, text: String) -> ApiError {
    ApiError::from(super::problem::Problem::new(
        status,
        super::problem::code_for_status(status),
        text,
    ))
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    rejection(
        e.status(),
        format!("malformed multipart body: {}", e.body_text()),
    )
}

/// Read every part of a multipart body whose name is in `allowed`; another name, a repeated
/// name or a part without a name is a 400 (so a misspelt field is caught, not ignored).
pub async fn multipart_parts(
    req: Request,
    allowed: &[&str],
) -> Result<BTreeMap<String, Bytes>, ApiError> {
    let mut mp = Multipart::from_request(req, &())
        .await
        .map_err(|e| rejection(e.status(), e.body_text()))?;
    let mut parts = BTreeMap::new();
    while let Some(field) = mp.next_field().await.map_err(multipart_error)? {
        let Some(name) = field.name().map(str::to_owned) else {
            return Err(ApiError::bad_parameter("a multipart part has no name"));
        };
        if !allowed.contains(&name.as_str()) {
            return Err(ApiError::bad_parameter(format!(
                "unexpected multipart field '{name}' (expected: {})",
                allowed.join(", ")
            )));
        }
        let data = field.bytes().await.map_err(multipart_error)?;
        if parts.insert(name.clone(), data).is_some() {
            return Err(ApiError::bad_parameter(format!(
                "multipart field '{name}' appears more than once"
            )));
        }
    }
    Ok(parts)
}

/// The uploaded image of `/enhance` and `/depth`.
pub struct ImageUpload(pub Bytes);

impl<S: Send + Sync> FromRequest<S> for ImageUpload {
    type Rejection = ApiError;

    async fn from_request(req: Request, _state: &S) -> Result<Self, Self::Rejection> {
        let media = media_type(req.headers());
        match media.as_deref() {
            Some("multipart/form-data") => {
                let mut parts = multipart_parts(req, &["image"]).await?;
                parts.remove("image").map(ImageUpload).ok_or_else(|| {
                    ApiError::bad_parameter("the multipart body has no field named 'image'")
                })
            }
            None => raw_body(req).await,
            Some(t) if IMAGE_TYPES.contains(&t) => raw_body(req).await,
            Some(other) => Err(unsupported_type(other)),
        }
    }
}

/// The whole body as the image (its format is sniffed when it is decoded).
async fn raw_body(req: Request) -> Result<ImageUpload, ApiError> {
    let bytes = Bytes::from_request(req, &())
        .await
        .map_err(|e| rejection(e.status(), e.body_text()))?;
    Ok(ImageUpload(bytes))
}

/// Requirements for `/evaluate`'s body: multipart only.
pub fn require_multipart(headers: &HeaderMap) -> Result<(), ApiError> {
    match media_type(headers).as_deref() {
        Some("multipart/form-data") => Ok(()),
        other => Err(ApiError::unsupported_media(format!(
            "{}: /evaluate takes multipart/form-data with 'ground_truth' and 'prediction' or 'image' (optional 'mask')",
            match other {
                Some(t) => format!("Content-Type '{t}' is not accepted"),
                None => "the request has no Content-Type".to_owned(),
            }
        ))),
    }
}

/// One entry of an `Accept` header.
struct Range {
    ty: String,
    q: f32,
}

fn parse_accept(headers: &HeaderMap) -> Vec<Range> {
    let Some(v) = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()) else {
        return Vec::new();
    };
    v.split(',')
        .filter_map(|item| {
            let mut it = item.split(';');
            let ty = it.next()?.trim().to_ascii_lowercase();
            if ty.is_empty() {
                return None;
            }
            let q = it
                .filter_map(|p| {
                    p.trim()
                        .strip_prefix("q=")
                        .and_then(|q| q.trim().parse::<f32>().ok())
                })
                .next()
                .unwrap_or(1.0);
            Some(Range { ty, q })
        })
        .collect()
}

/// Content negotiation over `offers` (media type, value), first offer = the default.
/// An explicit `format` parameter is handled by the caller before this. With no `Accept`, or
/// one that matches nothing we produce, the default is used: answering with the service's
/// documented default beats a 406 for robots with sloppy headers.
pub fn negotiate<T: Copy>(headers: &HeaderMap, offers: &[(&str, T)]) -> T {
    let ranges = parse_accept(headers);
    let mut best: Option<(f32, usize, T)> = None;
    for (i, (ty, value)) in offers.iter().enumerate() {
        let (major, _) = ty.split_once('/').unwrap_or((ty, ""));
        // Specific ranges beat wildcards; among equals, the earlier offer wins.
        let q = ranges
            .iter()
            .filter_map(|r| {
                if r.ty == *ty {
                    Some((3, r.q))
                } else if r.ty == format!("{major}/*") {
                    Some((2, r.q))
                } else if r.ty == "*/*" {
                    Some((1, r.q))
                } else {
                    None
                }
            })
            .max_by_key(|(spec, _)| *spec)
            .map(|(_, q)| q);
        if let Some(q) = q
            && q > 0.0
            && best.is_none_or(|(bq, _, _)| q > bq)
        {
            best = Some((q, i, *value));
        }
    }
    best.map(|(_, _, v)| v).unwrap_or(offers[0].1)
}

/// Parse an optional query value with the type's own `FromStr` (its error text is the
/// problem's detail).
pub fn parse_opt<T, E>(value: Option<&str>) -> Result<Option<T>, ApiError>
where
    T: std::str::FromStr<Err = E>,
    E: Into<crate::error::Error>,
{
    value
        .map(|v| v.parse::<T>().map_err(|e| ApiError::from(e.into())))
        .transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn accept(v: &'static str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::ACCEPT, HeaderValue::from_static(v));
        h
    }

    #[test]
    fn negotiation_prefers_quality_then_specificity_then_default() {
        let offers = [("image/png", 1), ("image/jpeg", 2)];
        assert_eq!(negotiate(&HeaderMap::new(), &offers), 1);
        assert_eq!(negotiate(&accept("image/jpeg"), &offers), 2);
        assert_eq!(
            negotiate(&accept("image/png;q=0.5, image/jpeg"), &offers),
            2
        );
        assert_eq!(negotiate(&accept("image/*"), &offers), 1);
        assert_eq!(
            negotiate(&accept("image/*;q=0.1, image/jpeg;q=0.9"), &offers),
            2
        );
        assert_eq!(negotiate(&accept("text/html"), &offers), 1);
        assert_eq!(negotiate(&accept("image/jpeg;q=0, */*"), &offers), 1);
    }
}
