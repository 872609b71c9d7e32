//! One channel's table: columns that are fixed by its first row group, filled a row group at
//! a time and handed to a CSV or Parquet file, so memory holds one row group per table
//! whatever the file's length (issue 23; ARCHITECTURE.md, "Export").

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::flatten::{Cell, CellKind, Column as Named};
use crate::error::{Error, Result};

/// Rows held before they are written: a row group. The first one fixes the columns.
pub(crate) const ROW_GROUP: usize = 16_384;

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Apache Parquet (zstd), one file per channel, the run's scenario as key-value metadata.
    Parquet,
    /// CSV with a header row, one file per channel; floats written exactly (shortest
    /// round-trip form).
    Csv,
    /// A rosbag2 directory (MCAP storage, CDR, `ros2msg` schemas, `metadata.yaml`) with ROS 2's
    /// standard message types: `/joint_states`, `/tf`, the tool's and the platform's poses.
    Ros2,
}

impl Format {
    pub(crate) fn extension(self) -> &'static str {
        match self {
            Format::Parquet => "parquet",
            Format::Csv => "csv",
            Format::Ros2 => "mcap",
        }
    }
}

/// A column: its name, type, and the current row group's values, typed (8 bytes a float,
/// not a tagged cell), with whether each row has one.
struct Column {
    name: String,
    /// Where the schema puts it (`flatten::Column::key`); the leading columns have none.
    key: Vec<u32>,
    kind: CellKind,
    values: Values,
    valid: Vec<bool>,
}

/// A column's values; a row without a value holds the type's default, marked not valid.
enum Values {
    F64(Vec<f64>),
    F32(Vec<f32>),
    U64(Vec<u64>),
    I64(Vec<i64>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    Bool(Vec<bool>),
    Str(Vec<String>),
    Bytes(Vec<Vec<u8>>),
}

impl Column {
    fn new(name: String, key: Vec<u32>, kind: CellKind, rows: usize) -> Column {
        let values = match kind {
            CellKind::F64 => Values::F64(vec![0.0; rows]),
            CellKind::F32 => Values::F32(vec![0.0; rows]),
            CellKind::U64 => Values::U64(vec![0; rows]),
            CellKind::I64 => Values::I64(vec![0; rows]),
            CellKind::U32 => Values::U32(vec![0; rows]),
            CellKind::I32 => Values::I32(vec![0; rows]),
            CellKind::Bool => Values::Bool(vec![false; rows]),
            CellKind::Str => Values::Str(vec![String::new(); rows]),
            CellKind::Bytes => Values::Bytes(vec![Vec::new(); rows]),
        };
        Column {
            name,
            key,
            kind,
            values,
            valid: vec![false; rows],
        }
    }

    fn len(&self) -> usize {
        self.valid.len()
    }

    /// Appends `cell`; one of another type (which [`Table::columns_for`] refuses) is a null.
    fn push(&mut self, cell: &Cell) {
        match (&mut self.values, cell) {
            (Values::F64(v), Cell::F64(x)) => v.push(*x),
            (Values::F32(v), Cell::F32(x)) => v.push(*x),
            (Values::U64(v), Cell::U64(x)) => v.push(*x),
            (Values::I64(v), Cell::I64(x)) => v.push(*x),
            (Values::U32(v), Cell::U32(x)) => v.push(*x),
            (Values::I32(v), Cell::I32(x)) => v.push(*x),
            (Values::Bool(v), Cell::Bool(x)) => v.push(*x),
            (Values::Str(v), Cell::Str(x)) => v.push(x.clone()),
            (Values::Bytes(v), Cell::Bytes(x)) => v.push(x.clone()),
            _ => return self.push_null(),
        }
        self.valid.push(true);
    }

    fn push_null(&mut self) {
        match &mut self.values {
            Values::F64(v) => v.push(0.0),
            Values::F32(v) => v.push(0.0),
            Values::U64(v) => v.push(0),
            Values::I64(v) => v.push(0),
            Values::U32(v) => v.push(0),
            Values::I32(v) => v.push(0),
            Values::Bool(v) => v.push(false),
            Values::Str(v) => v.push(String::new()),
            Values::Bytes(v) => v.push(Vec::new()),
        }
        self.valid.push(false);
    }

