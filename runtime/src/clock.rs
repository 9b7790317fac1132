//! Monotonic time in nanoseconds and absolute sleeps (`clock_nanosleep`, TIMER_ABSTIME), so that
//! ticks are paced against an absolute schedule and do not drift with the work done in each.

/// CLOCK_MONOTONIC, ns.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `t_ns` (returns at once if it has).
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: plain syscall with a timespec we own; EINTR is retried.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// CPU time (user + system) this process has used, s.
pub fn cpu_time_s() -> f64 {
    // SAFETY: getrusage fills the struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// Puts this thread (and the threads it starts later) in the SCHED_IDLE class: it runs only on
/// a core nothing else wants and never preempts the loop when it wakes up. For stages that
/// may fall behind (the viewer). Any process may lower itself; returns false if refused.
pub fn idle_priority() -> bool {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler on this thread with a parameter we own.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) == 0 }
}

/// Puts every thread of this process back in the normal class (SCHED_OTHER), undoing
/// [`idle_priority`] for the threads started since. A stage at idle priority calls it once the
/// loop has stopped, so that what it still has to do (drain its queues, close a file) is not
/// starved by whatever else keeps the cores busy. Leaving SCHED_IDLE needs CAP_SYS_NICE or an
/// RLIMIT_NICE of 20; returns false if any thread was refused.
pub fn normal_priority() -> bool {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return false;
    };
    let param = libc::sched_param { sched_priority: 0 };
    let mut all = true;
    for tid in tasks.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok()) {
        // SAFETY: sched_setscheduler on a thread of this process with a parameter we own.
        let ok = unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &param) == 0 };
        // A thread that ended since the listing needs nothing.
        all &= ok || std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
    }
    all
}

/// Asks the kernel for 1 ns timer slack on this thread (the default 50 µs would be added to
/// every sleep of a 200 µs tick). Returns false if refused.
pub fn tight_timer_slack() -> bool {
    // SAFETY: prctl with an integer argument; no memory is passed.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) == 0 }
}

/// One pause of a polling loop that has waited `waited_ns`: a CPU spin hint for the first
/// 20 µs (an answer from another core comes within a few), then `sched_yield`, so that a peer
/// on the same core (two cores, three busy processes) can produce what is being waited for.
/// Yielding after 1 µs instead made the lockstep loop 30-40 % slower: each yield is a system
/// call, and one that hands the core to the recorder or viewer costs a scheduler slice.
pub fn poll_pause(waited_ns: u64) {
    if waited_ns < 20_000 {
        std::hint::spin_loop();
    } else {
        std::thread::yield_now();
    }
}

/// Sleeps until `t_ns − spin_ns`, then busy-waits until `t_ns`.
pub fn wait_until_ns(t_ns: u64, spin_ns: u64) {
    if spin_ns < t_ns {
        sleep_until_ns(t_ns - spin_ns);
    }
    while now_ns() < t_ns {
        std::hint::spin_loop();
    }
}

/// Moves a paced loop's ticks away from a stall of the machine that comes at the same tick
/// phase again and again.
///
/// On this class of VM the host takes each vCPU away for 15-20 µs once every millisecond, at one
/// phase of CLOCK_MONOTONIC on both vCPUs that drifts by ~5 µs a second against it. A 5 kHz loop
/// whose round trips meet the stall meets it every 5th tick for seconds on end, and those
/// round trips alone are its p99. When more than [`PhaseGuard::SLOW_IN_BLOCK`] of a block of
/// [`PhaseGuard::BLOCK`] round trips are slow (over twice the block's median + 2 µs), the guard
/// says to move the schedule by half a tick: a stall whose period is a multiple of the tick
/// then falls half-way between two ticks' round trips, as far from both as it can be, and
/// drifts back only after ~15 s. A move costs one tick half a tick longer and changes no
/// number the loop computes (the ticks keep their nominal times). A loop whose slow round trips
/// come at random (a socket's wake-ups, a loaded machine) may move now and then, to no gain;
/// one without slow round trips (a real-time kernel) never moves.
///
/// A move that does not help (the next block is slow again: the stall is wider than half a
/// tick, or not periodic; measured once here, ~50 µs stalls over 150 µs of each millisecond)
/// makes the guard wait 1, 2, 4 ... up to [`PhaseGuard::MAX_WAIT`] slow blocks before it moves
/// again, so that it does not move the schedule every block to no end; a clean block ends the
/// waiting.
pub struct PhaseGuard {
    tick_ns: u64,
    moves: u64,
    block: Vec<u64>,
    warm: bool,
    /// The last judged block ended in a move.
    moved: bool,
    /// Slow blocks to let pass before the next move, and what the next wait will be.
    wait: u32,
    backoff: u32,
}

