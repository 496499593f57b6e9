#!/usr/bin/env bash
# Installs, with Debian's apt, the system packages a fresh machine lacks for the tests and the
# demo. Runs `apt-get update` at most once, and only when something is missing. Needs root
# (CI and the development machines run as root); elsewhere it says what to install.
set -euo pipefail

missing=()
need() {  # need COMMAND-OR-PATH PACKAGE
    if [[ "$1" == /* ]]; then [[ -e "$1" ]] || missing+=("$2")
    else command -v "$1" >/dev/null 2>&1 || missing+=("$2"); fi
}

need_import() {  # need_import MODULE PACKAGE: MODULE importable by the system /usr/bin/python3
    [[ -x /usr/bin/python3 ]] && /usr/bin/python3 -c "import $1" >/dev/null 2>&1 || missing+=("$2")
}

need /usr/lib/postgresql/15/bin/initdb postgresql-15
need runuser util-linux
need ffmpeg ffmpeg
# The Celery broker of the distributed mode; tests start their own on a loopback port
# (tests/support/redis_server.py).
need redis-server redis-server
# The web app's build (frontend/: Vite needs Node.js 20.19 or later) and the browser of its
# Playwright tests (tests/e2e/, Debian's Chromium: Playwright's own browsers are never fetched).
need node nodejs
need npm npm
need chromium chromium

# The RTSP server of tests/integration/test_sources_rtsp.py: GStreamer's, through PyGObject,
# under the system interpreter (NOTES.md, "Video and RTSP").
gst="/usr/lib/$(uname -m)-linux-gnu/gstreamer-1.0"
need /usr/bin/python3 python3
need_import gi python3-gi
need "/usr/lib/$(uname -m)-linux-gnu/girepository-1.0/GstRtspServer-1.0.typelib" \
    gir1.2-gst-rtsp-server-1.0
need "$gst/libgstisomp4.so" gstreamer1.0-plugins-good   # qtdemux, and rtph264pay in libgstrtp
need "$gst/libgstvideoparsersbad.so" gstreamer1.0-plugins-bad   # h264parse
need "$gst/libgstx264.so" gstreamer1.0-plugins-ugly
need "$gst/libgstlibav.so" gstreamer1.0-libav

if ((${#missing[@]} == 0)); then
    exit 0
fi
if [[ "$(id -u)" != "0" ]]; then
    echo "missing system packages: ${missing[*]} (install them with apt-get as root)" >&2
    exit 1
fi
echo "installing system packages: ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
