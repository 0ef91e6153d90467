//! The error vocabulary shared by every layer.
//!
//! Each module has its own `thiserror` error type; each of those says which [`ErrorKind`] it is,
//! and the HTTP layer maps kinds to status codes (SPEC §4) in one place (`http::problem`).

/// What went wrong, from the caller's point of view. One kind per HTTP status the service uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorKind {
    /// A parameter is out of range or malformed (400).
    BadParameter,
    /// Missing or invalid API key (401).
    Unauthorized,
    /// An unknown model or route (404).
    NotFound,
    /// The request body is larger than the configured limit (413).
    PayloadTooLarge,
    /// The bytes are not an image (or depth file) in a supported format (415).
    UnsupportedMedia,
    /// Decodable but unusable: over the pixel limit, mismatched sizes, no valid pixels (422).
    Unprocessable,
    /// A queue is full or the service is draining (503 + Retry-After).
    Overloaded,
    /// The request waited longer than the queue timeout (504).
    Timeout,
    /// A model is configured but could not be loaded (503).
    Unavailable,
    /// A genuine internal fault (500).
    Internal,
}

impl ErrorKind {
    /// The HTTP status code for this kind.
    pub fn status(self) -> u16 {
        match self {
            ErrorKind::BadParameter => 400,
            ErrorKind::Unauthorized => 401,
            ErrorKind::NotFound => 404,
            ErrorKind::PayloadTooLarge => 413,
            ErrorKind::UnsupportedMedia => 415,
            ErrorKind::Unprocessable => 422,
            ErrorKind::Overloaded | ErrorKind::Unavailable => 503,
            ErrorKind::Timeout => 504,
            ErrorKind::Internal => 500,
        }
    }
}

/// The error type of the shared operations in [`crate::pipeline`]: a kind plus a message
/// meant for the user (it becomes the problem+json `detail`).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{detail}")]
pub struct Error {
    pub kind: ErrorKind,
    pub detail: String,
}

impl Error {
    pub fn new(kind: ErrorKind, detail: impl Into<String>) -> Self {
        Error {
            kind,
            detail: detail.into(),
        }
    }
    pub fn bad_parameter(detail: impl Into<String>) -> Self {
        Error::new(ErrorKind::BadParameter, detail)
    }
    pub fn internal(detail: impl Into<String>) -> Self {
        Error::new(ErrorKind::Internal, detail)
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
