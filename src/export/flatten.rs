//! A message, decoded from the schema its file carries, as rows of named cells (issue 23):
//! one row per controller step. Block messages (`first_step`, `steps`, step-major arrays;
//! `schemas/mm/v1/recording.proto`) unroll into one row per step, an array of `w` values per
//! step into `name_0` … `name_{w−1}` (`name` when `w` is 1). Every other message is one row;
//! its lists are indexed (`transforms_0`), its nested messages flattened by path
//! (`transforms_0.translation.x`), its enums written by name.
//!
//! The schema comes from the file, not from mm's generated code, so a file of an older
//! format, or a Foxglove type, exports the same way (ARCHITECTURE.md, "Export").

use std::collections::BTreeMap;

use prost_reflect::{DynamicMessage, FieldDescriptor, Kind, MessageDescriptor, ReflectMessage, Value};

/// One value of a table.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Cell {
    F64(f64),
    F32(f32),
    U64(u64),
    I64(i64),
    U32(u32),
    I32(i32),
    Bool(bool),
    Str(String),
    Bytes(Vec<u8>),
}

/// The type of a column: the type of the cells it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CellKind {
    F64,
    F32,
    U64,
    I64,
    U32,
    I32,
    Bool,
    Str,
    Bytes,
}

impl Cell {
    pub fn kind(&self) -> CellKind {
        match self {
            Cell::F64(_) => CellKind::F64,
            Cell::F32(_) => CellKind::F32,
            Cell::U64(_) => CellKind::U64,
            Cell::I64(_) => CellKind::I64,
            Cell::U32(_) => CellKind::U32,
            Cell::I32(_) => CellKind::I32,
            Cell::Bool(_) => CellKind::Bool,
            Cell::Str(_) => CellKind::Str,
            Cell::Bytes(_) => CellKind::Bytes,
        }
    }
}

/// A message flattened: `rows` rows of `cells.len() / rows` cells each, row-major, all rows
/// with the same columns. `shape` lists every list length and optional field's presence met
/// on the way: two messages of one shape have the same column names, so names are only
/// worked out for a shape not seen before.
#[derive(Debug, Default)]
pub(crate) struct Flat {
    /// The step of the first row (block messages and messages with a `step` field).
    pub first_step: Option<u64>,
    pub rows: usize,
    pub cells: Vec<Cell>,
    pub shape: Vec<u32>,
}

/// How one channel's messages become rows.
pub(crate) struct Flattener {
    descriptor: MessageDescriptor,
    /// `first_step` and `steps`, when the message is a block.
    block: Option<(FieldDescriptor, FieldDescriptor)>,
    /// A top-level `step`, which becomes the table's `step` column.
    step: Option<FieldDescriptor>,
    /// The wire plan, when every field is a number ([`super::scalar`]).
    plan: Option<super::scalar::Plan>,
}

/// A message that cannot be flattened (a block array whose length is not a multiple of its
/// step count): the file is malformed there.
pub(crate) type Malformed = String;

/// The damage of a block whose array `field` holds `values` that do not split across `rows`.
pub(crate) fn uneven_block(first_step: u64, field: &str, values: usize, rows: usize) -> Malformed {
    format!("block at step {first_step}: field `{field}` holds {values} values for {rows} steps")
}

impl Flattener {
    pub fn new(descriptor: MessageDescriptor) -> Flattener {
        let unsigned = |name: &str, kind: Kind| {
            descriptor
                .get_field_by_name(name)
                .filter(|f| f.kind() == kind && !f.is_list())
        };
        let block = unsigned("first_step", Kind::Uint64).zip(unsigned("steps", Kind::Uint32));
        let step = if block.is_some() {
            None
        } else {
            unsigned("step", Kind::Uint64)
        };
        let plan = super::scalar::Plan::new(&descriptor, block.as_ref(), step.as_ref());
        Flattener {
            descriptor,
            block,
            step,
            plan,
        }
    }

    /// Flattens `message` into `flat` (cleared first).
    pub fn flatten(&self, message: &DynamicMessage, flat: &mut Flat) -> Result<(), Malformed> {
        flat.cells.clear();
        flat.shape.clear();
        flat.first_step = None;
        match &self.block {
            Some((first, steps)) => self.unroll(message, first, steps, flat, None),
            None => {
                flat.first_step = self.step.as_ref().and_then(|f| message.get_field(f).as_u64());
                flat.rows = 1;
                walk(message, self.skipped(), flat, None);
                Ok(())
            }
        }
    }

