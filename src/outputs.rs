//! Writing outputs safely: the crate's one atomic file writer and the output plan every command checks before it
//! does any work.
//!
//! * `write_atomic(path, bytes)` = `stage` + `Staged::commit`. A temp file is created with `create_new` (O_EXCL: a
//!   symlink or file planted at its name is never followed or reused) under an unpredictable name in the target's
//!   directory, written, synced and renamed over the target. Only a regular file is ever replaced: a directory,
//!   FIFO, socket or device node is refused, and so is a read-only file. A symlink target is resolved and the file
//!   it points to is replaced (the link survives). Errors name the user's path, never the temp file; a temp is
//!   removed on every failure path (`Staged` removes it when dropped uncommitted).
//! * `OutputPlan`: the inputs and outputs of one command, checked before any work — each output's directory exists
//!   and is writable (probed with a real temp file), the target is replaceable (as above), no two outputs are the
//!   same file, and no output is an input (canonical paths, and device + inode so hard links and symlinks count).
//!   `put` stages each output as it is produced and `commit` renames only when every one was staged, so a failure
//!   leaves no new file (an uncommitted plan removes its temps when dropped). Every command plans and writes its
//!   outputs through it; `write_atomic` is for a single file outside a command (library writers, benches).

use std::collections::hash_map::RandomState;
use std::fs::{File, OpenOptions};
use std::hash::{BuildHasher, Hasher};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Symlink hops followed before giving up (the kernel's own limit is 40).
const MAX_LINKS: usize = 40;

/// The file a write to `path` must replace: `path` itself, or what its chain of symlinks points to. Refuses
/// anything that exists and is not a regular file, or is read-only.
pub fn resolve_target(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        let md = match std::fs::symlink_metadata(&p) {
            Ok(md) => md,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(p),
            Err(e) => return Err(Error::file(path, format!("cannot inspect the output: {e}"))),
        };
        let ft = md.file_type();
        if ft.is_symlink() {
            let to = std::fs::read_link(&p)
                .map_err(|e| Error::file(path, format!("cannot read the symlink: {e}")))?;
            p = match p.parent() {
                Some(d) if to.is_relative() => d.join(to),
                _ => to,
            };
            continue;
        }
        if !ft.is_file() {
            return Err(Error::file(
                path,
                format!(
                    "is {}, not a regular file: refusing to replace it",
                    crate::io::input::file_kind(&ft)
                ),
            ));
        }
        if md.permissions().readonly() {
            return Err(Error::file(
                path,
                "is read-only: refusing to replace it (remove it or make it writable)",
            ));
        }
        return Ok(p);
    }
    Err(Error::file(path, "too many levels of symbolic links"))
}

fn dir_of(p: &Path) -> &Path {
    p.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// A fresh temp file next to `target`: `create_new` under a name with 64 random bits (retried on a clash).
fn create_temp(target: &Path, user: &Path) -> Result<(PathBuf, File)> {
    let dir = dir_of(target);
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let mut last = None;
    for _ in 0..16 {
        // RandomState is keyed from the OS's random source per instance: unpredictable to another process.
        let mut h = RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0),
        );
        let tmp = dir.join(format!(".{name}.{:016x}.tmp", h.finish()));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => {
                let why = match e.kind() {
                    // The user's directory exists but the path leads elsewhere (`/dev/stdout` →
                    // `/proc/self/fd/pipe:[…]`): say where, not that the directory is missing.
                    std::io::ErrorKind::NotFound if dir_of(user).is_dir() => format!(
                        "leads to `{}`, where no file can be created: write to a regular file",
                        target.display()
                    ),
                    std::io::ErrorKind::NotFound => {
                        format!("the directory `{}` does not exist", dir_of(user).display())
                    }
                    std::io::ErrorKind::PermissionDenied => {
                        format!("the directory `{}` is not writable", dir_of(user).display())
                    }
                    _ => format!("cannot create a file in `{}`: {e}", dir.display()),
                };
                return Err(Error::file(user, why));
            }
        }
    }
    Err(Error::file(
        user,
        format!(
            "cannot create a temporary file: {}",
            last.map(|e| e.to_string()).unwrap_or_default()
        ),
    ))
}

/// Bytes written to a temp file beside their target, not yet visible under the target's name. Dropped without
/// `commit`, the temp is removed.
#[derive(Debug)]
struct Staged {
    user: PathBuf,
    target: PathBuf,
    tmp: Option<PathBuf>,
}

impl Staged {
    /// Rename the temp over the target.
    fn commit(mut self) -> Result<()> {
        let tmp = self.tmp.take().expect("staged temp present until commit");
        std::fs::rename(&tmp, &self.target).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::file(
                &self.user,
                format!("cannot move the new file into place: {e}"),
            )
        })
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if let Some(t) = self.tmp.take() {
            let _ = std::fs::remove_file(t);
        }
    }
}

/// Stage `bytes` for `path` (see the module doc); nothing is visible under `path` until `commit`.
fn stage(path: &Path, bytes: &[u8]) -> Result<Staged> {
    let target = resolve_target(path)?;
    let (tmp, mut f) = create_temp(&target, path)?;
    let staged = Staged {
        user: path.to_path_buf(),
        target: target.clone(),
        tmp: Some(tmp),
    };
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .map_err(|e| Error::file(path, format!("cannot write: {e}")))?;
    // Replacing a file keeps its permission bits.
    if let Ok(md) = std::fs::metadata(&target) {
        let _ = f.set_permissions(md.permissions());
    }
    Ok(staged)
}

/// Write `bytes` to `path` atomically: readers see the old file or the new one, never a partial one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    stage(path, bytes)?.commit()
}

