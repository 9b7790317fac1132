//! What the recorder spends per row after the join: a row into the batch, the batch into
//! columns, the columns into Parquet and the file, for rows of the default rig's closed loop.
//!
//! `cargo bench -p eha-recorder --bench write`

use eha_recorder::log::RotatingWriter;
use eha_recorder::table::{Batch, Row, schema};
use eha_rig::{RigFile, StatusSample};

const TICKS: u64 = 300_000;
const RUNS: usize = 5;

fn main() {
    let rig = RigFile::default();
    let rows: Vec<Row> = eha_controller::closed_loop::run(&rig, TICKS)
        .expect("the default rig runs")
        .into_iter()
        .map(|r| Row {
            seq: r.sensor.seq,
            sensor: Some(r.sensor),
            command: Some(r.command),
            telemetry: Some(r.telemetry),
            truth: Some(r.truth),
            // The station's status at 100 Hz.
            status: r.sensor.seq.is_multiple_of(50).then(|| StatusSample {
                seq: r.sensor.seq,
                ..Default::default()
            }),
            tuning: None,
        })
        .collect();
    let dir = std::env::temp_dir().join(format!("eha-recorder-bench-{}", std::process::id()));
    let batch_rows = eha_rig::config::RecorderConfig::default().batch_rows;
    let (mut best_cpu, mut best_wall, mut bytes) = (f64::INFINITY, f64::INFINITY, 0);
    for _ in 0..RUNS {
        let _ = std::fs::remove_dir_all(&dir);
        let mut writer = RotatingWriter::new(&dir, schema(), u64::MAX, u64::MAX).unwrap();
        let mut batch = Batch::new(batch_rows);
        let (cpu0, wall0) = (eha_rig::clock::cpu_time_s(), std::time::Instant::now());
        for row in &rows {
            batch.push(row);
            if batch.is_full() {
                writer.write(&batch.take().unwrap()).unwrap();
            }
        }
        if !batch.is_empty() {
            writer.write(&batch.take().unwrap()).unwrap();
        }
        let writer = writer.close().unwrap();
        best_cpu = best_cpu.min(eha_rig::clock::cpu_time_s() - cpu0);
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
