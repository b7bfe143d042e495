//! The one way tg-gpu opens an input file.
//!
//! `open_input(path, what)` resolves symlinks, refuses anything that is not a regular file (a FIFO, directory,
//! character or block device, socket) with an error that says what it is, and on unix opens with `O_NONBLOCK` so
//! that a FIFO swapped in between the check and the open can never block (the opened file is checked again with
//! `fstat`). `InputFile::read_bounded(max)` then reads the whole file only when it is at most `max` bytes (the
//! format's cap, or the size its own header declares), reserving the buffer with `try_reserve` so a file too large
//! for the memory left is an error naming it, never an abort. Every input the crate reads goes through here: images,
//! masks, depth images, `.npy` / `.npz`, PLY, safetensors (mapped from the opened file) and checkpoints.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// An opened regular input file.
pub struct InputFile {
    path: PathBuf,
    what: String,
    file: File,
    len: u64,
}

/// What a file that is not a regular one is, in words ("a FIFO (named pipe)", "a directory", ...): the one
/// description inputs and outputs both give.
pub fn file_kind(ft: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Open `path` for reading as the input `what` (e.g. "weights", "depth image"): only a regular file (symlinks are
/// followed) is accepted, and opening never blocks.
pub fn open_input(path: &Path, what: &str) -> Result<InputFile> {
    let refuse = |ft: &std::fs::FileType| {
        let via = match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_symlink() => match std::fs::canonicalize(path) {
                Ok(t) => format!(" (a symlink to `{}`)", t.display()),
                Err(_) => " (through a symlink)".to_string(),
            },
            _ => String::new(),
        };
        Error::file(
            path,
            format!("the {what} is {}{via}, not a regular file", file_kind(ft)),
        )
    };
    let md = std::fs::metadata(path).map_err(|e| {
        Error::file(
            path,
            match e.kind() {
                std::io::ErrorKind::NotFound => format!("cannot read {what}: it does not exist"),
                _ => format!("cannot read {what}: {e}"),
            },
        )
    })?;
    if !md.is_file() {
        return Err(refuse(&md.file_type()));
    }
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.custom_flags(libc::O_NONBLOCK);
    }
    let file = opts
        .open(path)
        .map_err(|e| Error::file(path, format!("cannot open the {what}: {e}")))?;
    // The path may have been swapped between the check and the open: check what was actually opened.
    let md = file
        .metadata()
        .map_err(|e| Error::file(path, format!("cannot inspect the {what}: {e}")))?;
    if !md.is_file() {
        return Err(refuse(&md.file_type()));
    }
    #[cfg(unix)]
    {
        use std::os::unix::io::AsRawFd;
        // A regular file ignores O_NONBLOCK; clear it anyway so later reads are plain blocking reads.
        let fd = file.as_raw_fd();
        // SAFETY: fcntl on a file descriptor this function owns, with integer arguments only.
        unsafe {
            let fl = libc::fcntl(fd, libc::F_GETFL);
            if fl >= 0 {
                libc::fcntl(fd, libc::F_SETFL, fl & !libc::O_NONBLOCK);
            }
        }
    }
    Ok(InputFile {
        path: path.to_path_buf(),
        what: what.to_string(),
        file,
        len: md.len(),
    })
}

/// A buffer of `n` bytes' capacity, or an error naming `path` and the size when the memory is not there.
pub fn try_buffer<T>(n: usize, path: &Path, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| {
        Error::file(
            path,
            format!(
                "out of memory: the {what} needs {} bytes",
                n.saturating_mul(std::mem::size_of::<T>())
            ),
        )
    })?;
    Ok(v)
}

/// Check that `bytes` more can be allocated now (reserved fallibly and freed at once): the peak memory of a job
/// checked before the job, so a scene or image too large for the memory left (`ulimit -v`, a small machine) is an
/// error naming `path` and the size instead of an abort at whichever allocation happens to fail.
pub fn check_budget(bytes: usize, path: &Path, what: &str) -> Result<()> {
    let mut v: Vec<u8> = Vec::new();
    v.try_reserve_exact(bytes).map_err(|_| {
        Error::file(
            path,
            format!("out of memory: the {what} needs about {bytes} bytes, more than is available"),
        )
    })
}

impl InputFile {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Size of the file in bytes (from `fstat`).
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The opened file (for memory-mapping).
    pub fn file(&self) -> &File {
        &self.file
    }

    /// An error about this input.
    pub fn err(&self, msg: impl Into<String>) -> Error {
        Error::file(&self.path, msg)
    }

    /// Refuse the file when it is larger than `max` bytes.
    pub fn check_size(&self, max: u64) -> Result<()> {
        if self.len > max {
            return Err(self.err(format!(
                "the {} is {} bytes, over the {max}-byte limit for it",
                self.what, self.len
            )));
        }
        Ok(())
    }