/// (device, inode) of an existing file, following symlinks.
#[cfg(unix)]
fn file_id(p: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
}
#[cfg(not(unix))]
fn file_id(_p: &Path) -> Option<(u64, u64)> {
    None
}

/// An absolute, symlink-free spelling of a path whose parent exists (the file itself need not).
fn normalised(p: &Path) -> Option<PathBuf> {
    if let Ok(c) = std::fs::canonicalize(p) {
        return Some(c);
    }
    let dir = std::fs::canonicalize(dir_of(p)).ok()?;
    Some(dir.join(p.file_name()?))
}

/// A path as the checks compare it: (as given, canonical spelling, device + inode).
type FileKey = (PathBuf, Option<PathBuf>, Option<(u64, u64)>);

/// One planned output: the option naming it in errors, its path and, once produced, its staged contents.
#[derive(Debug)]
struct Planned {
    option: String,
    path: PathBuf,
    staged: Option<Staged>,
}

/// The inputs and outputs of one command and, once produced, the outputs' staged contents; see the module doc.
/// Every command goes through it: `input` / `output` name the files, `check` runs before any work, `put` stages
/// each output's bytes as they are produced (a temp file beside its target, nothing visible yet), and `commit`
/// renames them all into place. Dropped before `commit` (an error on the way), it removes every temp it staged.
#[derive(Default, Debug)]
pub struct OutputPlan {
    inputs: Vec<PathBuf>,
    outputs: Vec<Planned>,
}

impl OutputPlan {
    pub fn new() -> OutputPlan {
        OutputPlan::default()
    }

    /// A file the command reads (must never be written).
    pub fn input(&mut self, path: impl AsRef<Path>) -> &mut Self {
        self.inputs.push(path.as_ref().to_path_buf());
        self
    }

    /// A file the command writes; `option` names it in errors (`--out`, `--png`, `OUTPUT`).
    pub fn output(&mut self, option: &str, path: impl AsRef<Path>) -> &mut Self {
        self.outputs.push(Planned {
            option: option.to_string(),
            path: path.as_ref().to_path_buf(),
            staged: None,
        });
        self
    }

    /// The planned outputs' paths, in the order they were planned.
    pub fn outputs(&self) -> impl Iterator<Item = &Path> {
        self.outputs.iter().map(|o| o.path.as_path())
    }

    /// How many outputs are planned.
    pub fn len(&self) -> usize {
        self.outputs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.outputs.is_empty()
    }

    /// Every check that can be made before the work (see the module doc).
    pub fn check(&self) -> Result<()> {
        let inputs: Vec<FileKey> = self
            .inputs
            .iter()
            .map(|p| (p.clone(), std::fs::canonicalize(p).ok(), file_id(p)))
            .collect();
        let mut seen: Vec<FileKey> = Vec::new();
        for Planned {
            option: opt,
            path: p,
            ..
        } in &self.outputs
        {
            let named = |msg: String| Error::file(p, format!("{opt}: {msg}"));
            if p.as_os_str().is_empty() || p.file_name().is_none() {
                return Err(named("not a file name".into()));
            }
            let target = resolve_target(p).map_err(|e| named(strip_path(&e, p)))?;
            // The directory must exist and take a new file: probe with a real temp file.
            let (probe, f) = create_temp(&target, p).map_err(|e| named(strip_path(&e, p)))?;
            drop(f);
            let _ = std::fs::remove_file(probe);
            let canon = normalised(&target);
            let id = file_id(&target);
            for (ip, ic, iid) in &inputs {
                let same_path = canon.is_some() && canon == *ic;
                let same_file = id.is_some() && id == *iid;
                if same_path || same_file {
                    return Err(named(format!(
                        "is the same file as the input `{}`: refusing to overwrite an input",
                        ip.display()
                    )));
                }
            }
            for (sp, sc, sid) in &seen {
                if (canon.is_some() && canon == *sc) || (id.is_some() && id == *sid) {
                    return Err(named(format!(
                        "is the same file as another output `{}`",
                        sp.display()
                    )));
                }
            }
            seen.push((p.clone(), canon, id));
        }
        Ok(())
    }

    /// The contents of a planned output, staged now (a synced temp beside its target; see `stage`). Putting the
    /// same output again replaces what was staged.
    pub fn put(&mut self, path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
        let slot = self
            .outputs
            .iter_mut()
            .find(|o| o.path == path)
            .ok_or_else(|| Error::file(path, "internal: output was not planned"))?;
        slot.staged = Some(stage(path, bytes.as_ref())?);
        Ok(())
    }

    /// Rename every staged output into place, all or nothing as far as staging goes: every output must have been
    /// put (each staged successfully) before the first rename. Returns the paths, in the order planned.
    pub fn commit(self) -> Result<Vec<PathBuf>> {
        let mut staged = Vec::with_capacity(self.outputs.len());
        for o in self.outputs {
            match o.staged {
                Some(s) => staged.push(s),
                None => {
                    return Err(Error::file(
                        &o.path,
                        "internal: output was planned but not produced",
                    ))
                }
            }
        }
        let paths = staged.iter().map(|s| s.user.clone()).collect();
        for s in staged {
            s.commit()?;
        }
        Ok(paths)
    }
}

/// The message of a file error about `p` without its leading path (to prefix the option name instead).
fn strip_path(e: &Error, p: &Path) -> String {
    let s = e.to_string();
    let d = p.display().to_string();
    s.strip_prefix(&d)
        .map(|r| r.trim_start_matches([':', ' ']).to_string())
        .unwrap_or(s)
}
