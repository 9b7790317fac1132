//! The samples themselves, with the bits and codes their fields carry.

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

use crate::layout::*;

message! {
    /// What the station sampled at tick `seq`. SI units.
    SensorSample, topic "sensor", type_name "eha::SensorSample/1" {
        /// Tick number from 0.
        seq: u64,
        /// Sample time since run start, ns.
        t_ns: u64 in "ns",
        /// LVDT position, m.
        x: f64 in "m",
        /// Accelerometer, m/s².
        a: f64 in "m/s²",
        /// Top and bottom chamber pressures, Pa.
        p_t: f64 in "Pa",
        p_b: f64 in "Pa",
        /// Supply and return pressures, Pa.
        p_s: f64 in "Pa",
        p_r: f64 in "Pa",
        /// Valve current monitor, A.
        i_meas: f64 in "A",
        /// Channel validity, one bit per channel ([`sensor_flags`]); all set when valid.
        flags: u32,
    }
}

/// Bits of [`SensorSample::flags`]: set means the channel's reading is valid.
pub mod sensor_flags {
    pub const X: u32 = 1 << 0;
    pub const A: u32 = 1 << 1;
    pub const P_T: u32 = 1 << 2;
    pub const P_B: u32 = 1 << 3;
    pub const P_S: u32 = 1 << 4;
    pub const P_R: u32 = 1 << 5;
    pub const I_MEAS: u32 = 1 << 6;
    /// Every channel valid.
    pub const ALL: u32 = 0x7f;
    /// Not a channel: the station holds the valve in its safe state (tripped), so commands
    /// are not applied and the controller follows the actuator instead of the reference.
    pub const SAFE: u32 = 1 << 7;
}

message! {
    /// The valve command that answers sensor tick `seq`.
    CommandSample, topic "command", type_name "eha::CommandSample/1" {
        seq: u64,
        /// Valve coil current, A.
        i_v: f64 in "A",
        /// [`command_flags`].
        flags: u32,
    }
}

pub mod command_flags {
    /// The controller asks the station to go to its safe state.
    pub const SAFE_REQUEST: u32 = 1 << 0;
    /// The tracking error |x − x_d| of this tick is over `station.detectors.tracking_error`
    /// (set by the controller runtime, for every controller); the station applies the
    /// detector's action.
    pub const TRACKING_ERROR: u32 = 1 << 1;
}

message! {
    /// The controller's inside view of tick `seq`.
    TelemetrySample, topic "telemetry", type_name "eha::TelemetrySample/1" {
        seq: u64,
        /// Reference and its first three derivatives: m, m/s, m/s², m/s³.
        x_d: f64 in "m",
        v_d: f64 in "m/s",
        a_d: f64 in "m/s²",
        j_d: f64 in "m/s³",
        /// Estimated position, velocity and the acceleration the law used.
        x_hat: f64 in "m",
        v_hat: f64 in "m/s",
        a_hat: f64 in "m/s²",
        /// Tracking error e = x − x_d, m.
        e: f64 in "m",
        /// Outer-loop input ν (Eq 13), m/s³.
        nu: f64 in "m/s³",
        /// Friction estimate F̂_f, N, and its time derivative, N/s.
        f_hat: f64 in "N",
        f_hat_dot: f64 in "N/s",
        /// f_F, N/s, and g_F, N/(s·A), of the law's m x⃛ = f_F + g_F i_v − Ḟ_f − Ḟ_L
        /// (`eha_controller::law`).
        f_big_f: f64 in "N/s",
        g_big_f: f64 in "N/(s·A)",
        /// The sgn(i_v) used in g_F: +1 or −1.
        sign_used: f64,
        /// The commanded current, A (before it crosses the bus).
        i_v: f64 in "A",
        /// 1 when the current was clipped at i_max.
        saturated: u32,
        /// Wall time of the law's step, ns (0 in process, where time is not measured).
        compute_ns: u64 in "ns",
    }
}

