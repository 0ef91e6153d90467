//! Bearer-token authentication from `--api-keys-file` (SPEC §5): every route but `/healthz`,
//! `/readyz` and the console page needs `Authorization: Bearer <token>` when keys are
//! configured. `/stream` also takes the token as the `access_token` query parameter, because
//! browsers cannot set headers on a WebSocket.
//!
//! Tokens are compared in constant time (`subtle`) against every configured key, without
//! stopping at the first match, so timing reveals neither which key nor how much of it matched.

use std::path::Path;

use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;

use super::problem::Problem;
use super::state::AppState;
use crate::ErrorKind;

/// Paths that stay open with keys configured (probes must not need secrets).
/// The console (`/` and its assets) holds no data: it asks for the key and sends it itself.
pub const OPEN_PATHS: &[&str] = &[
    "/healthz",
    "/readyz",
    "/",
    super::console::SCRIPT_PATH,
    super::console::STYLE_PATH,
];

/// The path whose token may come in the query (WebSocket handshakes from browsers).
pub const QUERY_TOKEN_PATH: &str = "/stream";

/// The accepted tokens.
#[derive(Clone)]
pub struct ApiKeys {
    keys: Vec<Vec<u8>>,
}

impl std::fmt::Debug for ApiKeys {
    // Never print secrets, not even in debug logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.keys.len())
    }
}

impl ApiKeys {
    /// One token per line; blank lines and lines starting with `#` are ignored; surrounding
    /// whitespace is trimmed. A file with no token is an error: failing closed beats a server
    /// that silently accepts nobody (or everybody).
    pub fn parse(text: &str) -> anyhow::Result<ApiKeys> {
        let keys: Vec<Vec<u8>> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|l| l.as_bytes().to_vec())
            .collect();
        if keys.is_empty() {
            anyhow::bail!(
                "the API keys file contains no key (one token per line, '#' starts a comment)"
            );
        }
        if let Some(bad) = keys.iter().find(|k| {
            k.iter()
                .any(|b| b.is_ascii_whitespace() || !b.is_ascii_graphic())
        }) {
            anyhow::bail!(
                "an API key contains whitespace or a non-printable character ({} bytes long)",
                bad.len()
            );
        }
        Ok(ApiKeys { keys })
    }

    pub fn load(path: &Path) -> anyhow::Result<ApiKeys> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            anyhow::anyhow!("cannot read the API keys file {}: {e}", path.display())
        })?;
        ApiKeys::parse(&text)
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Constant-time membership test.
    pub fn accepts(&self, token: &[u8]) -> bool {
        let mut found = subtle::Choice::from(0u8);
        for key in &self.keys {
            found |= key.as_slice().ct_eq(token);
        }
        found.into()
    }
}

/// The token of an `Authorization: Bearer <token>` header (scheme case-insensitive).
fn bearer_token(req: &Request) -> Option<&[u8]> {
    let value = req.headers().get(header::AUTHORIZATION)?.as_bytes();
    let (scheme, rest) = value.split_at(value.iter().position(|&b| b == b' ')?);
    if !scheme.eq_ignore_ascii_case(b"bearer") {
        return None;
    }
    let token = rest.trim_ascii();
    (!token.is_empty()).then_some(token)
}

/// WebSocket handshakes, whose browser clients cannot send headers: `/stream` and
/// `/sources/{name}/watch`.
fn takes_query_token(path: &str) -> bool {
    path == QUERY_TOKEN_PATH
        || path
            .strip_prefix("/sources/")
            .and_then(|p| p.strip_suffix("/watch"))
            .is_some_and(|name| !name.is_empty() && !name.contains('/'))
}

/// The `access_token` query parameter of a WebSocket handshake, percent-decoded.
fn query_token(req: &Request) -> Option<Vec<u8>> {
    #[derive(serde::Deserialize)]
    struct TokenQuery {
        access_token: Option<String>,
    }
    if !takes_query_token(req.uri().path()) {
        return None;
    }
    let q = axum::extract::Query::<TokenQuery>::try_from_uri(req.uri()).ok()?;
    q.0.access_token
        .filter(|t| !t.is_empty())
        .map(String::into_bytes)
}

/// Middleware: 401 problem + `WWW-Authenticate: Bearer` unless the token is accepted.
pub async fn require_key(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let Some(keys) = state.api_keys() else {
        return next.run(req).await;
    };
    if OPEN_PATHS.contains(&req.uri().path()) {
        return next.run(req).await;
    }
    let token = bearer_token(&req)
        .map(<[u8]>::to_vec)
        .or_else(|| query_token(&req));
    match token {
        Some(token) if keys.accepts(&token) => next.run(req).await,
        Some(_) => {
            let mut res = Problem::from_kind(
                ErrorKind::Unauthorized,
                "the bearer token is not a valid API key",
            )
            .into_response();
            res.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static(
                    "Bearer realm=\"aquadepth\", error=\"invalid_token\"",
                ),
            );
            res
        }
        None => Problem::from_kind(
            ErrorKind::Unauthorized,
            "an API key is required: send 'Authorization: Bearer <token>'",
        )
        .into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_comments_blanks_and_whitespace() {
        let keys = ApiKeys::parse("# ops\n  alpha  \n\nbeta\n#gamma\n").unwrap();
        assert_eq!(keys.len(), 2);
        assert!(keys.accepts(b"alpha"));
        assert!(keys.accepts(b"beta"));
        assert!(!keys.accepts(b"gamma"));
        assert!(!keys.accepts(b"alph"));
        assert!(!keys.accepts(b"alphaa"));
        assert!(!keys.accepts(b""));
    }

    #[test]
    fn empty_file_is_an_error() {
        assert!(ApiKeys::parse("# nothing\n\n").is_err());
        assert!(ApiKeys::parse("two words\n").is_err());
    }

    #[test]
    fn debug_hides_keys() {
        let keys = ApiKeys::parse("s3cret\n").unwrap();
        assert!(!format!("{keys:?}").contains("s3cret"));
    }
}
