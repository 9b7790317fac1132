//! Reading experiments: the recorder's Parquet logs, or CSV files whose header is the log's
//! column names (read as is) or anything else through `--map FIELD=COLUMN[*SCALE]`.
//!
//! Fields and units: `sensor.t_ns` (sample time, ns), `sensor.x` (m), `sensor.a` (m/s²),
//! `sensor.p_t` and `sensor.p_b` (Pa). A CSV in other units maps them with a scale, e.g.
//! `--map sensor.t_ns=time_s*1e9 --map sensor.x=pos_mm*1e-3 --map sensor.p_b=pb_bar*1e5`.

use std::path::Path;

use crate::FitError;

pub const FIELDS: [&str; 5] = [
    "sensor.t_ns",
    "sensor.x",
    "sensor.a",
    "sensor.p_t",
    "sensor.p_b",
];

/// Where a field comes from: a column and a scale to SI.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    pub field: String,
    pub column: String,
    pub scale: f64,
}

impl Mapping {
    /// Parses `FIELD=COLUMN` or `FIELD=COLUMN*SCALE`.
    pub fn parse(arg: &str) -> Result<Self, FitError> {
        let bad = |why: &str| FitError::Input(format!("--map {arg}: {why}"));
        let (field, rhs) = arg
            .split_once('=')
            .ok_or_else(|| bad("expected FIELD=COLUMN[*SCALE]"))?;
        let field = field.trim();
        if !FIELDS.contains(&field) {
            return Err(bad(&format!("FIELD must be one of {}", FIELDS.join(", "))));
        }
        let (column, scale) = match rhs.rsplit_once('*') {
            Some((c, s)) => (
                c.trim(),
                s.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v != 0.0)
                    .ok_or_else(|| bad(&format!("scale `{s}` is not a finite non-zero number")))?,
            ),
            None => (rhs.trim(), 1.0),
        };
        if column.is_empty() {
            return Err(bad("empty column name"));
        }
        Ok(Self {
            field: field.into(),
            column: column.into(),
            scale,
        })
    }
}

/// One experiment's samples, in SI units. Rows with a NaN are kept (so the time base stays
/// regular) and marked invalid.
#[derive(Debug, Clone, Default)]
pub struct Experiment {
    pub source: String,
    /// s from the first sample.
    pub t: Vec<f64>,
    pub x: Vec<f64>,
    pub a: Vec<f64>,
    pub p_t: Vec<f64>,
    pub p_b: Vec<f64>,
    pub valid: Vec<bool>,
    pub nan_rows: usize,
    /// Sample period, s.
    pub dt: f64,
}

/// The column and scale of `field`: its mapping, or the log's own name.
fn column_name(field: &str, maps: &[Mapping]) -> (String, f64) {
    match maps.iter().find(|m| m.field == field) {
        Some(m) => (m.column.clone(), m.scale),
        None => (field.to_string(), 1.0),
    }
}

/// Reads one LOG argument: a run folder or a `.parquet` file (the recorder's), or a `.csv`.
pub fn load(path: &Path, maps: &[Mapping]) -> Result<Experiment, FitError> {
    let source = path.display().to_string();
    let is_csv = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let columns: Vec<Vec<f64>> = if is_csv {
        read_csv(path, maps)?
    } else {
        read_parquet(path, maps)?
    };
    build(source, columns)
}

fn read_parquet(path: &Path, maps: &[Mapping]) -> Result<Vec<Vec<f64>>, FitError> {
    let origin = path.display().to_string();
    let names: Vec<(String, f64)> = FIELDS.iter().map(|f| column_name(f, maps)).collect();
    let wanted: Vec<&str> = names.iter().map(|(n, _)| n.as_str()).collect();
    let batches = eha_log::read_log_columns(path, Some(&wanted))
        .map_err(|e| FitError::Input(e.to_string()))?;
    let mut out = Vec::new();
    for (field, (name, scale)) in FIELDS.iter().zip(&names) {
        let (name, scale) = (name.as_str(), *scale);
        let mut values: Vec<f64> =
            if *field == "sensor.t_ns" && maps.iter().all(|m| m.field != *field) {
                eha_log::column_u64(&batches, name, &origin)
                    .map_err(|e| FitError::Input(e.to_string()))?
                    .into_iter()
                    .map(|v| v.map_or(f64::NAN, |v| v as f64))
                    .collect()
            } else {
                eha_log::column_f64(&batches, name, &origin)
                    .map_err(|e| FitError::Input(e.to_string()))?
            };
        if scale != 1.0 {
            values.iter_mut().for_each(|v| *v *= scale);
        }
        out.push(values);
    }
    Ok(out)
}

