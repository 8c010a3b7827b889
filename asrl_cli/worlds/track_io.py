"""Track files: the authored YAML format and importers/exporters of the common CSV formats.

YAML format (``asrl_track: 1``), all lengths in metres, angles in degrees::

    asrl_track: 1                    # required format version
    name: general                    # optional (default: file stem)
    description: free text           # optional
    width_m: {left: 1.1, right: 1.1} # or {total: 2.2}; default for segments / 2-value points
    # --- either segments: a chain from a start pose ...
    start: {x_m: 0, y_m: 0, heading_deg: 0}   # s = 0 here (heading_deg optional, default 0)
    closure: auto        # auto (default: <= 5 % gap, <= 18 deg turn error), strict (<= 1 cm,
                         # 0.1 deg), or {max_gap_pct: .., max_heading_deg: ..}
    width_ramp_m: 2.0    # width changes ramp over a segment's first metres (default 2)
    segments:
      - straight: {length_m: 20}
      - arc: {radius_m: 8, angle_deg: 90, direction: left}        # angle in (0, 360]
      - clothoid: {length_m: 4, to_radius_m: 6, direction: right}  # curvature linear from the
      - clothoid: {length_m: 4, to_radius_m: .inf}                 # previous end (0 at start)
      - straight: {length_m: 5, width_m: {left: 1.5, right: 1.0}}  # per-segment width
    # --- ... or points: control points of a periodic spline (s = 0 at the first point)
    points: [[x, y], [x, y, w_left, w_right], ...]
    # optional, either form: the raceline to race on, used as given (else the racing layer
    # computes the minimum-curvature raceline); without speeds it is timed by the velocity
    # profile
    raceline: [[x, y], ...]  or  [[x, y, v_mps], ...]  or  path/to/raceline.csv
    # --- ... or import: a centerline CSV imported each time the file is read (the options of
    # `asrl track import`; paths relative to this file), so a track file can name third-party
    # data without containing it
    import: {centerline: path/to/centerline.csv, scale: 0.2, units: m, reverse: false,
             smooth_m: auto, tolerance_m: 0.2, narrow: true, raceline: path/to/raceline.csv}

The segment chain must turn by +-360 deg in total. Its closure error is distributed smoothly:
the heading error by scaling all curvatures (straights stay straight), then the position gap by
a shift growing linearly along the track; the sizes end up in ``Track.meta["closure"]``.
Errors raise :class:`TrackError` as ``file:line:col: key.path: problem``.

CSV importers read the ``x_m, y_m, w_tr_right_m, w_tr_left_m`` centerline format and the
racelines of the F1TENTH (7 columns ``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2``)
and TUM (``x_m, y_m``) repositories (``,`` or ``;``, ``#`` comments, optional header, optional
repeated closing point). A measured centerline is not interpolated but fitted by a smoothing
spline (:mod:`asrl_cli.worlds.centerline_fit`), so point noise does not become curvature.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from ruamel.yaml.error import MarkedYAMLError, YAMLError

from asrl_cli import outputs
from asrl_cli.scenario.limits import MAX_TRACK_BYTES, MAX_TRACK_VALUES
from asrl_cli.scenario.yaml_bounds import ReadRefused, TooLarge, bounded_yaml, read_limited
from asrl_cli.worlds.centerline_fit import FOLD_LIMIT, FitFailure, fit_centerline
from asrl_cli.worlds.raceline import Raceline
from asrl_cli.worlds.track import (
    FloatArray,
    GivenRaceline,
    Track,
    TrackError,
    drop_duplicate_points,
)

log = logging.getLogger(__name__)
_FAST_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml where it is built

FORMAT_VERSION = 1
SAMPLE_M = 0.05  # spacing of the polyline generated from segments (the spline resamples it)
DEFAULT_MAX_GAP_PCT = 5.0  # refuse segment tracks whose end misses the start by more
DEFAULT_MAX_HEADING_DEG = 18.0  # ... or whose total turning misses +-360 deg by more (5 %)

_TOP_KEYS = {
    "asrl_track",
    "name",
    "description",
    "width_m",
    "width_ramp_m",
    "start",
    "segments",
    "points",
    "closure",
    "raceline",
    "import",
}
_IMPORT_KEYS = {
    "centerline",
    "scale",
    "units",
    "reverse",
    "smooth_m",
    "tolerance_m",
    "narrow",
    "raceline",
}


# ---------------------------------------------------------------------------- YAML navigation
class _Node:
    """A value of the parsed document with its key path and position, for error messages."""

    def __init__(self, value: Any, path: str, source: str, pos: tuple[int, int] | None = None):
        self.value, self.path, self.source, self.pos = value, path, source, pos

    def error(self, message: str) -> TrackError:
        where = self.source + (f":{self.pos[0] + 1}:{self.pos[1] + 1}" if self.pos else "")
        return TrackError(
            f"{where}: {self.path}: {message}" if self.path else f"{where}: {message}"
        )

    def _child_pos(self, key: Any) -> tuple[int, int] | None:
        lc = getattr(self.value, "lc", None)
        try:  # ruamel round-trip containers know where each key/item starts
            return tuple(lc.key(key)) if isinstance(self.value, Mapping) else tuple(lc.item(key))
        except (AttributeError, KeyError, IndexError, TypeError):
            return self.pos

    def get(self, key: str) -> _Node | None:
        if key not in self.value:
            return None
        path = f"{self.path}.{key}" if self.path else key
        return _Node(self.value[key], path, self.source, self._child_pos(key))

    def require(self, key: str) -> _Node:
        node = self.get(key)
        if node is None:
            raise self.error(f"missing required key {key!r}")
        return node

    def items(self) -> list[_Node]:
        return [
            _Node(v, f"{self.path}[{i}]", self.source, self._child_pos(i))
            for i, v in enumerate(self.value)
        ]

    def mapping(self, allowed: Collection[str], required: Collection[str] = ()) -> _Node:
        if not isinstance(self.value, Mapping):
            raise self.error(f"must be a mapping with keys {sorted(allowed)}")
        unknown = [k for k in self.value if k not in allowed]
        if unknown:
            raise self.error(f"unknown key {unknown[0]!r} (expected one of {sorted(allowed)})")
        for key in sorted(required):
            self.require(key)
        return self

    def sequence(self, min_len: int = 0) -> list[_Node]:
        if isinstance(self.value, str | bytes) or not isinstance(self.value, Sequence):
            raise self.error("must be a list")
        if len(self.value) < min_len:
            raise self.error(f"must have at least {min_len} entries, got {len(self.value)}")
        return self.items()

    def number(self, *, positive: bool = False, allow_inf: bool = False) -> float:
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(f"must be a number, got {v!r}")
        x = float(v)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            raise self.error(f"must be a finite number, got {v!r}")
        if positive and not x > 0:
            raise self.error(f"must be > 0, got {v!r}")
        return x

    def choice(self, options: Sequence[str]) -> str:
        if self.value not in options:
            raise self.error(f"must be one of {list(options)}, got {self.value!r}")
        return str(self.value)


def _widths(node: _Node) -> tuple[float, float]:
    """``{left: l, right: r}`` or ``{total: t}`` (split evenly)."""
    if not isinstance(node.value, Mapping):
        raise node.error("must be a mapping {left: <m>, right: <m>} or {total: <m>}")
    if "total" in node.value:
        node.mapping({"total"})
        half = 0.5 * node.require("total").number(positive=True)
        return half, half
    node.mapping({"left", "right"}, {"left", "right"})
    return node.require("left").number(positive=True), node.require("right").number(positive=True)


# ---------------------------------------------------------------------------- segments
@dataclass(frozen=True)
class Segment:
    """One centerline piece with curvature varying linearly from ``k0`` to ``k1`` (1/m)."""

    kind: str
    length: float
    k0: float
    k1: float
    width: tuple[float, float] | None = None

    @property
    def turn(self) -> float:
        """Heading change over the segment, rad."""
        return 0.5 * (self.k0 + self.k1) * self.length


def _signed(node: _Node, curvature: float) -> float:
    """Apply ``direction: left|right`` (left = positive curvature)."""
    return curvature if node.choice(("left", "right")) == "left" else -curvature


def parse_segment(node: _Node, k_prev: float) -> Segment:
    """Parse one ``segments[i]`` entry.

    :param node: the entry (a one-key mapping ``straight``/``arc``/``clothoid``).
    :param k_prev: curvature at the end of the previous segment (clothoids start from it).
    """
    kinds = {"straight", "arc", "clothoid"}
    if not isinstance(node.value, Mapping) or len(node.value) != 1:
        raise node.error(f"must be a one-key mapping, one of {sorted(kinds)}")
    kind = next(iter(node.value))
    if kind not in kinds:
        raise node.error(f"unknown segment type {kind!r} (expected one of {sorted(kinds)})")
    body = node.require(kind)
    width_node = body.get("width_m") if isinstance(body.value, Mapping) else None
    width = _widths(width_node) if width_node is not None else None
    if kind == "straight":
        body.mapping({"length_m", "width_m"}, {"length_m"})
        return Segment(kind, body.require("length_m").number(positive=True), 0.0, 0.0, width)
    if kind == "arc":
        body.mapping(
            {"radius_m", "angle_deg", "direction", "width_m"},
            {"radius_m", "angle_deg", "direction"},
        )
        radius = body.require("radius_m").number(positive=True)
        angle = body.require("angle_deg")
        if not 0 < angle.number() <= 360:
            raise angle.error(f"must be in (0, 360], got {angle.value!r}")
        k = _signed(body.require("direction"), 1.0 / radius)
        return Segment(kind, radius * math.radians(angle.number()), k, k, width)
    body.mapping({"length_m", "to_radius_m", "direction", "width_m"}, {"length_m", "to_radius_m"})
    length = body.require("length_m").number(positive=True)
    to_radius = body.require("to_radius_m").number(positive=True, allow_inf=True)
    if math.isinf(to_radius):
        k1 = 0.0
    else:
        k1 = _signed(body.require("direction"), 1.0 / to_radius)
    return Segment(kind, length, k_prev, k1, width)


def _integrate_segments(
    segments: Sequence[Segment], start: tuple[float, float, float], scale: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Sample the chained segments; curvatures are multiplied by ``scale``.

    :return: ``(xy, sigma, seg_index)`` for every sample including both ends of the chain.
    """
    gl_x, gl_w = np.polynomial.legendre.leggauss(4)
    x0, y0, th0 = start
    xy_parts, sig_parts, idx_parts = [np.array([[x0, y0]])], [np.zeros(1)], [np.zeros(1, int)]
    offset = 0.0
    for k, seg in enumerate(segments):
        n = max(int(np.ceil(seg.length / SAMPLE_M)), 1)
        sig = np.linspace(0.0, seg.length, n + 1)
        k0, dk = scale * seg.k0, scale * (seg.k1 - seg.k0) / seg.length

        def theta(u: FloatArray, k0: float = k0, dk: float = dk, th: float = th0) -> FloatArray:
            return th + k0 * u + 0.5 * dk * u * u

        # Exact-enough position: 4-point Gauss-Legendre of (cos, sin) of the quadratic heading.
        a, b = sig[:-1], sig[1:]
        u = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * gl_x
        th = theta(u)
        step = 0.5 * (b - a)[:, None] * np.stack([np.cos(th) @ gl_w, np.sin(th) @ gl_w], axis=1)
        pts = np.array([x0, y0]) + np.cumsum(step, axis=0)
        xy_parts.append(pts)
        sig_parts.append(offset + sig[1:])
        idx_parts.append(np.full(n, k))
        x0, y0 = pts[-1]
        th0 = float(theta(np.array(seg.length)))
        offset += seg.length
    return np.vstack(xy_parts), np.concatenate(sig_parts), np.concatenate(idx_parts)


