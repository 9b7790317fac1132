//! The emulator playing the DAQ board (`eha plant --daq udp://ADDR:PORT`): it samples the
//! plant on its own clock, sends raw 16-bit counts in input frames to the io station, and
//! applies the output frames it gets back, as a microcontroller DAQ would. The io station, the
//! controller and everything else run exactly as on hardware.
//!
//! Each tick the board waits for the output that answers its sample until 90 % of the tick
//! (a later one is held for the next tick), then integrates the plant over the tick with it,
//! like the direct emulator station. With `lockstep` it waits for every answer, so a run over
//! UDP gives the numbers of the direct rig up to the 16-bit quantization.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use eha_bus::shutdown::Shutdown;
use eha_config::RigFile;
use eha_model::PlantState;
use eha_msg::Backend;
use eha_plant::Emulator;
use eha_runtime::clock::{now_ns, sleep_until_ns, tight_timer_slack};
use eha_runtime::stats::{Quantiles, RunHistogram};
use serde::{Deserialize, Serialize};

use crate::protocol::{InputFrame, OutputFrame, outputs, status};
use crate::{to_counts, to_si};

pub struct Options {
    /// Where input frames go: the io station's `bind` address.
    pub station: SocketAddr,
    /// Where this board listens for output frames: the rig's `device` address.
    pub bind: SocketAddr,
    pub lockstep: bool,
}

/// What the board saw, for `daq.json` and `eha bench udp`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct DaqReport {
    pub ticks: u64,
    /// Ticks whose answer did not arrive in time (the last output was held).
    pub late: u64,
    pub rejected: u64,
    /// Sample sent → its output frame received, ns.
    pub rtt_ns: Quantiles,
}

/// Runs the board until `shutdown`. `initial` is the plant's state at the first sample; the
/// board's outputs start as its valve opening with the dump valve on (as the direct emulator
/// starts), so the two rigs start alike.
pub fn run(
    rig: &RigFile,
    initial: &PlantState,
    opts: &Options,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> std::io::Result<DaqReport> {
    let invalid =
        |e: eha_model::ParamError| std::io::Error::new(ErrorKind::InvalidInput, e.to_string());
    let mut plant = Emulator::new(rig, initial).map_err(invalid)?;
    let cal = rig.station.io.calibration;
    let channels = cal.inputs();
    let socket = UdpSocket::bind(opts.bind)?;
    let ts = rig.rig.ts_ns();
    let patience = if opts.lockstep {
        1_000_000_000
    } else {
        ts * 9 / 10
    };
    let mut report = DaqReport::default();
    let mut hist = RunHistogram::default();
    let mut i_hold = initial.i_s;
    let mut dump = true;
    let mut buf = [0u8; 2048];
    tight_timer_slack();
    on_ready();
    let t0 = now_ns() + ts;
    let mut k: u64 = 0;
    while !shutdown.requested() {
        if !opts.lockstep {
            sleep_until_ns(t0 + k * ts);
        }
        let m = plant.read(k, k * ts).sensor;
        let values = [m.x, m.a, m.p_t, m.p_b, m.p_s, m.p_r, m.i_meas];
        let frame = InputFrame {
            seq: k as u32,
            t_ns: k * ts,
            counts: std::array::from_fn(|c| to_counts(&channels[c], values[c])),
            status: status::ADC_OK | if dump { status::DUMP_ON } else { 0 },
        };
        socket.send_to(&frame.encode(), opts.station)?;
        let t_send = now_ns();
        let give_up = t_send + patience;
        let mut answered = false;
        while !answered {
            let now = now_ns();
            if now >= give_up || shutdown.requested() {
                break;
            }
            let wait = Duration::from_nanos((give_up - now).max(20_000));
            socket.set_read_timeout(Some(wait))?;
            match socket.recv_from(&mut buf) {
                Ok((n, _)) => match OutputFrame::decode(&buf[..n]) {
                    Ok(out) => {
                        i_hold = to_si(&cal.i_v, out.dac);
                        dump = out.outputs & outputs::DUMP_ENABLE != 0;
                        if out.seq == frame.seq {
                            hist.record(now_ns() - t_send);
                            answered = true;
                        }
                    }
                    Err(_) => report.rejected += 1,
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e),
            }
        }
        if !answered {
            report.late += 1;
        }
        // The dump valve off takes the pressure off the servovalve: no flow.
        plant.write(if dump { i_hold } else { 0.0 });
        k += 1;
    }
    report.ticks = k;
    report.rtt_ns = hist.quantiles();
    Ok(report)
}
