//! The fixed-layout samples that stages exchange (ARCHITECTURE.md, "Processes and data flow").
//!
//! Every message is declared once through the `message!` macro, which also yields its field
//! list: the layout fingerprint, the recorder's columns (`topic.field`) and the CSV header all
//! come from that one list, so a field added here shows up everywhere with the same name.

use iceoryx2::prelude::ZeroCopySend;

/// The scalar kinds a message field may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    U64,
    U32,
    F64,
}

impl FieldKind {
    fn tag(self) -> &'static str {
        match self {
            FieldKind::U64 => "u64",
            FieldKind::U32 => "u32",
            FieldKind::F64 => "f64",
        }
    }
}

/// One field of a message: its name, kind and byte offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub kind: FieldKind,
    pub offset: usize,
}

/// A field's value, as read by [`Message::value`]. The field-by-field reads are the tests'
/// reference for [`gather`]'s offset reads, which the log and the viewer use.
#[cfg(test)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    U64(u64),
    U32(u32),
    F64(f64),
}

/// What the bus needs of a payload: its topic, its iceoryx2 type name, and a layout
/// fingerprint checked at connect.
pub trait Payload: Copy + ZeroCopySend + std::fmt::Debug + 'static {
    /// The topic in service names (`sensor`, `sensor/block`, ...).
    const TOPIC: &'static str;
    /// iceoryx2 type name with its layout version (`eha::SensorSample/1`).
    const TYPE_NAME: &'static str;
    /// Room in each reader's queue, payloads: 16 384 ticks (3.3 s at 5 kHz) of whatever one
    /// payload holds.
    const QUEUE: usize;

    /// Size, alignment and field list folded into one number (FNV-1a), so that two builds with
    /// different layouts can tell at connect time.
    fn fingerprint() -> u64;

    /// A readable description of the layout for mismatch messages.
    fn layout() -> String {
        format!(
            "{} ({} bytes, fingerprint {:016x})",
            Self::TYPE_NAME,
            std::mem::size_of::<Self>(),
            Self::fingerprint()
        )
    }
}

/// Ticks of queue each reader has on a topic.
pub const QUEUE_TICKS: usize = 16_384;

/// What every per-tick sample type offers besides its fields.
pub trait Message: Payload + Default {
    const FIELDS: &'static [Field];
    /// The topic of this type's [`Block`]s (`sensor/block`).
    const BLOCK_TOPIC: &'static str;
    /// The iceoryx2 type name of this type's [`Block`]s.
    const BLOCK_TYPE_NAME: &'static str;
    /// The tick this sample belongs to.
    fn seq(&self) -> u64;
    /// Calls `f` with every field's value, in the order of [`Message::FIELDS`].
    #[cfg(test)]
    fn visit(&self, f: &mut dyn FnMut(Value));

    /// The value of field `index` of [`Message::FIELDS`].
    #[cfg(test)]
    fn value(&self, index: usize) -> Value {
        let (mut k, mut out) = (0, Value::U64(0));
        self.visit(&mut |v| {
            if k == index {
                out = v;
            }
            k += 1;
        });
        out
    }
}

/// The fingerprint of a message type's layout.
fn message_fingerprint<M: Message>() -> u64 {
    let mut h = Fnv::new();
    h.write(M::TYPE_NAME.as_bytes());
    h.write(&(std::mem::size_of::<M>() as u64).to_le_bytes());
    h.write(&(std::mem::align_of::<M>() as u64).to_le_bytes());
    for f in M::FIELDS {
        h.write(f.name.as_bytes());
        h.write(f.kind.tag().as_bytes());
        h.write(&(f.offset as u64).to_le_bytes());
    }
    h.finish()
}

/// Rows per [`Block`]: 12.8 ms at 5 kHz.
pub const BLOCK: usize = 64;

/// Up to [`BLOCK`] consecutive samples of one topic, in the order they were published: what
/// the readers of the log (recorder, viewer) take off the bus instead of one sample per tick.
/// A reader's receive costs the same for a block as for a sample, and on two cores every µs a
/// reader spends is taken from the loop (BENCHMARKS.md, "The multi-process loop"): a block of
/// 64 makes the readers' bus cost per row 64 times smaller. The loop's own topics (`sensor` to the
/// controller, `command` back) stay per tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct Block<M: Message> {
    /// Rows in use, from the first.
    pub len: u64,
    pub rows: [M; BLOCK],
}

