#!/bin/sh
# Entrypoint of the SEERL image: `seerl serve` on the bundle mounted at $SEERL_BUNDLE_MOUNT
# (default /bundle), or on the embedded default bundle shipped with the package when nothing is
# mounted there (the directory is missing or empty).
#
#   (no arguments)          seerl serve [/bundle]
#   --strategy density ...  seerl serve [/bundle] --strategy density ...   (flags are appended)
#   seerl evaluate ..., sh ...  (a first argument that is not a flag): run as the command
#
# Host and port come from SEERL_HOST / SEERL_PORT (the image sets 0.0.0.0 and 8000); a flag wins.
# `exec`: SIGTERM reaches the server itself, which drains in-flight requests before exiting.
set -eu

if [ "$#" -gt 0 ] && [ "${1#-}" = "$1" ]; then
    exec "$@"
fi

mount="${SEERL_BUNDLE_MOUNT:-/bundle}"
if [ -d "$mount" ] && { [ ! -r "$mount" ] || [ -n "$(ls -A "$mount")" ]; }; then
    # Something is mounted (or unreadable): serve it, and let `seerl serve` refuse it loudly if
    # it is no bundle.
    exec seerl serve "$mount" "$@"
fi
echo "seerl: nothing mounted at $mount; serving ${SEERL_BUNDLE:-the embedded default bundle}" >&2
exec seerl serve "$@"
