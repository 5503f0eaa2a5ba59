#!/usr/bin/env bash
# Build a local stand-in for the Dockerfile's base image where no image
# registry is reachable: a Debian bookworm rootfs (debootstrap) with python3,
# pip and venv, this host's CA bundle (so that pip inside `docker build`
# reaches the package index through the same TLS setup as the host) and the
# CPU torch wheel that `pip download` gives on this host, in /opt/wheels,
# where the Dockerfile looks for a local torch wheel first.
#
#   sudo docker/build-base.sh                 # -> image palro-base:bookworm
#   docker build --build-arg BASE=palro-base:bookworm -t palro .
#
# Environment: BASE_TAG (palro-base:bookworm), MIRROR (deb.debian.org),
# TORCH_SPEC (torch==2.13.0), CA_BUNDLE (the host's bundle), FORCE=1 to rebuild
# an existing image. Needs root (debootstrap), docker and debootstrap.
set -euo pipefail

BASE_TAG=${BASE_TAG:-palro-base:bookworm}
MIRROR=${MIRROR:-http://deb.debian.org/debian}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
CA_BUNDLE=${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}
PYTHON=${PYTHON:-python3}

die() { echo "build-base: $*" >&2; exit 1; }

if [ "${FORCE:-0}" != 1 ] && docker image inspect "$BASE_TAG" >/dev/null 2>&1; then
  echo "build-base: $BASE_TAG exists (FORCE=1 rebuilds it)"
  exit 0
fi
[ "$(id -u)" = 0 ] || die "debootstrap needs root"
command -v debootstrap >/dev/null || die "debootstrap is not installed (apt-get install debootstrap)"
[ -r "$CA_BUNDLE" ] || die "no CA bundle at $CA_BUNDLE (set CA_BUNDLE)"

work=$(mktemp -d "${TMPDIR:-/tmp}/palro-base.XXXXXX")
trap 'rm -rf "$work"' EXIT
root="$work/rootfs"

# The runtime libraries of the Dockerfile's apt step are included so that its
# apt-get install finds them present (python:3.11-slim lacks them; this does not).
debootstrap --variant=minbase \
  --include=python3,python3-venv,python3-pip,ca-certificates,libportaudio2,espeak-ng,sox \
  bookworm "$root" "$MIRROR" >"$work/debootstrap.log" 2>&1 \
  || { tail -20 "$work/debootstrap.log" >&2; die "debootstrap failed"; }

# The host's CA bundle replaces Debian's: on hosts behind a TLS-inspecting
# proxy it holds the proxy's CA, and it still holds the public roots.
cp "$CA_BUNDLE" "$root/etc/ssl/certs/ca-certificates.crt"
cat >"$root/etc/pip.conf" <<'EOF'
[global]
cert = /etc/ssl/certs/ca-certificates.crt
disable-pip-version-check = true
EOF

# The CPU torch wheel, however this host's pip finds it (index, find-links,
# cache). A CUDA build here would make a multi-GB image: refuse it.
mkdir -p "$root/opt/wheels"
"$PYTHON" -m pip download --quiet --no-deps -d "$root/opt/wheels" "$TORCH_SPEC" \
  || die "pip download $TORCH_SPEC failed"
wheel=$(ls "$root"/opt/wheels/torch-*.whl 2>/dev/null | head -1)
[ -n "$wheel" ] || die "pip download gave no torch wheel"
case "$(basename "$wheel")" in
  *+cpu*) ;;
  *) die "$(basename "$wheel") is not a CPU build (point pip at https://download.pytorch.org/whl/cpu)" ;;
esac

rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb
tar -C "$root" -c . | docker import \
  --change 'ENV LANG=C.UTF-8' \
  --change 'CMD ["/bin/bash"]' \
  - "$BASE_TAG" >/dev/null
echo "build-base: $BASE_TAG ($(basename "$wheel"))"
