"""Survey bundles (a folder or a .zip): loading with full validation, and safe zip extraction.

The layout is described in docs/bundle-format.md. Validation collects every problem (file, line,
field) before raising, so a user can fix a bundle in one pass.
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
import stat
import struct
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np

from app.core.boxes import Box, parse_yolo
from app.core.errors import InputError, Problem, ProblemList
from app.core.geometry import SonarGeometry, SonarSpec, read_json
from app.core.optics import CameraModel
from app.core.pairing import Pairing, pair_by_timestamp

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
NATIVE_SONAR_SUFFIXES = (".glf", ".ecd", ".aris", ".oculus", ".bag", ".db3", ".mcap")


@dataclass(frozen=True)
class FrameRecord:
    file: str  # relative to its folder (optical/ or sonar/)
    timestamp_s: float

    @property
    def stem(self) -> str:
        return PurePosixPath(self.file).stem


@dataclass
class Bundle:
    root: Path
    name: str
    classes: list[str]
    camera_model: CameraModel | None  # None for a sonar-only bundle (no camera.json, no optical/)
    sonar: SonarSpec
    optical_frames: list[FrameRecord]
    sonar_frames: list[FrameRecord]
    board: dict[str, Any] | None
    calibration_images: list[str]  # relative to root/calibration
    sonar_shape: tuple[int, int]  # (rows, cols) of the sonar frames
    optical_size: tuple[int, int]  # (width, height)
    warnings: list[str] = field(default_factory=list)
    _tmp: Any = field(default=None, repr=False)  # keeps an extracted .zip alive
    sensor: dict[str, Any] = field(default_factory=dict)  # sensor.json: metadata of native recordings
    # survey.json "class_sizes_m": the size of a class's objects (m), for the classes it names.
    class_sizes_m: dict[str, float] = field(default_factory=dict)

    @property
    def sonar_only(self) -> bool:
        """No camera.json and no optical/ (e.g. converted fan images): sonar frames and truth only."""
        return self.camera_model is None

    @property
    def camera(self) -> CameraModel:
        if self.camera_model is None:
            raise InputError(
                "the bundle is sonar-only (no camera.json, no optical/); this step needs the camera",
                file="camera.json",
            )
        return self.camera_model

    def geometry(self) -> SonarGeometry:
        return self.sonar.geometry(self.sonar_shape[0])

    def sonar_path(self, rec: FrameRecord) -> Path:
        return self.root / "sonar" / rec.file

    def optical_path(self, rec: FrameRecord) -> Path:
        return self.root / "optical" / rec.file

    def read_sonar(self, rec: FrameRecord) -> np.ndarray:
        """The polar frame as uint8 (rows, cols), checked against sonar.json."""
        image = _imread(self.sonar_path(rec), f"sonar/{rec.file}")
        if image.ndim == 3:
            # Greyscale saved as RGB(A) by some tools: same information, one channel.
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if image.dtype != np.uint8:
            raise InputError(
                f"pixels are {image.dtype}, not 8-bit; convert the frame to 8-bit greyscale",
                file=f"sonar/{rec.file}",
            )
        if image.shape != self.sonar_shape:
            raise InputError(
                f"image is {image.shape[1]}x{image.shape[0]} (beams x ranges), but the survey's "
                f"frames are {self.sonar_shape[1]}x{self.sonar_shape[0]}",
                file=f"sonar/{rec.file}",
            )
        return image

    def read_optical(self, rec: FrameRecord) -> np.ndarray:
        """The raw optical frame as BGR uint8."""
        image = _imread(self.optical_path(rec), f"optical/{rec.file}")
        if image.dtype != np.uint8:
            image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        return image

    def _labels(self, folder: str, rec: FrameRecord, width: int, height: int) -> list[Box] | None:
        path = self.root / folder / f"{rec.stem}.txt"
        if not path.is_file():
            return None
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise InputError("label file is not UTF-8 text", file=f"{folder}/{path.name}") from None
        return parse_yolo(text, width, height, self.classes, file=f"{folder}/{path.name}")

    def optical_boxes(self, rec: FrameRecord) -> list[Box] | None:
        return self._labels("labels/optical", rec, self.optical_size[0], self.optical_size[1])

    def manual_sonar_boxes(self, rec: FrameRecord) -> list[Box] | None:
        return self._labels("labels/sonar", rec, self.sonar_shape[1], self.sonar_shape[0])

    def truth_sonar_boxes(self, rec: FrameRecord) -> list[Box] | None:
        return self._labels("truth/sonar", rec, self.sonar_shape[1], self.sonar_shape[0])

    def truth_optical_boxes(self, rec: FrameRecord) -> list[Box] | None:
        return self._labels("truth/optical", rec, self.optical_size[0], self.optical_size[1])


def _imread(path: Path, name: str) -> np.ndarray:
    if not path.is_file():
        raise InputError("image file not found", file=name)
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError("cannot decode the image (truncated or not an image)", file=name)
    return image


@dataclass(frozen=True)
class ImageHeader:
    width: int
    height: int
    channels: int
    bit_depth: int


def image_header(path: Path) -> ImageHeader:
    """Size, channels and bit depth, from the PNG header alone when possible (fast), else by decoding."""
    with path.open("rb") as handle:
        head = handle.read(33)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 29:
        width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
        channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour, 0)
        return ImageHeader(width, height, channels, depth)
    image = _imread(path, path.name)
    depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(image.dtype, 32)
    return ImageHeader(image.shape[1], image.shape[0], 1 if image.ndim == 2 else image.shape[2], depth)


def _read_frames_csv(
    path: Path, rel: str, folder: Path, problems: ProblemList, check_files: bool
) -> list[FrameRecord]:
    if not path.is_file():
        problems.add("missing; list the frames as CSV with columns 'file,timestamp'", file=rel)
        return []
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        problems.add("not UTF-8 text", file=rel)
        return []
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None or [h.strip().lower() for h in header[:2]] != ["file", "timestamp"]:
        problems.add(
            f"the first line must be the header 'file,timestamp', got {','.join(header or [])!r}",
            file=rel,
            line=1,
        )
        return []
    records: list[FrameRecord] = []
    seen: set[str] = set()
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < 2:
            problems.add("expected 'file,timestamp'", file=rel, line=line_no)
            continue
        name, stamp = row[0].strip(), row[1].strip()
        try:
            timestamp = float(stamp)
        except ValueError:
            problems.add(
                f"timestamp {stamp!r} is not a number (seconds)", file=rel, line=line_no, field="timestamp"
            )
            continue
        if not math.isfinite(timestamp):
            problems.add(f"timestamp {stamp!r} is not finite", file=rel, line=line_no, field="timestamp")
            continue
        pure = PurePosixPath(name)
        if not name or pure.is_absolute() or ".." in pure.parts or "\\" in name:
            problems.add(
                f"file {name!r} must be a relative path inside the folder",
                file=rel,
                line=line_no,
                field="file",
            )
            continue
        if name in seen:
            problems.add(f"file {name!r} is listed twice", file=rel, line=line_no, field="file")
            continue
        seen.add(name)
        if check_files and not (folder / name).is_file():
            problems.add(f"lists {name!r}, which is not in the folder", file=rel, line=line_no, field="file")
            continue
        records.append(FrameRecord(name, timestamp))
    if not records and not problems:
        problems.add("lists no frames", file=rel)
    return records


def _find_root(path: Path) -> Path:
    """The folder holding survey.json: the path itself or its single subfolder (a zipped folder)."""
    if (path / "survey.json").is_file():
        return path
    subdirs = [p for p in path.iterdir() if p.is_dir() and not p.name.startswith((".", "__MACOSX"))]
    if len(subdirs) == 1 and (subdirs[0] / "survey.json").is_file():
        return subdirs[0]
    return path


def load_bundle(path: Path, *, check_images: bool = True, max_zip_bytes: int = 64 * 2**30) -> Bundle:
    """Load and validate a survey bundle; raises InputError listing every problem found."""
    path = Path(path)
    tmp = None
    if path.is_file() and path.suffix.lower() == ".zip":
        tmp = tempfile.TemporaryDirectory(prefix="knots-bundle-")
        target = Path(tmp.name) / "bundle"
        safe_extract_zip(path, target, max_total_bytes=max_zip_bytes)
        root = _find_root(target)
    elif path.is_dir():
        root = _find_root(path)
    else:
        raise InputError("not found: give a bundle folder or a .zip", file=str(path))
    # Native sonar logs and optical video become frames first; a user's own folder is never
    # written: it is expanded in a staging copy (an extracted .zip is already ours).
    from app.core.formats.convert import expand_native_sources, has_native_sources, stage_native_bundle

    if has_native_sources(root):
        if tmp is not None:
            expand_native_sources(root)
        else:
            tmp, root = stage_native_bundle(root)

    problems = ProblemList()
    survey: dict[str, Any] = {}
    name, classes = root.name, []
    class_sizes_m: dict[str, float] = {}
    if not (root / "survey.json").is_file():
        problems.add('missing (needs {"name": .., "classes": [..]})', file="survey.json")
    else:
        try:
            survey = read_json(root / "survey.json")
        except InputError as exc:
            problems.problems.extend(exc.problems)
        if survey and not isinstance(survey, dict):
            problems.add("expected a JSON object", file="survey.json")
            survey = {}
        if isinstance(survey, dict) and survey:
            name = str(survey.get("name") or root.name)
            raw_classes = survey.get("classes")
            if (
                not isinstance(raw_classes, list)
                or not raw_classes
                or not all(isinstance(c, str) and c.strip() for c in raw_classes)
            ):
                problems.add(
                    "'classes' must be a non-empty list of class names", file="survey.json", field="classes"
                )
            elif len(set(raw_classes)) != len(raw_classes):
                problems.add("'classes' lists a name twice", file="survey.json", field="classes")
            else:
                classes = list(raw_classes)
            class_sizes_m = _class_sizes(survey.get("class_sizes_m"), classes, problems)

    camera: CameraModel | None = None
    sonar: SonarSpec | None = None
    # A sonar-only bundle (converted fan images, for example) has neither camera.json nor optical/.
    sonar_only = not (root / "camera.json").exists() and not (root / "optical").exists()
    try:
        if not sonar_only and not (root / "camera.json").is_file():
            raise InputError("missing", file="camera.json")
        if not sonar_only:
            camera = CameraModel.from_json(read_json(root / "camera.json"), file="camera.json")
    except InputError as exc:
        problems.problems.extend(exc.problems)
    try:
        if not (root / "sonar.json").is_file():
            raise InputError("missing", file="sonar.json")
        sonar = SonarSpec.from_json(read_json(root / "sonar.json"), file="sonar.json")
    except InputError as exc:
        problems.problems.extend(exc.problems)

    optical_frames = (
        []
        if sonar_only
        else _read_frames_csv(
            root / "optical" / "frames.csv", "optical/frames.csv", root / "optical", problems, True
        )
    )
    sonar_csv = root / "sonar" / "frames.csv"
    if not sonar_csv.is_file() and (root / "sonar").is_dir():
        native = sorted(
            p.name for p in (root / "sonar").iterdir() if p.suffix.lower() in NATIVE_SONAR_SUFFIXES
        )
        if native:
            problems.add(
                f"holds a native sonar log ({', '.join(native)}); convert it to frames with "
                "`knots convert` or ingest it through the server",
                file="sonar/frames.csv",
            )
            raise InputError(problems.problems)
    sonar_frames = _read_frames_csv(sonar_csv, "sonar/frames.csv", root / "sonar", problems, True)

    sonar_shape = (sonar.n_ranges or 0, sonar.n_beams) if sonar else (0, 0)
    optical_size = (camera.width, camera.height) if camera else (0, 0)
    if sonar is not None and sonar_frames:
        first = sonar_frames[0]
        try:
            head = image_header(root / "sonar" / first.file)
            sonar_shape = (head.height, head.width)
            if sonar.n_ranges is not None and head.height != sonar.n_ranges:
                problems.add(
                    f"image has {head.height} range rows, but sonar.json declares n_ranges {sonar.n_ranges}",
                    file=f"sonar/{first.file}",
                )
        except InputError as exc:
            problems.problems.extend(exc.problems)
    if check_images:
        if sonar is not None:
            for rec in sonar_frames:
                _check_image(root, "sonar", rec, sonar_shape, sonar.n_beams, problems, grey=True)
        if camera is not None:
            for rec in optical_frames:
                _check_image(
                    root, "optical", rec, (camera.height, camera.width), camera.width, problems, grey=False
                )

    warnings: list[str] = []
    if classes:
        # Normalised labels parse without the image size; each folder is checked on its own.
        sonar_wh = (sonar_shape[1], sonar_shape[0]) if sonar is not None else (1, 1)
        stems = {
            "labels/optical": ({r.stem for r in optical_frames}, optical_size if camera else (1, 1)),
            "labels/sonar": ({r.stem for r in sonar_frames}, sonar_wh),
            "truth/sonar": ({r.stem for r in sonar_frames}, sonar_wh),
        }
        for folder, (known, (width, height)) in stems.items():
            label_dir = root / folder
            if not label_dir.is_dir():
                continue
            for label_path in sorted(label_dir.glob("*.txt")):
                rel = f"{folder}/{label_path.name}"
                if label_path.stem not in known:
                    warnings.append(f"{rel}: no frame named {label_path.stem!r}; ignored")
                    continue
                try:
                    parse_yolo(
                        label_path.read_text(encoding="utf-8"),
                        max(width, 1),
                        max(height, 1),
                        classes,
                        file=rel,
                    )
                except UnicodeDecodeError:
                    problems.add("label file is not UTF-8 text", file=rel)
                except InputError as exc:
                    problems.problems.extend(exc.problems)

    board: dict[str, Any] | None = None
    calibration_images: list[str] = []
    calib_dir = root / "calibration"
    if calib_dir.is_dir():
        calibration_images = sorted(p.name for p in calib_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if (calib_dir / "board.json").is_file():
            try:
                board = parse_board(read_json(calib_dir / "board.json"), file="calibration/board.json")
            except InputError as exc:
                problems.problems.extend(exc.problems)
        elif calibration_images:
            problems.add(
                'calibration images need calibration/board.json ({"cols", "rows", "square_m"})',
                file="calibration/board.json",
            )

    sensor: dict[str, Any] = {}
    if (root / "sensor.json").is_file():
        try:
            loaded = read_json(root / "sensor.json")
            if isinstance(loaded, dict):
                sensor = loaded
            else:
                problems.add("expected a JSON object", file="sensor.json")
        except InputError as exc:
            problems.problems.extend(exc.problems)

    problems.raise_if_any()
    assert (camera is not None or sonar_only) and sonar is not None
    return Bundle(
        root,
        name,
        classes,
        camera,
        sonar,
        optical_frames,
        sonar_frames,
        board,
        calibration_images,
        sonar_shape,
        optical_size,
        warnings,
        tmp,
        sensor,
        class_sizes_m,
    )


def _class_sizes(raw: Any, classes: list[str], problems: ProblemList) -> dict[str, float]:
    """survey.json's optional ``class_sizes_m``: {class name: size in metres > 0} for classes it lists."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        problems.add(
            'must be an object like {"person": 1.7}, class name to size in metres',
            file="survey.json",
            field="class_sizes_m",
        )
        return {}
    sizes: dict[str, float] = {}
    for name, value in raw.items():
        if classes and name not in classes:
            problems.add(
                f"names {name!r}, which is not one of the survey's classes {classes}",
                file="survey.json",
                field="class_sizes_m",
            )
        elif isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
            problems.add(
                f"size of {name!r} must be a positive number of metres, got {value!r}",
                file="survey.json",
                field="class_sizes_m",
            )
        else:
            sizes[name] = float(value)
    return sizes


