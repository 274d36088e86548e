#!/usr/bin/env bash
# A Debian bookworm base image with Python 3.11 for the Dockerfile (BASE build argument), made from
# Debian's packages with debootstrap where the official python image cannot be pulled:
#
#     docker/bootstrap-base.sh [TAG]        # default TAG localhost/bookworm-py:base
#
# Reuses TAG when the engine already has it. The mirror is this machine's Debian mirror (its apt
# sources), or MIRROR=URL. ROOTFS=DIR reuses a tree debootstrap already made (kept); otherwise the
# tree is made in a temporary folder (about 4 minutes, 660 MB) and removed after the import.
# ENGINE=docker|podman as in docker/check.sh. Needs root and debootstrap.
set -euo pipefail
cd "$(dirname "$0")/.."

TAG=${1:-localhost/bookworm-py:base}
ENGINE=${ENGINE:-podman}
SUITE=bookworm
read -r -a engine <<<"$ENGINE"

if "${engine[@]}" image inspect "$TAG" >/dev/null 2>&1; then
    echo "base image $TAG: present, reused"
    exit 0
fi

mirror() {  # the first Debian mirror serving $SUITE in this machine's apt sources (one-line or deb822 form)
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        awk -v s="$SUITE" '$1 == "deb" { line = $0; gsub(/\[[^]]*\]/, "", line); split(line, w, " ")
                                          if (w[3] == s) { print w[2]; exit } }' "$f"
    done
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        awk -v s="$SUITE" 'BEGIN { RS = ""; FS = "\n" }
            { uri = ""; ok = 0
              for (i = 1; i <= NF; i++) {
                  if ($i ~ /^URIs:/) { split($i, u, " "); uri = u[2] }
                  if ($i ~ /^Suites:/) { n = split($i, w, " "); for (j = 2; j <= n; j++) if (w[j] == s) ok = 1 }
              }
              if (ok && uri != "") { print uri; exit } }' "$f"
    done
}

if [ -n "${ROOTFS:-}" ] && [ -x "$ROOTFS/usr/bin/python3.11" ]; then
    rootfs=$ROOTFS
    echo "base image $TAG: importing the debootstrap tree $rootfs"
else
    command -v debootstrap >/dev/null || { echo "bootstrap-base: debootstrap is not installed" >&2; exit 1; }
    url=${MIRROR:-$(mirror | head -n 1)}
    [ -n "$url" ] || { echo "bootstrap-base: no Debian $SUITE mirror in /etc/apt/sources*; set MIRROR=URL" >&2; exit 1; }
    pkgs=$(sed 's/#.*//' docker/apt-packages.txt | xargs | tr ' ' ',')
    rootfs=${ROOTFS:-$(mktemp -d /var/tmp/bookworm-rootfs.XXXXXX)}
    [ -n "${ROOTFS:-}" ] || trap 'rm -rf "$rootfs"' EXIT
    echo "base image $TAG: debootstrap $SUITE from $url into $rootfs"
    start=$(date +%s)
    debootstrap --variant=minbase --include="python3,python3-venv,$pkgs" "$SUITE" "$rootfs" "$url"
    echo "debootstrap: $(($(date +%s) - start)) s"
fi

# The downloaded .deb files and package lists are not part of the image (the Dockerfile's apt step
# updates its lists itself when it has something to install).
rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
tar -C "$rootfs" --numeric-owner -c . | "${engine[@]}" import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' - "$TAG"
echo "base image $TAG: imported"
