"""Recording readers and writers.

Three inputs, all read lazily frame by frame into :class:`Frame`:

- the project's folder format::

      RECORDING/
        intrinsics.json          Open3D PinholeCameraIntrinsic JSON of the colour camera
        color/000000.png|jpg     8-bit colour
        depth/000000.png         uint16 depth in millimetres, registered to colour, 0 = none
        timestamps.txt           optional: one time in seconds per line, in frame order
        gt/                      optional ground truth (synthetic recordings, see below)

- TUM RGB-D sequences (``rgb.txt``, ``depth.txt``, depth PNGs at 5000 units per metre, colour and
  depth associated by nearest timestamp within a tolerance);
- RealSense ``.bag`` files through Open3D's ``t.io.RSBagReader`` (sequential reading only).

Bad input raises :class:`RecordingError` with the file and the problem in the message.

Ground truth of synthetic recordings (written by ``facerecon synth``)::

      gt/meta.json               seed, model, identity weights, expression names, config
      gt/frames.jsonl            one JSON object per frame: R, T, e, landmarks_2d, visible, vertex
      gt/depth/000000.png        noiseless depth, uint16 in units of 0.1 mm
      gt/mask/000000.png         uint8: 1 face area, 2 rest of the head, 0 background
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import itertools
import json
import logging
import os
import re
import weakref
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recon import atomic
from recon.camera import PinholeCamera
from recon.config import RecordingConfig

log = logging.getLogger(__name__)

GT_DEPTH_SCALE = 10000.0
"""Units per metre of the ground-truth depth PNGs (0.1 mm)."""
TUM_DEFAULT_CAMERA = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
"""TUM's recommended intrinsics for its registered ROS-default sequences."""
_COLOR_EXT = (".png", ".jpg", ".jpeg")


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class Frame:
    """One RGBD frame.

    Attributes:
        index: frame number within the recording (0-based).
        timestamp_s: capture time, seconds.
        color: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float32 z-depth, metres, registered to colour; 0 = no measurement.
        camera: intrinsics of the colour camera (depth shares them).
        name: where the frame came from: the colour file's name, or the bag's frame number.
    """

    index: int
    timestamp_s: float
    color: np.ndarray
    depth_m: np.ndarray
    camera: PinholeCamera
    name: str = ""


# --------------------------------------------------------------------------------------------
# Image helpers


def _jpeg_is_whole(path: Path) -> bool:
    """A JPEG ends with its end-of-image marker (FF D9), perhaps followed by padding; libjpeg
    decodes a file cut short without an error, filling the missing rows with grey."""
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        fh.seek(max(fh.tell() - 4096, 0))
        tail = fh.read().rstrip(b"\x00\r\n\t ")
    return tail.endswith(b"\xff\xd9")


def read_color(path: Path) -> np.ndarray:
    """An 8-bit colour image as (H, W, 3) uint8 RGB."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"{path}: cannot be read as an image (missing, empty or corrupt)")
    if path.suffix.lower() in (".jpg", ".jpeg") and not _jpeg_is_whole(path):
        raise RecordingError(
            f"{path}: the JPEG is cut short (no end-of-image marker): the file is incomplete; "
            "copy or export it again"
        )
    if img.dtype != np.uint8:
        raise RecordingError(f"{path}: colour must be 8-bit, found {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, units_per_m: float) -> np.ndarray:
    """A uint16 depth PNG as (H, W) float32 metres (0 = none)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"{path}: cannot be read as an image (missing, empty or corrupt)")
    if img.ndim != 2:
        raise RecordingError(
            f"{path}: depth must be a single-channel image, found shape {img.shape}"
        )
    if img.dtype != np.uint16:
        raise RecordingError(
            f"{path}: depth must be uint16 ({units_per_m:g} units per metre), "
            f"found {img.dtype}; convert it, e.g. (depth_m * "
            f"{units_per_m:g}).astype(np.uint16)"
        )
    # The unit checks are statistics of the measured pixels: every 4th row and column of a
    # large image tells the same and costs a sixteenth (the full image took 5 ms a frame).
    sample = img[::4, ::4] if img.size > 40_000 else img
    nz = sample[sample > 0]
    if nz.size > 100 and np.mean(nz == 65535) > 0.5:
        raise RecordingError(
            f"{path}: {100 * np.mean(nz == 65535):.0f} % of the depth pixels hold 65535, the "
            "largest uint16: the depth is saturated or written in the wrong unit (depth PNGs "
            f"hold {units_per_m:g} units per metre, 0 where there is no measurement; set "
            "recording.depth_scale to the file's units per metre)"
        )
    if nz.size > 100 and np.percentile(nz, 99) < 20:
        raise RecordingError(
            f"{path}: depth values only reach {int(img.max())}: this looks like "
            f"metres; depth PNGs hold {units_per_m:g} units per metre"
        )
    return img.astype(np.float32) / np.float32(units_per_m)