def _segment_widths(
    segments: Sequence[Segment],
    default: tuple[float, float] | None,
    sigma: FloatArray,
    seg_index: NDArray[np.intp],
    ramp_m: float,
    node: _Node,
) -> FloatArray:
    """(2, n) left/right widths; a width change ramps linearly over a segment's first metres."""
    per_seg = []
    for i, seg in enumerate(segments):
        w = seg.width or default
        if w is None:
            raise node.error(f"segments[{i}] has no width_m and there is no top-level width_m")
        per_seg.append(w)
    w_cur = np.array(per_seg).T  # (2, n_seg)
    w_prev = np.roll(w_cur, 1, axis=1)
    seg_start = np.concatenate([[0.0], np.cumsum([s.length for s in segments])])[:-1]
    ramp = np.minimum(ramp_m, 0.5 * np.array([s.length for s in segments]))
    into = sigma - seg_start[seg_index]
    frac = np.clip(into / np.maximum(ramp[seg_index], 1e-12), 0.0, 1.0)
    frac = np.where(ramp[seg_index] > 0, frac, 1.0)
    return w_prev[:, seg_index] + (w_cur[:, seg_index] - w_prev[:, seg_index]) * frac


def _closure_limits(node: _Node | None) -> tuple[float, float]:
    if node is None or node.value == "auto":
        return DEFAULT_MAX_GAP_PCT, DEFAULT_MAX_HEADING_DEG
    if node.value == "strict":
        return 0.0, 0.0
    if isinstance(node.value, Mapping):
        node.mapping({"max_gap_pct", "max_heading_deg"})
        gap, head = node.get("max_gap_pct"), node.get("max_heading_deg")
        return (
            DEFAULT_MAX_GAP_PCT if gap is None else gap.number(),
            DEFAULT_MAX_HEADING_DEG if head is None else head.number(),
        )
    raise node.error("must be 'auto', 'strict' or {max_gap_pct: .., max_heading_deg: ..}")