message! {
    /// The values of the controller's own channels at tick `seq`: channel k in `c<k>`, in
    /// the order and units its [`ChannelNames`] declares (the first `count`; the rest are not
    /// logged). The log has them as `telemetry.<name>` columns, the viewer as series.
    ChannelSample, topic "channels", type_name "eha::ChannelSample/1" {
        seq: u64,
        /// The value of channel k in `c<k>`, in the unit declared for it.
        c0: f64,
        c1: f64,
        c2: f64,
        c3: f64,
        c4: f64,
        c5: f64,
        c6: f64,
        c7: f64,
        c8: f64,
        c9: f64,
        c10: f64,
        c11: f64,
        c12: f64,
        c13: f64,
        c14: f64,
        c15: f64,
    }
}

/// Room for a controller's own channels ([`ChannelSample`]).
pub const CHANNELS: usize = 16;

message! {
    /// The emulator's truth at tick `seq` (no real rig has it).
    TruthSample, topic "truth", type_name "eha::TruthSample/1" {
        seq: u64,
        x: f64 in "m",
        v: f64 in "m/s",
        a: f64 in "m/s²",
        p_t: f64 in "Pa",
        p_b: f64 in "Pa",
        p_s: f64 in "Pa",
        /// Friction force, N.
        f_friction: f64 in "N",
        /// LuGre bristle deflection, m.
        z: f64 in "m",
        /// Spool position, fraction of rated opening.
        spool: f64,
        /// Current applied over this tick, A.
        i_applied: f64 in "A",
    }
}

message! {
    /// Station health, published about every 10 ms.
    StatusSample, topic "status", type_name "eha::StatusSample/2" {
        /// The last tick at the time of publication.
        seq: u64,
        /// [`StationState`] as u32.
        state: u32,
        /// [`fault`] bits of the trip.
        fault: u32,
        /// [`fault`] bits of the detectors set to `warn` that fired in this run.
        warnings: u32,
        deadline_misses: u64,
        consecutive_misses: u32,
        trips: u32,
        /// Loop round trip (sensor publish → command received) over the last window, ns.
        rtt_p50_ns: u64 in "ns",
        rtt_p99_ns: u64 in "ns",
        rtt_max_ns: u64 in "ns",
    }
}

message! {
    /// What the bridge (`eha bridge`) passed to other machines, published about every
    /// 200 ms (`eha status`).
    BridgeSample, topic "bridge", type_name "eha::BridgeSample/1" {
        /// The report number.
        seq: u64,
        /// Messages handed to Zenoh.
        sent: u64,
        /// Messages dropped because the network did not take them in time (real time only:
        /// in lockstep the bridge waits).
        dropped: u64,
        /// Remote subscribers of the sensor blocks: 1 if there is any, else 0.
        subscribers: u32,
        /// Remote requests (`eha set`, `get`, `reset`) served, and those refused.
        requests: u32,
        refused: u32,
        /// 1 in the bridge's last report: the rig stopped, nothing more comes.
        stopped: u32,
    }
}

message! {
    /// A request to the station (`eha reset`).
    ControlSample, topic "control", type_name "eha::ControlSample/1" {
        /// The request's number, unique per sender.
        seq: u64,
        /// [`control_ops`].
        op: u32,
    }
}

message! {
    /// The controller's tunable settings, published at tick 0 and at the tick where a change
    /// made by `eha set` took effect, so the log has a `tuning.*` column for each.
    TuningSample, topic "tuning", type_name "eha::TuningSample/1" {
        /// The first tick computed with these settings.
        seq: u64,
        /// Closed-loop poles, 1/s: three real parts, and the imaginary part of the pair
        /// (poles 2 and 3 are `re ± j·im`; 0 for three real poles).
        pole_1: f64 in "1/s",
        pole_2: f64 in "1/s",
        pole_3: f64 in "1/s",
        pole_im: f64 in "1/s",
        /// Smoothing γ of the friction estimate, s/m.
        gamma: f64 in "s/m",
        /// Friction estimate: 0 none, 1 viscous, 2 nonlinear.
        estimate: u32,
        /// P law gain, A/m.
        p_gain: f64 in "A/m",
        /// Sine reference amplitude (m) and frequency (Hz); NaN for other references.
        amplitude: f64 in "m",
        frequency: f64 in "Hz",
    }
}