    /// Up to `n` bytes from the start (a header to check before the whole file is read).
    pub fn read_head(&mut self, n: usize) -> Result<Vec<u8>> {
        use std::io::{Seek, SeekFrom};
        let mut v = Vec::new();
        self.file
            .seek(SeekFrom::Start(0))
            .and_then(|_| (&mut self.file).take(n as u64).read_to_end(&mut v))
            .map_err(|e| Error::file(&self.path, format!("cannot read the {}: {e}", self.what)))?;
        self.file
            .seek(SeekFrom::Start(0))
            .map_err(|e| Error::file(&self.path, format!("cannot read the {}: {e}", self.what)))?;
        Ok(v)
    }

    /// The opened file, for a reader that takes ownership (a zip archive).
    pub fn into_file(self) -> File {
        self.file
    }

    /// The first `n` bytes (the caller has checked `n` against the file's length and its cap).
    pub fn read_bounded_prefix(mut self, n: u64) -> Result<Vec<u8>> {
        let mut v: Vec<u8> = try_buffer(n as usize, &self.path, &self.what)?;
        (&mut self.file)
            .take(n)
            .read_to_end(&mut v)
            .map_err(|e| Error::file(&self.path, format!("cannot read the {}: {e}", self.what)))?;
        if (v.len() as u64) < n {
            return Err(self.err(format!("truncated: {} bytes read, {n} expected", v.len())));
        }
        Ok(v)
    }

    /// The whole file, when it is at most `max` bytes; the buffer is reserved fallibly and the read stops at `max`
    /// even if the file grows while it is read.
    pub fn read_bounded(mut self, max: u64) -> Result<Vec<u8>> {
        self.check_size(max)?;
        let mut v: Vec<u8> = try_buffer(self.len as usize, &self.path, &self.what)?;
        (&mut self.file)
            .take(max.saturating_add(1))
            .read_to_end(&mut v)
            .map_err(|e| Error::file(&self.path, format!("cannot read the {}: {e}", self.what)))?;
        if v.len() as u64 > max {
            return Err(self.err(format!(
                "the {} grew past the {max}-byte limit for it while being read",
                self.what
            )));
        }
        Ok(v)
    }
}

/// Read a whole input file of at most `max` bytes (`open_input` + `read_bounded`).
pub fn read_input(path: &Path, what: &str, max: u64) -> Result<Vec<u8>> {
    open_input(path, what)?.read_bounded(max)
}

/// Inflate one zip member, never past the size its own header declares nor past `max`: a member that inflates to
/// more than it declared (a zip bomb, a forged header) is an error naming the archive and the member.
pub fn read_zip_member<R: Read>(
    mut entry: zip::read::ZipFile<'_, R>,
    archive: &Path,
    name: &str,
    max: u64,
) -> Result<Vec<u8>> {
    let declared = entry.size();
    if declared > max {
        return Err(Error::file(
            archive,
            format!(
                "zip member `{name}` declares {declared} bytes, over the {max}-byte limit for it"
            ),
        ));
    }
    let mut v: Vec<u8> = try_buffer(declared as usize, archive, &format!("zip member `{name}`"))?;
    (&mut entry)
        .take(declared.saturating_add(1))
        .read_to_end(&mut v)
        .map_err(|e| {
            Error::file(
                archive,
                format!("zip member `{name}` is unreadable or truncated: {e}"),
            )
        })?;
    if v.len() as u64 > declared {
        return Err(Error::file(
            archive,
            format!("zip member `{name}` inflates past the {declared} bytes it declares"),
        ));
    }
    if (v.len() as u64) < declared {
        return Err(Error::file(
            archive,
            format!(
                "zip member `{name}` is truncated: {} of {declared} bytes",
                v.len()
            ),
        ));
    }
    Ok(v)
}

/// Caps on whole-file reads, per format (the format's own header bounds the read further where it has one).
pub mod caps {
    /// Compressed image files (PNG / JPEG / WebP: colour images, masks, depth PNGs).
    pub const IMAGE: u64 = 256 << 20;
    /// `.npy` arrays (clouds, masks, depth arrays).
    pub const NPY: u64 = 1 << 30;
    /// A 4×4 camera pose `.npy`.
    pub const POSE: u64 = 4 << 10;
    /// PLY files (clouds, Gaussian scenes).
    pub const PLY: u64 = 2 << 30;
    /// PyTorch checkpoints.
    pub const CHECKPOINT: u64 = 8 << 30;
    /// Inflated size of one zip member that is not a tensor storage (`data.pkl`, `version`, a `.npz` member).
    pub const ZIP_MEMBER: u64 = 1 << 30;
}
