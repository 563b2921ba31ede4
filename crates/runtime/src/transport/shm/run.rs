//! One pipeline run's iceoryx2 namespace: a run id maps to an iceoryx2 `Config` whose files
//! are all recognisable as the run's, and private to the user.
//!
//! - shared memory objects: `/dev/shm/iox2_p<hash>_*` (`global.prefix`, per run);
//! - node/service/event files: under `/tmp/iceoryx2/p<hash>/` (`global.root_path`, per run),
//!   a directory this crate creates with mode 0700 before iceoryx2 touches it.
//!
//! `<hash>` is 12 hex digits of a 64-bit FNV-1a hash of the user id and the run id, so two
//! users (or two runs) never share files, and the paths stay short: Unix socket paths of the
//! event services live under the root and are limited to 108 bytes.
//!
//! Every process of a run derives the same `Config` from the run id; nothing else needs to be
//! passed between them.

use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, SemanticString};

use crate::transport::TransportError;

/// Where iceoryx2 (default root) keeps its files.
pub const ICEORYX2_TMP: &str = "/tmp/iceoryx2";
/// Where POSIX shared memory objects appear on Linux.
pub const DEV_SHM: &str = "/dev/shm";

/// The file locations of one run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunPaths {
    /// The run id.
    pub run_id: String,
    /// iceoryx2 root directory of the run (`/tmp/iceoryx2/p<hash>/`).
    pub root_dir: PathBuf,
    /// File name prefix of every iceoryx2 file of the run (`iox2_p<hash>_`), also of its
    /// shared memory objects in `/dev/shm`.
    pub prefix: String,
}

impl RunPaths {
    /// The paths of run `run_id` for the current user.
    pub fn new(run_id: &str) -> Result<RunPaths, TransportError> {
        validate_name("run id", run_id)?;
        let uid = current_uid(run_id)?;
        let hash = fnv1a64(format!("{uid}:{run_id}").as_bytes());
        let short = format!("{:012x}", hash >> 16);
        Ok(RunPaths {
            run_id: run_id.to_owned(),
            root_dir: Path::new(ICEORYX2_TMP).join(format!("p{short}")),
            prefix: format!("iox2_p{short}_"),
        })
    }

    /// Shared memory objects of the run that exist now.
    pub fn shm_files(&self) -> Vec<PathBuf> {
        let Ok(dir) = std::fs::read_dir(DEV_SHM) else {
            return Vec::new();
        };
        let mut out: Vec<PathBuf> = dir
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
            .map(|e| e.path())
            .collect();
        out.sort();
        out
    }

    /// Every file (not directory) under the run's root directory that exists now.
    pub fn root_files(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        collect_files(&self.root_dir, &mut out);
        out.sort();
        out
    }

    /// The iceoryx2 configuration of the run. Creates the root directory (mode 0700) if
    /// needed.
    pub fn config(&self) -> Result<Config, TransportError> {
        self.ensure_root()?;
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.prefix.as_bytes()).map_err(|e| TransportError::Iceoryx {
                edge: self.run_id.clone(),
                op: "config prefix",
                detail: format!("{e:?}"),
            })?;
        // iceoryx2 joins file names onto the root path: it must end with '/'.
        let root = format!("{}/", self.root_dir.display());
        let root =
            iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|e| TransportError::Iceoryx {
                edge: self.run_id.clone(),
                op: "config root path",
                detail: format!("{e:?}"),
            })?;
        config.global.set_root_path(&root);
        Ok(config)
    }

    /// iceoryx2 creates its per-root node counter (`*.global_mgmt`, 16 bytes) with global
    /// read-write access (0666) on purpose. The run's counter belongs to this user only, so
    /// it is restricted to 0600 (every process of a run runs as the same user).
    pub(crate) fn restrict_global_segment(&self) {
        for path in self.shm_files() {
            if path.to_string_lossy().ends_with(".global_mgmt")
                && let Ok(meta) = std::fs::metadata(&path)
                && meta.mode() & 0o077 != 0
            {
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }

    fn ensure_root(&self) -> Result<(), TransportError> {
        let io = |op: &'static str, path: &Path, e: std::io::Error| TransportError::Io {
            run: self.run_id.clone(),
            op,
            path: path.display().to_string(),
            detail: e.to_string(),
        };
        let base = Path::new(ICEORYX2_TMP);
        if !base.exists() {
            // Shared by every user of iceoryx2 on the host, like /tmp: world-writable, sticky.
            match std::fs::DirBuilder::new().mode(0o1777).create(base) {
                Ok(()) => {
                    let _ = std::fs::set_permissions(base, std::fs::Permissions::from_mode(0o1777));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(io("create directory", base, e)),
            }
        }
        match std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&self.root_dir)
        {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(io("create directory", &self.root_dir, e)),
        }
        let meta = std::fs::metadata(&self.root_dir).map_err(|e| io("stat", &self.root_dir, e))?;
        let uid = current_uid(&self.run_id)?;
        if meta.uid() != uid {
            return Err(TransportError::Io {
                run: self.run_id.clone(),
                op: "check owner of",
                path: self.root_dir.display().to_string(),
                detail: format!(
                    "owned by uid {}, not by this user ({uid}); choose another run id",
                    meta.uid()
                ),
            });
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&self.root_dir, std::fs::Permissions::from_mode(0o700))
                .map_err(|e| io("restrict permissions of", &self.root_dir, e))?;
        }
        Ok(())
    }
}

fn collect_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        match e.file_type() {
            Ok(t) if t.is_dir() => collect_files(&path, out),
            Ok(_) => out.push(path),
            Err(_) => {}
        }
    }
}

/// Checks a run id or edge name: 1..=64 characters of `[A-Za-z0-9_.-]`.
pub(crate) fn validate_name(what: &'static str, name: &str) -> Result<(), TransportError> {
    let problem = if name.is_empty() {
        Some("it is empty")
    } else if name.len() > 64 {
        Some("it is longer than 64 characters")
    } else if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
    {
        Some("only ASCII letters, digits, '_', '-' and '.' are allowed")
    } else {
        None
    };
    match problem {
        Some(problem) => Err(TransportError::InvalidName {
            what,
            name: name.to_owned(),
            problem,
        }),
        None => Ok(()),
    }
}

/// The effective user id (owner of `/proc/self`).
fn current_uid(run_id: &str) -> Result<u32, TransportError> {
    std::fs::metadata("/proc/self")
        .map(|m| m.uid())
        .map_err(|e| TransportError::Io {
            run: run_id.to_owned(),
            op: "stat",
            path: "/proc/self".into(),
            detail: e.to_string(),
        })
}

/// 64-bit FNV-1a.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_matches_the_reference_vectors() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }

    #[test]
    fn names_are_validated_and_paths_are_per_run() {
        assert!(RunPaths::new("").is_err());
        assert!(RunPaths::new("a/b").is_err());
        assert!(RunPaths::new(&"x".repeat(65)).is_err());
        let a = RunPaths::new("run-1").unwrap();
        let b = RunPaths::new("run-2").unwrap();
        assert_ne!(a.prefix, b.prefix);
        assert_ne!(a.root_dir, b.root_dir);
        assert_eq!(a, RunPaths::new("run-1").unwrap());
        assert!(a.prefix.starts_with("iox2_p") && a.prefix.len() == 19);
    }
}