def segments_to_polyline(
    segments: Sequence[Segment],
    start: tuple[float, float, float],
    *,
    max_gap_pct: float = DEFAULT_MAX_GAP_PCT,
    max_heading_deg: float = DEFAULT_MAX_HEADING_DEG,
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.intp], dict[str, float]]:
    """Chain segments into a closed polyline, distributing the closure error smoothly.

    The heading error (total turning vs +-360 deg) is removed by scaling every curvature by the
    same factor, so straights stay straight; the remaining position gap is removed by a shift
    growing linearly with arc length (a constant tangent offset: no kink at the seam).
    ``strict`` limits (0) still accept errors below 1 cm / 0.1 deg.

    :param segments: parsed segments.
    :param start: ``(x, y, heading_rad)`` of the start/finish point.
    :param max_gap_pct: refuse if the end misses the start by more than this % of the length.
    :param max_heading_deg: refuse if the total turning misses +-360 deg by more than this.
    :return: ``(xy, sigma, seg_index, closure_report)`` without the repeated closing sample.
    :raises TrackError: if the segments do not form a simple loop within the limits.
    """
    total = sum(s.turn for s in segments)
    turns = round(total / (2 * math.pi))
    if abs(turns) != 1:
        raise TrackError(
            f"segments turn by {math.degrees(total):.1f} deg in total; a closed track must turn"
            " by +360 (counter-clockwise) or -360 deg (clockwise)"
        )
    heading_gap = math.degrees(total - 2 * math.pi * turns)
    if abs(heading_gap) > max(max_heading_deg, 0.1):
        raise TrackError(
            f"segments turn by {math.degrees(total):.2f} deg: {abs(heading_gap):.2f} deg from"
            f" +-360 (limit {max_heading_deg:g} deg); fix the arc angles"
        )
    xy, sigma, idx = _integrate_segments(segments, start, 2 * math.pi * turns / total)
    length = float(sigma[-1])
    gap = xy[-1] - xy[0]
    gap_m = float(np.hypot(*gap))
    gap_pct = 100.0 * gap_m / length
    if gap_m > 0.01 and gap_pct > max_gap_pct:
        raise TrackError(
            f"segments do not close: the end is {gap_m:.3f} m from the start ({gap_pct:.2f} % of"
            f" the length {length:.1f} m, limit {max_gap_pct:g} %); adjust the segment lengths"
        )
    xy = xy - gap[None, :] * (sigma / length)[:, None]
    report = {"gap_m": gap_m, "gap_pct": gap_pct, "heading_gap_deg": heading_gap}
    return xy[:-1], sigma[:-1], idx[:-1], report


