//! How a message is laid out: its fields, the fingerprint of its layout, and blocks of
//! messages for the log's readers.

#[cfg(feature = "iceoryx2")]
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
    /// SI unit (`m`, `Pa`, `A`, `ns`), empty for counts, codes and bits.
    pub unit: &'static str,
    /// The field's doc comment as declared (`doc = "..."` attributes), for the reference.
    pub doc: &'static str,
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
/// What a payload must be to cross the bus: iceoryx2's `ZeroCopySend` when this crate is built
/// for the bus (feature `iceoryx2`), nothing otherwise, so that a control law and its tests
/// build without iceoryx2.
#[cfg(feature = "iceoryx2")]
pub trait Shareable: ZeroCopySend {}
#[cfg(feature = "iceoryx2")]
impl<T: ZeroCopySend> Shareable for T {}
/// What a payload must be to cross the bus (nothing: this build has no bus).
#[cfg(not(feature = "iceoryx2"))]
pub trait Shareable {}
#[cfg(not(feature = "iceoryx2"))]
impl<T> Shareable for T {}

pub trait Payload: Copy + Shareable + std::fmt::Debug + 'static {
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
    /// The type's doc comment as declared, for the reference.
    const DOC: &'static str = "";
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

/// What a newest-sample board holds: a payload that tells one sample from the next.
pub trait Newest: Payload + Default {
    fn generation(&self) -> u64;
}

impl<M: Message> Newest for M {
    fn generation(&self) -> u64 {
        self.seq()
    }
}

/// The fingerprint of a message type's layout.
pub(crate) fn message_fingerprint<M: Message>() -> u64 {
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

/// The fingerprint of a payload declared by hand (not by `message!`): its type name, size,
/// alignment and a description of its fields.
pub fn fingerprint_of(type_name: &str, size: usize, align: usize, fields: &str) -> u64 {
    let mut h = Fnv::new();
    h.write(type_name.as_bytes());
    h.write(&(size as u64).to_le_bytes());
    h.write(&(align as u64).to_le_bytes());
    h.write(fields.as_bytes());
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
#[cfg(feature = "iceoryx2")]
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

/// [`Payload`] of a type declared by hand (a text buffer, not a row of scalars): its topic,
/// iceoryx2 type name, queue and the description of its fields its fingerprint folds in.
macro_rules! payload {
    ($name:ident, topic $topic:literal, type_name $tn:literal, queue $queue:expr, fields $fields:expr) => {
        impl Payload for $name {
            const TOPIC: &'static str = $topic;
            const TYPE_NAME: &'static str = $tn;
            const QUEUE: usize = $queue;

            fn fingerprint() -> u64 {
                crate::layout::fingerprint_of(
                    Self::TYPE_NAME,
                    std::mem::size_of::<Self>(),
                    std::mem::align_of::<Self>(),
                    $fields,
                )
            }
        }
    };
}

macro_rules! message {
    (
        $(#[$meta:meta])*
        $name:ident, topic $topic:literal, type_name $tn:literal {
            $( $(#[$fmeta:meta])* $field:ident : $ty:ident $(in $unit:literal)? ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        #[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend), type_name($tn))]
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
            const DOC: &'static str = concat!("" $(, stringify!($meta))*);
            const FIELDS: &'static [Field] = &[
                $( Field {
                    name: stringify!($field),
                    kind: kind_of!($ty),
                    offset: std::mem::offset_of!($name, $field),
                    unit: concat!("" $(, $unit)?),
                    doc: concat!("" $(, stringify!($fmeta))*),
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
