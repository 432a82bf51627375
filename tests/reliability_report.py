"""Write the figures of ``make reliability`` into RELIABILITY.md and print them.

Usage:
    python tests/reliability_report.py FIGURES.jsonl RELIABILITY.md

FIGURES.jsonl holds the lines :func:`reliability.record` appended during the run. The
table replaces what lies between the two marker lines of RELIABILITY.md; the rest of the
document (the promises and how each is tested) is left as written.
"""

import json
import platform
import sys
import time
from pathlib import Path

START = "<!-- figures:start (written by make reliability) -->"
END = "<!-- figures:end -->"


def load_rows(path):
    rows = []
    for number, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise SystemExit(f"{path}:{number}: not a JSON line ({err})") from err
    if not rows:
        raise SystemExit(f"{path}: no figures; did the slow tests run?")
    return rows


def format_value(value, unit):
    if isinstance(value, float):
        value = f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    return f"{value} {unit}".strip()


def table(rows):
    lines = [
        "| promise | figure | measured | bound | holds |",
        "|---|---|---|---|---|",
    ]
    for row in sorted(rows, key=lambda r: r["promise"]):
        lines.append(
            f"| {row['promise']} | {row['figure']} | {format_value(row['value'], row['unit'])} "
            f"| {row['limit']} | {'yes' if row['ok'] else '**no**'} |"
        )
    return "\n".join(lines)


def rewrite(document, rows, stamp):
    text = Path(document).read_text(encoding="utf-8")
    if START not in text or END not in text:
        raise SystemExit(f"{document}: the marker lines {START!r} and {END!r} are missing")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    body = f"{START}\n\n{stamp}\n\n{table(rows)}\n\n{END}"
    Path(document).write_text(head + body + tail, encoding="utf-8")


def main(argv):
    if len(argv) != 2:
        raise SystemExit(__doc__)
    rows = load_rows(argv[0])
    stamp = (
        f"Measured {time.strftime('%Y-%m-%d', time.gmtime())} on {platform.machine()}, "
        f"{platform.python_implementation()} {platform.python_version()}, "
        f"{len(rows)} figures."
    )
    rewrite(argv[1], rows, stamp)
    print(table(rows))
    failed = [row for row in rows if not row["ok"]]
    if failed:  # their tests failed or were expected to (xfail, with the reason pytest shows)
        print(f"{len(failed)} figure(s) outside their bound: see the 'holds' column")


if __name__ == "__main__":
    main(sys.argv[1:])