# ---------------------------------------------------------------------------- YAML tracks
def _read_text(path: Path) -> str:
    """A track file's text, read within the limits of any input (its size, UTF-8), so a track
    named by a scenario cannot hang or exhaust a validation."""
    try:
        raw = read_limited(path, MAX_TRACK_BYTES)
    except TooLarge:
        limit = MAX_TRACK_BYTES // 1024
        raise TrackError(f"{path}:1:1: track file larger than {limit} KiB") from None
    except ReadRefused as exc:
        raise TrackError(f"{path}:1:1: {exc}") from None
    except OSError as exc:
        raise TrackError(f"{path}: cannot read track file: {exc.strerror or exc}") from exc
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise TrackError(f"{path}:{line}: not valid UTF-8 text") from None


def _positioned(path: Path, text: str) -> Any:
    """The document with line/column marks (ruamel round trip: slow on long point lists),
    within the bounds on values with aliases expanded and on nesting."""
    try:
        return bounded_yaml(MAX_TRACK_VALUES).load(text)
    except MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
        raise TrackError(f"{where}: invalid YAML: {exc.problem or exc}") from None
    except YAMLError as exc:
        raise TrackError(f"{path}: invalid YAML: {exc}") from exc
    except RecursionError:
        raise TrackError(f"{path}: too deeply nested to read") from None


def load_track_yaml(path: str | Path, **track_kwargs: Any) -> Track:
    """Load an authored ``asrl_track: 1`` YAML track.

    The document is parsed by libyaml first (a 5 km track has ~7000 points, which the
    position-keeping parser takes ~10 s over); only if that reports a problem is it parsed
    again with positions, so the error names its line and column.

    :param path: the YAML file.
    :param track_kwargs: extra keyword arguments for :class:`Track` (e.g. ``node_spacing_m``).
    :raises TrackError: with ``file:line:col: key.path: problem`` on invalid content.
    """
    path = Path(path)
    text = _read_text(path)
    build = lambda spec: track_from_spec(  # noqa: E731
        spec, source=str(path), name=path.stem, **track_kwargs
    )
    # libyaml does not bound alias expansion: a file with anchors or aliases (& or * anywhere,
    # comments included) takes the bounded path.
    if "&" not in text and "*" not in text:
        try:
            return build(yaml.load(text, Loader=_FAST_LOADER))
        except (yaml.YAMLError, TrackError):
            pass  # the bounded parser raises it again with its position (or reads YAML 1.2)
    return build(_positioned(path, text))


def track_from_spec(
    spec: Any, *, source: str = "<track>", name: str = "track", **track_kwargs: Any
) -> Track:
    """Build a track from a parsed YAML document (a mapping).

    :param spec: the document (plain dict or ruamel round-trip map, which adds line numbers).
    :param source: file name used in error messages.
    :param name: default name if the document has none.
    :param track_kwargs: extra keyword arguments for :class:`Track`.
    :raises TrackError: on invalid content.
    """
    root = _Node(spec, "", source)
    root.mapping(_TOP_KEYS, {"asrl_track"})
    version = root.require("asrl_track")
    if version.value != FORMAT_VERSION:
        raise version.error(f"unsupported format version {version.value!r} (expected 1)")
    name_node = root.get("name")
    if name_node is not None:
        if not isinstance(name_node.value, str) or not name_node.value:
            raise name_node.error("must be a non-empty string")
        name = name_node.value
    if root.get("import") is not None:
        return _imported(root, name, source, **track_kwargs)
    width_node = root.get("width_m")
    default_w = _widths(width_node) if width_node is not None else None
    has_seg, has_pts = root.get("segments") is not None, root.get("points") is not None
    if has_seg == has_pts:
        raise root.error("give exactly one of 'segments', 'points' or 'import'")
    kwargs: dict[str, Any] = {"name": name, "source": source, **track_kwargs}
    raceline_node = root.get("raceline")
    if raceline_node is not None:
        kwargs["raceline"] = _parse_raceline(raceline_node, Path(source).parent)
    if has_pts:
        for key in ("start", "closure", "width_ramp_m"):
            if root.get(key) is not None:
                raise root.require(key).error("only applies to 'segments' tracks")
        xy, w = _parse_points(root.require("points"), default_w)
        return _build(xy, w[0], w[1], **kwargs)

    start_node = root.require("start").mapping({"x_m", "y_m", "heading_deg"}, {"x_m", "y_m"})
    heading = start_node.get("heading_deg")
    start = (
        start_node.require("x_m").number(),
        start_node.require("y_m").number(),
        math.radians(heading.number()) if heading is not None else 0.0,
    )
    ramp_node = root.get("width_ramp_m")
    ramp = 2.0 if ramp_node is None else ramp_node.number()
    if ramp < 0:
        raise ramp_node.error("must be >= 0")
    seg_nodes = root.require("segments").sequence(min_len=1)
    segments: list[Segment] = []
    for node in seg_nodes:
        segments.append(parse_segment(node, segments[-1].k1 if segments else 0.0))
    limits = _closure_limits(root.get("closure"))
    try:
        xy, sigma, idx, report = segments_to_polyline(
            segments, start, max_gap_pct=limits[0], max_heading_deg=limits[1]
        )
    except TrackError as exc:
        raise root.require("segments").error(str(exc)) from None
    w = _segment_widths(segments, default_w, sigma, idx, ramp, root)
    if report["gap_pct"] > 1.0:
        log.warning(
            "%s: segments miss the start by %.3f m (%.2f %% of the length); distributed",
            source,
            report["gap_m"],
            report["gap_pct"],
        )
    else:
        log.info("%s: closure error %.4f m distributed", source, report["gap_m"])
    kwargs["meta"] = {"closure": report}
    return _build(xy, w[0], w[1], **kwargs)


