"""One sha256 of a dataset folder: every file's path and bytes, report*.json left out (they hold timings), and the
run's bookkeeping (`.tmp/`, `.locks/`: the last holder's pid and host).

    python scripts/tree_hash.py OUT [--ignore-content-hash | --data-only]

`--ignore-content-hash` blanks each shard's `content_hash` first (and `config_hash`, its name in shards of version
1): the hash that resume compares, which a change of what it covers changes while no image, depth map or
annotation does. `--data-only` leaves out `shards/` altogether (the batch layer's bookkeeping: its keys changed in
0.2.0) and hashes what a user reads: images, depth, annotations, urdf-attr.json, obj_info. Prints
`<hash16> <files> <folder>`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

CONTENT_HASH_KEYS = ("content_hash", "config_hash")  # the key, and its name in shards of version 1


def tree_hash(root: Path, ignore_content_hash: bool = False, data_only: bool = False) -> tuple[str, int]:
    h, n = hashlib.sha256(), 0
    left_out = (".tmp", ".locks", "shards") if data_only else (".tmp", ".locks")
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if not p.is_file() or p.name.startswith("report") or rel.parts[0] in left_out:
            continue
        data = p.read_bytes()
        if ignore_content_hash and rel.parts[0] == "shards":
            shard = {k: None if k in CONTENT_HASH_KEYS else v for k, v in json.loads(data).items()}
            data = json.dumps(shard, sort_keys=True).encode()
        h.update(str(rel).encode())
        h.update(hashlib.sha256(data).digest())
        n += 1
    return h.hexdigest()[:16], n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--ignore-content-hash", action="store_true")
    how.add_argument("--data-only", action="store_true", help="leave out shards/")
    args = ap.parse_args()
    if not args.root.is_dir():
        raise SystemExit(f"error: {args.root}: no such folder")
    digest, n = tree_hash(args.root, args.ignore_content_hash, args.data_only)
    print(digest, n, args.root)


if __name__ == "__main__":
    main()
