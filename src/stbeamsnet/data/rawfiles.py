"""Raw mission folders and their CSV logs, read into arrays as a layout (data/layout.py) declares them.

In the default layout, the public Snapir logs', a raw folder holds missions `TrajectoryK/` with
`IMU_trajectoryK.csv` (~100 Hz), `DVL_trajectoryK.csv` (~1 Hz) and `GT_trajectoryK.csv` (~1 Hz). Every
problem raises RawLogError with a one-line message naming the file and, where there is one, the line.
Columns beyond the layout's are not read (`ignored_columns` names them), and blank lines at a file's end
are not rows.
"""

from __future__ import annotations

import csv
import difflib
import itertools
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.layout import Layout
from stbeamsnet.errors import RawLogError

IMU_COLUMNS = [
    "Time [s]",
    "ACC X [m/s^2]",
    "ACC Y [m/s^2]",
    "ACC Z [m/s^2]",
    "GYRO X [rad/s]",
    "GYRO Y [rad/s]",
    "GYRO Z [rad/s]",
]
DVL_COLUMNS = ["Time [s]", "DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]"]
GT_COLUMNS = [
    "Time [s]",
    "Longitude [rad]",
    "Latitude [rad]",
    "Altitude [m]",
    "V North [m/s]",
    "V East [m/s]",
    "V Down [m/s]",
    "Roll [rad]",
    "Pitch [rad]",
    "Yaw [rad]",
]
KINDS = ("IMU", "DVL", "GT")
SNAPIR = Layout()  # the public Snapir logs' layout, the simulator's and every default


def list_missions(raw_dir: Path, layout: Layout = SNAPIR) -> list[tuple[str, Path]]:
    """Return [(name, path), ...] of the missions in raw_dir, sorted by their number k: the folders (csv) or
    bags (rosbag: a ROS1 file or a ROS2 folder) named as the layout's `mission`."""
    raw_dir = Path(raw_dir)
    if not raw_dir.exists():
        raise RawLogError(raw_dir, "raw folder does not exist")
    if not raw_dir.is_dir():
        raise RawLogError(raw_dir, "is not a folder")
    pattern = layout.mission_re()
    by_k: dict[int, Path] = {}
    for p in sorted(raw_dir.iterdir()):
        m = pattern.fullmatch(p.name.removesuffix(".bag") if layout.format == "rosbag" else p.name)
        if not (m and (p.is_dir() or layout.format == "rosbag")):
            continue
        k = int(m.group(1))
        if k in by_k:
            raise RawLogError(raw_dir, f"{by_k[k].name} and {p.name} are both mission {k}")
        by_k[k] = p
    if not by_k:
        what = "folders" if layout.format == "csv" else "bags"
        raise RawLogError(raw_dir, f"no mission {what} named {layout.mission} (k = 1, 2, ...; layout {layout.name})")
    return [(by_k[k].name.removesuffix(".bag"), by_k[k]) for k in sorted(by_k)]


def mission_files(folder: Path, layout: Layout = SNAPIR) -> dict[str, Path]:
    """Return {kind: path} of the three logs of a mission folder, refusing missing or misnamed files."""
    if not folder.exists():
        raise RawLogError(folder, "mission folder does not exist")
    if not folder.is_dir():
        raise RawLogError(folder, "mission path is not a folder")
    m = layout.mission_re().fullmatch(folder.name)
    if not m:
        raise RawLogError(folder, f"mission folder name is not {layout.mission} (k = 1, 2, ...; layout {layout.name})")
    k = int(m.group(1))
    names = sorted(p.name for p in folder.iterdir())
    paths = {}
    for kind, stream in (("IMU", layout.imu), ("DVL", layout.dvl), ("GT", layout.gt)):
        want = stream.file.format(k=k)
        pattern = re.compile(re.escape(stream.file).replace(re.escape("{k}"), r"(\d+)"), re.IGNORECASE)
        others = [n for n in names if (hit := pattern.fullmatch(n)) and int(hit.group(1)) != k]
        if others:
            raise RawLogError(folder / others[0], f"file is named for another mission; {folder.name} expects {want}")
        path = folder / want
        if not path.exists():
            near = [n for n in names if n.lower() == want.lower()]
            hint = f" (found {near[0]}; names are case-sensitive)" if near else ""
            raise RawLogError(path, f"file missing{hint}")
        if not path.is_file():
            raise RawLogError(path, "is not a file")
        paths[kind] = path
    return paths


def read_streams(folder: Path, layout: Layout = SNAPIR) -> tuple[dict[str, Path], np.ndarray, np.ndarray, np.ndarray]:
    """Return a mission folder's paths and its IMU, DVL and GT rows in SI units and the canonical column order
    (IMU_COLUMNS, DVL_COLUMNS, GT_COLUMNS); a beam-logging DVL's rows are its beams', for layout.dvl_vectors."""
    paths = mission_files(folder, layout)
    dvl_columns = layout.columns("DVL")
    imu = read_csv(paths["IMU"], layout.columns("IMU"), scale=layout.scale("IMU"))
    dvl = read_csv(paths["DVL"], dvl_columns, may_be_missing=tuple(dvl_columns[1:]), scale=layout.scale("DVL"))
    gt = read_csv(paths["GT"], layout.columns("GT"), scale=layout.scale("GT"))
    return paths, imu, dvl, gt


