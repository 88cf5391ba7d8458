#!/bin/sh
# Installs the Debian packages given (by default, every one the test suite needs) when
# they are missing: the firmware's AVR compiler and C library, the Arduino AVR core,
# simavr and its library, and Chromium for the web station's browser tests. Run as root
# (or with sudo); does nothing when everything is there.
set -eu
if [ "$#" -eq 0 ]; then
    set -- gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev chromium
fi
missing=""
for package in "$@"; do
    status=$(dpkg-query -W -f='${Status}' "$package" 2>/dev/null || true)
    case "$status" in
        *" installed") ;;
        *) missing="$missing $package" ;;
    esac
done
if [ -z "$missing" ]; then
    exit 0
fi
echo "installing:$missing" >&2
SUDO=""
if [ "$(id -u)" != 0 ]; then
    SUDO=sudo
fi
export DEBIAN_FRONTEND=noninteractive
# shellcheck disable=SC2086
if ! $SUDO apt-get install -y -q --no-install-recommends $missing >/dev/null; then
    $SUDO apt-get update -q >/dev/null
    # shellcheck disable=SC2086
    $SUDO apt-get install -y -q --no-install-recommends $missing >/dev/null
fi