def write_png_atomic(path: Path, img: np.ndarray) -> None:
    """Write a PNG via a temporary file and a rename, so no half-written file is left."""
    with atomic.atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"could not write {path}")


def depth_to_png(depth_m: np.ndarray, units_per_m: float) -> np.ndarray:
    """Metres to uint16 in ``units_per_m`` (0 stays 0, NaN and infinities 0, out of range
    clipped)."""
    d = np.multiply(depth_m, units_per_m, dtype=np.float64)  # one float64 copy, worked in place
    d[~np.isfinite(d)] = 0.0
    np.rint(d, out=d)
    np.clip(d, 0, 65535, out=d)
    return d.astype(np.uint16)


def read_intrinsics(path: Path) -> PinholeCamera:
    """Open3D ``PinholeCameraIntrinsic`` JSON to a camera."""
    if not path.is_file():
        raise RecordingError(
            f"{path} is missing: the recording needs the colour camera's intrinsics as Open3D "
            'PinholeCameraIntrinsic JSON, e.g. {"width": 640, "height": 480, "intrinsic_matrix": '
            "[fx, 0, 0, 0, fy, 0, cx, cy, 1]}"
        )
    try:
        return PinholeCamera.from_json_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, ValueError, TypeError) as exc:
        raise RecordingError(f"{path}: not valid intrinsics: {exc}") from exc


def write_intrinsics(path: Path, camera: PinholeCamera) -> None:
    """Camera to Open3D ``PinholeCameraIntrinsic`` JSON."""
    atomic.write_json(path, camera.to_json_dict(), indent=2)


# --------------------------------------------------------------------------------------------
# Readers