def read_csv(
    path: Path, columns: list[str], may_be_missing: tuple[str, ...] = (), scale: np.ndarray | None = None
) -> np.ndarray:
    """Return the file's values as float64 (rows, len(columns)), columns in the given order, each times its
    `scale` (the layout's units to SI; none: as they are).

    Cells of the `may_be_missing` columns may be empty, NaN or infinite (an invalid measurement, which
    the caller judges); they come back as NaN or inf. A line with fewer fields than the header is
    still refused, whichever its columns. Other columns of the header are not read; blank lines at the
    end are dropped (a logger's or an editor's), a blank line before data is refused.
    """
    header = _read_header(path, columns)
    try:
        # No blank-line skipping: row i of the frame is then line i + 2 of the file.
        df = pd.read_csv(path, engine="c", header=0, names=header, skip_blank_lines=False, encoding="utf-8-sig")
    except pd.errors.ParserError as err:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(err))
        if m:
            raise RawLogError(path, f"{m.group(3)} fields, the header has {m.group(1)}", int(m.group(2))) from None
        raise RawLogError(path, f"unreadable CSV: {err}") from None
    except UnicodeDecodeError as err:
        raise RawLogError(path, f"not UTF-8 text ({err.reason} at byte {err.start})") from None
    df = df.iloc[: len(df) - _trailing_blank_lines(path)]
    if len(df) == 0:
        raise RawLogError(path, "header only, no data rows")

    bad = np.zeros(len(df), dtype=bool)
    for name in columns:
        if not pd.api.types.is_numeric_dtype(df[name]):
            coerced = pd.to_numeric(df[name], errors="coerce")
            bad |= (coerced.isna() & df[name].notna()).to_numpy()
            df[name] = coerced
    values = df[columns].to_numpy(np.float64)
    finite = np.isfinite(values)
    judged = [columns.index(name) for name in may_be_missing]
    gaps = np.flatnonzero(~finite[:, judged].all(axis=1)) if judged else np.zeros(0, dtype=int)
    finite[:, judged] = True
    bad |= ~finite.all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        raise RawLogError(path, _diagnose(_line_text(path, row + 2), header, columns), row + 2)
    for line, fields in _field_counts(path, gaps + 2):
        if fields < len(header):  # pandas reads a truncated line as missing cells
            raise RawLogError(path, f"truncated line: {fields} of {len(header)} fields", line)

    if scale is not None:
        values = values * scale
    t = values[:, 0]
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        what = "duplicates" if dt[i - 1] == 0 else "is before"
        raise RawLogError(
            path, f"time {t[i]:.10g} s {what} the previous row's {t[i - 1]:.10g} s; timestamps must increase", i + 2
        )
    return values


def ignored_columns(path: Path, columns: list[str]) -> list[str]:
    """Return the columns of a file's header that the layout does not name, which read_csv does not read."""
    return [name for name in _read_header(path, columns) if name not in columns]


def _trailing_blank_lines(path: Path) -> int:
    """Return how many lines at the end of a text file hold nothing but white space."""
    with open(path, encoding="utf-8-sig", newline=None) as f:
        lines = f.read().split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the last line's own line ending
    n = 0
    while n < len(lines) - 1 and not lines[-1 - n].strip():
        n += 1
    return n


def _read_header(path: Path, columns: list[str]) -> list[str]:
    """Return the header's column names, refusing an empty file and a missing, misspelt or repeated column."""
    if not path.is_file():
        raise RawLogError(path, "file missing")
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            first = f.readline()
    except UnicodeDecodeError as err:
        raise RawLogError(path, f"not UTF-8 text ({err.reason} at byte {err.start})") from None
    if first == "":
        raise RawLogError(path, "empty file (no header line)")
    if not first.strip():
        raise RawLogError(path, "empty line where the header should be", 1)
    header = [name.strip() for name in next(csv.reader([first]))]
    if all(_is_number(name) for name in header):
        raise RawLogError(path, f"no header, the first line is data; expected {','.join(columns)}", 1)
    seen = set()
    for name in header:
        if name in seen:
            raise RawLogError(path, f"column '{name}' appears twice", 1)
        seen.add(name)
    for name in columns:
        if name not in seen:
            near = difflib.get_close_matches(name, [h for h in header if h not in columns], n=1, cutoff=0.6)
            hint = f" (found '{near[0]}')" if near else ""
            raise RawLogError(path, f"missing column '{name}'{hint}", 1)
    return header


def _line_text(path: Path, line: int) -> str:
    """Return line `line` (1-based) of a text file without its line ending."""
    with open(path, encoding="utf-8-sig", newline=None) as f:
        text = next(itertools.islice(f, line - 1, None), "")
    return text.rstrip("\r\n")


def _field_counts(path: Path, lines: np.ndarray) -> list[tuple[int, int]]:
    """Return [(line, number of CSV fields), ...] of the given 1-based lines of a text file."""
    wanted, out = set(int(n) for n in lines), []
    if not wanted:
        return out
    with open(path, encoding="utf-8-sig", newline="") as f:
        for n, fields in enumerate(csv.reader(f), start=1):
            if n in wanted:
                out.append((n, len(fields)))
    return out


def _diagnose(text: str, header: list[str], columns: list[str]) -> str:
    """Return what is wrong with a data line whose layout columns did not parse to finite numbers."""
    if not text.strip():
        return "empty line"
    fields = next(csv.reader([text]))
    if len(fields) < len(header):
        return f"truncated line: {len(fields)} of {len(header)} fields"
    for name, field in zip(header, fields):
        if name not in columns:
            continue
        s = field.strip()
        if s == "":
            return f"empty cell in column '{name}'"
        if not _is_number(s):
            return f"non-numeric value '{s}' in column '{name}'"
        if math.isnan(float(s)):
            return f"NaN in column '{name}'"
        if math.isinf(float(s)):
            return f"infinite value '{s}' in column '{name}'"
    return "row does not parse to finite numbers"


def _is_number(s: str) -> bool:
    """Return whether s reads as a plain decimal number (inf and nan included)."""
    try:
        float(s)
    except ValueError:
        return False
    return "_" not in s  # Python accepts 1_000, CSV readers do not
