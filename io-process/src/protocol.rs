//! The DAQ wire protocol, version 1 (docs/daq-protocol.md; C header docs/eha_daq.h).
//!
//! Little-endian, fixed size, one frame per UDP datagram, CRC-32 (IEEE 802.3, as zlib's
//! `crc32`) over every byte before the CRC. Anything else is rejected with a reason and
//! counted by the caller; no byte sequence can make the parser panic.

pub const VERSION: u16 = 1;
/// "EHAI": input frame, DAQ → io station.
pub const INPUT_MAGIC: u32 = u32::from_le_bytes(*b"EHAI");
/// "EHAO": output frame, io station → DAQ.
pub const OUTPUT_MAGIC: u32 = u32::from_le_bytes(*b"EHAO");
/// The `kind` field of each frame.
pub const INPUT_KIND: u16 = 1;
pub const OUTPUT_KIND: u16 = 2;
pub const INPUT_LEN: usize = 56;
pub const OUTPUT_LEN: usize = 24;

/// Raw ADC channels of an input frame, in wire order.
pub const CHANNELS: [&str; 7] = ["x", "a", "p_t", "p_b", "p_s", "p_r", "i_meas"];

/// Bits of [`InputFrame::status`].
pub mod status {
    /// The DAQ's converters ran and the counts are fresh.
    pub const ADC_OK: u32 = 1 << 0;
    /// The DAQ missed its own sample period.
    pub const OVERRUN: u32 = 1 << 1;
    /// The dump valve is open (hydraulic pressure on).
    pub const DUMP_ON: u32 = 1 << 2;
}

