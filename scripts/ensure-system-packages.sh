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

need /usr/lib/postgresql/15/bin/initdb postgresql-15
need runuser util-linux
need ffmpeg ffmpeg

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
