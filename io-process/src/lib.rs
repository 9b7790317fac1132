//! `eha-io`: the io process's backends. The station loop (`eha_runtime::station`) runs
//! unchanged; what is hardware-specific sits behind its [`Backend`](eha_msg::Backend) slot:
//!
//! - [`udp::UdpDaq`]: a microcontroller or FPGA DAQ speaking [`protocol`] over UDP; the DAQ is
//!   the clock master;
//! - [`replay::Replay`]: a recorded log's sensor columns, for testing a controller against
//!   recorded data without hardware;
//! - [`emulated_daq`]: the emulator playing the DAQ board, so the whole hardware path runs here.
//!
//! Calibration turns counts into SI units and the valve current into DAC counts; invalid
//! readings trip the station (limits are the station's detectors, the same on every station).

pub mod emulated_daq;
pub mod protocol;
pub mod replay;
pub mod udp;

use eha_config::{Calibration, ChannelCalibration};
use eha_msg::{SensorSample, fault, sensor_flags};

/// The range of a 16-bit converter.
pub const COUNTS_MIN: i32 = -32_768;
pub const COUNTS_MAX: i32 = 32_767;

/// SI value of `counts` on a channel.
pub fn to_si(c: &ChannelCalibration, counts: i32) -> f64 {
    c.offset + c.gain * counts as f64
}

/// Counts of an SI value on a channel, rounded and clamped to the 16-bit range.
pub fn to_counts(c: &ChannelCalibration, value: f64) -> i32 {
    if !value.is_finite() {
        return 0;
    }
    ((value - c.offset) / c.gain)
        .round()
        .clamp(COUNTS_MIN as f64, COUNTS_MAX as f64) as i32
}

/// A sensor sample from raw counts, and the faults it shows: a channel at the end of its range
/// (saturated converter, broken wire) or not a number.
pub fn sample_from_counts(
    seq: u64,
    t_ns: u64,
    counts: &[i32; 7],
    cal: &Calibration,
) -> (SensorSample, u32) {
    let ch = cal.inputs();
    let v: [f64; 7] = std::array::from_fn(|k| to_si(&ch[k], counts[k]));
    let bits = [
        sensor_flags::X,
        sensor_flags::A,
        sensor_flags::P_T,
        sensor_flags::P_B,
        sensor_flags::P_S,
        sensor_flags::P_R,
        sensor_flags::I_MEAS,
    ];
    let mut flags = sensor_flags::ALL;
    let mut faults = 0;
    for k in 0..7 {
        let railed = counts[k] <= COUNTS_MIN || counts[k] >= COUNTS_MAX;
        // The position, acceleration and chamber pressures feed the law: a railed one trips.
        if railed || !v[k].is_finite() {
            flags &= !bits[k];
            if k < 4 {
                faults |= fault::BAD_READING;
            }
        }
    }
    let s = SensorSample {
        seq,
        t_ns,
        x: v[0],
        a: v[1],
        p_t: v[2],
        p_b: v[3],
        p_s: v[4],
        p_r: v[5],
        i_meas: v[6],
        flags,
    };
    (s, faults)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_round_trips_within_one_count() {
        let cal = Calibration::default();
        for (c, v) in [
            (cal.x, 0.0123),
            (cal.a, -3.2),
            (cal.p_b, 10.6e6),
            (cal.i_v, 0.0145),
        ] {
            let back = to_si(&c, to_counts(&c, v));
            assert!(
                (back - v).abs() <= c.gain.abs() / 2.0 + 1e-12,
                "{v} -> {back}"
            );
        }
        assert_eq!(to_counts(&cal.x, 1.0), COUNTS_MAX);
        assert_eq!(to_counts(&cal.x, f64::NAN), 0);
    }

    #[test]
    fn railed_channels_are_faults() {
        let cal = Calibration::default();
        let ok = [
            to_counts(&cal.x, 0.01),
            0,
            to_counts(&cal.p_t, 10e6),
            to_counts(&cal.p_b, 10.5e6),
            to_counts(&cal.p_s, 20.7e6),
            to_counts(&cal.p_r, 0.3e6),
            0,
        ];
        assert_eq!(sample_from_counts(1, 0, &ok, &cal).1, 0);
        let mut railed = ok;
        railed[3] = COUNTS_MAX;
        let (s, f) = sample_from_counts(1, 0, &railed, &cal);
        assert!(f & fault::BAD_READING != 0 && s.flags & sensor_flags::P_B == 0);
        // A railed supply pressure only clears its channel: the law falls back to nominal.
        let mut supply = ok;
        supply[4] = COUNTS_MIN;
        let (s, f) = sample_from_counts(1, 0, &supply, &cal);
        assert!(f == 0 && s.flags & sensor_flags::P_S == 0);
    }
}
