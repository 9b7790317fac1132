//! Structured fuzzing of the DAQ decoder (docs/daq-protocol.md): valid frames of any content,
//! mutated one field or one byte at a time, truncated and extended, and plain random bytes.
//! Every accepted frame re-encodes to itself; every rejected one is rejected for the reason
//! of what was changed (the reason the io station counts it under, `io.json`).
//! `PROPTEST_CASES` sets the cases of each property (default 256); `--nocapture` prints how
//! many mutated frames the last test decoded and how fast.

use eha_io::protocol::{INPUT_LEN, InputFrame, OUTPUT_LEN, OutputFrame, Reject, VERSION};
use proptest::prelude::*;

fn index(r: Reject) -> usize {
    match r {
        Reject::Short => 0,
        Reject::Long => 1,
        Reject::Magic => 2,
        Reject::Version => 3,
        Reject::Kind => 4,
        Reject::Crc => 5,
    }
}

/// `bytes` decoded as both frame kinds.
fn decode_both(bytes: &[u8]) -> (Result<InputFrame, Reject>, Result<OutputFrame, Reject>) {
    (InputFrame::decode(bytes), OutputFrame::decode(bytes))
}

fn input_frame() -> impl Strategy<Value = InputFrame> {
    (any::<u32>(), any::<u64>(), any::<[i32; 7]>(), any::<u32>()).prop_map(
        |(seq, t_ns, counts, status)| InputFrame {
            seq,
            t_ns,
            counts,
            status,
        },
    )
}

fn output_frame() -> impl Strategy<Value = OutputFrame> {
    (any::<u32>(), any::<i32>(), any::<u32>()).prop_map(|(seq, dac, outputs)| OutputFrame {
        seq,
        dac,
        outputs,
    })
}

/// The CRC a frame of `len` bytes carries, recomputed after an edit of its body.
fn reseal(b: &mut [u8]) {
    let n = b.len();
    let c = crc32fast::hash(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&c.to_le_bytes());
}

/// The reason a frame with one byte at `at` changed (and its CRC not recomputed) is
/// rejected for: the header's fields are checked before the CRC.
fn reason_of_byte(at: usize) -> Reject {
    match at {
        0..4 => Reject::Magic,
        4..6 => Reject::Version,
        6..8 => Reject::Kind,
        _ => Reject::Crc,
    }
}

