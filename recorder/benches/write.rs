//! What the recorder spends per row besides reading its queues: the samples into the join's
//! lanes, the lanes into columns, the columns into Parquet and the file, for rows of the
//! default rig's closed loop.
//!
//! `cargo bench -p eha-recorder --bench write`

use eha_config::RigFile;
use eha_log::RotatingWriter;
use eha_log::table::{ColumnBuffers, Lanes, schema};
use eha_msg::StatusSample;

const TICKS: u64 = 300_000;
const RUNS: usize = 5;

fn main() {
    let rig = RigFile::default();
    let rows = eha_plant::run(&rig, TICKS).expect("the default rig runs");
    let dir = std::env::temp_dir().join(format!("eha-recorder-bench-{}", std::process::id()));
    let batch_rows = eha_config::RecorderConfig::default().batch_rows;
    let (mut best_cpu, mut best_wall, mut bytes) = (f64::INFINITY, f64::INFINITY, 0);
    for _ in 0..RUNS {
        let _ = std::fs::remove_dir_all(&dir);
        let mut writer = RotatingWriter::new(&dir, schema(&[]), u64::MAX, u64::MAX).unwrap();
        let mut lanes = Lanes::new(batch_rows);
        let mut columns = ColumnBuffers::default();
        let keep = vec![true; batch_rows];
        let (cpu0, wall0) = (eha_runtime::clock::cpu_time_s(), std::time::Instant::now());
        for chunk in rows.chunks(batch_rows) {
            for (i, r) in chunk.iter().enumerate() {
                lanes.put(i, r.sensor);
                lanes.put(i, r.command);
                lanes.put(i, r.telemetry);
                lanes.put(i, r.truth);
                // The station's status at 100 Hz.
                if r.sensor.seq.is_multiple_of(50) {
                    let seq = r.sensor.seq;
                    lanes.put(
                        i,
                        StatusSample {
                            seq,
                            ..Default::default()
                        },
                    );
                }
            }
            let n = chunk.len();
            writer
                .write_group(|g| lanes.write_columns(0..n, &keep[..n], 0, &mut columns, g))
                .unwrap();
            lanes.clear(0..n);
        }
        let writer = writer.close().unwrap();
        best_cpu = best_cpu.min(eha_runtime::clock::cpu_time_s() - cpu0);
        best_wall = best_wall.min(wall0.elapsed().as_secs_f64());
        bytes = writer.bytes;
    }
    let _ = std::fs::remove_dir_all(&dir);
    let per_row = |s: f64| s / TICKS as f64 * 1e6;
    println!(
        "recorder write: {TICKS} rows of the default rig in batches of {batch_rows}, best of {RUNS}: \
         {:.3} µs CPU / row ({:.3} µs wall), {:.0} bytes / row",
        per_row(best_cpu),
        per_row(best_wall),
        bytes as f64 / TICKS as f64
    );
}