impl<M: Message> Default for Block<M> {
    fn default() -> Self {
        Self {
            len: 0,
            rows: [M::default(); BLOCK],
        }
    }
}

impl<M: Message> Block<M> {
    /// The rows in use.
    pub fn rows(&self) -> &[M] {
        &self.rows[..(self.len as usize).min(BLOCK)]
    }

    pub fn is_full(&self) -> bool {
        self.len as usize >= BLOCK
    }

    /// Appends `row`; the caller sends a full block before it pushes again.
    pub fn push(&mut self, row: M) {
        debug_assert!(!self.is_full());
        if let Some(slot) = self.rows.get_mut(self.len as usize) {
            *slot = row;
            self.len += 1;
        }
    }
}

// SAFETY: #[repr(C)] of a u64 and an array of a `message!` type, which is itself #[repr(C)]
// plain data without pointers: the same layout in every process of one build, and the
// fingerprint tells builds apart.
unsafe impl<M: Message> ZeroCopySend for Block<M> {
    unsafe fn type_name() -> &'static str {
        M::BLOCK_TYPE_NAME
    }
}

impl<M: Message> Payload for Block<M> {
    const TOPIC: &'static str = M::BLOCK_TOPIC;
    const TYPE_NAME: &'static str = M::BLOCK_TYPE_NAME;
    const QUEUE: usize = QUEUE_TICKS / BLOCK;

    fn fingerprint() -> u64 {
        let mut h = Fnv::new();
        h.write(Self::TYPE_NAME.as_bytes());
        h.write(&M::fingerprint().to_le_bytes());
        h.write(&(std::mem::size_of::<Self>() as u64).to_le_bytes());
        h.write(&(BLOCK as u64).to_le_bytes());
        h.finish()
    }
}

struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        // A separator so that ("ab","c") and ("a","bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

macro_rules! kind_of {
    (u64) => {
        FieldKind::U64
    };
    (u32) => {
        FieldKind::U32
    };
    (f64) => {
        FieldKind::F64
    };
}

#[cfg(test)]
macro_rules! value_of {
    (u64, $e:expr) => {
        Value::U64($e)
    };
    (u32, $e:expr) => {
        Value::U32($e)
    };
    (f64, $e:expr) => {
        Value::F64($e)
    };
}

