//! The one error type of tg-gpu. Every failure a user can cause (bad file, bad shape, missing tensor,
//! no adapter) becomes a variant that names the thing and what was expected; nothing panics.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No usable adapter (or none of the requested kind).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// `request_device` failed or the device was lost.
    #[error("device: {0}")]
    Device(String),
    /// A wgpu validation / out-of-memory error caught in an error scope, or a shader that failed to build.
    #[error("kernel `{kernel}`: {msg}")]
    Kernel { kernel: String, msg: String },
    /// An op was given shapes it cannot take.
    #[error("{op}: {msg}")]
    Shape { op: String, msg: String },
    /// A weight file is missing a tensor, or a tensor has the wrong shape or dtype.
    #[error("weights {file}: tensor `{name}`: {msg}")]
    Weight {
        file: String,
        name: String,
        msg: String,
    },
    /// A file that could not be read or parsed.
    #[error("{}: {msg}", path.display())]
    File { path: PathBuf, msg: String },
    /// Bad user input that is not a file (NaN coordinates, empty cloud, bad option).
    #[error("invalid input: {0}")]
    Input(String),
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn file(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::File {
            path: path.into(),
            msg: msg.into(),
        }
    }
    pub fn shape(op: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Shape {
            op: op.into(),
            msg: msg.into(),
        }
    }
    pub fn kernel(kernel: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Kernel {
            kernel: kernel.into(),
            msg: msg.into(),
        }
    }
    pub fn input(msg: impl Into<String>) -> Self {
        Error::Input(msg.into())
    }
}