    /// The columns of `message`'s cells, in cell order.
    pub fn names(&self, message: &DynamicMessage) -> Vec<Column> {
        let mut names = Names::default();
        let mut flat = Flat::default();
        match &self.block {
            // A malformed block was refused by `flatten` before names are asked for.
            Some((first, steps)) => {
                let _ = self.unroll(message, first, steps, &mut flat, Some(&mut names));
            }
            None => walk(message, self.skipped(), &mut flat, Some(&mut names)),
        }
        names.out
    }

    fn skipped(&self) -> &[FieldDescriptor] {
        self.step.as_slice()
    }

    /// One row per step of a block; per-step arrays are split evenly across the steps, the
    /// block's other fields repeated on every row.
    fn unroll(
        &self,
        message: &DynamicMessage,
        first: &FieldDescriptor,
        steps: &FieldDescriptor,
        flat: &mut Flat,
        mut names: Option<&mut Names>,
    ) -> Result<(), Malformed> {
        let first_step = message.get_field(first).as_u64().unwrap_or(0);
        let rows = message.get_field(steps).as_u32().unwrap_or(0) as usize;
        flat.first_step = Some(first_step);
        flat.rows = rows;
        let fields: Vec<FieldDescriptor> = self
            .descriptor
            .fields()
            .filter(|f| f != first && f != steps)
            .collect();
        let values: Vec<_> = fields.iter().map(|f| message.get_field(f)).collect();
        let mut widths = Vec::with_capacity(fields.len());
        for (field, value) in fields.iter().zip(&values) {
            let width = match value.as_list() {
                Some(list) if is_scalar(field) => {
                    if rows == 0 || list.len() % rows != 0 {
                        return Err(uneven_block(first_step, field.name(), list.len(), rows));
                    }
                    list.len() / rows
                }
                _ => 0,
            };
            widths.push(width);
            flat.shape.push(width as u32);
        }
        // Names are the same for every row: worked out on the first.
        for k in 0..rows.max(usize::from(names.is_some())) {
            for ((field, value), &width) in fields.iter().zip(&values).zip(&widths) {
                match value.as_list() {
                    Some(list) if is_scalar(field) => {
                        for j in 0..width {
                            if let Some(n) = names.as_deref_mut() {
                                n.leaf(field, (width > 1).then_some(j));
                            }
                            if let Some(v) = list.get(k * width + j) {
                                flat.cells.push(cell(field, v));
                            }
                        }
                    }
                    _ => field_cells(field, value, message.has_field(field), flat, names.as_deref_mut()),
                }
            }
            if names.is_some() {
                break;
            }
        }
        Ok(())
    }
}

/// Column names built as the walk goes: `prefix` is the path of the message being walked.
/// Each name has a key, its path as (field number, list index + 1) pairs: the order of the
/// columns in the schema, whichever message first brought a column (a window that starts
/// after the first snapshot gets the same column order as the whole run).
#[derive(Default)]
struct Names {
    prefix: String,
    key_prefix: Vec<u32>,
    out: Vec<Column>,
}

/// A column's name and where the schema puts it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Column {
    pub name: String,
    pub key: Vec<u32>,
}

fn key_index(index: Option<usize>) -> u32 {
    index.map_or(0, |i| i as u32 + 1)
}

impl Names {
    fn leaf(&mut self, field: &FieldDescriptor, index: Option<usize>) {
        let name = field.name();
        let mut s = String::with_capacity(self.prefix.len() + name.len() + 3);
        s.push_str(&self.prefix);
        s.push_str(name);
        if let Some(i) = index {
            s.push('_');
            s.push_str(&i.to_string());
        }
        let mut key = self.key_prefix.clone();
        key.extend([field.number(), key_index(index)]);
        self.out.push(Column { name: s, key });
    }

    /// Walks into a nested message at `field` (`name_i` for list element `i`).
    fn enter(&mut self, field: &FieldDescriptor, index: Option<usize>) -> (usize, usize) {
        let len = (self.prefix.len(), self.key_prefix.len());
        self.prefix.push_str(field.name());
        if let Some(i) = index {
            self.prefix.push('_');
            self.prefix.push_str(&i.to_string());
        }
        self.prefix.push('.');
        self.key_prefix.extend([field.number(), key_index(index)]);
        len
    }