def _imported(root: _Node, name: str, source: str, **track_kwargs: Any) -> Track:
    """``import:``: the centerline CSV it names, imported as `asrl track import` would."""
    for key in _TOP_KEYS - {"asrl_track", "name", "description", "import"}:
        if root.get(key) is not None:
            raise root.require(key).error("does not apply to an 'import' track")
    node = root.require("import").mapping(_IMPORT_KEYS, {"centerline"})
    base = Path(source).parent

    def path(key: str) -> Path | None:
        entry = node.get(key)
        if entry is None:
            return None
        if not isinstance(entry.value, str) or not entry.value:
            raise entry.error("must be a file path")
        given = Path(entry.value)
        return given if given.is_absolute() else base / given

    def flag(key: str, default: bool) -> bool:
        entry = node.get(key)
        if entry is not None and not isinstance(entry.value, bool):
            raise entry.error(f"must be true or false, got {entry.value!r}")
        return default if entry is None else entry.value

    options: dict[str, Any] = {"reverse": flag("reverse", False), "narrow": flag("narrow", True)}
    if node.get("scale") is not None:
        options["scale"] = node.require("scale").number(positive=True)
    if node.get("units") is not None:
        options["units"] = node.require("units").choice(sorted(UNITS_M))
    smooth = node.get("smooth_m")
    if smooth is not None and smooth.value != "auto":
        options["noise_m"] = smooth.number()
    if node.get("tolerance_m") is not None:
        options["tolerance_m"] = node.require("tolerance_m").number(positive=True)
    try:
        return import_centerline(
            path("centerline"), name=name, raceline=path("raceline"), **options, **track_kwargs
        )
    except TrackError as exc:
        raise node.error(str(exc)) from None


def _build(xy: FloatArray, wl: FloatArray, wr: FloatArray, source: str, **kwargs: Any) -> Track:
    try:
        return Track(xy, wl, wr, source=source, **kwargs)
    except TrackError as exc:
        msg = str(exc)
        raise TrackError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _parse_points(
    node: _Node, default: tuple[float, float] | None
) -> tuple[FloatArray, FloatArray]:
    rows = node.sequence()
    xy = np.empty((len(rows), 2))
    w = np.empty((2, len(rows)))
    for i, row in enumerate(rows):
        vals = row.sequence()
        if len(vals) not in (2, 4):
            raise row.error(f"must be [x, y] or [x, y, w_left, w_right], got {len(vals)} values")
        xy[i] = [vals[0].number(), vals[1].number()]
        if len(vals) == 4:
            w[:, i] = [vals[2].number(positive=True), vals[3].number(positive=True)]
        elif default is None:
            raise row.error("has no widths and there is no top-level width_m")
        else:
            w[:, i] = default
    return xy, w


def _parse_raceline(node: _Node, base_dir: Path) -> GivenRaceline:
    """``raceline:``: rows ``[x, y]`` / ``[x, y, v_mps]``, or a raceline file (relative to the
    track file)."""
    if isinstance(node.value, str):
        path = Path(node.value)
        path = path if path.is_absolute() else base_dir / path
        try:
            xy, v = read_raceline_points(path)
        except TrackError as exc:
            raise node.error(str(exc)) from None
        return GivenRaceline(xy, v, str(path))
    rows = node.sequence(min_len=4)
    width = len(rows[0].value) if isinstance(rows[0].value, Sequence) else 0
    data = np.empty((len(rows), 3))
    for i, row in enumerate(rows):
        vals = row.sequence()
        if len(vals) not in (2, 3) or len(vals) != width:
            raise row.error(
                f"must be [x, y] or [x, y, v_mps] like the first row ({width} values), got"
                f" {len(vals)} values"
            )
        data[i, : len(vals)] = [v.number() for v in vals]
        if len(vals) == 3 and not data[i, 2] > 0:
            raise vals[2].error(f"speed must be > 0, got {vals[2].value!r}")
    keep = drop_duplicate_points(data[:, :2])
    if keep.sum() < 4:
        raise node.error("a closed raceline needs at least 4 distinct points")
    data = data[keep]
    return GivenRaceline(data[:, :2], data[:, 2] if width == 3 else None, node.source)


