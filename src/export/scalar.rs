//! Messages of numbers read straight from the protobuf wire, for `export::flatten`: a
//! message whose every field is a number or a bool, alone or repeated (all of mm's block
//! messages, and most of its others), becomes its cells without a `DynamicMessage` in between,
//! which allocated a `Value` per number and cost most of an export's or a diff's time
//! (ARCHITECTURE.md, "Export"). The cells are those the reflective walk gives, in the same
//! order with the same shape; `tests` below holds the two against each other. Anything the
//! plan does not expect (an unknown field, a field on another wire type, a malformed length)
//! is handed back, and the reflective decoder then gives the answer and the error text.

use prost::encoding::{decode_key, decode_varint, WireType};
use prost_reflect::{FieldDescriptor, Kind, MessageDescriptor};

use super::flatten::{Cell, Flat};

/// How a scalar field's values are written on the wire and read into cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    Double,
    Float,
    /// int64: varint, two's complement.
    Int64,
    Uint64,
    Sint64,
    Fixed64,
    Sfixed64,
    Int32,
    Uint32,
    Sint32,
    Fixed32,
    Sfixed32,
    Bool,
}

impl Scalar {
    fn of(kind: &Kind) -> Option<Scalar> {
        Some(match kind {
            Kind::Double => Scalar::Double,
            Kind::Float => Scalar::Float,
            Kind::Int64 => Scalar::Int64,
            Kind::Uint64 => Scalar::Uint64,
            Kind::Sint64 => Scalar::Sint64,
            Kind::Fixed64 => Scalar::Fixed64,
            Kind::Sfixed64 => Scalar::Sfixed64,
            Kind::Int32 => Scalar::Int32,
            Kind::Uint32 => Scalar::Uint32,
            Kind::Sint32 => Scalar::Sint32,
            Kind::Fixed32 => Scalar::Fixed32,
            Kind::Sfixed32 => Scalar::Sfixed32,
            Kind::Bool => Scalar::Bool,
            _ => return None,
        })
    }

    fn wire_type(self) -> WireType {
        match self {
            Scalar::Double | Scalar::Fixed64 | Scalar::Sfixed64 => WireType::SixtyFourBit,
            Scalar::Float | Scalar::Fixed32 | Scalar::Sfixed32 => WireType::ThirtyTwoBit,
            _ => WireType::Varint,
        }
    }

    /// The zero a proto3 field without presence reads as when absent.
    fn zero(self) -> Cell {
        self.cell(0)
    }

    /// A value's cell, from its wire bits (a varint, or the fixed bytes as an integer).
    fn cell(self, bits: u64) -> Cell {
        match self {
            Scalar::Double => Cell::F64(f64::from_bits(bits)),
            Scalar::Float => Cell::F32(f32::from_bits(bits as u32)),
            Scalar::Int64 | Scalar::Sfixed64 => Cell::I64(bits as i64),
            Scalar::Uint64 | Scalar::Fixed64 => Cell::U64(bits),
            Scalar::Sint64 => Cell::I64(((bits >> 1) as i64) ^ -((bits & 1) as i64)),
            Scalar::Int32 | Scalar::Sfixed32 => Cell::I32(bits as i32),
            Scalar::Uint32 | Scalar::Fixed32 => Cell::U32(bits as u32),
            Scalar::Sint32 => {
                let b = bits as u32;
                Cell::I32(((b >> 1) as i32) ^ -((b & 1) as i32))
            }
            Scalar::Bool => Cell::Bool(bits != 0),
        }
    }
}

/// One field of the plan, in the descriptor's field order.
#[derive(Debug, Clone)]
struct Field {
    name: String,
    number: u32,
    scalar: Scalar,
    list: bool,
    presence: bool,
}

/// Where a field's values went while the wire was read: the cells of list fields, the last
/// value (and whether there was one) of the others.
#[derive(Debug, Default, Clone)]
struct Slot {
    cells: Vec<Cell>,
    last: Option<u64>,
}

/// The wire plan of a message of numbers: its fields, the block's `first_step` and `steps`
/// (or the `step` of a one-row message), and a table from field number to field.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    fields: Vec<Field>,
    by_number: Vec<Option<usize>>,
    /// Indexes into `fields` of a block's `first_step` and `steps`.
    block: Option<(usize, usize)>,
    /// Index into `fields` of a one-row message's `step`.
    step: Option<usize>,
    slots: std::cell::RefCell<Vec<Slot>>,
}

/// Why the plan gave a message back: the reflective decoder handles it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Unexpected;

