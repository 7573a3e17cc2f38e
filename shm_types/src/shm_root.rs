//! The private directory that holds every iceoryx2 resource of urcem (ARCHITECTURE.md, "IPC").
//!
//! iceoryx2's default `ipc` service keeps its shared memory in `/dev/shm` (world-writable, listable, names derived
//! from the domain) and creates the per-domain node counter (`…global_mgmt`) mode 0666: any local user could block
//! or squat a domain. urcem's service type ([`crate::ipc`]) keeps every resource as a file under one directory
//! instead, and this module decides which directory and refuses one another user could enter or replace.
//!
//! Which root, first match wins:
//! 1. `URCEM_SHM_ROOT` ([`SHM_ROOT_ENV`]), when set and not empty;
//! 2. `/run/urcem` for root, or for the user that owns `/run/urcem` (the systemd units' `RuntimeDirectory=urcem`,
//!    so `sudo -u urcem urcem stop` meets the units' stack without setting anything), when `/run` is a RAM file
//!    system (tmpfs, as on every systemd machine; in a container it may be a disk, where the frames' files would
//!    be written back to the disk under the servo's feet);
//! 3. `$XDG_RUNTIME_DIR/urcem` (a per-user tmpfs, mode 0700, made by the login manager);
//! 4. `/dev/shm/urcem-<uid>` (tmpfs; another user can create it first, which is then refused, not used).
//!
//! A root is usable when it is a directory owned by this process's effective user with no permission bits for group
//! or others (0700), and every directory above it is owned by root or that user and, where others may write it,
//! sticky (as `/tmp` and `/dev/shm` are): nobody else can enter it, rename it, or swap it for a symbolic link. The
//! first process that needs a missing root creates it mode 0700.

use std::ffi::OsString;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The environment variable that names the shared-memory root of every process of a stack.
pub const SHM_ROOT_ENV: &str = "URCEM_SHM_ROOT";

/// The root the systemd units create (`RuntimeDirectory=urcem`) and root's default.
pub const SYSTEM_ROOT: &str = "/run/urcem";

/// Why a shared-memory root (or a domain directory in it) cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ShmRootError {
    /// The process may not create, enter or trust the directory.
    #[error("permission denied on {}: {reason}", path.display())]
    PermissionDenied {
        /// The directory (or the ancestor) at fault.
        path: PathBuf,
        /// What is wrong and how to fix it.
        reason: String,
    },
    /// Any other failure of the file system, with its description.
    #[error("shared-memory root {}: {detail}", path.display())]
    Io {
        /// The directory.
        path: PathBuf,
        /// The operating system's error.
        detail: String,
    },
}

