//! A controller's own telemetry channels: their names and units, declared once before its
//! first step, and the values of each tick ([`ChannelSample`]).

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

use crate::layout::{Message, Newest, Payload};
use crate::{CHANNELS, ChannelSample, TelemetrySample};

/// Room for the declaration's text, bytes.
pub const CHANNEL_TEXT: usize = 1024;
/// The longest channel name and unit, bytes.
pub const CHANNEL_NAME: usize = 31;
pub const CHANNEL_UNIT: usize = 15;

/// [`ChannelNames`]'s fields, as its fingerprint describes them.
pub const CHANNEL_FIELDS: &str = "seq:u64 count:u32 len:u32 text:[u8;1024]";

/// The names and units of a controller's own channels, on the newest-sample board `channels`:
/// channel k is `c<k>` of [`ChannelSample`] and the log's column `telemetry.<name>`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("eha::ChannelNames/1")
)]
pub struct ChannelNames {
    /// Which declaration this is: a fresh number for each (0: none yet).
    pub seq: u64,
    /// Channels declared, at most [`CHANNELS`].
    pub count: u32,
    pub len: u32,
    /// One line per channel, `name<TAB>unit`, UTF-8.
    pub text: [u8; CHANNEL_TEXT],
}

impl Default for ChannelNames {
    fn default() -> Self {
        Self {
            seq: 0,
            count: 0,
            len: 0,
            text: [0; CHANNEL_TEXT],
        }
    }
}

payload!(ChannelNames, topic "channels/names", type_name "eha::ChannelNames/1", queue 1,
    fields CHANNEL_FIELDS);

impl Newest for ChannelNames {
    fn generation(&self) -> u64 {
        self.seq
    }
}

/// One of a controller's own channels: its name (`telemetry.<name>` in the log) and unit.
pub type Channel<'a> = (&'a str, &'a str);

impl ChannelNames {
    /// The declaration of `channels`, as number `seq`; why it is refused: more than
    /// [`CHANNELS`], a name that is not `[a-z_][a-z0-9_]*` of at most [`CHANNEL_NAME`] bytes,
    /// is used twice or is a field of [`TelemetrySample`], a unit over [`CHANNEL_UNIT`] bytes
    /// or with a control character.
    pub fn declare(channels: &[Channel], seq: u64) -> Result<Self, String> {
        check(channels)?;
        let text: String = channels
            .iter()
            .map(|(n, u)| format!("{n}\t{u}\n"))
            .collect();
        let mut out = Self {
            seq,
            count: channels.len() as u32,
            len: text.len() as u32,
            ..Self::default()
        };
        out.text[..text.len()].copy_from_slice(text.as_bytes());
        Ok(out)
    }

    /// The channels declared, checked as [`ChannelNames::declare`] checks them (the board may
    /// have been written by any stage).
    pub fn channels(&self) -> Result<Vec<(String, String)>, String> {
        let len = (self.len as usize).min(CHANNEL_TEXT);
        let text = std::str::from_utf8(&self.text[..len])
            .map_err(|_| "the channel declaration is not UTF-8".to_string())?;
        let out: Vec<(String, String)> = text
            .lines()
            .map(|l| {
                let (n, u) = l.split_once('\t').unwrap_or((l, ""));
                (n.to_string(), u.to_string())
            })
            .collect();
        if out.len() != self.count as usize {
            return Err(format!(
                "the channel declaration says {} channels and names {}",
                self.count,
                out.len()
            ));
        }
        let refs: Vec<Channel> = out.iter().map(|(n, u)| (n.as_str(), u.as_str())).collect();
        check(&refs)?;
        Ok(out)
    }
}

fn check(channels: &[Channel]) -> Result<(), String> {
    if channels.len() > CHANNELS {
        return Err(format!(
            "{} channels declared: at most {CHANNELS}",
            channels.len()
        ));
    }
    for (k, (name, unit)) in channels.iter().enumerate() {
        let word = name
            .bytes()
            .enumerate()
            .all(|(i, b)| b == b'_' || b.is_ascii_lowercase() || (i > 0 && b.is_ascii_digit()));
        if name.is_empty() || name.len() > CHANNEL_NAME || !word {
            return Err(format!(
                "channel name {name:?}: not [a-z_][a-z0-9_]* of at most {CHANNEL_NAME} bytes"
            ));
        }
        if TelemetrySample::FIELDS.iter().any(|f| f.name == *name) {
            return Err(format!(
                "channel name {name:?}: telemetry.{name} is a column of the built-in telemetry"
            ));
        }
        if channels[..k].iter().any(|(n, _)| n == name) {
            return Err(format!("channel name {name:?} is declared twice"));
        }
        if unit.len() > CHANNEL_UNIT || unit.chars().any(char::is_control) {
            return Err(format!(
                "channel {name}: unit {unit:?} is over {CHANNEL_UNIT} bytes or has a control character"
            ));
        }
    }
    Ok(())
}

impl ChannelSample {
    /// The channels' values, in their declared order.
    pub fn values(&self) -> &[f64; CHANNELS] {
        // SAFETY: `c0`..`c15` are #[repr(C)] f64 fields at offsets 8, 16, ... (checked below):
        // together an initialized, aligned [f64; CHANNELS] inside `self`.
        unsafe {
            &*std::ptr::addr_of!(*self)
                .cast::<u8>()
                .add(8)
                .cast::<[f64; CHANNELS]>()
        }
    }

    pub fn values_mut(&mut self) -> &mut [f64; CHANNELS] {
        // SAFETY: as in `values`, through a pointer to the whole of `self`.
        unsafe {
            &mut *std::ptr::addr_of_mut!(*self)
                .cast::<u8>()
                .add(8)
                .cast::<[f64; CHANNELS]>()
        }
    }
}

const _: () = {
    let f = <ChannelSample as Message>::FIELDS;
    assert!(f.len() == 1 + CHANNELS);
    let mut k = 0;
    while k < CHANNELS {
        assert!(f[1 + k].offset == 8 + 8 * k);
        k += 1;
    }
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_declaration_reads_back_and_bad_names_are_refused() {
        let d = ChannelNames::declare(&[("u_ff", "A"), ("e_int", "m·s")], 7).unwrap();
        assert_eq!(
            d.channels().unwrap(),
            [("u_ff".into(), "A".into()), ("e_int".into(), "m·s".into())]
        );
        let refused = |c: &[Channel]| ChannelNames::declare(c, 1).unwrap_err();
        assert!(refused(&[("e", "m")]).contains("built-in"));
        assert!(refused(&[("a", ""), ("a", "")]).contains("twice"));
        assert!(refused(&[("Big", "")]).contains("[a-z_]"));
        assert!(refused(&[("1x", "")]).contains("[a-z_]"));
        assert!(refused(&[("x", "a\tb")]).contains("control"));
        let many: Vec<String> = (0..=CHANNELS).map(|k| format!("c{k}")).collect();
        let many: Vec<Channel> = many.iter().map(|n| (n.as_str(), "")).collect();
        assert!(refused(&many).contains("at most 16"));
        let mut c = ChannelSample::default();
        c.values_mut()[15] = 2.5;
        c.values_mut()[0] = -1.0;
        assert_eq!((c.c0, c.c15, c.values()[15]), (-1.0, 2.5, 2.5));
    }
}
