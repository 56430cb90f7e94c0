"""Compare two ``msotool run`` output folders byte by byte, all but the run's timings.

Usage: ``python3 scripts/compare_runs.py BEFORE_OUT AFTER_OUT`` (exit 1 if anything differs). The timings
are cut from the bytes, not parsed away: ``report.json``'s ``"timings_s": {...}`` block and
``report.html``'s "Timings (s)" table; every other byte of every file must be the same.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_TIMINGS = {
    "report.json": re.compile(rb'\n  "timings_s": \{.*?\n  \},', re.S),
    "report.html": re.compile(rb"<h2[^>]*>Timings \(s\)</h2><table>.*?</table>", re.S),
}


def without_timings(path: Path) -> bytes:
    data = path.read_bytes()
    pattern = _TIMINGS.get(path.name)
    return pattern.sub(b"", data, count=1) if pattern else data


def differences(a: Path, b: Path) -> list[str]:
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    out = [f"only in one folder: {p}" for p in sorted(set(fa) ^ set(fb))]
    out += [f"differs: {p}" for p in fa if p in fb and without_timings(a / p) != without_timings(b / p)]
    return out


def main(argv: list[str]) -> int:
    a, b = Path(argv[0]), Path(argv[1])
    diffs = differences(a, b)
    for line in diffs:
        print(line)
    n = sum(1 for p in a.rglob("*") if p.is_file())
    print(f"{a} vs {b}: {n} files, {len(diffs)} differences")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