macro_rules! message {
    (
        $(#[$meta:meta])*
        $name:ident, topic $topic:literal, type_name $tn:literal {
            $( $(#[$fmeta:meta])* $field:ident : $ty:ident ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
        #[type_name($tn)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl Payload for $name {
            const TOPIC: &'static str = $topic;
            const TYPE_NAME: &'static str = $tn;
            const QUEUE: usize = QUEUE_TICKS;
            fn fingerprint() -> u64 {
                message_fingerprint::<Self>()
            }
        }

        impl Message for $name {
            const BLOCK_TOPIC: &'static str = concat!($topic, "/block");
            const BLOCK_TYPE_NAME: &'static str = concat!("eha::Block<", $tn, ">/1");
            const FIELDS: &'static [Field] = &[
                $( Field {
                    name: stringify!($field),
                    kind: kind_of!($ty),
                    offset: std::mem::offset_of!($name, $field),
                }, )*
            ];
            fn seq(&self) -> u64 {
                self.seq
            }
            #[cfg(test)]
            fn visit(&self, f: &mut dyn FnMut(Value)) {
                $( f(value_of!($ty, self.$field)); )*
            }
        }
    };
}

message! {
    /// What the station sampled at tick `seq`. SI units.
    SensorSample, topic "sensor", type_name "eha::SensorSample/1" {
        /// Tick number from 0.
        seq: u64,
        /// Sample time since run start, ns.
        t_ns: u64,
        /// LVDT position, m.
        x: f64,
        /// Accelerometer, m/s².
        a: f64,
        /// Top and bottom chamber pressures, Pa.
        p_t: f64,
        p_b: f64,
        /// Supply and return pressures, Pa.
        p_s: f64,
        p_r: f64,
        /// Valve current monitor, A.
        i_meas: f64,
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
        i_v: f64,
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
        x_d: f64,
        v_d: f64,
        a_d: f64,
        j_d: f64,
        /// Estimated position, velocity and the acceleration the law used.
        x_hat: f64,
        v_hat: f64,
        a_hat: f64,
        /// Tracking error e = x − x_d, m.
        e: f64,
        /// Outer-loop input ν (Eq 13), m/s³.
        nu: f64,
        /// Friction estimate F̂_f, N, and its time derivative, N/s.
        f_hat: f64,
        f_hat_dot: f64,
        /// f_F, N/s, and g_F, N/(s·A), of the law's m x⃛ = f_F + g_F i_v − Ḟ_f − Ḟ_L
        /// (`eha_controller::law`).
        f_big_f: f64,
        g_big_f: f64,
        /// The sgn(i_v) used in g_F: +1 or −1.
        sign_used: f64,
        /// The commanded current, A (before it crosses the bus).
        i_v: f64,
        /// 1 when the current was clipped at i_max.
        saturated: u32,
        /// Wall time of the law's step, ns (0 in process, where time is not measured).
        compute_ns: u64,
    }
}

message! {
    /// The emulator's truth at tick `seq` (no real rig has it).
    TruthSample, topic "truth", type_name "eha::TruthSample/1" {
        seq: u64,
        x: f64,
        v: f64,
        a: f64,
        p_t: f64,
        p_b: f64,
        p_s: f64,
        /// Friction force, N.
        f_friction: f64,
        /// LuGre bristle deflection, m.
        z: f64,
        /// Spool position, fraction of rated opening.
        spool: f64,
        /// Current applied over this tick, A.
        i_applied: f64,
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
        rtt_p50_ns: u64,
        rtt_p99_ns: u64,
        rtt_max_ns: u64,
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
        pole_1: f64,
        pole_2: f64,
        pole_3: f64,
        pole_im: f64,
        /// Smoothing γ of the friction estimate, s/m.
        gamma: f64,
        /// Friction estimate: 0 none, 1 viscous, 2 nonlinear.
        estimate: u32,
        /// P law gain, A/m.
        p_gain: f64,
        /// Sine reference amplitude (m) and frequency (Hz); NaN for other references.
        amplitude: f64,
        frequency: f64,
    }
}

message! {
    /// One stage as the launcher supervises it, published for each stage about every 200 ms
    /// (`eha status`).
    StageSample, topic "stages", type_name "eha::StageSample/1" {
        /// The launcher's report number; the stages of one report share it.
        seq: u64,
        /// [`stage_kinds`].
        stage: u32,
        pid: u32,
        /// [`stage_states`].
        state: u32,
        restarts: u32,
    }
}

/// Codes of [`StageSample::stage`]: the stage names of rig files' `[process.<stage>]`.
pub mod stage_kinds {
    use crate::config::STAGES;

    pub fn code(name: &str) -> u32 {
        STAGES
            .iter()
            .position(|n| *n == name)
            .unwrap_or(STAGES.len()) as u32
    }

    pub fn name(code: u32) -> &'static str {
        STAGES.get(code as usize).copied().unwrap_or("?")
    }
}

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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("eha::TuneRequest/1")]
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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("eha::TuneReply/1")]
pub struct TuneReply {
    /// 1 applied (or read), 0 refused.
    pub ok: u32,
    pub len: u32,
    /// The first tick computed with the settings.
    pub tick: u64,
    pub text: [u8; TUNE_TEXT],
}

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

impl SensorSample {
    /// The sample of a (valid) measurement taken at tick `seq`.
    pub fn from_measurement(seq: u64, t_ns: u64, m: &eha_model::Measurement) -> Self {
        Self {
            seq,
            t_ns,
            x: m.x,
            a: m.a,
            p_t: m.p_t,
            p_b: m.p_b,
            p_s: m.p_s,
            p_r: m.p_r,
            i_meas: m.i_meas,
            flags: sensor_flags::ALL,
        }
    }
}

impl TruthSample {
    pub fn from_truth(seq: u64, t: &eha_model::TrueState) -> Self {
        Self {
            seq,
            x: t.x,
            v: t.v,
            a: t.a,
            p_t: t.p_t,
            p_b: t.p_b,
            p_s: t.p_s,
            f_friction: t.f_friction,
            z: t.z,
            spool: t.spool,
            i_applied: t.i_applied,
        }
    }
}

