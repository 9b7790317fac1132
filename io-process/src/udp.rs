//! The UDP DAQ backend: the DAQ samples on its own clock and sends an input frame per sample;
//! the io station answers each with an output frame. Silence, malformed frames and unsafe
//! readings are counted and, where they matter, trip the station.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use eha_bus::shutdown::Shutdown;
use eha_config::{IoConfig, RigFile};
use eha_msg::{Backend, Reading};
use eha_msg::{SensorSample, fault};
use serde::{Deserialize, Serialize};

use crate::protocol::{InputFrame, OutputFrame, Reject, outputs};
use crate::{sample_from_counts, to_counts};

/// What the link saw, for `io.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LinkStats {
    pub frames: u64,
    pub rejected_short: u64,
    pub rejected_long: u64,
    pub rejected_magic: u64,
    pub rejected_version: u64,
    /// Frames of this version whose `kind` is not an input frame's (an output frame sent
    /// back, say).
    #[serde(default)]
    pub rejected_kind: u64,
    pub rejected_crc: u64,
    /// Well-formed frames from an address other than the DAQ's.
    pub rejected_sender: u64,
    /// Frames whose sequence number skipped ahead (samples the DAQ sent that never arrived).
    pub lost: u64,
    /// Frames overtaken by a newer one while the station was late; the station acts on the
    /// newest sample only, so that a backlog never becomes a permanent delay in the loop.
    pub stale: u64,
    /// Times the DAQ fell silent for `silence_ticks` (in lockstep: `station.lockstep_timeout`).
    pub silences: u64,
    pub outputs: u64,
}

impl LinkStats {
    /// Why a station that never got a frame got none, for the one line it ends with.
    pub fn never_heard(&self, cfg: &eha_config::IoConfig, waited_s: f64) -> String {
        let rejected: Vec<String> = [
            (
                self.rejected_sender,
                "from an address other than station.io.device",
            ),
            (self.rejected_version, "of another protocol version"),
            (self.rejected_kind, "not input frames (another kind)"),
            (self.rejected_magic, "without the protocol's magic"),
            (self.rejected_crc, "with a bad CRC"),
            (self.rejected_short, "too short"),
            (self.rejected_long, "too long"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, why)| format!("{n} {why}"))
        .collect();
        let rejected = if rejected.is_empty() {
            String::new()
        } else {
            format!(" (datagrams rejected: {})", rejected.join(", "))
        };
        format!(
            "no input frame from the DAQ in {waited_s} s{rejected}: the station listens on {} for frames from {}; is the board powered, running and sending there?",
            cfg.bind, cfg.device
        )
    }

    pub fn rejected(&self) -> u64 {
        self.rejected_short
            + self.rejected_long
            + self.rejected_magic
            + self.rejected_version
            + self.rejected_kind
            + self.rejected_crc
            + self.rejected_sender
    }
}

pub struct UdpDaq {
    socket: UdpSocket,
    device: SocketAddr,
    cfg: IoConfig,
    i_max: f64,
    silence: Duration,
    /// How long the station waits for the DAQ's first frame (`station.connect_timeout`), and
    /// the stop request that ends that wait.
    connect_timeout: Duration,
    shutdown: Shutdown,
    last_input: Option<u32>,
    t0_ns: Option<u64>,
    last_sample: SensorSample,
    safe: bool,
    pub stats: LinkStats,
}