impl PhaseGuard {
    /// The guard of a loop ticking every `tick_ns`.
    pub fn new(tick_ns: u64) -> Self {
        Self {
            tick_ns,
            moves: 0,
            block: Vec::with_capacity(Self::BLOCK),
            warm: false,
            moved: false,
            wait: 0,
            backoff: 1,
        }
    }

    /// How often the schedule moved.
    pub fn moves(&self) -> u64 {
        self.moves
    }

    /// What the moves add to the schedule, ns: half a tick each.
    pub fn offset_ns(&self) -> u64 {
        self.moves * (self.tick_ns / 2)
    }

    /// The rule that moves the schedule, for reports.
    pub fn rule() -> String {
        format!(
            "over {} of {} round trips slow",
            Self::SLOW_IN_BLOCK,
            Self::BLOCK
        )
    }

    /// Round trips judged together: 100 ms at 5 kHz. The first block is not judged: a loop's
    /// first few dozen round trips are slow everywhere (cold caches, first page touches).
    pub const BLOCK: usize = 500;
    /// Slow round trips in a block that make the schedule move: 2 %, twice what p99 allows.
    pub const SLOW_IN_BLOCK: usize = 10;
    /// The longest wait between two moves that did not help, in blocks: 6.4 s at 5 kHz.
    pub const MAX_WAIT: u32 = 64;
    const MARGIN_NS: u64 = 2_000;

