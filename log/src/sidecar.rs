//! `run.toml`, the sidecar beside a run's logs: the resolved rig file, versions, layouts and
//! start time, so that a log says what made it.

use std::path::Path;

use eha_config::RigFile;
use eha_msg::{
    CommandSample, Payload, SensorSample, StatusSample, TelemetrySample, TruthSample, TuningSample,
};

use crate::LogError;

/// `run.toml` beside the logs: the resolved rig file, versions, layouts and start time.
pub fn write(dir: &Path, rig_toml: &str, iceoryx2: &str) -> Result<(), LogError> {
    std::fs::create_dir_all(dir).map_err(|source| LogError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let path = dir.join("run.toml");
    if path.exists() {
        // A restarted recorder keeps the first sidecar of the run.
        return Ok(());
    }
    let start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let mut layouts = toml::Table::new();
    for (topic, layout) in [
        (SensorSample::TOPIC, SensorSample::layout()),
        (CommandSample::TOPIC, CommandSample::layout()),
        (TelemetrySample::TOPIC, TelemetrySample::layout()),
        (TruthSample::TOPIC, TruthSample::layout()),
        (StatusSample::TOPIC, StatusSample::layout()),
        (TuningSample::TOPIC, TuningSample::layout()),
    ] {
        layouts.insert(topic.into(), toml::Value::String(layout));
    }
    let mut versions = toml::Table::new();
    versions.insert("eha".into(), env!("CARGO_PKG_VERSION").into());
    versions.insert(
        "parquet".into(),
        parquet::file::properties::DEFAULT_CREATED_BY.into(),
    );
    versions.insert("iceoryx2".into(), iceoryx2.into());
    let mut run = toml::Table::new();
    run.insert(
        "start_unix_s".into(),
        toml::Value::Float(start.as_secs_f64()),
    );
    run.insert("start_utc".into(), utc_iso8601(start.as_secs()).into());
    run.insert("versions".into(), toml::Value::Table(versions));
    run.insert("layouts".into(), toml::Value::Table(layouts));
    let mut doc = toml::Table::new();
    doc.insert("run".into(), toml::Value::Table(run));
    let rig: toml::Table = toml::from_str(rig_toml).unwrap_or_default();
    doc.insert("rig".into(), toml::Value::Table(rig));
    let text = toml::to_string(&doc).map_err(|e| LogError::Sidecar(e.to_string()))?;
    std::fs::write(&path, text).map_err(|source| LogError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(())
}

/// The rig a sidecar recorded.
pub fn rig(dir: &Path) -> Result<RigFile, String> {
    let path = dir.join("run.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let doc: toml::Table = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let rig = doc
        .get("rig")
        .cloned()
        .unwrap_or(toml::Value::Table(Default::default()));
    let text = toml::to_string(&rig).map_err(|e| e.to_string())?;
    RigFile::parse(&text, &path.display().to_string(), &[]).map_err(|e| e.to_string())
}

/// `YYYY-MM-DDTHH:MM:SSZ` for Unix seconds (civil-from-days, H. Hinnant's algorithm).
pub fn utc_iso8601(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + (month <= 2) as i64;
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs % 3600 / 60,
        secs % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates() {
        assert_eq!(utc_iso8601(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_iso8601(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_iso8601(1_797_205_230), "2026-12-13T23:40:30Z");
    }
}
