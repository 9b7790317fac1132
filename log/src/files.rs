//! Log files on disk: `log-NNNNN.parquet` in the run folder, rotated by size, and their reading
//! back (for export, friction identification, summaries and tests).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use arrow::array::{Array, ArrowPrimitiveType, PrimitiveArray};
use arrow::datatypes::SchemaRef;
use arrow::datatypes::{Float64Type, UInt32Type, UInt64Type};
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowSchemaConverter, ProjectionMask, add_encoded_arrow_schema_to_metadata};
use parquet::basic::Compression;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterPropertiesPtr};
use parquet::file::writer::{SerializedFileWriter, SerializedRowGroupWriter};
use parquet::schema::types::TypePtr;

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a readable Parquet log ({detail})")]
    Parquet { path: String, detail: String },
    #[error("{0}: no log-*.parquet files")]
    Empty(String),
    #[error("{path}: no column `{column}`")]
    MissingColumn { path: String, column: String },
    #[error("{path}: column `{column}` is {found}, expected {expected}")]
    ColumnType {
        path: String,
        column: String,
        found: String,
        expected: String,
    },
    #[error("run.toml: {0}")]
    Sidecar(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LogError + '_ {
    move |source| LogError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn pq(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> LogError + '_ {
    move |e| LogError::Parquet {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// The log files of a run folder, in order.
pub fn log_files(dir: &Path) -> Result<Vec<PathBuf>, LogError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("log-") && n.ends_with(".parquet"))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// The extension of a log file set aside without its footer.
const PARTIAL: &str = "parquet.partial";

/// Renames each log file of `dir` that has no footer (its recorder was killed while writing
/// it; no Parquet reader opens it) to `*.parquet.partial`, so that the folder reads back;
/// returns the new names.
pub fn set_aside_footerless(dir: &Path) -> Result<Vec<PathBuf>, LogError> {
    let mut out = Vec::new();
    for path in log_files(dir)? {
        let open = File::open(&path).map_err(io(&path))?;
        if ParquetRecordBatchReaderBuilder::try_new(open).is_err() {
            let partial = path.with_extension(PARTIAL);
            std::fs::rename(&path, &partial).map_err(io(&path))?;
            out.push(partial);
        }
    }
    Ok(out)
}

/// The names of the log files of `dir` set aside without a footer, by a recorder that
/// followed a killed one or by [`set_aside_footerless`].
pub fn set_aside_files(dir: &Path) -> Result<Vec<String>, LogError> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("log-") && n.ends_with(&format!(".{PARTIAL}")))
        .collect();
    names.sort();
    Ok(names)
}

fn index_of(path: &Path) -> Option<u32> {
    path.file_name()?
        .to_str()?
        .strip_prefix("log-")?
        .strip_suffix(".parquet")?
        .parse()
        .ok()
}

/// Bytes gathered before a write call.
const WRITE_BUFFER: usize = 1 << 20;

/// The open log file's writer.
type FileWriter = SerializedFileWriter<Gathered>;

/// The log file behind a 1 MiB buffer that only `Gathered::hand_over` empties. Parquet
/// hands its pages to the file 8 KiB at a time and flushes its sink after every column chunk
/// (60 a row group); each such write call cost the kernel's page cache its per-call work,
/// which was a quarter of the writer's CPU. So the bytes of a row group reach the kernel
/// together, when the row group is done.
pub struct Gathered {
    file: BufWriter<File>,
    /// Bytes the disk has room for: unbounded, but for the tests of a full disk, which need
    /// no root to mount a small file system.
    room: u64,
}

impl Gathered {
    fn hand_over(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }

    fn take_room(&mut self, n: usize) -> std::io::Result<()> {
        self.room = self
            .room
            .checked_sub(n as u64)
            .ok_or_else(|| std::io::Error::from(std::io::ErrorKind::StorageFull))?;
        Ok(())
    }
}