def _check_image(
    root: Path,
    folder: str,
    rec: FrameRecord,
    shape: tuple[int, int],
    width: int,
    problems: ProblemList,
    *,
    grey: bool,
) -> None:
    rel = f"{folder}/{rec.file}"
    try:
        head = image_header(root / folder / rec.file)
    except (InputError, OSError):
        problems.add("cannot read or decode the image", file=rel)
        return
    if head.bit_depth != 8:
        problems.add(f"{head.bit_depth}-bit pixels; frames must be 8-bit", file=rel)
    if grey and head.width != width:
        problems.add(f"image is {head.width} beams wide, but sonar.json declares {width} beams", file=rel)
    elif (head.height, head.width) != shape:
        problems.add(
            f"image is {head.width}x{head.height}, expected {shape[1]}x{shape[0]}"
            + (" (rows must match the survey's first frame)" if grey else " (camera.json width/height)"),
            file=rel,
        )


def parse_board(data: Any, *, file: str = "board.json") -> dict[str, Any]:
    """Checkerboard description: inner corners ``cols`` x ``rows`` and ``square_m``."""
    if not isinstance(data, dict):
        raise InputError("expected a JSON object", file=file)
    problems = ProblemList()
    for key in ("cols", "rows"):
        value = data.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 2:
            problems.add(
                f"'{key}' must be an integer >= 2 (inner corners), got {value!r}", file=file, field=key
            )
    square = data.get("square_m")
    if (
        isinstance(square, bool)
        or not isinstance(square, int | float)
        or not math.isfinite(square)
        or square <= 0
    ):
        problems.add(
            f"'square_m' must be a positive number of metres, got {square!r}", file=file, field="square_m"
        )
    problems.raise_if_any()
    return {"cols": int(data["cols"]), "rows": int(data["rows"]), "square_m": float(data["square_m"])}


