"""bag_recover: rebuild a bag that a crash (kill -9, power loss) left without summary or metadata.

Usage::

    bag_recover BAG_DIR [--no-backup] [--quiet]

Every ``.mcap`` file of the bag directory that does not end with a valid footer is scanned front
to back; all complete chunks (size and CRC checked) are kept and written into a fresh file with
summary, indexes and the rosbag2 metadata record, the damaged original staying beside it as
``<file>.mcap.truncated`` (unless ``--no-backup``). Then ``metadata.yaml`` is rebuilt for all
files. Prints how many messages were kept per topic. Exit status 0 on success, 2 with a clear
message for an empty, non-MCAP or missing file. A bar shows progress on large bags.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from ductopus_ros.core.recording.metadata import BagError, bag_files
from ductopus_ros.core.recording.recovery import recover_bag


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bag_recover", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="bag directory (or one .mcap file inside it)")
    ap.add_argument("--no-backup", action="store_true",
                    help="do not keep the damaged original as <file>.mcap.truncated")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    bag = Path(args.bag)
    if bag.is_file() and bag.suffix == ".mcap":
        bag = bag.parent
    if not bag.exists():
        print(f"[ERROR] {bag} does not exist", file=sys.stderr)
        return 2
    total = sum(p.stat().st_size for p in bag_files(bag)) if bag.is_dir() else 0
    bar = None
    if not args.quiet and total:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="B", unit_scale=True, desc="scanning", file=sys.stderr)
    try:
        report = recover_bag(bag, keep_backup=not args.no_backup,
                                progress=bar.update if bar else None)
    except BagError as exc:
        if bar:
            bar.close()
        print(f"[ERROR] {exc}", file=sys.stderr)
        return 2
    if bar:
        bar.close()
    print(report.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