fn read_csv(path: &Path, maps: &[Mapping]) -> Result<Vec<Vec<f64>>, FitError> {
    let origin = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| FitError::Input(format!("{origin}: {e}")))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| FitError::Input(format!("{origin}: empty file")))?
        .split(',')
        .map(str::trim)
        .collect();
    let mut index = Vec::new();
    for field in FIELDS {
        let (name, scale) = column_name(field, maps);
        let i = header.iter().position(|h| *h == name).ok_or_else(|| {
            let shown: Vec<&str> = header.iter().take(8).copied().collect();
            FitError::Input(format!(
                "{origin}: no column `{name}` (the header has {}{}); name the log's columns or map \
                 this one with --map {field}=COLUMN[*SCALE] (SI units: s→ns for t_ns, m, m/s², Pa)",
                shown.join(", "),
                if header.len() > 8 { ", ..." } else { "" }
            ))
        })?;
        index.push((i, scale));
    }
    let mut out = vec![Vec::new(); FIELDS.len()];
    for (row, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        for (k, (i, scale)) in index.iter().enumerate() {
            let cell = cells.get(*i).map(|c| c.trim()).unwrap_or("");
            let v = match cell {
                "" | "NaN" | "nan" | "null" => f64::NAN,
                c => c.parse::<f64>().map_err(|_| {
                    FitError::Input(format!(
                        "{origin}: line {}: `{c}` in column `{}` is not a number",
                        row + 2,
                        header[*i]
                    ))
                })?,
            };
            out[k].push(v * scale);
        }
    }
    Ok(out)
}

fn build(source: String, columns: Vec<Vec<f64>>) -> Result<Experiment, FitError> {
    let n = columns[0].len();
    if n < 3 {
        return Err(FitError::Input(format!("{source}: only {n} rows")));
    }
    let mut e = Experiment {
        source: source.clone(),
        valid: Vec::with_capacity(n),
        ..Default::default()
    };
    let t_ns = &columns[0];
    for (k, col) in columns.iter().enumerate() {
        if let Some(row) = col.iter().position(|v| v.is_infinite()) {
            return Err(FitError::Input(format!(
                "{source}: infinite value in `{}` at row {row}",
                FIELDS[k]
            )));
        }
    }
    let t0 = t_ns.iter().copied().find(|t| t.is_finite()).unwrap_or(0.0);
    let mut last_t = f64::NEG_INFINITY;
    let rows = columns[0]
        .iter()
        .zip(&columns[1])
        .zip(&columns[2])
        .zip(&columns[3])
        .zip(&columns[4])
        .map(|((((t, x), a), p_t), p_b)| [*t, *x, *a, *p_t, *p_b]);
    for (k, row) in rows.enumerate() {
        let ok = row.iter().all(|v| v.is_finite());
        if ok {
            if row[0] <= last_t {
                return Err(FitError::Input(format!(
                    "{source}: time goes backwards at row {k} ({} ns after {} ns)",
                    row[0], last_t
                )));
            }
            last_t = row[0];
        } else {
            e.nan_rows += 1;
        }
        e.valid.push(ok);
    }
    // The columns become the experiment's, without a copy (a fresh 8 MB vector a column costs
    // its page faults, which on a VM are a good part of reading a log).
    let [mut t, x, a, p_t, p_b]: [Vec<f64>; 5] = columns
        .try_into()
        .map_err(|_| FitError::Input(format!("{source}: not the five columns of a log")))?;
    t.iter_mut().for_each(|v| *v = (*v - t0) * 1e-9);
    (e.t, e.x, e.a, e.p_t, e.p_b) = (t, x, a, p_t, p_b);
    // A regular time base (the Savitzky-Golay derivative assumes one).
    let mut steps: Vec<f64> = (1..n)
        .filter(|&k| e.valid[k] && e.valid[k - 1])
        .map(|k| e.t[k] - e.t[k - 1])
        .collect();
    if steps.is_empty() {
        return Err(FitError::Input(format!(
            "{source}: no two consecutive valid rows"
        )));
    }
    let mid = steps.len() / 2;
    e.dt = *steps.select_nth_unstable_by(mid, f64::total_cmp).1;
    for k in 1..n {
        if e.valid[k] && e.valid[k - 1] {
            let step = e.t[k] - e.t[k - 1];
            if (step - e.dt).abs() > 0.01 * e.dt {
                return Err(FitError::Input(format!(
                    "{source}: irregular sampling at row {k} (step {:.3e} s, the log's is {:.3e} s)",
                    step, e.dt
                )));
            }
        }
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_parse_with_and_without_a_scale() {
        let m = Mapping::parse("sensor.x=pos_mm*1e-3").unwrap();
        assert_eq!(
            (m.field.as_str(), m.column.as_str(), m.scale),
            ("sensor.x", "pos_mm", 1e-3)
        );
        let m = Mapping::parse("sensor.a = acc").unwrap();
        assert_eq!((m.column.as_str(), m.scale), ("acc", 1.0));
        for bad in [
            "sensor.q=x",
            "sensor.x",
            "sensor.x=",
            "sensor.x=pos*zero",
            "sensor.x=pos*0",
        ] {
            assert!(Mapping::parse(bad).is_err(), "{bad}");
        }
    }
}
