//! Writing output files (`trajectory.csv`, `summary.json`, ... whose text `ftafc::output`
//! builds) atomically (an exclusive temporary
//! file in the same folder, then a rename), so an interrupted run never leaves a half-written
//! file and no file outside the output folder is touched.

use anyhow::{Context, Result};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Temporary files being written, so that a process ended by a signal removes them.
static PENDING: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Removes every temporary file still being written (called before the process exits on a
/// signal).
pub fn remove_pending() {
    if let Ok(p) = PENDING.lock() {
        for f in p.iter() {
            let _ = std::fs::remove_file(f);
        }
    }
}

/// Writes `bytes` to `path` atomically: into a new temporary file in the same folder (created
/// exclusively, with an unpredictable name, never through a symlink), then renamed over
/// `path` (a symlink at `path` is replaced, its target untouched). The temporary is removed on
/// every failure path, and by [`remove_pending`] when a signal ends the process.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".ftafc-")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
    let registered = tmp.path().to_path_buf();
    if let Ok(mut p) = PENDING.lock() {
        p.push(registered.clone());
    }
    let r = finish_atomic(tmp, path, bytes);
    if let Ok(mut p) = PENDING.lock() {
        p.retain(|f| *f != registered);
    }
    r
}

/// The process's file-creation mask, read once at start ([`capture_umask`]).
static UMASK: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0o022);

/// Reads the umask (which can only be read by setting it) and puts it back; called once in
/// `main` before any thread starts. Output files then get `0666 & !umask` like any file a
/// shell command creates, instead of the `0600` of a temporary file.
#[cfg(unix)]
pub fn capture_umask() {
    // SAFETY: umask only swaps the process's mask; this runs before any other thread exists,
    // and the second call restores the value the first returned.
    let m = unsafe { libc::umask(0o022) };
    unsafe { libc::umask(m) };
    UMASK.store(m as u32, std::sync::atomic::Ordering::Relaxed);
}

fn finish_atomic(mut tmp: tempfile::NamedTempFile, path: &Path, bytes: &[u8]) -> Result<()> {
    tmp.write_all(bytes)
        .and_then(|_| tmp.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = 0o666 & !UMASK.load(std::sync::atomic::Ordering::Relaxed);
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(mode))
            .with_context(|| format!("cannot set the mode of {}", path.display()))?;
    }
    tmp.as_file().sync_all().ok();
    tmp.persist(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error))?;
    Ok(())
}

/// Opens `path` for appending (created if missing), never through a symlink: a planted link
/// `journal.csv -> victim` is refused (`O_NOFOLLOW`), not followed.
pub fn open_append(path: &Path) -> Result<std::fs::File> {
    let mut o = std::fs::OpenOptions::new();
    o.create(true).append(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        o.custom_flags(libc::O_NOFOLLOW);
    }
    o.open(path).with_context(|| {
        if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
            format!(
                "{} is a symlink: refusing to write through it",
                path.display()
            )
        } else {
            format!("cannot open {}", path.display())
        }
    })
}

/// Drops a last line cut short by a kill from the journal at `path` (if there is one), so that
/// new lines are appended after a whole one. Opened never through a symlink.
pub fn drop_partial_line(path: &Path) -> Result<()> {
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(());
    };
    let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    if keep < bytes.len() {
        open_append(path)?
            .set_len(keep as u64)
            .with_context(|| format!("cannot truncate {}", path.display()))?;
    }
    Ok(())
}

/// The folder `root/name` for outputs (`figures`, `runs`, `best`, a run's index), created if
/// missing, never through a symlink: a planted `OUT/figures -> elsewhere` would make every
/// figure land outside `--out`, so a symlink (or a file) there is refused. `root` itself, the
/// user's `--out`, may be a symlink.
/// Safe to call from several threads at once for the same folder (parallel runs of a sweep):
/// a folder another thread has just created is taken as it is, after the same checks.
pub fn subdir(root: &Path, name: &str) -> Result<PathBuf> {
    let d = root.join(name);
    let check = |m: std::fs::Metadata| {
        if m.file_type().is_symlink() {
            anyhow::bail!("{} is a symlink: refusing to write through it", d.display())
        }
        if !m.is_dir() {
            anyhow::bail!("{} exists and is not a folder", d.display())
        }
        Ok(d.clone())
    };
    if let Ok(m) = std::fs::symlink_metadata(&d) {
        return check(m);
    }
    match std::fs::create_dir(&d) {
        Ok(()) => Ok(d),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => check(
            std::fs::symlink_metadata(&d)
                .with_context(|| format!("cannot read {}", d.display()))?,
        ),
        Err(e) => Err(e).with_context(|| format!("cannot create {}", d.display())),
    }
}

/// An exclusive lock on an output folder for the lifetime of the value: a second `ftafc`
/// writing into the same folder gets a clear error instead of a mixed folder. The lock is the
/// operating system's (released when the process ends, however it ends).
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let path = dir.join(".ftafc.lock");
        let file = open_append(&path)
            .with_context(|| format!("cannot create the lock file {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => Ok(FolderLock { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => anyhow::bail!(
                "{} is in use by another ftafc run (lock {}); choose another --out or wait",
                dir.display(),
                path.display()
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("cannot lock {}", path.display()))
            }
        }
    }
}

/// Prepares an output folder before any computation: creates it, checks that a file can be
/// written there, refuses when one of `outputs` would overwrite `input` (the scenario file),
/// and locks it.
pub fn prepare_out(dir: &Path, input: Option<&Path>, outputs: &[&str]) -> Result<FolderLock> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    if let Some(input) = input
        && let Ok(inp) = std::fs::canonicalize(input)
    {
        for o in outputs {
            if let Ok(p) = std::fs::canonicalize(dir.join(o))
                && p == inp
            {
                anyhow::bail!(
                    "--out {}: writing {o} there would overwrite the scenario file {}",
                    dir.display(),
                    input.display()
                );
            }
        }
    }
    // The folders any command writes into, refused before any computation when planted as
    // symlinks (as `subdir` refuses them when it comes to write).
    for sub in ["figures", "runs", "best"] {
        let d = dir.join(sub);
        if std::fs::symlink_metadata(&d).is_ok_and(|m| m.file_type().is_symlink()) {
            anyhow::bail!(
                "--out {}: {} is a symlink: refusing to write through it",
                dir.display(),
                d.display()
            );
        }
    }
    tempfile::Builder::new()
        .prefix(".ftafc-")
        .tempfile_in(dir)
        .with_context(|| format!("--out {}: cannot write there", dir.display()))?;
    FolderLock::acquire(dir)
}