def save_track_yaml(track: Track, path: str | Path, *, spacing_m: float | None = None) -> Path:
    """Write a track in the YAML ``points`` form with per-point widths (and its given raceline
    as rows, if it has one).

    :param track: the track.
    :param path: output file.
    :param spacing_m: spacing of the written control points along the centerline (default
        0.25 m times the track's ``size_factor``: keeps the re-loaded boundaries within 1 mm
        even in 2 m-radius hairpins).
    :return: the path written.
    """
    spacing_m = spacing_m or 0.25 * track.size_factor
    n = max(int(round(track.length / spacing_m)), 8)
    s = np.arange(n) * (track.length / n)
    xy = track.position(s)
    wl, wr = track.widths(s)
    fit = track.meta.get("fit")
    lines = [
        f"# Track {track.name!r}: {track.length:.2f} m, written by asrl (points form).",
        *([f"# Source: {track.source}"] if track.source else []),
        *(
            [
                f"# Smoothing fit: noise {fit['noise_m']:.3g} m, max deviation"
                f" {fit['max_deviation_m']:.3g} m (tolerance {fit['tolerance_m']:.3g} m);"
                f" narrowed over {fit['narrowed_length_m']:.1f} m by up to"
                f" {fit['narrowed_max_m']:.3g} m"
            ]
            if fit
            else []
        ),
        f"asrl_track: {FORMAT_VERSION}",
        f"name: {track.name}",
        "points:  # [x_m, y_m, w_left_m, w_right_m], driving order, closed implicitly",
        *(
            f"  - [{x:.4f}, {y:.4f}, {a:.4f}, {b:.4f}]"
            for (x, y), a, b in zip(xy, wl, wr, strict=True)
        ),
    ]
    given = track.raceline
    if given is not None:
        form = (
            "[x_m, y_m, v_mps]" if given.v is not None else "[x_m, y_m] (timed by the racing layer)"
        )
        lines.append(f"raceline:  # {form}, from {given.source}")
        if given.v is not None:
            lines += [
                f"  - [{x:.4f}, {y:.4f}, {v:.4f}]"
                for (x, y), v in zip(given.xy, given.v, strict=True)
            ]
        else:
            lines += [f"  - [{x:.4f}, {y:.4f}]" for x, y in given.xy]
    return outputs.write_text(Path(path), "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------- CSV
def _split(line: str) -> list[str]:
    delim = ";" if ";" in line else ("," if "," in line else None)
    return [t.strip() for t in (line.split(delim) if delim else line.split())]


def read_csv_table(
    path: str | Path, n_cols: int | Collection[int]
) -> tuple[list[str] | None, FloatArray]:
    """Read a numeric CSV with ``,`` or ``;`` separators, ``#`` comments and optional header.

    :param path: the file.
    :param n_cols: required number of columns, or the allowed numbers (the first data row
        decides).
    :return: ``(header names or None, (n, columns) data)``.
    :raises TrackError: with ``file:line`` on malformed rows.
    """
    allowed = {n_cols} if isinstance(n_cols, int) else set(n_cols)
    path = Path(path)
    try:
        text = read_limited(path, MAX_TRACK_BYTES).decode("utf-8-sig")
    except TooLarge:
        raise TrackError(f"{path}: larger than {MAX_TRACK_BYTES // 1024} KiB") from None
    except ReadRefused as exc:
        raise TrackError(f"{path}: {exc}") from None
    except UnicodeDecodeError:
        raise TrackError(f"{path}: not valid UTF-8 text") from None
    except OSError as exc:
        raise TrackError(f"{path}: cannot read: {exc.strerror}") from exc
    header: list[str] | None = None
    rows: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            names = _split(line.lstrip("#").strip())
            if not rows and len(names) in allowed and any(c.isalpha() for c in line):
                header = names
            continue
        tokens = _split(line)
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            if not rows and header is None:  # an uncommented header line
                header = tokens
                continue
            raise TrackError(f"{path}:{lineno}: not a row of numbers: {raw!r}") from None
        width = len(rows[0]) if rows else None
        if (width is None and len(values) not in allowed) or (width and len(values) != width):
            expected = width or " or ".join(str(k) for k in sorted(allowed))
            raise TrackError(f"{path}:{lineno}: expected {expected} columns, got {len(values)}")
        rows.append(values)
    if not rows:
        raise TrackError(f"{path}: no data rows")
    return header, np.asarray(rows, dtype=float)


def _centerline_columns(header: list[str] | None) -> tuple[int, int, int, int]:
    """Column indices of x, y, w_right, w_left (header names win over the standard order)."""
    if header is None:
        return 0, 1, 2, 3
    names = [h.lower() for h in header]

    def find(pred: Any) -> int | None:
        hits = [i for i, h in enumerate(names) if pred(h)]
        return hits[0] if len(hits) == 1 else None

    cols = (
        find(lambda h: re.fullmatch(r"x(_m)?", h) is not None),
        find(lambda h: re.fullmatch(r"y(_m)?", h) is not None),
        find(lambda h: "right" in h),
        find(lambda h: "left" in h),
    )
    if None in cols or len(set(cols)) != 4:
        return 0, 1, 2, 3
    return cols  # type: ignore[return-value]


# Length units a centerline file may be written in (--units), in metres.
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "km": 1000.0, "ft": 0.3048, "in": 0.0254}


