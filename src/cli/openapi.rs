//! `aquadepth openapi [-o FILE]`: print (or write) the OpenAPI document the server serves at
//! `/openapi.json`. `cargo run -- openapi -o openapi/openapi.json` regenerates the committed copy.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct OpenapiArgs {
    /// Write the document to this file instead of standard output.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

pub fn run(args: OpenapiArgs) -> anyhow::Result<()> {
    let doc = crate::http::openapi::document_json();
    match args.output {
        Some(path) => std::fs::write(&path, doc).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display())),
        None => {
            use std::io::Write;
            std::io::stdout().write_all(doc.as_bytes())?;
            Ok(())
        }
    }
}
