//! Child processes of a command that runs a rig (`eha up`'s stages, `eha study`'s runs).

use std::os::unix::process::CommandExt;
use std::process::Command;

/// Gives `cmd` its own process group, so that a Ctrl-C in the terminal reaches only this
/// process, which stops its children in order; and has the kernel signal the child if this
/// process dies ([`PARENT_GONE`](eha_rig::shutdown::PARENT_GONE), PR_SET_PDEATHSIG), so that
/// none is left running and each stops gracefully. Not SIGTERM: the kernel may send it more
/// than once, and a second SIGTERM ends an `eha` command at once.
pub fn tied_to_this_process(cmd: &mut Command) -> &mut Command {
    cmd.process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            let signal = eha_rig::shutdown::PARENT_GONE as libc::c_ulong;
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}
