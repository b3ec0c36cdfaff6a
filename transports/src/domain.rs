//! Where quadstep's iceoryx2 resources live, per user, and the checks that keep every other local
//! user out of them.
//!
//! iceoryx2 0.10 keeps an instance's resources in two places: files under its root directory
//! (service and node descriptions, monitor tokens) and POSIX shared memory in `/dev/shm` (each
//! name starts with the config's prefix). Its own default root, `/tmp/iceoryx2`, and prefix,
//! `iox2_`, are shared by every user of the host, and one segment of them is world-writable by
//! design: the global management segment `<prefix><hash>_node.<version>.global_mgmt`, which it
//! creates 0666 and which holds the counter from which node ids are made. Anyone could write
//! 0xff into it and every later node creation failed (`UnableToGenerateUniqueNodeId`).
//!
//! quadstep therefore builds its own domain, per user:
//! - the root is `/tmp/quadstep-<uid>/iceoryx2` (or `$QUADSTEP_IOX_ROOT`), both directories 0700
//!   and owned by this user; anything else is refused with what to do;
//! - the prefix is `qs<uid>_`, so every segment name is this user's own;
//! - the management segment is created by quadstep itself before iceoryx2 looks for it, owner-only
//!   from the first byte (iceoryx2 then opens it instead of creating a world-writable one); one
//!   left world-writable by another program of this user is made owner-only, one of another user
//!   is refused;
//! - every `/dev/shm` entry with this prefix must belong to this user (one planted by someone else
//!   is refused by name, since only root can remove it from the sticky `/dev/shm`).
//!
//! Nothing here names iceoryx2: [`crate::iox`] builds its `Config` from [`Domain`].

use std::fs::{self, DirBuilder, OpenOptions};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The environment variable that moves the root directory (it must still be this user's, 0700).
pub const ROOT_ENV: &str = "QUADSTEP_IOX_ROOT";

/// Where POSIX shared memory lives on Linux (`shm_open` names are files here).
pub const SHM_DIR: &str = "/dev/shm";

/// The name iceoryx2 0.10.0 gives its management segment after the prefix: the SHA-1 of the Rust
/// type name `iceoryx2::node::global_management_segment::State`, `_node`, and the package version
/// (`iceoryx2-cal`'s `path_for_with_type`). A test proves iceoryx2 opens the segment of this name.
pub const MGMT_SEGMENT_STEM: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt";

/// The management segment's initialised bytes as iceoryx2 0.10.0 lays them out: the package
/// version (major << 32 | minor << 16 | patch = 0.10.0) as a u64, then the node counter (u32, 0),
/// padded to 16 bytes. iceoryx2 opens a segment only once it is readable and carries its version.
const MGMT_SEGMENT_INIT: [u8; 16] = {
    let v = (10u64 << 16).to_ne_bytes();
    [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], 0, 0, 0, 0, 0, 0, 0, 0]
};

/// How long a management segment being initialised by our other process may stay write-only.
const INIT_WAIT: Duration = Duration::from_secs(1);

/// Why this user's iceoryx2 domain cannot be used safely.
#[derive(Debug, thiserror::Error)]
pub enum DomainError {
    /// A path of the domain belongs to another user.
    #[error(
        "{path} belongs to uid {owner}, this process runs as uid {me}: another user could reach or stop the loop; \
         {fix}"
    )]
    ForeignOwner {
        /// The path.
        path: String,
        /// Its owner.
        owner: u32,
        /// Our effective uid.
        me: u32,
        /// What to do.
        fix: String,
    },
    /// A directory of the domain that others can enter or write.
    #[error("{path} has mode {mode:04o}, others can enter it; allowed is 0700 (run `chmod 700 {path}`)")]
    OpenDirectory {
        /// The path.
        path: String,
        /// Its permission bits.
        mode: u32,
    },
    /// A path of the domain that is not a directory (a file or a symbolic link).
    #[error(
        "{path} is not a directory (a symbolic link or a file): refusing to put iceoryx2's resources there; remove it"
    )]
    NotADirectory {
        /// The path.
        path: String,
    },
    /// A file system call failed.
    #[error("{what} {path}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path.
        path: String,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
}