/// Room for a stage's name, bytes.
pub const STAGE_NAME: usize = 32;

/// [`StageSample`]'s fields, as its fingerprint describes them.
pub const STAGE_FIELDS: &str =
    "seq:u64 stage:u32 pid:u32 state:u32 restarts:u32 name_len:u32 name:[u8;32]";

/// One stage as the launcher supervises it, published for each stage about every 200 ms
/// (`eha status`): a built-in stage, or an observer of the rig file's `[stage.<name>]`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("eha::StageSample/2")
)]
pub struct StageSample {
    /// The launcher's report number; the stages of one report share it.
    pub seq: u64,
    /// [`Stage::code`](crate::Stage::code).
    pub stage: u32,
    pub pid: u32,
    /// [`stage_states`].
    pub state: u32,
    pub restarts: u32,
    pub name_len: u32,
    /// The stage's name (an observer's from the rig file), UTF-8.
    pub name: [u8; STAGE_NAME],
}

impl Default for StageSample {
    fn default() -> Self {
        Self {
            seq: 0,
            stage: 0,
            pid: 0,
            state: 0,
            restarts: 0,
            name_len: 0,
            name: [0; STAGE_NAME],
        }
    }
}

impl StageSample {
    /// Sets the stage's name, cut at a character boundary if it is longer than the room.
    pub fn with_name(mut self, name: &str) -> Self {
        let mut n = name.len().min(STAGE_NAME);
        while !name.is_char_boundary(n) {
            n -= 1;
        }
        self.name = [0; STAGE_NAME];
        self.name[..n].copy_from_slice(&name.as_bytes()[..n]);
        self.name_len = n as u32;
        self
    }

    pub fn name(&self) -> String {
        String::from_utf8_lossy(&self.name[..(self.name_len as usize).min(STAGE_NAME)]).into_owned()
    }
}

payload!(StageSample, topic "stages", type_name "eha::StageSample/2",
    queue crate::QUEUE_TICKS, fields STAGE_FIELDS);

/// Codes of [`StageSample::state`].
pub mod stage_states {
    pub const NAMES: &[&str] = &["running", "exited", "failed", "stopped", "restarting"];
    pub const RUNNING: u32 = 0;
    pub const EXITED: u32 = 1;
    pub const FAILED: u32 = 2;
    /// Alive but suspended (SIGSTOP, a tracer): it does nothing until continued.
    pub const STOPPED: u32 = 3;
    /// Died; the launcher starts it again after its restart policy's backoff.
    pub const RESTARTING: u32 = 4;

    pub fn name(code: u32) -> &'static str {
        NAMES.get(code as usize).copied().unwrap_or("?")
    }
}

/// Room for the text of a tuning request or reply, bytes.
pub const TUNE_TEXT: usize = 1024;

/// `eha set` and `eha get` to the controller (iceoryx2 request-response on `tune`).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("eha::TuneRequest/1")
)]
pub struct TuneRequest {
    /// [`tune_ops`].
    pub op: u32,
    pub len: u32,
    /// `KEY=VALUE` lines for a set; empty for a get.
    pub text: [u8; TUNE_TEXT],
}

/// The controller's answer: for a set, whether it was applied and from which tick; the
/// current settings as `KEY = VALUE` lines, or the reason of a refusal.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("eha::TuneReply/1")
)]
pub struct TuneReply {
    /// 1 applied (or read), 0 refused.
    pub ok: u32,
    pub len: u32,
    /// The first tick computed with the settings.
    pub tick: u64,
    pub text: [u8; TUNE_TEXT],
}

payload!(TuneRequest, topic "tune", type_name "eha::TuneRequest/1", queue 1,
    fields "op:u32 len:u32 text:[u8;1024]");
payload!(TuneReply, topic "tune", type_name "eha::TuneReply/1", queue 1,
    fields "ok:u32 len:u32 tick:u64 text:[u8;1024]");

pub mod tune_ops {
    pub const GET: u32 = 0;
    pub const SET: u32 = 1;
}

