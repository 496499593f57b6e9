"""The frame source a site camera's ``source`` names: an RTSP stream, a video file or a folder.

One factory, ``source_for_camera``, kept apart from the sources it chooses between
(``workers.rtsp``, ``workers.file_sources``) so that they need only ``workers.sources`` and not
each other. A URL with another scheme is refused (``UnsupportedSourceError``), redacted.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from urllib.parse import urlsplit

from backend.domain.site import Camera
from workers.file_sources import ImageFolderSource, VideoFileSource, frame_log_path
from workers.rtsp import RTSP_SCHEMES, RtspSettings, RtspSource
from workers.sources import FrameSource, SourceError, UnsupportedSourceError, redact_url


def source_for_camera(
    camera: Camera, *, start: datetime | None = None, rtsp: RtspSettings | None = None
) -> FrameSource:
    """The source a site camera's ``source`` names: rtsp(s):// stream, video file or folder.

    A video with a frame log beside it (``frame_log_path``) is timed by the log, else from
    ``start``; a folder's images are spaced by the camera's fps. An RtspSource is not started.
    """
    if camera.source is None:
        raise SourceError(f"camera {camera.id}: no source in the site file")
    url = camera.source.get_secret_value()
    scheme = urlsplit(url).scheme.lower()
    if scheme in RTSP_SCHEMES:
        return RtspSource(camera.id, url, rtsp)
    if scheme not in ("", "file"):
        raise UnsupportedSourceError(
            f"camera {camera.id}: {redact_url(url)}: unsupported scheme {scheme!r}, "
            "expected rtsp://, rtsps://, file:// or a path"
        )
    path = Path(urlsplit(url).path if scheme == "file" else url)
    if path.is_dir():
        if start is None:
            raise ValueError(f"camera {camera.id}: {path}: an image folder needs a start time")
        return ImageFolderSource(camera.id, path, start=start, fps=camera.fps)
    if frame_log_path(path).is_file():
        return VideoFileSource.from_twin(camera.id, path)
    return VideoFileSource(camera.id, path, start=start)
