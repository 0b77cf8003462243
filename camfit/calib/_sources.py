"""Camera sources of an N-camera calibration (``--camera NAME=SOURCE``): each camera's images (a glob or a folder,
in natural order) or video file (frames decoded by ``cv2.VideoCapture``, never written to disk), the target
detected in each, and the views paired across cameras (``detect_sources``).

Pairing: by frame index (videos, or ``pair="index"``: the k-th frame or image of every camera is view k, named
``f"{k:06d}"``), or by file name (images, ``pair="name"``: the stem less the camera's own prefix and suffix, so
``left01.jpg`` and ``right01.jpg`` are view ``01``, and ``cam0/000123.png`` and ``cam1/000123.png`` view
``000123``). ``every=K`` takes frames (or images, in natural order) 0, K, 2K, …, each keeping its index.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re
from typing import NamedTuple

from ._calibrate import find_images
from ._id_corners import IdCorners, id_corners_from_detections
from ._targets import TargetDetection, check_view_ids, detect_targets
from ._views import natural_sorted

PAIRINGS = ("auto", "index", "name")
# The files cv2.imread decodes, by extension; a folder source is its files of these.
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".jpe", ".bmp", ".dib", ".tif", ".tiff", ".webp", ".jp2", ".pbm",
                    ".pgm", ".ppm", ".pnm", ".pxm", ".sr", ".ras", ".exr", ".hdr", ".pic", ".avif")
CAMERA_FORM = "--camera NAME=SOURCE (e.g. --camera cam0=videos/cam0.mp4 or --camera left='data/left*.jpg')"
_NAME = re.compile(r"[A-Za-z0-9_.\-]+")
_GLOB_CHARS = ("*", "?", "[")


def parse_camera_option(text: str) -> tuple[str, str]:
    """(name, source) of one ``--camera NAME=SOURCE`` value; a ValueError naming ``--camera`` and its form."""
    name, eq, source = str(text).partition("=")
    name, source = name.strip(), source.strip()
    if not eq or not name or not source:
        raise ValueError(f"option `--camera {text}` must have the form {CAMERA_FORM}.")
    if not _NAME.fullmatch(name):
        raise ValueError(f"option `--camera {text}`: the name {name!r} may hold only letters, digits, '_', '.' and "
                         f"'-' (form {CAMERA_FORM}).")
    return name, source


def parse_camera_options(values) -> dict:
    """{name: source} of the repeated ``--camera NAME=SOURCE`` values, in their order; a name given twice is a
    ValueError naming it."""
    out = {}
    for text in values:
        name, source = parse_camera_option(text)
        if name in out:
            raise ValueError(f"option `--camera`: camera {name!r} is given twice ({out[name]!r} and {source!r}); "
                             "each camera needs its own name.")
        out[name] = source
    return out


@dataclasses.dataclass(frozen=True)
class CameraSource:
    """One camera's source: ``kind`` ``"images"`` (``paths``, natural order) or ``"video"`` (``paths`` = (file,))."""

    name: str
    kind: str
    paths: tuple


def camera_source(name: str, source: str) -> CameraSource:
    """The source ``source`` of camera ``name``: a folder (its images), an image glob or file, or a video file. A
    source that is empty or does not exist is a ValueError naming the camera."""
    path = os.path.expanduser(str(source))
    if os.path.isdir(path):
        files = _folder_images(path)
        if not files:
            raise ValueError(f"camera {name!r}: the folder {source!r} holds no image "
                             f"({', '.join(IMAGE_EXTENSIONS[:5])}, …).")
        return CameraSource(name, "images", tuple(files))
    if any(c in path for c in _GLOB_CHARS) or (os.path.isfile(path) and _is_image(path)):
        try:
            return CameraSource(name, "images", tuple(natural_sorted(find_images(path))))
        except ValueError as err:
            raise ValueError(f"camera {name!r}: {err}") from None
    if not os.path.isfile(path):
        raise ValueError(f"camera {name!r}: {source!r} does not exist (a source is an image glob, a folder of "
                         "images or a video file).")
    return CameraSource(name, "video", (path,))


