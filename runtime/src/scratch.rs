//! Temporary folders named after the process that made them, `<prefix><pid>-<what>` in the
//! temp dir, so that a run that was interrupted (or a test that failed and kept its folder)
//! leaves nothing for good: the next one removes the folders whose process is gone.

use std::path::{Path, PathBuf};

/// `<temp dir>/<prefix><this pid>-<what>`, created empty, after removing the folders of
/// `prefix` whose process runs no more.
pub fn fresh(prefix: &str, what: &str) -> std::io::Result<PathBuf> {
    remove_orphans(prefix);
    let dir = std::env::temp_dir().join(format!("{prefix}{}-{what}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// Removes the folders `<prefix><pid>-…` of the temp dir whose process `pid` is gone.
pub fn remove_orphans(prefix: &str) {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let pid = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok());
        if let Some(pid) = pid
            && pid != std::process::id()
            && !Path::new(&format!("/proc/{pid}")).exists()
        {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dead_processs_folder_goes_and_a_live_ones_stays() {
        let prefix = format!("eha-scratch-test-{}-", std::process::id());
        // No process has pid 4294967295; pid 1 always runs.
        let dead = std::env::temp_dir().join(format!("{prefix}4294967295-x"));
        let live = std::env::temp_dir().join(format!("{prefix}1-x"));
        std::fs::create_dir_all(&dead).unwrap();
        std::fs::create_dir_all(&live).unwrap();
        let mine = fresh(&prefix, "mine").unwrap();
        assert!(!dead.exists());
        assert!(live.exists() && mine.exists());
        std::fs::remove_dir_all(&live).unwrap();
        std::fs::remove_dir_all(&mine).unwrap();
    }
}
