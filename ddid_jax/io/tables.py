"""Reading and writing OpenSim ``.mot`` / ``.sto`` tables.

Two header styles are read:

* OpenSim (``version=1`` or ``version=3``): ``key=value`` lines such as ``nRows=``,
  ``nColumns=``, ``inDegrees=yes|no``, then ``endheader``.
* Old SIMM motion files: a ``name ...`` line, ``datacolumns N``, ``datarows M``,
  ``range a b``, then ``endheader``.

Header row and column counts are informative only: the column-label line (the first
non-blank line after ``endheader``) decides the columns, and the data rows decide the row
count (Rajagopal's ``coordinates.sto`` says ``nColumns=40`` but has 32 columns).
Columns may be separated by tabs or spaces; trailing separators are ignored.

State-path columns ``/jointset/<joint>/<coord>/value`` are renamed ``<coord>``; the
``/speed`` columns are dropped. The mapping from new name to original label is kept in
``Table.header["renamed_columns"]`` (JSON) and returned by :meth:`Table.source_labels`.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ddid_jax.errors import InputError

__all__ = ["Table", "read_table", "write_table", "read_kinematics", "write_kinematics"]

_STATE_PATH = re.compile(r"^/jointset/(?P<joint>[^/]+)/(?P<coord>[^/]+)/(?P<kind>value|speed)$")
_SIMM_KEYS = ("name", "datacolumns", "datarows", "range", "units", "wrap", "enforce_loops")


@dataclass(frozen=True)
class Table:
    """A time series read from (or to be written to) an OpenSim table file.

    Attributes:
        path: the file it came from ("" for a table built in memory).
        time: (T,) strictly increasing times in s.
        columns: the column labels, time excluded, in file order.
        data: (T, C) float64 values, one column per label.
        in_degrees: the header's ``inDegrees`` flag, or None when the header has none.
        header: header entries (``key=value`` lines, SIMM keys, ``name``, ``description``,
            ``renamed_columns``), all as strings.
    """

    path: str
    time: np.ndarray
    columns: tuple[str, ...]
    data: np.ndarray
    in_degrees: bool | None = None
    header: dict[str, str] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """Number of rows (time samples)."""
        return int(self.time.shape[0])

    def index(self, name: str) -> int:
        """Position of column ``name`` in ``columns``; InputError listing close names if absent."""
        try:
            return self.columns.index(name)
        except ValueError:
            close = difflib.get_close_matches(name, self.columns, n=5, cutoff=0.6)
            hint = f"; close names: {', '.join(close)}" if close else ""
            raise InputError(f"has no column '{name}'{hint}", self.path or None) from None

    def column(self, name: str) -> np.ndarray:
        """The (T,) values of column ``name``."""
        return self.data[:, self.index(name)]

    def select(self, names: Sequence[str]) -> np.ndarray:
        """The (T, len(names)) values of the named columns, in the given order.

        Raises InputError naming every missing column at once.
        """
        missing = [n for n in names if n not in self.columns]
        if missing:
            if len(missing) == 1:
                self.index(missing[0])  # raises with close names
            raise InputError(f"has no columns {', '.join(repr(m) for m in missing)}", self.path or None)
        return self.data[:, [self.columns.index(n) for n in names]]

    def source_labels(self) -> dict[str, str]:
        """Original file labels of renamed columns (``{coord: '/jointset/.../value'}``)."""
        raw = self.header.get("renamed_columns")
        return {} if not raw else dict(json.loads(raw))


def _fmt_time(t: float) -> str:
    return f"{t:.6g}"


def _parse_header(lines: list[str], header: dict[str, str]) -> None:
    description = []
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        if "=" in line:
            key, _, value = line.partition("=")
            header[key.strip()] = value.strip()
            continue
        first, _, rest = line.partition(" ")
        if first.lower() in _SIMM_KEYS and rest.strip():
            header[first.lower()] = rest.strip()
        elif i == 0:
            header["name"] = line
        else:
            description.append(line)
    if description:
        header["description"] = "\n".join(description)


def _in_degrees(header: dict[str, str], path: str) -> bool | None:
    for key, value in header.items():
        if key.lower() == "indegrees":
            v = value.strip().lower()
            if v in ("yes", "true", "1"):
                return True
            if v in ("no", "false", "0"):
                return False
            raise InputError(f"has inDegrees={value!r} in its header; expected yes or no", path)
    return None


def _split(line: str) -> list[str]:
    # Like OpenSim's Storage (strtok on " \t\n"): labels are separated by any whitespace.
    return line.split()


def read_table(path: str | Path) -> Table:
    """Read an OpenSim ``.mot`` / ``.sto`` file (old SIMM or OpenSim header).

    Args:
        path: the file.

    Returns:
        The :class:`Table`. State-path columns are renamed to coordinate names and speed
        columns dropped (see the module docstring).

    Raises:
        InputError: naming the file and what is wrong: no ``endheader`` line, no column
            labels, no time column, duplicate labels, a row whose number of values differs
            from the number of labels, a non-numeric value, a NaN/inf value (column and
            first time), non-increasing time (row), or no data rows.
    """
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"cannot be read ({e.strerror or e})", p) from None
    lines = text.splitlines()
    end = next((i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader"), None)
    if end is None:
        raise InputError("has no 'endheader' line, so it is not an OpenSim .mot/.sto table (missing header)", p)
    header: dict[str, str] = {}
    _parse_header(lines[:end], header)

    k = end + 1
    while k < len(lines) and not lines[k].strip():
        k += 1
    if k >= len(lines):
        raise InputError("has no column-label line after 'endheader'", p)
    labels = _split(lines[k])
    label_line = k + 1  # 1-based file line number of the labels
    time_idx = [i for i, lab in enumerate(labels) if lab.lower() == "time"]
    if not time_idx:
        raise InputError(f"has no 'time' column (labels on line {label_line} start {labels[:3]})", p)
    if len(set(labels)) != len(labels):
        dup = sorted({lab for lab in labels if labels.count(lab) > 1})
        raise InputError(f"has duplicate column labels {dup} on line {label_line}", p)

    rows: list[list[str]] = []
    line_no: list[int] = []
    n = len(labels)
    for j in range(k + 1, len(lines)):
        s = lines[j]
        if not s.strip():
            continue
        vals = s.split()
        if len(vals) != n:
            tlabel = vals[0] if vals else "?"
            raise InputError(
                f"data row {len(rows) + 1} (line {j + 1}, time {tlabel}) has {len(vals)} values "
                f"but the label line has {n} columns",
                p,
            )
        rows.append(vals)
        line_no.append(j + 1)
    if not rows:
        raise InputError("has no data rows after the column labels", p)
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError:
        for r, vals in enumerate(rows):
            for c, v in enumerate(vals):
                try:
                    float(v)
                except ValueError:
                    raise InputError(
                        f"has a non-numeric value {v!r} in column '{labels[c]}' at data row {r + 1} "
                        f"(line {line_no[r]})",
                        p,
                    ) from None
        raise  # pragma: no cover - np.array failed for another reason

    ti = time_idx[0]
    time = arr[:, ti]
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        where = f"time {_fmt_time(time[r])}" if math.isfinite(time[r]) else f"data row {r + 1}"
        raise InputError(
            f"has a {arr[r, c]} value in column '{labels[c]}' first at {where} (line {line_no[r]})", p
        )
    dt = np.diff(time)
    if (dt <= 0).any():
        r = int(np.argmax(dt <= 0)) + 1
        raise InputError(
            f"time is not increasing at data row {r + 1} (line {line_no[r]}): "
            f"{_fmt_time(time[r])} after {_fmt_time(time[r - 1])}",
            p,
        )

    keep, names, renamed = [], [], {}
    for i, lab in enumerate(labels):
        if i == ti:
            continue
        m = _STATE_PATH.match(lab)
        if m:
            if m["kind"] == "speed":
                continue
            renamed[m["coord"]] = lab
            lab = m["coord"]
        keep.append(i)
        names.append(lab)
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise InputError(f"has columns that map to the same coordinate name {dup}", p)
    if renamed:
        header["renamed_columns"] = json.dumps(renamed)
    data = np.ascontiguousarray(arr[:, keep])
    return Table(
        path=p,
        time=np.ascontiguousarray(time),
        columns=tuple(names),
        data=data,
        in_degrees=_in_degrees(header, p),
        header=header,
    )


def write_table(
    path: str | Path,
    table: Table | None = None,
    *,
    time: np.ndarray | None = None,
    columns: Sequence[str] | None = None,
    data: np.ndarray | None = None,
    in_degrees: bool | None = None,
    name: str | None = None,
) -> Path:
    """Write an OpenSim (``version=1``) ``.sto`` / ``.mot`` table.

    Give either a :class:`Table` or ``time`` (T,), ``columns`` (C names) and ``data`` (T, C).
    The file has a name line, ``version=1``, ``nRows``, ``nColumns`` (time included),
    ``inDegrees`` (omitted when ``in_degrees`` is None and the table has none), ``endheader``,
    a tab-separated label line starting with ``time`` and tab-separated rows printed with 17
    significant digits, so :func:`read_table` returns the same numbers and
    ``opensim.TimeSeriesTable`` / ``opensim.Storage`` read it.

    Args:
        path: output file (``.sto`` or ``.mot``).
        table: a table to write; its ``in_degrees`` is used unless ``in_degrees`` is given.
        time: the time column, when no table is given.
        columns: the column names, when no table is given.
        data: the data, when no table is given.
        in_degrees: the ``inDegrees`` flag to write.
        name: the first header line (default: the file stem).

    Returns:
        The path written.

    Raises:
        InputError: inconsistent shapes, labels with whitespace or duplicates, non-finite
            values or non-increasing time (such a file would not read back).
    """
    out = Path(path)
    if table is not None:
        if time is not None or columns is not None or data is not None:
            raise InputError("give either a Table or time/columns/data, not both", str(out))
        time, columns, data = table.time, table.columns, table.data
        if in_degrees is None:
            in_degrees = table.in_degrees
    if time is None or columns is None or data is None:
        raise InputError("needs a Table or all of time, columns and data to be written", str(out))
    t = np.asarray(time, dtype=np.float64).reshape(-1)
    x = np.asarray(data, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    cols = [str(c) for c in columns]
    if x.shape != (t.shape[0], len(cols)):
        raise InputError(f"data has shape {x.shape} but time has {t.shape[0]} rows and there are {len(cols)} columns", str(out))
    if t.shape[0] == 0:
        raise InputError("cannot be written with no rows", str(out))
    for c in cols:
        if not c or any(ch.isspace() for ch in c) or c.lower() == "time":
            raise InputError(f"column label {c!r} is empty, has whitespace or is 'time'", str(out))
    if len(set(cols)) != len(cols):
        raise InputError("has duplicate column labels", str(out))
    if not np.isfinite(t).all() or not np.isfinite(x).all():
        bad = np.argwhere(~np.isfinite(np.column_stack([t, x])))[0]
        label = "time" if bad[1] == 0 else cols[bad[1] - 1]
        raise InputError(f"has a non-finite value in column '{label}' at row {bad[0] + 1}", str(out))
    if (np.diff(t) <= 0).any():
        r = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f"time is not increasing at row {r + 1}", str(out))

    head = [name or out.stem, "version=1", f"nRows={t.shape[0]}", f"nColumns={len(cols) + 1}"]
    if in_degrees is not None:
        head.append(f"inDegrees={'yes' if in_degrees else 'no'}")
    head.append("endheader")
    head.append("\t".join(["time", *cols]))
    body = np.column_stack([t, x])
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(head) + "\n")
        np.savetxt(f, body, fmt="%.17g", delimiter="\t")
    return out


def write_kinematics(
    path: str | Path,
    time: np.ndarray,
    columns: Sequence[str],
    q: np.ndarray,
    rotational: Collection[str],
    *,
    name: str | None = None,
) -> Path:
    """Write coordinates given in radians (rotational) and meters as a ``.mot`` in degrees
    (``inDegrees=yes``), the inverse of :func:`read_kinematics`."""
    q = np.asarray(q, dtype=np.float64)
    rot = set(rotational)
    deg = np.array([c in rot for c in columns])
    return write_table(path, time=time, columns=columns, data=np.where(deg, np.rad2deg(q), q), in_degrees=True, name=name)


def read_kinematics(path: str | Path, rotational: Collection[str]) -> Table:
    """Read coordinates and return them in radians (rotational) and meters (translational).

    Args:
        path: an IK ``.mot`` / coordinates ``.sto`` file.
        rotational: names of the model's rotational coordinates. When the header says
            ``inDegrees=yes`` those present in the file are converted from degrees; every
            other column is returned unchanged. Names the file lacks are ignored.

    Returns:
        The table with ``in_degrees=False`` and ``header["converted_from_degrees"]`` listing
        the converted columns (comma separated, empty when none).

    Raises:
        InputError: the header has no ``inDegrees`` flag (degrees cannot be told from
            radians), or anything :func:`read_table` rejects.
    """
    table = read_table(path)
    if table.in_degrees is None:
        raise InputError("has no inDegrees flag in its header; cannot tell degrees from radians", table.path)
    rot = set(rotational)
    converted = [c for c in table.columns if c in rot] if table.in_degrees else []
    data = table.data.copy()
    if converted:
        idx = [table.columns.index(c) for c in converted]
        data[:, idx] = np.deg2rad(data[:, idx])
    header = dict(table.header)
    header["converted_from_degrees"] = ",".join(converted)
    return Table(
        path=table.path, time=table.time, columns=table.columns, data=data, in_degrees=False, header=header
    )