    fn leave(&mut self, (prefix, key): (usize, usize)) {
        self.prefix.truncate(prefix);
        self.key_prefix.truncate(key);
    }
}

/// Whether a field's values are scalars (not messages).
fn is_scalar(field: &FieldDescriptor) -> bool {
    !matches!(field.kind(), Kind::Message(_))
}

/// Every field of `message` but `skipped`, in field order.
fn walk(
    message: &DynamicMessage,
    skipped: &[FieldDescriptor],
    flat: &mut Flat,
    mut names: Option<&mut Names>,
) {
    for field in message.descriptor().fields() {
        if skipped.contains(&field) {
            continue;
        }
        let value = message.get_field(&field);
        field_cells(
            &field,
            &value,
            message.has_field(&field),
            flat,
            names.as_deref_mut(),
        );
    }
}

/// The cells of one field: a list element by element, a map as one cell of its entries
/// sorted by key, a nested message by path, an absent optional field as nothing.
fn field_cells(
    field: &FieldDescriptor,
    value: &Value,
    present: bool,
    flat: &mut Flat,
    mut names: Option<&mut Names>,
) {
    if field.is_map() {
        if let Some(n) = names {
            n.leaf(field, None);
        }
        let mut entries: Vec<(String, String)> = value
            .as_map()
            .map(|m| {
                m.iter()
                    .map(|(k, v)| (format!("{k:?}"), format!("{v:?}")))
                    .collect()
            })
            .unwrap_or_default();
        // A map's iteration order is its hasher's: sorted, the cell is the same every run.
        entries.sort();
        let text: Vec<String> = entries.into_iter().map(|(k, v)| format!("{k}={v}")).collect();
        flat.cells.push(Cell::Str(text.join(";")));
        return;
    }
    if let Some(list) = value.as_list() {
        flat.shape.push(list.len() as u32);
        for (i, v) in list.iter().enumerate() {
            element(field, v, Some(i), flat, names.as_deref_mut());
        }
        return;
    }
    if field.supports_presence() {
        flat.shape.push(u32::from(present));
        if !present {
            return;
        }
    }
    element(field, value, None, flat, names);
}

/// One value of a field (a list element when `index` is set).
fn element(
    field: &FieldDescriptor,
    value: &Value,
    index: Option<usize>,
    flat: &mut Flat,
    names: Option<&mut Names>,
) {
    match value.as_message() {
        Some(inner) => match names {
            Some(n) => {
                let len = n.enter(field, index);
                walk(inner, &[], flat, Some(n));
                n.leave(len);
            }
            None => walk(inner, &[], flat, None),
        },
        None => {
            if let Some(n) = names {
                n.leaf(field, index);
            }
            flat.cells.push(cell(field, value));
        }
    }
}

/// A scalar value as a cell; an enum by its name (its number when the schema has no name
/// for it).
fn cell(field: &FieldDescriptor, value: &Value) -> Cell {
    match value {
        Value::F64(v) => Cell::F64(*v),
        Value::F32(v) => Cell::F32(*v),
        Value::U64(v) => Cell::U64(*v),
        Value::I64(v) => Cell::I64(*v),
        Value::U32(v) => Cell::U32(*v),
        Value::I32(v) => Cell::I32(*v),
        Value::Bool(v) => Cell::Bool(*v),
        Value::String(v) => Cell::Str(v.clone()),
        Value::Bytes(v) => Cell::Bytes(v.to_vec()),
        Value::EnumNumber(n) => match field.kind() {
            Kind::Enum(e) => match e.get_value(*n) {
                Some(v) => Cell::Str(v.name().to_string()),
                None => Cell::Str(n.to_string()),
            },
            _ => Cell::I32(*n),
        },
        // Messages, lists and maps are walked into before a cell is asked for.
        Value::Message(_) | Value::List(_) | Value::Map(_) => Cell::Str(String::new()),
    }
}