class FrameCache:
    """Decoded frames kept in memory up to ``max_bytes``, so that several passes over a
    recording in one process (the track, the reconstruction, the viewer page) decode each
    frame once.

    The stages read the frames in order, one pass after another: a cache that evicted the
    oldest frame would have dropped frame 0 before the next pass asks for it and never hit.
    So frames are kept first come, first kept, until the budget is spent, and never dropped:
    the first frames are read once, the rest once per pass. A kept frame's arrays are made
    read-only (every caller shares them; one writing into them would change the others').
    Keys name the files a frame came from with their size and modification time, so a
    rewritten file is read again.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.used = 0
        self._frames: dict = {}

    def get(self, key) -> Frame | None:
        return self._frames.get(key)

    def put(self, key, frame: Frame) -> None:
        size = frame.color.nbytes + frame.depth_m.nbytes
        if key in self._frames or self.used + size > self.max_bytes:
            return
        frame.color.flags.writeable = False
        frame.depth_m.flags.writeable = False
        self._frames[key] = frame
        self.used += size


_FRAME_CACHE: FrameCache | None = None


@contextlib.contextmanager
def frame_cache(max_mb: float) -> Iterator[FrameCache | None]:
    """Within the block, every recording keeps up to ``max_mb`` megabytes of decoded frames
    (:class:`FrameCache`, shared by all recordings opened in it); ``max_mb`` <= 0: none."""
    global _FRAME_CACHE
    prev = _FRAME_CACHE
    _FRAME_CACHE = FrameCache(int(max_mb * 2**20)) if max_mb > 0 else None
    try:
        yield _FRAME_CACHE
    finally:
        _FRAME_CACHE = prev


def read_ahead(rec: Recording, indices: Iterable[int], ahead: int = 2) -> Iterator[Frame]:
    """``rec[i]`` for each of ``indices`` in turn, the next ``ahead`` frames read meanwhile by a
    background thread: decoding a PNG releases the GIL, so on a second core the reading costs
    the consumer nothing (17 ms a 640 x 480 frame, as long as tracking it). A frame that cannot
    be read raises its error where that frame is due."""
    from concurrent.futures import ThreadPoolExecutor

    todo = iter(indices)
    pending: collections.deque = collections.deque()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="read-ahead") as pool:
        try:
            for i in itertools.islice(todo, max(ahead, 1)):
                pending.append(pool.submit(rec.__getitem__, i))
            while pending:
                frame = pending.popleft().result()
                for i in itertools.islice(todo, 1):
                    pending.append(pool.submit(rec.__getitem__, i))
                yield frame
        finally:
            for f in pending:
                f.cancel()


def with_next(frames: Iterable[Frame]) -> Iterator[tuple[Frame, Frame | None]]:
    """Each frame of ``frames`` with the one after it (None after the last), for a tracker
    that starts on the next frame while it finishes this one."""
    it = iter(frames)
    cur = next(it, None)
    while cur is not None:
        nxt = next(it, None)
        yield cur, nxt
        cur = nxt


def _file_key(*paths: Path) -> tuple:
    out = []
    for p in paths:
        st = p.stat()
        out += [str(p), st.st_size, st.st_mtime_ns]
    return tuple(out)


class Recording:
    """A lazily read RGBD recording; index it or iterate it for :class:`Frame` objects.

    Inside :func:`frame_cache` decoded frames are shared between readers of the same files.
    """

    path: Path
    camera: PinholeCamera
    kind: str

    def __len__(self) -> int:
        raise NotImplementedError

    def __getitem__(self, i: int) -> Frame:
        i = self._check_index(i)
        key, frame = self._kept(i)
        if frame is None:
            frame = self._read(i)
            if key is not None:
                _FRAME_CACHE.put(key, frame)
        return frame

    def color(self, i: int) -> np.ndarray:
        """Frame ``i``'s colour only, (H, W, 3) uint8 RGB: a kept frame's, or its colour file
        read alone where the format has one (else the whole frame)."""
        i = self._check_index(i)
        frame = self._kept(i)[1]
        if frame is not None:
            return frame.color
        cpath = self._color_path(i)
        if cpath is None:
            return self[i].color
        color = read_color(cpath)
        self._check_size(color, cpath)
        return color

    def _read(self, i: int) -> Frame:
        """Frame ``i`` (a valid index) read from the files."""
        raise NotImplementedError

    def _cache_key(self, i: int) -> tuple | None:
        """What frame ``i``'s content depends on (None: not kept)."""
        return None

    def _color_path(self, i: int) -> Path | None:
        """Frame ``i``'s colour file, where it has one of its own."""
        return None

    def _kept(self, i: int) -> tuple[tuple | None, Frame | None]:
        """(frame ``i``'s key in the open :func:`frame_cache`, or None; its kept frame, or
        None)."""
        if _FRAME_CACHE is None:
            return None, None
        key = self._cache_key(i)
        return key, None if key is None else _FRAME_CACHE.get(key)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def files(self) -> list[Path]:
        """Every file the frames are read from (the content signature covers them)."""
        return [self.path]

    def _check_index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range: {self.path} has {n} frames")
        return i % n

    def _check_frame(self, color: np.ndarray, depth: np.ndarray, cpath: Path, dpath: Path) -> None:
        if color.shape[:2] != depth.shape:
            raise RecordingError(
                f"colour {cpath} is {color.shape[1]}x{color.shape[0]} but depth {dpath} is "
                f"{depth.shape[1]}x{depth.shape[0]}: depth must be registered to colour at the "
                "same size"
            )
        self._check_size(color, cpath)

    def _check_size(self, color: np.ndarray, cpath: Path) -> None:
        if color.shape[:2] != self.camera.shape:
            raise RecordingError(
                f"{cpath} is {color.shape[1]}x{color.shape[0]} but the intrinsics say "
                f"{self.camera.width}x{self.camera.height}"
            )