/// Bits of [`OutputFrame::outputs`].
pub mod outputs {
    /// Energize the dump valve (pressure on). Off is the safe state.
    pub const DUMP_ENABLE: u32 = 1 << 0;
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InputFrame {
    /// The DAQ's sample counter.
    pub seq: u32,
    /// The DAQ's clock at the sample, ns.
    pub t_ns: u64,
    /// Raw ADC counts in [`CHANNELS`] order.
    pub counts: [i32; 7],
    pub status: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OutputFrame {
    /// The input frame this answers.
    pub seq: u32,
    /// Valve current as DAC counts.
    pub dac: i32,
    pub outputs: u32,
}

/// Why a datagram was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    Short,
    Long,
    Magic,
    Version,
    Kind,
    Crc,
}

fn crc(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Checks length, magic, version, kind and CRC of a frame of `len` bytes.
fn check(b: &[u8], len: usize, magic: u32, kind: u16) -> Result<(), Reject> {
    if b.len() < len {
        return Err(Reject::Short);
    }
    if b.len() > len {
        return Err(Reject::Long);
    }
    if u32_at(b, 0) != magic {
        return Err(Reject::Magic);
    }
    if u16_at(b, 4) != VERSION {
        return Err(Reject::Version);
    }
    if u16_at(b, 6) != kind {
        return Err(Reject::Kind);
    }
    if u32_at(b, len - 4) != crc(&b[..len - 4]) {
        return Err(Reject::Crc);
    }
    Ok(())
}

impl InputFrame {
    /// Layout: magic u32, version u16, kind u16 (1), seq u32, t_ns u64, counts 7 × i32,
    /// status u32, crc u32.
    pub fn encode(&self) -> [u8; INPUT_LEN] {
        let mut b = [0u8; INPUT_LEN];
        b[0..4].copy_from_slice(&INPUT_MAGIC.to_le_bytes());
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&INPUT_KIND.to_le_bytes());
        b[8..12].copy_from_slice(&self.seq.to_le_bytes());
        b[12..20].copy_from_slice(&self.t_ns.to_le_bytes());
        for (k, c) in self.counts.iter().enumerate() {
            b[20 + 4 * k..24 + 4 * k].copy_from_slice(&c.to_le_bytes());
        }
        b[48..52].copy_from_slice(&self.status.to_le_bytes());
        let c = crc(&b[..52]);
        b[52..56].copy_from_slice(&c.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, Reject> {
        check(b, INPUT_LEN, INPUT_MAGIC, INPUT_KIND)?;
        let mut counts = [0i32; 7];
        for (k, c) in counts.iter_mut().enumerate() {
            *c = u32_at(b, 20 + 4 * k) as i32;
        }
        Ok(Self {
            seq: u32_at(b, 8),
            t_ns: u64_at(b, 12),
            counts,
            status: u32_at(b, 48),
        })
    }
}

impl OutputFrame {
    /// Layout: magic u32, version u16, kind u16 (2), seq u32, dac i32, outputs u32, crc u32.
    pub fn encode(&self) -> [u8; OUTPUT_LEN] {
        let mut b = [0u8; OUTPUT_LEN];
        b[0..4].copy_from_slice(&OUTPUT_MAGIC.to_le_bytes());
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&OUTPUT_KIND.to_le_bytes());
        b[8..12].copy_from_slice(&self.seq.to_le_bytes());
        b[12..16].copy_from_slice(&self.dac.to_le_bytes());
        b[16..20].copy_from_slice(&self.outputs.to_le_bytes());
        let c = crc(&b[..20]);
        b[20..24].copy_from_slice(&c.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, Reject> {
        check(b, OUTPUT_LEN, OUTPUT_MAGIC, OUTPUT_KIND)?;
        Ok(Self {
            seq: u32_at(b, 8),
            dac: u32_at(b, 12) as i32,
            outputs: u32_at(b, 16),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> InputFrame {
        InputFrame {
            seq: 123_456,
            t_ns: 9_876_543_210,
            counts: [1, -2, 30_000, -32_768, 32_767, 0, -7],
            status: status::ADC_OK | status::DUMP_ON,
        }
    }

    #[test]
    fn frames_round_trip() {
        let f = frame();
        assert_eq!(InputFrame::decode(&f.encode()), Ok(f));
        let o = OutputFrame {
            seq: 77,
            dac: -12_345,
            outputs: outputs::DUMP_ENABLE,
        };
        assert_eq!(OutputFrame::decode(&o.encode()), Ok(o));
    }

    /// The examples of docs/daq-protocol.md are what the encoder writes.
    #[test]
    fn the_documented_examples_are_the_encoding() {
        let doc = include_str!("../../docs/daq-protocol.md");
        let spaced = |b: &[u8]| {
            b.iter()
                .map(|x| format!("{x:02x}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let input = InputFrame {
            status: status::ADC_OK | status::DUMP_ON,
            ..frame()
        };
        let output = OutputFrame {
            seq: 77,
            dac: -12_345,
            outputs: outputs::DUMP_ENABLE,
        };
        assert!(doc.contains(&spaced(&input.encode())), "input example");
        assert!(doc.contains(&spaced(&output.encode())), "output example");
    }

    #[test]
    fn the_crc_is_zlibs_crc32() {
        // zlib.crc32(b"123456789") == 0xCBF43926, the CRC-32/IEEE check value.
        assert_eq!(crc(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn each_defect_is_named() {
        let good = frame().encode();
        assert_eq!(InputFrame::decode(&good[..55]), Err(Reject::Short));
        let mut long = good.to_vec();
        long.push(0);
        assert_eq!(InputFrame::decode(&long), Err(Reject::Long));
        let mut v = good;
        v[4] = 2;
        assert_eq!(InputFrame::decode(&v), Err(Reject::Version));
        let mut m = good;
        m[0] ^= 1;
        assert_eq!(InputFrame::decode(&m), Err(Reject::Magic));
        let mut k = good;
        k[6] = 2;
        assert_eq!(InputFrame::decode(&k), Err(Reject::Kind));
        let mut c = good;
        c[30] ^= 0x10;
        assert_eq!(InputFrame::decode(&c), Err(Reject::Crc));
        // An output frame is not an input frame.
        assert!(InputFrame::decode(&OutputFrame::default().encode()).is_err());
    }
}
