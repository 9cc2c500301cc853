"""Offscreen rendering of MuJoCo frames and atomic mp4 files."""

from __future__ import annotations

import contextlib
import os
import warnings

import numpy as np

from gac_dmc.workdir import open_new

# ffmpeg runs as a subprocess (fork + exec); JAX, loaded by orbax, warns about any fork.
warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)

GL_PACKAGES = {"osmesa": "libosmesa6",
               "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri (or the NVIDIA driver's EGL)"}


class RenderError(RuntimeError):
    """Offscreen rendering is unavailable; the message names what to install or set."""


def set_render_quality(physics, samples: int | None, shadow_size: int | None) -> None:
    """Multisample anti-aliasing samples and shadow map size of the offscreen renders (None: the
    model's); takes effect at the first render, which makes the GL context."""
    quality = physics.model.vis.quality
    if samples is not None:
        quality.offsamples = samples
    if shadow_size is not None:
        quality.shadowsize = shadow_size


def render_frame(physics, height: int, width: int, camera_id: int) -> np.ndarray:
    """One [height, width, 3] uint8 frame, or a RenderError saying how to make rendering work."""
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        return physics.render(height=height, width=width, camera_id=camera_id)
    except Exception as e:  # GL loaders raise ImportError, OSError, RuntimeError, GLError, ...
        hint = GL_PACKAGES.get(backend)
        fix = (f"install the Debian packages {hint}" if hint else
               "set MUJOCO_GL=osmesa (CPU) or MUJOCO_GL=egl (GPU)")
        raise RenderError(f"cannot render offscreen with MUJOCO_GL={backend!r} "
                          f"({type(e).__name__}: {e}); {fix}") from e


# Below this much free space an unfinished video is put down to a full disk.
FULL_DISK_BYTES = 16 * 2 ** 20


class VideoWriteError(OSError):
    """A video could not be written (a full disk, say); no file of it is left behind."""


def mp4_is_whole(path: str) -> bool:
    """Whether the file is a sequence of complete MP4 boxes holding the index (moov) and the
    frames (mdat): what ffmpeg leaves when it could finish, which it does not report otherwise."""
    size, offset, kinds = os.path.getsize(path), 0, set()
    with open(path, "rb") as f:
        while offset < size:
            f.seek(offset)
            header = f.read(16)
            if len(header) < 8:
                return False
            length, kind = int.from_bytes(header[:4], "big"), header[4:8]
            if length == 1:  # a 64-bit size follows the type
                length = int.from_bytes(header[8:16], "big") if len(header) == 16 else 0
            elif length == 0:  # the box runs to the end of the file
                length = size - offset
            if length < 8:
                return False
            kinds.add(kind)
            offset += length
    return offset == size and {b"moov", b"mdat"} <= kinds


class Mp4Writer:
    """Writes frames to `<path>.tmp.mp4` and renames to `path` on close: no half-written video.
    Any failure to write raises VideoWriteError, with the temporary file removed."""

    def __init__(self, path: str, fps: float):
        import imageio.v2 as imageio  # imageio-ffmpeg ships its own ffmpeg binary

        self.path = path
        self._tmp = path[:-len(".mp4")] + ".tmp.mp4"
        self._writer = None
        with self._failing_as_write_error():
            os.makedirs(os.path.dirname(path), exist_ok=True)
            open_new(self._tmp).close()  # ffmpeg then writes a file of ours, never through a link
            # +faststart puts the index (moov) before the frames, so browsers stream the video.
            self._writer = imageio.get_writer(self._tmp, fps=fps, codec="libx264", quality=7,
                                              macro_block_size=1, ffmpeg_log_level="fatal",
                                              output_params=["-movflags", "+faststart"])
        self.frames = 0

    @contextlib.contextmanager
    def _failing_as_write_error(self):
        try:
            yield
        except OSError as e:
            self.abort()
            if isinstance(e, VideoWriteError):
                raise
            raise VideoWriteError(f"cannot write the video {self.path}: "
                                  f"{e.strerror or str(e).splitlines()[0]}{self._full_disk()}"
                                  ) from None

    def _full_disk(self) -> str:
        """'; its disk is full (...)' where little space is left, else ''."""
        try:
            disk = os.statvfs(os.path.dirname(self.path))
        except OSError:  # no folder to look at
            return ""
        free = disk.f_bavail * disk.f_frsize
        return f"; its disk is full ({free // 1024} KiB free): free space" \
            if free < FULL_DISK_BYTES else ""

    def add(self, frame: np.ndarray) -> None:
        with self._failing_as_write_error():
            self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        with self._failing_as_write_error():
            self._writer.close()
            self._writer = None
            if not mp4_is_whole(self._tmp):
                raise VideoWriteError(f"ffmpeg could not finish the video {self.path}"
                                      f"{self._full_disk() or '; check the video flags'}")
            os.replace(self._tmp, self.path)

    def abort(self) -> None:
        writer, self._writer = self._writer, None
        try:
            if writer is not None:
                writer.close()
        except OSError:  # ffmpeg had already failed: what it wrote goes anyway
            pass
        finally:
            if os.path.exists(self._tmp):
                os.remove(self._tmp)


def remove_partial_videos(directory: str) -> None:
    """Deletes the temporary files of writers that were killed."""
    if os.path.isdir(directory):
        for name in os.listdir(directory):
            if name.endswith(".tmp.mp4"):
                os.remove(os.path.join(directory, name))
