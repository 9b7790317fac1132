//! Process locks: one process at a time plays a part of a rig id.

use super::*;

/// A part of a rig that one process at a time may play for a rig id: two launchers, two
/// stations (two clock masters, each driving the actuator) or two controllers of one id would
/// publish into each other's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Launcher,
    Station,
    Controller,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Launcher => "launcher",
            Role::Station => "station",
            Role::Controller => "controller",
        }
    }
}

/// A role of a rig id held for as long as this process lives: an exclusive `flock` on
/// `<iceoryx2 root>/<prefix>eha-<rig-id>.<role>.lock`. The kernel drops it when the process
/// ends, however it ends, so a killed stage leaves nothing held; the file keeps the holder's
/// pid for the one refused. `eha clean` removes the files nobody holds
/// ([`remove_free_locks`]); a claim counts only once its lock is on the file the path names.
pub struct RoleLock {
    _file: std::fs::File,
}

/// Who holds a role.
pub enum Claim {
    Ours(RoleLock),
    /// Another process; its pid, once it has written it.
    Theirs(Option<i32>),
}

pub fn lock_path(rig_id: &str, role: Role) -> Result<std::path::PathBuf, BusError> {
    let config = iox_config()?;
    let dir = std::path::PathBuf::from(config.global.root_path().to_string());
    // A rig id has no '.', so no id's lock can be another id's.
    Ok(dir.join(format!(
        "{}eha-{rig_id}.{}.lock",
        config.global.prefix,
        role.name()
    )))
}

/// Brief holds by others (a cleaner, a launcher's probe) are waited out this many times, 1 ms
/// apart, before a held role is reported as taken.
const CLAIM_TRIES: u32 = 5;

pub fn claim(rig_id: &str, role: Role) -> Result<Claim, BusError> {
    use std::io::{Read, Seek, Write};
    use std::os::unix::fs::DirBuilderExt;
    let path = lock_path(rig_id, role)?;
    let io = |cause| BusError::Lock {
        path: path.display().to_string(),
        cause,
    };
    if let Some(dir) = path.parent() {
        // The mode iceoryx2 gives the folders it makes there.
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o750)
            .create(dir)
            .map_err(io)?;
    }
    let mut tries = 0;
    loop {
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        let locked = try_lock(&file).map_err(io)?;
        // A cleaner may have removed the file between our open and our lock: then what we
        // hold (or were refused) is an orphan inode, and the path names another file or none.
        if !names(&path, &file) {
            continue;
        }
        if locked {
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            write!(file, "{}", std::process::id()).map_err(io)?;
            return Ok(Claim::Ours(RoleLock { _file: file }));
        }
        tries += 1;
        if tries == CLAIM_TRIES {
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            return Ok(Claim::Theirs(text.trim().parse().ok()));
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// An exclusive `flock` without waiting: `Ok(false)` if another holds it.
pub(crate) fn try_lock(file: &std::fs::File) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor the caller owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.kind() == std::io::ErrorKind::WouldBlock {
        Ok(false)
    } else {
        Err(e)
    }
}

/// Whether `path` still names the open `file`.
pub(crate) fn names(path: &std::path::Path, file: &std::fs::File) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(path), file.metadata()) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Removes the lock files of this prefix that no process holds (each under its own lock, so
/// that a holder is never unseated). Returns how many were removed.
pub fn remove_free_locks() -> Result<usize, BusError> {
    let config = iox_config()?;
    let dir = std::path::PathBuf::from(config.global.root_path().to_string());
    remove_free_locks_in(&dir, &format!("{}eha-", config.global.prefix))
}

/// [`remove_free_locks`] for the files in `dir` whose names start with `start`.
pub(crate) fn remove_free_locks_in(dir: &std::path::Path, start: &str) -> Result<usize, BusError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(cause) => {
            return Err(BusError::Lock {
                path: dir.display().to_string(),
                cause,
            });
        }
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(start) && name.ends_with(".lock")) {
            continue;
        }
        let path = entry.path();
        let Ok(file) = std::fs::File::open(&path) else {
            continue;
        };
        if try_lock(&file).unwrap_or(false)
            && names(&path, &file)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    Ok(removed)
}

/// [`claim`] for a stage: another holder is an error that names it.
pub fn hold(rig_id: &str, role: Role) -> Result<RoleLock, BusError> {
    match claim(rig_id, role)? {
        Claim::Ours(lock) => Ok(lock),
        Claim::Theirs(pid) => Err(BusError::Taken {
            rig_id: rig_id.into(),
            role: role.name(),
            holder: pid.map_or("it is starting".into(), |p| format!("pid {p}")),
        }),
    }
}
