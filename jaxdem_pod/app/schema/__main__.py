"""Regenerate docs/configs.md and experiments/*.toml from the schema.

    python -m jaxdem_pod.app.schema --write    # rewrite the files that differ
    python -m jaxdem_pod.app.schema --check    # exit 1 and list them (what the tests check)

Run from the repository root (or pass --root).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .docs import stale

def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxdem_pod.app.schema", description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true", help="rewrite the generated files that differ")
    mode.add_argument("--check", action="store_true", help="list the generated files that differ; exit 1 if any")
    p.add_argument("--root", default=".", help="repository root (default: the current directory)")
    args = p.parse_args(argv)
    from ..config import generated_files   # the experiments' schemas, collected
    files = generated_files(Path(args.root))
    todo = stale(files)
    for path in todo:
        if args.write:
            path.write_text(files[path])
        print(f"{'wrote' if args.write else 'stale'}: {path}")
    return 1 if todo and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