    /// Row `r` as CSV text (empty when the row has no value): floats in their shortest
    /// round-trip form (`{:?}`), so a reader that parses correctly rounded gets every bit
    /// back; bytes as hex.
    fn text(&self, r: usize, out: &mut String) {
        use std::fmt::Write as _;
        if !self.valid[r] {
            return;
        }
        let _ = match &self.values {
            Values::F64(v) => write!(out, "{:?}", v[r]),
            Values::F32(v) => write!(out, "{:?}", v[r]),
            Values::U64(v) => write!(out, "{}", v[r]),
            Values::I64(v) => write!(out, "{}", v[r]),
            Values::U32(v) => write!(out, "{}", v[r]),
            Values::I32(v) => write!(out, "{}", v[r]),
            Values::Bool(v) => write!(out, "{}", v[r]),
            Values::Str(v) => write!(out, "{}", v[r]),
            Values::Bytes(v) => v[r].iter().try_for_each(|b| write!(out, "{b:02x}")),
        };
    }

    /// The row group as an Arrow array, leaving the column empty.
    fn take_array(&mut self) -> arrow_array::ArrayRef {
        use arrow_array::*;
        let valid = std::mem::take(&mut self.valid);
        let nulls = (!valid.iter().all(|&v| v)).then(|| arrow_buffer::NullBuffer::from(valid.clone()));
        let keep = |i: usize| valid[i];
        match &mut self.values {
            Values::F64(v) => Arc::new(Float64Array::new(std::mem::take(v).into(), nulls)),
            Values::F32(v) => Arc::new(Float32Array::new(std::mem::take(v).into(), nulls)),
            Values::U64(v) => Arc::new(UInt64Array::new(std::mem::take(v).into(), nulls)),
            Values::I64(v) => Arc::new(Int64Array::new(std::mem::take(v).into(), nulls)),
            Values::U32(v) => Arc::new(UInt32Array::new(std::mem::take(v).into(), nulls)),
            Values::I32(v) => Arc::new(Int32Array::new(std::mem::take(v).into(), nulls)),
            Values::Bool(v) => Arc::new(BooleanArray::new(std::mem::take(v).into(), nulls)),
            Values::Str(v) => Arc::new(StringArray::from_iter(
                std::mem::take(v)
                    .into_iter()
                    .enumerate()
                    .map(|(i, s)| keep(i).then_some(s)),
            )),
            Values::Bytes(v) => Arc::new(BinaryArray::from_iter(
                std::mem::take(v)
                    .into_iter()
                    .enumerate()
                    .map(|(i, b)| keep(i).then_some(b)),
            )),
        }
    }