/// This user's iceoryx2 domain: its root directory and its prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    /// The directory holding iceoryx2's root (`/tmp/quadstep-<uid>`), 0700.
    pub base: PathBuf,
    /// iceoryx2's root directory (`<base>/iceoryx2`), 0700.
    pub root: PathBuf,
    /// The prefix of every file and segment name (`qs<uid>_`).
    pub prefix: String,
    /// The effective uid they belong to.
    pub uid: u32,
}

/// What [`Domain::inspect`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DomainState {
    /// Both directories exist (else the first run makes them).
    pub exists: bool,
    /// This user's segments in `/dev/shm`.
    pub segments: usize,
    /// Their total size (bytes).
    pub segment_bytes: u64,
}

/// This process's effective uid.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

impl Domain {
    /// The domain of this process's user: `$QUADSTEP_IOX_ROOT` or `/tmp/quadstep-<uid>` (not `$TMPDIR`: every process of the user must find the same one).
    pub fn of_this_user() -> Self {
        let uid = euid();
        let base = match std::env::var_os(ROOT_ENV) {
            Some(p) if !p.is_empty() => PathBuf::from(p),
            _ => PathBuf::from(format!("/tmp/quadstep-{uid}")),
        };
        Self::at(base, uid)
    }

    /// The domain of user `uid` under `base`.
    pub fn at(base: PathBuf, uid: u32) -> Self {
        Self { root: base.join("iceoryx2"), base, prefix: format!("qs{uid}_"), uid }
    }

    /// The management segment's path in `/dev/shm`.
    pub fn mgmt_segment(&self) -> PathBuf {
        Path::new(SHM_DIR).join(format!("{}{MGMT_SEGMENT_STEM}", self.prefix))
    }