    /// Counts one round trip, ns; true when it moved the schedule ([`PhaseGuard::offset_ns`]).
    /// Never allocates.
    pub fn observe(&mut self, rtt_ns: u64) -> bool {
        self.block.push(rtt_ns);
        if self.block.len() < Self::BLOCK {
            return false;
        }
        let (_, median, _) = self.block.select_nth_unstable(Self::BLOCK / 2);
        let slow_above = median.saturating_mul(2).saturating_add(Self::MARGIN_NS);
        let slow = self.block.iter().filter(|&&r| r > slow_above).count();
        self.block.clear();
        if !std::mem::replace(&mut self.warm, true) {
            return false;
        }
        if slow <= Self::SLOW_IN_BLOCK {
            self.moved = false;
            self.wait = 0;
            self.backoff = 1;
            return false;
        }
        if self.moved {
            // The move did not take the round trips away from what slows them.
            self.moved = false;
            self.wait = self.backoff - 1;
            self.backoff = (self.backoff * 2).min(Self::MAX_WAIT);
            return false;
        }
        if self.wait > 0 {
            self.wait -= 1;
            return false;
        }
        self.moved = true;
        self.moves += 1;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Round trips of 3 µs for `n` ticks, tick `i` lasting `slow(i, moves so far)` instead
    /// when that says so: the ticks at which the guard moves the schedule.
    fn moves_with(n: usize, slow: impl Fn(usize, usize) -> Option<u64>) -> Vec<usize> {
        let mut guard = PhaseGuard::new(200_000);
        let mut moved = Vec::new();
        for i in 0..n {
            if guard.observe(slow(i, moved.len()).unwrap_or(3_000)) {
                moved.push(i);
            }
        }
        assert_eq!(guard.moves(), moved.len() as u64);
        assert_eq!(guard.offset_ns(), moved.len() as u64 * 100_000);
        moved
    }

    /// Every `every`-th round trip `slow_ns` long, whatever the guard does.
    fn moves(n: usize, every: usize, slow_ns: u64) -> usize {
        moves_with(n, |i, _| (i.is_multiple_of(every)).then_some(slow_ns)).len()
    }

    const B: usize = PhaseGuard::BLOCK;

    #[test]
    fn a_stall_at_every_fifth_tick_moves_the_schedule_away_from_it() {
        // 5 kHz against a 1 kHz stall of 18 µs that a move takes away: 100 slow round trips
        // in a block of 500. The first block is not judged; the second ends in the move.
        let stall = |i: usize, moves: usize| (moves == 0 && i.is_multiple_of(5)).then_some(21_000);
        assert_eq!(moves_with(10 * B, stall), vec![2 * B - 1]);
        // The stall drifts back onto the round trips 20 blocks later: the guard moves at once.
        let back = |i: usize, moves: usize| {
            (i.is_multiple_of(5) && (moves == 0 || (moves == 1 && i >= 20 * B))).then_some(21_000)
        };
        assert_eq!(moves_with(30 * B, back), vec![2 * B - 1, 20 * B + B - 1]);
    }

    #[test]
    fn moves_that_do_not_help_come_less_and_less_often() {
        // A stall the moves cannot escape, for 200 blocks: moves after 1, 2, 4 ... 64 slow
        // blocks, instead of after every block.
        let at: Vec<usize> = moves_with(200 * B, |i, _| (i.is_multiple_of(5)).then_some(21_000))
            .iter()
            .map(|i| (i + 1) / B)
            .collect();
        assert_eq!(at, vec![2, 4, 7, 12, 21, 38, 71, 136]);
    }

    #[test]
    fn scattered_or_mildly_slow_round_trips_do_not_move_it() {
        // 1 in 100 slow (5 per block, the p99 itself), and round trips only 2 µs above the rest.
        assert_eq!(moves(20 * B, 100, 50_000), 0);
        assert_eq!(moves(20 * B, 5, 5_000), 0);
        // A block that is not complete is not judged.
        assert_eq!(moves(B - 1, 2, 50_000), 0);
    }

    /// A thread started at idle priority inherits it; `normal_priority` returns every thread
    /// to the normal class where the process may leave SCHED_IDLE (CAP_SYS_NICE or
    /// RLIMIT_NICE ≥ 20).
    #[test]
    fn normal_priority_undoes_idle_priority_in_every_thread() {
        use std::sync::mpsc;
        let policy = |tid: i32| unsafe { libc::sched_getscheduler(tid) };
        let tid = || unsafe { libc::syscall(libc::SYS_gettid) } as i32;
        let (tids_tx, tids_rx) = mpsc::channel();
        let (done_tx, done_rx) = mpsc::channel::<()>();
        let idle = std::thread::spawn(move || {
            assert!(idle_priority());
            let tx = tids_tx.clone();
            let child = std::thread::spawn(move || {
                tx.send(tid()).unwrap();
                done_rx.recv().unwrap();
            });
            tids_tx.send(tid()).unwrap();
            child.join().unwrap();
        });
        let tids = [tids_rx.recv().unwrap(), tids_rx.recv().unwrap()];
        for t in tids {
            assert_eq!(policy(t), libc::SCHED_IDLE, "thread {t}");
        }
        let mut nice = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        unsafe { libc::getrlimit(libc::RLIMIT_NICE, &mut nice) };
        const CAP_SYS_NICE: u32 = 23;
        let caps = std::fs::read_to_string("/proc/self/status").unwrap();
        let effective = caps
            .lines()
            .find_map(|l| l.strip_prefix("CapEff:"))
            .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
            .unwrap();
        let privileged = effective & (1 << CAP_SYS_NICE) != 0 || nice.rlim_cur >= 20;
        assert_eq!(normal_priority(), privileged);
        if privileged {
            for t in tids {
                assert_eq!(policy(t), libc::SCHED_OTHER, "thread {t}");
            }
        }
        done_tx.send(()).unwrap();
        idle.join().unwrap();
    }

    #[test]
    fn sleeps_do_not_return_early() {
        let t0 = now_ns();
        sleep_until_ns(t0 + 2_000_000);
        assert!(now_ns() >= t0 + 2_000_000);
        wait_until_ns(now_ns() + 500_000, 200_000);
        assert!(now_ns() > t0 + 2_500_000);
    }
}
