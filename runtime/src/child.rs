//! Child processes of a command that runs a rig (`eha up`'s stages, `eha study`'s and `eha
//! bench`'s runs): how they are started, and what /proc says of them.

use std::os::unix::process::CommandExt;
use std::process::Command;

/// Gives `cmd` its own process group, so that a Ctrl-C in the terminal reaches only this
/// process, which stops its children in order; and has the kernel signal the child if this
/// process dies ([`PARENT_GONE`](eha_bus::shutdown::PARENT_GONE), PR_SET_PDEATHSIG), so that
/// none is left running and each stops gracefully. Not SIGTERM: the kernel may send it more
/// than once, and a second SIGTERM ends an `eha` command at once.
pub fn tied_to_this_process(cmd: &mut Command) -> &mut Command {
    cmd.process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            let signal = eha_bus::shutdown::PARENT_GONE as libc::c_ulong;
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

/// What /proc says of a process (`eha status`, the launcher's check for a stopped stage,
/// the benches' memory readings).
pub struct ProcStat {
    /// The state letter: `R`, `S`, `D`, `T` (stopped), `t` (stopped by a tracer), `Z`, ...
    pub state: char,
    /// CPU time, s.
    pub cpu_s: f64,
    /// Resident memory, bytes.
    pub rss_bytes: u64,
}

pub fn proc_stat(pid: u32) -> Option<ProcStat> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which may hold spaces: state is field 3.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let state = f.first()?.chars().next()?;
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let rss_pages: u64 = f.get(21)?.parse().ok()?;
    // SAFETY: as above.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(1) as u64;
    Some(ProcStat {
        state,
        cpu_s: ticks / hz,
        rss_bytes: rss_pages * page,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_stat_reads_this_process_and_none_for_a_gone_one() {
        let me = proc_stat(std::process::id()).unwrap();
        // The process's state is its main thread's: the test harness's waits for this test.
        assert!("RS".contains(me.state), "{}", me.state);
        assert!(me.rss_bytes > 1 << 20, "{}", me.rss_bytes);
        assert!(me.cpu_s >= 0.0);
        // Past the kernel's largest pid.
        assert!(proc_stat(u32::MAX).is_none());
    }
}
