"""Frame sources: one reader for video files and image sequences, random access by index.

Frames come back in their native depth (uint8 or uint16), grayscale (H, W) or colour (H, W, 3)
in OpenCV's BGR order; floating-point images (EXR half or float, float TIFF) as float32 in
0..1, clipped, with full scale 1.0 (core/footage/exr.py). A frame that cannot be read raises
InputError naming the file and the frame; nothing is ever replaced by a neighbouring frame.
"""
from __future__ import annotations

import glob
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..natural_sort import natural_key
from . import exr

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".exr")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm")


class FrameSource:
    """Base class: subclasses set path, n_frames, width, height and implement _read()."""

    kind = "frames"
    path: Path
    n_frames: int
    width: int
    height: int
    camera: str | None = None
    fps: float | None = None
    dtype: np.dtype

    def __init__(self, cache_frames: int = 8, bit_depth: int | None = None):
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_frames = cache_frames
        self._bit_depth = bit_depth

    @property
    def bit_depth(self) -> int:
        """Significant bits per sample: as the take says (e.g. 12-bit data in 16-bit PNG), else the
        sample type's."""
        return self._bit_depth or 8 * np.dtype(self.dtype).itemsize

    @property
    def full_scale(self) -> float:
        """The sample value of full scale: 2**bit_depth - 1, or 1.0 for floating-point frames."""
        if np.issubdtype(self.dtype, np.floating):
            return 1.0
        return float(2 ** self.bit_depth - 1)

    def __len__(self) -> int:
        return self.n_frames

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def read(self, index: int) -> np.ndarray:
        """Frame `index` (0-based, in recording order). The array is shared with the cache:
        copy it before writing into it."""
        index = int(index)
        if not 0 <= index < self.n_frames:
            raise InputError(f"frame index {index} is outside 0..{self.n_frames - 1}", path=self.path,
                             camera=self.camera, frame=index, fix="ask for a frame the source holds")
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        frame = self._read(index)
        if frame.shape[0] != self.height or frame.shape[1] != self.width:
            raise InputError(f"frame is {frame.shape[1]}x{frame.shape[0]} but the source's first frame is "
                             f"{self.width}x{self.height}", path=self.describe(index), camera=self.camera,
                             frame=index, fix="all frames of one camera must have the same size")
        frame.setflags(write=False)
        self._cache[index] = frame
        if len(self._cache) > self._cache_frames:
            self._cache.popitem(last=False)
        return frame

    def describe(self, index: int) -> str:
        return str(self.path)

    def _read(self, index: int) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        self._cache.clear()


class ImageSequenceSource(FrameSource):
    """A folder of images (natural sort order) or a glob pattern such as `cam1/*.tif`."""

    kind = "images"

    def __init__(self, path: str | Path, camera: str | None = None, cache_frames: int = 8,
                 bit_depth: int | None = None):
        super().__init__(cache_frames, bit_depth)
        self.path = Path(path)
        self.camera = camera
        if any(ch in str(path) for ch in "*?["):
            files = [Path(p) for p in glob.glob(str(path))]
            files = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES]
        elif self.path.is_dir():
            files = [p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
        else:
            raise InputError("image folder does not exist", path=self.path, camera=camera,
                             fix="give a folder of images, a glob pattern or a video file")
        if not files:
            raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) found", path=self.path, camera=camera,
                             fix="point the source at the folder that holds the frames")
        suffixes = {p.suffix.lower() for p in files}
        if len(suffixes) > 1:
            raise InputError(f"mixed image types {sorted(suffixes)} in one sequence", path=self.path,
                             camera=camera, fix="keep one image format per camera folder")
        self.files = sorted(files, key=lambda p: natural_key(p.name))
        self.n_frames = len(self.files)
        first = self._read(0)
        self.height, self.width = first.shape[:2]
        self.dtype = first.dtype
        self.channels = 1 if first.ndim == 2 else first.shape[2]
        if bit_depth and np.issubdtype(self.dtype, np.floating):
            raise InputError(f"bit_depth {bit_depth} is for integer samples, but these frames are floating point "
                             f"(full scale 1.0)", path=self.files[0], camera=camera,
                             fix="remove bit_depth from the camera in take.toml")

    def describe(self, index: int) -> str:
        return str(self.files[index])

    def _read(self, index: int) -> np.ndarray:
        import cv2

        path = self.files[index]
        try:
            frame = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error as e:
            if exr.is_exr(path) and exr.codec_is_off(e):
                raise InputError(f"EXR cannot be read: OpenCV's OpenEXR codec is off in this process "
                                 f"({exr.codec_off_reason()})", path=path, camera=self.camera, frame=index,
                                 fix=f"start ChuteScope with {exr.ENV} unset or set to 1, or export the footage "
                                     f"as 16-bit TIFF or PNG") from None
            raise InputError(f"image cannot be read ({str(e).strip().splitlines()[-1]})", path=path,
                             camera=self.camera, frame=index, fix="replace or remove the file") from None
        if frame is None:
            raise InputError("image cannot be read (missing, truncated or not an image)", path=path,
                             camera=self.camera, frame=index, fix="replace or remove the file")
        if frame.ndim == 3 and frame.shape[2] == 4:
            frame = frame[:, :, :3]
        if frame.ndim == 3 and frame.shape[2] == 1:
            frame = frame[:, :, 0]
        if np.issubdtype(frame.dtype, np.floating):
            frame = exr.unit_float(frame)
        return frame


