//! Atomic file writes: a temporary name beside the target, then a rename, so that no reader (a
//! resumed run, a merge, a user's script) ever sees a half-written file under the final name.

use std::path::{Path, PathBuf};

/// A file that could not be written, with its path and cause.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// Write `text` to `path` atomically (temporary file, then rename), making its folder.
pub fn write_atomic(path: &Path, text: &[u8]) -> Result<(), WriteError> {
    let io = |e: std::io::Error| WriteError {
        path: path.to_path_buf(),
        source: e,
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|s| s.to_str()).unwrap_or("")
    ));
    // never a half-written file under the final name; the temporary file goes on any error
    let r = std::fs::write(&tmp, text).and_then(|_| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r.map_err(io)
}
