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
//!   `check` then claims the output set: one staging directory per target directory,
//!   `<dir>/.<first output's name>.tg-gpu-staging` (same filesystem, so the final renames are atomic), locked
//!   with `flock` through an `owner` file inside it. A second process planning the same set finds the lock held
//!   and is refused before any work, naming the path. `put` writes each output into the staging directory as it
//!   is produced, and `commit` renames them all into place only when every one was staged, then removes the
//!   staging directory, so the target directory never holds more than that one entry of ours and a failure leaves
//!   no new file (an uncommitted plan removes its staging directories when dropped). Every command plans and
//!   writes its outputs through it; `write_atomic` is for a single file outside a command (library writers,
//!   benches).
//! * Litter. Every staging directory, `ScratchDir` and `write_atomic` temp is registered while it exists:
//!   `abandon_staged` (what the binary's SIGINT/SIGTERM thread calls before exiting) removes them all, waiting
//!   for a `put` or `commit` in progress so that a set is renamed whole or not at all. A process killed with
//!   SIGKILL cannot clean up: the next plan writing into that directory removes every staging directory whose
//!   `owner` lock is free (its process is gone; a live owner always holds it, so a reused pid cannot fool it).

use std::collections::hash_map::RandomState;
use std::fs::{File, OpenOptions};
use std::hash::{BuildHasher, Hasher};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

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

/// Paths this process is staging (staging directories, `ScratchDir`s, `write_atomic` temps): what
/// `abandon_staged` removes. Held while an output set is written into a staging directory or committed.
static STAGED: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn staged_paths() -> MutexGuard<'static, Vec<PathBuf>> {
    // A panic while holding it leaves the list intact: keep using it.
    STAGED.lock().unwrap_or_else(|e| e.into_inner())
}

fn deregister(reg: &mut Vec<PathBuf>, p: &Path) {
    if let Some(i) = reg.iter().position(|q| q == p) {
        reg.swap_remove(i);
    }
}

/// A file, or a directory with everything in it, gone (symlinks inside are removed, never followed).
fn remove_path(p: &Path) {
    match std::fs::symlink_metadata(p) {
        Ok(md) if md.is_dir() => {
            let _ = std::fs::remove_dir_all(p);
        }
        Ok(_) => {
            let _ = std::fs::remove_file(p);
        }
        Err(_) => {}
    }
}

/// Remove everything this process is staging and keep the registry locked, so that no thread stages or commits
/// again: for a thread handling SIGINT/SIGTERM, which exits right after. A `put` or `commit` in progress is waited
/// for, so an output set is renamed into place whole or not at all.
pub fn abandon_staged() {
    let reg = staged_paths();
    for p in reg.iter() {
        remove_path(p);
    }
    std::mem::forget(reg);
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
        let mut reg = staged_paths();
        let r = std::fs::rename(&tmp, &self.target).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::file(
                &self.user,
                format!("cannot move the new file into place: {e}"),
            )
        });
        deregister(&mut reg, &tmp);
        r
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if let Some(t) = self.tmp.take() {
            let mut reg = staged_paths();
            let _ = std::fs::remove_file(&t);
            deregister(&mut reg, &t);
        }
    }
}

/// Stage `bytes` for `path` (see the module doc); nothing is visible under `path` until `commit`.
fn stage(path: &Path, bytes: &[u8]) -> Result<Staged> {
    let target = resolve_target(path)?;
    let staged = {
        // Created and registered under the lock: a signal in between cannot leave it behind.
        let mut reg = staged_paths();
        let (tmp, f) = create_temp(&target, path)?;
        reg.push(tmp.clone());
        (
            Staged {
                user: path.to_path_buf(),
                target: target.clone(),
                tmp: Some(tmp),
            },
            f,
        )
    };
    let (staged, mut f) = staged;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .map_err(|e| Error::file(path, format!("cannot write: {e}")))?;
    // Replacing a file keeps its permission bits.
    if let Ok(md) = std::fs::metadata(&target) {
        let _ = f.set_permissions(md.permissions());
    }
    Ok(staged)
}

/// What names a staging directory: `.<name>.tg-gpu-staging`.
const STAGING_SUFFIX: &str = ".tg-gpu-staging";
/// The file inside a staging directory whose `flock` its owner holds, with the owner's pid (for messages).
const OWNER: &str = "owner";
/// A staging directory with no `owner` file yet is being created by someone, unless it is older than this.
const OWNERLESS_GRACE: std::time::Duration = std::time::Duration::from_secs(60);

