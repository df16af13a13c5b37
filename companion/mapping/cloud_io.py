"""Point-cloud files as structure-from-motion tools export them: LAS/LAZ, PLY, XYZ text.

Reading. Every format is read in chunks (`chunk_points` points at a time) into one
preallocated float32 array of coordinates relative to an `origin` (float64): 12 bytes a point,
so 17 M points take ~200 MB whatever the file's record size, and float32 keeps ~0.1 mm over a
few km around the origin (UTM northings near 5e6 m would lose decimetres in float32 without
it). `iter_cloud_chunks` streams the same chunks without keeping them, for clouds larger than
memory; `plan_pieces` / `read_piece` cut a file into ranges that separate processes read at
once (LAS/LAZ by seeking, binary PLY by offset; text files are one sequential piece).

- LAS/LAZ (laspy; LAZ through lazrs): x, y, z scaled; the CRS from the file's WKT or GeoTIFF
  keys (`LasHeader.parse_crs`).
- PLY: ``binary_little_endian``, ``binary_big_endian`` and ``ascii``; the ``vertex`` element's
  x, y, z of any numeric type; other properties and elements are skipped (elements after the
  vertices are ignored; before them they must be fixed-size in binary files). A header line
  ``comment crs EPSG:NNNN`` (what `write_ply` writes) gives the CRS.
- XYZ text (``.xyz``, ``.txt``, ``.pts``, ``.csv``, ``.asc``): the first three columns, separated
  by blanks, commas or semicolons; ``#`` and ``//`` comment lines and one header line of names
  are skipped (CloudCompare's and Metashape's exports). No CRS in the file.

CRS. The file's CRS, unless `crs` is given (it overrides). A geographic CRS (lon/lat degrees,
heights in metres) is converted on reading to the WGS-84 UTM zone of the cloud's first point,
so that the map is built in metres. Without any CRS the coordinates are local metres.

Checks (one-line `MappingError`s naming the file): unreadable or truncated files, non-numeric
text, NaN/inf coordinates, an empty cloud, and coordinates that look like degrees read as
metres (a horizontal extent under 1 unit, in the lon/lat range, with metres of relief) or
metres read as degrees (outside the lon/lat range).

Writing: `write_las` (LAS 1.4 point format 6, or LAZ by the suffix; CRS as WKT), `write_ply`
(binary little-endian, double x/y/z) and `write_xyz`, each from an iterator of (N, 3) float64
chunks in the target CRS, so that a generator never holds the whole cloud.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import laspy
import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.mapping.errors import CloudFileError, EmptyCloudError, UnitsError
from companion.mapping.geo import crs_label, parse_crs, transformer, utm_crs_for
from companion.mapping.progress import Progress

LAS_SUFFIXES = (".las", ".laz")
PLY_SUFFIXES = (".ply",)
XYZ_SUFFIXES = (".xyz", ".txt", ".pts", ".csv", ".asc")
DEFAULT_CHUNK_POINTS = 2_000_000

Float32Array = NDArray[np.float32]
Float64Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class PointCloud:
    """An unclassified, unordered cloud: `xyz` (N, 3) float32 metres relative to `origin`
    (float64, in `crs`); `crs` None means local metres. Heights are metres (AMSL when the
    source says so)."""

    xyz: Float32Array
    origin: tuple[float, float, float]
    crs: CRS | None
    source: str = "<memory>"
    #: where the CRS came from: "file", "argument", "converted from <geographic CRS>", "none"
    crs_note: str = field(default="none")

    def __post_init__(self) -> None:
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3 or self.xyz.dtype != np.float32:
            raise ValueError(f"PointCloud.xyz must be (N, 3) float32, got "
                             f"{self.xyz.shape} {self.xyz.dtype}")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise ValueError(f"PointCloud.origin must be 3 finite numbers, got {self.origin!r}")

    @property
    def n_points(self) -> int:
        return int(self.xyz.shape[0])

    def bounds(self) -> tuple[float, float, float, float, float, float]:
        """(xmin, ymin, zmin, xmax, ymax, zmax) relative to the origin."""
        if self.n_points == 0:
            raise EmptyCloudError(self.source, "the cloud has no points")
        lo = self.xyz.min(axis=0).astype(float)
        hi = self.xyz.max(axis=0).astype(float)
        return (lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])

    def absolute(self, xyz_local: NDArray[np.floating]) -> Float64Array:
        """Coordinates in the CRS (float64) of points given relative to the origin."""
        return np.asarray(xyz_local, np.float64) + np.asarray(self.origin)

    def chunks(self, chunk_points: int = DEFAULT_CHUNK_POINTS) -> Iterator[Float32Array]:
        """Views of `xyz`, `chunk_points` rows at a time."""
        for start in range(0, self.n_points, chunk_points):
            yield self.xyz[start:start + chunk_points]


# --------------------------------------------------------------------------------------------
# Format readers: each yields float64 (n, 3) chunks in the file's own coordinates.


@dataclass(frozen=True)
class _Opened:
    """A file opened for chunked reading: its point count (None: unknown until read), CRS
    and a factory for the chunk iterator."""

    count: int | None
    crs: CRS | None
    chunks: Callable[[int], Iterator[Float64Array]]
    #: (first point, count, chunk size) -> chunks of that range; None: sequential only
    ranges: Callable[[int, int, int], Iterator[Float64Array]] | None = None


def _open_las(path: Path) -> _Opened:
    name = str(path)
    try:
        with laspy.open(name) as reader:
            header = reader.header
            count = int(header.point_count)
            try:
                crs = header.parse_crs()
            except Exception:  # a broken CRS VLR is not fatal: the user can pass --crs
                crs = None
    except (laspy.errors.LaspyException, OSError, ValueError) as exc:
        raise CloudFileError(name, f"cannot read as LAS/LAZ: {exc}") from exc

    def chunks(size: int) -> Iterator[Float64Array]:
        try:
            with laspy.open(name) as reader:
                for points in reader.chunk_iterator(size):
                    yield _las_xyz(points)
        except (laspy.errors.LaspyException, OSError, ValueError) as exc:
            raise CloudFileError(name, f"cannot read points: {exc}") from exc

    def ranges(start: int, n: int, size: int) -> Iterator[Float64Array]:
        try:
            with laspy.open(name) as reader:
                if start:
                    reader.seek(start)  # LAZ: through the chunk table
                left = n
                while left > 0:
                    points = reader.read_points(min(size, left))
                    if len(points) == 0:
                        raise CloudFileError(name, f"file ends before point {start + n}")
                    left -= len(points)
                    yield _las_xyz(points)
        except (laspy.errors.LaspyException, OSError, ValueError, IndexError) as exc:
            raise CloudFileError(name, f"cannot read points {start}..{start + n}: "
                                       f"{exc}") from exc

    return _Opened(count, crs, chunks, ranges)


def _las_xyz(points: laspy.ScaleAwarePointRecord) -> Float64Array:
    out = np.empty((len(points), 3), np.float64)
    out[:, 0] = points.x
    out[:, 1] = points.y
    out[:, 2] = points.z
    return out


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type code); list properties -> "list"


def _parse_ply_header(path: Path, handle: BinaryIO) -> tuple[str, list[_PlyElement], int, str]:
    """(format, elements, header byte length, crs text or "")."""
    name = str(path)
    magic = handle.readline()
    if magic.strip() != b"ply":
        raise CloudFileError(name, "not a PLY file (no 'ply' magic line)")
    fmt = ""
    crs_text = ""
    elements: list[_PlyElement] = []
    for line_no in itertools.count(2):
        raw = handle.readline()
        if not raw:
            raise CloudFileError(name, "PLY header has no 'end_header'")
        words = raw.decode("ascii", errors="replace").split()
        if not words:
            continue
        key = words[0]
        if key == "end_header":
            break
        if key == "format":
            fmt = words[1] if len(words) > 1 else ""
        elif key == "comment" and len(words) >= 3 and words[1].lower() == "crs":
            crs_text = " ".join(words[2:])
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise CloudFileError(name, f"PLY header line {line_no}: bad element line")
            elements.append(_PlyElement(words[1], int(words[2]), []))
        elif key == "property":
            if not elements:
                raise CloudFileError(name, f"PLY header line {line_no}: property before element")
            if len(words) >= 2 and words[1] == "list":
                elements[-1].properties.append((words[-1], "list"))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1].properties.append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise CloudFileError(name, f"PLY header line {line_no}: bad property line")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudFileError(name, f"unknown PLY format {fmt!r}")
    return fmt, elements, handle.tell(), crs_text


def _open_ply(path: Path) -> _Opened:
    name = str(path)
    try:
        with open(path, "rb") as handle:
            fmt, elements, header_bytes, crs_text = _parse_ply_header(path, handle)
    except OSError as exc:
        raise CloudFileError(name, f"cannot open: {exc}") from exc
    vertex_at = next((i for i, e in enumerate(elements) if e.name == "vertex"), None)
    if vertex_at is None:
        raise CloudFileError(name, "PLY file has no 'vertex' element")
    vertex = elements[vertex_at]
    names = [p[0] for p in vertex.properties]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise CloudFileError(name, f"PLY vertex element has no '{axis}' property")
    crs: CRS | None = None
    if crs_text:
        try:
            crs = parse_crs(crs_text)
        except ValueError as exc:
            raise CloudFileError(name, f"PLY 'comment crs': {exc}") from exc

    if fmt == "ascii":
        columns = [names.index(a) for a in ("x", "y", "z")]
        if any(p[1] == "list" for p in vertex.properties):
            raise CloudFileError(name, "PLY ascii vertex element with list properties")
        skip_lines = 0
        for element in elements[:vertex_at]:
            skip_lines += element.count

        def ascii_chunks(size: int) -> Iterator[Float64Array]:
            with open(path, "rb") as handle:
                handle.seek(header_bytes)
                for _ in range(skip_lines):
                    handle.readline()
                remaining = vertex.count
                line_no = 0
                while remaining > 0:
                    lines = list(itertools.islice(handle, min(size, remaining)))
                    if len(lines) < min(size, remaining):
                        raise CloudFileError(
                            name, f"PLY ascii: expected {vertex.count} vertices, file ends "
                            f"after {vertex.count - remaining + len(lines)}")
                    table = _parse_text_table(name, lines, len(names), line_no)
                    line_no += len(lines)
                    remaining -= len(lines)
                    yield np.ascontiguousarray(table[:, columns], np.float64)

        return _Opened(vertex.count, crs, ascii_chunks)

    order = "<" if fmt == "binary_little_endian" else ">"
    offset = header_bytes
    for element in elements[:vertex_at]:
        if any(p[1] == "list" for p in element.properties):
            raise CloudFileError(name, f"PLY element '{element.name}' with list properties "
                                       "before the vertices")
        offset += element.count * sum(np.dtype(p[1]).itemsize for p in element.properties)
    if any(p[1] == "list" for p in vertex.properties):
        raise CloudFileError(name, "PLY binary vertex element with list properties")
    dtype = np.dtype([(p[0], order + p[1]) for p in vertex.properties])
    needed = offset + vertex.count * dtype.itemsize
    size_on_disk = os.path.getsize(path)
    if size_on_disk < needed:
        raise CloudFileError(name, f"PLY file truncated: {size_on_disk} bytes, the header "
                                   f"announces {vertex.count} vertices ({needed} bytes)")

    def binary_ranges(first: int, n: int, size: int) -> Iterator[Float64Array]:
        if vertex.count == 0 or n <= 0:
            return
        table = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(vertex.count,))
        for start in range(first, min(first + n, vertex.count), size):
            block = table[start:min(start + size, first + n)]
            out = np.empty((len(block), 3), np.float64)
            out[:, 0] = block["x"]
            out[:, 1] = block["y"]
            out[:, 2] = block["z"]
            yield out
        del table

    def binary_chunks(size: int) -> Iterator[Float64Array]:
        return binary_ranges(0, vertex.count, size)

    return _Opened(vertex.count, crs, binary_chunks, binary_ranges)


def _parse_text_table(name: str, lines: list[bytes], ncols: int, first_line: int
                      ) -> Float64Array:
    """Parse text lines of `ncols` numbers each (blank/comma/semicolon separated) at C speed;
    on a bad line, find it and say which."""
    text = b" ".join(lines).replace(b",", b" ").replace(b";", b" ")
    try:
        flat = np.array(text.split(), dtype=np.float64)
    except ValueError:
        flat = None
    if flat is not None and flat.size == ncols * len(lines):
        return flat.reshape(len(lines), ncols)
    for k, line in enumerate(lines):
        words = line.replace(b",", b" ").replace(b";", b" ").split()
        try:
            values = [float(w) for w in words]
        except ValueError:
            values = []
        if len(values) != ncols:
            shown = line.decode("utf-8", errors="replace").strip()[:60]
            raise CloudFileError(
                f"{name}:{first_line + k + 1}",
                f"expected {ncols} numbers, got {shown!r}")
    raise CloudFileError(name, "cannot parse the text table")  # pragma: no cover


def _is_number(word: bytes) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _scan_xyz(handle: BinaryIO) -> tuple[int, int, int]:
    """(lines to skip before the data, columns, total lines) of an XYZ text file: comments
    and one header line of column names are skipped."""
    skip = 0
    ncols = 0
    for raw in handle:
        stripped = raw.strip()
        if not stripped or stripped.startswith((b"#", b"//")):
            skip += 1
            continue
        words = stripped.replace(b",", b" ").replace(b";", b" ").split()
        if all(_is_number(w) for w in words):
            ncols = len(words)
            break
        if skip > 50:
            break
        skip += 1  # a header line of names
    # count the lines quickly (for preallocation)
    handle.seek(0)
    total_lines = 0
    last = b"\n"
    while True:
        block = handle.read(1 << 24)
        if not block:
            break
        total_lines += block.count(b"\n")
        last = block[-1:]
    if last != b"\n":
        total_lines += 1
    return skip, ncols, total_lines


def _open_xyz(path: Path) -> _Opened:
    name = str(path)
    try:
        with open(path, "rb") as handle:
            skip, ncols, total_lines = _scan_xyz(handle)
    except OSError as exc:
        raise CloudFileError(name, f"cannot open: {exc}") from exc
    if ncols == 0:
        return _Opened(0, None, lambda size: iter(()))
    if ncols < 3:
        raise CloudFileError(f"{name}:{skip + 1}", f"expected at least 3 columns (x y z), "
                                                   f"got {ncols}")

    def chunks(size: int) -> Iterator[Float64Array]:
        with open(path, "rb") as h:
            for _ in range(skip):
                h.readline()
            line_no = skip
            while True:
                lines = [ln for ln in itertools.islice(h, size)]
                if not lines:
                    return
                data = [ln for ln in lines if ln.strip()
                        and not ln.lstrip().startswith((b"#", b"//"))]
                if data:
                    table = _parse_text_table(name, data, ncols, line_no)
                    yield np.ascontiguousarray(table[:, :3], np.float64)
                line_no += len(lines)

    return _Opened(None if total_lines == 0 else total_lines - skip, None, chunks)


def _open(path: Path) -> _Opened:
    suffix = path.suffix.lower()
    if not path.exists():
        raise CloudFileError(str(path), "no such file")
    if suffix in LAS_SUFFIXES:
        return _open_las(path)
    if suffix in PLY_SUFFIXES:
        return _open_ply(path)
    if suffix in XYZ_SUFFIXES:
        return _open_xyz(path)
    raise CloudFileError(str(path), f"unknown point-cloud format {suffix!r} "
                                    f"(LAS/LAZ, PLY or XYZ text)")


# --------------------------------------------------------------------------------------------
# Reading


def _check_finite(name: str, chunk: Float64Array, first_index: int) -> None:
    bad = ~np.isfinite(chunk).all(axis=1)
    if bad.any():
        where = int(np.flatnonzero(bad)[0]) + first_index
        raise CloudFileError(name, f"{int(bad.sum())} point(s) with NaN or infinite "
                                   f"coordinates (the first is point {where})")


def _check_lonlat_range(name: str, lo: Float64Array, hi: Float64Array) -> None:
    if lo[0] < -180.0 or hi[0] > 180.0 or lo[1] < -90.0 or hi[1] > 90.0:
        raise UnitsError(name, "the CRS is geographic (lon/lat degrees) but the coordinates "
                               f"reach x {lo[0]:.6g}..{hi[0]:.6g}, y {lo[1]:.6g}..{hi[1]:.6g}: "
                               "they are not degrees; pass the right --crs")


def check_not_degrees(name: str, lo: Float64Array, hi: Float64Array) -> None:
    """Raise `UnitsError` if metric coordinates look like lon/lat degrees: a horizontal
    extent below 1 unit, inside the lon/lat range, with more relief than extent."""
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    relief = float(hi[2] - lo[2])
    in_range = lo[0] >= -180.0 and hi[0] <= 180.0 and lo[1] >= -90.0 and hi[1] <= 90.0
    if in_range and extent < 1.0 and relief > 10.0 * extent:
        raise UnitsError(
            name, f"coordinates look like degrees (lon/lat) read as metres: the cloud spans "
                  f"{hi[0] - lo[0]:.3g} x {hi[1] - lo[1]:.3g} units horizontally but "
                  f"{relief:.3g} vertically; pass --crs EPSG:4326 if they are lon/lat")


def _origin_for(chunk: Float64Array) -> tuple[float, float, float]:
    # round to 100 m so the origin is a readable number; float32 keeps ~0.1 mm within ~2 km
    first = chunk[0]
    return (math.floor(first[0] / 100.0) * 100.0, math.floor(first[1] / 100.0) * 100.0, 0.0)


@dataclass(frozen=True)
class _Source:
    name: str
    opened: _Opened
    crs: CRS | None  # the working (metric) CRS
    geographic: CRS | None  # the file's geographic CRS, converted on reading
    crs_note: str


def _resolve(path: str | Path, crs: str | int | CRS | None) -> _Source:
    p = Path(path)
    name = str(p)
    opened = _open(p)
    note = "none"
    chosen: CRS | None = None
    if crs is not None:
        try:
            chosen = parse_crs(crs) if not isinstance(crs, CRS) else crs
        except ValueError as exc:
            raise CloudFileError(name, str(exc)) from exc
        note = "argument"
    elif opened.crs is not None:
        chosen = opened.crs
        note = "file"
    geographic: CRS | None = None
    if chosen is not None and chosen.is_geographic:
        geographic = chosen
        note = f"converted from {crs_label(chosen)} ({note})"
        chosen = None  # the UTM zone is chosen from the first chunk
    elif chosen is not None and not chosen.is_projected:
        raise CloudFileError(name, f"CRS {crs_label(chosen)} is neither projected nor "
                                   "geographic")
    return _Source(name, opened, chosen, geographic, note)


def _converted(source: _Source, chunk: Float64Array, utm: CRS | None) -> Float64Array:
    if source.geographic is None:
        return chunk
    assert utm is not None
    lo, hi = chunk.min(axis=0), chunk.max(axis=0)
    _check_lonlat_range(source.name, lo, hi)
    x, y = transformer(source.geographic, utm).transform(chunk[:, 0], chunk[:, 1])
    out = np.empty_like(chunk)
    out[:, 0] = x
    out[:, 1] = y
    out[:, 2] = chunk[:, 2]
    return out


def read_cloud(
    path: str | Path,
    crs: str | int | CRS | None = None,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    progress: bool = False,
) -> PointCloud:
    """Read a LAS/LAZ/PLY/XYZ cloud in chunks into a `PointCloud` (module docstring)."""
    if chunk_points < 1:
        raise ValueError("chunk_points must be >= 1")
    source = _resolve(path, crs)
    name = source.name
    count = source.opened.count
    capacity = count if count is not None else 0
    xyz = np.empty((capacity, 3), np.float32)
    filled = 0
    origin: tuple[float, float, float] | None = None
    working = source.crs
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    with Progress(count or 1, "reading", enabled=progress) as bar:
        for raw in source.opened.chunks(chunk_points):
            if len(raw) == 0:
                continue
            _check_finite(name, raw, filled)
            if source.geographic is not None and working is None:
                _check_lonlat_range(name, raw.min(axis=0), raw.max(axis=0))
                working = utm_crs_for(float(raw[0, 0]), float(raw[0, 1]))
            chunk = _converted(source, raw, working)
            if origin is None:
                origin = _origin_for(chunk)
            n = len(chunk)
            if filled + n > xyz.shape[0]:  # unknown or wrong count: grow geometrically
                grown = np.empty((max(filled + n, 2 * xyz.shape[0]), 3), np.float32)
                grown[:filled] = xyz[:filled]
                xyz = grown
            block = xyz[filled:filled + n]
            np.subtract(chunk, np.asarray(origin), out=block, casting="same_kind")
            lo = np.minimum(lo, chunk.min(axis=0))
            hi = np.maximum(hi, chunk.max(axis=0))
            filled += n
            bar.advance(n)
    if filled == 0 or origin is None:
        raise EmptyCloudError(name, "the cloud has no points")
    if filled != xyz.shape[0]:
        xyz = xyz[:filled].copy() if filled < 0.9 * xyz.shape[0] else xyz[:filled]
    if source.geographic is None:
        check_not_degrees(name, lo, hi)
    return PointCloud(xyz, origin, working, name, source.crs_note)


def iter_cloud_chunks(
    path: str | Path,
    crs: str | int | CRS | None = None,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
) -> tuple[CRS | None, Iterator[Float64Array]]:
    """(CRS, iterator of float64 (n, 3) chunks in it), without keeping the cloud: for
    clouds larger than memory. Only metric (projected or local) clouds stream; a geographic
    one raises `CloudFileError` (read it with `read_cloud`, which converts it)."""
    source = _resolve(path, crs)
    if source.geographic is not None:
        raise CloudFileError(source.name, "a geographic (lon/lat) cloud cannot be streamed: "
                                          "build it without --stream")

    def generate() -> Iterator[Float64Array]:
        first = 0
        for raw in source.opened.chunks(chunk_points):
            _check_finite(source.name, raw, first)
            first += len(raw)
            yield raw

    return source.crs, generate()


@dataclass(frozen=True)
class CloudPieces:
    """A cloud file cut into pieces that separate processes read independently (the tiled
    build's split tasks): `pieces` are (first point, count) ranges of a LAS/LAZ file (LAZ
    seeks through its chunk table) or a binary PLY; a text file (XYZ, ASCII PLY) cannot be
    entered in the middle and is one sequential piece, (0, -1). Points are read in the
    `working` (metric) CRS; a geographic file is converted to the WGS-84 UTM zone of its
    first point, as `read_cloud` does."""

    path: str
    working: CRS | None
    geographic: CRS | None
    crs_note: str
    count: int | None
    pieces: tuple[tuple[int, int], ...]


def plan_pieces(path: str | Path, crs: str | int | CRS | None = None,
                piece_points: int = DEFAULT_CHUNK_POINTS) -> CloudPieces:
    """Cut a cloud file into `piece_points`-point pieces (see `CloudPieces`)."""
    if piece_points < 1:
        raise ValueError("piece_points must be >= 1")
    source = _resolve(path, crs)
    working = source.crs
    if source.geographic is not None:  # the UTM zone of the first point, as read_cloud
        first = next((c for c in source.opened.chunks(1) if len(c)), None)
        if first is None:
            raise EmptyCloudError(source.name, "the cloud has no points")
        _check_lonlat_range(source.name, first.min(axis=0), first.max(axis=0))
        working = utm_crs_for(float(first[0, 0]), float(first[0, 1]))
    count = source.opened.count
    suffix = Path(path).suffix.lower()
    random_access = count is not None and (suffix in LAS_SUFFIXES or (
        suffix in PLY_SUFFIXES and source.opened.ranges is not None))
    if random_access and count is not None:
        pieces = tuple((start, min(piece_points, count - start))
                       for start in range(0, count, piece_points))
    else:
        pieces = ((0, -1),)
    return CloudPieces(source.name, working, source.geographic, source.crs_note, count,
                       pieces)


def read_piece(plan: CloudPieces, index: int, chunk_points: int = DEFAULT_CHUNK_POINTS
               ) -> Iterator[Float64Array]:
    """The points of piece `index` of `plan`, as float64 (n, 3) chunks in `plan.working`,
    checked finite (a NaN names its point's index in the file)."""
    start, count = plan.pieces[index]
    opened = _open(Path(plan.path))
    source = _Source(plan.path, opened, plan.working, plan.geographic, plan.crs_note)
    if count < 0:
        raws: Iterator[Float64Array] = opened.chunks(chunk_points)
    else:
        if opened.ranges is None:
            raise CloudFileError(plan.path, "this file cannot be read in pieces")
        raws = opened.ranges(start, count, chunk_points)
    first = start
    for raw in raws:
        if not len(raw):
            continue
        _check_finite(plan.path, raw, first)
        first += len(raw)
        yield _converted(source, raw, plan.working)


def point_count(path: str | Path) -> int | None:
    """The number of points a file announces (None for text files, which do not)."""
    return _open(Path(path)).count


# --------------------------------------------------------------------------------------------
# Writing


def write_las(
    path: str | Path,
    chunks: Iterable[Float64Array],
    crs: CRS | None,
    scale_m: float = 0.001,
    offset: tuple[float, float, float] | None = None,
) -> Path:
    """Write LAS 1.4 (point format 6; LAZ when the suffix is .laz) from float64 (n, 3) chunks,
    at `scale_m` resolution; the CRS as a WKT VLR. Classification is left 0 ("never
    classified"), as an SfM export. `offset` defaults to the first point rounded to 100 m."""
    out = Path(path)
    iterator = iter(chunks)
    first = next(iterator, None)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([scale_m, scale_m, scale_m])
    if offset is None:
        offset = _origin_for(first) if first is not None and len(first) else (0.0, 0.0, 0.0)
    header.offsets = np.array(offset)
    if crs is not None:
        header.add_crs(crs)
    with laspy.open(str(out), mode="w", header=header) as writer:
        for chunk in itertools.chain([first] if first is not None else [], iterator):
            if len(chunk) == 0:
                continue
            record = laspy.ScaleAwarePointRecord.zeros(len(chunk), header=header)
            record.x = chunk[:, 0]
            record.y = chunk[:, 1]
            record.z = chunk[:, 2]
            writer.write_points(record)
    return out


def write_ply(path: str | Path, chunks: Iterable[Float64Array], count: int,
              crs: CRS | None) -> Path:
    """Binary little-endian PLY of `count` vertices (double x, y, z), with a
    ``comment crs ...`` line that `read_cloud` honours."""
    out = Path(path)
    header = ["ply", "format binary_little_endian 1.0",
              "comment written by companion.mapping"]
    if crs is not None:
        header.append(f"comment crs {crs_label(crs)}")
    header += [f"element vertex {count}", "property double x", "property double y",
               "property double z", "end_header"]
    written = 0
    with open(out, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        for chunk in chunks:
            handle.write(np.ascontiguousarray(chunk, "<f8").tobytes())
            written += len(chunk)
    if written != count:
        raise ValueError(f"write_ply: announced {count} vertices, wrote {written}")
    return out


def write_xyz(path: str | Path, chunks: Iterable[Float64Array], decimals: int = 3) -> Path:
    """Plain ``x y z`` text lines, `decimals` decimals."""
    out = Path(path)
    fmt = f"%.{decimals}f"
    with open(out, "wb") as handle:
        for chunk in chunks:
            np.savetxt(handle, chunk, fmt=fmt, delimiter=" ")
    return out


def check_cloud_suffix(path: str | Path) -> str:
    """The suffix `write_cloud` would write `path` by; CloudFileError if it knows none."""
    suffix = Path(path).suffix.lower()
    if suffix not in (*LAS_SUFFIXES, *PLY_SUFFIXES, *XYZ_SUFFIXES):
        raise CloudFileError(str(path), f"unknown point-cloud format {suffix!r} "
                                        "(.las, .laz, .ply, .xyz)")
    return suffix


def write_cloud(path: str | Path, chunks: Iterable[Float64Array], count: int,
                crs: CRS | None) -> Path:
    """Write by suffix: .las/.laz, .ply or an XYZ text suffix."""
    suffix = check_cloud_suffix(path)
    if suffix in LAS_SUFFIXES:
        return write_las(path, chunks, crs)
    if suffix in PLY_SUFFIXES:
        return write_ply(path, chunks, count, crs)
    return write_xyz(path, chunks)