impl Plan {
    /// The plan of `descriptor`, if every field is a number or a bool (alone or repeated) and a
    /// block's other fields are all repeated (the shapes the reflective walk unrolls the
    /// same way on every row). `block` and `step` are the flattener's own choices.
    pub(crate) fn new(
        descriptor: &MessageDescriptor,
        block: Option<&(FieldDescriptor, FieldDescriptor)>,
        step: Option<&FieldDescriptor>,
    ) -> Option<Plan> {
        let mut fields = Vec::new();
        for f in descriptor.fields() {
            if f.is_map() {
                return None;
            }
            fields.push(Field {
                name: f.name().to_string(),
                number: f.number(),
                scalar: Scalar::of(&f.kind())?,
                list: f.is_list(),
                presence: f.supports_presence(),
            });
        }
        let index = |f: &FieldDescriptor| fields.iter().position(|x| x.number == f.number());
        let block = match block {
            Some((first, steps)) => Some((index(first)?, index(steps)?)),
            None => None,
        };
        if let Some((first, steps)) = block {
            // A block's single fields repeat on every row; one with presence would add to the
            // shape on every row too, which is left to the reflective walk.
            let plain = fields
                .iter()
                .enumerate()
                .all(|(i, f)| i == first || i == steps || f.list || !f.presence);
            if !plain {
                return None;
            }
        }
        let step = match step {
            Some(f) => Some(index(f)?),
            None => None,
        };
        let max = fields.iter().map(|f| f.number).max().unwrap_or(0);
        if max > 4096 {
            return None;
        }
        let mut by_number = vec![None; max as usize + 1];
        for (i, f) in fields.iter().enumerate() {
            by_number[f.number as usize] = Some(i);
        }
        let slots = std::cell::RefCell::new(vec![Slot::default(); fields.len()]);
        Some(Plan {
            fields,
            by_number,
            block,
            step,
            slots,
        })
    }

    /// Flattens `data` into `flat` (cleared first) as the reflective walk would; a block whose
    /// arrays do not split evenly across its steps is `Ok(Err(why))`, as there.
    pub(crate) fn flatten(
        &self,
        data: &[u8],
        flat: &mut Flat,
    ) -> Result<Result<(), super::flatten::Malformed>, Unexpected> {
        let mut slots = self.slots.borrow_mut();
        for s in slots.iter_mut() {
            s.cells.clear();
            s.last = None;
        }
        self.read(data, &mut slots)?;
        flat.cells.clear();
        flat.shape.clear();
        flat.first_step = None;
        let value = |slots: &[Slot], i: usize| slots[i].last.unwrap_or(0);
        match self.block {
            Some((first, steps)) => {
                let first_step = value(&slots, first);
                let rows = value(&slots, steps) as u32 as usize;
                flat.first_step = Some(first_step);
                flat.rows = rows;
                // (field, values per step, whether a list); a single field's one value repeats
                // on every row.
                let mut others = Vec::with_capacity(self.fields.len());
                for (i, f) in self.fields.iter().enumerate() {
                    if i == first || i == steps {
                        continue;
                    }
                    let width = if f.list {
                        let n = slots[i].cells.len();
                        if rows == 0 || n % rows != 0 {
                            return Ok(Err(super::flatten::uneven_block(first_step, &f.name, n, rows)));
                        }
                        n / rows
                    } else {
                        let value = slots[i].last.map_or(f.scalar.zero(), |b| f.scalar.cell(b));
                        slots[i].cells.push(value);
                        0
                    };
                    flat.shape.push(width as u32);
                    others.push((i, width, f.list));
                }
                flat.cells
                    .reserve(others.iter().map(|&(_, w, _)| w.max(1) * rows).sum());
                for k in 0..rows {
                    for &(i, w, list) in &others {
                        let cells = &slots[i].cells;
                        if list {
                            flat.cells.extend_from_slice(&cells[k * w..(k + 1) * w]);
                        } else {
                            flat.cells.push(cells[0].clone());
                        }
                    }
                }
            }
            None => {
                flat.first_step = self.step.map(|i| value(&slots, i));
                flat.rows = 1;
                for (i, f) in self.fields.iter().enumerate() {
                    if Some(i) == self.step {
                        continue;
                    }
                    if f.list {
                        flat.shape.push(slots[i].cells.len() as u32);
                        flat.cells.extend_from_slice(&slots[i].cells);
                    } else if f.presence {
                        flat.shape.push(u32::from(slots[i].last.is_some()));
                        if let Some(bits) = slots[i].last {
                            flat.cells.push(f.scalar.cell(bits));
                        }
                    } else {
                        flat.cells
                            .push(slots[i].last.map_or(f.scalar.zero(), |b| f.scalar.cell(b)));
                    }
                }
            }
        }
        Ok(Ok(()))
    }