    fn clear(&mut self) {
        self.valid.clear();
        match &mut self.values {
            Values::F64(v) => v.clear(),
            Values::F32(v) => v.clear(),
            Values::U64(v) => v.clear(),
            Values::I64(v) => v.clear(),
            Values::U32(v) => v.clear(),
            Values::I32(v) => v.clear(),
            Values::Bool(v) => v.clear(),
            Values::Str(v) => v.clear(),
            Values::Bytes(v) => v.clear(),
        }
    }
}

/// A table being written.
pub(crate) struct Table {
    topic: String,
    path: PathBuf,
    format: Format,
    metadata: Vec<(String, String)>,
    columns: Vec<Column>,
    by_name: BTreeMap<String, usize>,
    /// Column indices of each message shape seen (`Flat::shape`).
    shapes: BTreeMap<Vec<u32>, Vec<usize>>,
    buffered: usize,
    written: u64,
    sink: Option<Sink>,
}

enum Sink {
    Csv(Box<csv::Writer<BufWriter<File>>>),
    Parquet(Box<parquet::arrow::ArrowWriter<File>>),
}

/// The columns every table starts with.
const LEADING: [(&str, CellKind); 3] = [
    ("log_time_ns", CellKind::U64),
    ("step", CellKind::U64),
    ("t_s", CellKind::F64),
];

impl Table {
    pub fn new(topic: &str, path: PathBuf, format: Format, metadata: Vec<(String, String)>) -> Table {
        let mut table = Table {
            topic: topic.to_string(),
            path,
            format,
            metadata,
            columns: Vec::new(),
            by_name: BTreeMap::new(),
            shapes: BTreeMap::new(),
            buffered: 0,
            written: 0,
            sink: None,
        };
        for (name, kind) in LEADING {
            table.add_column(name.to_string(), Vec::new(), kind);
        }
        table
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn column_names(&self) -> Vec<String> {
        self.columns.iter().map(|c| c.name.clone()).collect()
    }

    fn add_column(&mut self, name: String, key: Vec<u32>, kind: CellKind) -> usize {
        let i = self.columns.len();
        self.by_name.insert(name.clone(), i);
        self.columns.push(Column::new(name, key, kind, self.buffered));
        i
    }

    /// The column of each cell of a message of `shape`; `names` gives the cells' names
    /// (asked only for a shape not seen before) and `kinds` their types. A column that
    /// first appears after the columns were fixed is an error naming the topic and step.
    pub fn columns_for(
        &mut self,
        shape: &[u32],
        kinds: &[CellKind],
        names: impl FnOnce() -> Vec<Named>,
        step: u64,
    ) -> Result<Vec<usize>> {
        if let Some(c) = self.shapes.get(shape) {
            return Ok(c.clone());
        }
        let names = names();
        let mut indices = Vec::with_capacity(names.len());
        for (Named { name, key }, &kind) in names.into_iter().zip(kinds) {
            let i = match self.by_name.get(&name) {
                Some(&i) => i,
                None if self.sink.is_none() => self.add_column(name, key, kind),
                None => {
                    return Err(Error::invalid(
                        &self.path,
                        &self.topic,
                        format!(
                            "field `{name}` first appears at step {step}, after the table's columns were \
                             fixed by its first {ROW_GROUP} rows; export this topic with a window that starts \
                             at step {step} or later"
                        ),
                    ))
                }
            };
            if self.columns[i].kind != kind {
                return Err(Error::invalid(
                    &self.path,
                    &self.topic,
                    format!("field `{}` changes type at step {step}", self.columns[i].name),
                ));
            }
            indices.push(i);
        }
        self.shapes.insert(shape.to_vec(), indices.clone());
        Ok(indices)
    }

    /// Appends one row: the leading columns, then `cells` into `columns`. Returns whether
    /// the columns were renumbered (the first row group was written and fixed their order):
    /// the caller then asks [`Table::columns_for`] again.
    pub fn push(
        &mut self,
        log_time_ns: u64,
        step: u64,
        t_s: f64,
        columns: &[usize],
        cells: &[Cell],
    ) -> Result<bool> {
        let leading = [Cell::U64(log_time_ns), Cell::U64(step), Cell::F64(t_s)];
        for (i, c) in leading.iter().enumerate() {
            self.columns[i].push(c);
        }
        for (&i, c) in columns.iter().zip(cells) {
            self.columns[i].push(c);
        }
        self.buffered += 1;
        // A column this row has no value for.
        for c in &mut self.columns {
            if c.len() < self.buffered {
                c.push_null();
            }
        }
        if self.buffered >= ROW_GROUP {
            let first = self.sink.is_none();
            self.flush()?;
            return Ok(first);
        }
        Ok(false)
    }

    /// Writes the buffered rows, opening the file (and fixing the columns) on the first call.
    fn flush(&mut self) -> Result<()> {
        if self.sink.is_none() {
            self.fix_column_order();
            self.sink = Some(self.open()?);
        }
        match self.sink.as_mut().expect("opened above") {
            Sink::Csv(w) => {
                let mut text = String::new();
                for r in 0..self.buffered {
                    for c in &self.columns {
                        text.clear();
                        c.text(r, &mut text);
                        w.write_field(&text)
                            .map_err(|e| Error::io(&self.path, e.into()))?;
                    }
                    w.write_record(None::<&[u8]>)
                        .map_err(|e| Error::io(&self.path, e.into()))?;
                }
            }
            Sink::Parquet(w) => {
                let arrays = self.columns.iter_mut().map(Column::take_array).collect();
                let batch = arrow_array::RecordBatch::try_new(schema(&self.columns), arrays)
                    .map_err(|e| parquet_error(&self.path, e))?;
                w.write(&batch).map_err(|e| parquet_error(&self.path, e))?;
                // Each buffer is one row group: memory holds one per table.
                w.flush().map_err(|e| parquet_error(&self.path, e))?;
            }
        }
        for c in &mut self.columns {
            c.clear();
        }
        self.written += self.buffered as u64;
        self.buffered = 0;
        Ok(())
    }

    /// Puts the columns in schema order (after the leading three), whichever row brought
    /// each, and renumbers the shapes' column indices to match.
    fn fix_column_order(&mut self) {
        let mut order: Vec<usize> = (0..self.columns.len()).collect();
        order[LEADING.len()..].sort_by(|&a, &b| self.columns[a].key.cmp(&self.columns[b].key));
        let mut new_index = vec![0; order.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let mut old: Vec<Option<Column>> = std::mem::take(&mut self.columns).into_iter().map(Some).collect();
        self.columns = order
            .iter()
            .map(|&i| old[i].take().expect("a permutation"))
            .collect();
        for i in self.by_name.values_mut() {
            *i = new_index[*i];
        }
        for indices in self.shapes.values_mut() {
            for i in indices.iter_mut() {
                *i = new_index[*i];
            }
        }
    }

    fn open(&self) -> Result<Sink> {
        let file = File::create(&self.path).map_err(|e| Error::io(&self.path, e))?;
        Ok(match self.format {
            Format::Csv => {
                let mut w = csv::Writer::from_writer(BufWriter::with_capacity(1 << 20, file));
                w.write_record(self.columns.iter().map(|c| c.name.as_str()))
                    .map_err(|e| Error::io(&self.path, e.into()))?;
                Sink::Csv(Box::new(w))
            }
            // A bag is written by `export::ros2`, never as tables.
            Format::Ros2 => {
                return Err(Error::invalid(
                    &self.path,
                    "--to",
                    "ros2 writes a bag, not tables",
                ))
            }
            Format::Parquet => {
                use parquet::basic::{Compression, ZstdLevel};
                use parquet::file::metadata::KeyValue;
                use parquet::file::properties::WriterProperties;
                let kv = self
                    .metadata
                    .iter()
                    .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
                    .collect();
                let props = WriterProperties::builder()
                    .set_compression(Compression::ZSTD(
                        ZstdLevel::try_new(1).expect("1 is a zstd level"),
                    ))
                    .set_max_row_group_row_count(Some(ROW_GROUP))
                    // Controller signals rarely repeat exactly: a dictionary per float
                    // column costs a hash table and buys nothing.
                    .set_dictionary_enabled(false)
                    // Statistics per column chunk, not per page: the page indexes are held
                    // in memory until the file closes, and would grow with the file.
                    .set_statistics_enabled(parquet::file::properties::EnabledStatistics::Chunk)
                    .set_key_value_metadata(Some(kv))
                    .build();
                // Without the embedded Arrow schema, pyarrow and polars take the file's
                // key-value metadata as the table's (`table.schema.metadata`); the column
                // types are plain Parquet ones either way.
                let options = parquet::arrow::arrow_writer::ArrowWriterOptions::new()
                    .with_properties(props)
                    .with_skip_arrow_metadata(true);
                let w =
                    parquet::arrow::ArrowWriter::try_new_with_options(file, schema(&self.columns), options)
                        .map_err(|e| parquet_error(&self.path, e))?;
                Sink::Parquet(Box::new(w))
            }
        })
    }

    /// Writes what is buffered and closes the file; `partial` marks a table that stops where
    /// the recording was damaged or cut (key-value metadata `mm.partial` in Parquet).
    pub fn finish(mut self, partial: Option<&str>) -> Result<u64> {
        self.flush()?;
        match self.sink.take().expect("flushed above") {
            Sink::Csv(w) => {
                let inner = w
                    .into_inner()
                    .map_err(|e| Error::io(&self.path, e.into_error()))?;
                let file = inner
                    .into_inner()
                    .map_err(|e| Error::io(&self.path, e.into_error()))?;
                file.sync_all().map_err(|e| Error::io(&self.path, e))?;
            }
            Sink::Parquet(mut w) => {
                if let Some(why) = partial {
                    w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(
                        "mm.partial".to_string(),
                        why.to_string(),
                    ));
                }
                w.close().map_err(|e| parquet_error(&self.path, e))?;
            }
        }
        Ok(self.written)
    }
}

fn parquet_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(path, std::io::Error::other(e.to_string()))
}

fn data_type(kind: CellKind) -> arrow_schema::DataType {
    use arrow_schema::DataType as D;
    match kind {
        CellKind::F64 => D::Float64,
        CellKind::F32 => D::Float32,
        CellKind::U64 => D::UInt64,
        CellKind::I64 => D::Int64,
        CellKind::U32 => D::UInt32,
        CellKind::I32 => D::Int32,
        CellKind::Bool => D::Boolean,
        CellKind::Str => D::Utf8,
        CellKind::Bytes => D::Binary,
    }
}

fn schema(columns: &[Column]) -> Arc<arrow_schema::Schema> {
    let fields: Vec<arrow_schema::Field> = columns
        .iter()
        .enumerate()
        // The leading columns are in every row; the others may be absent from some.
        .map(|(i, c)| arrow_schema::Field::new(&c.name, data_type(c.kind), i >= LEADING.len()))
        .collect();
    Arc::new(arrow_schema::Schema::new(fields))
}

/// Writes `text` to `path` through a buffered file, synced.
pub(crate) fn write_file(path: &Path, text: &str) -> Result<()> {
    let mut f = BufWriter::new(File::create(path).map_err(|e| Error::io(path, e))?);
    f.write_all(text.as_bytes()).map_err(|e| Error::io(path, e))?;
    let f = f.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
    f.sync_all().map_err(|e| Error::io(path, e))
}