class FolderRecording(Recording):
    """The project's folder format (module docstring)."""

    kind = "folder"

    def __init__(self, path: str | Path, cfg: RecordingConfig | None = None):
        self.path = Path(path)
        self.cfg = cfg or RecordingConfig()
        cdir, ddir = self.path / "color", self.path / "depth"
        for d in (cdir, ddir):
            if not d.is_dir():
                raise RecordingError(
                    f"{d} is missing: a recording folder holds color/ and depth/ "
                    "with one image per frame (000000.png, ...)"
                )
        colors = {p.stem: p for p in sorted(cdir.iterdir()) if p.suffix.lower() in _COLOR_EXT}
        depths = {p.stem: p for p in sorted(ddir.iterdir()) if p.suffix.lower() == ".png"}
        if not colors:
            raise RecordingError(f"{cdir} holds no .png or .jpg images")
        if not depths:
            raise RecordingError(f"{ddir} holds no .png depth images")
        only_c, only_d = sorted(set(colors) - set(depths)), sorted(set(depths) - set(colors))
        if only_c or only_d:
            raise RecordingError(
                f"{self.path}: colour and depth frames do not pair up by name: colour only "
                f"{only_c[:5]}{'...' if len(only_c) > 5 else ''}, depth only {only_d[:5]}"
                f"{'...' if len(only_d) > 5 else ''}"
            )
        self.stems = sorted(colors, key=frame_order_key)
        self.gaps = numbering_gaps(self.stems)
        if self.gaps:
            log.warning(
                "%s: the frame numbers skip values, %s: frames are tracked in numeric order "
                "with the times of timestamps.txt or 30 frames/s",
                cdir,
                gap_text(self.gaps),
            )
        self._color, self._depth = colors, depths
        self.camera = read_intrinsics(self.path / "intrinsics.json")
        self.timestamps = self._read_timestamps()
        self[0]  # check the first frame now, so bad input fails at open

    def files(self) -> list[Path]:
        extra = [self.path / "intrinsics.json", self.path / "timestamps.txt"]
        frames = [self._color[s] for s in self.stems] + [self._depth[s] for s in self.stems]
        return frames + [p for p in extra if p.is_file()]

    def _read_timestamps(self) -> np.ndarray:
        p = self.path / "timestamps.txt"
        if not p.is_file():
            return np.arange(len(self.stems), dtype=np.float64) / 30.0
        try:
            vals = [
                float(ln.split()[0])
                for ln in p.read_text().splitlines()
                if ln.strip() and not ln.startswith("#")
            ]
        except ValueError as exc:
            raise RecordingError(
                f"{p}: every line must start with a time in seconds ({exc})"
            ) from exc
        if len(vals) != len(self.stems):
            raise RecordingError(
                f"{p} has {len(vals)} times but the recording has {len(self.stems)} frames"
            )
        return check_timestamps(np.asarray(vals, np.float64), p)

    def __len__(self) -> int:
        return len(self.stems)

    def _read(self, i: int) -> Frame:
        s = self.stems[i]
        color = read_color(self._color[s])
        depth = read_depth(self._depth[s], self.cfg.depth_scale)
        self._check_frame(color, depth, self._color[s], self._depth[s])
        return Frame(i, float(self.timestamps[i]), color, depth, self.camera, self._color[s].name)

    def _cache_key(self, i: int) -> tuple:
        s = self.stems[i]
        return ("folder", self.cfg.depth_scale, *_file_key(self._color[s], self._depth[s]))

    def _color_path(self, i: int) -> Path:
        return self._color[self.stems[i]]