/// A directory of ours, locked: see the module doc.
#[derive(Debug)]
struct StagingDir {
    path: PathBuf,
    /// Holds the `flock`; released when dropped, after the directory is gone.
    _owner: File,
    removed: bool,
}

/// Claiming a staging directory: ours now, or held by a live process (its recorded pid, if readable).
enum Claim {
    Ours(StagingDir),
    Busy(Option<u32>),
}

/// `f` is still the file named `p` (not one unlinked since it was opened, nor a symlink).
fn same_file(f: &File, p: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (f.metadata(), std::fs::symlink_metadata(p)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino() && a.nlink() > 0,
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (f, p);
        true
    }
}

/// A real directory (not a symlink to one) owned by this user: the only kind a staging name may be reused as or
/// reaped.
fn is_own_dir(p: &Path) -> bool {
    let Ok(md) = std::fs::symlink_metadata(p) else {
        return false;
    };
    if !md.is_dir() {
        return false;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        // SAFETY: geteuid has no preconditions.
        md.uid() == unsafe { libc::geteuid() }
    }
    #[cfg(not(unix))]
    true
}

fn open_owner(p: &Path, create: bool) -> std::io::Result<File> {
    let mut o = OpenOptions::new();
    o.read(true).write(true).create(create);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.custom_flags(libc::O_NOFOLLOW);
    }
    o.open(p)
}

/// Every entry of `dir` but the owner file removed (what a dead owner left there).
fn clear_except_owner(dir: &Path) {
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.file_name() != OWNER {
                remove_path(&e.path());
            }
        }
    }
}

impl StagingDir {
    /// Claim `path` (created if missing): lock its owner file; a free lock on an existing directory means its
    /// process is gone, and what it left is cleared. Retries when the directory or owner file is replaced under
    /// it by a concurrent claim or reap.
    fn claim(path: &Path) -> std::io::Result<Claim> {
        for _ in 0..16 {
            match std::fs::create_dir(path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(e),
            }
            if !is_own_dir(path) {
                return Err(std::io::Error::other(format!(
                    "`{}` exists and is not a directory of this user's",
                    path.display()
                )));
            }
            let owner = path.join(OWNER);
            let mut f = match open_owner(&owner, true) {
                Ok(f) => f,
                // Removed between the mkdir and the open by its finishing owner: start again.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(e),
            };
            match f.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut s = String::new();
                    let _ = std::io::Read::read_to_string(&mut f, &mut s);
                    return Ok(Claim::Busy(s.trim().parse().ok()));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(e),
            }
            if !same_file(&f, &owner) {
                continue;
            }
            clear_except_owner(path);
            f.set_len(0)?;
            write!(f, "{}", std::process::id())?;
            return Ok(Claim::Ours(StagingDir {
                path: path.to_path_buf(),
                _owner: f,
                removed: false,
            }));
        }
        Err(std::io::Error::other(format!(
            "`{}` kept changing while it was claimed",
            path.display()
        )))
    }

    /// Remove the directory and everything in it (the caller holds the registry and deregisters it).
    fn remove_now(&mut self) {
        if !self.removed {
            clear_except_owner(&self.path);
            let _ = std::fs::remove_file(self.path.join(OWNER));
            // Fails, harmlessly, when a new claimer has created its owner file in the meantime.
            let _ = std::fs::remove_dir(&self.path);
            self.removed = true;
        }
    }
}

impl Drop for StagingDir {
    fn drop(&mut self) {
        if !self.removed {
            let mut reg = staged_paths();
            self.remove_now();
            deregister(&mut reg, &self.path);
        }
    }
}

/// Remove the staging directories in `dir` whose owner is gone (killed by SIGKILL, power loss): its `flock` is
/// free. A directory whose owner file is missing is left alone unless it is older than `OWNERLESS_GRACE` (its
/// creator may be between the mkdir and the owner file).
pub fn reap_stale(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with('.') && name.ends_with(STAGING_SUFFIX)) {
            continue;
        }
        let p = e.path();
        if !is_own_dir(&p) {
            continue;
        }
        let owner = p.join(OWNER);
        match open_owner(&owner, false) {
            Ok(f) => {
                if f.try_lock().is_ok() && same_file(&f, &owner) {
                    clear_except_owner(&p);
                    let _ = std::fs::remove_file(&owner);
                    let _ = std::fs::remove_dir(&p);
                }
            }
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
                let old = std::fs::symlink_metadata(&p)
                    .and_then(|m| m.modified())
                    .ok()
                    .and_then(|t| t.elapsed().ok())
                    .is_some_and(|age| age > OWNERLESS_GRACE);
                if old {
                    remove_path(&p);
                }
            }
            Err(_) => {}
        }
    }
}