impl Write for Gathered {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.take_room(buf.len())?;
        self.file.write(buf)
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.take_room(buf.len())?;
        self.file.write_all(buf)
    }

    /// Parquet's flushes wait for the row group's end.
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The Parquet schema of `schema`, and writer properties that carry its Arrow form.
fn file_layout(dir: &Path, schema: &SchemaRef) -> Result<(TypePtr, WriterPropertiesPtr), LogError> {
    // Sensor and model floats rarely repeat: dictionaries cost time and save nothing.
    let mut props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .build();
    add_encoded_arrow_schema_to_metadata(schema, &mut props);
    let parquet_schema = ArrowSchemaConverter::new()
        .convert(schema)
        .map_err(pq(dir))?
        .root_schema_ptr();
    Ok((parquet_schema, std::sync::Arc::new(props)))
}

/// Writes row groups into `log-NNNNN.parquet`, starting a new file past `max_bytes`.
pub struct RotatingWriter {
    dir: PathBuf,
    /// The Parquet schema of [`crate::table::schema`], whose Arrow form each file's metadata
    /// carries (`ARROW:schema`), so readers see the unsigned columns as such.
    schema: TypePtr,
    props: WriterPropertiesPtr,
    max_bytes: u64,
    max_rows: u64,
    rows_in_current: u64,
    next_index: u32,
    current: Option<(PathBuf, FileWriter)>,
    pub files: Vec<PathBuf>,
    pub bytes: u64,
    /// What is left of the disk the tests simulate; unbounded otherwise.
    room: u64,
}

impl RotatingWriter {
    /// Continues after the highest existing index, so a restarted recorder never overwrites.
    /// A file that a killed recorder left without its footer is renamed `*.parquet.partial`
    /// so that the run folder still reads back.
    pub fn new(
        dir: &Path,
        schema: SchemaRef,
        max_bytes: u64,
        max_rows: u64,
    ) -> Result<Self, LogError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let existing = log_files(dir)?;
        let next_index = existing
            .iter()
            .filter_map(|p| index_of(p))
            .max()
            .map_or(0, |i| i + 1);
        for partial in set_aside_footerless(dir)? {
            tracing::warn!(
                "a log file has no footer (its recorder was killed); set aside as {}",
                partial.display()
            );
        }
        let (schema, props) = file_layout(dir, &schema)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            schema,
            props,
            max_bytes,
            max_rows,
            rows_in_current: 0,
            next_index,
            current: None,
            files: Vec::new(),
            bytes: 0,
            room: u64::MAX,
        })
    }

    /// The schema of the files opened from now on (the recorder learns the controller's
    /// channels once the run has started).
    pub fn set_schema(&mut self, schema: SchemaRef) -> Result<(), LogError> {
        (self.schema, self.props) = file_layout(&self.dir, &schema)?;
        Ok(())
    }

    /// A disk that is full after `bytes` more (a test's; the real one fills by itself).
    #[cfg(test)]
    fn fill_disk_after(&mut self, bytes: u64) {
        self.room = bytes;
    }

    fn open_next(&mut self) -> Result<(), LogError> {
        let path = self.dir.join(format!("log-{:05}.parquet", self.next_index));
        self.next_index += 1;
        let file = File::create(&path).map_err(io(&path))?;
        let file = Gathered {
            file: BufWriter::with_capacity(WRITE_BUFFER, file),
            room: self.room,
        };
        let writer = SerializedFileWriter::new(file, self.schema.clone(), self.props.clone())
            .map_err(pq(&path))?;
        self.files.push(path.clone());
        self.current = Some((path, writer));
        Ok(())
    }

    /// Writes one row group, whose columns `fill` writes in the schema's order and whose rows
    /// it returns.
    pub fn write_group(
        &mut self,
        fill: impl FnOnce(&mut SerializedRowGroupWriter<'_, Gathered>) -> parquet::errors::Result<usize>,
    ) -> Result<(), LogError> {
        if self.current.is_none() {
            self.open_next()?;
        }
        let (path, writer) = self.current.as_mut().expect("opened above");
        let mut group = writer.next_row_group().map_err(pq(path))?;
        let rows = fill(&mut group).map_err(pq(path))?;
        group.close().map_err(pq(path))?;
        // A row group per batch, handed to the kernel, keeps what a crash can lose to one
        // batch's worth.
        writer.inner_mut().hand_over().map_err(io(path))?;
        self.rows_in_current += rows as u64;
        if writer.bytes_written() as u64 >= self.max_bytes || self.rows_in_current >= self.max_rows
        {
            self.close_current()?;
        }
        Ok(())
    }

    fn close_current(&mut self) -> Result<(), LogError> {
        self.rows_in_current = 0;
        if let Some((path, writer)) = self.current.take() {
            let written = writer.bytes_written() as u64;
            // The footer, then the buffer's last bytes (a dropped buffer would lose the error).
            let mut file = writer.into_inner().map_err(pq(&path))?;
            file.hand_over().map_err(io(&path))?;
            self.room = file.room;
            self.bytes += written;
        }
        Ok(())
    }

    /// Gives up the open file after a failed write (a full disk). Its footer cannot be
    /// written, so no Parquet reader would open it; it is removed, which gives the run's
    /// reports (summary.json and the stages' own) room to be written, and the run folder keeps
    /// only files that read back. Returns the removed file's name.
    pub fn abandon(&mut self) -> Option<PathBuf> {
        self.rows_in_current = 0;
        let (path, writer) = self.current.take()?;
        drop(writer);
        self.files.retain(|p| p != &path);
        let _ = std::fs::remove_file(&path);
        Some(path)
    }

    /// Writes the footer of the open file so it stays readable.
    pub fn close(mut self) -> Result<Self, LogError> {
        self.close_current()?;
        Ok(self)
    }
}