def frame_order_key(stem: str) -> tuple:
    """Sort key of a frame file's stem: digit runs compare as numbers (``2`` before ``10``),
    the rest as text."""
    parts = re.split(r"(\d+)", stem)
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts if p)


def numbering_gaps(stems: list[str]) -> list[int]:
    """The numbers missing between the first and the last frame when every stem is a number
    (``000000, 000002`` -> ``[1]``); empty otherwise."""
    if not stems or not all(s.isdigit() for s in stems):
        return []
    nums = sorted(int(s) for s in stems)
    have = set(nums)
    if nums[-1] - nums[0] + 1 - len(have) > 10_000:
        return [n for n in range(nums[0], nums[0] + 10_000) if n not in have]
    return [n for n in range(nums[0], nums[-1] + 1) if n not in have]


def gap_text(gaps: list[int]) -> str:
    """Missing frame numbers in words: ``"6 missing (3, 4, 6, 7, 8 and 1 more)"``."""
    more = f" and {len(gaps) - 5} more" if len(gaps) > 5 else ""
    return f"{len(gaps)} missing ({', '.join(str(g) for g in gaps[:5])}{more})"


def check_timestamps(t: np.ndarray, source: Path | str) -> np.ndarray:
    """Frame times must be finite and increase from frame to frame; else a
    :class:`RecordingError` naming the first bad frame."""
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RecordingError(
            f"{source}: the time of frame {bad[0]} is {t[bad[0]]}: every frame needs a finite "
            "time in seconds"
        )
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeats" if step[bad[0]] == 0 else "goes back from"
        raise RecordingError(
            f"{source}: the time of frame {i} ({t[i]:.6f} s) {what} the one before it "
            f"({t[i - 1]:.6f} s): times must increase from frame to frame"
        )
    return t


def _read_tum_list(path: Path) -> list[tuple[float, str]]:
    if not path.is_file():
        raise RecordingError(f"{path} is missing: a TUM RGB-D sequence has rgb.txt and depth.txt")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (ValueError, IndexError) as exc:
            raise RecordingError(
                f"{path}:{n}: expected 'timestamp filename', got {line!r}"
            ) from exc
    if not out:
        raise RecordingError(f"{path} lists no frames")
    return out


def associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of timestamps with |t_a[i] - t_b[j]| <= max_dt, closest first
    (as TUM's associate.py), returned in order of i."""
    t_a, t_b = np.asarray(t_a), np.asarray(t_b)
    j_near = np.searchsorted(t_b, t_a)
    cands = []
    for i, j in enumerate(j_near):
        for jj in (j - 1, j):
            if 0 <= jj < len(t_b):
                dt = abs(t_a[i] - t_b[jj])
                if dt <= max_dt:
                    cands.append((dt, i, int(jj)))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


class TumRecording(Recording):
    """A TUM RGB-D sequence folder."""

    kind = "tum"

    def __init__(self, path: str | Path, cfg: RecordingConfig | None = None):
        self.path = Path(path)
        self.cfg = cfg or RecordingConfig()
        rgb = _read_tum_list(self.path / "rgb.txt")
        dep = _read_tum_list(self.path / "depth.txt")
        rgb.sort()
        dep.sort()
        pairs = associate(
            np.array([t for t, _ in rgb]), np.array([t for t, _ in dep]), self.cfg.tum_max_dt_s
        )
        if not pairs:
            raise RecordingError(
                f"{self.path}: no colour and depth timestamps lie within "
                f"{self.cfg.tum_max_dt_s} s of each other (colour "
                f"{rgb[0][0]:.3f}..{rgb[-1][0]:.3f}, depth {dep[0][0]:.3f}..{dep[-1][0]:.3f}); "
                "raise recording.tum_max_dt_s if the clocks are offset"
            )
        if len(pairs) < min(len(rgb), len(dep)):
            log.warning(
                "%s: %d of %d colour frames associate with a depth frame",
                self.path,
                len(pairs),
                len(rgb),
            )
        self.pairs = [(rgb[i][0], self.path / rgb[i][1], self.path / dep[j][1]) for i, j in pairs]
        self.timestamps = check_timestamps(
            np.array([t for t, _, _ in self.pairs], np.float64), self.path / "rgb.txt"
        )
        intr = self.path / "intrinsics.json"
        if intr.is_file():
            self.camera = read_intrinsics(intr)
        else:
            self.camera = TUM_DEFAULT_CAMERA
            log.warning(
                "%s has no intrinsics.json: using TUM's default fx=fy=525, cx=319.5, "
                "cy=239.5 (640x480)",
                self.path,
            )
        self[0]

    def files(self) -> list[Path]:
        extra = [self.path / n for n in ("rgb.txt", "depth.txt", "intrinsics.json")]
        return [p for _, c, d in self.pairs for p in (c, d)] + [p for p in extra if p.is_file()]

    def __len__(self) -> int:
        return len(self.pairs)

    def _read(self, i: int) -> Frame:
        t, cp, dp = self.pairs[i]
        color = read_color(cp)
        depth = read_depth(dp, self.cfg.tum_depth_scale)
        self._check_frame(color, depth, cp, dp)
        return Frame(i, float(t), color, depth, self.camera, cp.name)

    def _cache_key(self, i: int) -> tuple:
        _, cp, dp = self.pairs[i]
        return ("tum", self.cfg.tum_depth_scale, *_file_key(cp, dp))

    def _color_path(self, i: int) -> Path:
        return self.pairs[i][1]


class BagRecording(Recording):
    """A RealSense ``.bag`` read with Open3D's ``t.io.RSBagReader``, depth aligned to colour.

    Opening reads the bag through once for its frame count and its timestamps (the frames are
    decoded and dropped); frames are then read in order from an open reader, and a jump seeks
    to the frame's timestamp. Open3D's timestamp of a frame is the playback position at which
    its reader thread took it (``RSBagReader::GetTimestamp``), not the frame's own time, and
    librealsense plays a bag back in real time: the first frame's position is 0 on an idle
    machine and was 0.17 s on a loaded one. So the frames' times (``timestamps``) are given from
    the first frame's; the seeks use the positions themselves.
    """

    kind = "realsense-bag"

    def __init__(self, path: str | Path, cfg: RecordingConfig | None = None):
        import open3d as o3d

        self.path = Path(path)
        self.cfg = cfg or RecordingConfig()
        if not hasattr(o3d.t.io, "RSBagReader"):
            raise RecordingError(f"{path}: this Open3D build has no RealSense bag reader")
        self._o3d = o3d
        self._reader = None
        reader = self._open()
        meta = reader.metadata
        intr = meta.intrinsics
        K = np.asarray(intr.intrinsic_matrix)
        self.camera = PinholeCamera(
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]),
            float(K[1, 2]),
            int(intr.width),
            int(intr.height),
        )
        self.depth_scale = float(meta.depth_scale)
        if not np.isfinite(self.depth_scale) or self.depth_scale <= 0:
            raise RecordingError(f"{path}: the bag gives a depth scale of {self.depth_scale}")
        self.fps = float(meta.fps)
        stamps = self._scan(reader)
        if not stamps:
            # The SDK's playback can report the end before its first frame (a good bag read so
            # once in four test runs, never in 40 reads in a row): a fresh reader tries again.
            stamps = self._scan(self._open())
        if not stamps:
            raise RecordingError(f"{path}: the bag holds no colour and depth frame")
        self._stamps_us = stamps
        us = np.asarray(stamps, np.float64)
        self.timestamps = check_timestamps((us - us[0]) / 1e6, self.path)
        self._next = 0

    _holders: dict = {}  # bag path -> the recording whose reader has it open (one at a time)

    @staticmethod
    def _scan(reader) -> list[int]:
        """Every frame's timestamp (microseconds) read through ``reader``, which it closes."""
        stamps = []
        try:
            while not reader.is_eof():
                frame = reader.next_frame()
                if frame.color.rows == 0 or frame.depth.rows == 0:
                    break
                stamps.append(int(reader.get_timestamp()))
        finally:
            reader.close()
        return stamps

    def _open(self):
        key = str(self.path.resolve())
        other = BagRecording._holders.get(key)
        holder = other() if other is not None else None
        if holder is not None and holder is not self:
            holder.close()  # the SDK's playback opens a file once: the other reader lets go
        reader = self._o3d.t.io.RSBagReader()
        if not reader.open(str(self.path)):
            raise RecordingError(f"{self.path}: Open3D could not open it as a RealSense bag")
        BagRecording._holders[key] = weakref.ref(self)
        return reader

    def _jump_to(self, i: int):
        """Frame ``i`` read from a fresh reader (kept open for the frames after it): seeked to
        by its timestamp, or, where the seek fails or lands on another frame, read up to."""
        self.close()
        self._reader = self._open()
        if i > 0 and self._reader.seek_timestamp(self._stamps_us[i]):
            rgbd = self._reader.next_frame()
            if int(self._reader.get_timestamp()) == self._stamps_us[i]:
                return rgbd
            self.close()
            self._reader = self._open()
        for _ in range(i):
            self._reader.next_frame()
        return self._reader.next_frame()

    def close(self) -> None:
        """Let go of the bag (reading a frame again opens it again)."""
        if getattr(self, "_reader", None) is not None:
            self._reader.close()
            self._reader = None

    def __len__(self) -> int:
        return len(self._stamps_us)

    def _cache_key(self, i: int) -> tuple:
        return ("bag", *_file_key(self.path), i)

    def _read(self, i: int) -> Frame:
        if self._reader is None or i != self._next:
            rgbd = self._jump_to(i)
        else:
            rgbd = self._reader.next_frame()
        self._next = i + 1
        color = np.ascontiguousarray(rgbd.color.as_tensor().numpy(), np.uint8)
        depth = rgbd.depth.as_tensor().numpy()
        if color.size == 0 or depth.size == 0:
            raise RecordingError(f"{self.path}: frame {i} could not be read back from the bag")
        depth = depth.reshape(depth.shape[0], depth.shape[1]).astype(np.float32)
        if color.ndim == 2:
            color = np.repeat(color[..., None], 3, axis=2)
        color = color[..., :3]
        self._check_frame(color, depth, self.path, self.path)
        frame = Frame(
            i,
            float(self.timestamps[i]),
            color,
            depth / np.float32(self.depth_scale),
            self.camera,
            f"{self.path.name}#{i}",
        )
        if self._next == len(self):
            self.close()  # the last frame: nothing more to read in order
        return frame

    def __del__(self):
        self.close()