/// Column name of a field in logs and plots: `topic.field`.
pub fn column<M: Message>(field: &Field) -> String {
    format!("{}.{}", M::TOPIC, field.name)
}

/// The scalar types of message fields.
pub trait Scalar: Copy + sealed::Sealed {
    const KIND: FieldKind;
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for u64 {}
    impl Sealed for u32 {}
    impl Sealed for f64 {}
}

impl Scalar for u64 {
    const KIND: FieldKind = FieldKind::U64;
}
impl Scalar for u32 {
    const KIND: FieldKind = FieldKind::U32;
}
impl Scalar for f64 {
    const KIND: FieldKind = FieldKind::F64;
}

/// Appends field `field` of each sample to `out`: one column of the log, read at the field's
/// offset (a tight loop per column instead of a call per field and row).
///
/// Panics if `field` is not a field of `M` of kind `T`.
pub fn gather<'a, T: Scalar, M: Message>(
    samples: impl IntoIterator<Item = &'a M>,
    field: &Field,
    out: &mut Vec<T>,
) {
    assert!(
        field.kind == T::KIND && M::FIELDS.contains(field),
        "{} is not a {:?} field of {}",
        field.name,
        T::KIND,
        M::TOPIC
    );
    out.extend(samples.into_iter().map(|m| {
        // SAFETY: `M` is #[repr(C)] plain data declared by `message!`, and `field` is one of
        // its fields (checked above), of type `T`, at `offset_of!` bytes from its start: the
        // read is in bounds, initialized and of the field's own type.
        unsafe {
            std::ptr::read_unaligned((m as *const M).cast::<u8>().add(field.offset).cast::<T>())
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_reads_every_field_as_visit_does() {
        let samples: Vec<TelemetrySample> = (0..5u64)
            .map(|k| TelemetrySample {
                seq: k,
                e: k as f64 * 0.5,
                saturated: (k % 2) as u32,
                ..Default::default()
            })
            .collect();
        for (i, f) in TelemetrySample::FIELDS.iter().enumerate() {
            let want: Vec<Value> = samples.iter().map(|s| s.value(i)).collect();
            fn all<T: Scalar>(samples: &[TelemetrySample], f: &Field) -> Vec<T> {
                let mut out = Vec::new();
                gather(samples, f, &mut out);
                out
            }
            let got: Vec<Value> = match f.kind {
                FieldKind::U64 => all(&samples, f).into_iter().map(Value::U64).collect(),
                FieldKind::U32 => all(&samples, f).into_iter().map(Value::U32).collect(),
                FieldKind::F64 => all(&samples, f).into_iter().map(Value::F64).collect(),
            };
            assert_eq!(got, want, "{}", f.name);
        }
    }

    #[test]
    #[should_panic(expected = "not a")]
    fn gather_refuses_a_field_of_another_kind() {
        gather::<u64, _>(
            &[SensorSample::default()],
            &SensorSample::FIELDS[2],
            &mut Vec::new(),
        );
    }

    #[test]
    fn field_lists_match_the_structs() {
        assert_eq!(SensorSample::FIELDS.len(), 10);
        assert_eq!(SensorSample::FIELDS[2].name, "x");
        let s = SensorSample {
            seq: 3,
            x: 0.5,
            flags: 7,
            ..Default::default()
        };
        assert_eq!(s.value(0), Value::U64(3));
        assert_eq!(s.value(2), Value::F64(0.5));
        assert_eq!(s.value(9), Value::U32(7));
        for f in TelemetrySample::FIELDS {
            assert!(f.offset < std::mem::size_of::<TelemetrySample>());
        }
    }

    #[test]
    fn fingerprints_differ_between_types_and_are_stable() {
        let all = [
            SensorSample::fingerprint(),
            CommandSample::fingerprint(),
            TelemetrySample::fingerprint(),
            TruthSample::fingerprint(),
            StatusSample::fingerprint(),
        ];
        for i in 0..all.len() {
            for j in 0..i {
                assert_ne!(all[i], all[j]);
            }
        }
        assert!(SensorSample::layout().contains("eha::SensorSample/1"));
    }

    /// The layouts are what they were: a field added, moved or retyped changes one of these,
    /// and whoever does it sees this fail and bumps the type's version (older builds then
    /// refuse to connect, as they should). The values are FNV-1a of the layout.
    #[test]
    fn fingerprints_are_the_documented_layouts() {
        let got = [
            ("sensor", SensorSample::fingerprint()),
            ("command", CommandSample::fingerprint()),
            ("telemetry", TelemetrySample::fingerprint()),
            ("truth", TruthSample::fingerprint()),
            ("status", StatusSample::fingerprint()),
            ("control", ControlSample::fingerprint()),
            ("tuning", TuningSample::fingerprint()),
            ("stages", StageSample::fingerprint()),
        ];
        let want: [(&str, u64); 8] = [
            ("sensor", 0x51461d7d0964362a),
            ("command", 0xce5707b3bca1a2e9),
            ("telemetry", 0xfd31a6491c08a3b4),
            ("truth", 0xb320ec2a4598e938),
            ("status", 0xe5c5ebf2c2cd175d),
            ("control", 0xc43372399e92f768),
            ("tuning", 0xd9be27d45d9b4e7b),
            ("stages", 0x1b95bf3b213ad2c3),
        ];
        let text = |v: &[(&str, u64)]| {
            v.iter()
                .map(|(n, f)| format!("(\"{n}\", 0x{f:016x}),"))
                .collect::<Vec<_>>()
                .join("\n")
        };
        assert_eq!(text(&got), text(&want));
    }

    message! {
        /// A sensor message of another build: same topic and type name, other fields.
        OtherSensor, topic "sensor", type_name "eha::SensorSample/1" {
            seq: u64,
            x: f64,
        }
    }

    /// Two builds with different layouts refuse to talk, and say which layouts they have: on
    /// the newest-sample topic (`sensor`) and on a queued one (its blocks).
    #[test]
    fn a_layout_mismatch_is_refused_with_both_layouts() {
        use crate::bus::{Bus, Delivery, Reader};
        let id = format!("layout-{}", std::process::id());
        let bus = Bus::open(&id, "a").unwrap();
        let _ours = bus.newest_writer::<SensorSample>(false).unwrap();
        let _our_blocks = bus.block_writer::<SensorSample>(&Delivery::Lossy).unwrap();
        let other = Bus::open(&id, "b").unwrap();
        let refusals = [
            (
                other.newest_reader::<OtherSensor>(false).err(),
                SensorSample::fingerprint(),
                OtherSensor::fingerprint(),
            ),
            (
                other.block_reader::<OtherSensor>(Reader::Every).err(),
                Block::<SensorSample>::fingerprint(),
                Block::<OtherSensor>::fingerprint(),
            ),
        ];
        for (err, ours, theirs) in refusals {
            let err = err
                .expect("a reader with another layout connected")
                .to_string();
            assert!(err.contains("layout mismatch"), "{err}");
            assert!(err.contains(&format!("{ours:016x}")), "{err}");
            assert!(err.contains(&format!("{theirs:016x}")), "{err}");
            assert!(!err.contains('\n'));
        }
        // The same layout connects.
        assert!(other.newest_reader::<SensorSample>(false).is_ok());
        assert!(other.block_reader::<SensorSample>(Reader::Every).is_ok());
        // A build that sends `sensor` as a queue (one from before it was a blackboard) is
        // refused too, not left to miss every tick.
        let id = format!("layout-kind-{}", std::process::id());
        let queued = Bus::open(&id, "a").unwrap();
        let _theirs = queued
            .publisher::<SensorSample>(false, &Delivery::Lossy)
            .unwrap();
        let err = match Bus::open(&id, "b")
            .unwrap()
            .newest_reader::<SensorSample>(false)
        {
            Err(e) => e.to_string(),
            Ok(_) => panic!("a blackboard reader opened beside a queue of the same name"),
        };
        assert!(err.contains("layout mismatch"), "{err}");
        assert!(err.contains("as a publish-subscribe queue"), "{err}");
        assert!(err.contains("as a blackboard"), "{err}");
        assert!(!err.contains('\n'));
    }

    #[test]
    fn faults_are_described() {
        assert_eq!(fault::describe(0), "none");
        assert_eq!(
            fault::describe(fault::WATCHDOG | fault::DAQ_SILENCE),
            "watchdog|daq-silence"
        );
    }
}