/// Text into a fixed buffer, cut at a character boundary if it does not fit.
fn put_text(buf: &mut [u8; TUNE_TEXT], text: &str) -> u32 {
    let mut n = text.len().min(TUNE_TEXT);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    buf[..n].copy_from_slice(&text.as_bytes()[..n]);
    n as u32
}

fn get_text(buf: &[u8; TUNE_TEXT], len: u32) -> String {
    String::from_utf8_lossy(&buf[..(len as usize).min(TUNE_TEXT)]).into_owned()
}

impl TuneRequest {
    pub fn new(op: u32, text: &str) -> Self {
        let mut r = Self {
            op,
            len: 0,
            text: [0; TUNE_TEXT],
        };
        r.len = put_text(&mut r.text, text);
        r
    }

    pub fn text(&self) -> String {
        get_text(&self.text, self.len)
    }
}

impl TuneReply {
    pub fn new(ok: bool, tick: u64, text: &str) -> Self {
        let mut r = Self {
            ok: ok as u32,
            len: 0,
            tick,
            text: [0; TUNE_TEXT],
        };
        r.len = put_text(&mut r.text, text);
        r
    }

    pub fn text(&self) -> String {
        get_text(&self.text, self.len)
    }
}

pub mod control_ops {
    /// Clear a latched trip; the station resumes if the fault is gone.
    pub const RESET: u32 = 1;
    /// Trip to the safe state now (`controller-died`): the launcher saw the controller's process
    /// end, so the station need not hold its last command until the watchdog runs out.
    pub const CONTROLLER_DIED: u32 = 2;
    /// Lockstep on the station's own clock: run no tick until [`RESUME`]. The launcher holds
    /// the run while it restarts the recorder, so that no tick runs unrecorded (real time and
    /// an external clock cannot wait, and ignore it).
    pub const PAUSE: u32 = 3;
    pub const RESUME: u32 = 4;
}

/// The station's lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StationState {
    Starting = 0,
    Running = 1,
    Tripped = 2,
    Safe = 3,
}

impl StationState {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Starting,
            1 => Self::Running,
            2 => Self::Tripped,
            3 => Self::Safe,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Running => "running",
            Self::Tripped => "tripped",
            Self::Safe => "safe",
        }
    }
}

/// Bits of [`StatusSample::fault`].
pub mod fault {
    pub const WATCHDOG: u32 = 1 << 0;
    pub const POSITION_LIMIT: u32 = 1 << 1;
    pub const PRESSURE_LIMIT: u32 = 1 << 2;
    pub const BAD_READING: u32 = 1 << 3;
    pub const DAQ_SILENCE: u32 = 1 << 4;
    pub const SAFE_REQUEST: u32 = 1 << 5;
    pub const NON_FINITE_COMMAND: u32 = 1 << 6;
    pub const CONTROLLER_DIED: u32 = 1 << 7;
    /// The detectors of `[station.detectors]`.
    pub const TRACKING_ERROR: u32 = 1 << 8;
    pub const VELOCITY_LIMIT: u32 = 1 << 9;
    pub const VALVE_SATURATED: u32 = 1 << 10;
    pub const DEADLINE_MISS_RATE: u32 = 1 << 11;

    const NAMES: &[(u32, &str)] = &[
        (WATCHDOG, "watchdog"),
        (POSITION_LIMIT, "position-limit"),
        (PRESSURE_LIMIT, "pressure-limit"),
        (BAD_READING, "bad-reading"),
        (DAQ_SILENCE, "daq-silence"),
        (SAFE_REQUEST, "safe-request"),
        (NON_FINITE_COMMAND, "non-finite-command"),
        (CONTROLLER_DIED, "controller-died"),
        (TRACKING_ERROR, "tracking-error"),
        (VELOCITY_LIMIT, "velocity-limit"),
        (VALVE_SATURATED, "valve-saturated"),
        (DEADLINE_MISS_RATE, "deadline-miss-rate"),
    ];

    /// `watchdog|daq-silence`, or `none`.
    pub fn describe(bits: u32) -> String {
        let names: Vec<&str> = NAMES
            .iter()
            .filter(|(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
            .collect();
        if names.is_empty() {
            "none".into()
        } else {
            names.join("|")
        }
    }
}