def _folder_images(folder: str) -> list:
    """The images of ``folder`` (by extension), in natural order; empty when it holds none."""
    try:
        files = find_images(os.path.join(glob.escape(folder), "*"))
    except ValueError:   # find_images refuses a pattern that matches nothing: an empty folder
        return []
    return natural_sorted(p for p in files if _is_image(p) and os.path.isfile(p))


def _is_image(path: str) -> bool:
    return os.path.splitext(path)[1].lower() in IMAGE_EXTENSIONS


def _frames(path: str, every: int, camera: str):
    """(index, frame) of each frame of the video ``path``, the frame None where ``index % every`` (grabbed, not
    handed over); a video that does not open is a ValueError naming ``camera`` and the path."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"camera {camera!r}: the video {str(path)!r} does not open (cv2.VideoCapture cannot "
                             "read it).")
        k = 0
        while True:
            ok, frame = (cap.grab(), None) if k % every else cap.read()
            if not ok:
                return
            yield k, frame
            k += 1
    finally:
        cap.release()


def video_frames(path: str, every: int = 1, camera: str = "?"):
    """(index, frame) of every ``every``-th frame of the video ``path`` (0, K, 2K, …), decoded one at a time by
    cv2.VideoCapture; a video that does not open is a ValueError naming ``camera`` and the path."""
    return ((k, f) for k, f in _frames(path, every, camera) if f is not None)


def _video_length(path: str) -> int:
    """The frame count the video's header claims (0 when it says nothing): only the progress's total."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    cap.release()
    return max(n, 0)


def view_names_by_stem(paths) -> dict:
    """{path: view name} of one camera's images: each file's stem less the prefix and suffix that all of this
    camera's stems share, cut back so that no run of digits is split (``left01``, ``left02`` → ``01``, ``02``;
    ``000123`` stays ``000123``). Where that would leave a name empty, the stems are the names."""
    paths = [str(p) for p in paths]
    stems = [os.path.splitext(os.path.basename(p))[0] for p in paths]
    if not stems:
        return {}
    prefix = os.path.commonprefix(stems).rstrip("0123456789")
    rest = [s[len(prefix):] for s in stems]
    suffix = os.path.commonprefix([s[::-1] for s in rest])[::-1].lstrip("0123456789")
    names = [s[:len(s) - len(suffix)] for s in rest]
    return dict(zip(paths, names if all(names) else stems))


def _index_name(k: int) -> str:
    return f"{k:06d}"


def _pairing(sources: dict, pair: str) -> str:
    """``"index"`` or ``"name"``: ``pair`` checked against the sources (videos have no names to pair by)."""
    if pair not in PAIRINGS:
        raise ValueError(f"argument `pair` must be one of {', '.join(PAIRINGS)}, got {pair!r}.")
    videos = [s.name for s in sources.values() if s.kind == "video"]
    if pair == "auto":
        return "index" if videos else "name"
    if pair == "name" and videos:
        raise ValueError(f"argument `pair`: camera {videos[0]!r} is a video, whose frames have no file names; pair "
                         "the views by frame index (pair='index').")
    return pair


def check_frame_counts(counts: dict, allow_unequal: bool = False) -> None:
    """Refuses to pair views by frame index when the cameras' frame counts {camera: n} differ (unless
    ``allow_unequal``): a ValueError naming every camera and its count."""
    if allow_unequal or len(set(counts.values())) <= 1:
        return
    listed = ", ".join(f"{c} {n}" for c, n in counts.items())
    raise ValueError(f"the cameras' frame counts differ ({listed}), so their views cannot be paired by frame index; "
                     "pass allow_unequal=True to pair them by index anyway (frame k of each camera is view k).")


class SourceDetection(NamedTuple):
    """What ``detect_sources`` found: ``corners`` the ``IdCorners`` of every camera (a camera whose source never
    showed the target is there with no views), ``unseen`` those cameras' names, ``frames`` {camera: frames or
    images in its source}, ``problems`` {camera: {image or frame: why it gave no view}}, ``pair`` the pairing
    used (``"index"`` or ``"name"``)."""

    corners: IdCorners
    unseen: list
    frames: dict
    problems: dict
    pair: str