/// A claimed, registered staging directory `<dir>/.<name>.tg-gpu-staging`, or the error a second writer gets.
fn claim_staging(dir: &Path, name: &str, user: &Path, option: &str) -> Result<StagingDir> {
    // Keep the directory name within the usual 255-byte limit.
    let stem = if name.len() > 200 {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        h.write(name.as_bytes());
        format!("{:016x}", h.finish())
    } else {
        name.to_string()
    };
    let path = dir.join(format!(".{stem}{STAGING_SUFFIX}"));
    let mut reg = staged_paths();
    match StagingDir::claim(&path) {
        Ok(Claim::Ours(d)) => {
            reg.push(d.path.clone());
            Ok(d)
        }
        Ok(Claim::Busy(pid)) => Err(Error::file(
            user,
            format!(
                "{option}: another tg-gpu process{} is writing this output set right now (its lock is `{}`): \
                 refusing to write it at the same time; wait for it to finish or choose another output",
                pid.map(|p| format!(" (pid {p})")).unwrap_or_default(),
                path.display()
            ),
        )),
        Err(e) => Err(Error::file(
            user,
            format!(
                "{option}: cannot create the staging directory `{}`: {e}",
                path.display()
            ),
        )),
    }
}

/// A private, locked, registered directory for scratch files (the benches' seeded checkpoint): removed with
/// everything in it when dropped, by `abandon_staged` on a signal, or by the next `ScratchDir::create` or plan
/// in the same parent once its process is gone.
#[derive(Debug)]
pub struct ScratchDir {
    dir: StagingDir,
}

impl ScratchDir {
    /// `<parent>/.<tag>-<pid>.tg-gpu-staging`, after reaping stale ones in `parent`.
    pub fn create(parent: &Path, tag: &str) -> Result<ScratchDir> {
        reap_stale(parent);
        let name = format!("{tag}-{}", std::process::id());
        let dir = claim_staging(parent, &name, parent, tag)?;
        Ok(ScratchDir { dir })
    }