def content_signature(rec: Recording) -> str:
    """A cheap fingerprint of a recording's content: the name, size and modification time
    (ns) of every file its frames come from (:meth:`Recording.files`). Replacing, adding or
    removing a frame, or rewriting one, changes it; so does only touching a file."""
    h = hashlib.sha1()
    for p in rec.files():
        st = p.stat()
        h.update(f"{p.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def open_recording(path: str | Path, cfg: RecordingConfig | None = None) -> Recording:
    """Open a recording, recognising its format: ``.bag`` file, TUM folder, or project folder."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p} does not exist")
    if p.is_file():
        if p.suffix.lower() == ".bag":
            return BagRecording(p, cfg)
        raise RecordingError(
            f"{p} is a file; a recording is a folder (color/, depth/, "
            "intrinsics.json), a TUM RGB-D folder, or a RealSense .bag"
        )
    if (p / "rgb.txt").exists() or (p / "depth.txt").exists():
        return TumRecording(p, cfg)
    if not any(p.iterdir()):
        raise RecordingError(f"{p} is an empty folder")
    return FolderRecording(p, cfg)


# --------------------------------------------------------------------------------------------
# Writing and ground truth


class RecordingWriter:
    """Writes the project's folder format, one frame at a time, each file atomically."""

    def __init__(self, path: str | Path, camera: PinholeCamera, depth_scale: float = 1000.0):
        self.path = Path(path)
        self.depth_scale = depth_scale
        (self.path / "color").mkdir(parents=True, exist_ok=True)
        (self.path / "depth").mkdir(parents=True, exist_ok=True)
        write_intrinsics(self.path / "intrinsics.json", camera)

    def frame_exists(self, index: int) -> bool:
        return (self.path / "color" / f"{index:06d}.png").is_file() and (
            self.path / "depth" / f"{index:06d}.png"
        ).is_file()

    def write(self, index: int, color_rgb: np.ndarray, depth_m: np.ndarray) -> None:
        write_png_atomic(
            self.path / "depth" / f"{index:06d}.png", depth_to_png(depth_m, self.depth_scale)
        )
        write_png_atomic(
            self.path / "color" / f"{index:06d}.png", cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR)
        )

    def write_timestamps(self, times_s: np.ndarray) -> None:
        atomic.write_text(self.path / "timestamps.txt", "".join(f"{t:.6f}\n" for t in times_s))


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of a synthetic recording.

    Attributes:
        folder: the recording's ``gt/`` folder.
        meta: contents of ``meta.json`` (seed, model, config, ...).
        expression_names: names of the weights in ``e``.
        identity: (N_id,) float32 identity weights of the subject.
        R: (N, 3, 3); T: (N, 3) metres; e: (N, N_e) head pose and expression per frame.
        landmarks_2d: (N, 68, 2) pixels; landmark_visible: (N, 68) bool;
        landmark_vertex: (N, 68) int64 model vertices of the landmarks.
    """

    folder: Path
    meta: dict
    expression_names: tuple[str, ...]
    identity: np.ndarray
    R: np.ndarray
    T: np.ndarray
    e: np.ndarray
    landmarks_2d: np.ndarray
    landmark_visible: np.ndarray
    landmark_vertex: np.ndarray

    def __len__(self) -> int:
        return len(self.R)

    def depth_true(self, i: int) -> np.ndarray:
        """(H, W) float32 noiseless depth of frame i, metres."""
        return read_depth(self.folder / "depth" / f"{i:06d}.png", GT_DEPTH_SCALE)

    def mask(self, i: int) -> np.ndarray:
        """(H, W) uint8 label image of frame i (1 face, 2 head, 0 background)."""
        p = self.folder / "mask" / f"{i:06d}.png"
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if m is None:
            raise RecordingError(f"{p}: cannot be read")
        return m


def read_gt_lines(path: Path) -> dict[int, dict]:
    """Frame records of ``frames.jsonl`` by index; a torn last line (interrupted write) is
    ignored."""
    out: dict[int, dict] = {}
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        out[int(rec["index"])] = rec
    return out


def load_ground_truth(recording_path: str | Path) -> GroundTruth | None:
    """The ground truth under ``RECORDING/gt``, or None when there is none."""
    gt = Path(recording_path) / "gt"
    if not (gt / "meta.json").is_file():
        return None
    meta = json.loads((gt / "meta.json").read_text())
    recs = read_gt_lines(gt / "frames.jsonl")
    n = int(meta["frames"])
    missing = [i for i in range(n) if i not in recs]
    if missing:
        raise RecordingError(
            f"{gt / 'frames.jsonl'} lacks frames {missing[:5]}...: the "
            "recording was not finished; run the same synth command again"
        )
    rows = [recs[i] for i in range(n)]
    return GroundTruth(
        folder=gt,
        meta=meta,
        expression_names=tuple(meta["expression_names"]),
        identity=np.asarray(meta["identity"], np.float32),
        R=np.asarray([r["R"] for r in rows], np.float64),
        T=np.asarray([r["T"] for r in rows], np.float64),
        e=np.asarray([r["e"] for r in rows], np.float32),
        landmarks_2d=np.asarray([r["landmarks_2d"] for r in rows], np.float64),
        landmark_visible=np.asarray([r["visible"] for r in rows], bool),
        landmark_vertex=np.asarray([r["vertex"] for r in rows], np.int64),
    )