def safe_extract_zip(zip_path: Path, dest: Path, *, max_total_bytes: int, max_files: int = 200_000) -> None:
    """Extract a zip, refusing absolute paths, '..', links and zip bombs; leaves nothing behind on failure."""
    zip_path, dest = Path(zip_path), Path(dest)
    name = zip_path.name
    if dest.exists() and any(dest.iterdir()):
        raise InputError(f"destination {dest} is not empty", file=name)
    try:
        archive = zipfile.ZipFile(zip_path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputError(f"not a readable zip archive ({exc})", file=name) from None
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".extract-", dir=dest.parent))
    try:
        with archive:
            infos = archive.infolist()
            if len(infos) > max_files:
                raise InputError(f"holds {len(infos)} entries, more than the limit of {max_files}", file=name)
            declared = 0
            problems = ProblemList()
            for info in infos:
                entry = info.filename
                pure = PurePosixPath(entry.replace("\\", "/"))
                mode = info.external_attr >> 16
                if (
                    entry.startswith(("/", "\\"))
                    or (len(entry) > 1 and entry[1] == ":")
                    or pure.is_absolute()
                ):
                    problems.add(f"entry {entry!r} has an absolute path", file=name)
                elif ".." in pure.parts:
                    problems.add(f"entry {entry!r} points outside the archive ('..')", file=name)
                elif stat.S_ISLNK(mode):
                    problems.add(f"entry {entry!r} is a symbolic link; links are not allowed", file=name)
                elif info.flag_bits & 0x1:
                    problems.add(f"entry {entry!r} is encrypted", file=name)
                declared += info.file_size
            if declared > max_total_bytes:
                problems.add(
                    f"would expand to {declared} bytes, more than the limit of {max_total_bytes}", file=name
                )
            problems.raise_if_any()
            written = 0
            for info in infos:
                target = staging / PurePosixPath(info.filename.replace("\\", "/"))
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                # Count real bytes: a forged header may declare a small size and inflate far more.
                with archive.open(info) as src, target.open("wb") as out:
                    while chunk := src.read(1 << 20):
                        written += len(chunk)
                        if written > max_total_bytes:
                            raise InputError(
                                f"expands past the limit of {max_total_bytes} bytes (zip bomb?)", file=name
                            )
                        out.write(chunk)
        if dest.exists():
            dest.rmdir()
        os.replace(staging, dest)
    except InputError:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, RuntimeError) as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise InputError(f"cannot extract the archive ({exc})", file=name) from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


__all__ = [
    "Bundle",
    "FrameRecord",
    "ImageHeader",
    "Problem",
    "image_header",
    "load_bundle",
    "pair_bundle",
    "parse_board",
    "safe_extract_zip",
]


def pair_bundle(bundle: Bundle, max_gap_s: float = 0.05) -> Pairing:
    """Pair the bundle's sonar frames with its optical frames by nearest timestamp."""
    return pair_by_timestamp(
        [r.timestamp_s for r in bundle.sonar_frames],
        [r.timestamp_s for r in bundle.optical_frames],
        max_gap_s,
    )