impl ShmRootError {
    fn denied(path: &Path, reason: impl Into<String>) -> Self {
        Self::PermissionDenied {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    fn io(path: &Path, e: &std::io::Error) -> Self {
        if e.kind() == std::io::ErrorKind::PermissionDenied {
            return Self::denied(path, e.to_string());
        }
        Self::Io {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }
}

/// The effective user id of this process.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The shared-memory root of this process: [`SHM_ROOT_ENV`] if set, otherwise the default for its user.
pub fn resolve() -> PathBuf {
    resolve_from(
        std::env::var_os(SHM_ROOT_ENV),
        std::env::var_os("XDG_RUNTIME_DIR"),
        euid(),
        in_ram(Path::new("/run")),
    )
}

/// Whether `path` is on a RAM file system (tmpfs or ramfs).
pub fn in_ram(path: &Path) -> bool {
    const TMPFS_MAGIC: i64 = 0x0102_1994;
    const RAMFS_MAGIC: i64 = 0x8584_58f6;
    let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: statfs(2) writes into the zeroed struct we own; `c` is a NUL-terminated path.
    unsafe {
        let mut st: libc::statfs = std::mem::zeroed();
        libc::statfs(c.as_ptr(), &mut st) == 0
            && matches!(st.f_type as i64, TMPFS_MAGIC | RAMFS_MAGIC)
    }
}

/// [`resolve`] with its inputs given: the variable's value, `XDG_RUNTIME_DIR`, the effective uid, whether `/run` is
/// a RAM file system.
pub fn resolve_from(
    env: Option<OsString>,
    xdg_runtime_dir: Option<OsString>,
    uid: u32,
    run_in_ram: bool,
) -> PathBuf {
    if let Some(root) = env.filter(|v| !v.is_empty()) {
        return PathBuf::from(root);
    }
    let system = Path::new(SYSTEM_ROOT);
    let owns_system = std::fs::symlink_metadata(system).is_ok_and(|m| m.is_dir() && m.uid() == uid);
    if run_in_ram && (uid == 0 || owns_system) {
        return system.to_path_buf();
    }
    if let Some(xdg) = xdg_runtime_dir.filter(|v| !v.is_empty()) {
        return PathBuf::from(xdg).join("urcem");
    }
    PathBuf::from(format!("/dev/shm/urcem-{uid}"))
}

/// Creates `dir` mode 0700 if it is missing (with its missing parents, also 0700) and checks that only this
/// process's user can enter it and that nobody else can replace it. Returns the canonical path.
pub fn ensure_private_dir(dir: &Path) -> Result<PathBuf, ShmRootError> {
    if dir.as_os_str().is_empty() || dir.is_relative() {
        return Err(ShmRootError::Io {
            path: dir.to_path_buf(),
            detail: format!("must be an absolute path (set {SHM_ROOT_ENV} to one)"),
        });
    }
    match std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
    {
        Ok(()) => {}
        Err(e) => return Err(ShmRootError::io(dir, &e)),
    }
    let canonical = std::fs::canonicalize(dir).map_err(|e| ShmRootError::io(dir, &e))?;
    let me = euid();
    check_private(&canonical, me)?;
    for ancestor in canonical.ancestors().skip(1) {
        check_ancestor(ancestor, me)?;
    }
    Ok(canonical)
}

/// `dir` must be a directory owned by `me`, mode 0700 (rwx for the owner, nothing for group and others).
fn check_private(dir: &Path, me: u32) -> Result<(), ShmRootError> {
    let m = std::fs::symlink_metadata(dir).map_err(|e| ShmRootError::io(dir, &e))?;
    if !m.is_dir() {
        return Err(ShmRootError::Io {
            path: dir.to_path_buf(),
            detail: "is not a directory".into(),
        });
    }
    if m.uid() != me {
        return Err(ShmRootError::denied(
            dir,
            format!(
                "owned by uid {}, not by this process's uid {me}: another user made it; use the owner's account \
                 (sudo -u) or another root ({SHM_ROOT_ENV})",
                m.uid()
            ),
        ));
    }
    let mode = m.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(ShmRootError::denied(
            dir,
            format!(
                "mode {mode:04o} lets group or others in (iceoryx2 makes some of its files writable by all): \
                 `chmod 700` it (systemd: RuntimeDirectoryMode=0700)"
            ),
        ));
    }
    if mode & 0o700 != 0o700 {
        return Err(ShmRootError::denied(
            dir,
            format!("mode {mode:04o}: its owner needs rwx (`chmod 700` it)"),
        ));
    }
    Ok(())
}

/// A directory above the root: owned by root or `me`, and sticky where group or others may write it.
fn check_ancestor(dir: &Path, me: u32) -> Result<(), ShmRootError> {
    let m = std::fs::metadata(dir).map_err(|e| ShmRootError::io(dir, &e))?;
    if m.uid() != 0 && m.uid() != me {
        return Err(ShmRootError::denied(
            dir,
            format!(
                "a directory above the shared-memory root is owned by uid {}, who could replace the root",
                m.uid()
            ),
        ));
    }
    let mode = m.permissions().mode();
    if mode & 0o022 != 0 && mode & 0o1000 == 0 {
        return Err(ShmRootError::denied(
            dir,
            format!(
                "a directory above the shared-memory root has mode {:04o}: others may write it without the sticky \
                 bit, so they could replace the root",
                mode & 0o7777
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(s: &str) -> Option<OsString> {
        Some(OsString::from(s))
    }

    #[test]
    fn the_variable_wins_then_the_users_default() {
        assert_eq!(
            resolve_from(os("/x/y"), os("/run/user/1000"), 1000, true),
            PathBuf::from("/x/y")
        );
        assert_eq!(
            resolve_from(os(""), None, 0, true),
            PathBuf::from(SYSTEM_ROOT)
        );
        assert_eq!(
            resolve_from(None, os("/run/user/1000"), 0, true),
            PathBuf::from(SYSTEM_ROOT)
        );
        // /run on a disk (a container): never there, the frames would be written back to the disk.
        assert_eq!(
            resolve_from(None, None, 0, false),
            PathBuf::from("/dev/shm/urcem-0")
        );
        assert!(in_ram(Path::new("/dev/shm")), "/dev/shm is a tmpfs");
        // A uid that owns nothing in /run: its runtime dir, else a directory of its own in /dev/shm.
        let uid = 4_000_123;
        assert_eq!(
            resolve_from(None, os("/run/user/4000123"), uid, true),
            PathBuf::from("/run/user/4000123/urcem")
        );
        assert_eq!(
            resolve_from(None, os(""), uid, true),
            PathBuf::from("/dev/shm/urcem-4000123")
        );
    }

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("urcem-root-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_missing_root_is_created_owner_only() {
        let d = scratch("new");
        let root = d.join("a/b");
        let got = ensure_private_dir(&root).expect("created");
        let mode = std::fs::metadata(&got).unwrap().permissions().mode() & 0o7777;
        assert_eq!(mode, 0o700);
        // Twice is fine: the second process finds it.
        ensure_private_dir(&root).expect("existing");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_root_others_can_enter_is_refused_naming_it() {
        let d = scratch("open");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
        let err = ensure_private_dir(&d).unwrap_err().to_string();
        assert!(err.starts_with("permission denied on "), "{err}");
        assert!(
            err.contains(&*d.to_string_lossy()) && err.contains("0755"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_root_below_a_directory_others_may_write_is_refused() {
        let d = scratch("parent");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = ensure_private_dir(&d.join("root")).unwrap_err().to_string();
        assert!(err.starts_with("permission denied on "), "{err}");
        assert!(err.contains("sticky"), "{err}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_relative_root_is_refused() {
        assert!(ensure_private_dir(Path::new("rel/dir")).is_err());
    }
}