class VideoSource(FrameSource):
    """A video file, decoded by the FFmpeg backend of OpenCV. Sequential reads are streamed;
    a jump seeks (FFmpeg seeks to the key frame before and decodes forward: frame-exact)."""

    kind = "video"

    def __init__(self, path: str | Path, camera: str | None = None, cache_frames: int = 8,
                 bit_depth: int | None = None):
        import cv2

        super().__init__(cache_frames, bit_depth)
        self.path = Path(path)
        self.camera = camera
        if not self.path.is_file():
            raise InputError("video file does not exist", path=self.path, camera=camera,
                             fix="check the path in take.toml or on the command line")
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise InputError("video cannot be opened (unreadable, corrupt or an unsupported codec)",
                             path=self.path, camera=camera,
                             fix="re-encode it (e.g. to H.264 mp4) or export an image sequence")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or None
        self.n_frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._next = 0
        first = self._read(0)
        self.height, self.width = first.shape[:2]
        self.dtype = first.dtype
        self.channels = 1 if first.ndim == 2 else first.shape[2]
        if self.n_frames <= 0:
            raise InputError("video reports no frames", path=self.path, camera=camera,
                             fix="re-encode the video; its container has no frame count")

    def _read(self, index: int) -> np.ndarray:
        import cv2

        if index != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise InputError("frame cannot be decoded (the video is shorter than its header says, or "
                             "corrupt)", path=self.path, camera=self.camera, frame=index,
                             fix="re-encode the video or export an image sequence")
        self._next = index + 1
        return frame

    def close(self) -> None:
        super().close()
        self._cap.release()


def open_source(path: str | Path, camera: str | None = None, cache_frames: int = 8,
                bit_depth: int | None = None) -> FrameSource:
    """Open a video file or an image sequence (folder or glob) as a FrameSource."""
    p = Path(path)
    if p.suffix.lower() in VIDEO_SUFFIXES:
        return VideoSource(p, camera=camera, cache_frames=cache_frames, bit_depth=bit_depth)
    if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
        raise InputError("a single image is not a frame source", path=p, camera=camera,
                         fix="give the folder that holds the camera's frames")
    if p.is_file():
        raise InputError(f"unknown frame source type {p.suffix!r}", path=p, camera=camera,
                         fix=f"use a video ({', '.join(VIDEO_SUFFIXES)}) or a folder of images")
    return ImageSequenceSource(p, camera=camera, cache_frames=cache_frames, bit_depth=bit_depth)


def to_float(frame: np.ndarray, full_scale: float | None = None) -> np.ndarray:
    """Intensity as float32 with full scale at 1 (full_scale: the source's, e.g. 4095 for
    12-bit data; default the sample type's); colour becomes luminance."""
    import cv2

    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if full_scale is None:
        full_scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(frame.dtype, 1.0)
    return frame.astype(np.float32) / np.float32(full_scale)
