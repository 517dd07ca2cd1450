"""Benchmark CSVs in the docs' ``bench-table`` format: ``#`` note lines, the header, the rows.

:func:`write_table` writes a whole table (``bench_distributed.py``, ``bench_certificate.py``,
``bench_structured.py``); :func:`append_table` adds another run's rows under their own
note (``bench_structured.py --append``). The one-row scripts (``bench_kl_scale.py``,
``scale_refine.py``) append their row with :func:`append_row` (``--csv PATH``): a new
file starts with a ``#`` note (the command) and the header; each row carries its own date
and machine, so rows measured in separate runs stay dated.
"""

import csv
import datetime
import os
import pathlib
import platform


def stamp():
    """``'YYYY-MM-DD HH:MM UTC, <host>, <cores> cores'``: when and where a row was measured."""
    now = datetime.datetime.now(datetime.timezone.utc)
    return f"{now:%Y-%m-%d %H:%M} UTC, {platform.node()}, {os.cpu_count()} cores"


def write_table(path, note, header, rows):
    """Write ``# note``, ``header`` and ``rows`` to the CSV at ``path`` (folders created)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        fh.write(f"# {note}\n")
        csv.writer(fh).writerows([header, *rows])


def append_table(path, note, header, rows):
    """Append ``rows`` of another run to the table at ``path`` under ``# note`` (after an
    empty ``#`` line, a paragraph break under the rendered table); a new file, or one with
    another header, is written afresh by :func:`write_table`."""
    path = pathlib.Path(path)
    lines = path.read_text().splitlines() if path.exists() else []
    body = [ln for ln in lines if ln and not ln.startswith("#")]
    if not body or next(csv.reader(body[:1])) != list(header):
        return write_table(path, note, header, rows)
    with open(path, "a", newline="") as fh:
        fh.write(f"#\n# {note}\n")
        csv.writer(fh).writerows(rows)


def append_row(path, note, header, row):
    """Append ``row`` (cells of ``header`` without the last, ``measured``, which is added)
    to the CSV at ``path``, starting the file with ``# note`` and the header if it is new or
    has another header."""
    path = pathlib.Path(path)
    header = [*header, "measured"]
    fresh = True
    if path.exists():
        lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
        fresh = not lines or next(csv.reader(lines[:1])) != header
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w" if fresh else "a", newline="") as fh:
        if fresh:
            fh.write(f"# {note}\n")
        w = csv.writer(fh)
        if fresh:
            w.writerow(header)
        w.writerow([*row, stamp()])
