"""First set-up on a fresh clone: how long ``scripts/setup`` takes from nothing.

    python -m ductopus_ros.bench.first_setup [--runs 1]

Clones this repository's committed HEAD into a temporary folder (nothing beside it) and times
``scripts/setup`` there: the virtual environment from the hash-pinned lock, the colcon build of
the interfaces and the package, ``env.sh``. The installer's download cache is the user's, as on a
second clone on the same machine (a machine that never downloaded the wheels also pays for the
download). Goal: <= 90 s. Prints the set-up's own step timings and a final JSON line with the
summary rows.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from ductopus_ros.bench import ROOT

GOAL_S = 90.0


def one_setup() -> tuple[float, str]:
    with tempfile.TemporaryDirectory(prefix="ductopus-setup-") as tmp:
        clone = Path(tmp) / "ductopus_ros"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        t0 = time.monotonic()
        p = subprocess.run(["scripts/setup"], cwd=clone, capture_output=True, text=True)
        seconds = time.monotonic() - t0
        if p.returncode != 0:
            raise SystemExit(f"scripts/setup failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
        return seconds, p.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1)
    opts = ap.parse_args(argv)
    times = []
    for i in range(opts.runs):
        seconds, out = one_setup()
        times.append(seconds)
        print(f"run {i + 1}: scripts/setup on a fresh clone took {seconds:.1f} s")
        print("\n".join("  " + line for line in out.strip().splitlines()))
    median = statistics.median(times)
    verdict = "met" if median <= GOAL_S else "NOT met"
    print(f"first set-up on a fresh clone: median {median:.1f} s over {len(times)} run(s); "
          f"goal <= {GOAL_S:.0f} s: {verdict}")
    rows = [["first set-up on a fresh clone (s)", f"{median:.1f}", f"<= {GOAL_S:.0f}", verdict]]
    print(json.dumps({"header": ["figure", "value", "goal", "met"], "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
