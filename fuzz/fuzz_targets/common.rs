//! For targets whose parser reads a file: the input written to one temp file per process, with the extension the
//! parser dispatches on.

use std::path::PathBuf;

pub fn with_file(data: &[u8], ext: &str, f: impl FnOnce(&std::path::Path)) {
    let p: PathBuf =
        std::env::temp_dir().join(format!("tg-gpu-fuzz-{}.{ext}", std::process::id()));
    if std::fs::write(&p, data).is_ok() {
        f(&p);
    }
    let _ = std::fs::remove_file(&p);
}