proptest! {
    #[test]
    fn valid_frames_round_trip(i in input_frame(), o in output_frame()) {
        let (di, _) = decode_both(&i.encode());
        prop_assert_eq!(di, Ok(i));
        let (_, d_o) = decode_both(&o.encode());
        prop_assert_eq!(d_o, Ok(o));
    }

    /// One byte changed, the CRC left as it was: always rejected, for the field it is in.
    #[test]
    fn one_changed_byte_is_rejected_for_its_field(
        i in input_frame(), o in output_frame(), at in any::<prop::sample::Index>(), x in 1u8..=255,
    ) {
        let mut b = i.encode();
        let k = at.index(INPUT_LEN);
        b[k] ^= x;
        prop_assert_eq!(decode_both(&b).0, Err(reason_of_byte(k)));
        let mut b = o.encode();
        let k = at.index(OUTPUT_LEN);
        b[k] ^= x;
        prop_assert_eq!(decode_both(&b).1, Err(reason_of_byte(k)));
    }

    /// One header field set to another value and the CRC recomputed: rejected by that
    /// field's check; a payload field changed and resealed is a valid frame of that content.
    #[test]
    fn one_changed_field_is_rejected_by_its_check_or_is_a_new_frame(
        i in input_frame(), field in 0usize..5, value in any::<u64>(),
    ) {
        let mut b = i.encode();
        let (at, width, reason) = [
            (0, 4, Some(Reject::Magic)),
            (4, 2, Some(Reject::Version)),
            (6, 2, Some(Reject::Kind)),
            (8, 4, None),
            (12, 8, None),
        ][field];
        let old = b[at..at + width].to_vec();
        b[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
        prop_assume!(b[at..at + width] != old[..]);
        reseal(&mut b);
        let (d, _) = decode_both(&b);
        match reason {
            Some(r) => prop_assert_eq!(d, Err(r)),
            None => prop_assert_eq!(d.map(|f| f.encode()), Ok(b)),
        }
    }

    #[test]
    fn truncated_and_extended_frames_are_rejected_by_length(
        i in input_frame(), cut in 0usize..INPUT_LEN, extra in prop::collection::vec(any::<u8>(), 1..64),
    ) {
        let b = i.encode();
        prop_assert_eq!(decode_both(&b[..cut]).0, Err(Reject::Short));
        let mut long = b.to_vec();
        long.extend_from_slice(&extra);
        prop_assert_eq!(decode_both(&long).0, Err(Reject::Long));
    }

    /// Any bytes at all (the length of a frame made likely): no panic, and what is accepted
    /// is exactly the encoding of what was decoded.
    #[test]
    fn random_bytes_never_panic_and_pass_only_as_themselves(
        bytes in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..80),
            prop::collection::vec(any::<u8>(), INPUT_LEN),
            prop::collection::vec(any::<u8>(), OUTPUT_LEN),
        ],
    ) {
        let (i, o) = decode_both(&bytes);
        if let Ok(f) = i {
            prop_assert_eq!(f.encode().to_vec(), bytes.clone());
        }
        if let Ok(f) = o {
            prop_assert_eq!(f.encode().to_vec(), bytes);
        }
    }

    /// A frame of the other direction (an output frame looped back, an input frame sent to
    /// the board), of the right version: its length or magic gives it away.
    #[test]
    fn a_frame_of_the_other_direction_is_rejected(i in input_frame(), o in output_frame()) {
        prop_assert_eq!(decode_both(&o.encode()).0, Err(Reject::Short));
        prop_assert_eq!(decode_both(&i.encode()).1, Err(Reject::Long));
        let mut b = o.encode();
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[0..4].copy_from_slice(&eha_io::protocol::INPUT_MAGIC.to_le_bytes());
        reseal(&mut b);
        prop_assert_eq!(decode_both(&b).1, Err(Reject::Magic));
    }
}

/// The same mutations run here for every byte position of each case, so that every reason
/// is reached whatever the seed; prints the cases and their rate.
#[test]
fn every_reason_is_reached_and_counted() {
    let start = std::time::Instant::now();
    let mut runner = proptest::test_runner::TestRunner::default();
    let strategy = (input_frame(), 1u8..=255, 0usize..INPUT_LEN);
    let seen = std::cell::RefCell::new([0u64; 6]);
    let decoded = std::cell::Cell::new(0u64);
    runner
        .run(&strategy, |(i, x, cut)| {
            let good = i.encode();
            let mut reasons = Vec::with_capacity(INPUT_LEN + 2);
            for at in 0..INPUT_LEN {
                let mut b = good;
                b[at] ^= x;
                let r = InputFrame::decode(&b).unwrap_err();
                assert_eq!(r, reason_of_byte(at), "byte {at}");
                reasons.push(r);
            }
            reasons.push(InputFrame::decode(&good[..cut]).unwrap_err());
            let mut long = good.to_vec();
            long.push(x);
            reasons.push(InputFrame::decode(&long).unwrap_err());
            decoded.set(decoded.get() + reasons.len() as u64);
            for r in reasons {
                seen.borrow_mut()[index(r)] += 1;
            }
            Ok(())
        })
        .unwrap();
    let s = start.elapsed().as_secs_f64();
    let (seen, decoded) = (seen.into_inner(), decoded.get());
    println!(
        "{} cases, {decoded} mutated frames decoded in {s:.3} s ({:.0} frames/s); by reason \
         (short, long, magic, version, kind, crc) {seen:?}",
        runner.config().cases,
        decoded as f64 / s,
    );
    for (k, n) in seen.iter().enumerate() {
        assert!(*n > 0, "reason {k} never reached: {seen:?}");
    }
}