    /// Looks at the domain without changing anything (`quadstep doctor`): whether it exists, is
    /// safe as [`Domain::prepare`] would leave it, and what this user's segments in `/dev/shm` hold.
    pub fn inspect(&self) -> Result<DomainState, DomainError> {
        let mut st = DomainState::default();
        for dir in [&self.base, &self.root] {
            match fs::symlink_metadata(dir) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(st),
                Err(source) => return Err(DomainError::Io { what: "reading", path: show(dir), source }),
                Ok(_) => check_private_dir(dir, self.uid)?,
            }
        }
        st.exists = true;
        let io = |source| DomainError::Io { what: "listing", path: SHM_DIR.into(), source };
        for e in fs::read_dir(SHM_DIR).map_err(io)? {
            let e = e.map_err(io)?;
            if !e.file_name().to_string_lossy().starts_with(&self.prefix) {
                continue;
            }
            let Ok(m) = fs::symlink_metadata(e.path()) else { continue };
            if m.uid() != self.uid {
                return Err(DomainError::ForeignOwner {
                    path: show(&e.path()),
                    owner: m.uid(),
                    me: self.uid,
                    fix: "it was planted in /dev/shm under this user's prefix; only root can remove it (`sudo rm` \
                          it), or set QUADSTEP_IOX_ROOT and run as another user"
                        .into(),
                });
            }
            st.segments += 1;
            st.segment_bytes += m.len();
        }
        Ok(st)
    }

    /// Makes the domain safe to use before a node is created: both directories exist, are this
    /// user's and 0700; no `/dev/shm` entry of the prefix belongs to someone else; the management
    /// segment exists owner-only. Start-up only (allocates and touches the file system).
    pub fn prepare(&self) -> Result<(), DomainError> {
        private_dir(&self.base, self.uid)?;
        private_dir(&self.root, self.uid)?;
        self.check_segments()?;
        self.mgmt_segment_owner_only()
    }

    /// Checks, after iceoryx2 created what it needed, that every segment of the prefix is this
    /// user's and none is writable by others (making a world-writable one of ours owner-only).
    pub fn seal(&self) -> Result<(), DomainError> {
        self.check_segments()
    }

    /// Every `/dev/shm` entry of the prefix: owned by this user, no access for others.
    fn check_segments(&self) -> Result<(), DomainError> {
        let io = |what| move |source| DomainError::Io { what, path: SHM_DIR.into(), source };
        for e in fs::read_dir(SHM_DIR).map_err(io("listing"))? {
            let e = e.map_err(io("listing"))?;
            if !e.file_name().to_string_lossy().starts_with(&self.prefix) {
                continue;
            }
            let path = e.path();
            let m = match fs::symlink_metadata(&path) {
                Ok(m) => m,
                // Removed meanwhile (a node of ours ended).
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => continue,
                Err(source) => return Err(DomainError::Io { what: "reading", path: show(&path), source }),
            };
            self.owned_private_file(&path, &m)?;
        }
        Ok(())
    }

    /// One segment file: ours (else refused), and owner-only (made so when it is ours).
    fn owned_private_file(&self, path: &Path, m: &fs::Metadata) -> Result<(), DomainError> {
        if m.uid() != self.uid {
            return Err(DomainError::ForeignOwner {
                path: show(path),
                owner: m.uid(),
                me: self.uid,
                fix: "it was planted in /dev/shm under this user's prefix; only root can remove it \
                      (`sudo rm` it), or set QUADSTEP_IOX_ROOT and run as another user"
                    .into(),
            });
        }
        if m.mode() & 0o077 != 0 {
            let keep = m.mode() & 0o700;
            fs::set_permissions(path, fs::Permissions::from_mode(keep)).map_err(|source| DomainError::Io {
                what: "making owner-only",
                path: show(path),
                source,
            })?;
        }
        Ok(())
    }

    /// Creates the management segment owner-only before iceoryx2 would create it world-writable:
    /// write-only while it is filled (iceoryx2 waits for a segment it cannot read), then 0600.
    fn mgmt_segment_owner_only(&self) -> Result<(), DomainError> {
        let path = self.mgmt_segment();
        let err = |what| {
            let p = show(&path);
            move |source| DomainError::Io { what, path: p, source }
        };
        match OpenOptions::new().write(true).create_new(true).mode(0o200).open(&path) {
            Ok(mut f) => {
                f.write_all(&MGMT_SEGMENT_INIT).map_err(err("initialising"))?;
                f.set_permissions(fs::Permissions::from_mode(0o600)).map_err(err("making owner-only"))?;
                Ok(())
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => self.existing_mgmt_segment(&path),
            Err(e) => Err(err("creating")(e)),
        }
    }

    /// A management segment that exists: ours and owner-only; one still write-only after
    /// [`INIT_WAIT`] was left half-made by a process that died and is initialised again.
    fn existing_mgmt_segment(&self, path: &Path) -> Result<(), DomainError> {
        let err = |what| {
            let p = show(path);
            move |source| DomainError::Io { what, path: p, source }
        };
        let start = Instant::now();
        loop {
            let m = fs::symlink_metadata(path).map_err(err("reading"))?;
            self.owned_private_file(path, &m)?;
            if m.mode() & 0o400 != 0 {
                return Ok(());
            }
            if start.elapsed() > INIT_WAIT {
                let mut f = OpenOptions::new().write(true).open(path).map_err(err("opening"))?;
                f.write_all(&MGMT_SEGMENT_INIT).map_err(err("initialising"))?;
                f.set_permissions(fs::Permissions::from_mode(0o600)).map_err(err("making owner-only"))?;
                return Ok(());
            }
            // Our other process is filling it in (16 bytes): start-up, not the tick path.
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// A directory that exists (created 0700 when absent), is a real directory, is `uid`'s and 0700.
fn private_dir(path: &Path, uid: u32) -> Result<(), DomainError> {
    match DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(source) => return Err(DomainError::Io { what: "creating", path: show(path), source }),
    }
    check_private_dir(path, uid)
}

/// A directory that is a real directory, is `uid`'s and 0700 (nothing is changed).
fn check_private_dir(path: &Path, uid: u32) -> Result<(), DomainError> {
    let m =
        fs::symlink_metadata(path).map_err(|source| DomainError::Io { what: "reading", path: show(path), source })?;
    if !m.file_type().is_dir() {
        return Err(DomainError::NotADirectory { path: show(path) });
    }
    if m.uid() != uid {
        return Err(DomainError::ForeignOwner {
            path: show(path),
            owner: m.uid(),
            me: uid,
            fix: format!(
                "run as uid {}, or set {ROOT_ENV} to a directory only you can write (e.g. under $HOME)",
                m.uid()
            ),
        });
    }
    let mode = m.mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(DomainError::OpenDirectory { path: show(path), mode });
    }
    Ok(())
}

fn show(p: &Path) -> String {
    p.display().to_string()
}

impl From<DomainError> for runtime::link::TransportError {
    fn from(e: DomainError) -> Self {
        runtime::link::TransportError::Link(Box::new(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("qs-domain-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn the_directories_are_created_owner_only() {
        let base = scratch("create");
        let d = Domain::at(base.clone(), euid());
        private_dir(&d.base, d.uid).unwrap();
        private_dir(&d.root, d.uid).unwrap();
        for p in [&d.base, &d.root] {
            let m = fs::metadata(p).unwrap();
            assert_eq!(m.mode() & 0o777, 0o700, "{}", p.display());
        }
        fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn an_open_directory_is_refused_with_the_fix() {
        let base = scratch("open");
        DirBuilder::new().mode(0o755).create(&base).unwrap();
        fs::set_permissions(&base, fs::Permissions::from_mode(0o755)).unwrap();
        let e = private_dir(&base, euid()).unwrap_err();
        assert!(matches!(e, DomainError::OpenDirectory { mode: 0o755, .. }), "{e}");
        assert!(e.to_string().contains("chmod 700"), "{e}");
        fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn a_symbolic_link_is_refused() {
        let base = scratch("link");
        std::os::unix::fs::symlink("/tmp", &base).unwrap();
        let e = private_dir(&base, euid()).unwrap_err();
        assert!(matches!(e, DomainError::NotADirectory { .. }), "{e}");
        fs::remove_file(base).unwrap();
    }

    #[test]
    fn a_directory_of_another_user_is_refused_naming_the_owner() {
        let base = scratch("foreign");
        DirBuilder::new().mode(0o700).create(&base).unwrap();
        // The same directory judged as if we were another uid.
        let other = euid() + 4242;
        let e = private_dir(&base, other).unwrap_err();
        match &e {
            DomainError::ForeignOwner { owner, me, fix, .. } => {
                assert_eq!((*owner, *me), (euid(), other));
                assert!(fix.contains(ROOT_ENV), "{fix}");
            }
            _ => panic!("{e}"),
        }
        fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn the_prefix_and_the_segment_name_are_the_users() {
        let d = Domain::at(PathBuf::from("/tmp/x"), 1234);
        assert_eq!(d.prefix, "qs1234_");
        assert_eq!(d.root, PathBuf::from("/tmp/x/iceoryx2"));
        assert_eq!(
            d.mgmt_segment(),
            PathBuf::from("/dev/shm/qs1234_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt")
        );
    }

    #[test]
    fn the_segment_init_carries_iceoryx2s_version() {
        assert_eq!(u64::from_ne_bytes(MGMT_SEGMENT_INIT[..8].try_into().unwrap()), 0x0000_0000_000a_0000);
        assert_eq!(MGMT_SEGMENT_INIT[8..], [0; 8]);
    }
}
