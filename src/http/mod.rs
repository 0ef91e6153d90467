//! The HTTP layer (SPEC §4): a thin axum router over [`crate::pipeline`].
