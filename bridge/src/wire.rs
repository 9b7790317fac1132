//! How a sample crosses Zenoh: its bytes in the bus's fixed layout, on the key expression of
//! its iceoryx2 service (`eha/<rig-id>/<topic>`), and an attachment that carries the layout
//! (`eha::SensorSample/1 (80 bytes, fingerprint …)`) and the bridge's pass number.
//!
//! The pass number orders what the bridge sent: the bridge reads the bus in passes, each
//! topic's queue in turn, and a receiver that has seen pass k + 1 begins has had all of pass
//! k. The recorder joins rows on that boundary, as a local one does at the end of its own
//! pass.

use eha_msg::Payload;

/// A layout that differs between the two sides: both are named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("layout mismatch on {key}: the bridge sends {theirs}, this build reads {ours}")]
pub struct LayoutMismatch {
    pub key: String,
    pub theirs: String,
    pub ours: String,
}

/// The Zenoh key expression of `topic` on rig `rig_id`: the iceoryx2 service's name.
pub fn key(rig_id: &str, topic: &str) -> String {
    eha_bus::service_name(rig_id, topic)
}

/// The bytes of a sample as the bus lays it out.
pub fn to_bytes<M: Payload>(sample: &M) -> Vec<u8> {
    let size = std::mem::size_of::<M>();
    let mut bytes = vec![0u8; size];
    // SAFETY: a payload is #[repr(C)] plain data (iceoryx2's ZeroCopySend); the copy is of
    // its `size` bytes into a buffer of that size. Padding crosses as whatever it holds and
    // is never read as a field.
    unsafe {
        std::ptr::copy_nonoverlapping((sample as *const M).cast::<u8>(), bytes.as_mut_ptr(), size);
    }
    bytes
}

/// The attachment of a sample of `M` sent in pass `pass`.
pub fn attachment<M: Payload>(pass: u64) -> Vec<u8> {
    let mut a = pass.to_le_bytes().to_vec();
    a.extend_from_slice(M::layout().as_bytes());
    a
}

/// The pass number and the layout an attachment carries.
pub fn read_attachment(attachment: &[u8]) -> Option<(u64, &[u8])> {
    let (pass, layout) = attachment.split_first_chunk::<8>()?;
    Some((u64::from_le_bytes(*pass), layout))
}

/// A sample of `M` from its bytes, if the sender's layout (from the attachment) is `M`'s.
pub fn decode<M: Payload>(key: &str, layout: &[u8], bytes: &[u8]) -> Result<M, LayoutMismatch> {
    let ours = M::layout();
    if layout != ours.as_bytes() || bytes.len() != std::mem::size_of::<M>() {
        return Err(LayoutMismatch {
            key: key.to_string(),
            theirs: format!(
                "{} in {} bytes",
                String::from_utf8_lossy(layout),
                bytes.len()
            ),
            ours,
        });
    }
    // SAFETY: `bytes` holds exactly size_of::<M>() bytes of a sample laid out as this build
    // lays out `M` (the layout's fingerprint is equal), and every bit pattern of a payload's
    // fields (integers, floats, byte arrays) is a valid value.
    Ok(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<M>()) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use eha_msg::{Block, SensorSample, StatusSample};

    #[test]
    fn a_sample_crosses_bit_for_bit_and_a_foreign_layout_is_named() {
        let s = SensorSample {
            seq: 7,
            x: 1.5e-3,
            p_b: 3.1e6,
            flags: 0x7f,
            ..Default::default()
        };
        let a = attachment::<SensorSample>(42);
        let (pass, layout) = read_attachment(&a).unwrap();
        assert_eq!(pass, 42);
        let back: SensorSample = decode("k", layout, &to_bytes(&s)).unwrap();
        assert_eq!(back, s);
        let mut block = Block::<SensorSample>::default();
        block.push(s);
        let b = to_bytes(&block);
        let layout = attachment::<Block<SensorSample>>(0);
        let back: Block<SensorSample> = decode("k", &layout[8..], &b).unwrap();
        assert_eq!(back.rows(), [s]);
        let e = decode::<StatusSample>("eha/x/status", &a[8..], &to_bytes(&s)).unwrap_err();
        assert!(e.to_string().contains("eha::SensorSample/1"), "{e}");
        assert!(e.to_string().contains("eha::StatusSample/2"), "{e}");
    }
}
