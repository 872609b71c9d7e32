#!/usr/bin/env python3
"""Evaluate an FLL rule base with fuzzylite (the independent engine of tests/fuzzylite.rs).

usage: fuzzylite_eval.py RULES.fll POINTS

POINTS has a header line of input names and one row of values per point; the output is one
line per point with every output variable's value, in the file's order, as Python repr (exact).
"""
import sys

import fuzzylite as fl


def main() -> int:
    rules_path, points_path = sys.argv[1], sys.argv[2]
    with open(rules_path, encoding="utf-8") as f:
        engine = fl.FllImporter().from_string(f.read())
    with open(points_path, encoding="utf-8") as f:
        lines = [l.split() for l in f if l.strip()]
    names, rows = lines[0], lines[1:]
    for row in rows:
        for name, value in zip(names, row):
            engine.input_variable(name).value = float(value)
        engine.process()
        print(" ".join(repr(float(v.value)) for v in engine.output_variables))
    return 0


if __name__ == "__main__":
    sys.exit(main())