def import_centerline(
    path: str | Path,
    *,
    reverse: bool = False,
    name: str | None = None,
    scale: float = 1.0,
    units: str = "m",
    noise_m: float | None = None,
    tolerance_m: float | None = None,
    narrow: bool = True,
    raceline: str | Path | None = None,
    min_spacing_m: float = 0.0,
    **track_kwargs: Any,
) -> Track:
    """Import a ``x_m, y_m, w_tr_right_m, w_tr_left_m`` centerline CSV as a Track.

    Rows are taken in file order (that is the driving direction); a repeated closing point is
    dropped. The points are fitted by a smoothing spline within a tolerance (see
    :func:`~asrl_cli.worlds.centerline_fit.fit_centerline`); the fit's figures (noise level,
    largest deviation, narrowing) are in ``track.meta["fit"]``.

    :param path: the CSV file.
    :param reverse: drive the track in the opposite direction (rows reversed, widths swapped;
        a given raceline is reversed and re-timed).
    :param name: track name (default: file stem without ``_centerline``).
    :param scale: multiply every length (positions, widths, raceline) by this, e.g. 0.1 to race
        a full-scale circuit with F1TENTH cars. A given raceline's speeds are then dropped and
        the racing layer re-times it.
    :param units: unit of the file's numbers (``m``, ``cm``, ``mm``, ``km``, ``ft``, ``in``).
    :param noise_m: noise level of the points for the fit; None estimates it.
    :param tolerance_m: largest distance of a point from the fit (default 10 % of the
        narrowest track width).
    :param narrow: narrow widths that would fold their boundary back (else refuse such a file).
    :param raceline: a raceline file to race on, F1TENTH (7 columns) or TUM (``x, y``) format.
    :param min_spacing_m: drop points closer than this to the previously kept one (thins noisy,
        very dense files).
    :param track_kwargs: extra keyword arguments for :class:`Track`.
    :raises TrackError: on malformed files or invalid geometry, with the file named.
    """
    path = Path(path)
    if units not in UNITS_M:
        raise TrackError(f"unknown unit {units!r} (expected one of {sorted(UNITS_M)})")
    if not (math.isfinite(scale) and scale > 0):
        raise TrackError(f"scale must be a positive number, got {scale!r}")
    factor = scale * UNITS_M[units]
    header, data = read_csv_table(path, 4)
    ix, iy, iwr, iwl = _centerline_columns(header)
    xy, wr, wl = factor * data[:, [ix, iy]], factor * data[:, iwr], factor * data[:, iwl]
    for side, w in (("left", wl), ("right", wr)):
        bad = np.flatnonzero(~(w > 0))
        if bad.size:
            raise TrackError(
                f"{path}: {side} width must be > 0 (row {bad[0] + 1} has {w[bad[0]]:g})"
            )
    if min_spacing_m > 0:
        keep = _thin(xy, min_spacing_m)
        xy, wr, wl = xy[keep], wr[keep], wl[keep]
    keep = drop_duplicate_points(xy)
    xy, wl, wr = xy[keep], wl[keep], wr[keep]
    if len(xy) < 8:
        raise TrackError(
            f"{path}: a closed centerline needs at least 8 distinct points, got {len(xy)}"
        )
    if reverse:
        # Keep the first point as the start; left and right swap with the driving direction.
        idx = (-np.arange(len(xy))) % len(xy)
        xy, wl, wr = xy[idx], wr[idx], wl[idx]
    try:
        fit = fit_centerline(xy, wl, wr, noise_m=noise_m, tolerance_m=tolerance_m, narrow=narrow)
    except FitFailure as exc:
        raise TrackError(f"{path}: {exc}") from None
    given = None
    if raceline is not None:
        rl_xy, rl_v = read_raceline_points(raceline)
        given = GivenRaceline(factor * rl_xy, rl_v if factor == 1.0 else None, str(raceline))
        if reverse:
            given = given.reversed()
    stem = name or re.sub(r"_centerline$", "", path.stem)
    meta = {
        "imported_from": str(path),
        "points_read": int(len(xy)),
        **({"reversed": True} if reverse else {}),
        **({"scale": factor} if factor != 1.0 else {}),
        "fit": fit.report(),
    }
    if fit.narrowed_length_m > 0:
        log.warning(
            "%s: the widths fold their boundary back at sharp corners; narrowed over %.1f m of"
            " track by up to %.3g m (to %g of the room there)",
            path,
            fit.narrowed_length_m,
            fit.narrowed_max_m,
            FOLD_LIMIT,
        )
    if fit.capped:
        log.warning(
            "%s: the noise level %.3g m asks for more smoothing than the tolerance %.3g m"
            " allows; smoothed as far as the tolerance",
            path,
            fit.noise_m,
            fit.tolerance_m,
        )
    return _build(
        fit.xy,
        fit.w_left,
        fit.w_right,
        source=str(path),
        name=stem,
        meta=meta,
        raceline=given,
        **track_kwargs,
    )


def _thin(xy: FloatArray, min_spacing: float) -> NDArray[np.bool_]:
    keep = np.zeros(len(xy), dtype=bool)
    last = xy[0]
    keep[0] = True
    for i in range(1, len(xy)):  # sequential by nature; runs once per import
        if np.hypot(*(xy[i] - last)) >= min_spacing:
            keep[i], last = True, xy[i]
    return keep


