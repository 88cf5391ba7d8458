#!/bin/sh
# Installs what the firmware's build and tests need, from Debian's packages, when it
# is missing: the AVR compiler and C library, the Arduino AVR core, simavr and its
# library. Run as root (or with sudo); does nothing when everything is there.
exec sh "$(dirname "$0")/../tests/install-debian-packages.sh" \
    gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev
