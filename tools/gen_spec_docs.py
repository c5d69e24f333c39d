#!/usr/bin/env python
"""Write docs/spec.md from the spec schema (granflow/spec/schema.py).

Usage: python tools/gen_spec_docs.py [--check] [--output PATH]
With --check nothing is written and the exit status is 1 if the file is stale.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granflow.spec import schema_reference_markdown  # noqa: E402

DEFAULT_OUTPUT = ROOT / "docs" / "spec.md"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the file differs from the schema")
    ap.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = ap.parse_args(argv)
    text = schema_reference_markdown()
    if args.check:
        old = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if old != text:
            diff = difflib.unified_diff(old.splitlines(True), text.splitlines(True),
                                        str(args.output), "generated", n=1)
            sys.stdout.writelines(list(diff)[:60])
            print(f"{args.output} is stale; run: python tools/gen_spec_docs.py", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
