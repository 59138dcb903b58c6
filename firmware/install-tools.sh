#!/usr/bin/env bash
# Install the Debian packages the tests need: for the emulated board's tests
# (tests/test_firmware_emulated.py) the AVR toolchain, Debian's Arduino AVR core and simavr;
# for the notebooks' sliders in a real JupyterLab (tests/test_lab_browser.py) headless
# Chromium and its chromedriver (/usr/bin/chromium, /usr/bin/chromedriver). Debian, as root
# or with sudo (on Ubuntu the chromium packages install a snap instead). On other systems
# install the same tools by hand (firmware/README.md); without them those tests fail,
# naming what is missing.
set -euo pipefail
FIRMWARE_PACKAGES="gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev libelf-dev make pkg-config"
BROWSER_PACKAGES="chromium chromium-driver"
APT_PACKAGES="$FIRMWARE_PACKAGES $BROWSER_PACKAGES"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "firmware/install-tools.sh: no apt-get here; install by hand: $APT_PACKAGES" >&2
    exit 1
fi
apt_log="$(mktemp)"
if ! { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
        --no-install-recommends $APT_PACKAGES; } >"$apt_log" 2>&1; then
    echo "firmware/install-tools.sh: could not install the tests' packages" \
         "($APT_PACKAGES) with apt-get (needs root or sudo, and a Debian package mirror):" >&2
    tail -n 20 "$apt_log" >&2
    exit 1
fi
rm -f "$apt_log"