def write_centerline_csv(
    track: Track, path: str | Path, *, spacing_m: float | None = None, delimiter: str = ","
) -> Path:
    """Write a ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` centerline CSV (no repeated closing point).

    :param track: the track.
    :param path: output file.
    :param spacing_m: point spacing (default: the spline knot spacing).
    :param delimiter: ``,`` or ``;``.
    :return: the path written.
    """
    spacing = spacing_m or track.spline.spacing
    n = max(int(round(track.length / spacing)), 8)
    s = np.arange(n) * (track.length / n)
    xy = track.position(s)
    wl, wr = track.widths(s)
    out = Path(path)
    with outputs.replacing(out) as tmp:
        np.savetxt(
            tmp,
            np.column_stack([xy, wr, wl]),
            fmt="%.6f",
            delimiter=delimiter,
            header=delimiter.join(["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"]),
        )
    return out


def _wrap_angle(a: FloatArray) -> FloatArray:
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def detect_heading_convention(xy: FloatArray, psi: FloatArray) -> str:
    """Which heading convention a raceline's ``psi`` column uses.

    :param xy: (n, 2) closed raceline points.
    :param psi: (n,) heading column.
    :return: ``"tangent"`` (psi is the tangent heading, 0 = +x) or ``"tum"`` (psi = 0 points
        north: tangent heading = psi + pi/2).
    :raises TrackError: if psi matches neither within 20 deg (median).
    """
    d = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    tangent = np.arctan2(d[:, 1], d[:, 0])
    err_tan = float(np.median(np.abs(_wrap_angle(psi - tangent))))
    err_tum = float(np.median(np.abs(_wrap_angle(psi + 0.5 * np.pi - tangent))))
    if min(err_tan, err_tum) > math.radians(20.0):
        raise TrackError(
            f"psi matches neither the tangent nor the psi+pi/2 convention (median errors "
            f"{math.degrees(err_tan):.0f} and {math.degrees(err_tum):.0f} deg)"
        )
    return "tangent" if err_tan <= err_tum else "tum"


def read_raceline_points(path: str | Path) -> tuple[FloatArray, FloatArray | None]:
    """Points and speeds of a raceline file: the 7-column F1TENTH/TUM optimiser format
    (``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2``), ``x_m, y_m`` (TUM's racelines,
    no speeds) or ``x_m, y_m, v_mps``.

    :param path: the CSV file.
    :return: ``(xy (n, 2), v (n,) or None)``, without a repeated closing point.
    :raises TrackError: on malformed files, with the file named.
    """
    path = Path(path)
    _, data = read_csv_table(path, (2, 3, 7))
    xy = data[:, 1:3] if data.shape[1] == 7 else data[:, :2]
    v = data[:, 5] if data.shape[1] == 7 else (data[:, 2] if data.shape[1] == 3 else None)
    keep = drop_duplicate_points(xy)
    if keep.sum() < 4:
        raise TrackError(f"{path}: a closed raceline needs at least 4 distinct points")
    if v is not None and not np.all(v[keep] > 0):
        raise TrackError(f"{path}: raceline speeds must be > 0")
    return xy[keep], (v[keep] if v is not None else None)


def import_raceline(path: str | Path, *, spacing_m: float = 0.2) -> Raceline:
    """Import a 7-column ``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2`` raceline CSV.

    The heading convention is detected (and logged); heading, curvature and s are recomputed
    from a periodic spline through x, y; v and a are taken from the file.

    :param path: the CSV file.
    :param spacing_m: knot spacing of the raceline spline.
    :raises TrackError: on malformed files.
    """
    path = Path(path)
    _, data = read_csv_table(path, 7)
    keep = drop_duplicate_points(data[:, 1:3])
    data = data[keep]
    if len(data) < 4:
        raise TrackError(f"{path}: a closed raceline needs at least 4 distinct points")
    try:
        convention = detect_heading_convention(data[:, 1:3], data[:, 3])
    except TrackError as exc:
        raise TrackError(f"{path}: {exc}") from None
    log.info("%s: heading convention %r detected", path, convention)
    return Raceline.from_points(
        data[:, 1:3], data[:, 5], data[:, 6], spacing_m=spacing_m, heading_convention=convention
    )


def write_raceline_csv(raceline: Raceline, path: str | Path, *, convention: str = "tum") -> Path:
    """Write a raceline in the 7-column ``;`` format.

    :param raceline: the raceline.
    :param path: output file.
    :param convention: ``"tum"`` (psi = heading - pi/2) or ``"tangent"``.
    :return: the path written.
    """
    psi = raceline.heading - (0.5 * np.pi if convention == "tum" else 0.0)
    cols = [
        raceline.s,
        raceline.x,
        raceline.y,
        _wrap_angle(psi),
        raceline.curvature,
        raceline.v,
        raceline.a,
    ]
    out = Path(path)
    with outputs.replacing(out) as tmp:
        np.savetxt(
            tmp,
            np.column_stack(cols),
            fmt="%.7f",
            delimiter="; ",
            header="s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2",
        )
    return out


__all__ = [
    "FORMAT_VERSION",
    "Segment",
    "detect_heading_convention",
    "import_centerline",
    "import_raceline",
    "load_track_yaml",
    "read_raceline_points",
    "parse_segment",
    "read_csv_table",
    "save_track_yaml",
    "segments_to_polyline",
    "track_from_spec",
    "write_centerline_csv",
    "write_raceline_csv",
]