impl UdpDaq {
    /// The link of `rig`'s io station. In `lockstep` the board sends its next sample only when
    /// it has the answer, so silence is measured against `station.lockstep_timeout`, as the
    /// station's own wait for a command is: a stalled process is not a dead board there.
    pub fn open(rig: &RigFile, lockstep: bool, shutdown: &Shutdown) -> std::io::Result<Self> {
        let cfg = rig.station.io.clone();
        let socket = UdpSocket::bind(&cfg.bind)?;
        let device: SocketAddr = cfg
            .device
            .parse()
            .map_err(|e| std::io::Error::new(ErrorKind::InvalidInput, format!("{e}")))?;
        let silence = Duration::from_secs_f64(if lockstep {
            rig.station.lockstep_timeout
        } else {
            rig.rig.ts * cfg.silence_ticks as f64
        });
        // Non-blocking, waited on with ppoll: one socket serves both "wait for the next frame"
        // and "is a newer one already queued?".
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            device,
            i_max: rig.i_max(),
            silence,
            connect_timeout: Duration::from_secs_f64(rig.station.connect_timeout),
            shutdown: shutdown.clone(),
            cfg,
            last_input: None,
            t0_ns: None,
            last_sample: SensorSample::default(),
            safe: false,
            stats: LinkStats::default(),
        })
    }

    /// Drops what queued before the run started.
    fn drain(&mut self) {
        let mut buf = [0u8; 2048];
        while self.socket.recv_from(&mut buf).is_ok() {}
    }

    /// The DAQ's first frame: it may take as long as the board takes to start, and a stop
    /// request ends the wait (the run then ends without a tick).
    fn first_frame(&mut self) -> Option<InputFrame> {
        const STOP_POLL: Duration = Duration::from_millis(50);
        let deadline = std::time::Instant::now() + self.connect_timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() || self.shutdown.requested() {
                return None;
            }
            if let Some(f) = self.next_frame(left.min(STOP_POLL)) {
                return Some(f);
            }
        }
    }

    /// The next valid input frame, or `None` after `patience` without one (at once for zero).
    fn next_frame(&mut self, patience: Duration) -> Option<InputFrame> {
        let mut buf = [0u8; 2048];
        let deadline = std::time::Instant::now() + patience;
        loop {
            let (n, from) = match self.socket.recv_from(&mut buf) {
                Ok(r) => r,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(std::time::Instant::now());
                    if left.is_zero() {
                        return None;
                    }
                    wait_readable(&self.socket, left);
                    continue;
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    tracing::error!("io: receive failed: {e}");
                    return None;
                }
            };
            match InputFrame::decode(&buf[..n]) {
                // A well-formed frame from anyone but the DAQ is not a sample of this rig.
                Ok(_) if from != self.device => self.stats.rejected_sender += 1,
                Ok(f) => {
                    self.stats.frames += 1;
                    return Some(f);
                }
                Err(Reject::Short) => self.stats.rejected_short += 1,
                Err(Reject::Long) => self.stats.rejected_long += 1,
                Err(Reject::Magic) => self.stats.rejected_magic += 1,
                Err(Reject::Version) => self.stats.rejected_version += 1,
                Err(Reject::Kind) => self.stats.rejected_kind += 1,
                Err(Reject::Crc) => self.stats.rejected_crc += 1,
            }
        }
    }

    fn send(&mut self, i_v: f64, dump: bool) {
        let frame = OutputFrame {
            seq: self.last_input.unwrap_or(0),
            dac: to_counts(
                &self.cfg.calibration.i_v,
                i_v.clamp(-self.i_max, self.i_max),
            ),
            outputs: if dump { outputs::DUMP_ENABLE } else { 0 },
        };
        match self.socket.send_to(&frame.encode(), self.device) {
            Ok(_) => self.stats.outputs += 1,
            Err(e) => tracing::error!("io: send to the DAQ failed: {e}"),
        }
    }
}

impl Backend for UdpDaq {
    fn read(&mut self, seq: u64, _t_ns: u64) -> Reading {
        // The first frame may take as long as the DAQ takes to start; after it, a gap of
        // `silence_ticks` is a dead or disconnected DAQ.
        if seq == 0 {
            // Frames that queued while the rig was starting are stale.
            self.drain();
        }
        let frame = if self.last_input.is_none() {
            self.first_frame()
        } else {
            self.next_frame(self.silence)
        };
        let Some(mut frame) = frame else {
            // Before the first frame: no DAQ at the other end (or one that sends elsewhere or
            // speaks another protocol: see `never_heard`), or a stop request. Nothing was ever
            // driven, and the run ends.
            let end = self.last_input.is_none();
            if !(end && self.shutdown.requested()) {
                self.stats.silences += 1;
            }
            // Keep the last values so the log shows where the actuator was.
            let mut sensor = self.last_sample;
            sensor.seq = seq;
            sensor.flags = 0;
            return Reading {
                sensor,
                truth: None,
                fault: fault::DAQ_SILENCE,
                end,
            };
        };
        let mut overtaken = 0;
        while let Some(newer) = self.next_frame(Duration::ZERO) {
            overtaken += 1;
            frame = newer;
        }
        self.stats.stale += overtaken;
        // The device's sequence number is the clock: the station's tick advances with it.
        let mut tick = seq;
        if let Some(prev) = self.last_input {
            let skipped = frame.seq.wrapping_sub(prev).wrapping_sub(1);
            // A jump backwards or by half the counter is a restarted board, not lost frames.
            if skipped < u32::MAX / 2 {
                tick += skipped as u64;
                self.stats.lost += (skipped as u64).saturating_sub(overtaken);
            }
        }
        self.last_input = Some(frame.seq);
        let t0 = *self.t0_ns.get_or_insert(frame.t_ns);
        let (sensor, faults) = sample_from_counts(
            tick,
            frame.t_ns.saturating_sub(t0),
            &frame.counts,
            &self.cfg.calibration,
        );
        self.last_sample = sensor;
        Reading {
            sensor,
            truth: None,
            fault: faults,
            end: false,
        }
    }

    fn write(&mut self, i_v: f64) {
        if self.safe {
            self.send(0.0, false);
        } else {
            self.send(i_v, true);
        }
    }

