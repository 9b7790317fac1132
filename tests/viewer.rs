//! The live viewer: a 2 s lockstep run in save mode, the .rrd read back with rerun's own
//! decoding.

mod common;

use std::collections::BTreeMap;

use arrow::array::{Array, Float64Array, ListArray};
use common::*;
use re_log_encoding::Decoder;
use re_log_types::LogMsg;

/// Entity path → every scalar logged to it, from an .rrd file, and the chunks its footer's
/// index lists (what `rerun rrd verify` asks of a file).
fn scalars(path: &std::path::Path) -> (BTreeMap<String, Vec<f64>>, usize) {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut out: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut messages = Decoder::<LogMsg>::decode_eager(file).unwrap();
    for msg in messages.by_ref() {
        let LogMsg::ArrowMsg(_, msg) = msg.unwrap() else {
            continue;
        };
        let schema = msg.batch.schema();
        let entity = schema
            .metadata()
            .iter()
            .find(|(k, _)| k.contains("entity_path"))
            .map(|(_, v)| v.trim_start_matches('/').to_string())
            .unwrap_or_default();
        for (i, field) in schema.fields().iter().enumerate() {
            if !field.name().to_lowercase().contains("scalars") {
                continue;
            }
            let Some(list) = msg.batch.column(i).as_any().downcast_ref::<ListArray>() else {
                continue;
            };
            let values = list.values();
            let Some(values) = values.as_any().downcast_ref::<Float64Array>() else {
                continue;
            };
            out.entry(entity.clone())
                .or_default()
                .extend((0..values.len()).map(|k| values.value(k)));
        }
    }
    let indexed = messages
        .rrd_manifests()
        .unwrap()
        .iter()
        .map(|m| m.data.num_rows())
        .sum();
    (out, indexed)
}

#[test]
fn a_saved_run_has_the_series_decimated_with_its_peaks() {
    let _one = exclusive();
    let w = World::new("viewer");
    let o = w.up(
        "run",
        &["--lockstep", "--duration", "2", "--set", "viewer.mode=save"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let rrd = dir.join("run.rrd");
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("rerun {}", rrd.display())));
    let (series, indexed) = scalars(&rrd);
    // The footer indexes the recording's chunks.
    assert!(indexed > 0, "no footer index in {}", rrd.display());
    for entity in eha_viewer::live::entity_paths() {
        if entity == "station/log" {
            continue;
        }
        assert!(
            series.contains_key(entity),
            "{entity} missing; have {:?}",
            series.keys()
        );
    }
    // 10 000 ticks at 500 Hz: 1000 bins of 10 ticks; min and max of each for e and i_v.
    assert_eq!(series["tracking/x"].len(), 1000);
    assert_eq!(series["friction/f_friction"].len(), 1000);
    let e = &series["tracking/e"];
    assert!((1900..=2000).contains(&e.len()), "{}", e.len());
    assert!((1900..=2000).contains(&series["actuator/i_v"].len()));
    let peak = e.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let s = summary(&dir);
    assert_eq!(peak, s["tracking_error_m"]["peak"].as_f64().unwrap());
    let i_peak = series["actuator/i_v"]
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max);
    assert_eq!(i_peak, s["current_a"]["peak"].as_f64().unwrap());
    let report: serde_json::Value = report(&dir, "viewer.json");
    assert_eq!(report["dropped"], 0);
}

/// A controller's own channels are series `telemetry/<name>` beside the built-in ones, bin
/// minima and maxima like the error's, whose peak is the log's.
#[test]
fn a_controllers_own_channels_are_series() {
    let _one = exclusive();
    let w = World::new("viewerch");
    let pid = eha().with_file_name("pid-controller").display().to_string();
    let mut a = World::external(&[&pid]);
    a.extend(["--lockstep", "--duration", "2", "--set", "viewer.mode=save"].map(String::from));
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = w.up("run", &a);
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let (series, _) = scalars(&dir.join("run.rrd"));
    let log = eha_log::read_log(&dir).unwrap();
    for (name, _) in eha_example_pid::CHANNELS {
        let points = &series[&format!("telemetry/{name}")];
        assert!(
            (1000..=2000).contains(&points.len()),
            "{name}: {}",
            points.len()
        );
        let logged = eha_log::column_f64(&log, &format!("telemetry.{name}"), "log").unwrap();
        let peak = |v: &[f64]| v.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert_eq!(peak(points), peak(&logged), "{name}");
    }
}

/// The view of a rig on another machine (`eha viewer --remote`, through the bridge, in
/// lockstep with the bridge waiting for it) has every series of the local view, point for
/// point, and stops by itself with the rig.
#[test]
fn a_remote_view_has_the_series_of_the_local_one() {
    let _one = exclusive();
    let w = World::new("viewremote");
    let endpoint = free_endpoint();
    let listen = format!("bridge.listen=[\"{endpoint}\"]");
    let up = w.spawn_up(
        "run",
        &[
            "--lockstep",
            "--duration",
            "2",
            "--set",
            "viewer.mode=save",
            "--set",
            "bridge.enabled=true",
            "--set",
            &listen,
            "--set",
            "bridge.wait_for_subscriber=20",
        ],
    );
    let remote_dir = w.out("remote");
    let rrd = remote_dir.join("remote.rrd");
    let viewer = w
        .command()
        .args(["viewer", "launch/emulator.toml", "--rig-id", &w.rig_id()])
        .args(["--remote", &endpoint, "--save"])
        .arg(&rrd)
        .arg("--out")
        .arg(&remote_dir)
        .output()
        .unwrap();
    let o = up.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(viewer.status.success(), "{}", stderr(&viewer));
    let (local, _) = scalars(&w.out("run").join("run.rrd"));
    let (remote, _) = scalars(&rrd);
    assert_eq!(
        local.keys().collect::<Vec<_>>(),
        remote.keys().collect::<Vec<_>>()
    );
    for (entity, values) in &local {
        let bits = |v: &Vec<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&remote[entity]), bits(values), "{entity}");
    }
    assert_eq!(report(&remote_dir, "viewer.json")["dropped"], 0);
}
