#!/usr/bin/env bash
# Makes the base images that deploy/Containerfile names, locally and without a registry, for a
# machine that cannot pull (as the project's own test machines): Debian bookworm from Debian's
# packages with debootstrap, tagged docker.io/library/debian:bookworm-slim, and a Rust build image
# made from it and this machine's Rust toolchain (`rustc --print sysroot`), tagged
# docker.io/library/rust:1.95-slim-bookworm. An image that already exists is left alone.
# The certificate authorities this machine adds to its trust store (/usr/local/share/ca-certificates,
# as an egress proxy's) go into the Debian image too, so that builds inside it reach crates.io,
# PyPI and Debian the way this machine does.
# Where a registry is reachable, skip this: `podman build` / `docker build` pull the official images.
#
# Usage: tools/container-base-images.sh   (as root; podman with CONTAINERS_CONF as in
#        tools/test-container.sh)
set -euo pipefail
DEBIAN_IMAGE=docker.io/library/debian:bookworm-slim
RUST_IMAGE=docker.io/library/rust:1.95-slim-bookworm
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"

have() { podman image exists "$1"; }

if ! have "$DEBIAN_IMAGE"; then
  command -v debootstrap >/dev/null || { echo "base-images: install debootstrap (apt-get install debootstrap)" >&2; exit 1; }
  root="$(mktemp -d /var/tmp/loopd-debootstrap.XXXXXX)"
  trap 'rm -rf "$root"' EXIT
  echo "base-images: debootstrap bookworm (minbase) from $MIRROR ..." >&2
  debootstrap --variant=minbase --include=ca-certificates bookworm "$root" "$MIRROR" >/dev/null
  if compgen -G '/usr/local/share/ca-certificates/*.crt' >/dev/null; then
    cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
    chroot "$root" update-ca-certificates >/dev/null
  fi
  # As the official slim image: no package lists, docs or caches; apt sources as deb822.
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/usr/share/doc/* \
    "$root"/usr/share/man/* "$root"/usr/share/info/*
  tar -C "$root" -c . | podman import \
    --change 'CMD ["bash"]' --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    - "$DEBIAN_IMAGE" >/dev/null
  rm -rf "$root"
  trap - EXIT
  echo "base-images: tagged $DEBIAN_IMAGE" >&2
fi

if ! have "$RUST_IMAGE"; then
  sysroot="$(rustc --print sysroot)"
  version="$(rustc --version | cut -d' ' -f2)"
  [[ "$version" == 1.95.* ]] || { echo "base-images: need Rust 1.95 on this machine (found $version)" >&2; exit 1; }
  ctx="$(mktemp -d /var/tmp/loopd-rust-image.XXXXXX)"
  trap 'rm -rf "$ctx"' EXIT
  # The toolchain without its docs (as the official image's minimal rustup profile).
  mkdir -p "$ctx/rust"
  tar -C "$sysroot" --exclude=share/doc -c . | tar -C "$ctx/rust" -x
  cat >"$ctx/Containerfile" <<CF
FROM $DEBIAN_IMAGE
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates gcc libc6-dev \\
    && rm -rf /var/lib/apt/lists/*
COPY rust /usr/local/rust
ENV CARGO_HOME=/usr/local/cargo PATH=/usr/local/cargo/bin:/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
RUN cargo --version && rustc --version
CF
  echo "base-images: building $RUST_IMAGE from Rust $version at $sysroot ..." >&2
  podman build --pull=never --network=host -t "$RUST_IMAGE" "$ctx" >/dev/null
  echo "base-images: tagged $RUST_IMAGE" >&2
fi