    fn safe(&mut self) {
        self.safe = true;
        self.send(0.0, false);
    }

    fn resume(&mut self) {
        self.safe = false;
    }

    fn has_truth(&self) -> bool {
        false
    }

    fn external_clock(&self) -> bool {
        true
    }
}

/// Sleeps until `socket` has a datagram or `timeout` passes (ppoll: nanosecond timeout, where
/// poll's milliseconds would be coarser than the silence limit).
fn wait_readable(socket: &UdpSocket, timeout: Duration) {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd {
        fd: socket.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{InputFrame, status};

    /// An io station's link and a board socket that plays the DAQ, on loopback ports the
    /// kernel picks.
    fn link() -> (UdpDaq, UdpSocket) {
        let board = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut rig = RigFile::default();
        rig.station.io.bind = "127.0.0.1:0".into();
        rig.station.io.device = board.local_addr().unwrap().to_string();
        let daq = UdpDaq::open(&rig, false, &Shutdown::never()).unwrap();
        board.connect(daq.socket.local_addr().unwrap()).unwrap();
        (daq, board)
    }

    fn send(board: &UdpSocket, seq: u32) {
        let f = InputFrame {
            seq,
            t_ns: seq as u64 * 200_000,
            status: status::ADC_OK,
            ..Default::default()
        };
        board.send(&f.encode()).unwrap();
    }

    /// Sends the frames `seqs`, then has the station read its tick `tick`; returns the tick
    /// the station moves to.
    fn read_after(daq: &mut UdpDaq, board: &UdpSocket, seqs: &[u32], tick: u64) -> u64 {
        for &s in seqs {
            send(board, s);
        }
        // Every datagram is queued on loopback before the read looks for newer ones.
        std::thread::sleep(Duration::from_millis(5));
        let r = daq.read(tick, 0);
        assert!(!r.end && r.fault == 0, "{r:?}");
        r.sensor.seq
    }

    #[test]
    fn a_skip_counts_lost_frames_and_moves_the_tick() {
        let (mut daq, board) = link();
        assert_eq!(read_after(&mut daq, &board, &[10], 1), 1);
        // 11 and 12 never arrived: the station's tick 2 is the DAQ's third sample on.
        assert_eq!(read_after(&mut daq, &board, &[13], 2), 4);
        assert_eq!((daq.stats.lost, daq.stats.stale), (2, 0));
    }

    #[test]
    fn overtaken_frames_are_stale_not_lost() {
        let (mut daq, board) = link();
        assert_eq!(read_after(&mut daq, &board, &[0], 1), 1);
        // The station was late: 1, 2 and 3 queued; it acts on 3 only.
        assert_eq!(read_after(&mut daq, &board, &[1, 2, 3], 2), 4);
        assert_eq!((daq.stats.lost, daq.stats.stale), (0, 2));
        // Overtaken and lost at once: 4 and 5 never came, 6 and 7 queued.
        assert_eq!(read_after(&mut daq, &board, &[6, 7], 5), 8);
        assert_eq!((daq.stats.lost, daq.stats.stale), (2, 3));
    }

    #[test]
    fn the_counter_wraps_without_a_loss() {
        let (mut daq, board) = link();
        for (tick, seq) in (1..).zip([u32::MAX - 1, u32::MAX, 0, 1]) {
            assert_eq!(read_after(&mut daq, &board, &[seq], tick), tick);
        }
        assert_eq!((daq.stats.lost, daq.stats.stale), (0, 0));
    }

    /// A board that restarts counts from 0 again: the ticks go on, and nothing counts as lost.
    #[test]
    fn a_restarted_board_is_not_a_loss() {
        let (mut daq, board) = link();
        assert_eq!(read_after(&mut daq, &board, &[70_000], 1), 1);
        assert_eq!(read_after(&mut daq, &board, &[70_001], 2), 2);
        assert_eq!(read_after(&mut daq, &board, &[0], 3), 3);
        assert_eq!(read_after(&mut daq, &board, &[1], 4), 4);
        assert_eq!((daq.stats.lost, daq.stats.stale), (0, 0));
        assert_eq!(daq.stats.frames, 4);
    }

    #[test]
    fn rejected_datagrams_are_counted_by_reason() {
        let (mut daq, board) = link();
        let good = InputFrame::default().encode();
        let mut kind = good;
        kind[6] = 2;
        let mut crc = good;
        crc[20] ^= 1;
        for bad in [&good[..10], &kind[..], &crc[..]] {
            board.send(bad).unwrap();
        }
        assert_eq!(read_after(&mut daq, &board, &[5], 1), 1);
        let s = &daq.stats;
        assert_eq!(
            (s.rejected_short, s.rejected_kind, s.rejected_crc, s.frames),
            (1, 1, 1, 1)
        );
        assert_eq!(s.rejected(), 3);
    }
}
