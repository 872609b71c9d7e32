#!/usr/bin/env python3
"""Independent check of mm-export's tables (used by tests/export.rs).

    check_export.py FILE.mcap PARQUET_DIR [CSV_DIR]

Reads FILE.mcap with the official `mcap` package and decodes every message with
`mcap-protobuf-support` from the schemas the file embeds, then flattens each message a second
way, from the protobuf descriptors (block messages unrolled into one row per step, arrays
split per step as `name_j`, lists indexed, nested messages by path, enums by name). Every
table of PARQUET_DIR (read with pyarrow, and with pandas) must hold exactly those rows and
columns, every float bit for bit. CSV_DIR, when given, must hold the same cells as the
Parquet tables, floats parsed back to the same bits. Prints `checked N cells in T tables`;
exits 1 with the first difference otherwise.
"""
import csv
import json
import math
import struct
import sys
from collections import defaultdict

import pandas as pd
import pyarrow.parquet as pq
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def repeated(f):
    return f.is_repeated if hasattr(f, "is_repeated") else f.label == FieldDescriptor.LABEL_REPEATED


def scalar(f, v):
    if f.type == FieldDescriptor.TYPE_ENUM:
        e = f.enum_type.values_by_number.get(v)
        return e.name if e is not None else str(v)
    if f.type == FieldDescriptor.TYPE_BYTES:
        return bytes(v)
    return v


def flatten(msg, prefix, skip=()):
    out = []
    for f in msg.DESCRIPTOR.fields:
        if f.name in skip:
            continue
        v = getattr(msg, f.name)
        if repeated(f):
            if f.message_type is not None and f.message_type.GetOptions().map_entry:
                raise SystemExit(f"map field {f.name}: not expected in mm's schemas")
            for i, e in enumerate(v):
                if f.message_type is not None:
                    out += flatten(e, f"{prefix}{f.name}_{i}.")
                else:
                    out.append((f"{prefix}{f.name}_{i}", scalar(f, e)))
        elif f.message_type is not None:
            if msg.HasField(f.name):
                out += flatten(v, f"{prefix}{f.name}.")
        elif f.has_presence and not msg.HasField(f.name):
            continue
        else:
            out.append((prefix + f.name, scalar(f, v)))
    return out


def is_field(msg, name, kind):
    f = msg.DESCRIPTOR.fields_by_name.get(name)
    return f is not None and f.type == kind and not repeated(f)


