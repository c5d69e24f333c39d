"""The ``granflow`` command: parse, call, print (nothing physical lives here)."""

from __future__ import annotations

import argparse
import sys


def _cmd_check(args) -> int:
    from granflow.spec import SpecError, format_spec, load_spec

    try:
        spec = load_spec(args.spec, profile=args.profile)
    except SpecError as exc:
        print(f"granflow: {exc}", file=sys.stderr)
        return 2
    print(format_spec(spec), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="granflow", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="validate a TOML experiment spec and print it resolved")
    c.add_argument("spec")
    c.add_argument("--profile", default=None, help="apply [profiles.NAME] overrides")
    c.set_defaults(func=_cmd_check)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
