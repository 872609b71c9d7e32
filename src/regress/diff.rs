//! The first difference between two protobuf messages of the same type, by field name, read
//! from the schema a recording embeds (its FileDescriptorSet): works for every channel,
//! mm's own and Foxglove's, without generated code for either.

use std::collections::BTreeMap;

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FileDescriptorSet};

/// Message types by fully qualified name (no leading dot).
#[derive(Debug, Default)]
pub(crate) struct Schemas {
    messages: BTreeMap<String, DescriptorProto>,
}

/// Where two messages first differ.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FieldDifference {
    /// Dotted path with indices, e.g. `desired_rad[7]` or `transforms[2].translation.x`.
    pub field: String,
    /// Index into the top-level repeated field, when the difference is inside one.
    pub top_index: Option<usize>,
    /// The golden file's value, as text.
    pub golden: String,
    /// The fresh recording's value, as text.
    pub fresh: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Value {
    Varint(u64),
    Fixed64(u64),
    Fixed32(u32),
    Bytes(Vec<u8>),
}

impl Schemas {
    /// Adds every message type of a serialized FileDescriptorSet.
    pub fn add(&mut self, descriptor_set: &[u8]) {
        let Ok(set) = FileDescriptorSet::decode(descriptor_set) else {
            return;
        };
        for file in set.file {
            let package = file.package.clone().unwrap_or_default();
            for m in file.message_type {
                self.add_message(&package, m);
            }
        }
    }

    fn add_message(&mut self, scope: &str, m: DescriptorProto) {
        let name = if scope.is_empty() {
            m.name().to_string()
        } else {
            format!("{scope}.{}", m.name())
        };
        for nested in m.nested_type.clone() {
            self.add_message(&name, nested);
        }
        self.messages.insert(name, m);
    }

    /// The first field (in field-number order) whose values differ between two encodings of
    /// `message` (fully qualified), inside the field path `prefix`; `None` if they decode to
    /// the same values. Bytes that do not parse are compared as bytes.
    pub fn first_difference(
        &self,
        message: &str,
        a: &[u8],
        b: &[u8],
        prefix: &str,
    ) -> Option<FieldDifference> {
        let (Some(fa), Some(fb)) = (parse(a), parse(b)) else {
            return (a != b).then(|| FieldDifference {
                field: if prefix.is_empty() {
                    "(message)".into()
                } else {
                    prefix.into()
                },
                top_index: None,
                golden: format!("{} bytes", a.len()),
                fresh: format!("{} bytes", b.len()),
            });
        };
        let descriptor = self.messages.get(message.trim_start_matches('.'));
        let numbers: std::collections::BTreeSet<u32> = fa.keys().chain(fb.keys()).copied().collect();
        for number in numbers {
            let empty = Vec::new();
            let (va, vb) = (
                fa.get(&number).unwrap_or(&empty),
                fb.get(&number).unwrap_or(&empty),
            );
            if va == vb {
                continue;
            }
            let field = descriptor.and_then(|d| {
                d.field
                    .iter()
                    .find(|f| i64::from(f.number()) == i64::from(number))
            });
            let name = field.map_or_else(|| format!("#{number}"), |f| f.name().to_string());
            let path = if prefix.is_empty() {
                name
            } else {
                format!("{prefix}.{name}")
            };
            let top = prefix.is_empty();
            let Some(field) = field else {
                return Some(FieldDifference {
                    field: path,
                    top_index: None,
                    golden: format!("{va:?}"),
                    fresh: format!("{vb:?}"),
                });
            };
            let difference = if field.r#type() == Type::Message {
                self.message_difference(field, &path, va, vb, top)
            } else {
                scalar_difference(field, path, va, vb, top)
            };
            if difference.is_some() {
                return difference;
            }
        }
        None
    }

    /// The first difference inside a message-typed field (each element of a repeated one),
    /// `None` when every element decodes the same.
    fn message_difference(
        &self,
        field: &prost_types::FieldDescriptorProto,
        path: &str,
        va: &[Value],
        vb: &[Value],
        top: bool,
    ) -> Option<FieldDifference> {
        let repeated = field.label() == Label::Repeated;
        let type_name = field.type_name().to_string();
        let n = va.len().max(vb.len());
        for i in 0..n {
            let item = if repeated {
                format!("{path}[{i}]")
            } else {
                path.to_string()
            };
            match (va.get(i), vb.get(i)) {
                (Some(Value::Bytes(x)), Some(Value::Bytes(y))) => {
                    if let Some(mut d) = self.first_difference(&type_name, x, y, &item) {
                        if top && repeated {
                            d.top_index = Some(i);
                        }
                        return Some(d);
                    }
                }
                (x, y) => {
                    return Some(FieldDifference {
                        field: item,
                        top_index: (top && repeated).then_some(i),
                        golden: x.map_or("(absent)".into(), |_| "(present)".into()),
                        fresh: y.map_or("(absent)".into(), |_| "(present)".into()),
                    })
                }
            }
        }
        None
    }
}