def rows_of(msg, log_time, epoch, period):
    """(step, t_nanos, [(column, value)]) per row, as the exporter should make them."""
    U64, U32 = FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_UINT32
    t_log = log_time - epoch
    if is_field(msg, "first_step", U64) and is_field(msg, "steps", U32):
        steps = msg.steps
        fields = [f for f in msg.DESCRIPTOR.fields if f.name not in ("first_step", "steps")]
        rows = []
        for k in range(steps):
            cells = []
            for f in fields:
                v = getattr(msg, f.name)
                if repeated(f) and f.message_type is None:
                    w = len(v) // steps
                    for j in range(w):
                        name = f.name if w == 1 else f"{f.name}_{j}"
                        cells.append((name, scalar(f, v[k * w + j])))
                else:
                    cells += flatten_field(msg, f)
            step = msg.first_step + k
            rows.append((step, step * period, cells))
        return rows
    if is_field(msg, "step", U64):
        return [(msg.step, msg.step * period, flatten(msg, "", skip=("step",)))]
    return [(t_log // period, t_log, flatten(msg, ""))]


def flatten_field(msg, f):
    """The cells of one field of a block that is not a per-step array."""
    return [(n, v) for n, v in flatten(msg, "") if n == f.name or n.startswith((f.name + "_", f.name + "."))]


def same(a, b):
    if isinstance(b, float):
        if not isinstance(a, float):
            return False
        return struct.pack("<d", a) == struct.pack("<d", b)
    return a == b


def main():
    mcap_path, parquet_dir = sys.argv[1], sys.argv[2]
    csv_dir = sys.argv[3] if len(sys.argv) > 3 else None
    manifest = json.load(open(f"{parquet_dir}/export.json"))
    tables = {t["topic"]: t for t in manifest["tables"]}
    expected = defaultdict(list)
    epoch = period = None
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if schema.name == "mm.v1.RunHeader":
                epoch, period = decoded.epoch_nanos, decoded.arm_period_nanos
            if channel.topic not in tables:
                continue
            for step, t, cells in rows_of(decoded, message.log_time, epoch, period):
                expected[channel.topic].append((epoch + t, step, t / 1e9, cells))
        scenario_toml = None
        for record in reader.iter_metadata():
            if record.name == "mm.scenario":
                scenario_toml = record.metadata["toml"]
    checked = 0
    for topic, t in sorted(tables.items()):
        path = f"{parquet_dir}/{t['file']}"
        table = pq.read_table(path)
        meta = table.schema.metadata
        if meta[b"mm.topic"].decode() != topic or meta[b"mm.scenario"].decode() != scenario_toml:
            raise SystemExit(f"{path}: key-value metadata does not name {topic} and the file's scenario")
        rows = expected[topic]
        if table.num_rows != len(rows) or t["rows"] != len(rows):
            raise SystemExit(f"{path}: {table.num_rows} rows, the recording has {len(rows)}")
        names = {n for _, _, _, cells in rows for n, _ in cells}
        columns = table.column_names
        if columns[:3] != ["log_time_ns", "step", "t_s"] or set(columns[3:]) != names:
            raise SystemExit(f"{path}: columns {columns} differ from {sorted(names)}")
        data = {c: table.column(c).to_pylist() for c in columns}
        for i, (log_time, step, t_s, cells) in enumerate(rows):
            row = dict(cells)
            for c in columns:
                want = {"log_time_ns": log_time, "step": step, "t_s": t_s}.get(c, row.get(c))
                if not same(data[c][i], want):
                    raise SystemExit(f"{path}: row {i} (step {step}) column {c}: {data[c][i]!r}, recording {want!r}")
                checked += 1
        # pandas reads the same numbers (and unsigned columns stay unsigned).
        df = pd.read_parquet(path)
        if list(df.columns) != columns or str(df["step"].dtype) != "uint64":
            raise SystemExit(f"{path}: pandas sees columns {list(df.columns)} ({df['step'].dtype})")
        for c in columns[3:]:
            if table.schema.field(c).type == "double" and len(df) > 0:
                v = df[c].iloc[-1]
                if not (isinstance(v, float) and math.isnan(v) and data[c][-1] is None) and not same(float(v), data[c][-1]):
                    raise SystemExit(f"{path}: pandas reads {c} last as {v!r}, pyarrow as {data[c][-1]!r}")
        if csv_dir is not None:
            checked += check_csv(f"{csv_dir}/{t['file'].rsplit('.', 1)[0]}.csv", table, data)
    print(f"checked {checked} cells in {len(tables)} tables")


def check_csv(path, table, data):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        if header != table.column_names:
            raise SystemExit(f"{path}: header {header} differs from the Parquet table's")
        kinds = [str(table.schema.field(c).type) for c in header]
        n = 0
        for i, row in enumerate(reader):
            for c, kind, text in zip(header, kinds, row):
                want = data[c][i]
                if text == "" and kind == "string":
                    # CSV has one empty cell for an empty string and a missing one.
                    got = want if want in ("", None) else text
                elif text == "":
                    got = None
                elif kind in ("double", "float"):
                    got = float(text)
                elif kind == "bool":
                    got = {"true": True, "false": False}[text]
                elif kind in ("string",):
                    got = text
                else:
                    got = int(text)
                if kind == "float" and got is not None:
                    got = struct.unpack("<f", struct.pack("<f", got))[0]
                if not same(got, want):
                    raise SystemExit(f"{path}: row {i} column {c}: {text!r}, Parquet {want!r}")
                n += 1
        if i + 1 != table.num_rows:
            raise SystemExit(f"{path}: {i + 1} rows, Parquet {table.num_rows}")
    return n


if __name__ == "__main__":
    main()