def _detect_video(source: CameraSource, target, every: int, progress) -> tuple[TargetDetection, int]:
    """(the target in every ``every``-th frame, views named by frame index; the video's frame count)."""
    path, cam = source.paths[0], source.name
    total = -(-_video_length(path) // every)
    views, problems, size, n, i = {}, {}, None, 0, 0
    for k, frame in _frames(path, every, cam):
        n = k + 1
        if frame is None:
            continue
        i, size, where = i + 1, size or (frame.shape[1], frame.shape[0]), f"camera {cam!r}, frame {k}"
        try:
            ids, pix = target.detect(frame)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
        if len(ids):
            ids, pix = check_view_ids(ids, pix, target.ids, where)
            views[_index_name(k)] = {"ids": ids.tolist(), "pixels": pix.tolist()}
        else:
            problems[f"frame {k}"] = f"board {target.spec!r} not found"
        if progress:
            progress(i, max(total, i), f"{cam}: frame {k}")
    if size is None:
        raise ValueError(f"camera {cam!r}: the video {path!r} holds no frame.")
    if progress and i < total:   # the header promised more frames than the video holds: close the bar
        progress(i, i, f"{cam}: end")
    return TargetDetection(views, size, problems), n


def _detect_images(source: CameraSource, target, every: int, pair: str, progress) -> TargetDetection:
    """The target in every ``every``-th image, views named by the pairing (index in natural order, or stem)."""
    kept = source.paths[::every]
    names = ({p: _index_name(k * every) for k, p in enumerate(kept)} if pair == "index"
             else view_names_by_stem(kept))
    tick = (lambda i, n, p: progress(i, n, f"{source.name}: {os.path.basename(p)}")) if progress else None
    det = detect_targets(kept, target, tick)
    if det.image_size is None:
        first = next(iter(det.problems.items()))
        raise ValueError(f"camera {source.name!r}: none of its {len(kept)} images can be read ({first[0]!r}: "
                         f"{first[1]}).")
    views = {names[p]: v for p, v in det.views.items()}
    return TargetDetection(views, det.image_size, det.problems)


def detect_sources(cameras: dict, target, *, every: int = 1, pair: str = "auto", allow_unequal: bool = False,
                   progress=None) -> SourceDetection:
    """``target`` (``parse_target``) detected in each camera's source {name: source} (``camera_source``), its views
    paired across cameras (``pair``: ``"auto"``, by index when a camera is a video, else by name; ``"index"``;
    ``"name"``), every ``every``-th frame or image; ``progress(i, n, label)`` ticks once per frame or image of
    each camera. Cameras of different frame counts paired by index are a ValueError naming them and their counts
    (``check_frame_counts``) unless ``allow_unequal``."""
    if not cameras:
        raise ValueError("argument `cameras` must name at least one camera.")
    if not (isinstance(every, int) and not isinstance(every, bool) and every >= 1):
        raise ValueError(f"argument `every` must be a whole number of at least 1, got {every!r}.")
    sources = {str(n): camera_source(str(n), s) for n, s in cameras.items()}
    pairing = _pairing(sources, pair)
    if pairing == "index":
        check_frame_counts({n: len(s.paths) for n, s in sources.items() if s.kind == "images"}, allow_unequal)
    dets, frames = {}, {}
    for name, src in sources.items():
        if src.kind == "video":
            dets[name], frames[name] = _detect_video(src, target, every, progress)
        else:
            dets[name], frames[name] = _detect_images(src, target, every, pairing, progress), len(src.paths)
    if pairing == "index":
        check_frame_counts(frames, allow_unequal)
    corners = id_corners_from_detections(target, dets, view_name=str)
    unseen = [n for n, views in corners.cameras.items() if not views]
    return SourceDetection(corners, unseen, frames, {n: d.problems for n, d in dets.items()}, pairing)