    pub fn path(&self) -> &Path {
        &self.dir.path
    }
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

/// One planned output: the option naming it in errors, its path and, once checked, the file it replaces, the
/// staging directory it is written into and whether it has been.
#[derive(Debug)]
struct Planned {
    option: String,
    path: PathBuf,
    target: Option<PathBuf>,
    staging: usize,
    staged: bool,
}

/// The inputs and outputs of one command, and the claimed staging directories their contents are written into;
/// see the module doc. Every command goes through it: `input` / `output` name the files, `check` runs before any
/// work and claims the set, `put` writes each output's bytes as they are produced (into the staging directory,
/// nothing visible yet), and `commit` renames them all into place. Dropped before `commit` (an error on the way),
/// it removes its staging directories with everything in them.
#[derive(Default, Debug)]
pub struct OutputPlan {
    inputs: Vec<PathBuf>,
    outputs: Vec<Planned>,
    /// (canonical target directory, its claimed staging directory)
    staging: Vec<(PathBuf, StagingDir)>,
    checked: bool,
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
            target: None,
            staging: 0,
            staged: false,
        });
        self.checked = false;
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

    /// Every check that can be made before the work, then the claim on the output set (see the module doc): a
    /// second process writing the same set is refused here. Checking again after a successful check is a no-op.
    pub fn check(&mut self) -> Result<()> {
        if self.checked {
            return Ok(());
        }
        let inputs: Vec<FileKey> = self
            .inputs
            .iter()
            .map(|p| (p.clone(), std::fs::canonicalize(p).ok(), file_id(p)))
            .collect();
        let mut seen: Vec<FileKey> = Vec::new();
        let mut targets = Vec::with_capacity(self.outputs.len());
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
            // The directory must exist and take a new file: probe with a real temp file (under the registry's
            // lock, so a signal's cleanup waits for it to be gone again).
            {
                let _reg = staged_paths();
                let (probe, f) = create_temp(&target, p).map_err(|e| named(strip_path(&e, p)))?;
                drop(f);
                let _ = std::fs::remove_file(probe);
            }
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
            targets.push(target);
        }
        // One staging directory per target directory, named after the set's first file there.
        for (k, target) in targets.into_iter().enumerate() {
            self.assign(k, target)?;
        }
        self.checked = true;
        Ok(())
    }

    /// Give output `k` its resolved target and the staging directory of the target's directory, claiming that
    /// directory (after reaping stale ones there) if no output of this plan has yet.
    fn assign(&mut self, k: usize, target: PathBuf) -> Result<()> {
        let dir = dir_of(&target).to_path_buf();
        let key = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone());
        let i = match self.staging.iter().position(|(d, _)| *d == key) {
            Some(i) => i,
            None => {
                reap_stale(&dir);
                let name = target
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "out".into());
                let o = &self.outputs[k];
                let claimed = claim_staging(&dir, &name, &o.path, &o.option)?;
                self.staging.push((key, claimed));
                self.staging.len() - 1
            }
        };
        self.outputs[k].staging = i;
        self.outputs[k].target = Some(target);
        Ok(())
    }

    /// The contents of a planned output, written now into its staging directory (synced; nothing visible under
    /// its name yet). Putting the same output again replaces what was staged. Without a `check`, the output's
    /// own target is resolved and its directory claimed here.
    pub fn put(&mut self, path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
        let k = self
            .outputs
            .iter()
            .position(|o| o.path == path)
            .ok_or_else(|| Error::file(path, "internal: output was not planned"))?;
        if self.outputs[k].target.is_none() {
            self.assign(k, resolve_target(path)?)?;
        }
        let slot = &mut self.outputs[k];
        let target = slot.target.as_ref().expect("checked output has a target");
        let file = staged_file(&self.staging[slot.staging].1, k);
        // Written under the registry's lock: a signal handler waits for it, then removes the whole directory.
        let _reg = staged_paths();
        let write = || -> std::io::Result<()> {
            let mut f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .open(&file)?;
            f.write_all(bytes.as_ref())?;
            f.sync_all()?;
            // Replacing a file keeps its permission bits.
            if let Ok(md) = std::fs::metadata(target) {
                f.set_permissions(md.permissions())?;
            }
            Ok(())
        };
        write().map_err(|e| {
            let _ = std::fs::remove_file(&file);
            Error::file(path, format!("cannot write: {e}"))
        })?;
        slot.staged = true;
        Ok(())
    }

    /// Rename every staged output into place, all or nothing as far as staging goes: every output must have been
    /// put (each staged successfully) before the first rename. Returns the paths, in the order planned. The
    /// staging directories are removed.
    pub fn commit(mut self) -> Result<Vec<PathBuf>> {
        if let Some(o) = self.outputs.iter().find(|o| !o.staged) {
            return Err(Error::file(
                &o.path,
                "internal: output was planned but not produced",
            ));
        }
        let mut reg = staged_paths();
        let mut result = Ok(());
        for (k, o) in self.outputs.iter().enumerate() {
            let target = o.target.as_ref().expect("checked output has a target");
            let file = staged_file(&self.staging[o.staging].1, k);
            if let Err(e) = std::fs::rename(&file, target) {
                result = Err(Error::file(
                    &o.path,
                    format!("cannot move the new file into place: {e}"),
                ));
                break;
            }
        }
        for (_, d) in &mut self.staging {
            d.remove_now();
            deregister(&mut reg, &d.path);
        }
        drop(reg);
        result.map(|()| self.outputs.iter().map(|o| o.path.clone()).collect())
    }
}

/// Where output `k`'s contents are staged inside `dir`: by number, so no name can clash with the owner file or
/// outgrow the name limit.
fn staged_file(dir: &StagingDir, k: usize) -> PathBuf {
    dir.path.join(format!("{k}.part"))
}

/// The message of a file error about `p` without its leading path (to prefix the option name instead).
fn strip_path(e: &Error, p: &Path) -> String {
    let s = e.to_string();
    let d = p.display().to_string();
    s.strip_prefix(&d)
        .map(|r| r.trim_start_matches([':', ' ']).to_string())
        .unwrap_or(s)
}
