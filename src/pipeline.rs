//! The operations the CLI and the server share: decode → enhance → depth → refine → encode.
