//! `[process]`.

use serde::{Deserialize, Serialize};

use crate::*;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
}

/// How a reactive stage waits for its next sample (docs/design.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Busy-poll: lowest latency, one core at 100 %.
    Spin,
    /// Sleep through most of the expected gap, busy-poll around the expected arrival, then block.
    SpinThenBlock,
    /// Block on the publisher's event only.
    Block,
}

/// The rig file's `[process.<name>]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessConfig {
    pub restart: RestartPolicy,
    /// Restarts allowed with `on-failure` before the rig stops.
    pub max_restarts: u32,
    /// Delay before the first restart, s; doubled after each one.
    pub backoff: f64,
    /// Reactive stages only (the controller).
    pub wait: WaitStrategy,
    /// Real-time priority under SCHED_FIFO (1-99); absent: the normal scheduler.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sched_fifo: Option<u8>,
    /// CPUs the process may run on; empty: any.
    pub cpus: Vec<usize>,
    /// Lock all pages in memory (mlockall), so the loop never waits for a page-in.
    pub mlockall: bool,
    /// Touch this much stack at start so that the loop's stack pages are resident, KiB.
    pub prefault_stack_kib: u32,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            restart: RestartPolicy::Never,
            max_restarts: 3,
            backoff: 0.2,
            wait: WaitStrategy::SpinThenBlock,
            sched_fifo: None,
            cpus: Vec::new(),
            mlockall: false,
            prefault_stack_kib: 0,
        }
    }
}

impl ProcessConfig {
    pub fn validate(&self, stage: Stage) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: &str| ParamError {
            key: format!("process.{stage}.{key}"),
            value,
            allowed: allowed.into(),
        };
        if let Some(p) = self.sched_fifo
            && !(1..=99).contains(&p)
        {
            return Err(err("sched_fifo", p as f64, "1..=99"));
        }
        // The machine's CPUs, not this process's affinity: a stage validates its rig file again
        // after pinning itself (the law's constructor, `eha set`) and then sees only its own.
        // SAFETY: sysconf reads a system setting; no memory is passed.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        let cores = usize::try_from(online).unwrap_or(1).max(1);
        if let Some(&c) = self.cpus.iter().find(|c| **c >= cores) {
            return Err(err(
                "cpus",
                c as f64,
                &format!("CPU numbers 0..={} on this machine", cores - 1),
            ));
        }
        if self.prefault_stack_kib > 7 * 1024 {
            return Err(err(
                "prefault_stack_kib",
                self.prefault_stack_kib as f64,
                "<= 7168 KiB (the main thread's stack is 8 MiB)",
            ));
        }
        if !(self.backoff.is_finite() && self.backoff >= 0.0) {
            return Err(err("backoff", self.backoff, ">= 0 s"));
        }
        // A restarted station would start a new plant, or a new DAQ session, at tick 0 in the
        // middle of a run's log.
        if stage.is_station() && self.restart == RestartPolicy::OnFailure {
            return Err(err(
                "restart",
                f64::NAN,
                "\"never\": the station is the run's clock, and the run ends with it",
            ));
        }
        Ok(())
    }
}

/// The rig file's `[stage.<name>]`: an observer of the user's, started after the station and
/// stopped before the recorder, with a restart policy like a built-in stage's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// The program and its arguments; `eha up` adds the run's rig file and `--out DIR`.
    pub command: Vec<String>,
    pub restart: RestartPolicy,
    /// Restarts allowed with `on-failure`; past them the rig runs on without it.
    pub max_restarts: u32,
    /// Delay before the first restart, s; doubled after each one.
    pub backoff: f64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        let p = ProcessConfig::default();
        Self {
            command: Vec::new(),
            restart: p.restart,
            max_restarts: p.max_restarts,
            backoff: p.backoff,
        }
    }
}

/// The rule for an observer's name, in messages.
pub const OBSERVER_NAME_RULE: &str = "1-31 characters of [a-z0-9_-]";

impl ObserverConfig {
    pub fn validate(&self, name: &str) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: &str| ParamError {
            key: format!("stage.{name}{key}"),
            value,
            allowed: allowed.into(),
        };
        if Stage::from_name(name).is_some() {
            return Err(err(
                "",
                f64::NAN,
                &format!(
                    "a name of its own: {name} is a built-in stage ({})",
                    Stage::names()
                ),
            ));
        }
        let ok = |c: char| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-';
        if name.is_empty() || name.len() > 31 || !name.chars().all(ok) {
            return Err(err("", f64::NAN, OBSERVER_NAME_RULE));
        }
        if self.command.first().is_none_or(|p| p.trim().is_empty()) {
            return Err(err(
                ".command",
                f64::NAN,
                "a program and its arguments, e.g. [\"./my-monitor\"]",
            ));
        }
        if !(self.backoff.is_finite() && self.backoff >= 0.0) {
            return Err(err(".backoff", self.backoff, ">= 0 s"));
        }
        Ok(())
    }
}