/// Reads one Parquet file into record batches.
pub fn read_file(path: &Path) -> Result<Vec<RecordBatch>, LogError> {
    read_file_columns(path, None)
}

/// Reads one Parquet file into record batches of the columns `names` only (all: `None`).
/// Parquet stores each column apart, so a reader of 4 of a log's 60 columns reads and decodes
/// a fifteenth of it.
pub fn read_file_columns(
    path: &Path,
    names: Option<&[&str]>,
) -> Result<Vec<RecordBatch>, LogError> {
    let file = File::open(path).map_err(io(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| LogError::Parquet {
            path: path.display().to_string(),
            // What a recorder killed while writing leaves (its launcher, unless killed too,
            // sets such a file aside).
            detail: format!(
                "{e}; a file whose recorder was killed while writing it has no footer: rename it *.parquet.partial and the folder's other files read"
            ),
        })?;
    let builder = match names {
        None => builder,
        Some(names) => {
            let roots = names
                .iter()
                .map(|n| {
                    builder.schema().index_of(n).map_err(|_| LogError::Parquet {
                        path: path.display().to_string(),
                        detail: format!("no column `{n}`"),
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
            builder.with_projection(mask)
        }
    };
    let reader = builder.with_batch_size(65_536).build().map_err(pq(path))?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| LogError::Parquet {
            path: path.display().to_string(),
            detail: e.to_string(),
        })
}

/// What the readable log files of a run folder hold, from their footers alone: for a run whose
/// recorder died before it wrote its report. A file without a footer (the one its recorder
/// was writing) holds nothing readable and counts for nothing.
#[derive(Debug, Default, PartialEq)]
pub struct LogExtent {
    pub rows: u64,
    /// The largest `sensor.seq` (from the row groups' statistics).
    pub last_seq: Option<u64>,
}

pub fn extent(dir: &Path) -> Result<LogExtent, LogError> {
    use parquet::file::statistics::Statistics;
    let mut out = LogExtent::default();
    for path in log_files(dir)? {
        let file = File::open(&path).map_err(io(&path))?;
        let Ok(builder) = ParquetRecordBatchReaderBuilder::try_new(file) else {
            continue;
        };
        let meta = builder.metadata();
        out.rows += meta.file_metadata().num_rows().max(0) as u64;
        let seq = meta
            .file_metadata()
            .schema_descr()
            .columns()
            .iter()
            .position(|c| c.name() == "sensor.seq");
        for rg in meta.row_groups() {
            if let Some(Statistics::Int64(st)) = seq.and_then(|i| rg.column(i).statistics())
                && let Some(&max) = st.max_opt()
            {
                // A UInt64 column is stored as INT64 bits.
                let max = max as u64;
                out.last_seq = Some(out.last_seq.map_or(max, |l| l.max(max)));
            }
        }
    }
    Ok(out)
}

/// All batches of a run folder (or a single log file), in order.
pub fn read_log(path: &Path) -> Result<Vec<RecordBatch>, LogError> {
    read_log_columns(path, None)
}

/// [`read_log`] of the columns `names` only (all: `None`).
pub fn read_log_columns(path: &Path, names: Option<&[&str]>) -> Result<Vec<RecordBatch>, LogError> {
    let files = if path.is_dir() {
        log_files(path)?
    } else {
        vec![path.to_path_buf()]
    };
    if files.is_empty() {
        return Err(LogError::Empty(path.display().to_string()));
    }
    let mut out = Vec::new();
    for f in &files {
        out.extend(read_file_columns(f, names)?);
    }
    Ok(out)
}

/// One Float64 column over all batches; nulls become NaN.
pub fn column_f64(batches: &[RecordBatch], name: &str, origin: &str) -> Result<Vec<f64>, LogError> {
    let mut out = Vec::with_capacity(batches.iter().map(RecordBatch::num_rows).sum());
    for arr in arrays::<Float64Type>(batches, name, origin)? {
        if arr.null_count() == 0 {
            out.extend_from_slice(arr.values());
        } else {
            out.extend(arr.iter().map(|v| v.unwrap_or(f64::NAN)));
        }
    }
    Ok(out)
}

/// One UInt64 column over all batches; nulls become `None`.
pub fn column_u64(
    batches: &[RecordBatch],
    name: &str,
    origin: &str,
) -> Result<Vec<Option<u64>>, LogError> {
    primitive_column::<UInt64Type>(batches, name, origin)
}

/// One UInt32 column over all batches; nulls become `None`.
pub fn column_u32(
    batches: &[RecordBatch],
    name: &str,
    origin: &str,
) -> Result<Vec<Option<u32>>, LogError> {
    primitive_column::<UInt32Type>(batches, name, origin)
}

fn primitive_column<T: ArrowPrimitiveType>(
    batches: &[RecordBatch],
    name: &str,
    origin: &str,
) -> Result<Vec<Option<T::Native>>, LogError> {
    let mut out = Vec::new();
    for arr in arrays::<T>(batches, name, origin)? {
        out.extend(arr.iter());
    }
    Ok(out)
}

/// Column `name` of every batch, as arrays of `T`.
fn arrays<'a, T: ArrowPrimitiveType>(
    batches: &'a [RecordBatch],
    name: &str,
    origin: &str,
) -> Result<Vec<&'a PrimitiveArray<T>>, LogError> {
    let mut out = Vec::with_capacity(batches.len());
    for b in batches {
        let col = b
            .column_by_name(name)
            .ok_or_else(|| LogError::MissingColumn {
                path: origin.into(),
                column: name.into(),
            })?;
        let arr = col
            .as_any()
            .downcast_ref::<PrimitiveArray<T>>()
            .ok_or_else(|| LogError::ColumnType {
                path: origin.into(),
                column: name.into(),
                found: col.data_type().to_string(),
                expected: T::DATA_TYPE.to_string(),
            })?;
        out.push(arr);
    }
    Ok(out)
}

/// Writes the rows of a run folder as CSV with the log's column names as header; floats are
/// written with enough digits to read back the same number (MATLAB `readtable`, pandas).
pub fn export_csv(log: &Path, out: &Path) -> Result<u64, LogError> {
    let batches = read_log(log)?;
    let file = File::create(out).map_err(io(out))?;
    let mut writer = arrow::csv::WriterBuilder::new()
        .with_header(true)
        .build(std::io::BufWriter::new(file));
    let mut rows = 0;
    for b in &batches {
        writer.write(b).map_err(|e| LogError::Io {
            path: out.display().to_string(),
            source: std::io::Error::other(e.to_string()),
        })?;
        rows += b.num_rows() as u64;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The disk fills while a file is open: the write fails with the disk's error, the open
    /// file is given up (removed), and the files closed before read back. A test without
    /// root: the rig's end-to-end test mounts a real small tmpfs where it can.
    #[test]
    fn a_full_disk_fails_the_write_and_leaves_the_closed_files_readable() {
        let dir = eha_runtime::scratch::fresh("eha-log-", "full").unwrap();
        let schema = crate::table::schema(&[]);
        let mut lanes = crate::table::Lanes::new(4096);
        for seq in 0..4096 {
            lanes.put(
                seq,
                eha_msg::SensorSample {
                    seq: seq as u64,
                    ..Default::default()
                },
            );
        }
        let whole = vec![true; 1024];
        let mut columns = crate::table::ColumnBuffers::default();
        let mut w = RotatingWriter::new(&dir, schema, 1 << 30, 1024).unwrap();
        // Room for a file of 1024 rows and a little: the second fills the disk.
        w.write_group(|g| lanes.write_columns(0..1024, &whole, 0, &mut columns, g))
            .unwrap();
        let one_file = w.bytes;
        w.fill_disk_after(one_file / 2);
        let err = (1..4u64)
            .find_map(|k| {
                let rows = (k * 1024) as usize..((k + 1) * 1024) as usize;
                w.write_group(|g| lanes.write_columns(rows, &whole, 0, &mut columns, g))
                    .err()
            })
            .expect("the disk filled");
        let why = err.to_string();
        assert!(
            why.contains("log-00001.parquet") && why.contains("storage space"),
            "{why}"
        );
        let removed = w.abandon().expect("a file was open");
        assert!(!removed.exists());
        assert_eq!(
            log_files(&dir).unwrap(),
            vec![dir.join("log-00000.parquet")]
        );
        assert_eq!(
            read_log(&dir)
                .unwrap()
                .iter()
                .map(|b| b.num_rows())
                .sum::<usize>(),
            1024
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A file whose recorder died before its footer is set aside by the next recorder, which
    /// continues after it; the folder reads back.
    #[test]
    fn a_footerless_file_is_set_aside_on_restart() {
        let dir = std::env::temp_dir().join(format!("eha-log-orphan-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let schema = crate::table::schema(&[]);
        let mut lanes = crate::table::Lanes::new(64);
        lanes.put(0, eha_msg::SensorSample::default());
        let mut columns = crate::table::ColumnBuffers::default();
        let mut first = RotatingWriter::new(&dir, schema.clone(), 1 << 30, 1 << 30).unwrap();
        first
            .write_group(|g| lanes.write_columns(0..1, &[true], 0, &mut columns, g))
            .unwrap();
        drop(first); // killed: no footer
        let mut second = RotatingWriter::new(&dir, schema, 1 << 30, 1).unwrap();
        assert!(dir.join("log-00000.parquet.partial").exists());
        second
            .write_group(|g| lanes.write_columns(0..1, &[true], 0, &mut columns, g))
            .unwrap();
        second.close().unwrap();
        assert_eq!(
            log_files(&dir).unwrap(),
            vec![dir.join("log-00001.parquet")]
        );
        assert_eq!(read_log(&dir).unwrap()[0].num_rows(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The extent of a folder whose recorder died: the closed files' rows and last tick, from
    /// their footers; the file it was writing counts for nothing.
    #[test]
    fn the_extent_counts_the_closed_files_only() {
        let dir = std::env::temp_dir().join(format!("eha-log-extent-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // A file closes at 64 rows.
        let mut writer = RotatingWriter::new(&dir, crate::table::schema(&[]), 1 << 30, 64).unwrap();
        let mut columns = crate::table::ColumnBuffers::default();
        for seqs in [0..40, 40..64, 64..100] {
            let mut lanes = crate::table::Lanes::new(128);
            let n = (seqs.end - seqs.start) as usize;
            for (i, seq) in seqs.enumerate() {
                let sensor = eha_msg::SensorSample {
                    seq,
                    ..Default::default()
                };
                lanes.put(i, sensor);
            }
            let keep = vec![true; n];
            writer
                .write_group(|g| lanes.write_columns(0..n, &keep, 0, &mut columns, g))
                .unwrap();
        }
        drop(writer); // killed while the second file was open
        assert_eq!(log_files(&dir).unwrap().len(), 2);
        assert_eq!(
            extent(&dir).unwrap(),
            LogExtent {
                rows: 64,
                last_seq: Some(63)
            }
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