/// The schemas a walk has met, and the flattener of a channel's messages from the schema the
/// file declared for it: what every reader of arbitrary channels (`mm-export`, `mm-diff`)
/// needs from the records before the messages. Descriptor pools are decoded once per schema
/// set (mm's schemas all carry the same one).
#[derive(Default)]
pub(crate) struct Schemas {
    /// Name, encoding and data by schema id.
    declared: BTreeMap<u16, (String, String, Vec<u8>)>,
    pools: BTreeMap<Vec<u8>, prost_reflect::DescriptorPool>,
}

impl Schemas {
    /// Notes a schema record.
    pub fn declare(&mut self, header: mcap::records::SchemaHeader, data: &[u8]) {
        self.declared
            .insert(header.id, (header.name, header.encoding, data.to_vec()));
    }

    /// The schema's name and a flattener for a channel's messages. The error is the file's
    /// damage (an undeclared or undecodable schema, or one that is not protobuf).
    pub fn flattener(&mut self, c: &mcap::records::Channel) -> Result<(String, Flattener), Malformed> {
        let (name, encoding, data) = self.declared.get(&c.schema_id).ok_or_else(|| {
            format!(
                "channel {} names schema {}, which the file does not declare",
                c.topic, c.schema_id
            )
        })?;
        if encoding != "protobuf" || c.message_encoding != "protobuf" {
            return Err(format!(
                "channel {} is `{}` with a `{encoding}` schema; only protobuf is read",
                c.topic, c.message_encoding
            ));
        }
        let pool = match self.pools.get(data) {
            Some(pool) => pool.clone(),
            None => {
                let pool = prost_reflect::DescriptorPool::decode(data.as_slice())
                    .map_err(|e| format!("schema {name} of {} does not decode: {e}", c.topic))?;
                self.pools.insert(data.clone(), pool.clone());
                pool
            }
        };
        let descriptor = pool
            .get_message_by_name(name)
            .ok_or_else(|| format!("schema {name} of {} does not define {name}", c.topic))?;
        Ok((name.clone(), Flattener::new(descriptor)))
    }
}

impl Flattener {
    /// Decodes one message and flattens it into `flat`: from the wire when the message is all
    /// numbers ([`super::scalar`]), else (or when the wire holds what the plan does not
    /// expect) through a `DynamicMessage`. `t_log` (simulated nanoseconds) names the message in
    /// the error.
    pub fn decode(&self, data: &[u8], t_log: u64, flat: &mut Flat) -> Result<(), Malformed> {
        if let Some(plan) = &self.plan {
            if let Ok(flattened) = plan.flatten(data, flat) {
                return flattened;
            }
        }
        self.decode_reflected(data, t_log, flat).map(drop)
    }

    /// Whether the messages are read from the wire ([`super::scalar`]).
    #[cfg(test)]
    pub fn has_plan(&self) -> bool {
        self.plan.is_some()
    }

    /// The columns of a message [`Flattener::decode`] took: decoded again through
    /// reflection, once per shape.
    pub fn names_of(&self, data: &[u8]) -> Vec<Column> {
        match DynamicMessage::decode(self.descriptor.clone(), data) {
            Ok(message) => self.names(&message),
            // `decode` accepted it, so the reflective decoder does too.
            Err(_) => Vec::new(),
        }
    }

    /// [`Flattener::decode`] through a `DynamicMessage`, which is returned.
    pub fn decode_reflected(
        &self,
        data: &[u8],
        t_log: u64,
        flat: &mut Flat,
    ) -> Result<DynamicMessage, Malformed> {
        let message = DynamicMessage::decode(self.descriptor.clone(), data).map_err(|e| {
            format!(
                "the message logged at {} s does not decode as {}: {e}",
                t_log as f64 / 1e9,
                self.descriptor.full_name()
            )
        })?;
        self.flatten(&message, flat)?;
        Ok(message)
    }
}

impl Flat {
    /// Row `k`'s step and simulated time (ns): a row that carries its step is timed by it,
    /// any other by its message's log time `t_log`, with step = time / arm period.
    pub fn row_time(&self, k: usize, t_log: u64, period_nanos: u64) -> (u64, u64) {
        match self.first_step {
            Some(first) => {
                let step = first + k as u64;
                (step, step * period_nanos)
            }
            None => (t_log / period_nanos, t_log),
        }
    }

    /// Cells per row.
    pub fn width(&self) -> usize {
        self.cells.len().checked_div(self.rows).unwrap_or(0)
    }
}
