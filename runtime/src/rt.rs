//! Real-time settings of a stage process (`[process.<stage>]`): SCHED_FIFO priority, CPU
//! affinity, mlockall and a prefaulted stack. Each is applied at start and reported; one that
//! the system does not permit is a warning, and the stage runs on without it (a desktop is not
//! an RT machine, and a rig that refuses to start there helps no one).

use eha_config::ProcessConfig;

/// What was applied, and what was not with the reason.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct RtReport {
    pub applied: Vec<String>,
    pub refused: Vec<String>,
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies `cfg` to the calling process and logs the outcome under `stage`.
pub fn apply(stage: &str, cfg: &ProcessConfig) -> RtReport {
    let mut r = RtReport::default();
    if !cfg.cpus.is_empty() {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays inside it for
        // numbers below CPU_SETSIZE (checked); the call reads the set only.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in &cfg.cpus {
                if c < libc::CPU_SETSIZE as usize {
                    libc::CPU_SET(c, &mut set);
                }
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        let what = format!("CPUs {:?}", cfg.cpus);
        if ok {
            r.applied.push(what);
        } else {
            r.refused.push(format!("{what}: {}", errno()));
        }
    }
    if cfg.mlockall {
        // SAFETY: plain system call with constant flags.
        let ok = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0;
        if ok {
            r.applied.push("mlockall".into());
        } else {
            r.refused.push(format!("mlockall: {}", errno()));
        }
    }
    if cfg.prefault_stack_kib > 0 {
        prefault_stack(cfg.prefault_stack_kib as usize);
        r.applied.push(format!(
            "{} KiB of stack prefaulted",
            cfg.prefault_stack_kib
        ));
    }
    if let Some(prio) = cfg.sched_fifo {
        let param = libc::sched_param {
            sched_priority: prio as i32,
        };
        // SAFETY: valid sched_param for the calling process.
        let ok = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
        let what = format!("SCHED_FIFO {prio}");
        if ok {
            r.applied.push(what);
        } else {
            r.refused.push(format!("{what}: {}", errno()));
        }
    }
    // On stdout: the launcher passes a stage's stdout through, so the operator sees it.
    for a in &r.applied {
        println!("{stage}: real-time setting applied: {a}");
    }
    for w in &r.refused {
        tracing::warn!("{stage}: real-time setting not permitted, running without it: {w}");
    }
    r
}

/// Touches `kib` KiB of stack below the caller, 16 KiB per frame, so that the pages are
/// resident (and, after mlockall, locked) before the loop needs them.
fn prefault_stack(kib: usize) {
    #[inline(never)]
    fn touch(frames: usize) {
        let mut page = [0u8; 16 * 1024];
        std::hint::black_box(&mut page);
        if frames > 1 {
            touch(frames - 1);
        }
        std::hint::black_box(&page);
    }
    touch(kib.div_ceil(16));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Settings the machine refuses are reported, not fatal; those it allows are applied.
    #[test]
    fn settings_are_applied_or_reported() {
        let cfg = ProcessConfig {
            cpus: vec![0],
            prefault_stack_kib: 256,
            ..Default::default()
        };
        let r = apply("test", &cfg);
        assert_eq!(r.applied.len() + r.refused.len(), 2, "{r:?}");
        assert!(r.applied.iter().any(|a| a.contains("256 KiB")));
        let bad = ProcessConfig {
            cpus: vec![libc::CPU_SETSIZE as usize - 1],
            ..Default::default()
        };
        let r = apply("test", &bad);
        assert_eq!(r.refused.len(), 1, "{r:?}");
        assert!(r.refused[0].contains("CPUs"));
    }
}