/// The first differing value of a scalar field (a repeated one element by element, then its
/// length), `None` when they are equal.
fn scalar_difference(
    field: &prost_types::FieldDescriptorProto,
    path: String,
    va: &[Value],
    vb: &[Value],
    top: bool,
) -> Option<FieldDifference> {
    let repeated = field.label() == Label::Repeated;
    let (xa, xb) = (scalars(field.r#type(), va), scalars(field.r#type(), vb));
    let n = xa.len().max(xb.len());
    for i in 0..n {
        if xa.get(i) != xb.get(i) {
            let show = |x: Option<&Scalar>| x.map_or("(absent)".into(), |s| s.to_string());
            let mut fresh = show(xb.get(i));
            if let (Some(Scalar::Double(g)), Some(Scalar::Double(f))) = (xa.get(i), xb.get(i)) {
                fresh = format!("{fresh} ({} ULP)", crate::math::ulps(*g, *f));
            }
            return Some(FieldDifference {
                field: if repeated { format!("{path}[{i}]") } else { path },
                top_index: (top && repeated).then_some(i),
                golden: show(xa.get(i)),
                fresh,
            });
        }
    }
    if xa.len() != xb.len() {
        return Some(FieldDifference {
            field: path,
            top_index: None,
            golden: format!("{} values", xa.len()),
            fresh: format!("{} values", xb.len()),
        });
    }
    None
}

/// A decoded scalar, for display and comparison.
#[derive(Debug, Clone, PartialEq)]
enum Scalar {
    Double(f64),
    Float(f32),
    Unsigned(u64),
    Signed(i64),
    Bool(bool),
    Text(String),
}

impl std::fmt::Display for Scalar {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scalar::Double(v) => write!(f, "{v:?}"),
            Scalar::Float(v) => write!(f, "{v:?}"),
            Scalar::Unsigned(v) => write!(f, "{v}"),
            Scalar::Signed(v) => write!(f, "{v}"),
            Scalar::Bool(v) => write!(f, "{v}"),
            Scalar::Text(v) => write!(f, "{v:?}"),
        }
    }
}

/// The field's values, unpacking packed repeated scalars.
fn scalars(ty: Type, values: &[Value]) -> Vec<Scalar> {
    let mut out = Vec::new();
    for v in values {
        match v {
            Value::Bytes(b) => match ty {
                Type::String | Type::Bytes => out.push(Scalar::Text(String::from_utf8_lossy(b).into_owned())),
                Type::Double | Type::Fixed64 | Type::Sfixed64 => {
                    for c in b.chunks_exact(8) {
                        out.push(scalar_of(
                            ty,
                            &Value::Fixed64(u64::from_le_bytes(c.try_into().unwrap())),
                        ));
                    }
                }
                Type::Float | Type::Fixed32 | Type::Sfixed32 => {
                    for c in b.chunks_exact(4) {
                        out.push(scalar_of(
                            ty,
                            &Value::Fixed32(u32::from_le_bytes(c.try_into().unwrap())),
                        ));
                    }
                }
                _ => {
                    let mut rest: &[u8] = b;
                    while !rest.is_empty() {
                        let Ok(x) = prost::encoding::decode_varint(&mut rest) else {
                            break;
                        };
                        out.push(scalar_of(ty, &Value::Varint(x)));
                    }
                }
            },
            other => out.push(scalar_of(ty, other)),
        }
    }
    out
}

fn scalar_of(ty: Type, v: &Value) -> Scalar {
    match (ty, v) {
        (Type::Double, Value::Fixed64(x)) => Scalar::Double(f64::from_bits(*x)),
        (Type::Float, Value::Fixed32(x)) => Scalar::Float(f32::from_bits(*x)),
        (Type::Bool, Value::Varint(x)) => Scalar::Bool(*x != 0),
        (Type::Sint32 | Type::Sint64, Value::Varint(x)) => {
            Scalar::Signed(((x >> 1) as i64) ^ -((x & 1) as i64))
        }
        (Type::Int32 | Type::Int64 | Type::Enum, Value::Varint(x)) => Scalar::Signed(*x as i64),
        (Type::Sfixed64, Value::Fixed64(x)) => Scalar::Signed(*x as i64),
        (Type::Sfixed32, Value::Fixed32(x)) => Scalar::Signed(i64::from(*x as i32)),
        (_, Value::Varint(x)) | (_, Value::Fixed64(x)) => Scalar::Unsigned(*x),
        (_, Value::Fixed32(x)) => Scalar::Unsigned(u64::from(*x)),
        (_, Value::Bytes(b)) => Scalar::Text(format!("{} bytes", b.len())),
    }
}

/// Fields by number, values in wire order; `None` if the bytes are not a message.
fn parse(mut buf: &[u8]) -> Option<BTreeMap<u32, Vec<Value>>> {
    let mut fields: BTreeMap<u32, Vec<Value>> = BTreeMap::new();
    while !buf.is_empty() {
        let key = prost::encoding::decode_varint(&mut buf).ok()?;
        let number = u32::try_from(key >> 3).ok()?;
        let value = match key & 7 {
            0 => Value::Varint(prost::encoding::decode_varint(&mut buf).ok()?),
            1 => {
                let (word, rest) = buf.split_first_chunk::<8>()?;
                buf = rest;
                Value::Fixed64(u64::from_le_bytes(*word))
            }
            2 => {
                let len = usize::try_from(prost::encoding::decode_varint(&mut buf).ok()?).ok()?;
                if len > buf.len() {
                    return None;
                }
                let (data, rest) = buf.split_at(len);
                buf = rest;
                Value::Bytes(data.to_vec())
            }
            5 => {
                let (word, rest) = buf.split_first_chunk::<4>()?;
                buf = rest;
                Value::Fixed32(u32::from_le_bytes(*word))
            }
            _ => return None,
        };
        fields.entry(number).or_default().push(value);
    }
    Some(fields)
}