    /// Reads the wire into the slots.
    fn read(&self, mut data: &[u8], slots: &mut [Slot]) -> Result<(), Unexpected> {
        while !data.is_empty() {
            let (number, wire) = decode_key(&mut data).map_err(|_| Unexpected)?;
            let i = self
                .by_number
                .get(number as usize)
                .copied()
                .flatten()
                .ok_or(Unexpected)?;
            let f = &self.fields[i];
            let slot = &mut slots[i];
            if wire == WireType::LengthDelimited && f.list {
                let len = decode_varint(&mut data).map_err(|_| Unexpected)? as usize;
                if len > data.len() {
                    return Err(Unexpected);
                }
                let (mut packed, rest) = data.split_at(len);
                data = rest;
                match f.scalar.wire_type() {
                    WireType::SixtyFourBit => {
                        if packed.len() % 8 != 0 {
                            return Err(Unexpected);
                        }
                        slot.cells.extend(
                            packed
                                .chunks_exact(8)
                                .map(|b| f.scalar.cell(u64::from_le_bytes(b.try_into().expect("8 bytes")))),
                        );
                    }
                    WireType::ThirtyTwoBit => {
                        if packed.len() % 4 != 0 {
                            return Err(Unexpected);
                        }
                        slot.cells.extend(packed.chunks_exact(4).map(|b| {
                            f.scalar
                                .cell(u64::from(u32::from_le_bytes(b.try_into().expect("4 bytes"))))
                        }));
                    }
                    _ => {
                        while !packed.is_empty() {
                            let v = decode_varint(&mut packed).map_err(|_| Unexpected)?;
                            slot.cells.push(f.scalar.cell(v));
                        }
                    }
                }
                continue;
            }
            if wire != f.scalar.wire_type() {
                return Err(Unexpected);
            }
            let bits = match wire {
                WireType::SixtyFourBit => {
                    let b = data.get(..8).ok_or(Unexpected)?;
                    data = &data[8..];
                    u64::from_le_bytes(b.try_into().expect("8 bytes"))
                }
                WireType::ThirtyTwoBit => {
                    let b = data.get(..4).ok_or(Unexpected)?;
                    data = &data[4..];
                    u64::from(u32::from_le_bytes(b.try_into().expect("4 bytes")))
                }
                _ => decode_varint(&mut data).map_err(|_| Unexpected)?,
            };
            if f.list {
                slot.cells.push(f.scalar.cell(bits));
            } else {
                slot.last = Some(bits);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use prost::encoding::{encode_key, encode_varint, WireType};

    use super::super::flatten::{Flat, Flattener};

    fn flattener(message: &str) -> Flattener {
        let pool = prost_reflect::DescriptorPool::decode(crate::format::DESCRIPTOR_SET).unwrap();
        Flattener::new(pool.get_message_by_name(message).unwrap())
    }

    /// The wire path's and the reflective path's flattening of `data`, as text (f64 Debug is
    /// its shortest round-trip form: two texts are equal exactly when the bits are, but NaN).
    fn both(f: &Flattener, data: &[u8]) -> (String, String) {
        let mut fast = Flat::default();
        let fast_result = f.decode(data, 0, &mut fast);
        let mut slow = Flat::default();
        let slow_result = f.decode_reflected(data, 0, &mut slow).map(drop);
        let text = |flat: &Flat, r: &Result<(), String>| {
            format!(
                "{r:?} {:?} {} {:?} {:?}",
                flat.first_step, flat.rows, flat.shape, flat.cells
            )
        };
        (text(&fast, &fast_result), text(&slow, &slow_result))
    }

    /// Every message of a recording (every mm type and Foxglove type it writes) flattens to
    /// the same cells and shape by the wire plan as by reflection, and the block types do
    /// take the wire path.
    #[test]
    fn the_wire_plan_gives_the_reflective_walk_s_cells_on_every_recorded_message() {
        let mut loaded = crate::scenario::LoadedScenario::default_scenario().unwrap();
        loaded.scenario.timing.duration_s = 0.3;
        let mut bytes = std::io::Cursor::new(Vec::new());
        crate::record::record_inline_to(&loaded, &mut bytes, false, None).unwrap();
        let bytes = bytes.into_inner();
        let mut flatteners: std::collections::BTreeMap<String, Flattener> = Default::default();
        let mut planned = std::collections::BTreeSet::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            let f = flatteners.entry(m.channel.topic.clone()).or_insert_with(|| {
                let pool = prost_reflect::DescriptorPool::decode(&schema.data[..]).unwrap();
                Flattener::new(pool.get_message_by_name(&schema.name).unwrap())
            });
            if f.has_plan() {
                planned.insert(m.channel.topic.clone());
            }
            let (fast, slow) = both(f, &m.data);
            assert_eq!(fast, slow, "{}", m.channel.topic);
        }
        for topic in [
            "/plant/state",
            "/reference",
            "/arm/pid/input",
            "/arm/pid/output",
            "/arm/precompensator/input",
            "/arm/precompensator/output",
            "/platform/flc/input",
            "/platform/flc/output",
        ] {
            assert!(
                planned.contains(topic),
                "{topic} is read from the wire: {planned:?}"
            );
        }
    }

    fn double(out: &mut Vec<u8>, field: u32, v: f64) {
        encode_key(field, WireType::SixtyFourBit, out);
        out.extend_from_slice(&v.to_le_bytes());
    }

    fn varint(out: &mut Vec<u8>, field: u32, v: u64) {
        encode_key(field, WireType::Varint, out);
        encode_varint(v, out);
    }

    /// Encodings a writer other than prost may produce: repeated numbers not packed, packed
    /// and not mixed, fields out of order, a single field written twice (the last wins), a
    /// value of -0 and a NaN's payload; then what the plan hands back (an unknown field, a
    /// wrong wire type, a cut packed array) and the uneven block, with the reflective error.
    #[test]
    fn unusual_encodings_flatten_as_reflection_does_and_damage_says_the_same() {
        let pid = flattener("mm.v1.PidOutput");
        let mut m = Vec::new();
        double(&mut m, 3, 1.5);
        varint(&mut m, 2, 7);
        double(&mut m, 3, -0.0);
        // Packed: two more torques.
        encode_key(3, WireType::LengthDelimited, &mut m);
        encode_varint(16, &mut m);
        m.extend_from_slice(&2.5f64.to_le_bytes());
        m.extend_from_slice(&f64::from_bits(0x7ff8_0000_0000_0001).to_le_bytes());
        varint(&mut m, 1, 40);
        varint(&mut m, 2, 2);
        varint(&mut m, 5, 1);
        varint(&mut m, 5, 0);
        encode_key(4, WireType::LengthDelimited, &mut m);
        encode_varint(0, &mut m);
        let (fast, slow) = both(&pid, &m);
        assert_eq!(fast, slow);
        assert!(fast.starts_with("Ok(()) Some(40) 2 [2, 0, 1]"), "{fast}");

        let input = flattener("mm.v1.PidInput");
        let mut m = Vec::new();
        varint(&mut m, 2, 2);
        for v in [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] {
            double(&mut m, 3, v);
        }
        double(&mut m, 5, 0.001);
        let (fast, slow) = both(&input, &m);
        assert_eq!(fast, slow);
        // dt_s repeats on both rows.
        assert_eq!(fast.matches("F64(0.001)").count(), 2, "{fast}");

        let platform = flattener("mm.v1.PlatformControlInput");
        let mut m = Vec::new();
        double(&mut m, 3, 1.0);
        varint(&mut m, 1, 9);
        double(&mut m, 3, 2.0);
        let (fast, slow) = both(&platform, &m);
        assert_eq!(fast, slow);
        assert!(fast.contains("Some(9)") && fast.contains("F64(2.0)"), "{fast}");

        let mut damaged = Vec::new();
        for bad in [
            // An unknown field: kept by reflection as unknown, not a column.
            {
                let mut m = Vec::new();
                varint(&mut m, 99, 1);
                varint(&mut m, 2, 1);
                double(&mut m, 3, 1.0);
                m
            },
            // A double sent as a varint.
            {
                let mut m = Vec::new();
                varint(&mut m, 3, 1);
                m
            },
            // A packed array cut short.
            {
                let mut m = Vec::new();
                encode_key(3, WireType::LengthDelimited, &mut m);
                encode_varint(16, &mut m);
                m.extend_from_slice(&1.0f64.to_le_bytes());
                m
            },
            // Three torques for two steps.
            {
                let mut m = Vec::new();
                varint(&mut m, 2, 2);
                for v in [1.0, 2.0, 3.0] {
                    double(&mut m, 3, v);
                }
                m
            },
        ] {
            let (fast, slow) = both(&pid, &bad);
            assert_eq!(fast, slow);
            damaged.push(fast);
        }
        assert!(
            damaged[3].contains("field `torque_nm` holds 3 values for 2 steps"),
            "{}",
            damaged[3]
        );
        assert!(
            damaged[1].starts_with("Err(") && damaged[2].starts_with("Err("),
            "{damaged:?}"
        );
    }
}
