"""A real RTSP server for the tests: H.264 MP4 files served, looping, on 127.0.0.1.

GStreamer's RTSP server through PyGObject (NOTES.md, "Video and RTSP"), so it must run under the
system interpreter, ``/usr/bin/python3``, where ``gi`` lives, never the virtual environment:

    /usr/bin/python3 tests/support/rtsp_server.py clip.mp4 --port 0 --path /cam1
    /usr/bin/python3 tests/support/rtsp_server.py --mount /c1=c1.mp4 --mount /c2=c2.mp4

One file per mount point, all on one port (a site's cameras behind one server).

The launch line only repackages the file's H.264 (``qtdemux ! h264parse ! rtph264pay``): no
decoding, so it costs next to no CPU. To loop, the end of stream is held back before
``h264parse`` (it would reach the client as an RTCP BYE, which FFmpeg takes for the end) and
the pipeline is seeked back to the start instead, so the stream never ends (a segment seek
cannot be used: the server's own seek on PLAY replaces it). Each client gets a media of its
own, from the start of the file. Once it listens it prints
``READY <url> [<url> ...]`` on stdout, one URL per mount in the order given (port 0 asks the
system for a free one; the URLs name the port chosen), and it runs until SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

Gst.init(None)  # before any subclass: GstRTSPMedia's signals need GStreamer's types registered

HOST = "127.0.0.1"


class LoopingMedia(GstRtspServer.RTSPMedia):  # type: ignore[misc]
    """A media that, at the end of its file, seeks back to the start instead of ending."""

    def do_prepared(self) -> None:
        parse = self.get_element().get_by_name("parse")
        parse.get_static_pad("sink").add_probe(Gst.PadProbeType.EVENT_DOWNSTREAM, self._on_event)

    def _on_event(self, pad: Any, info: Any) -> Any:
        if info.get_event().type != Gst.EventType.EOS:
            return Gst.PadProbeReturn.OK
        GLib.idle_add(self._rewind)
        return Gst.PadProbeReturn.DROP

    def _rewind(self) -> bool:
        pipeline = self.get_element().get_parent()
        pipeline.seek_simple(Gst.Format.TIME, Gst.SeekFlags.FLUSH, 0)
        return False


def serve(mounts: list[tuple[str, str]], port: int, loop: bool) -> None:
    """Serve each (mount path, video) pair on one port until a signal."""
    server = GstRtspServer.RTSPServer()
    server.set_address(HOST)
    server.set_service(str(port))
    for path, video in mounts:
        server.get_mount_points().add_factory(path, _factory(video, loop))
    if server.attach(None) == 0:
        sys.exit(f"rtsp_server: cannot listen on {HOST}:{port}")
    main_loop = GLib.MainLoop()
    for number in (signal.SIGTERM, signal.SIGINT):
        GLib.unix_signal_add(GLib.PRIORITY_DEFAULT, number, _quit, main_loop)
    bound = server.get_bound_port()
    print("READY " + " ".join(f"rtsp://{HOST}:{bound}{path}" for path, _ in mounts), flush=True)
    main_loop.run()


def _factory(video: str, loop: bool) -> Any:
    factory = GstRtspServer.RTSPMediaFactory()
    location = video.replace("\\", "\\\\").replace('"', '\\"')
    factory.set_launch(
        f'( filesrc location="{location}" ! qtdemux ! h264parse name=parse '
        "! rtph264pay name=pay0 pt=96 config-interval=1 )"
    )
    if loop:
        factory.set_media_gtype(LoopingMedia.__gtype__)
    return factory


def _quit(main_loop: Any) -> bool:
    main_loop.quit()
    return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video", nargs="?", help="an H.264 MP4 file, served at --path")
    parser.add_argument("--port", type=int, default=0, help="TCP port; 0: a free one")
    parser.add_argument("--path", default="/cam1", help="mount point of VIDEO, e.g. /cam1")
    parser.add_argument(
        "--mount",
        action="append",
        default=[],
        metavar="PATH=FILE",
        help="one more H.264 MP4 file at its mount point, e.g. /c2=c2.mp4 (repeatable)",
    )
    parser.add_argument("--no-loop", action="store_true", help="play the files once")
    args = parser.parse_args()
    mounts = [(args.path, args.video)] if args.video else []
    for mount in args.mount:
        path, separator, video = mount.partition("=")
        if not separator or not path.startswith("/") or not video:
            parser.error(f"--mount {mount!r}: expected /PATH=FILE")
        mounts.append((path, video))
    if not mounts:
        parser.error("give a VIDEO or at least one --mount /PATH=FILE")
    if len({path for path, _ in mounts}) != len(mounts):
        parser.error("two files for one mount point")
    serve(mounts, args.port, loop=not args.no_loop)


if __name__ == "__main__":
    main()
